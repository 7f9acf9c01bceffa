//! What travels on the Zenoh link, and the checks on arrival. Pure: bytes in, bytes or a
//! refusal out.
//!
//! - **Payload.** An envelope channel's bytes exactly as the local bus had them. The two
//!   zero-copy layouts are packed (only the meaningful pixels or cells, little-endian):
//!   [`encode_grid`] / [`decode_grid`], [`encode_frame`] / [`decode_frame`].
//! - **Attachment** (20 bytes): `CB`, link format version (u8), payload kind (u8), the
//!   sender's epoch (u64, new per bridge process) and the route's sequence number (u64,
//!   from 0 per epoch). A receiver detects gaps with it ([`SeqTracker`]).

use cgfm_wire::envelope::{DecodeError, peek_header};
use cgfm_wire::map::{MAX_CELLS_X, MAX_CELLS_Y, OccupancyGrid, OccupancyHeader};
use cgfm_wire::sensor::{Intrinsics, MAX_HEIGHT, MAX_WIDTH, RgbdFrame, RgbdHeader};

use crate::channels::Payload;

/// Version of the attachment and packing formats below.
pub const LINK_VERSION: u8 = 1;
const ATTACHMENT_MAGIC: [u8; 2] = *b"CB";
pub const ATTACHMENT_BYTES: usize = 20;

/// Why bytes from the link were refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Refusal {
    #[error("no bridge attachment")]
    NoAttachment,
    #[error("bad bridge attachment: {0}")]
    BadAttachment(String),
    #[error("payload kind {found} where {expected} was expected")]
    WrongKind { expected: u8, found: u8 },
    #[error("envelope: {0}")]
    Envelope(#[from] DecodeError),
    #[error("packed {what}: {reason}")]
    Packed { what: &'static str, reason: String },
}

fn kind_code(payload: Payload) -> u8 {
    match payload {
        Payload::Envelope { .. } => 0,
        Payload::Grid => 1,
        Payload::Frame => 2,
    }
}

/// The bridge's header for one sample.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Attachment {
    pub kind: u8,
    pub epoch: u64,
    pub seq: u64,
}

impl Attachment {
    pub fn new(payload: Payload, epoch: u64, seq: u64) -> Self {
        Self {
            kind: kind_code(payload),
            epoch,
            seq,
        }
    }

    pub fn encode(&self) -> [u8; ATTACHMENT_BYTES] {
        let mut bytes = [0u8; ATTACHMENT_BYTES];
        bytes[..2].copy_from_slice(&ATTACHMENT_MAGIC);
        bytes[2] = LINK_VERSION;
        bytes[3] = self.kind;
        bytes[4..12].copy_from_slice(&self.epoch.to_le_bytes());
        bytes[12..20].copy_from_slice(&self.seq.to_le_bytes());
        bytes
    }

    pub fn decode(bytes: &[u8]) -> Result<Self, Refusal> {
        let Ok(bytes) = <&[u8; ATTACHMENT_BYTES]>::try_from(bytes) else {
            return Err(Refusal::BadAttachment(format!(
                "{} bytes, expected {ATTACHMENT_BYTES}",
                bytes.len()
            )));
        };
        if bytes[..2] != ATTACHMENT_MAGIC {
            return Err(Refusal::BadAttachment("bad magic".into()));
        }
        if bytes[2] != LINK_VERSION {
            return Err(Refusal::BadAttachment(format!(
                "link format version {}, this bridge speaks {LINK_VERSION}",
                bytes[2]
            )));
        }
        let mut epoch = [0u8; 8];
        epoch.copy_from_slice(&bytes[4..12]);
        let mut seq = [0u8; 8];
        seq.copy_from_slice(&bytes[12..20]);
        Ok(Self {
            kind: bytes[3],
            epoch: u64::from_le_bytes(epoch),
            seq: u64::from_le_bytes(seq),
        })
    }

