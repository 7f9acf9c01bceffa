//! ROS 2 messages as CDR (XCDR1, little-endian, the encapsulation `00 01 00 00` that
//! ROS 2's DDS and Zenoh middlewares put first): a small writer and reader, and the
//! translations between cgfm channels and standard messages. Pure: no I/O.
//!
//! Alignment follows the CDR rule: a primitive of size n starts at a multiple of n
//! (at most 8) counted from the first byte after the encapsulation header. Strings are a
//! u32 length that counts the terminating NUL, the bytes, the NUL; sequences a u32
//! element count, then the elements.

use cgfm_wire::map::{CellState, OccupancyGrid, decode_cell};
use cgfm_wire::nav::{Action, NavAction};

mod sensor;
pub mod type_hash;
mod visual;

pub use sensor::{
    CameraInfo, Image, MAX_IMAGE_SIDE_PX, Odometry, PixelFormat, encode_camera_info, encode_image,
    encode_odometry,
};
pub use visual::{
    Marker, MarkerAction, MarkerKind, decode_marker_array, decode_path, encode_marker_array,
    encode_path,
};

/// CDR little-endian encapsulation (representation id 0x0001, options 0).
pub const ENCAPSULATION_LE: [u8; 4] = [0x00, 0x01, 0x00, 0x00];

/// Why CDR bytes could not be read.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CdrError {
    #[error("CDR truncated: {what} needs {needed} bytes at offset {offset}, {len} in total")]
    Truncated {
        what: &'static str,
        needed: usize,
        offset: usize,
        len: usize,
    },
    #[error("unsupported CDR encapsulation {0:02x?} (only little-endian plain CDR 00 01)")]
    Encapsulation([u8; 4]),
    #[error("{what}: {reason}")]
    Invalid { what: &'static str, reason: String },
    #[error("{0} trailing bytes after the message")]
    Trailing(usize),
    #[error("image encoding `{0}` is not one of rgb8, bgr8, 16UC1 (mm), 32FC1 (m)")]
    UnknownEncoding(String),
}

/// Why a ROS 2 message was not translated (into the local bus or out to ROS 2).
#[derive(Debug, thiserror::Error)]
pub enum RosRefusal {
    #[error(transparent)]
    Cdr(#[from] CdrError),
    #[error("goal: {0}")]
    Goal(#[from] cgfm_wire::task::GoalError),
    #[error("{0}")]
    Unusable(String),
}

/// Writes one CDR message.
pub struct CdrWriter {
    bytes: Vec<u8>,
}

impl Default for CdrWriter {
    fn default() -> Self {
        Self::new()
    }
}

impl CdrWriter {
    pub fn new() -> Self {
        Self {
            bytes: ENCAPSULATION_LE.to_vec(),
        }
    }

    fn align(&mut self, n: usize) {
        while !(self.bytes.len() - ENCAPSULATION_LE.len()).is_multiple_of(n) {
            self.bytes.push(0);
        }
    }

    pub fn u8(&mut self, v: u8) {
        self.bytes.push(v);
    }
    pub fn bool(&mut self, v: bool) {
        self.bytes.push(u8::from(v));
    }
    pub fn i32(&mut self, v: i32) {
        self.align(4);
        self.bytes.extend_from_slice(&v.to_le_bytes());
    }
    pub fn u32(&mut self, v: u32) {
        self.align(4);
        self.bytes.extend_from_slice(&v.to_le_bytes());
    }
    pub fn f32(&mut self, v: f32) {
        self.align(4);
        self.bytes.extend_from_slice(&v.to_le_bytes());
    }
    pub fn f64(&mut self, v: f64) {
        self.align(8);
        self.bytes.extend_from_slice(&v.to_le_bytes());
    }
    /// A fixed-size `float64[N]` array (no length prefix).
    pub fn f64_array(&mut self, values: &[f64]) {
        for v in values {
            self.f64(*v);
        }
    }
    /// A `float64[]` sequence.
    pub fn f64_sequence(&mut self, values: &[f64]) {
        self.u32(values.len() as u32);
        self.f64_array(values);
    }
    /// `std_msgs/msg/Header`.
    pub fn header(&mut self, stamp: Stamp, frame_id: &str) {
        self.i32(stamp.sec);
        self.u32(stamp.nanosec);
        self.string(frame_id);
    }
    /// A string shorter than 4 GiB (ROS strings are).
    pub fn string(&mut self, s: &str) {
        self.u32(s.len() as u32 + 1);
        self.bytes.extend_from_slice(s.as_bytes());
        self.bytes.push(0);
    }
    /// A `uint8[]` / `int8[]` sequence.
    pub fn byte_sequence(&mut self, data: &[u8]) {
        self.u32(data.len() as u32);
        self.bytes.extend_from_slice(data);
    }
    pub fn finish(self) -> Vec<u8> {
        self.bytes
    }
}

/// Reads one CDR message; every read is checked.
pub struct CdrReader<'a> {
    bytes: &'a [u8],
    at: usize,
}

impl<'a> CdrReader<'a> {
    pub fn new(bytes: &'a [u8]) -> Result<Self, CdrError> {
        let Some(header) = bytes.first_chunk::<4>() else {
            return Err(CdrError::Truncated {
                what: "encapsulation header",
                needed: 4,
                offset: 0,
                len: bytes.len(),
            });
        };
        // Options (bytes 2..4) are padding hints; the representation must be CDR_LE.
        if header[..2] != ENCAPSULATION_LE[..2] {
            return Err(CdrError::Encapsulation(*header));
        }
        Ok(Self { bytes, at: 4 })
    }

