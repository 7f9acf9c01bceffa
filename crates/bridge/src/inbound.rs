//! ROS 2 messages in: what each becomes on the local bus. Pure: CDR bytes in, cgfm
//! messages or a refusal out (the stage shell publishes and counts).
//!
//! - `std_msgs/String` on a goal topic → a language goal; `sensor_msgs/Image` (rgb8 or
//!   bgr8) on a goal topic → an image goal, as `cgfm goal --image` would submit it.
//! - `sensor_msgs/Image` on a camera topic → colour or depth by its encoding, paired by
//!   stamp ([`StampPairer`]) into one `sensor/rgbd` frame, published after the
//!   `sensor/odometry` of the same `frame_seq` (the order the simulator uses).
//! - `sensor_msgs/CameraInfo` → the frames' intrinsics; `nav_msgs/Odometry` → their
//!   pose: the latest base pose with the camera's static mount on it
//!   (`ros2_camera_height_m`, `ros2_camera_mount`: offset, pitch, pan).

use cgfm_core::camera::CameraMount;
use cgfm_core::detection::ImageCrop;
use cgfm_wire::sensor::{self, Intrinsics, MAX_HEIGHT, MAX_WIDTH, RgbdHeader};
use cgfm_wire::task::{Goal, GoalSpec};

use crate::camera::{CameraImage, RgbdPair, StampPairer};
use crate::config::RosMessage;
use crate::ros2::{self, RosRefusal};

/// The episode id of goals that come from ROS 2.
pub const ROS_EPISODE_ID: &str = "ros2";

/// What one ROS 2 message becomes on the local bus.
#[derive(Debug)]
pub enum FromRos {
    Goal(Goal),
    Frame(Box<RosFrame>),
    /// Kept for the frames to come (camera model, pose, an image waiting for its partner).
    Nothing,
}

/// A frame assembled from ROS 2, and the odometry of its `frame_seq`.
#[derive(Debug)]
pub struct RosFrame {
    pub header: RgbdHeader,
    pub rgb: Vec<u8>,
    pub depth_m: Vec<f32>,
    pub odometry: sensor::Odometry,
}

/// The ROS 2 inbound state: the camera model, the latest pose, images waiting for
/// their partner, and how many goals arrived.
#[derive(Debug)]
pub struct RosInbound {
    pairer: StampPairer,
    info: Option<ros2::CameraInfo>,
    odometry: Option<ros2::Odometry>,
    camera: CameraMount,
    next_seq: u64,
    /// Pairs that made no frame (no camera model or pose yet, or a model of another size).
    incomplete: u64,
    goals: u32,
    /// The subtask of the newest goal on the local bus (the `goals` stage's, from
    /// `cgfm goal`): frames carry it, so mapping and reasoning match them to that goal.
    local_subtask: Option<u32>,
}

impl RosInbound {
    pub fn new(pair_tolerance_s: f64, camera: CameraMount) -> Self {
        Self {
            pairer: StampPairer::new((pair_tolerance_s * 1e9) as u64),
            info: None,
            odometry: None,
            camera,
            next_seq: 1,
            incomplete: 0,
            goals: 0,
            local_subtask: None,
        }
    }

    /// Images that became no frame: without a partner within the tolerance, or paired
    /// before the first CameraInfo and Odometry, or of another size than the CameraInfo.
    pub fn unpaired(&self) -> u64 {
        self.pairer.unpaired() + 2 * self.incomplete
    }

