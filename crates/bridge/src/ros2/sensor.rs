//! The ROS 2 messages a camera and a base driver publish: `sensor_msgs/msg/Image`,
//! `sensor_msgs/msg/CameraInfo`, `nav_msgs/msg/Odometry`. Decoding checks what the
//! bridge relies on (sizes that agree with the bytes, a known encoding, finite poses);
//! the encoders exist for tests and for peers written in Rust.

use super::{CdrError, CdrReader, CdrWriter, Stamp};

/// Largest image side the bridge accepts from ROS 2, pixels. Anything larger is refused
/// before its pixels are touched (a lying header must not make the bridge allocate).
pub const MAX_IMAGE_SIDE_PX: u32 = 8192;

fn invalid(what: &'static str, reason: impl Into<String>) -> CdrError {
    CdrError::Invalid {
        what,
        reason: reason.into(),
    }
}

/// The pixel layouts the bridge reads (REP 118 for depth: 16-bit millimetres or 32-bit
/// float metres, 0 / NaN = no return).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PixelFormat {
    Rgb8,
    Bgr8,
    DepthMm16,
    DepthM32,
}

impl PixelFormat {
    pub fn from_encoding(encoding: &str) -> Result<Self, CdrError> {
        match encoding {
            "rgb8" => Ok(Self::Rgb8),
            "bgr8" => Ok(Self::Bgr8),
            "16UC1" | "mono16" => Ok(Self::DepthMm16),
            "32FC1" => Ok(Self::DepthM32),
            other => Err(CdrError::UnknownEncoding(other.to_owned())),
        }
    }

    pub fn encoding(&self) -> &'static str {
        match self {
            Self::Rgb8 => "rgb8",
            Self::Bgr8 => "bgr8",
            Self::DepthMm16 => "16UC1",
            Self::DepthM32 => "32FC1",
        }
    }

    pub fn bytes_per_pixel(&self) -> u32 {
        match self {
            Self::Rgb8 | Self::Bgr8 => 3,
            Self::DepthMm16 => 2,
            Self::DepthM32 => 4,
        }
    }

    pub fn is_colour(&self) -> bool {
        matches!(self, Self::Rgb8 | Self::Bgr8)
    }
}

/// `sensor_msgs/msg/Image`, checked: the encoding is known, `step` holds a row, and
/// `step × height` is exactly the data length. The pixels are borrowed.
#[derive(Clone, Debug, PartialEq)]
pub struct Image<'a> {
    pub stamp: Stamp,
    pub frame_id: String,
    pub width: u32,
    pub height: u32,
    pub format: PixelFormat,
    pub big_endian: bool,
    /// Bytes per row (at least `width × bytes_per_pixel`).
    pub step: u32,
    pub data: &'a [u8],
}

impl<'a> Image<'a> {
    pub fn decode(bytes: &'a [u8]) -> Result<Self, CdrError> {
        let mut r = CdrReader::new(bytes)?;
        let (stamp, frame_id) = r.header()?;
        let height = r.u32("height")?;
        let width = r.u32("width")?;
        let encoding = r.string("encoding")?;
        let big_endian = r.u8("is_bigendian")? != 0;
        let step = r.u32("step")?;
        let data = r.byte_sequence("data")?;
        r.finish()?;
        let format = PixelFormat::from_encoding(&encoding)?;
        let side = 1..=MAX_IMAGE_SIDE_PX;
        if !side.contains(&width) || !side.contains(&height) {
            return Err(invalid(
                "Image",
                format!("{width}x{height} px; each side must be 1..={MAX_IMAGE_SIDE_PX}"),
            ));
        }
        let row = u64::from(width) * u64::from(format.bytes_per_pixel());
        if u64::from(step) < row {
            return Err(invalid(
                "Image.step",
                format!(
                    "{step} bytes cannot hold a row of {width} {encoding} pixels ({row} bytes)"
                ),
            ));
        }
        let expected = u64::from(step) * u64::from(height);
        if data.len() as u64 != expected {
            return Err(invalid(
                "Image.data",
                format!(
                    "{} bytes, but step {step} x height {height} = {expected}",
                    data.len()
                ),
            ));
        }
        Ok(Self {
            stamp,
            frame_id,
            width,
            height,
            format,
            big_endian,
            step,
            data,
        })
    }

