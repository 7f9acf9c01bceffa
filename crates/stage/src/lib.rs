//! The stage runtime: drives a transport-free stage (`handle(msg)`, `tick(now)`) at its
//! rate over the bus, publishes its heartbeat and shuts down cleanly on SIGTERM/SIGINT.
//! It must not contain any stage's logic (the example stages in [`examples`] are plain
//! structs that the runtime drives like any other).
//!
//! A stage binary's `main` is: options from the environment the launcher sets
//! ([`StageOptions::from_env`]), build the stage struct, [`run`] it.

mod embed;
pub mod examples;
mod metrics;
mod options;
mod runtime;
mod snapshot;

pub use cgfm_bus::monotonic_now_ns;
pub use embed::{
    Answered, CLIENT_CACHE_ENTRIES, DEFAULT_PATIENCE, RemoteEmbedder, answer_embed_request,
};
pub use metrics::RATE_WINDOW;
pub use options::StageOptions;
pub use runtime::{Input, Outbox, Stage, run, run_main};
pub use snapshot::{SNAPSHOT_TIMEOUT, request_graph_snapshot};

/// Why a stage or its runtime failed.
#[derive(Debug, thiserror::Error)]
pub enum StageError {
    #[error(transparent)]
    Bus(#[from] cgfm_bus::BusError),
    #[error("bad stage option {key}: {reason}")]
    Option { key: &'static str, reason: String },
    #[error("stage `{stage}` failed: {reason}")]
    Failed { stage: String, reason: String },
    #[error("{what}: {source}")]
    Io {
        what: String,
        source: std::io::Error,
    },
    /// An input (or request) the stage cannot use: undecodable bytes, impossible sizes,
    /// NaN where numbers must be finite. The runtime logs and counts it
    /// (`rejected_inputs`) and keeps running: bad input never stops a stage.
    #[error("rejected input on `{channel}`: {reason}")]
    BadInput { channel: String, reason: String },
}

impl StageError {
    /// A [`StageError::BadInput`] on `channel` (a channel or service name).
    pub fn bad_input(channel: impl Into<String>, reason: impl std::fmt::Display) -> Self {
        StageError::BadInput {
            channel: channel.into(),
            reason: reason.to_string(),
        }
    }
}