    /// Refuses an attachment whose payload kind is not the route's.
    pub fn expect_kind(&self, payload: Payload) -> Result<(), Refusal> {
        let expected = kind_code(payload);
        if self.kind == expected {
            Ok(())
        } else {
            Err(Refusal::WrongKind {
                expected,
                found: self.kind,
            })
        }
    }
}

/// Checks envelope bytes for the schema id and version the route expects (and magic and
/// length); the body is not decoded — the reading stage does that, as on one host.
pub fn check_envelope(bytes: &[u8], schema_id: u16, version: u16) -> Result<(), Refusal> {
    let header = peek_header(bytes)?;
    if header.schema_id != schema_id {
        return Err(DecodeError::WrongSchema {
            expected: schema_id,
            found: header.schema_id,
        }
        .into());
    }
    if header.version != version {
        return Err(DecodeError::WrongVersion {
            schema_id,
            expected: version,
            found: header.version,
        }
        .into());
    }
    Ok(())
}

/// What [`SeqTracker::observe`] saw.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Arrival {
    /// The next in sequence (or the first from this sender).
    InOrder,
    /// A new sender epoch (the remote bridge restarted): counting starts again.
    NewEpoch,
    /// `missing` samples never arrived before this one.
    Gap { missing: u64 },
    /// Not newer than what already arrived (duplicate or reordered); dropped.
    Stale,
}

/// Per-route sequence check.
#[derive(Clone, Debug, Default)]
pub struct SeqTracker {
    last: Option<(u64, u64)>,
}

impl SeqTracker {
    pub fn observe(&mut self, attachment: &Attachment) -> Arrival {
        let Attachment { epoch, seq, .. } = *attachment;
        let arrival = match self.last {
            None => Arrival::InOrder,
            Some((last_epoch, _)) if last_epoch != epoch => Arrival::NewEpoch,
            Some((_, last)) if seq <= last => return Arrival::Stale,
            Some((_, last)) if seq == last + 1 => Arrival::InOrder,
            Some((_, last)) => Arrival::Gap {
                missing: seq - last - 1,
            },
        };
        self.last = Some((epoch, seq));
        arrival
    }
}

fn put_u32(out: &mut Vec<u8>, v: u32) {
    out.extend_from_slice(&v.to_le_bytes());
}
fn put_u64(out: &mut Vec<u8>, v: u64) {
    out.extend_from_slice(&v.to_le_bytes());
}
fn put_f64(out: &mut Vec<u8>, v: f64) {
    out.extend_from_slice(&v.to_le_bytes());
}

/// Reads little-endian fields from a byte slice; running short is an error.
struct Reader<'a> {
    bytes: &'a [u8],
    what: &'static str,
}

impl<'a> Reader<'a> {
    fn take(&mut self, n: usize) -> Result<&'a [u8], Refusal> {
        if self.bytes.len() < n {
            return Err(Refusal::Packed {
                what: self.what,
                reason: format!(
                    "truncated: needed {n} more bytes, {} left",
                    self.bytes.len()
                ),
            });
        }
        let (head, tail) = self.bytes.split_at(n);
        self.bytes = tail;
        Ok(head)
    }
    fn array<const N: usize>(&mut self) -> Result<[u8; N], Refusal> {
        let mut out = [0u8; N];
        out.copy_from_slice(self.take(N)?);
        Ok(out)
    }
    fn u32(&mut self) -> Result<u32, Refusal> {
        Ok(u32::from_le_bytes(self.array()?))
    }
    fn u64(&mut self) -> Result<u64, Refusal> {
        Ok(u64::from_le_bytes(self.array()?))
    }
    fn f64(&mut self) -> Result<f64, Refusal> {
        Ok(f64::from_le_bytes(self.array()?))
    }
}

fn packed(what: &'static str, reason: impl Into<String>) -> Refusal {
    Refusal::Packed {
        what,
        reason: reason.into(),
    }
}

const GRID_MAGIC: [u8; 4] = *b"CGFG";
const FRAME_MAGIC: [u8; 4] = *b"CGFR";