    fn rows(&self) -> impl Iterator<Item = &'a [u8]> {
        let used = (self.width * self.format.bytes_per_pixel()) as usize;
        let data: &'a [u8] = self.data;
        data.chunks_exact(self.step as usize)
            .map(move |row| &row[..used])
    }

    /// Row-major RGB, 3 bytes a pixel, row padding removed; `None` for a depth image.
    pub fn rgb(&self) -> Option<Vec<u8>> {
        let swap = match self.format {
            PixelFormat::Rgb8 => false,
            PixelFormat::Bgr8 => true,
            PixelFormat::DepthMm16 | PixelFormat::DepthM32 => return None,
        };
        let mut rgb = Vec::with_capacity(3 * self.width as usize * self.height as usize);
        for row in self.rows() {
            if swap {
                for bgr in row.chunks_exact(3) {
                    rgb.extend_from_slice(&[bgr[2], bgr[1], bgr[0]]);
                }
            } else {
                rgb.extend_from_slice(row);
            }
        }
        Some(rgb)
    }

    /// Row-major depth in metres (16UC1 millimetres converted; 0 stays 0 = no return);
    /// `None` for a colour image.
    pub fn depth_m(&self) -> Option<Vec<f32>> {
        let mut depth = Vec::with_capacity(self.width as usize * self.height as usize);
        match self.format {
            PixelFormat::DepthMm16 => {
                for row in self.rows() {
                    depth.extend(row.chunks_exact(2).map(|b| {
                        let mm = if self.big_endian {
                            u16::from_be_bytes([b[0], b[1]])
                        } else {
                            u16::from_le_bytes([b[0], b[1]])
                        };
                        f32::from(mm) / 1000.0
                    }));
                }
            }
            PixelFormat::DepthM32 => {
                for row in self.rows() {
                    depth.extend(row.chunks_exact(4).map(|b| {
                        let b = [b[0], b[1], b[2], b[3]];
                        if self.big_endian {
                            f32::from_be_bytes(b)
                        } else {
                            f32::from_le_bytes(b)
                        }
                    }));
                }
            }
            PixelFormat::Rgb8 | PixelFormat::Bgr8 => return None,
        }
        Some(depth)
    }
}

/// `sensor_msgs/msg/Image` with rows of exactly `width × bytes_per_pixel` bytes,
/// little-endian.
pub fn encode_image(
    stamp: Stamp,
    frame_id: &str,
    width: u32,
    height: u32,
    format: PixelFormat,
    data: &[u8],
) -> Vec<u8> {
    let mut w = CdrWriter::new();
    w.header(stamp, frame_id);
    w.u32(height);
    w.u32(width);
    w.string(format.encoding());
    w.u8(0);
    w.u32(width * format.bytes_per_pixel());
    w.byte_sequence(data);
    w.finish()
}

/// The part of `sensor_msgs/msg/CameraInfo` cgfm uses: the image size and the pinhole
/// matrix K (row-major 3×3). cgfm assumes rectified images; the distortion is not read.
#[derive(Clone, Debug, PartialEq)]
pub struct CameraInfo {
    pub stamp: Stamp,
    pub frame_id: String,
    pub width: u32,
    pub height: u32,
    pub k: [f64; 9],
}

impl CameraInfo {
    pub fn decode(bytes: &[u8]) -> Result<Self, CdrError> {
        let mut r = CdrReader::new(bytes)?;
        let (stamp, frame_id) = r.header()?;
        let height = r.u32("height")?;
        let width = r.u32("width")?;
        r.string("distortion_model")?;
        r.f64_sequence("d")?;
        let k = r.f64_array::<9>("k")?;
        r.f64_array::<9>("r")?;
        r.f64_array::<12>("p")?;
        r.u32("binning_x")?;
        r.u32("binning_y")?;
        for what in ["roi.x_offset", "roi.y_offset", "roi.height", "roi.width"] {
            r.u32(what)?;
        }
        r.bool("roi.do_rectify")?;
        r.finish()?;
        let info = Self {
            stamp,
            frame_id,
            width,
            height,
            k,
        };
        if !k.iter().all(|v| v.is_finite()) || info.fx() <= 0.0 || info.fy() <= 0.0 {
            return Err(invalid(
                "CameraInfo.k",
                format!("{k:?} is not a pinhole matrix (finite, fx > 0, fy > 0)"),
            ));
        }
        Ok(info)
    }