    /// Translates one message of a route of `message`; `now_ns` (CLOCK_MONOTONIC) stamps
    /// a frame, since cgfm's stages measure latency against that clock (the ROS stamps
    /// only pair the images).
    pub fn translate(
        &mut self,
        message: RosMessage,
        payload: &[u8],
        now_ns: u64,
    ) -> Result<FromRos, RosRefusal> {
        match message {
            RosMessage::GoalString => self.goal(GoalSpec::Language(ros2::decode_string(payload)?)),
            RosMessage::GoalImage => {
                let image = ros2::Image::decode(payload)?;
                let rgb = image.rgb().ok_or_else(|| {
                    RosRefusal::Unusable(format!(
                        "a goal image must be rgb8 or bgr8, not {}",
                        image.format.encoding()
                    ))
                })?;
                self.goal(GoalSpec::Image(ImageCrop {
                    width: image.width,
                    height: image.height,
                    rgb,
                }))
            }
            RosMessage::CameraImage => {
                let image = ros2::Image::decode(payload)?;
                if image.width > MAX_WIDTH || image.height > MAX_HEIGHT {
                    return Err(RosRefusal::Unusable(format!(
                        "a {}x{} image is larger than the {MAX_WIDTH}x{MAX_HEIGHT} a frame holds",
                        image.width, image.height
                    )));
                }
                let stamp_ns = image.stamp.ns()?;
                let (width, height) = (image.width, image.height);
                let pair = match (image.rgb(), image.depth_m()) {
                    (Some(rgb), _) => self.pairer.colour(CameraImage {
                        stamp_ns,
                        width,
                        height,
                        pixels: rgb,
                    }),
                    (None, Some(depth)) => self.pairer.depth(CameraImage {
                        stamp_ns,
                        width,
                        height,
                        pixels: depth,
                    }),
                    (None, None) => None,
                };
                Ok(match pair {
                    Some(pair) => self.assemble(pair, now_ns),
                    None => FromRos::Nothing,
                })
            }
            RosMessage::CameraInfo => {
                let info = ros2::CameraInfo::decode(payload)?;
                if info.width > MAX_WIDTH || info.height > MAX_HEIGHT {
                    return Err(RosRefusal::Unusable(format!(
                        "CameraInfo of a {}x{} camera: a frame holds at most {MAX_WIDTH}x{MAX_HEIGHT}",
                        info.width, info.height
                    )));
                }
                self.info = Some(info);
                Ok(FromRos::Nothing)
            }
            RosMessage::Odometry => {
                let odometry = ros2::Odometry::decode(payload)?;
                odometry.stamp.ns()?;
                self.odometry = Some(odometry);
                Ok(FromRos::Nothing)
            }
            RosMessage::Twist
            | RosMessage::CmdVel
            | RosMessage::OccupancyGrid
            | RosMessage::Path
            | RosMessage::SceneMarkers
            | RosMessage::FieldMarkers
            | RosMessage::FrontierMarkers
            | RosMessage::Status => Err(RosRefusal::Unusable(format!(
                "{} goes out to ROS 2, not in",
                message.type_name()
            ))),
        }
    }

    /// A goal seen on the local bus: the frames from now on belong to its subtask.
    pub fn local_goal(&mut self, subtask_index: u32) {
        self.local_subtask = Some(subtask_index);
    }

    /// A goal, checked as every receiver checks it; subtasks count from 0.
    fn goal(&mut self, spec: GoalSpec) -> Result<FromRos, RosRefusal> {
        spec.validate()?;
        let goal = Goal {
            episode_id: ROS_EPISODE_ID.into(),
            subtask_index: self.goals,
            spec,
        };
        self.goals += 1;
        Ok(FromRos::Goal(goal))
    }