/// `map/occupancy` packed: magic, header fields, then `width × height` cell bytes.
pub fn encode_grid(grid: &OccupancyGrid) -> Vec<u8> {
    let h = grid.header;
    let cells = grid.cells_used();
    let mut out = Vec::with_capacity(52 + cells.len());
    out.extend_from_slice(&GRID_MAGIC);
    put_u64(&mut out, h.seq);
    put_u64(&mut out, h.stamp_ns);
    put_f64(&mut out, h.origin_x_m);
    put_f64(&mut out, h.origin_y_m);
    put_f64(&mut out, h.resolution_m);
    put_u32(&mut out, h.width);
    put_u32(&mut out, h.height);
    out.extend_from_slice(cells);
    out
}

/// A packed grid, checked: sizes in range and equal to the bytes present, finite
/// positive resolution, valid cell bytes.
#[derive(Debug)]
pub struct PackedGrid<'a> {
    pub header: OccupancyHeader,
    pub cells: &'a [u8],
}

impl PackedGrid<'_> {
    /// Writes the grid into a (zero-filled, loaned) sample.
    pub fn write_into(&self, grid: &mut OccupancyGrid) {
        grid.header = self.header;
        grid.cells[..self.cells.len()].copy_from_slice(self.cells);
    }
}

pub fn decode_grid(bytes: &[u8]) -> Result<PackedGrid<'_>, Refusal> {
    const WHAT: &str = "grid";
    let mut r = Reader { bytes, what: WHAT };
    if r.array::<4>()? != GRID_MAGIC {
        return Err(packed(WHAT, "bad magic"));
    }
    let header = OccupancyHeader {
        seq: r.u64()?,
        stamp_ns: r.u64()?,
        origin_x_m: r.f64()?,
        origin_y_m: r.f64()?,
        resolution_m: r.f64()?,
        width: r.u32()?,
        height: r.u32()?,
    };
    let (w, h) = (header.width, header.height);
    if w == 0 || h == 0 || w > MAX_CELLS_X || h > MAX_CELLS_Y {
        return Err(packed(
            WHAT,
            format!("size {w}x{h} outside 1..={MAX_CELLS_X} x 1..={MAX_CELLS_Y}"),
        ));
    }
    if !(header.resolution_m.is_finite() && header.resolution_m > 0.0) {
        return Err(packed(
            WHAT,
            format!("resolution {} m", header.resolution_m),
        ));
    }
    if !(header.origin_x_m.is_finite() && header.origin_y_m.is_finite()) {
        return Err(packed(WHAT, "origin is not finite"));
    }
    let n = w as usize * h as usize;
    let cells = r.take(n)?;
    if !r.bytes.is_empty() {
        return Err(packed(
            WHAT,
            format!("{} trailing bytes after {w}x{h} cells", r.bytes.len()),
        ));
    }
    if let Some((index, byte)) = cells
        .iter()
        .enumerate()
        .find(|(_, b)| cgfm_wire::map::decode_cell(**b).is_err())
    {
        return Err(packed(
            WHAT,
            format!("cell {index}: invalid byte {byte:#04x}"),
        ));
    }
    Ok(PackedGrid { header, cells })
}

/// `sensor/rgbd` packed: magic, header fields, `3 × w × h` RGB bytes, `w × h` f32 depths.
pub fn encode_frame(frame: &RgbdFrame) -> Vec<u8> {
    let h = &frame.header;
    let rgb = frame.rgb_used();
    let depth = frame.depth_used_m();
    let mut out = Vec::with_capacity(124 + rgb.len() + 4 * depth.len());
    out.extend_from_slice(&FRAME_MAGIC);
    put_u64(&mut out, h.seq);
    put_u64(&mut out, h.stamp_ns);
    for v in h.t_world_camera_xyz_m {
        put_f64(&mut out, v);
    }
    for v in h.t_world_camera_quat_xyzw {
        put_f64(&mut out, v);
    }
    let k = h.intrinsics;
    for v in [k.fx, k.fy, k.cx, k.cy] {
        put_f64(&mut out, v);
    }
    put_u32(&mut out, h.width);
    put_u32(&mut out, h.height);
    put_u64(&mut out, h.pixel_checksum);
    out.extend_from_slice(rgb);
    for d in depth {
        out.extend_from_slice(&d.to_le_bytes());
    }
    out
}

