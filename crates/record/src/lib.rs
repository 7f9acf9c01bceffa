//! Recording and replay of a running graph, in MCAP (the rosbag2 default format; the
//! `mcap` crate writes and reads it, the `foxglove` crate supplies the viewer schemas).
//!
//! - [`RecorderStage`] subscribes to chosen channels and writes two kinds of MCAP channel:
//!   the raw wire bytes of every recorded channel (message encoding `cgfm`, the schema id
//!   and version in the channel metadata; [`raw`]) for exact replay, and viewer channels in
//!   Foxglove's well-known schemas ([`viewer`]). It never slows the graph: its `handle` only
//!   copies into a bounded queue that a writer thread empties; what does not fit is
//!   dropped and counted.
//! - [`ReplayStage`] publishes a recording's sensor, odometry, detection and goal channels
//!   again, timed (`speed`) or lock-step (the next frame after the action for the current
//!   one, compared with the recorded action).
//!
//! It must not contain stage logic other than recording and replaying, nor know the
//! simulator: scores travel as the `task/result` message.

pub mod glance;
pub mod raw;
mod recorder;
mod replay;
pub mod viewer;

pub use glance::{Glance, GlanceGrid, GlanceShape, read_glance};
pub use recorder::{RecorderConfig, RecorderStage};
pub use replay::{
    Recording, RecordingEnd, ReplayConfig, ReplayMode, ReplayOutcome, ReplayStage, read_recording,
};

/// Why recording or replaying failed.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    #[error("{path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("{path}: MCAP: {source}")]
    Mcap {
        path: String,
        source: mcap::McapError,
    },
    #[error("unknown channel `{0}` (known: {known})", known = raw::known_names())]
    UnknownChannel(String),
    #[error("{path}: channel `{topic}`: {reason}")]
    BadRecord {
        path: String,
        topic: String,
        reason: String,
    },
    #[error("{path}: no replayable channel recorded (it holds {found})")]
    NothingToReplay { path: String, found: String },
    #[error("the recorder's writer stopped: {0}")]
    WriterGone(String),
}

impl From<RecordError> for cgfm_stage::StageError {
    fn from(error: RecordError) -> Self {
        cgfm_stage::StageError::Failed {
            stage: String::new(),
            reason: error.to_string(),
        }
    }
}