    pub fn fx(&self) -> f64 {
        self.k[0]
    }
    pub fn fy(&self) -> f64 {
        self.k[4]
    }
    pub fn cx(&self) -> f64 {
        self.k[2]
    }
    pub fn cy(&self) -> f64 {
        self.k[5]
    }
}

/// `sensor_msgs/msg/CameraInfo` of an undistorted pinhole camera ("plumb_bob", D = 0,
/// R = I, P = [K | 0]).
pub fn encode_camera_info(info: &CameraInfo) -> Vec<u8> {
    let k = info.k;
    let mut w = CdrWriter::new();
    w.header(info.stamp, &info.frame_id);
    w.u32(info.height);
    w.u32(info.width);
    w.string("plumb_bob");
    w.f64_sequence(&[0.0; 5]);
    w.f64_array(&k);
    w.f64_array(&[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]);
    w.f64_array(&[
        k[0], k[1], k[2], 0.0, k[3], k[4], k[5], 0.0, k[6], k[7], k[8], 0.0,
    ]);
    w.u32(0);
    w.u32(0);
    for _ in 0..4 {
        w.u32(0);
    }
    w.bool(false);
    w.finish()
}

/// The part of `nav_msgs/msg/Odometry` cgfm uses: the planar pose of the base in the
/// odometry frame (REP 105 `odom`, z up, yaw counter-clockwise from +x).
#[derive(Clone, Debug, PartialEq)]
pub struct Odometry {
    pub stamp: Stamp,
    pub frame_id: String,
    pub x_m: f64,
    pub y_m: f64,
    pub yaw_rad: f64,
}

/// How far from unit length an orientation may be and still be read as a rotation.
const QUATERNION_NORM_TOLERANCE: f64 = 1e-3;

impl Odometry {
    pub fn decode(bytes: &[u8]) -> Result<Self, CdrError> {
        let mut r = CdrReader::new(bytes)?;
        let (stamp, frame_id) = r.header()?;
        r.string("child_frame_id")?;
        let position = r.f64_array::<3>("pose.pose.position")?;
        let [qx, qy, qz, qw] = r.f64_array::<4>("pose.pose.orientation")?;
        r.f64_array::<36>("pose.covariance")?;
        let twist = r.f64_array::<6>("twist.twist")?;
        r.f64_array::<36>("twist.covariance")?;
        r.finish()?;
        if !position
            .iter()
            .chain(&[qx, qy, qz, qw])
            .chain(&twist)
            .all(|v| v.is_finite())
        {
            return Err(invalid(
                "Odometry",
                "pose or twist is not finite (NaN or infinity)",
            ));
        }
        let norm = (qx * qx + qy * qy + qz * qz + qw * qw).sqrt();
        if (norm - 1.0).abs() > QUATERNION_NORM_TOLERANCE {
            return Err(invalid(
                "Odometry.pose.pose.orientation",
                format!("quaternion norm {norm}, not a rotation"),
            ));
        }
        let yaw_rad = (2.0 * (qw * qz + qx * qy)).atan2(1.0 - 2.0 * (qy * qy + qz * qz));
        Ok(Self {
            stamp,
            frame_id,
            x_m: position[0],
            y_m: position[1],
            yaw_rad,
        })
    }
}

/// `nav_msgs/msg/Odometry` of a planar pose at rest (zero twist and covariances).
pub fn encode_odometry(odometry: &Odometry, child_frame_id: &str) -> Vec<u8> {
    let half = odometry.yaw_rad / 2.0;
    let mut w = CdrWriter::new();
    w.header(odometry.stamp, &odometry.frame_id);
    w.string(child_frame_id);
    w.f64_array(&[odometry.x_m, odometry.y_m, 0.0]);
    w.f64_array(&[0.0, 0.0, half.sin(), half.cos()]);
    w.f64_array(&[0.0; 36]);
    w.f64_array(&[0.0; 6]);
    w.f64_array(&[0.0; 36]);
    w.finish()
}

