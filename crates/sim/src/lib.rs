//! The embedded simulator: the GOAT-Bench analogue every cgfm measurement runs on. It
//! holds scenes (procedural houses and imported AI2-THOR rooms), renders RGB-D and
//! instance labels by ray casting, moves a 0.17 m-radius agent with collision, generates
//! GOAT-style lifelong episodes (category, language and image goals with viewpoints),
//! scores them with GOAT-Bench's SR/SPL, and stands in for the detector with simulated
//! perception.
//!
//! What it must not do: hand ground truth to the agent. Instance labels, object ids,
//! target identity, the navigable grid and geodesic distances stay inside this crate's
//! detector and metrics; the agent-facing API returns only RGB-D frames, its pose and
//! `Detection`s. No I/O either: callers read and write files.

pub mod ai2thor;
pub mod bench;
pub mod body;
pub mod colour;
pub mod episode;
pub mod error;
pub mod furniture;
pub mod generate;
pub mod mesh;
pub mod metrics;
pub mod navgrid;
pub mod noise;
pub mod oracle;
pub mod perception;
pub mod picture;
pub mod render;
pub mod scene;
pub mod shapes;
pub mod simulator;

pub use error::{EpisodeError, ImportError, SceneError, SimError};
pub use simulator::{GoalSpec, Observation, SimConfig, Simulator, StepEvent};
