//! What the stages keep of the channels between messages: a frame copied out of shared
//! memory, a grid converted to core's, and the per-frame join of lock-step mode.

use std::collections::BTreeMap;

use cgfm_agent::AgentObservation;
use cgfm_agent::planner::Pose2;
use cgfm_core::camera::PinholeIntrinsics;
use cgfm_core::detection::Detection;
use cgfm_core::grid::{OccupancyGrid, TraversableMask};
use cgfm_wire::sensor::{FrameError, Odometry, RgbdFrame};
use nalgebra::Isometry3;

/// A depth frame kept until its detections and odometry arrive.
pub struct HeldFrame {
    pub seq: u64,
    pub stamp_ns: u64,
    pub t_world_camera: Isometry3<f64>,
    pub intrinsics: PinholeIntrinsics,
    pub depth_m: Vec<f32>,
}

impl HeldFrame {
    /// Copies what mapping needs out of a shared-memory frame; an invalid frame (bad
    /// size, checksum, pose) is an error naming why.
    pub fn from_wire(frame: &RgbdFrame) -> Result<Self, String> {
        let h = &frame.header;
        let t_world_camera = frame
            .validate()
            .and_then(|()| h.t_world_camera())
            .map_err(|e| format!("frame {}: {e}", h.seq))?;
        Ok(Self {
            seq: h.seq,
            stamp_ns: h.stamp_ns,
            t_world_camera,
            intrinsics: h.pinhole_intrinsics(),
            depth_m: frame.depth_used_m().to_vec(),
        })
    }

    /// The frame as the agent's logic takes it.
    pub fn observation<'a>(
        &'a self,
        odometry: &Odometry,
        detections: &'a [Detection],
    ) -> AgentObservation<'a> {
        AgentObservation {
            frame_seq: self.seq,
            x_m: odometry.x_m,
            y_m: odometry.y_m,
            yaw_rad: odometry.yaw_rad,
            t_world_camera: &self.t_world_camera,
            intrinsics: &self.intrinsics,
            depth_m: &self.depth_m,
            detections,
        }
    }
}

/// An owned copy of a whole `sensor/rgbd` frame, colour included: the perception stage
/// keeps the newest frame between its arrival and the next tick, so it cannot hold the
/// shared-memory sample.
#[derive(Clone, Debug, PartialEq)]
pub struct CapturedFrame {
    pub seq: u64,
    pub stamp_ns: u64,
    pub t_world_camera: Isometry3<f64>,
    pub intrinsics: PinholeIntrinsics,
    pub rgb: Vec<u8>,
    pub depth_m: Vec<f32>,
}

impl CapturedFrame {
    /// Validates (size, unit and finite pose, checksum) and copies the meaningful pixels.
    pub fn copy_from(frame: &RgbdFrame) -> Result<Self, FrameError> {
        frame.validate()?;
        let h = &frame.header;
        Ok(Self {
            seq: h.seq,
            stamp_ns: h.stamp_ns,
            t_world_camera: h.t_world_camera()?,
            intrinsics: h.pinhole_intrinsics(),
            rgb: frame.rgb_used().to_vec(),
            depth_m: frame.depth_used_m().to_vec(),
        })
    }
}

/// The planar pose of an odometry message.
pub fn pose_of(odometry: &Odometry) -> Pose2 {
    Pose2 {
        x_m: odometry.x_m,
        y_m: odometry.y_m,
        yaw_rad: odometry.yaw_rad,
    }
}

/// A grid received on `map/occupancy` with the mask every stage derives from it.
pub struct ReceivedGrid {
    /// The frame the grid is up to date with.
    pub frame_seq: u64,
    pub grid: OccupancyGrid,
    pub mask: TraversableMask,
}

/// Messages of one kind waiting for the other parts of their frame, by frame sequence.
pub struct FrameQueue<T> {
    items: BTreeMap<u64, T>,
    capacity: usize,
}

impl<T> FrameQueue<T> {
    /// Keeps at most `capacity` frames (the oldest go first).
    pub fn new(capacity: usize) -> Self {
        Self {
            items: BTreeMap::new(),
            capacity: capacity.max(1),
        }
    }

