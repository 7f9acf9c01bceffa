//! The stage logic of cgfm's process graph (docs/process-graph.md), transport-free:
//! plain structs implementing [`cgfm_stage::Stage`] (`handle(msg)` / `tick(now)`), which
//! the bus adapter in `cgfm-stage` drives in each stage binary and which tests drive
//! directly.
//!
//! - [`PerceptionStage`] — a [`perception_stage::Detector`] on the newest `sensor/rgbd`
//!   frame (`perception/detections`).
//! - [`MappingStage`] — occupancy grid and scene graph (`map/occupancy`, `graph/delta`,
//!   the `graph/snapshot` service), checkpointed.
//! - [`FieldStage`] — the semantic-frontier field of the current goal (`field/frontiers`).
//! - [`ReasoningStage`] — decisions and verification (`nav/destination`,
//!   `reason/verdict`).
//! - [`PlannerStage`] — routes and actions (`nav/action`, `nav/status`; `nav/path` for a
//!   continuous controller).
//! - [`ControllerStage`] — continuous base control (`control/cmd_vel`).
//! - [`GoalStage`] — operator goals on a robot (`task/command`, `task/goal`,
//!   `task/status`).
//!
//! They run `cgfm-agent`'s stage logics (`MapBuilder`, `FieldTracker`, `Navigator`,
//! `RoutePlanner`) in the order the in-process `Agent` calls them, so in lock-step, for
//! one seed, the graph and `cgfm eval` give identical per-subtask results. This crate
//! must not reimplement any algorithm (they live in `cgfm-core` and `cgfm-agent`), open
//! bus ports (that is `cgfm-stage`'s job), or link the simulator: the robot runs these
//! stages, and the simulator's own stage is `cgfm-sim-stage`.

mod checkpoint;
mod controller_stage;
mod field_stage;
pub mod files;
pub mod frames;
mod goal_stage;
pub mod latency;
mod mapping_stage;
pub mod perception_stage;
mod planner_stage;
mod reasoning_stage;
#[cfg(test)]
mod recorder;
pub mod replica;

pub use checkpoint::{
    CheckpointError, Checkpointed, MAX_CHECKPOINT_BYTES, read_checkpoint, write_checkpoint,
};
pub use controller_stage::{ControllerStage, ControllerStageConfig};
pub use field_stage::FieldStage;
pub use goal_stage::{GoalStage, GoalStageConfig};
pub use mapping_stage::{MappingCheckpoint, MappingStage, MappingStageConfig};
pub use perception_stage::{PerceptionStage, PerceptionStatus};
pub use planner_stage::{PlannerStage, PlannerStageConfig};
pub use reasoning_stage::{MotionGate, ReasoningStage, ReasoningStageConfig};

/// Why a stage could not be built or stopped working.
#[derive(Debug, thiserror::Error)]
pub enum StagesError {
    #[error("episode generation: {0}")]
    Episode(String),
    #[error("agent: {0}")]
    Agent(#[from] cgfm_agent::AgentError),
    #[error("picture: {0}")]
    Picture(#[from] cgfm_picture::PngError),
    #[error("{what}: {source}")]
    Io {
        what: String,
        source: std::io::Error,
    },
    #[error(transparent)]
    Checkpoint(#[from] CheckpointError),
}

impl From<StagesError> for cgfm_stage::StageError {
    fn from(error: StagesError) -> Self {
        cgfm_stage::StageError::Failed {
            stage: String::new(),
            reason: error.to_string(),
        }
    }
}