    fn take(&mut self, what: &'static str, n: usize, align: usize) -> Result<&'a [u8], CdrError> {
        let body = self.at - 4;
        let padded = self.at + (align - body % align) % align;
        let end = padded.checked_add(n).filter(|end| *end <= self.bytes.len());
        let Some(end) = end else {
            return Err(CdrError::Truncated {
                what,
                needed: n,
                offset: padded,
                len: self.bytes.len(),
            });
        };
        self.at = end;
        Ok(&self.bytes[padded..end])
    }

    fn array<const N: usize>(&mut self, what: &'static str) -> Result<[u8; N], CdrError> {
        let mut out = [0u8; N];
        out.copy_from_slice(self.take(what, N, N.min(8))?);
        Ok(out)
    }

    pub fn u8(&mut self, what: &'static str) -> Result<u8, CdrError> {
        Ok(self.take(what, 1, 1)?[0])
    }
    pub fn bool(&mut self, what: &'static str) -> Result<bool, CdrError> {
        match self.u8(what)? {
            0 => Ok(false),
            1 => Ok(true),
            other => Err(CdrError::Invalid {
                what,
                reason: format!("boolean byte {other}"),
            }),
        }
    }
    /// A fixed-size `float64[N]` array.
    pub fn f64_array<const N: usize>(&mut self, what: &'static str) -> Result<[f64; N], CdrError> {
        let mut out = [0.0; N];
        for v in &mut out {
            *v = self.f64(what)?;
        }
        Ok(out)
    }
    /// A `float64[]` sequence; its count is checked against the bytes left before
    /// anything is allocated, so a lying count cannot exhaust memory.
    pub fn f64_sequence(&mut self, what: &'static str) -> Result<Vec<f64>, CdrError> {
        let count = self.u32(what)? as usize;
        let left = self.bytes.len() - self.at;
        if count.saturating_mul(8) > left {
            return Err(CdrError::Truncated {
                what,
                needed: count.saturating_mul(8),
                offset: self.at,
                len: self.bytes.len(),
            });
        }
        (0..count).map(|_| self.f64(what)).collect()
    }
    /// `std_msgs/msg/Header`.
    pub fn header(&mut self) -> Result<(Stamp, String), CdrError> {
        let sec = self.i32("header.stamp.sec")?;
        let nanosec = self.u32("header.stamp.nanosec")?;
        let frame_id = self.string("header.frame_id")?;
        Ok((Stamp { sec, nanosec }, frame_id))
    }
    /// Bytes left to read: the bound for a sequence count before anything is allocated.
    pub fn remaining(&self) -> usize {
        self.bytes.len() - self.at
    }
    pub fn i32(&mut self, what: &'static str) -> Result<i32, CdrError> {
        Ok(i32::from_le_bytes(self.array(what)?))
    }
    pub fn u32(&mut self, what: &'static str) -> Result<u32, CdrError> {
        Ok(u32::from_le_bytes(self.array(what)?))
    }
    pub fn f32(&mut self, what: &'static str) -> Result<f32, CdrError> {
        Ok(f32::from_le_bytes(self.array(what)?))
    }
    pub fn f64(&mut self, what: &'static str) -> Result<f64, CdrError> {
        Ok(f64::from_le_bytes(self.array(what)?))
    }
    pub fn string(&mut self, what: &'static str) -> Result<String, CdrError> {
        let len = self.u32(what)? as usize;
        if len == 0 {
            return Err(CdrError::Invalid {
                what,
                reason: "string length 0 (the NUL terminator is counted)".into(),
            });
        }
        let raw = self.take(what, len, 1)?;
        let (text, nul) = raw.split_at(len - 1);
        if nul != [0] {
            return Err(CdrError::Invalid {
                what,
                reason: "string not NUL-terminated".into(),
            });
        }
        String::from_utf8(text.to_vec()).map_err(|_| CdrError::Invalid {
            what,
            reason: "string is not UTF-8".into(),
        })
    }
    pub fn byte_sequence(&mut self, what: &'static str) -> Result<&'a [u8], CdrError> {
        let len = self.u32(what)? as usize;
        self.take(what, len, 1)
    }
    /// The message must end here (up to 3 bytes of final padding are allowed).
    pub fn finish(self) -> Result<(), CdrError> {
        let rest = self.bytes.len() - self.at;
        if rest > 3 || self.bytes[self.at..].iter().any(|b| *b != 0) {
            return Err(CdrError::Trailing(rest));
        }
        Ok(())
    }
}

/// `geometry_msgs/msg/Twist`: linear (x, y, z) and angular (x, y, z).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Twist {
    pub linear: [f64; 3],
    pub angular: [f64; 3],
}

/// Metres per `MoveForward` and radians per turn (GOAT-Bench's action space, as
/// `cgfm_wire::nav::Action` documents).
const FORWARD_M: f64 = 0.25;
const TURN_RAD: f64 = std::f64::consts::PI / 6.0;

impl Twist {
    /// The velocity that performs `action` in `period_s` seconds (REP 103: x forward,
    /// z up, counter-clockwise positive). `Stop` is zero velocity.
    pub fn from_action(action: &NavAction, period_s: f64) -> Self {
        let mut twist = Twist::default();
        match action.action {
            Action::MoveForward => twist.linear[0] = FORWARD_M / period_s,
            Action::TurnLeft => twist.angular[2] = TURN_RAD / period_s,
            Action::TurnRight => twist.angular[2] = -TURN_RAD / period_s,
            Action::Stop => {}
        }
        twist
    }

