//! The stage logic of cgfm's process graph (issue #8), transport-free: plain structs
//! implementing [`cgfm_stage::Stage`] (`handle(msg)` / `tick(now)`), which the bus
//! adapter in `cgfm-stage` drives in each stage binary and which tests drive directly.
//!
//! - [`SimStage`] — the simulator standing in for the robot: renders `sensor/rgbd`
//!   with its `sensor/odometry` and the simulated detector's `perception/detections`,
//!   publishes `task/goal`, applies `nav/action` and scores each subtask; lock-step or
//!   free-running, one episode or many.
//! - [`MappingStage`] — occupancy grid and scene graph (`map/occupancy`, `graph/delta`,
//!   the `graph/snapshot` service), checkpointed.
//! - [`FieldStage`] — the semantic-frontier field of the current goal (`field/frontiers`).
//! - [`ReasoningStage`] — decisions and verification (`nav/destination`,
//!   `reason/verdict`).
//! - [`PlannerStage`] — routes and actions (`nav/action`, `nav/status`).
//!
//! They run `cgfm-agent`'s stage logics (`MapBuilder`, `FieldTracker`, `Navigator`,
//! `RoutePlanner`) in the order the in-process `Agent` calls them, so in lock-step, for
//! one seed, the graph and `cgfm eval` give identical per-subtask results. This crate must not reimplement any algorithm (they live in
//! `cgfm-core` and `cgfm-agent`) nor open bus ports (that is `cgfm-stage`'s job).

mod checkpoint;
mod episode;
mod field_stage;
pub mod frames;
pub mod latency;
mod mapping_stage;
mod picture;
mod planner_stage;
mod reasoning_stage;
pub mod replica;
mod sim_stage;

pub use checkpoint::{read_checkpoint, write_checkpoint};
pub use episode::{DemoEpisode, demo_episode, demo_episode_at};
pub use field_stage::FieldStage;
pub use mapping_stage::{MappingCheckpoint, MappingStage, MappingStageConfig};
pub use planner_stage::{PlannerStage, PlannerStageConfig};
pub use reasoning_stage::{ReasoningStage, ReasoningStageConfig};
pub use sim_stage::{EpisodeResult, NextEpisode, SimStage, SimStageConfig};

/// Why a stage could not be built or stopped working.
#[derive(Debug, thiserror::Error)]
pub enum StagesError {
    #[error("simulator: {0}")]
    Sim(#[from] cgfm_sim::SimError),
    #[error("scene: {0}")]
    Scene(#[from] cgfm_sim::SceneError),
    #[error("episode generation: {0}")]
    Episode(String),
    #[error("agent: {0}")]
    Agent(#[from] cgfm_agent::AgentError),
    #[error("subtask {subtask}: no goal the agent can be given")]
    NoGoal { subtask: usize },
    #[error("{what}: {source}")]
    Io {
        what: String,
        source: std::io::Error,
    },
}

impl From<StagesError> for cgfm_stage::StageError {
    fn from(error: StagesError) -> Self {
        cgfm_stage::StageError::Failed {
            stage: String::new(),
            reason: error.to_string(),
        }
    }
}