/// A packed frame, checked for sizes and length; the pixel checksum and quaternion are
/// checked by [`RgbdFrame::validate`] after [`PackedFrame::write_into`].
#[derive(Debug)]
pub struct PackedFrame<'a> {
    pub header: RgbdHeader,
    pub rgb: &'a [u8],
    pub depth_le: &'a [u8],
}

impl PackedFrame<'_> {
    /// Writes the frame into a (zero-filled, loaned) sample.
    pub fn write_into(&self, frame: &mut RgbdFrame) {
        frame.header = self.header;
        frame.rgb[..self.rgb.len()].copy_from_slice(self.rgb);
        for (d, bytes) in frame.depth_m.iter_mut().zip(self.depth_le.chunks_exact(4)) {
            *d = f32::from_le_bytes([bytes[0], bytes[1], bytes[2], bytes[3]]);
        }
    }

    /// FNV-1a 64 as `RgbdFrame::pixel_checksum` computes it, over the packed bytes
    /// (depth is little-endian there too), so a frame is checked before it is published.
    pub fn checksum(&self) -> u64 {
        const OFFSET: u64 = 0xcbf2_9ce4_8422_2325;
        const PRIME: u64 = 0x0000_0100_0000_01b3;
        let mut hash = OFFSET;
        let parts: [&[u8]; 4] = [
            &self.header.width.to_le_bytes(),
            &self.header.height.to_le_bytes(),
            self.rgb,
            self.depth_le,
        ];
        for byte in parts.iter().flat_map(|p| p.iter()) {
            hash ^= u64::from(*byte);
            hash = hash.wrapping_mul(PRIME);
        }
        hash
    }
}

pub fn decode_frame(bytes: &[u8]) -> Result<PackedFrame<'_>, Refusal> {
    const WHAT: &str = "frame";
    let mut r = Reader { bytes, what: WHAT };
    if r.array::<4>()? != FRAME_MAGIC {
        return Err(packed(WHAT, "bad magic"));
    }
    let seq = r.u64()?;
    let stamp_ns = r.u64()?;
    let xyz = [r.f64()?, r.f64()?, r.f64()?];
    let quat = [r.f64()?, r.f64()?, r.f64()?, r.f64()?];
    let intrinsics = Intrinsics {
        fx: r.f64()?,
        fy: r.f64()?,
        cx: r.f64()?,
        cy: r.f64()?,
    };
    let (width, height) = (r.u32()?, r.u32()?);
    let pixel_checksum = r.u64()?;
    if width == 0 || height == 0 || width > MAX_WIDTH || height > MAX_HEIGHT {
        return Err(packed(
            WHAT,
            format!("size {width}x{height} outside 1..={MAX_WIDTH} x 1..={MAX_HEIGHT}"),
        ));
    }
    if !xyz.iter().chain(&quat).all(|v| v.is_finite()) {
        return Err(packed(WHAT, "pose is not finite"));
    }
    let norm = quat.iter().map(|q| q * q).sum::<f64>().sqrt();
    if (norm - 1.0).abs() >= 1e-6 {
        return Err(packed(WHAT, format!("rotation quaternion norm {norm}")));
    }
    let n = width as usize * height as usize;
    let rgb = r.take(3 * n)?;
    let depth_le = r.take(4 * n)?;
    if !r.bytes.is_empty() {
        return Err(packed(
            WHAT,
            format!(
                "{} trailing bytes after {width}x{height} pixels",
                r.bytes.len()
            ),
        ));
    }
    let frame = PackedFrame {
        header: RgbdHeader {
            seq,
            stamp_ns,
            t_world_camera_xyz_m: xyz,
            t_world_camera_quat_xyzw: quat,
            intrinsics,
            width,
            height,
            pixel_checksum,
        },
        rgb,
        depth_le,
    };
    if pixel_checksum != 0 && frame.checksum() != pixel_checksum {
        return Err(packed(
            WHAT,
            format!("pixel checksum mismatch (header {pixel_checksum:#x})"),
        ));
    }
    Ok(frame)
}