    pub fn insert(&mut self, frame_seq: u64, item: T) {
        self.items.insert(frame_seq, item);
        while self.items.len() > self.capacity {
            self.items.pop_first();
        }
    }

    pub fn len(&self) -> usize {
        self.items.len()
    }

    pub fn is_empty(&self) -> bool {
        self.items.is_empty()
    }

    pub fn get(&self, frame_seq: u64) -> Option<&T> {
        self.items.get(&frame_seq)
    }

    pub fn take(&mut self, frame_seq: u64) -> Option<T> {
        self.items.remove(&frame_seq)
    }

    pub fn newest_seq(&self) -> Option<u64> {
        self.items.last_key_value().map(|(k, _)| *k)
    }

    /// Drops every frame up to and including `frame_seq`.
    pub fn drop_through(&mut self, frame_seq: u64) {
        self.items = self.items.split_off(&(frame_seq + 1));
    }

    /// Takes every frame, oldest first.
    pub fn drain_all(&mut self) -> Vec<(u64, T)> {
        std::mem::take(&mut self.items).into_iter().collect()
    }

    pub fn clear(&mut self) {
        self.items.clear();
    }
}

/// The agent's goal from a `task/goal` message.
pub fn agent_goal(spec: &cgfm_wire::task::GoalSpec) -> cgfm_agent::GoalSpec {
    use cgfm_agent::GoalSpec as AgentGoal;
    use cgfm_wire::task::GoalSpec as WireGoal;
    match spec {
        WireGoal::Category(category) => AgentGoal::Category {
            category: category.clone(),
        },
        WireGoal::Language(description) => AgentGoal::Language {
            description: description.clone(),
        },
        WireGoal::ImageDetections {
            detections,
            width_px,
            height_px,
        } => AgentGoal::Image {
            detections: detections.clone(),
            width_px: *width_px,
            height_px: *height_px,
        },
        WireGoal::Image(_) => {
            // Pixels would need an image detector in this stage; the simulator sends the
            // detector's view of the picture instead.
            tracing::warn!("image goal without detections: treated as an unknown category");
            AgentGoal::Category {
                category: "object".to_owned(),
            }
        }
    }
}

/// Decodes an enveloped message of `channel`; undecodable bytes are the sender's fault: a
/// [`StageError::BadInput`] the runtime counts, and the stage keeps running.
pub fn decode_input<M: cgfm_wire::Message>(
    channel: cgfm_wire::Channel,
    bytes: &[u8],
) -> Result<M, cgfm_stage::StageError> {
    cgfm_wire::decode::<M>(bytes).map_err(|e| cgfm_stage::StageError::bad_input(channel.name, e))
}

/// Core's grid from a `map/occupancy` sample; a lying header or cell is bad input.
pub fn decode_grid(
    grid: &cgfm_wire::map::OccupancyGrid,
) -> Result<OccupancyGrid, cgfm_stage::StageError> {
    grid.to_core()
        .map_err(|e| cgfm_stage::StageError::bad_input(cgfm_wire::map::OCCUPANCY.name, e))
}

/// The wire's action for the agent's.
pub fn wire_action(action: cgfm_agent::AgentAction) -> cgfm_wire::nav::Action {
    use cgfm_agent::AgentAction as A;
    use cgfm_wire::nav::Action as W;
    match action {
        A::MoveForward => W::MoveForward,
        A::TurnLeft => W::TurnLeft,
        A::TurnRight => W::TurnRight,
        A::Stop => W::Stop,
    }
}

/// The agent's action for the wire's.
pub fn agent_action(action: cgfm_wire::nav::Action) -> cgfm_agent::AgentAction {
    use cgfm_agent::AgentAction as A;
    use cgfm_wire::nav::Action as W;
    match action {
        W::MoveForward => A::MoveForward,
        W::TurnLeft => A::TurnLeft,
        W::TurnRight => A::TurnRight,
        W::Stop => A::Stop,
    }
}
