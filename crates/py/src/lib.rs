//! The native half of the `cgfm` Python package: encode and decode every wire message in
//! its envelope (the same bytes as `cgfm_wire::encode`), and report the byte layout of
//! the zero-copy payloads so the Python half can lay numpy views over shared memory.
//! It must not touch the bus (Python stages reach iceoryx2 through its own bindings) nor
//! hold any state.
//!
//! A message crosses into Python as plain values through serde (`pythonize`): structs
//! become dicts, sequences lists, tuples tuples, `Option` `None` or the value, unit enum
//! variants their name (`"Tracking"`) and data-carrying variants a one-key dict
//! (`{"PeerRestarted": {...}}`). Encoding goes back through the same typed Rust value,
//! so Python can only produce bytes a Rust decoder accepts.

use cgfm_wire::envelope::{HEADER_BYTES, MAX_BODY_BYTES, peek_header};
use cgfm_wire::{Delivery, Message, control, field, graph, launcher, nav, perception, reason};
use cgfm_wire::{embed, map, sensor, sim, status, task};
use pyo3::buffer::PyBuffer;
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyDict};

pyo3::create_exception!(
    _native,
    DecodeError,
    PyValueError,
    "Bytes that are not a valid message of the expected type."
);
pyo3::create_exception!(
    _native,
    EncodeError,
    PyValueError,
    "A Python value that does not fit the message type."
);

/// One wire message type: its names and the two conversions.
struct MessageType {
    name: &'static str,
    schema_id: u16,
    version: u16,
    channel: cgfm_wire::Channel,
    decode: for<'py> fn(Python<'py>, &[u8]) -> PyResult<Bound<'py, PyAny>>,
    encode: fn(&Bound<'_, PyAny>) -> PyResult<Vec<u8>>,
}

fn decode_typed<'py, M: Message>(
    py: Python<'py>,
    name: &str,
    bytes: &[u8],
) -> PyResult<Bound<'py, PyAny>> {
    let message = cgfm_wire::decode::<M>(bytes)
        .map_err(|error| DecodeError::new_err(format!("{name}: {error}")))?;
    pythonize::pythonize(py, &message)
        .map_err(|error| DecodeError::new_err(format!("{name}: cannot convert to Python: {error}")))
}

fn encode_typed<M: Message>(name: &str, value: &Bound<'_, PyAny>) -> PyResult<Vec<u8>> {
    let message: M = pythonize::depythonize(value)
        .map_err(|error| EncodeError::new_err(format!("{name}: {error}")))?;
    cgfm_wire::encode(&message).map_err(|error| EncodeError::new_err(format!("{name}: {error}")))
}

macro_rules! message_types {
    ($($ty:ty => $name:literal),* $(,)?) => {
        const MESSAGE_TYPES: &[MessageType] = &[$(MessageType {
            name: $name,
            schema_id: <$ty as Message>::SCHEMA_ID,
            version: <$ty as Message>::VERSION,
            channel: <$ty as Message>::CHANNEL,
            decode: |py, bytes| decode_typed::<$ty>(py, $name, bytes),
            encode: |value| encode_typed::<$ty>($name, value),
        }),*];
    };
}

message_types! {
    perception::DetectionBatch => "DetectionBatch",
    sensor::Odometry => "Odometry",
    reason::Verdict => "Verdict",
    reason::Decision => "Decision",
    field::FieldFrame => "FieldFrame",
    control::VelocityCommand => "VelocityCommand",
    control::EStop => "EStop",
    launcher::LauncherEvent => "LauncherEvent",
    nav::NavAction => "NavAction",
    nav::NavDestination => "NavDestination",
    nav::NavStatus => "NavStatus",
    nav::RoutePath => "RoutePath",
    graph::GraphDeltaBatch => "GraphDeltaBatch",
    graph::SnapshotRequest => "SnapshotRequest",
    graph::GraphSnapshot => "GraphSnapshot",
    status::Heartbeat => "Heartbeat",
    task::Goal => "Goal",
    task::GoalCommand => "GoalCommand",
    task::GoalReply => "GoalReply",
    task::GoalStatus => "GoalStatus",
    task::SubtaskResult => "SubtaskResult",
    sim::SimTruth => "SimTruth",
    task::GoalQueryMessage => "GoalQueryMessage",
    embed::EmbedRequest => "EmbedRequest",
    embed::EmbedReply => "EmbedReply",
}

