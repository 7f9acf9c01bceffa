//! `sensor/rgbd` — one RGB-D camera frame, published by the simulator or a camera driver
//! at camera rate (or once per action in lock-step mode); read by perception, mapping and
//! the planner. Latest-only: a slow reader skips stale frames.
//!
//! The frame is a fixed-size `#[repr(C)]` block of about 2.1 MiB (header + RGB u8 +
//! depth f32 for up to [`MAX_WIDTH`] × [`MAX_HEIGHT`] pixels) written once into a loaned
//! shared-memory sample; only the first `width × height` pixels are meaningful.

use cgfm_core::camera::PinholeIntrinsics;
use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion};

use crate::{Channel, Delivery, FixedPayload};

pub const MAX_WIDTH: u32 = 640;
pub const MAX_HEIGHT: u32 = 480;
pub const MAX_PIXELS: usize = (MAX_WIDTH * MAX_HEIGHT) as usize;

pub const RGBD: Channel = Channel {
    name: "sensor/rgbd",
    delivery: Delivery::LatestOnly,
};

/// Pinhole intrinsics in pixels (see `cgfm_core::camera::PinholeIntrinsics`).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Intrinsics {
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
}

/// Everything about a frame except its pixels.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct RgbdHeader {
    /// Increases by one per published frame of one source.
    pub seq: u64,
    /// Monotonic capture time, nanoseconds.
    pub stamp_ns: u64,
    /// `T_world_camera` translation, metres (world z-up, optical camera frame).
    pub t_world_camera_xyz_m: [f64; 3],
    /// `T_world_camera` rotation as a unit quaternion, (x, y, z, w).
    pub t_world_camera_quat_xyzw: [f64; 4],
    pub intrinsics: Intrinsics,
    pub width: u32,
    pub height: u32,
    /// FNV-1a over the meaningful pixels (see [`RgbdFrame::pixel_checksum`]); 0 = not set.
    pub pixel_checksum: u64,
}

/// Why a frame's header cannot be trusted.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FrameError {
    #[error("frame size {width}x{height} outside 1..={MAX_WIDTH} x 1..={MAX_HEIGHT}")]
    BadSize { width: u32, height: u32 },
    #[error("rotation quaternion is not unit length (norm {norm})")]
    NotUnitQuaternion { norm: f64 },
    #[error("pixel checksum mismatch: header says {declared:#x}, pixels give {computed:#x}")]
    ChecksumMismatch { declared: u64, computed: u64 },
    #[error("pose is not finite")]
    PoseNotFinite,
}

impl RgbdHeader {
    /// `T_world_camera` exactly as the sender had it: the quaternion's coordinates travel
    /// bit for bit, so it is taken as unit without renormalising (renormalising would
    /// move the pose by rounding and break lock-step equality with the in-process run).
    /// [`RgbdFrame::validate`] checks the norm; this checks that every coordinate is
    /// finite.
    pub fn t_world_camera(&self) -> Result<Isometry3<f64>, FrameError> {
        let [x, y, z] = self.t_world_camera_xyz_m;
        let [qx, qy, qz, qw] = self.t_world_camera_quat_xyzw;
        if ![x, y, z, qx, qy, qz, qw].iter().all(|v| v.is_finite()) {
            return Err(FrameError::PoseNotFinite);
        }
        let rotation = UnitQuaternion::new_unchecked(Quaternion::new(qw, qx, qy, qz));
        Ok(Isometry3::from_parts(Translation3::new(x, y, z), rotation))
    }

    /// Stores `T_world_camera` (the inverse of [`Self::t_world_camera`]).
    pub fn set_t_world_camera(&mut self, t: &Isometry3<f64>) {
        let v = t.translation.vector;
        self.t_world_camera_xyz_m = [v.x, v.y, v.z];
        let q = t.rotation.quaternion().coords;
        self.t_world_camera_quat_xyzw = [q.x, q.y, q.z, q.w];
    }