    /// A frame from a colour-depth pair with the latest camera model and pose.
    fn assemble(&mut self, pair: RgbdPair, now_ns: u64) -> FromRos {
        let (Some(info), Some(odometry)) = (&self.info, &self.odometry) else {
            self.incomplete += 1;
            tracing::debug!("a colour-depth pair before the first CameraInfo and Odometry");
            return FromRos::Nothing;
        };
        let (width, height) = (pair.colour.width, pair.colour.height);
        if (info.width, info.height) != (width, height) {
            self.incomplete += 1;
            tracing::warn!(
                "CameraInfo is {}x{} but the images are {width}x{height}: no frame",
                info.width,
                info.height
            );
            return FromRos::Nothing;
        }
        let seq = self.next_seq;
        self.next_seq += 1;
        let mut header = RgbdHeader {
            seq,
            stamp_ns: now_ns,
            intrinsics: Intrinsics {
                fx: info.fx(),
                fy: info.fy(),
                cx: info.cx(),
                cy: info.cy(),
            },
            width,
            height,
            ..RgbdHeader::default()
        };
        header.set_t_world_camera(&self.camera.t_world_camera(
            odometry.x_m,
            odometry.y_m,
            odometry.yaw_rad,
        ));
        FromRos::Frame(Box::new(RosFrame {
            header,
            rgb: pair.colour.pixels,
            depth_m: pair.depth.pixels,
            odometry: sensor::Odometry {
                frame_seq: seq,
                // The subtask of the newest goal on the local bus, else of the latest
                // goal from ROS 2 (0 before any).
                subtask_index: self
                    .local_subtask
                    .unwrap_or_else(|| self.goals.saturating_sub(1)),
                x_m: odometry.x_m,
                y_m: odometry.y_m,
                yaw_rad: odometry.yaw_rad,
            },
        }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ros2::{PixelFormat, Stamp, encode_camera_info, encode_image, encode_odometry};
    use cgfm_wire::task::GoalError;

    fn stamp(ms: u64) -> Stamp {
        Stamp::from_ns(1_000_000_000 + ms * 1_000_000)
    }

    fn info(width: u32, height: u32) -> Vec<u8> {
        encode_camera_info(&ros2::CameraInfo {
            stamp: stamp(0),
            frame_id: "camera_color_optical_frame".into(),
            width,
            height,
            k: [100.0, 0.0, 1.5, 0.0, 110.0, 1.0, 0.0, 0.0, 1.0],
        })
    }

    fn odometry(x_m: f64, yaw_rad: f64) -> Vec<u8> {
        encode_odometry(
            &ros2::Odometry {
                stamp: stamp(0),
                frame_id: "odom".into(),
                x_m,
                y_m: -1.0,
                yaw_rad,
            },
            "base_link",
        )
    }

    fn colour(ms: u64) -> Vec<u8> {
        let bgr: Vec<u8> = (0..3 * 4 * 3).map(|i| i as u8).collect();
        encode_image(stamp(ms), "camera", 4, 3, PixelFormat::Bgr8, &bgr)
    }

    fn depth_mm(ms: u64) -> Vec<u8> {
        let mm: Vec<u8> = (0..12u16).flat_map(|i| (1000 + i).to_le_bytes()).collect();
        encode_image(stamp(ms), "depth", 4, 3, PixelFormat::DepthMm16, &mm)
    }

    fn nothing(result: Result<FromRos, RosRefusal>) {
        assert!(matches!(result, Ok(FromRos::Nothing)), "{result:?}");
    }

    #[test]
    fn a_mounted_camera_gives_frames_the_base_pose_times_the_mount() {
        let mount = CameraMount {
            forward_m: 0.15,
            left_m: 0.0,
            height_m: 0.88,
            pitch_rad: 20f64.to_radians(),
            yaw_rad: 0.0,
        };
        let mut inbound = RosInbound::new(0.02, mount);
        nothing(inbound.translate(RosMessage::CameraInfo, &info(4, 3), 0));
        nothing(inbound.translate(RosMessage::Odometry, &odometry(2.0, 0.0), 0));
        nothing(inbound.translate(RosMessage::CameraImage, &depth_mm(100), 0));
        let Ok(FromRos::Frame(frame)) = inbound.translate(RosMessage::CameraImage, &colour(110), 5)
        else {
            panic!("no frame");
        };
        let pose = frame.header.t_world_camera().unwrap();
        // Facing +x from (2, −1): the camera 0.15 m ahead, 0.88 m up, the optical axis
        // 20° below the horizontal.
        let centre = pose * nalgebra::Point3::origin();
        assert!(
            (centre - nalgebra::Point3::new(2.15, -1.0, 0.88)).norm() < 1e-6,
            "{centre}"
        );
        let axis = pose.rotation * nalgebra::Vector3::z();
        assert!((axis.z + 20f64.to_radians().sin()).abs() < 1e-6, "{axis}");
        // The odometry stays the base's.
        assert_eq!((frame.odometry.x_m, frame.odometry.y_m), (2.0, -1.0));
        assert_eq!(frame.odometry.subtask_index, 0);
        // A goal from the local `goals` stage: the next frames carry its subtask.
        inbound.local_goal(3);
        nothing(inbound.translate(RosMessage::CameraImage, &depth_mm(200), 0));
        let Ok(FromRos::Frame(next)) = inbound.translate(RosMessage::CameraImage, &colour(210), 6)
        else {
            panic!("no second frame");
        };
        assert_eq!(next.odometry.subtask_index, 3);
    }

    #[test]
    fn colour_depth_camera_info_and_odometry_make_one_frame_and_its_odometry() {
        let mut inbound = RosInbound::new(0.02, CameraMount::level(0.88));
        nothing(inbound.translate(RosMessage::CameraInfo, &info(4, 3), 0));
        // A pair before any odometry makes no frame: counted.
        nothing(inbound.translate(RosMessage::CameraImage, &colour(0), 0));
        nothing(inbound.translate(RosMessage::CameraImage, &depth_mm(1), 0));
        assert_eq!(inbound.unpaired(), 2);
        nothing(inbound.translate(RosMessage::Odometry, &odometry(2.0, 0.5), 0));
        nothing(inbound.translate(RosMessage::CameraImage, &depth_mm(100), 0));
        let Ok(FromRos::Frame(frame)) =
            inbound.translate(RosMessage::CameraImage, &colour(110), 77)
        else {
            panic!("no frame");
        };
        let h = frame.header;
        assert_eq!((h.seq, h.stamp_ns, h.width, h.height), (1, 77, 4, 3));
        assert_eq!(
            h.intrinsics,
            Intrinsics {
                fx: 100.0,
                fy: 110.0,
                cx: 1.5,
                cy: 1.0
            }
        );
        assert_eq!(&frame.rgb[..6], &[2, 1, 0, 5, 4, 3], "bgr8 became rgb");
        assert_eq!(frame.depth_m[0], 1.0);
        assert_eq!(frame.depth_m[11], 1.011);
        let pose = h.t_world_camera().unwrap();
        let expected = cgfm_core::camera::t_world_camera(2.0, -1.0, 0.5, 0.88);
        assert!((pose.translation.vector - expected.translation.vector).norm() < 1e-12);
        assert!(pose.rotation.angle_to(&expected.rotation) < 1e-9);
        assert_eq!(frame.odometry.frame_seq, 1);
        assert_eq!((frame.odometry.x_m, frame.odometry.y_m), (2.0, -1.0));
        assert_eq!(inbound.unpaired(), 2);
    }

    #[test]
    fn bad_camera_input_is_refused_and_the_state_survives() {
        let mut inbound = RosInbound::new(0.02, CameraMount::level(0.88));
        let too_big = encode_image(stamp(0), "c", 641, 1, PixelFormat::Rgb8, &[0; 3 * 641]);
        let error = inbound
            .translate(RosMessage::CameraImage, &too_big, 0)
            .unwrap_err()
            .to_string();
        assert!(error.contains("larger than the 640x480"), "{error}");
        let mut nan = odometry(f64::NAN, 0.0);
        assert!(inbound.translate(RosMessage::Odometry, &nan, 0).is_err());
        nan.truncate(40);
        assert!(matches!(
            inbound.translate(RosMessage::Odometry, &nan, 0),
            Err(RosRefusal::Cdr(ros2::CdrError::Truncated { .. }))
        ));
        let mut big_endian = info(4, 3);
        big_endian[1] = 0;
        assert!(
            inbound
                .translate(RosMessage::CameraInfo, &big_endian, 0)
                .is_err()
        );
        // A CameraInfo of another size: the pair is counted, no frame.
        nothing(inbound.translate(RosMessage::CameraInfo, &info(8, 6), 0));
        nothing(inbound.translate(RosMessage::Odometry, &odometry(0.0, 0.0), 0));
        nothing(inbound.translate(RosMessage::CameraImage, &colour(0), 0));
        nothing(inbound.translate(RosMessage::CameraImage, &depth_mm(0), 0));
        assert_eq!(inbound.unpaired(), 2);
        nothing(inbound.translate(RosMessage::CameraInfo, &info(4, 3), 0));
        nothing(inbound.translate(RosMessage::CameraImage, &colour(50), 0));
        assert!(matches!(
            inbound.translate(RosMessage::CameraImage, &depth_mm(55), 0),
            Ok(FromRos::Frame(_))
        ));
    }

    #[test]
    fn text_and_image_goals_become_goals_and_bad_ones_are_refused() {
        let mut inbound = RosInbound::new(0.02, CameraMount::level(0.88));
        let Ok(FromRos::Goal(text)) = inbound.translate(
            RosMessage::GoalString,
            &ros2::encode_string("the red chair"),
            0,
        ) else {
            panic!("no text goal");
        };
        assert_eq!(text.spec, GoalSpec::Language("the red chair".into()));
        assert_eq!(text.subtask_index, 0);
        let Ok(FromRos::Goal(image)) = inbound.translate(RosMessage::GoalImage, &colour(0), 0)
        else {
            panic!("no image goal");
        };
        assert_eq!(image.subtask_index, 1);
        let GoalSpec::Image(crop) = image.spec else {
            panic!("not an image goal");
        };
        assert_eq!((crop.width, crop.height, crop.rgb.len()), (4, 3, 36));
        assert_eq!(&crop.rgb[..3], &[2, 1, 0]);

        let error = inbound
            .translate(RosMessage::GoalImage, &depth_mm(0), 0)
            .unwrap_err()
            .to_string();
        assert!(error.contains("rgb8 or bgr8"), "{error}");
        let empty = ros2::encode_string("  ");
        assert!(matches!(
            inbound.translate(RosMessage::GoalString, &empty, 0),
            Err(RosRefusal::Goal(GoalError::EmptyText))
        ));
        let huge = encode_image(stamp(0), "c", 4096, 1, PixelFormat::Rgb8, &[0; 3 * 4096]);
        assert!(matches!(
            inbound.translate(RosMessage::GoalImage, &huge, 0),
            Err(RosRefusal::Goal(GoalError::ImageSize { .. }))
        ));
        // Refused goals took no subtask index.
        let Ok(FromRos::Goal(next)) =
            inbound.translate(RosMessage::GoalString, &ros2::encode_string("a bed"), 0)
        else {
            panic!("no goal");
        };
        assert_eq!(next.subtask_index, 2);
    }
}