/// Channels that carry a message type other than on its own channel: the type's name.
const EXTRA_CHANNELS: &[(cgfm_wire::Channel, &str)] =
    &[(perception::RAW_DETECTIONS, "DetectionBatch")];

fn delivery_entry(entry: &Bound<'_, PyDict>, delivery: Delivery) -> PyResult<()> {
    let (lossless, queue_len, max_block_ms) = match delivery {
        Delivery::LatestOnly => (false, 0, 0),
        Delivery::Lossless {
            queue_len,
            max_block_ms,
        } => (true, queue_len, max_block_ms),
    };
    entry.set_item("lossless", lossless)?;
    entry.set_item("queue_len", queue_len)?;
    entry.set_item("max_block_ms", max_block_ms)
}

fn by_name(name: &str) -> PyResult<&'static MessageType> {
    MESSAGE_TYPES
        .iter()
        .find(|t| t.name == name)
        .ok_or_else(|| {
            let known: Vec<&str> = MESSAGE_TYPES.iter().map(|t| t.name).collect();
            PyValueError::new_err(format!(
                "unknown message type `{name}`; known: {}",
                known.join(", ")
            ))
        })
}

/// The bytes of a `bytes`, `bytearray` or any object with the buffer protocol (e.g. a
/// `memoryview` over a shared-memory sample), copied once when it is not `bytes`.
fn with_bytes<R>(
    data: &Bound<'_, PyAny>,
    use_bytes: impl FnOnce(&[u8]) -> PyResult<R>,
) -> PyResult<R> {
    if let Ok(bytes) = data.cast::<PyBytes>() {
        return use_bytes(bytes.as_bytes());
    }
    let buffer = PyBuffer::<u8>::get(data)?;
    use_bytes(&buffer.to_vec(data.py())?)
}

/// Decodes one enveloped message; `expected` names the type it must be (else the
/// envelope's schema id chooses). Returns `(type_name, value)`.
#[pyfunction]
#[pyo3(signature = (data, expected = None))]
fn decode<'py>(
    data: &Bound<'py, PyAny>,
    expected: Option<&str>,
) -> PyResult<(&'static str, Bound<'py, PyAny>)> {
    let py = data.py();
    with_bytes(data, |bytes| {
        let message_type = match expected {
            Some(name) => by_name(name)?,
            None => {
                let header = peek_header(bytes)
                    .map_err(|error| DecodeError::new_err(format!("message: {error}")))?;
                MESSAGE_TYPES
                    .iter()
                    .find(|t| t.schema_id == header.schema_id)
                    .ok_or_else(|| {
                        DecodeError::new_err(format!(
                            "message: no message type has schema id {}",
                            header.schema_id
                        ))
                    })?
            }
        };
        Ok((message_type.name, (message_type.decode)(py, bytes)?))
    })
}

/// Encodes `value` as a message of type `type_name`, envelope included.
#[pyfunction]
fn encode<'py>(type_name: &str, value: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyBytes>> {
    let message_type = by_name(type_name)?;
    let bytes = (message_type.encode)(value)?;
    Ok(PyBytes::new(value.py(), &bytes))
}

