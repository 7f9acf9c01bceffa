//! The raw channels of a recording: one MCAP channel per recorded cgfm channel, topic =
//! the channel name (`sensor/rgbd`), message encoding [`MESSAGE_ENCODING`], the schema id
//! and version in the channel metadata ([`META_SCHEMA_ID`], [`META_SCHEMA_VERSION`]).
//!
//! - Variable messages are recorded as their envelope bytes, exactly as they travelled
//!   (schema encoding [`ENVELOPE_ENCODING`]).
//! - Fixed-layout payloads (`sensor/rgbd`, `map/occupancy`) are recorded packed (schema
//!   encoding [`PACKED_ENCODING`]): the header's fields little-endian in declaration order,
//!   then only the meaningful pixels or cells. [`pack_frame`] / [`unpack_frame`] and
//!   [`pack_grid`] / [`unpack_grid`] are exact inverses; unpacking is total.

use cgfm_wire::field::FieldFrame;
use cgfm_wire::graph::GraphDeltaBatch;
use cgfm_wire::map::{MAX_CELLS_X, MAX_CELLS_Y, OCCUPANCY, OccupancyGrid, OccupancyHeader};
use cgfm_wire::nav::{NavAction, NavDestination, NavStatus};
use cgfm_wire::perception::DetectionBatch;
use cgfm_wire::reason::{Decision, Verdict};
use cgfm_wire::sensor::{Intrinsics, MAX_HEIGHT, MAX_WIDTH, Odometry, RGBD, RgbdFrame, RgbdHeader};
use cgfm_wire::task::{Goal, GoalQueryMessage, SubtaskResult};
use cgfm_wire::{Channel, FixedPayload, Message};

/// Message encoding of every raw channel: the cgfm wire format.
pub const MESSAGE_ENCODING: &str = "cgfm";
/// Schema encoding of enveloped messages (docs/bus.md, encodings).
pub const ENVELOPE_ENCODING: &str = "cgfm-envelope";
/// Schema encoding of packed fixed-layout payloads.
pub const PACKED_ENCODING: &str = "cgfm-packed";
pub const META_SCHEMA_ID: &str = "cgfm.schema_id";
pub const META_SCHEMA_VERSION: &str = "cgfm.schema_version";

/// What a raw channel carries, as its MCAP schema says it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct RawSchema {
    pub channel: Channel,
    /// `cgfm.task.Goal`, or a fixed layout's `TYPE_NAME` (`cgfm.sensor.RgbdFrame.v1`).
    pub name: &'static str,
    /// [`ENVELOPE_ENCODING`] or [`PACKED_ENCODING`].
    pub encoding: &'static str,
    /// The envelope's schema id; 0 for packed payloads.
    pub schema_id: u16,
    /// The envelope's schema version, or the layout's `.vN`.
    pub version: u16,
}

impl RawSchema {
    const fn message<M: Message>(name: &'static str) -> Self {
        Self {
            channel: M::CHANNEL,
            name,
            encoding: ENVELOPE_ENCODING,
            schema_id: M::SCHEMA_ID,
            version: M::VERSION,
        }
    }

    const fn packed<P: FixedPayload>() -> Self {
        Self {
            channel: P::CHANNEL,
            name: P::TYPE_NAME,
            encoding: PACKED_ENCODING,
            schema_id: 0,
            version: 1,
        }
    }

    /// The schema record's data: what a reader needs to know to decode the bytes.
    pub fn description(&self) -> String {
        if self.encoding == ENVELOPE_ENCODING {
            format!(
                "{}: cgfm envelope (magic CGFM, schema id {} and version {} as u16 LE, body \
                 length u32 LE) and a bincode 2 body (docs/bus.md)",
                self.name, self.schema_id, self.version
            )
        } else {
            format!(
                "{}: the header's fields little-endian in declaration order, then the \
                 meaningful pixels or cells only (cgfm-record's raw.rs)",
                self.name
            )
        }
    }
}

/// Every channel a recorder can record, in the order `--all` lists them.
pub const RECORDABLE: &[RawSchema] = &[
    RawSchema::message::<Goal>("cgfm.task.Goal"),
    RawSchema::message::<GoalQueryMessage>("cgfm.task.GoalQueryMessage"),
    RawSchema::message::<SubtaskResult>("cgfm.task.SubtaskResult"),
    RawSchema::packed::<RgbdFrame>(),
    RawSchema::message::<Odometry>("cgfm.sensor.Odometry"),
    RawSchema::message::<DetectionBatch>("cgfm.perception.DetectionBatch"),
    RawSchema::packed::<OccupancyGrid>(),
    RawSchema::message::<GraphDeltaBatch>("cgfm.graph.GraphDeltaBatch"),
    RawSchema::message::<FieldFrame>("cgfm.field.FieldFrame"),
    RawSchema::message::<NavDestination>("cgfm.nav.NavDestination"),
    RawSchema::message::<NavStatus>("cgfm.nav.NavStatus"),
    RawSchema::message::<NavAction>("cgfm.nav.NavAction"),
    RawSchema::message::<Verdict>("cgfm.reason.Verdict"),
    RawSchema::message::<Decision>("cgfm.reason.Decision"),
];