    pub fn encode(&self) -> Vec<u8> {
        let mut w = CdrWriter::new();
        for v in self.linear.iter().chain(&self.angular) {
            w.f64(*v);
        }
        w.finish()
    }

    pub fn decode(bytes: &[u8]) -> Result<Self, CdrError> {
        let mut r = CdrReader::new(bytes)?;
        let mut values = [0.0; 6];
        for v in &mut values {
            *v = r.f64("Twist")?;
        }
        r.finish()?;
        if !values.iter().all(|v| v.is_finite()) {
            return Err(CdrError::Invalid {
                what: "Twist",
                reason: "non-finite velocity".into(),
            });
        }
        Ok(Twist {
            linear: [values[0], values[1], values[2]],
            angular: [values[3], values[4], values[5]],
        })
    }
}

/// `builtin_interfaces/msg/Time`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Stamp {
    pub sec: i32,
    pub nanosec: u32,
}

impl Stamp {
    /// From a nanosecond count (saturating at `i32::MAX` seconds, year 2038).
    pub fn from_ns(ns: u64) -> Self {
        Self {
            sec: (ns / 1_000_000_000).min(i32::MAX as u64) as i32,
            nanosec: (ns % 1_000_000_000) as u32,
        }
    }

    /// Nanoseconds since the epoch, 0 for a negative time.
    pub fn ns_saturating(&self) -> u64 {
        self.ns().unwrap_or(0)
    }