/// Every message type: `name → {schema_id, version, channel, lossless, queue_len,
/// max_block_ms}`.
#[pyfunction]
fn message_types(py: Python<'_>) -> PyResult<Bound<'_, PyDict>> {
    let all = PyDict::new(py);
    for t in MESSAGE_TYPES {
        let entry = PyDict::new(py);
        entry.set_item("schema_id", t.schema_id)?;
        entry.set_item("version", t.version)?;
        entry.set_item("channel", t.channel.name)?;
        delivery_entry(&entry, t.channel.delivery)?;
        all.set_item(t.name, entry)?;
    }
    Ok(all)
}

/// Every variable-message channel: `name → {type_name, lossless, queue_len,
/// max_block_ms}` (each type's own channel, and channels that carry a type one hop
/// earlier, such as `perception/raw_detections`).
#[pyfunction]
fn channels(py: Python<'_>) -> PyResult<Bound<'_, PyDict>> {
    let all = PyDict::new(py);
    let own = MESSAGE_TYPES.iter().map(|t| (t.channel, t.name));
    for (channel, type_name) in own.chain(EXTRA_CHANNELS.iter().copied()) {
        let entry = PyDict::new(py);
        entry.set_item("type_name", type_name)?;
        delivery_entry(&entry, channel.delivery)?;
        all.set_item(channel.name, entry)?;
    }
    Ok(all)
}

/// Byte layout of the zero-copy payloads, from the Rust types themselves: sizes,
/// alignments and field offsets the Python side checks its ctypes layouts against.
#[pyfunction]
fn fixed_layouts(py: Python<'_>) -> PyResult<Bound<'_, PyDict>> {
    use std::mem::{align_of, offset_of, size_of};
    let all = PyDict::new(py);

    let rgbd = PyDict::new(py);
    rgbd.set_item(
        "type_name",
        <sensor::RgbdFrame as cgfm_wire::FixedPayload>::TYPE_NAME,
    )?;
    rgbd.set_item("channel", sensor::RGBD.name)?;
    rgbd.set_item("size", size_of::<sensor::RgbdFrame>())?;
    rgbd.set_item("align", align_of::<sensor::RgbdFrame>())?;
    rgbd.set_item("header_size", size_of::<sensor::RgbdHeader>())?;
    rgbd.set_item("rgb_offset", offset_of!(sensor::RgbdFrame, rgb))?;
    rgbd.set_item("depth_offset", offset_of!(sensor::RgbdFrame, depth_m))?;
    rgbd.set_item("width_offset", offset_of!(sensor::RgbdHeader, width))?;
    rgbd.set_item("height_offset", offset_of!(sensor::RgbdHeader, height))?;
    rgbd.set_item(
        "checksum_offset",
        offset_of!(sensor::RgbdHeader, pixel_checksum),
    )?;
    rgbd.set_item("max_width", sensor::MAX_WIDTH)?;
    rgbd.set_item("max_height", sensor::MAX_HEIGHT)?;
    all.set_item("RgbdFrame", rgbd)?;

    let grid = PyDict::new(py);
    grid.set_item(
        "type_name",
        <map::OccupancyGrid as cgfm_wire::FixedPayload>::TYPE_NAME,
    )?;
    grid.set_item("channel", map::OCCUPANCY.name)?;
    grid.set_item("size", size_of::<map::OccupancyGrid>())?;
    grid.set_item("align", align_of::<map::OccupancyGrid>())?;
    grid.set_item("header_size", size_of::<map::OccupancyHeader>())?;
    grid.set_item("cells_offset", offset_of!(map::OccupancyGrid, cells))?;
    grid.set_item("width_offset", offset_of!(map::OccupancyHeader, width))?;
    grid.set_item("height_offset", offset_of!(map::OccupancyHeader, height))?;
    grid.set_item("max_width", map::MAX_CELLS_X)?;
    grid.set_item("max_height", map::MAX_CELLS_Y)?;
    all.set_item("OccupancyGrid", grid)?;
    Ok(all)
}

#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("DecodeError", m.py().get_type::<DecodeError>())?;
    m.add("EncodeError", m.py().get_type::<EncodeError>())?;
    m.add("HEADER_BYTES", HEADER_BYTES)?;
    m.add("MAX_BODY_BYTES", MAX_BODY_BYTES)?;
    m.add_function(wrap_pyfunction!(decode, m)?)?;
    m.add_function(wrap_pyfunction!(encode, m)?)?;
    m.add_function(wrap_pyfunction!(message_types, m)?)?;
    m.add_function(wrap_pyfunction!(channels, m)?)?;
    m.add_function(wrap_pyfunction!(fixed_layouts, m)?)?;
    Ok(())
}