/// The channels a replay publishes: the robot's inputs (what the simulator or the
/// robot's drivers publish).
pub const REPLAYABLE: &[Channel] = &[
    Goal::CHANNEL,
    DetectionBatch::CHANNEL,
    Odometry::CHANNEL,
    RgbdFrame::CHANNEL,
];

/// The raw schema of the channel named `name`.
pub fn schema_named(name: &str) -> Result<RawSchema, crate::RecordError> {
    RECORDABLE
        .iter()
        .find(|s| s.channel.name == name)
        .copied()
        .ok_or_else(|| crate::RecordError::UnknownChannel(name.to_owned()))
}

/// `a, b, c`: every recordable channel's name.
pub fn known_names() -> String {
    RECORDABLE
        .iter()
        .map(|s| s.channel.name)
        .collect::<Vec<_>>()
        .join(", ")
}

/// Channels from a `a,b,c` list; empty entries are skipped, unknown names refused.
pub fn parse_channel_list(list: &str) -> Result<Vec<Channel>, crate::RecordError> {
    list.split(',')
        .map(str::trim)
        .filter(|name| !name.is_empty())
        .map(|name| schema_named(name).map(|s| s.channel))
        .collect()
}

const FRAME_HEADER_BYTES: usize = 8 + 8 + 3 * 8 + 4 * 8 + 4 * 8 + 4 + 4 + 8;
const GRID_HEADER_BYTES: usize = 8 + 8 + 3 * 8 + 4 + 4;

/// `sensor/rgbd` packed: header, then `3·w·h` RGB bytes, then `w·h` depths as f32 LE.
pub fn pack_frame(frame: &RgbdFrame) -> Vec<u8> {
    let h = &frame.header;
    let (rgb, depth) = (frame.rgb_used(), frame.depth_used_m());
    let mut bytes = Vec::with_capacity(FRAME_HEADER_BYTES + rgb.len() + 4 * depth.len());
    bytes.extend_from_slice(&h.seq.to_le_bytes());
    bytes.extend_from_slice(&h.stamp_ns.to_le_bytes());
    for v in h
        .t_world_camera_xyz_m
        .iter()
        .chain(&h.t_world_camera_quat_xyzw)
        .chain(&[
            h.intrinsics.fx,
            h.intrinsics.fy,
            h.intrinsics.cx,
            h.intrinsics.cy,
        ])
    {
        bytes.extend_from_slice(&v.to_le_bytes());
    }
    bytes.extend_from_slice(&h.width.to_le_bytes());
    bytes.extend_from_slice(&h.height.to_le_bytes());
    bytes.extend_from_slice(&h.pixel_checksum.to_le_bytes());
    bytes.extend_from_slice(rgb);
    for d in depth {
        bytes.extend_from_slice(&d.to_le_bytes());
    }
    bytes
}

/// Reads little-endian fields off the front of a byte slice.
struct Fields<'a>(&'a [u8]);

impl Fields<'_> {
    fn take<const N: usize>(&mut self) -> Result<[u8; N], String> {
        let Some((head, rest)) = self.0.split_first_chunk::<N>() else {
            return Err(format!("{} bytes left, {N} needed", self.0.len()));
        };
        self.0 = rest;
        Ok(*head)
    }
    fn u64(&mut self) -> Result<u64, String> {
        self.take().map(u64::from_le_bytes)
    }
    fn u32(&mut self) -> Result<u32, String> {
        self.take().map(u32::from_le_bytes)
    }
    fn f64(&mut self) -> Result<f64, String> {
        self.take().map(f64::from_le_bytes)
    }
}

/// The header of a packed frame, checked against the length of the pixels after it.
pub fn unpack_frame_header(bytes: &[u8]) -> Result<(RgbdHeader, &[u8]), String> {
    let mut f = Fields(bytes);
    let seq = f.u64()?;
    let stamp_ns = f.u64()?;
    let t_world_camera_xyz_m = [f.f64()?, f.f64()?, f.f64()?];
    let t_world_camera_quat_xyzw = [f.f64()?, f.f64()?, f.f64()?, f.f64()?];
    let intrinsics = Intrinsics {
        fx: f.f64()?,
        fy: f.f64()?,
        cx: f.f64()?,
        cy: f.f64()?,
    };
    let width = f.u32()?;
    let height = f.u32()?;
    let pixel_checksum = f.u64()?;
    if width == 0 || height == 0 || width > MAX_WIDTH || height > MAX_HEIGHT {
        return Err(format!(
            "frame size {width}x{height} outside 1..={MAX_WIDTH} x 1..={MAX_HEIGHT}"
        ));
    }
    let pixels = (width * height) as usize;
    if f.0.len() != 7 * pixels {
        return Err(format!(
            "{width}x{height} frame needs {} pixel bytes, record has {}",
            7 * pixels,
            f.0.len()
        ));
    }
    let header = RgbdHeader {
        seq,
        stamp_ns,
        t_world_camera_xyz_m,
        t_world_camera_quat_xyzw,
        intrinsics,
        width,
        height,
        pixel_checksum,
    };
    Ok((header, f.0))
}

