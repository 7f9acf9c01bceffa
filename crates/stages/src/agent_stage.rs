//! [`AgentStage`]: the CGFM-Nav loop fed from the graph's channels.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use cgfm_agent::runner::draw;
use cgfm_agent::{Agent, AgentAction, AgentObservation, GoalSpec as AgentGoal};
use cgfm_core::camera::PinholeIntrinsics;
use cgfm_core::detection::Detection;
use cgfm_core::graph::{GoalId, SceneGraph};
use cgfm_core::grid::OccupancyGrid;
use cgfm_stage::{Input, Outbox, Stage, StageError};
use cgfm_wire::nav::{ACTION, Action, NavAction};
use cgfm_wire::perception::{DETECTIONS, DetectionBatch};
use cgfm_wire::sensor::{ODOMETRY, Odometry, RGBD, RgbdFrame};
use cgfm_wire::task::{GOAL, Goal, GoalSpec as WireGoal};
use cgfm_wire::{Channel, decode};
use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion};

use crate::StagesError;
use crate::checkpoint::{read_checkpoint, write_checkpoint};
use crate::picture::write_png;

/// How the agent stage runs.
#[derive(Clone, Debug, Default)]
pub struct AgentStageConfig {
    /// Write `subtask_<k>.png` (map, field, graph, trajectory) here when a subtask ends.
    pub pictures_dir: Option<PathBuf>,
    /// Checkpoint the scene graph and the grid here (and reload them on start).
    pub checkpoint_path: Option<PathBuf>,
    /// Frames between checkpoints (0: only on shutdown). In lock-step, 1 loses nothing
    /// even on SIGKILL.
    pub checkpoint_every_frames: u32,
}

/// What the agent stage checkpoints: the memory that outlives a subtask.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct AgentCheckpoint {
    /// The last frame whose observations it contains.
    pub frame_seq: Option<u64>,
    pub graph: SceneGraph,
    pub grid: Option<OccupancyGrid>,
}

impl AgentCheckpoint {
    /// Reads a checkpoint written by [`AgentStage`]; `Ok(None)` when there is none.
    pub fn read(path: &Path) -> Result<Option<Self>, StagesError> {
        read_checkpoint(path)
    }
}

/// The depth frame kept from shared memory until its detections and odometry arrive.
struct HeldFrame {
    seq: u64,
    t_world_camera: Isometry3<f64>,
    intrinsics: PinholeIntrinsics,
    depth_m: Vec<f32>,
}

/// The agent stage: `task/goal`, `perception/detections`, `sensor/odometry`,
/// `sensor/rgbd` in; `nav/action` out. A frame is handled once its detections and
/// odometry (same `frame_seq`) and the goal of its subtask are there.
pub struct AgentStage {
    agent: Agent,
    config: AgentStageConfig,
    subtask: Option<u32>,
    frame: Option<HeldFrame>,
    detections: BTreeMap<u64, Vec<Detection>>,
    odometry: BTreeMap<u64, Odometry>,
    /// The last frame handled and the action sent for it (sent again if the frame is).
    last: Option<NavAction>,
    action_seq: u64,
    trajectory: Vec<[f64; 2]>,
    picture_pending: bool,
    frames_since_checkpoint: u32,
}

impl AgentStage {
    /// Builds the stage; with a checkpoint path, the graph and grid found there are
    /// restored into `agent` first.
    pub fn new(mut agent: Agent, config: AgentStageConfig) -> Result<Self, StagesError> {
        if let Some(path) = &config.checkpoint_path
            && let Some(checkpoint) = AgentCheckpoint::read(path)?
        {
            tracing::info!(
                nodes = checkpoint.graph.node_count(),
                frame_seq = ?checkpoint.frame_seq,
                "restored the scene graph and grid from {}",
                path.display()
            );
            agent.restore_memory(checkpoint.graph, checkpoint.grid);
        }
        Ok(Self {
            agent,
            config,
            subtask: None,
            frame: None,
            detections: BTreeMap::new(),
            odometry: BTreeMap::new(),
            last: None,
            action_seq: 0,
            trajectory: Vec::new(),
            picture_pending: false,
            frames_since_checkpoint: 0,
        })
    }

    /// Writes the checkpoint (graph, grid, last frame) if a path is configured.
    pub fn checkpoint(&mut self) -> Result<(), StagesError> {
        let Some(path) = &self.config.checkpoint_path else {
            return Ok(());
        };
        self.frames_since_checkpoint = 0;
        let checkpoint = AgentCheckpoint {
            frame_seq: self.last.map(|l| l.frame_seq),
            graph: self.agent.graph().clone(),
            grid: self.agent.grid().cloned(),
        };
        write_checkpoint(path, &checkpoint)
    }

