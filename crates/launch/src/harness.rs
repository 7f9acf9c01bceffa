//! [`LaunchedGraph`]: a graph started as a `cgfm launch` child process, for the tools
//! and tests that run a whole graph and watch it — `cgfm demo`, `drill`, `soak`,
//! `robot-eval`, `bench pipeline` and the system tests. One way to start it (its output
//! into a log file, SIGTERM to it when this process dies), to read its typed status
//! over the control socket, to wait for its stages, to kill or restart one, and to stop
//! it (SIGTERM, so the launcher stops its stages, then SIGKILL after a grace period).

use std::ffi::{OsStr, OsString};
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

use nix::sys::signal::{Signal, kill, killpg};
use nix::unistd::Pid;

use crate::control::{ControlError, Request, Response, StageStatus, request};

/// How long one status request may take.
const STATUS_TIMEOUT: Duration = Duration::from_secs(2);
/// Log lines an error quotes when the launcher ended.
pub const LOG_TAIL_LINES: usize = 20;

/// The files in a run folder (`$CGFM_RUN_DIR`) through which stages continue after a
/// restart: mapping's graph and grid, perception's detector stream. A new run must not
/// continue an earlier one's: [`clear_stage_state`] removes them.
pub const STAGE_STATE_FILES: [&str; 2] = ["mapping-checkpoint.bin", "perception-checkpoint.bin"];

/// Removes the [`STAGE_STATE_FILES`] an earlier run left in `run_dir` (those absent are
/// fine), so that a graph launched on it starts fresh.
pub fn clear_stage_state(run_dir: &Path) {
    for name in STAGE_STATE_FILES {
        let _ = std::fs::remove_file(run_dir.join(name));
    }
}

/// Why a launched graph cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum HarnessError {
    #[error("creating the launcher log {}: {source}", .path.display())]
    Log {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("starting `{} launch {}`: {source}", .cgfm.display(), .config.display())]
    Spawn {
        cgfm: PathBuf,
        config: PathBuf,
        source: std::io::Error,
    },
    #[error("waiting for the launcher: {0}")]
    Wait(std::io::Error),
    #[error("the launcher ended ({exit}); the end of {}:\n{}", .log.display(), .tail.join("\n"))]
    Ended {
        exit: ExitStatus,
        log: PathBuf,
        tail: Vec<String>,
    },
    #[error("timed out after {:.0} s waiting for {what}; the stages: {stages}", .timeout.as_secs_f64())]
    Timeout {
        what: String,
        timeout: Duration,
        stages: String,
    },
    #[error(transparent)]
    Control(#[from] ControlError),
    #[error("the launcher refused `{request}`: {message}")]
    Refused { request: String, message: String },
    #[error("no stage `{0}` in the graph")]
    NoStage(String),
    #[error("signalling {what} (pid {pid}): {source}")]
    Signal {
        what: String,
        pid: u32,
        source: nix::Error,
    },
}

/// How to launch a graph: `<cgfm> launch <config> --domain <domain> [args…]`.
#[derive(Clone, Debug)]
pub struct GraphSpec {
    /// The `cgfm` executable (a tool's own `current_exe`, a test's target folder).
    pub cgfm: PathBuf,
    pub config: PathBuf,
    pub domain: String,
    /// The launcher's stdout and stderr (and so its stages' log lines) go here.
    pub log_path: PathBuf,
    pub env: Vec<(OsString, OsString)>,
    /// More arguments to `cgfm launch`.
    pub args: Vec<OsString>,
    /// The launcher ends the graph with a non-zero exit once a stage gives up.
    pub exit_on_failure: bool,
    /// The launcher in a process group of its own, so that [`LaunchedGraph::stop`] can
    /// kill whatever it left behind (tests).
    pub own_process_group: bool,
}

impl GraphSpec {
    pub fn new(
        cgfm: impl Into<PathBuf>,
        config: impl Into<PathBuf>,
        domain: impl Into<String>,
        log_path: impl Into<PathBuf>,
    ) -> Self {
        Self {
            cgfm: cgfm.into(),
            config: config.into(),
            domain: domain.into(),
            log_path: log_path.into(),
            env: Vec::new(),
            args: Vec::new(),
            exit_on_failure: false,
            own_process_group: false,
        }
    }

