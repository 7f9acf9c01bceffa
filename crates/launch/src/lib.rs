//! The launcher: reads a graph file, starts each stage as its own process, supervises it
//! (restart policy, health timeout, stale-resource cleanup) and answers control requests.
//! It must not know what any stage does: stages are commands, names and policies.
//!
//! - [`access`]: the owner-only launcher folder and the peer check on its socket.
//! - [`config`]: the graph file (TOML), refused before anything starts when a key is
//!   unknown, a value is bad, a name repeats or a binary is missing.
//! - [`supervisor`]: the supervision loop ([`supervisor::launch`]).
//! - [`control`]: the JSON-lines protocol on the launcher's Unix socket, used by
//!   `cgfm ctl` ([`control::request`]).
//! - [`tail`]: the last stderr lines of a child, quoted when it fails.
//! - [`harness`]: a graph launched as a child `cgfm launch` ([`harness::LaunchedGraph`]),
//!   for the tools and tests that run and watch whole graphs.

pub mod access;
pub mod config;
pub mod control;
pub mod harness;
mod resolve;
pub mod supervisor;
pub mod tail;

pub use config::{ConfigError, GraphConfig, RestartPolicy, StageConfig};
pub use resolve::resolve_command;
pub use supervisor::{LaunchError, LaunchOptions, StageFailure, launch};
pub use tail::LineTail;