#[cfg(test)]
mod tests {
    use super::*;
    use cgfm_wire::nav::NavAction;
    use cgfm_wire::{Message, encode};

    /// Big zero-copy layouts do not fit a test thread's stack: build them on one that
    /// has room.
    fn on_big_stack(check: impl FnOnce() + Send + 'static) {
        std::thread::Builder::new()
            .stack_size(64 << 20)
            .spawn(check)
            .unwrap()
            .join()
            .unwrap();
    }

    fn grid(width: u32, height: u32) -> Box<OccupancyGrid> {
        let mut grid = Box::new(OccupancyGrid {
            header: OccupancyHeader {
                seq: 9,
                stamp_ns: 123,
                origin_x_m: -1.5,
                origin_y_m: 2.25,
                resolution_m: 0.05,
                width,
                height,
            },
            cells: [0; cgfm_wire::map::MAX_CELLS],
        });
        for (i, cell) in grid.cells[..(width * height) as usize]
            .iter_mut()
            .enumerate()
        {
            *cell = [0u8, 1, 2, 0x81, 0x82][i % 5];
        }
        grid
    }

    fn frame(width: u32, height: u32) -> Box<RgbdFrame> {
        let mut frame = Box::new(RgbdFrame {
            header: RgbdHeader {
                seq: 4,
                stamp_ns: 77,
                t_world_camera_xyz_m: [1.0, 2.0, 0.5],
                t_world_camera_quat_xyzw: [0.0, 0.0, 0.0, 1.0],
                intrinsics: Intrinsics {
                    fx: 100.0,
                    fy: 100.0,
                    cx: 2.0,
                    cy: 1.5,
                },
                width,
                height,
                pixel_checksum: 0,
            },
            rgb: [0; 3 * cgfm_wire::sensor::MAX_PIXELS],
            depth_m: [0.0; cgfm_wire::sensor::MAX_PIXELS],
        });
        for (i, v) in frame.rgb_used_mut().iter_mut().enumerate() {
            *v = (i * 7 % 251) as u8;
        }
        for (i, d) in frame.depth_used_m_mut().iter_mut().enumerate() {
            *d = 0.5 + i as f32 * 0.25;
        }
        frame.seal();
        frame
    }

    #[test]
    fn grids_round_trip_bit_for_bit_and_lying_ones_are_refused() {
        on_big_stack(|| {
            let original = grid(7, 5);
            let bytes = encode_grid(&original);
            assert_eq!(bytes.len(), 52 + 35);
            let packed = decode_grid(&bytes).unwrap();
            let mut copy = grid(1, 1);
            copy.cells.fill(0);
            packed.write_into(&mut copy);
            assert_eq!(copy.header, original.header);
            assert_eq!(copy.cells[..], original.cells[..]);

            assert!(decode_grid(&bytes[..bytes.len() - 1]).is_err(), "truncated");
            let mut longer = bytes.clone();
            longer.push(0);
            assert!(decode_grid(&longer).is_err(), "trailing");
            let mut lying = bytes.clone();
            lying[48..52].copy_from_slice(&6u32.to_le_bytes()); // height 6: more cells than sent
            assert!(decode_grid(&lying).is_err(), "size that lies");
            let mut bad_cell = bytes.clone();
            bad_cell[52] = 0x44;
            assert!(decode_grid(&bad_cell).is_err(), "invalid cell byte");
            let mut nan = bytes;
            nan[36..44].copy_from_slice(&f64::NAN.to_le_bytes());
            assert!(decode_grid(&nan).is_err(), "NaN resolution");
        });
    }