    pub fn env(mut self, key: impl AsRef<OsStr>, value: impl AsRef<OsStr>) -> Self {
        self.env
            .push((key.as_ref().to_owned(), value.as_ref().to_owned()));
        self
    }

    pub fn arg(mut self, arg: impl AsRef<OsStr>) -> Self {
        self.args.push(arg.as_ref().to_owned());
        self
    }

    pub fn exit_on_failure(mut self) -> Self {
        self.exit_on_failure = true;
        self
    }

    pub fn own_process_group(mut self) -> Self {
        self.own_process_group = true;
        self
    }
}

/// A running `cgfm launch`; stopped when dropped.
pub struct LaunchedGraph {
    spec: GraphSpec,
    child: Option<Child>,
    exit: Option<ExitStatus>,
}

impl LaunchedGraph {
    /// Starts the launcher. It gets SIGTERM when this process dies (it then stops its
    /// stages), so no graph outlives the tool that started it.
    pub fn start(spec: GraphSpec) -> Result<Self, HarnessError> {
        let log = std::fs::File::create(&spec.log_path).map_err(|source| HarnessError::Log {
            path: spec.log_path.clone(),
            source,
        })?;
        let log_err = log.try_clone().map_err(|source| HarnessError::Log {
            path: spec.log_path.clone(),
            source,
        })?;
        let mut command = Command::new(&spec.cgfm);
        command
            .arg("launch")
            .arg(&spec.config)
            .arg("--domain")
            .arg(&spec.domain);
        if spec.exit_on_failure {
            command.arg("--exit-on-failure");
        }
        command
            .args(&spec.args)
            .envs(spec.env.iter().map(|(k, v)| (k, v)))
            .stdin(Stdio::null())
            .stdout(log)
            .stderr(log_err);
        if spec.own_process_group {
            command.process_group(0);
        }
        cgfm_bus::die_with_parent_by(&mut command, Signal::SIGTERM);
        let child = command.spawn().map_err(|source| HarnessError::Spawn {
            cgfm: spec.cgfm.clone(),
            config: spec.config.clone(),
            source,
        })?;
        Ok(Self {
            spec,
            child: Some(child),
            exit: None,
        })
    }

    pub fn domain(&self) -> &str {
        &self.spec.domain
    }

    /// The launcher's process id (0 once it has been reaped).
    pub fn pid(&self) -> u32 {
        self.child.as_ref().map_or(0, Child::id)
    }

    pub fn log_path(&self) -> &Path {
        &self.spec.log_path
    }

    /// The whole launcher log.
    pub fn log_text(&self) -> String {
        std::fs::read_to_string(&self.spec.log_path).unwrap_or_default()
    }

    /// Every stage's status, as the launcher reports it.
    pub fn status(&self) -> Result<Vec<StageStatus>, HarnessError> {
        match request(&self.spec.domain, &Request::Status, STATUS_TIMEOUT)? {
            Response::Status { stages, .. } => Ok(stages),
            Response::Done { message } | Response::Error { message } => {
                Err(HarnessError::Refused {
                    request: "status".to_owned(),
                    message,
                })
            }
        }
    }

    /// [`LaunchedGraph::status`], or `None` while the launcher does not answer (starting,
    /// stopping).
    pub fn try_status(&self) -> Option<Vec<StageStatus>> {
        self.status().ok()
    }

    /// One stage's status.
    pub fn stage(&self, name: &str) -> Result<StageStatus, HarnessError> {
        self.status()?
            .into_iter()
            .find(|s| s.name == name)
            .ok_or_else(|| HarnessError::NoStage(name.to_owned()))
    }

    /// The launcher's exit status, once it has ended.
    pub fn exited(&mut self) -> Result<Option<ExitStatus>, HarnessError> {
        if self.exit.is_none()
            && let Some(child) = self.child.as_mut()
        {
            self.exit = child.try_wait().map_err(HarnessError::Wait)?;
        }
        Ok(self.exit)
    }