    pub fn agent(&self) -> &Agent {
        &self.agent
    }

    fn on_goal(&mut self, goal: Goal) -> Result<(), StagesError> {
        if self.subtask.is_some_and(|s| goal.subtask_index <= s) {
            return Ok(()); // a repeat of the current goal
        }
        self.write_picture()?;
        let spec = match goal.spec {
            WireGoal::Category(category) => AgentGoal::Category { category },
            WireGoal::Language(description) => AgentGoal::Language { description },
            WireGoal::ImageDetections {
                detections,
                width_px,
                height_px,
            } => AgentGoal::Image {
                detections,
                width_px,
                height_px,
            },
            WireGoal::Image(_) => {
                // Pixels would need an image detector in this stage; the simulator sends
                // the detector's view of the picture instead.
                tracing::warn!(
                    subtask = goal.subtask_index,
                    "image goal without detections: treated as unknown category"
                );
                AgentGoal::Category {
                    category: "object".to_owned(),
                }
            }
        };
        self.agent
            .begin_subtask(GoalId(u64::from(goal.subtask_index)), spec)?;
        self.subtask = Some(goal.subtask_index);
        self.trajectory.clear();
        self.picture_pending = self.config.pictures_dir.is_some();
        tracing::info!(subtask = goal.subtask_index, "subtask started");
        Ok(())
    }

    fn write_picture(&mut self) -> Result<(), StagesError> {
        let (Some(dir), Some(k)) = (&self.config.pictures_dir, self.subtask) else {
            return Ok(());
        };
        if !self.picture_pending {
            return Ok(());
        }
        self.picture_pending = false;
        let canvas = draw(&self.agent, &self.trajectory, &[]);
        write_png(&dir.join(format!("subtask_{k:02}.png")), &canvas)
    }

    fn hold_frame(&mut self, frame: &RgbdFrame) {
        let h = &frame.header;
        if frame.validate().is_err() {
            tracing::warn!(seq = h.seq, "dropping an invalid frame");
            return;
        }
        if self.last.is_some_and(|l| l.frame_seq == h.seq) {
            return; // resent; the action goes out again in try_step
        }
        let [x, y, z] = h.t_world_camera_xyz_m;
        let [qx, qy, qz, qw] = h.t_world_camera_quat_xyzw;
        // The quaternion's coordinates travel bit for bit, so this is the sender's pose.
        let rotation = UnitQuaternion::new_unchecked(Quaternion::new(qw, qx, qy, qz));
        self.frame = Some(HeldFrame {
            seq: h.seq,
            t_world_camera: Isometry3::from_parts(Translation3::new(x, y, z), rotation),
            intrinsics: PinholeIntrinsics {
                fx: h.intrinsics.fx,
                fy: h.intrinsics.fy,
                cx: h.intrinsics.cx,
                cy: h.intrinsics.cy,
                width: h.width,
                height: h.height,
            },
            depth_m: frame.depth_used_m().to_vec(),
        });
    }

    fn try_step(&mut self, out: &mut dyn Outbox) -> Result<(), StageError> {
        let Some(frame) = &self.frame else {
            return Ok(());
        };
        let seq = frame.seq;
        if let Some(last) = self.last.filter(|l| l.frame_seq == seq) {
            // The sender did not get our action for this frame yet.
            self.frame = None;
            return out.message(&last);
        }
        let (Some(odometry), Some(detections)) =
            (self.odometry.get(&seq), self.detections.get(&seq))
        else {
            return Ok(());
        };
        if self.subtask != Some(odometry.subtask_index) {
            return Ok(()); // wait for the goal of the frame's subtask
        }
        let action = self
            .agent
            .handle(&AgentObservation {
                frame_seq: seq,
                x_m: odometry.x_m,
                y_m: odometry.y_m,
                yaw_rad: odometry.yaw_rad,
                t_world_camera: &frame.t_world_camera,
                intrinsics: &frame.intrinsics,
                depth_m: &frame.depth_m,
                detections,
            })
            .map_err(StagesError::from)?;
        self.trajectory.push([odometry.x_m, odometry.y_m]);
        self.action_seq += 1;
        let message = NavAction {
            seq: self.action_seq,
            frame_seq: seq,
            action: match action {
                AgentAction::MoveForward => Action::MoveForward,
                AgentAction::TurnLeft => Action::TurnLeft,
                AgentAction::TurnRight => Action::TurnRight,
                AgentAction::Stop => Action::Stop,
            },
        };
        self.last = Some(message);
        self.frame = None;
        self.detections = self.detections.split_off(&(seq + 1));
        self.odometry = self.odometry.split_off(&(seq + 1));
        if action == AgentAction::Stop {
            self.write_picture()?;
        }
        self.frames_since_checkpoint += 1;
        let every = self.config.checkpoint_every_frames;
        if every > 0 && self.frames_since_checkpoint >= every {
            self.checkpoint()?;
        }
        out.message(&message)
    }
}