    #[test]
    fn frames_round_trip_bit_for_bit_and_damaged_ones_are_refused() {
        on_big_stack(|| {
            let original = frame(4, 3);
            let bytes = encode_frame(&original);
            let packed = decode_frame(&bytes).unwrap();
            assert_eq!(packed.checksum(), original.pixel_checksum());
            let mut copy = frame(1, 1);
            packed.write_into(&mut copy);
            assert_eq!(copy.header, original.header);
            assert_eq!(copy.rgb_used(), original.rgb_used());
            assert_eq!(copy.depth_used_m(), original.depth_used_m());
            copy.validate().unwrap();

            assert!(
                decode_frame(&bytes[..bytes.len() - 4]).is_err(),
                "truncated"
            );
            let mut flipped = bytes.clone();
            let last = flipped.len() - 1;
            flipped[last] ^= 1;
            assert!(
                decode_frame(&flipped)
                    .unwrap_err()
                    .to_string()
                    .contains("checksum")
            );
            let mut lying = bytes;
            lying[108..112].copy_from_slice(&5u32.to_le_bytes()); // width 5
            assert!(decode_frame(&lying).is_err(), "size that lies");
        });
    }

    #[test]
    fn attachments_round_trip_and_refuse_garbage() {
        let a = Attachment::new(Payload::Grid, 0xdead_beef, 42);
        assert_eq!(Attachment::decode(&a.encode()).unwrap(), a);
        assert!(Attachment::decode(&a.encode()[..19]).is_err());
        let mut bad = a.encode();
        bad[2] = 9;
        assert!(
            matches!(Attachment::decode(&bad), Err(Refusal::BadAttachment(m)) if m.contains("version 9"))
        );
        bad = a.encode();
        bad[0] = b'X';
        assert!(Attachment::decode(&bad).is_err());
        assert!(a.expect_kind(Payload::Grid).is_ok());
        assert!(a.expect_kind(Payload::Frame).is_err());
    }

    #[test]
    fn sequence_tracking_reports_gaps_stale_and_restarts() {
        let mut t = SeqTracker::default();
        let at = |epoch, seq| Attachment {
            kind: 0,
            epoch,
            seq,
        };
        assert_eq!(t.observe(&at(1, 5)), Arrival::InOrder);
        assert_eq!(t.observe(&at(1, 6)), Arrival::InOrder);
        assert_eq!(t.observe(&at(1, 9)), Arrival::Gap { missing: 2 });
        assert_eq!(t.observe(&at(1, 9)), Arrival::Stale);
        assert_eq!(t.observe(&at(1, 3)), Arrival::Stale);
        assert_eq!(t.observe(&at(2, 0)), Arrival::NewEpoch);
        assert_eq!(t.observe(&at(2, 1)), Arrival::InOrder);
    }

    #[test]
    fn envelopes_are_checked_for_schema_and_version() {
        let action = NavAction {
            seq: 3,
            frame_seq: 7,
            action: cgfm_wire::nav::Action::TurnLeft,
        };
        let bytes = encode(&action).unwrap();
        let (id, v) = (NavAction::SCHEMA_ID, NavAction::VERSION);
        assert!(check_envelope(&bytes, id, v).is_ok());
        assert!(matches!(
            check_envelope(&bytes, id, v + 1),
            Err(Refusal::Envelope(DecodeError::WrongVersion { .. }))
        ));
        assert!(matches!(
            check_envelope(&bytes, id + 1, v),
            Err(Refusal::Envelope(DecodeError::WrongSchema { .. }))
        ));
        assert!(check_envelope(&bytes[..bytes.len() - 1], id, v).is_err());
        assert!(check_envelope(&bytes[..5], id, v).is_err());
    }
}