    /// The camera model of the frame: its intrinsics at its size.
    pub fn pinhole_intrinsics(&self) -> PinholeIntrinsics {
        PinholeIntrinsics {
            fx: self.intrinsics.fx,
            fy: self.intrinsics.fy,
            cx: self.intrinsics.cx,
            cy: self.intrinsics.cy,
            width: self.width,
            height: self.height,
        }
    }

    /// Stores the camera model: intrinsics and size.
    pub fn set_pinhole_intrinsics(&mut self, k: &PinholeIntrinsics) {
        self.intrinsics = Intrinsics {
            fx: k.fx,
            fy: k.fy,
            cx: k.cx,
            cy: k.cy,
        };
        self.width = k.width;
        self.height = k.height;
    }
}

/// One RGB-D frame, zero-copy.
#[repr(C)]
pub struct RgbdFrame {
    pub header: RgbdHeader,
    /// Row-major RGB, 3 bytes a pixel, first `3 × width × height` bytes used.
    pub rgb: [u8; 3 * MAX_PIXELS],
    /// Row-major depth along the optical axis in metres; 0 or non-finite = no return.
    pub depth_m: [f32; MAX_PIXELS],
}

impl FixedPayload for RgbdFrame {
    const CHANNEL: Channel = RGBD;
    const TYPE_NAME: &'static str = "cgfm.sensor.RgbdFrame.v1";
}

impl RgbdFrame {
    fn pixel_count(&self) -> usize {
        let width = self.header.width.min(MAX_WIDTH) as usize;
        let height = self.header.height.min(MAX_HEIGHT) as usize;
        width * height
    }

    /// The meaningful RGB bytes (clamped to the buffer even if the header lies).
    pub fn rgb_used(&self) -> &[u8] {
        &self.rgb[..3 * self.pixel_count()]
    }

    pub fn rgb_used_mut(&mut self) -> &mut [u8] {
        let n = 3 * self.pixel_count();
        &mut self.rgb[..n]
    }

    /// The meaningful depth values (clamped to the buffer even if the header lies).
    pub fn depth_used_m(&self) -> &[f32] {
        &self.depth_m[..self.pixel_count()]
    }

    pub fn depth_used_m_mut(&mut self) -> &mut [f32] {
        let n = self.pixel_count();
        &mut self.depth_m[..n]
    }

    /// FNV-1a 64 over the header's size and the meaningful RGB and depth bytes.
    pub fn pixel_checksum(&self) -> u64 {
        let mut hash = Fnv1a::new();
        hash.write(&self.header.width.to_le_bytes());
        hash.write(&self.header.height.to_le_bytes());
        hash.write(self.rgb_used());
        for depth_m in self.depth_used_m() {
            hash.write(&depth_m.to_le_bytes());
        }
        hash.finish()
    }

    /// Stores [`Self::pixel_checksum`] in the header; call after writing the pixels.
    pub fn seal(&mut self) {
        self.header.pixel_checksum = self.pixel_checksum();
    }

    /// Checks size, quaternion and (if set) the pixel checksum.
    pub fn validate(&self) -> Result<(), FrameError> {
        let RgbdHeader { width, height, .. } = self.header;
        if width == 0 || height == 0 || width > MAX_WIDTH || height > MAX_HEIGHT {
            return Err(FrameError::BadSize { width, height });
        }
        let norm = self
            .header
            .t_world_camera_quat_xyzw
            .iter()
            .map(|q| q * q)
            .sum::<f64>()
            .sqrt();
        let unit = (norm - 1.0).abs() < 1e-6;
        if !unit {
            return Err(FrameError::NotUnitQuaternion { norm });
        }
        if self.header.pixel_checksum != 0 {
            let computed = self.pixel_checksum();
            if computed != self.header.pixel_checksum {
                return Err(FrameError::ChecksumMismatch {
                    declared: self.header.pixel_checksum,
                    computed,
                });
            }
        }
        Ok(())
    }
}

/// 64-bit FNV-1a: tiny, dependency-free, good enough to catch torn or stale frames.
pub(crate) struct Fnv1a(u64);

impl Fnv1a {
    pub(crate) fn new() -> Self {
        Self(0xcbf2_9ce4_8422_2325)
    }