#[cfg(test)]
mod tests {
    use super::*;

    const STAMP: Stamp = Stamp {
        sec: 12,
        nanosec: 500,
    };

    #[test]
    fn colour_images_are_read_as_rgb_with_row_padding_removed() {
        let bgr = [1u8, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12];
        let bytes = encode_image(STAMP, "camera", 2, 2, PixelFormat::Bgr8, &bgr);
        let image = Image::decode(&bytes).unwrap();
        assert_eq!(image.stamp.ns().unwrap(), 12_000_000_500);
        assert_eq!(
            image.rgb().unwrap(),
            [3, 2, 1, 6, 5, 4, 9, 8, 7, 12, 11, 10]
        );
        assert_eq!(image.depth_m(), None);

        // A row of one rgb8 pixel padded to 4 bytes.
        let mut w = CdrWriter::new();
        w.header(STAMP, "camera");
        w.u32(2);
        w.u32(1);
        w.string("rgb8");
        w.u8(0);
        w.u32(4);
        w.byte_sequence(&[1, 2, 3, 0, 4, 5, 6, 0]);
        let padded = w.finish();
        assert_eq!(
            Image::decode(&padded).unwrap().rgb().unwrap(),
            [1, 2, 3, 4, 5, 6]
        );
    }

    #[test]
    fn depth_is_read_in_metres_from_millimetres_or_float_metres() {
        let mm: Vec<u8> = [0u16, 1500, 65535]
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect();
        let bytes = encode_image(STAMP, "depth", 3, 1, PixelFormat::DepthMm16, &mm);
        let depth = Image::decode(&bytes).unwrap().depth_m().unwrap();
        assert_eq!(depth, [0.0, 1.5, 65.535]);

        let m: Vec<u8> = [0.25f32, f32::NAN]
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect();
        let bytes = encode_image(STAMP, "depth", 1, 2, PixelFormat::DepthM32, &m);
        let depth = Image::decode(&bytes).unwrap().depth_m().unwrap();
        assert_eq!(depth[0], 0.25);
        assert!(depth[1].is_nan(), "NaN stays 'no return'");
    }

    /// The byte offsets of an Image's fields after a header with frame id "camera".
    fn rgb_2x2() -> Vec<u8> {
        encode_image(STAMP, "camera", 2, 2, PixelFormat::Rgb8, &[7; 12])
    }
    const HEIGHT_AT: usize = 4 + 8 + 4 + 7 + 1; // header, then aligned to 4
    const STEP_AT: usize = HEIGHT_AT + 8 + 4 + 5 + 3; // "rgb8\0", is_bigendian, pad

    #[test]
    fn images_whose_sizes_lie_are_refused() {
        let good = rgb_2x2();
        assert_eq!(
            u32::from_le_bytes(good[STEP_AT..STEP_AT + 4].try_into().unwrap()),
            6
        );
        Image::decode(&good).unwrap();

        let mut taller = good.clone();
        taller[HEIGHT_AT..HEIGHT_AT + 4].copy_from_slice(&3u32.to_le_bytes());
        let error = Image::decode(&taller).unwrap_err().to_string();
        assert!(error.contains("step 6 x height 3"), "{error}");

        let mut narrow_step = good.clone();
        narrow_step[STEP_AT..STEP_AT + 4].copy_from_slice(&3u32.to_le_bytes());
        let error = Image::decode(&narrow_step).unwrap_err().to_string();
        assert!(error.contains("cannot hold a row"), "{error}");

        let mut absurd = good.clone();
        absurd[HEIGHT_AT..HEIGHT_AT + 4].copy_from_slice(&u32::MAX.to_le_bytes());
        absurd[HEIGHT_AT + 4..HEIGHT_AT + 8].copy_from_slice(&u32::MAX.to_le_bytes());
        let error = Image::decode(&absurd).unwrap_err().to_string();
        assert!(error.contains("each side must be"), "{error}");

        let mut empty = good;
        empty[HEIGHT_AT..HEIGHT_AT + 4].copy_from_slice(&0u32.to_le_bytes());
        assert!(Image::decode(&empty).is_err());
    }

