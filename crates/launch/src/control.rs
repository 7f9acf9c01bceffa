//! The control protocol between `cgfm ctl` and a running launcher: one JSON request line,
//! one JSON response line, over the Unix socket `<runtime>/<domain>/launcher.sock`, where
//! `<runtime>` is `$XDG_RUNTIME_DIR/cgfm` or `/tmp/cgfm-<uid>` ([`crate::access`]: both
//! ends accept only their own uid).

use std::io::{BufRead, BufReader, Write};
use std::os::unix::net::UnixStream;
use std::path::PathBuf;
use std::time::Duration;

use cgfm_wire::status::{ChannelActivity, Heartbeat, StageCounters};
use serde::{Deserialize, Serialize};

/// Folder of a domain's launcher files (owner-only, [`crate::access`]).
pub fn domain_dir(domain: &str) -> PathBuf {
    crate::access::runtime_base().join(domain)
}

/// The launcher's control socket for `domain`.
pub fn socket_path(domain: &str) -> PathBuf {
    domain_dir(domain).join("launcher.sock")
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "request", rename_all = "kebab-case")]
pub enum Request {
    Status,
    /// Stop the stage's process and start it again now (not counted as a crash).
    Restart {
        stage: String,
    },
    /// Stop the stage and keep it down.
    Stop {
        stage: String,
    },
    /// Start `command args…` for the stage; switch over once it heartbeats, then stop the
    /// old process. If the new one fails to become healthy, keep the old one.
    Replace {
        stage: String,
        command: String,
        args: Vec<String>,
    },
}

/// What a stage reports in its newest heartbeat (see [`Heartbeat`] for each field).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct StageMetrics {
    /// The heartbeat's totals, as top-level keys of the JSON.
    #[serde(flatten)]
    pub counters: StageCounters,
    /// Inputs handled per second over the last ≈ 2 s.
    pub rate_hz: f64,
    /// Duration of the stage's last `handle`, milliseconds.
    pub last_latency_ms: Option<f64>,
    /// Age of the last frame when handled, milliseconds (monotonic stamps only).
    pub last_frame_age_ms: Option<f64>,
    pub channels: Vec<ChannelActivity>,
    /// Stage-specific values, e.g. `graph_nodes`.
    pub gauges: Vec<(String, f64)>,
}

impl From<&Heartbeat> for StageMetrics {
    fn from(beat: &Heartbeat) -> Self {
        StageMetrics {
            counters: beat.counters,
            rate_hz: beat.rate_hz,
            last_latency_ms: beat.last_latency_ms,
            last_frame_age_ms: beat.last_frame_age_ms,
            channels: beat.channels.clone(),
            gauges: beat.gauges.clone(),
        }
    }
}

impl StageMetrics {
    /// The value of gauge `name`, if the stage reports it.
    pub fn gauge(&self, name: &str) -> Option<f64> {
        self.gauges
            .iter()
            .find(|(gauge, _)| gauge == name)
            .map(|(_, value)| *value)
    }
}

/// One stage as `ctl status` shows it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StageStatus {
    pub name: String,
    /// The current process, if one is alive.
    pub pid: Option<u32>,
    /// `starting`, `running`, `restarting`, `stopping`, `stopped`, `exited` or `failed`.
    pub state: String,
    /// Times the stage was started again after its first start.
    pub restarts: u32,
    /// Age of the current process, seconds.
    pub uptime_s: Option<f64>,
    /// Time since the current process's last heartbeat, milliseconds.
    pub ms_since_heartbeat: Option<u64>,
    pub command: String,
    /// How the last process ended, e.g. `exit status: 1` or `killed: no heartbeat for 500 ms`.
    pub last_exit: Option<String>,
    /// The last lines the stage wrote to stderr, once it is down (`failed` or `exited`).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub last_stderr: Vec<String>,
    /// From the newest heartbeat: counters, rates, latencies, channels, gauges.
    pub metrics: StageMetrics,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "response", rename_all = "kebab-case")]
pub enum Response {
    Status {
        domain: String,
        stages: Vec<StageStatus>,
    },
    Done {
        message: String,
    },
    Error {
        message: String,
    },
}

/// Why a control request got no answer.
#[derive(Debug, thiserror::Error)]
pub enum ControlError {
    #[error(
        "no launcher answers on {path} (is `cgfm launch` running with this --domain?): {source}"
    )]
    Connect {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("talking to the launcher on {path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("the launcher sent an unreadable answer: {0}")]
    Protocol(String),
    #[error("launcher of `{domain}`: {source}")]
    Access {
        domain: String,
        source: crate::access::AccessError,
    },
}

/// Sends one request to the launcher of `domain` and waits up to `timeout` for its answer.
pub fn request(
    domain: &str,
    request: &Request,
    timeout: Duration,
) -> Result<Response, ControlError> {
    let path = socket_path(domain);
    let io = |source| ControlError::Io {
        path: path.clone(),
        source,
    };
    let access = |source| ControlError::Access {
        domain: domain.to_owned(),
        source,
    };
    // Only a folder of our own: another user's folder may hold a socket posing as ours.
    for dir in [crate::access::runtime_base(), domain_dir(domain)] {
        crate::access::check_private_dir(&dir).map_err(access)?;
    }
    let mut stream = UnixStream::connect(&path).map_err(|source| ControlError::Connect {
        path: path.clone(),
        source,
    })?;
    crate::access::check_peer(&stream).map_err(access)?;
    stream.set_read_timeout(Some(timeout)).map_err(io)?;
    let mut line =
        serde_json::to_string(request).map_err(|e| ControlError::Protocol(e.to_string()))?;
    line.push('\n');
    stream.write_all(line.as_bytes()).map_err(io)?;
    let mut answer = String::new();
    BufReader::new(&stream).read_line(&mut answer).map_err(io)?;
    serde_json::from_str(&answer).map_err(|e| ControlError::Protocol(format!("{e}: {answer:?}")))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn requests_round_trip_as_json_lines() {
        let replace = Request::Replace {
            stage: "sink".into(),
            command: "cgfm-frame-sink".into(),
            args: vec!["--report".into(), "/tmp/x".into()],
        };
        let json = serde_json::to_string(&replace).expect("encode");
        assert!(!json.contains('\n'));
        assert_eq!(
            serde_json::from_str::<Request>(&json).expect("decode"),
            replace
        );
        assert!(serde_json::from_str::<Request>(r#"{"request":"explode"}"#).is_err());
    }
}