    /// An error quoting the end of the log (which names the failed stage and its last
    /// stderr lines) if the launcher has ended.
    pub fn ensure_running(&mut self) -> Result<(), HarnessError> {
        match self.exited()? {
            Some(exit) => Err(self.ended_error(exit)),
            None => Ok(()),
        }
    }

    /// Why the graph cannot go on after the launcher ended with `exit`, quoting its log.
    pub fn ended_error(&self, exit: ExitStatus) -> HarnessError {
        HarnessError::Ended {
            exit,
            log: self.spec.log_path.clone(),
            tail: log_tail(&self.spec.log_path, LOG_TAIL_LINES),
        }
    }

    /// Polls the status until `done` holds for it; fails if the launcher ends first or
    /// `timeout` passes.
    pub fn wait_for(
        &mut self,
        timeout: Duration,
        what: &str,
        done: impl Fn(&[StageStatus]) -> bool,
    ) -> Result<Vec<StageStatus>, HarnessError> {
        let started = Instant::now();
        loop {
            self.ensure_running()?;
            if let Some(stages) = self.try_status()
                && done(&stages)
            {
                return Ok(stages);
            }
            if started.elapsed() > timeout {
                return Err(HarnessError::Timeout {
                    what: what.to_owned(),
                    timeout,
                    stages: self
                        .try_status()
                        .map_or("no answer".to_owned(), |s| summary(&s)),
                });
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// Waits until every stage is `running`.
    pub fn wait_all_running(
        &mut self,
        timeout: Duration,
    ) -> Result<Vec<StageStatus>, HarnessError> {
        self.wait_for(timeout, "every stage running", |stages| {
            !stages.is_empty() && stages.iter().all(|s| s.state == "running")
        })
    }

    /// Asks the launcher to restart a stage (not counted as a crash).
    pub fn restart(&self, stage: &str) -> Result<String, HarnessError> {
        self.control(Request::Restart {
            stage: stage.to_owned(),
        })
    }

    /// Sends a control request and returns the launcher's message.
    pub fn control(&self, req: Request) -> Result<String, HarnessError> {
        match request(&self.spec.domain, &req, STATUS_TIMEOUT)? {
            Response::Done { message } => Ok(message),
            Response::Error { message } => Err(HarnessError::Refused {
                request: format!("{req:?}"),
                message,
            }),
            Response::Status { .. } => Err(HarnessError::Refused {
                request: format!("{req:?}"),
                message: "answered with a status".to_owned(),
            }),
        }
    }

    /// Sends `signal` to a stage's current process; returns its pid.
    pub fn signal_stage(&self, stage: &str, signal: Signal) -> Result<u32, HarnessError> {
        let status = self.stage(stage)?;
        let pid = status
            .pid
            .ok_or_else(|| HarnessError::NoStage(format!("{stage} (no process)")))?;
        kill(Pid::from_raw(pid as i32), signal).map_err(|source| HarnessError::Signal {
            what: format!("stage {stage}"),
            pid,
            source,
        })?;
        Ok(pid)
    }

    /// Waits for the launcher to end by itself.
    pub fn wait_exit(&mut self, timeout: Duration) -> Result<ExitStatus, HarnessError> {
        let started = Instant::now();
        loop {
            if let Some(exit) = self.exited()? {
                return Ok(exit);
            }
            if started.elapsed() > timeout {
                return Err(HarnessError::Timeout {
                    what: "the launcher to exit".to_owned(),
                    timeout,
                    stages: self
                        .try_status()
                        .map_or("no answer".to_owned(), |s| summary(&s)),
                });
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// SIGTERM (the launcher stops its stages and removes their resources), SIGKILL
    /// after `grace` — to its whole process group when it has its own. Returns how it
    /// ended; a second call returns the same.
    pub fn stop(&mut self, grace: Duration) -> Result<ExitStatus, HarnessError> {
        if let Some(exit) = self.exited()? {
            self.reap();
            return Ok(exit);
        }
        // Not ended, so not reaped: the child is there (never signal pid 0, the group).
        let Some(pid) = self.child.as_ref().map(|c| Pid::from_raw(c.id() as i32)) else {
            return Err(HarnessError::Wait(std::io::Error::other(
                "the launcher has no process",
            )));
        };
        let _ = kill(pid, Signal::SIGTERM);
        let started = Instant::now();
        let exit = loop {
            if let Some(exit) = self.exited()? {
                break exit;
            }
            if started.elapsed() > grace
                && let Some(child) = self.child.as_mut()
            {
                let _ = child.kill();
            }
            std::thread::sleep(Duration::from_millis(20));
        };
        self.reap();
        Ok(exit)
    }

    /// After the launcher ended: SIGKILL to anything left in its process group.
    fn reap(&mut self) {
        if let Some(child) = self.child.take()
            && self.spec.own_process_group
        {
            let _ = killpg(Pid::from_raw(child.id() as i32), Signal::SIGKILL);
        }
    }
}

impl Drop for LaunchedGraph {
    fn drop(&mut self) {
        if self.child.is_some() {
            let _ = self.stop(Duration::from_secs(10));
        }
    }
}

/// "sim running (pid 12), mapping restarting" — for timeouts.
fn summary(stages: &[StageStatus]) -> String {
    let parts: Vec<String> = stages
        .iter()
        .map(|s| match s.pid {
            Some(pid) => format!("{} {} (pid {pid})", s.name, s.state),
            None => format!("{} {}", s.name, s.state),
        })
        .collect();
    if parts.is_empty() {
        "none".to_owned()
    } else {
        parts.join(", ")
    }
}

/// The last `lines` non-empty lines of a log file (its last 64 KiB at most), without
/// colour codes.
pub fn log_tail(path: &Path, lines: usize) -> Vec<String> {
    use std::io::{Read, Seek, SeekFrom};
    const WINDOW: u64 = 64 * 1024;
    let Ok(mut file) = std::fs::File::open(path) else {
        return vec![format!("({} is missing)", path.display())];
    };
    let len = file.metadata().map_or(0, |m| m.len());
    let mut bytes = Vec::new();
    if file
        .seek(SeekFrom::Start(len.saturating_sub(WINDOW)))
        .is_err()
        || file.read_to_end(&mut bytes).is_err()
    {
        return vec![format!("({} is unreadable)", path.display())];
    }
    let tail = crate::LineTail::new(lines);
    for line in String::from_utf8_lossy(&bytes).lines() {
        tail.push(line);
    }
    tail.lines()
}

#[cfg(test)]
mod tests {
    use std::os::unix::fs::PermissionsExt;

    use super::*;

    /// A stand-in for `cgfm` that runs `script` (sh) with the launch arguments, in a
    /// scratch folder of its own.
    struct FakeCgfm {
        dir: PathBuf,
    }

    impl FakeCgfm {
        fn new(name: &str, script: &str) -> Self {
            let dir =
                std::env::temp_dir().join(format!("cgfm-harness-{name}-{}", std::process::id()));
            let _ = std::fs::remove_dir_all(&dir);
            std::fs::create_dir_all(&dir).expect("scratch folder");
            let exe = dir.join("cgfm");
            std::fs::write(&exe, format!("#!/bin/sh\n{script}\n")).expect("script");
            std::fs::set_permissions(&exe, std::fs::Permissions::from_mode(0o755)).expect("chmod");
            Self { dir }
        }

        fn spec(&self) -> GraphSpec {
            GraphSpec::new(
                self.dir.join("cgfm"),
                "graph.toml",
                format!("harness-test-{}", std::process::id()),
                self.dir.join("launcher.log"),
            )
        }
    }

    impl Drop for FakeCgfm {
        fn drop(&mut self) {
            let _ = std::fs::remove_dir_all(&self.dir);
        }
    }

    fn alive(pid: i32) -> bool {
        // A zombie still answers kill(0); its /proc state says Z.
        kill(Pid::from_raw(pid), None).is_ok()
            && std::fs::read_to_string(format!("/proc/{pid}/stat"))
                .ok()
                .and_then(|s| {
                    s.rsplit_once(')')
                        .map(|(_, rest)| !rest.trim_start().starts_with('Z'))
                })
                .unwrap_or(false)
    }

    #[test]
    fn an_ended_launcher_is_reported_with_its_log_and_its_arguments() {
        let fake = FakeCgfm::new(
            "ended",
            "echo \"args: $*\" >&2; echo 'stage broken gave up' >&2; exit 3",
        );
        let mut graph = LaunchedGraph::start(
            fake.spec()
                .exit_on_failure()
                .arg("--for")
                .arg("5")
                .env("CGFM_HARNESS_TEST", "1"),
        )
        .expect("start");
        let exit = graph.wait_exit(Duration::from_secs(10)).expect("exits");
        assert_eq!(exit.code(), Some(3));
        let log = graph.log_text();
        assert!(
            log.contains("args: launch graph.toml --domain harness-test-")
                && log.contains("--exit-on-failure --for 5"),
            "{log}"
        );
        let error = graph.ensure_running().expect_err("it ended");
        let text = error.to_string();
        assert!(text.contains("the launcher ended"), "{text}");
        assert!(text.contains("stage broken gave up"), "{text}");
        // Waiting on an ended launcher fails at once, not after the timeout.
        let started = Instant::now();
        let waited = graph.wait_all_running(Duration::from_secs(30));
        assert!(matches!(waited, Err(HarnessError::Ended { .. })));
        assert!(started.elapsed() < Duration::from_secs(5));
        assert_eq!(
            graph.stop(Duration::from_secs(1)).expect("stop").code(),
            Some(3)
        );
    }

    #[test]
    fn no_answer_times_out_naming_what_was_awaited() {
        let fake = FakeCgfm::new("silent", "exec sleep 30");
        let mut graph = LaunchedGraph::start(fake.spec()).expect("start");
        let waited = graph.wait_all_running(Duration::from_millis(300));
        match waited {
            Err(HarnessError::Timeout { what, stages, .. }) => {
                assert_eq!(what, "every stage running");
                assert_eq!(stages, "no answer");
            }
            other => panic!("expected a timeout, got {other:?}"),
        }
        assert!(graph.status().is_err(), "no control socket, no status");
        // SIGTERM ends it.
        let exit = graph.stop(Duration::from_secs(5)).expect("stop");
        assert!(!exit.success());
    }

    #[test]
    fn stop_kills_a_launcher_that_ignores_sigterm_and_what_its_group_left() {
        let fake = FakeCgfm::new(
            "stubborn",
            "trap '' TERM; sleep 1000 & echo $! > \"$(dirname \"$0\")/child.pid\"; while :; do sleep 0.05; done",
        );
        let mut graph = LaunchedGraph::start(fake.spec().own_process_group()).expect("start");
        let pid_file = fake.dir.join("child.pid");
        let started = Instant::now();
        let child = loop {
            if let Some(pid) = std::fs::read_to_string(&pid_file)
                .ok()
                .and_then(|t| t.trim().parse::<i32>().ok())
            {
                break pid;
            }
            assert!(started.elapsed() < Duration::from_secs(10), "no child pid");
            std::thread::sleep(Duration::from_millis(10));
        };
        assert!(alive(child));
        let stopping = Instant::now();
        let exit = graph.stop(Duration::from_millis(300)).expect("stop");
        assert!(!exit.success(), "killed");
        assert!(
            stopping.elapsed() >= Duration::from_millis(300),
            "SIGTERM was ignored, so only SIGKILL after the grace ended it"
        );
        let gone = Instant::now();
        while alive(child) {
            assert!(
                gone.elapsed() < Duration::from_secs(5),
                "the group's leftover {child} is still running"
            );
            std::thread::sleep(Duration::from_millis(10));
        }
        // A second stop returns the same end.
        assert_eq!(
            graph.stop(Duration::from_millis(10)).expect("stop").code(),
            exit.code()
        );
    }
}