    #[test]
    fn truncated_images_wrong_headers_and_unknown_encodings_are_refused() {
        let good = rgb_2x2();
        for cut in [0, 3, 10, HEIGHT_AT + 2, good.len() - 1] {
            assert!(
                matches!(Image::decode(&good[..cut]), Err(CdrError::Truncated { .. })),
                "cut at {cut}"
            );
        }
        let mut big_endian = good.clone();
        big_endian[1] = 0x00;
        assert!(matches!(
            Image::decode(&big_endian),
            Err(CdrError::Encapsulation(_))
        ));
        let yuv = {
            let mut w = CdrWriter::new();
            w.header(STAMP, "camera");
            w.u32(1);
            w.u32(1);
            w.string("yuv422");
            w.u8(0);
            w.u32(2);
            w.byte_sequence(&[0, 0]);
            w.finish()
        };
        assert!(matches!(
            Image::decode(&yuv),
            Err(CdrError::UnknownEncoding(e)) if e == "yuv422"
        ));
        let mut negative_time = good;
        negative_time[4..8].copy_from_slice(&(-1i32).to_le_bytes());
        let image = Image::decode(&negative_time).unwrap();
        assert!(image.stamp.ns().is_err());
    }

    #[test]
    fn camera_info_gives_the_pinhole_matrix_and_refuses_a_degenerate_one() {
        let info = CameraInfo {
            stamp: STAMP,
            frame_id: "camera".into(),
            width: 640,
            height: 480,
            k: [525.0, 0.0, 319.5, 0.0, 525.0, 239.5, 0.0, 0.0, 1.0],
        };
        let bytes = encode_camera_info(&info);
        assert_eq!(CameraInfo::decode(&bytes).unwrap(), info);
        assert!(CameraInfo::decode(&bytes[..bytes.len() - 1]).is_err());
        let zero_fx = CameraInfo {
            k: [0.0; 9],
            ..info.clone()
        };
        assert!(CameraInfo::decode(&encode_camera_info(&zero_fx)).is_err());
        let nan = CameraInfo {
            k: [f64::NAN; 9],
            ..info
        };
        assert!(CameraInfo::decode(&encode_camera_info(&nan)).is_err());
    }

    #[test]
    fn odometry_gives_the_planar_pose_and_refuses_nan() {
        let odometry = Odometry {
            stamp: STAMP,
            frame_id: "odom".into(),
            x_m: 1.5,
            y_m: -2.0,
            yaw_rad: 0.75,
        };
        let bytes = encode_odometry(&odometry, "base_link");
        let back = Odometry::decode(&bytes).unwrap();
        assert_eq!((back.x_m, back.y_m), (1.5, -2.0));
        assert!((back.yaw_rad - 0.75).abs() < 1e-12);
        assert!(
            Odometry::decode(&bytes[..bytes.len() - 8]).is_err(),
            "truncated"
        );

        let nan_x = Odometry {
            x_m: f64::NAN,
            ..odometry.clone()
        };
        let error = Odometry::decode(&encode_odometry(&nan_x, "base_link"))
            .unwrap_err()
            .to_string();
        assert!(error.contains("not finite"), "{error}");
        // A NaN in the twist (which cgfm does not use) is refused too: the message lies.
        let mut nan_twist = bytes.clone();
        let twist_at = bytes.len() - 36 * 8 - 6 * 8;
        nan_twist[twist_at..twist_at + 8].copy_from_slice(&f64::NAN.to_le_bytes());
        assert!(Odometry::decode(&nan_twist).is_err());
        let mut not_unit = bytes;
        let w_at = bytes_len_before_covariance(&not_unit) - 8;
        not_unit[w_at..w_at + 8].copy_from_slice(&3.0f64.to_le_bytes());
        assert!(
            Odometry::decode(&not_unit)
                .unwrap_err()
                .to_string()
                .contains("quaternion norm")
        );
    }

    fn bytes_len_before_covariance(odometry: &[u8]) -> usize {
        odometry.len() - 36 * 8 - 6 * 8 - 36 * 8
    }
}