/// Writes a packed frame into `frame` (e.g. a loaned sample); the inverse of [`pack_frame`].
pub fn unpack_frame(bytes: &[u8], frame: &mut RgbdFrame) -> Result<(), String> {
    let (header, pixels) = unpack_frame_header(bytes)?;
    frame.header = header;
    let (rgb, depth) = pixels.split_at(frame.rgb_used().len());
    frame.rgb_used_mut().copy_from_slice(rgb);
    for (d, b) in frame
        .depth_used_m_mut()
        .iter_mut()
        .zip(depth.chunks_exact(4))
    {
        *d = f32::from_le_bytes([b[0], b[1], b[2], b[3]]);
    }
    Ok(())
}

/// `map/occupancy` packed: header, then `w·h` cell bytes.
pub fn pack_grid(grid: &OccupancyGrid) -> Vec<u8> {
    let h = &grid.header;
    let cells = grid.cells_used();
    let mut bytes = Vec::with_capacity(GRID_HEADER_BYTES + cells.len());
    bytes.extend_from_slice(&h.seq.to_le_bytes());
    bytes.extend_from_slice(&h.stamp_ns.to_le_bytes());
    for v in [h.origin_x_m, h.origin_y_m, h.resolution_m] {
        bytes.extend_from_slice(&v.to_le_bytes());
    }
    bytes.extend_from_slice(&h.width.to_le_bytes());
    bytes.extend_from_slice(&h.height.to_le_bytes());
    bytes.extend_from_slice(cells);
    bytes
}

/// The header and cells of a packed grid; the inverse of [`pack_grid`].
pub fn unpack_grid(bytes: &[u8]) -> Result<(OccupancyHeader, &[u8]), String> {
    let mut f = Fields(bytes);
    let header = OccupancyHeader {
        seq: f.u64()?,
        stamp_ns: f.u64()?,
        origin_x_m: f.f64()?,
        origin_y_m: f.f64()?,
        resolution_m: f.f64()?,
        width: f.u32()?,
        height: f.u32()?,
    };
    let (width, height) = (header.width, header.height);
    if width == 0 || height == 0 || width > MAX_CELLS_X || height > MAX_CELLS_Y {
        return Err(format!(
            "grid size {width}x{height} outside 1..={MAX_CELLS_X} x 1..={MAX_CELLS_Y}"
        ));
    }
    let cells = (width * height) as usize;
    if f.0.len() != cells {
        return Err(format!(
            "{width}x{height} grid needs {cells} cell bytes, record has {}",
            f.0.len()
        ));
    }
    Ok((header, f.0))
}

/// Whether `channel` is one of the fixed-layout channels recorded packed.
pub fn is_packed(channel: Channel) -> bool {
    channel == RGBD || channel == OCCUPANCY
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn packed_frames_come_back_bit_for_bit_and_bad_lengths_are_refused() {
        // The frame (2.1 MiB) does not fit a test thread's default stack.
        std::thread::Builder::new()
            .stack_size(64 << 20)
            .spawn(|| {
                let mut frame = Box::new(RgbdFrame {
                    header: RgbdHeader::default(),
                    rgb: [0; 3 * cgfm_wire::sensor::MAX_PIXELS],
                    depth_m: [0.0; cgfm_wire::sensor::MAX_PIXELS],
                });
                frame.header.seq = 7;
                frame.header.width = 4;
                frame.header.height = 3;
                frame.header.t_world_camera_quat_xyzw = [0.0, 0.0, 0.6, 0.8];
                frame.header.intrinsics.fx = 1.25;
                for (i, b) in frame.rgb_used_mut().iter_mut().enumerate() {
                    *b = i as u8;
                }
                for (i, d) in frame.depth_used_m_mut().iter_mut().enumerate() {
                    *d = i as f32 * 0.5;
                }
                frame.seal();
                let bytes = pack_frame(&frame);
                let mut back = Box::new(RgbdFrame {
                    header: RgbdHeader::default(),
                    rgb: [0; 3 * cgfm_wire::sensor::MAX_PIXELS],
                    depth_m: [0.0; cgfm_wire::sensor::MAX_PIXELS],
                });
                unpack_frame(&bytes, &mut back).expect("unpacks");
                assert_eq!(back.header, frame.header);
                assert_eq!(back.validate(), Ok(()));
                assert_eq!(pack_frame(&back), bytes);
                for cut in [0, 10, bytes.len() - 1] {
                    assert!(unpack_frame(&bytes[..cut], &mut back).is_err(), "cut {cut}");
                }
            })
            .expect("spawn")
            .join()
            .expect("test thread");
    }

    #[test]
    fn channel_lists_name_what_is_unknown() {
        let channels = parse_channel_list("sensor/rgbd, task/goal,").expect("known names");
        assert_eq!(channels, vec![RGBD, Goal::CHANNEL]);
        let error = parse_channel_list("sensor/rgbd,sensor/lidar").expect_err("unknown");
        assert!(error.to_string().contains("sensor/lidar"), "{error}");
    }
}