    /// Nanoseconds; a negative time or a nanosecond field of a second or more is refused.
    pub fn ns(&self) -> Result<u64, CdrError> {
        if self.sec < 0 || self.nanosec >= 1_000_000_000 {
            return Err(CdrError::Invalid {
                what: "header.stamp",
                reason: format!("{} s {} ns is not a valid time", self.sec, self.nanosec),
            });
        }
        Ok(self.sec as u64 * 1_000_000_000 + u64::from(self.nanosec))
    }
}

/// `nav_msgs/msg/OccupancyGrid` from the `map/occupancy` grid: unknown −1, free 0,
/// obstacle 100; row-major from cell (0, 0), whose corner is the origin (REP 105's
/// `map` frame, z up), as the cgfm grid already is.
pub fn encode_occupancy_grid(grid: &OccupancyGrid, frame_id: &str) -> Vec<u8> {
    let h = grid.header;
    let stamp = Stamp::from_ns(h.stamp_ns);
    let mut w = CdrWriter::new();
    w.header(stamp, frame_id);
    // info: map_load_time, resolution, width, height, origin pose
    w.i32(stamp.sec);
    w.u32(stamp.nanosec);
    w.f32(h.resolution_m as f32);
    w.u32(h.width);
    w.u32(h.height);
    for v in [h.origin_x_m, h.origin_y_m, 0.0, 0.0, 0.0, 0.0, 1.0] {
        w.f64(v);
    }
    let data: Vec<u8> = grid
        .cells_used()
        .iter()
        .map(|byte| match decode_cell(*byte) {
            Ok((CellState::Free, _)) => 0u8,
            Ok((CellState::Obstacle, _)) => 100u8,
            Ok((CellState::Unknown, _)) | Err(_) => (-1i8) as u8,
        })
        .collect();
    w.byte_sequence(&data);
    w.finish()
}

/// What [`decode_occupancy_grid`] reads back (tests and viewers).
#[derive(Clone, Debug, PartialEq)]
pub struct RosOccupancyGrid {
    pub frame_id: String,
    pub resolution_m: f32,
    pub width: u32,
    pub height: u32,
    pub origin_xy_m: [f64; 2],
    pub data: Vec<i8>,
}

pub fn decode_occupancy_grid(bytes: &[u8]) -> Result<RosOccupancyGrid, CdrError> {
    let mut r = CdrReader::new(bytes)?;
    r.i32("header.stamp.sec")?;
    r.u32("header.stamp.nanosec")?;
    let frame_id = r.string("header.frame_id")?;
    r.i32("info.map_load_time.sec")?;
    r.u32("info.map_load_time.nanosec")?;
    let resolution_m = r.f32("info.resolution")?;
    let width = r.u32("info.width")?;
    let height = r.u32("info.height")?;
    let mut pose = [0.0; 7];
    for v in &mut pose {
        *v = r.f64("info.origin")?;
    }
    let data = r.byte_sequence("data")?;
    if data.len() as u64 != u64::from(width) * u64::from(height) {
        return Err(CdrError::Invalid {
            what: "data",
            reason: format!("{} cells for a {width}x{height} grid", data.len()),
        });
    }
    let data = data.iter().map(|b| *b as i8).collect();
    r.finish()?;
    Ok(RosOccupancyGrid {
        frame_id,
        resolution_m,
        width,
        height,
        origin_xy_m: [pose[0], pose[1]],
        data,
    })
}

/// `std_msgs/msg/String`.
pub fn encode_string(text: &str) -> Vec<u8> {
    let mut w = CdrWriter::new();
    w.string(text);
    w.finish()
}

pub fn decode_string(bytes: &[u8]) -> Result<String, CdrError> {
    let mut r = CdrReader::new(bytes)?;
    let text = r.string("data")?;
    r.finish()?;
    Ok(text)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn twist_is_52_bytes_and_round_trips() {
        let action = NavAction {
            seq: 1,
            frame_seq: 1,
            action: Action::TurnLeft,
        };
        let twist = Twist::from_action(&action, 1.0);
        assert_eq!(twist.angular[2], std::f64::consts::PI / 6.0);
        let bytes = twist.encode();
        assert_eq!(bytes.len(), 52, "the size rosbags gives a Twist");
        assert_eq!(bytes[..4], ENCAPSULATION_LE);
        assert_eq!(Twist::decode(&bytes).unwrap(), twist);
        assert!(Twist::decode(&bytes[..51]).is_err(), "truncated");
        let mut big_endian = bytes.clone();
        big_endian[1] = 0x00;
        assert!(matches!(
            Twist::decode(&big_endian),
            Err(CdrError::Encapsulation(_))
        ));
        let mut nan = bytes;
        nan[4..12].copy_from_slice(&f64::NAN.to_le_bytes());
        assert!(Twist::decode(&nan).is_err());
    }

    #[test]
    fn strings_are_length_prefixed_nul_terminated_and_checked() {
        let bytes = encode_string("find the bed");
        // What rosbags 0.11.9 serialises for std_msgs/msg/String("find the bed").
        let mut rosbags = vec![0u8, 1, 0, 0, 13, 0, 0, 0];
        rosbags.extend_from_slice(b"find the bed\0");
        assert_eq!(bytes, rosbags);
        assert_eq!(decode_string(&bytes).unwrap(), "find the bed");
        let mut lying = bytes.clone();
        lying[4..8].copy_from_slice(&200u32.to_le_bytes());
        assert!(matches!(
            decode_string(&lying),
            Err(CdrError::Truncated { .. })
        ));
        let mut no_nul = bytes;
        let last = no_nul.len() - 1;
        no_nul[last] = b'x';
        assert!(decode_string(&no_nul).is_err());
    }
}
