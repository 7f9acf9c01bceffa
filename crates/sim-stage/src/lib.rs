//! The embedded simulator as the process graph's robot, kept apart from the robot's own
//! stages so that mapping, field, reasoning and planner never link the simulator:
//!
//! - [`SimStage`] — renders `sensor/rgbd` with its `sensor/odometry` and the simulated
//!   detector's `perception/detections`, publishes `task/goal`, applies `nav/action` and
//!   scores each subtask; lock-step or free-running, one episode or many.
//! - [`RobotSimStage`] — the simulator as a robot (camera and base drivers): velocity
//!   commands in, continuous motion, frames at the camera rate, operator goals.
//! - [`demo_episode`] — the episode a seed gives, derived exactly as `cgfm eval` derives
//!   it, so that the graph and the in-process run can be compared.
//! - [`simulated_detector`] — the simulated detector behind the perception stage's
//!   `chain = "simulated"` (labels recovered by ray casting a scene file).
//! - [`truth`] — the simulated detector as a perception process on the simulator's own
//!   labels (`sim/truth`): the demo graph's perception stage, exact to the in-process run.
//!
//! The binary `cgfm-sim-stage` wires [`SimStage`] to the bus.

mod episode;
mod robot;
mod scoring;
mod sim_stage;
pub mod simulated_detector;
pub mod truth;

pub use episode::{DemoEpisode, demo_episode, demo_episode_at};
pub use robot::{RobotEpisodes, RobotSimConfig, RobotSimCounters, RobotSimStage};
pub use sim_stage::{EpisodeResult, NextEpisode, SimStage, SimStageConfig};

/// Why the simulator stage could not be built or stopped working.
#[derive(Debug, thiserror::Error)]
pub enum SimStageError {
    #[error("simulator: {0}")]
    Sim(#[from] cgfm_sim::SimError),
    #[error("scene: {0}")]
    Scene(#[from] cgfm_sim::SceneError),
    #[error("episode generation: {0}")]
    Episode(String),
    #[error("{0}")]
    Config(String),
    #[error("subtask {subtask}: no goal the agent can be given")]
    NoGoal { subtask: usize },
    #[error(transparent)]
    Stages(#[from] cgfm_stages::StagesError),
}

impl From<SimStageError> for cgfm_stage::StageError {
    fn from(error: SimStageError) -> Self {
        cgfm_stage::StageError::Failed {
            stage: String::new(),
            reason: error.to_string(),
        }
    }
}
