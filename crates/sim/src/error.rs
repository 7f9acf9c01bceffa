//! Typed errors of the simulator crate.

use thiserror::Error;

/// A scene file that cannot be used.
#[derive(Debug, Error)]
pub enum SceneError {
    #[error("scene file is not valid scene JSON: {0}")]
    Json(serde_json::Error),
    #[error("scene file is inconsistent: {0}")]
    Invalid(String),
}

/// An episode file that cannot be used, or episodes that cannot be generated.
#[derive(Debug, Error)]
pub enum EpisodeError {
    #[error("episode file is not valid episode JSON: {0}")]
    Json(serde_json::Error),
    #[error("episode file is inconsistent: {0}")]
    Invalid(String),
    #[error("cannot generate episodes for scene '{scene_id}': {reason}")]
    Generation { scene_id: String, reason: String },
}

/// An AI2-THOR metadata file that cannot be converted.
#[derive(Debug, Error)]
pub enum ImportError {
    #[error("AI2-THOR metadata is not valid JSON: {0}")]
    Json(serde_json::Error),
    #[error("AI2-THOR metadata has an unexpected shape: {0}")]
    Shape(String),
}

/// A bad argument to the simulator's runtime API.
#[derive(Debug, Error)]
pub enum SimError {
    #[error("the episode has no subtask {0}")]
    NoSuchSubtask(usize),
    #[error("the episode is finished")]
    EpisodeFinished,
    #[error("the body does not fit at ({x_m:.2}, {y_m:.2}) m (an obstacle, or not finite)")]
    BlockedStart { x_m: f64, y_m: f64 },
    #[error(transparent)]
    Episode(#[from] EpisodeError),
}