impl Drop for AgentStage {
    /// The last subtask may end on the step budget, with no later goal to trigger its
    /// picture: write it when the stage stops.
    fn drop(&mut self) {
        if let Err(error) = self.write_picture() {
            tracing::warn!("subtask picture: {error}");
        }
        if let Err(error) = self.checkpoint() {
            tracing::warn!("checkpoint on shutdown: {error}");
        }
    }
}

impl Stage for AgentStage {
    fn inputs(&self) -> Vec<Channel> {
        vec![GOAL, DETECTIONS, ODOMETRY, RGBD]
    }

    fn outputs(&self) -> Vec<Channel> {
        vec![ACTION]
    }

    fn handle(&mut self, input: Input<'_>, out: &mut dyn Outbox) -> Result<(), StageError> {
        match input {
            Input::Frame(frame) => self.hold_frame(frame),
            Input::Grid(_) => {}
            Input::Message { channel, bytes } if channel == GOAL => match decode::<Goal>(bytes) {
                Ok(goal) => self.on_goal(goal)?,
                Err(e) => tracing::warn!("dropping an undecodable task/goal: {e}"),
            },
            Input::Message { channel, bytes } if channel == DETECTIONS => {
                match decode::<DetectionBatch>(bytes) {
                    Ok(batch) if self.last.is_none_or(|l| batch.frame_seq > l.frame_seq) => {
                        self.detections.insert(batch.frame_seq, batch.detections);
                    }
                    Ok(_) => {}
                    Err(e) => tracing::warn!("dropping undecodable detections: {e}"),
                }
            }
            Input::Message { channel, bytes } if channel == ODOMETRY => {
                match decode::<Odometry>(bytes) {
                    Ok(odometry) if self.last.is_none_or(|l| odometry.frame_seq > l.frame_seq) => {
                        self.odometry.insert(odometry.frame_seq, odometry);
                    }
                    Ok(_) => {}
                    Err(e) => tracing::warn!("dropping undecodable odometry: {e}"),
                }
            }
            Input::Message { .. } => {}
        }
        self.try_step(out)
    }

    fn tick(&mut self, _now: std::time::Duration, out: &mut dyn Outbox) -> Result<(), StageError> {
        self.try_step(out)
    }

    /// A restarted frame source numbers its frames from scratch: forget the sequence
    /// numbers (the map and graph stay; the goal arrives again).
    fn peer_restarted(&mut self, peer: &str, _out: &mut dyn Outbox) -> Result<(), StageError> {
        tracing::info!(peer, "peer restarted: frame sequence numbers reset");
        self.last = None;
        self.frame = None;
        self.subtask = None;
        self.detections.clear();
        self.odometry.clear();
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::picture::write_bytes_atomic;

    #[test]
    fn checkpoint_read_is_none_when_missing_and_an_error_on_garbage() {
        let dir = std::env::temp_dir().join(format!("cgfm-stages-ckpt-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        let path = dir.join("agent-checkpoint.bin");
        assert!(
            AgentCheckpoint::read(&path)
                .expect("missing is fine")
                .is_none()
        );
        std::fs::write(&path, [0xff, 0x00, 0x13]).expect("write");
        assert!(AgentCheckpoint::read(&path).is_err());
        let checkpoint = AgentCheckpoint {
            frame_seq: Some(41),
            graph: SceneGraph::new(),
            grid: Some(OccupancyGrid::new(-1.0, -1.0, 0.05, 40, 40).expect("grid")),
        };
        let bytes = bincode::serde::encode_to_vec(&checkpoint, bincode::config::standard())
            .expect("encode");
        write_bytes_atomic(&path, &bytes).expect("write");
        assert_eq!(
            AgentCheckpoint::read(&path).expect("read"),
            Some(checkpoint)
        );
        let _ = std::fs::remove_dir_all(&dir);
    }
}