    pub(crate) fn write(&mut self, bytes: &[u8]) {
        for byte in bytes {
            self.0 ^= u64::from(*byte);
            self.0 = self.0.wrapping_mul(0x0000_0100_0000_01b3);
        }
    }

    pub(crate) fn finish(&self) -> u64 {
        self.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Runs `check` on a zeroed frame on a thread with a big stack: the frame (2.1 MiB)
    /// does not fit a test thread's default stack, and safe code cannot build it on the
    /// heap directly.
    fn with_zeroed_frame(check: impl FnOnce(&mut RgbdFrame) + Send + 'static) {
        std::thread::Builder::new()
            .stack_size(64 << 20)
            .spawn(move || {
                let mut frame = Box::new(RgbdFrame {
                    header: RgbdHeader::default(),
                    rgb: [0; 3 * MAX_PIXELS],
                    depth_m: [0.0; MAX_PIXELS],
                });
                check(&mut frame);
            })
            .expect("spawn test thread")
            .join()
            .expect("check passed");
    }

    #[test]
    fn checksum_detects_a_flipped_pixel() {
        with_zeroed_frame(|frame| {
            frame.header.width = 4;
            frame.header.height = 2;
            frame.header.t_world_camera_quat_xyzw = [0.0, 0.0, 0.0, 1.0];
            frame
                .rgb_used_mut()
                .iter_mut()
                .enumerate()
                .for_each(|(i, b)| *b = i as u8);
            frame.seal();
            assert_eq!(frame.validate(), Ok(()));
            frame.rgb[5] ^= 1;
            assert!(matches!(
                frame.validate(),
                Err(FrameError::ChecksumMismatch { .. })
            ));
        });
    }

    #[test]
    fn the_pose_and_camera_model_come_back_bit_for_bit() {
        let t = cgfm_core::camera::t_world_camera(1.25, -3.5, 0.7, 1.31);
        let k = PinholeIntrinsics::from_hfov(160, 120, 1.38);
        let mut header = RgbdHeader::default();
        header.set_t_world_camera(&t);
        header.set_pinhole_intrinsics(&k);
        assert_eq!(header.t_world_camera(), Ok(t));
        assert_eq!(header.pinhole_intrinsics(), k);
        header.t_world_camera_xyz_m[1] = f64::NAN;
        assert_eq!(header.t_world_camera(), Err(FrameError::PoseNotFinite));
        header.t_world_camera_xyz_m[1] = 0.0;
        header.t_world_camera_quat_xyzw[3] = f64::INFINITY;
        assert_eq!(header.t_world_camera(), Err(FrameError::PoseNotFinite));
    }

    #[test]
    fn lying_header_is_clamped_and_refused() {
        with_zeroed_frame(|frame| {
            frame.header.width = u32::MAX;
            frame.header.height = u32::MAX;
            assert_eq!(frame.rgb_used().len(), 3 * MAX_PIXELS);
            assert!(matches!(frame.validate(), Err(FrameError::BadSize { .. })));
        });
    }
}

/// `sensor/odometry` — the robot's planar pose for one `sensor/rgbd` frame, published with
/// the frame by the simulator or base driver; read by the planner. Lossless (it is small
/// and the lock-step graph pairs it with its frame by `frame_seq`).
pub const ODOMETRY: Channel = Channel {
    name: "sensor/odometry",
    delivery: Delivery::Lossless {
        queue_len: 16,
        max_block_ms: 200,
    },
};

/// Planar pose of the base when frame `frame_seq` was taken (world frame, z up).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Odometry {
    pub frame_seq: u64,
    /// Subtask of the episode the frame belongs to (lock-step pairing with `task/goal`).
    pub subtask_index: u32,
    pub x_m: f64,
    pub y_m: f64,
    /// Counter-clockwise from +x.
    pub yaw_rad: f64,
}

impl crate::Message for Odometry {
    const CHANNEL: Channel = ODOMETRY;
    const SCHEMA_ID: u16 = 11;
    const VERSION: u16 = 1;
}
