//! The supervision loop: one thread, woken by heartbeats (iceoryx2 WaitSet) and a 20 ms
//! timer that reaps exited children, enforces health timeouts, (re)starts stages when
//! their delay has passed and serves control requests.

use std::collections::VecDeque;
use std::io::{BufRead, BufReader, ErrorKind, Write};
use std::ops::ControlFlow;
use std::os::unix::net::{UnixListener, UnixStream};
use std::path::PathBuf;
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

use cgfm_bus::{Bus, BusError, LoopExit, MessagePublisher, Wake, event_loop};
use cgfm_wire::launcher::LauncherEvent;
use cgfm_wire::status::Heartbeat;
use nix::sys::signal::{Signal, kill};
use nix::unistd::Pid;

use crate::config::{GraphConfig, RestartPolicy, StageConfig};
use crate::control::{Request, Response, StageMetrics, StageStatus, domain_dir, socket_path};
use crate::resolve_command;
use crate::tail::{self, LineTail};

const SUPERVISION_PERIOD: Duration = Duration::from_millis(20);

pub struct LaunchOptions {
    pub graph: GraphConfig,
    /// The domain every stage joins (`--domain`, else the file's `domain`, else `cgfm`).
    pub domain: String,
    /// Stop everything cleanly after this long.
    pub run_for: Option<Duration>,
    /// Stop the whole graph (and fail) as soon as a stage is `failed`, e.g. gave up after
    /// `max_restarts`, instead of running on without it. `--for`, `cgfm demo`, `drill`
    /// and `soak` runs do; a plain `cgfm launch` keeps the rest running for `ctl restart`.
    pub exit_on_failure: bool,
}

/// How many stderr lines of each stage the launcher keeps to quote when it fails.
const STDERR_LINES: usize = 12;
/// How long to wait for a dead stage's last stderr lines before reporting without them.
const STDERR_SETTLE: Duration = Duration::from_millis(300);

/// A stage that ended in the `failed` state: why, and what it last wrote to stderr.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct StageFailure {
    pub stage: String,
    pub last_exit: Option<String>,
    pub last_stderr: Vec<String>,
}

impl std::fmt::Display for StageFailure {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "`{}`", self.stage)?;
        if let Some(last_exit) = &self.last_exit {
            write!(f, " ({last_exit})")?;
        }
        if self.last_stderr.is_empty() {
            return write!(f, "; it wrote nothing to stderr");
        }
        write!(f, "; its last stderr lines:")?;
        for line in &self.last_stderr {
            write!(f, "\n    {}: {line}", self.stage)?;
        }
        Ok(())
    }
}

fn join_failures(failures: &[StageFailure]) -> String {
    failures
        .iter()
        .map(ToString::to_string)
        .collect::<Vec<_>>()
        .join("\n  ")
}

#[derive(Debug, thiserror::Error)]
pub enum LaunchError {
    #[error(transparent)]
    Bus(#[from] BusError),
    #[error("a launcher already answers on {path} (domain `{domain}`); use another --domain")]
    AlreadyRunning { domain: String, path: PathBuf },
    #[error("launcher folder: {0}")]
    Access(#[from] crate::access::AccessError),
    #[error("control socket {path}: {source}")]
    Socket {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("stages ended in the failed state:\n  {}", join_failures(.failures))]
    StagesFailed { failures: Vec<StageFailure> },
}

/// What the launcher wants from a process it signalled.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Intent {
    /// Keep it running; an exit is a crash or a clean end.
    Run,
    /// Stop it and keep the stage down (`ctl stop`, shutdown).
    Stop,
    /// Stop it and start the stage again right away (`ctl restart`).
    Restart,
}

struct Process {
    child: Child,
    pid: u32,
    started: Instant,
    last_heartbeat: Option<Instant>,
    metrics: StageMetrics,
    intent: Intent,
    /// When SIGTERM was sent; SIGKILL follows after the stop timeout.
    term_sent: Option<Instant>,
    /// Set when the launcher SIGKILLed it for missing heartbeats.
    health_kill: Option<String>,
    /// The thread passing its stderr on into the stage's [`LineTail`].
    stderr_reader: Option<std::thread::JoinHandle<()>>,
}

impl Process {
    fn terminate(&mut self, intent: Intent, now: Instant) {
        self.intent = intent;
        if self.term_sent.is_none() {
            self.term_sent = Some(now);
            let _ = kill(Pid::from_raw(self.pid as i32), Signal::SIGTERM);
        }
    }

    fn kill_now(&mut self) {
        // The process may already be gone; reaping reports how it ended.
        let _ = self.child.kill();
    }
}

struct PendingCandidate {
    process: Process,
    command: String,
    program: PathBuf,
    args: Vec<String>,
}

/// A replacement process waiting for its first heartbeat, and the `ctl` client waiting
/// for the outcome.
struct Candidate {
    process: Process,
    command: String,
    program: PathBuf,
    args: Vec<String>,
    reply: UnixStream,
}

struct Supervised {
    config: StageConfig,
    process: Option<Process>,
    candidate: Option<Candidate>,
    /// Old processes of a replaced stage, stopping.
    retiring: Vec<Process>,
    started_once: bool,
    restarts: u32,
    crash_restarts: VecDeque<Instant>,
    next_start: Option<Instant>,
    /// Why the stage is down for good: `exited`, `failed` or `stopped`.
    down: Option<&'static str>,
    last_exit: Option<String>,
    /// The last lines its processes wrote to stderr.
    stderr: LineTail,
}

impl Supervised {
    fn state(&self) -> &'static str {
        match (&self.process, self.next_start, self.down) {
            (Some(p), _, _) if p.term_sent.is_some() => "stopping",
            (Some(p), _, _) if p.last_heartbeat.is_none() => "starting",
            (Some(_), _, _) => "running",
            (None, Some(_), _) => "restarting",
            (None, None, Some(down)) => down,
            (None, None, None) => "exited",
        }
    }

    fn status(&self, now: Instant) -> StageStatus {
        let process = self.process.as_ref();
        StageStatus {
            name: self.config.name.clone(),
            pid: process.map(|p| p.pid),
            state: self.state().to_owned(),
            restarts: self.restarts,
            uptime_s: process.map(|p| now.duration_since(p.started).as_secs_f64()),
            ms_since_heartbeat: process
                .and_then(|p| p.last_heartbeat)
                .map(|t| now.duration_since(t).as_millis() as u64),
            command: self.config.command.clone(),
            last_exit: self.last_exit.clone(),
            last_stderr: if matches!(self.down, Some("failed" | "exited")) && process.is_none() {
                self.stderr.lines()
            } else {
                Vec::new()
            },
            metrics: process.map(|p| p.metrics.clone()).unwrap_or_default(),
        }
    }

    fn failure(&self) -> Option<StageFailure> {
        (self.down == Some("failed")).then(|| StageFailure {
            stage: self.config.name.clone(),
            last_exit: self.last_exit.clone(),
            last_stderr: self.stderr.lines(),
        })
    }
}

struct Launcher {
    domain: String,
    stop_timeout: Duration,
    base_dir: PathBuf,
    stages: Vec<Supervised>,
    events: MessagePublisher<LauncherEvent>,
}

impl Launcher {
    fn spawn(
        &self,
        config: &StageConfig,
        stderr: &LineTail,
        program: &PathBuf,
        args: &[String],
    ) -> std::io::Result<Process> {
        let mut command = Command::new(program);
        command
            .args(args)
            .envs(&config.env)
            .env("CGFM_DOMAIN", &self.domain)
            .env("CGFM_STAGE", &config.name)
            .stdin(Stdio::null())
            .stderr(Stdio::piped());
        if let Some(rate_hz) = config.rate_hz {
            command.env("CGFM_RATE_HZ", rate_hz.to_string());
        }
        // A SIGKILLed launcher must not leave its stages running unsupervised.
        cgfm_bus::die_with_parent(&mut command);
        let mut child = command.spawn()?;
        let stderr_reader = match child.stderr.take() {
            Some(pipe) => match stderr.follow(&config.name, pipe, std::io::stderr()) {
                Ok(reader) => Some(reader),
                Err(error) => {
                    // Without a reader the stage would block once the pipe is full.
                    let _ = child.kill();
                    let _ = child.wait();
                    return Err(error);
                }
            },
            None => None,
        };
        Ok(Process {
            pid: child.id(),
            child,
            started: Instant::now(),
            last_heartbeat: None,
            metrics: StageMetrics::default(),
            intent: Intent::Run,
            term_sent: None,
            health_kill: None,
            stderr_reader,
        })
    }

    fn announce_restart(&self, stage: &str, pid: u32, restarts: u32) {
        let event = LauncherEvent::PeerRestarted {
            stage: stage.to_owned(),
            pid,
            restarts,
        };
        if let Err(error) = self.events.publish(&event) {
            tracing::warn!("telling the stages that `{stage}` restarted: {error}");
        }
    }

    fn clean_stale_resources(&self) {
        match cgfm_bus::remove_stale_resources(&self.domain) {
            Ok(0) => {}
            Ok(cleaned) => {
                tracing::info!(cleaned, "removed stale iceoryx2 resources of dead nodes")
            }
            Err(error) => tracing::warn!("stale resource cleanup: {error}"),
        }
    }

    /// Starts stage `index` now (first start, respawn or manual restart).
    fn start(&mut self, index: usize) {
        // A dead predecessor's slots, ports and shared memory go before its successor comes.
        self.clean_stale_resources();
        let stage = &self.stages[index];
        let spawned = self.spawn(
            &stage.config,
            &stage.stderr,
            &stage.config.program,
            &stage.config.args,
        );
        let stage = &mut self.stages[index];
        stage.next_start = None;
        match spawned {
            Ok(process) => {
                let pid = process.pid;
                let is_restart = stage.started_once;
                stage.started_once = true;
                stage.down = None;
                stage.process = Some(process);
                tracing::info!(stage = %stage.config.name, pid, "stage started");
                if is_restart {
                    stage.restarts += 1;
                    let (name, restarts) = (stage.config.name.clone(), stage.restarts);
                    self.announce_restart(&name, pid, restarts);
                }
            }
            Err(error) => {
                tracing::error!(stage = %stage.config.name, "cannot start {}: {error}", stage.config.program.display());
                stage.last_exit = Some(format!("spawn failed: {error}"));
                stage.down = Some("failed");
            }
        }
    }

    /// Decides what happens after the current process of stage `index` ended.
    fn on_exit(&mut self, index: usize, mut process: Process, status: ExitStatus, now: Instant) {
        let stage = &mut self.stages[index];
        let description = process
            .health_kill
            .clone()
            .unwrap_or_else(|| status.to_string());
        tracing::info!(stage = %stage.config.name, pid = process.pid, "stage ended: {description}");
        stage.last_exit = Some(description);
        match process.intent {
            Intent::Restart => return self.start(index),
            Intent::Stop => {
                stage.down = Some("stopped");
                return;
            }
            Intent::Run => {}
        }
        let failed = process.health_kill.is_some() || !status.success();
        let restart = match stage.config.restart {
            RestartPolicy::Always => true,
            RestartPolicy::OnFailure => failed,
            RestartPolicy::Never => false,
        };
        if !restart {
            stage.down = Some(if failed { "failed" } else { "exited" });
            // Its last words are about to be reported: let them arrive first.
            tail::settle(process.stderr_reader.take(), STDERR_SETTLE);
            return;
        }
        let window = stage.config.restart_window;
        while stage
            .crash_restarts
            .front()
            .is_some_and(|t| now.duration_since(*t) > window)
        {
            stage.crash_restarts.pop_front();
        }
        let recent = stage.crash_restarts.len() as u32;
        if recent >= stage.config.max_restarts {
            tracing::error!(
                stage = %stage.config.name,
                "gave up: {recent} restarts within {} s", window.as_secs()
            );
            stage.down = Some("failed");
            tail::settle(process.stderr_reader.take(), STDERR_SETTLE);
            if let Some(last) = &mut stage.last_exit {
                last.push_str(&format!(
                    "; gave up after {recent} restarts within {} s",
                    window.as_secs()
                ));
            }
            return;
        }
        let delay = stage
            .config
            .restart_delay
            .saturating_mul(1u32.checked_shl(recent).unwrap_or(u32::MAX))
            .min(stage.config.max_restart_delay);
        stage.crash_restarts.push_back(now);
        stage.next_start = Some(now + delay);
        tracing::info!(stage = %stage.config.name, delay_ms = delay.as_millis() as u64, "restarting");
    }

    fn on_heartbeat(&mut self, beat: &Heartbeat, now: Instant) {
        let Some(index) = self.stages.iter().position(|s| s.config.name == beat.stage) else {
            return;
        };
        let metrics = StageMetrics::from(beat);
        let stage = &mut self.stages[index];
        if let Some(process) = stage.process.as_mut().filter(|p| p.pid == beat.pid) {
            process.last_heartbeat = Some(now);
            process.metrics = metrics;
            return;
        }
        if stage
            .candidate
            .as_ref()
            .is_some_and(|c| c.process.pid == beat.pid)
        {
            let Some(mut candidate) = stage.candidate.take() else {
                return;
            };
            candidate.process.last_heartbeat = Some(now);
            candidate.process.metrics = metrics;
            if let Some(mut old) = stage.process.take() {
                old.terminate(Intent::Stop, now);
                stage.retiring.push(old);
            }
            let pid = candidate.process.pid;
            stage.process = Some(candidate.process);
            stage.config.command = candidate.command;
            stage.config.program = candidate.program;
            stage.config.args = candidate.args;
            stage.down = None;
            stage.next_start = None;
            let name = stage.config.name.clone();
            let restarts = stage.restarts;
            tracing::info!(stage = %name, pid, "switched over to the replacement");
            reply(
                &mut candidate.reply,
                &Response::Done {
                    message: format!(
                        "stage `{name}` now runs `{}` (pid {pid})",
                        stage.config.command
                    ),
                },
            );
            self.announce_restart(&name, pid, restarts);
        }
    }

    /// Reaping, health checks, escalation and due restarts.
    fn supervise(&mut self, now: Instant) {
        for index in 0..self.stages.len() {
            let stop_timeout = self.stop_timeout;
            let stage = &mut self.stages[index];
            let mut ended = None;
            if let Some(process) = stage.process.as_mut() {
                match process.child.try_wait() {
                    Ok(Some(status)) => ended = Some(status),
                    Ok(None) => {
                        let heard = process.last_heartbeat;
                        let limit = if heard.is_some() {
                            stage.config.health_timeout
                        } else {
                            stage.config.startup_timeout
                        };
                        let silent = now.duration_since(heard.unwrap_or(process.started));
                        if process
                            .term_sent
                            .is_some_and(|t| now.duration_since(t) > stop_timeout)
                        {
                            process.kill_now();
                        } else if silent > limit
                            && process.health_kill.is_none()
                            && process.term_sent.is_none()
                        {
                            let reason =
                                format!("killed: no heartbeat for {} ms", silent.as_millis());
                            tracing::warn!(stage = %stage.config.name, pid = process.pid, "{reason}");
                            process.health_kill = Some(reason);
                            process.kill_now();
                        }
                    }
                    Err(error) => tracing::warn!("waiting for {}: {error}", process.pid),
                }
            }
            if let Some(status) = ended
                && let Some(process) = stage.process.take()
            {
                self.on_exit(index, process, status, now);
            }
            let stage = &mut self.stages[index];
            stage.retiring.retain_mut(|old| {
                if old
                    .term_sent
                    .is_some_and(|t| now.duration_since(t) > stop_timeout)
                {
                    old.kill_now();
                }
                !matches!(old.child.try_wait(), Ok(Some(_)))
            });
            let mut failed_candidate = None;
            if let Some(candidate) = stage.candidate.as_mut() {
                match candidate.process.child.try_wait() {
                    Ok(Some(status)) => failed_candidate = Some(format!("it exited ({status})")),
                    _ if now.duration_since(candidate.process.started)
                        > stage.config.startup_timeout =>
                    {
                        candidate.process.kill_now();
                        let _ = candidate.process.child.wait();
                        failed_candidate = Some(format!(
                            "it sent no heartbeat within {} ms",
                            stage.config.startup_timeout.as_millis()
                        ));
                    }
                    _ => {}
                }
            }
            if let Some(why) = failed_candidate
                && let Some(mut candidate) = stage.candidate.take()
            {
                tracing::warn!(stage = %stage.config.name, "replacement refused: {why}");
                reply(
                    &mut candidate.reply,
                    &Response::Error {
                        message: format!(
                            "replacement for `{}` failed: {why}; the old process keeps running",
                            stage.config.name
                        ),
                    },
                );
            }
            if stage.process.is_none() && stage.next_start.is_some_and(|t| now >= t) {
                self.start(index);
            }
        }
    }

    fn find(&self, stage: &str) -> Result<usize, Response> {
        self.stages
            .iter()
            .position(|s| s.config.name == stage)
            .ok_or_else(|| Response::Error {
                message: format!(
                    "no stage `{stage}` (stages: {})",
                    self.stages
                        .iter()
                        .map(|s| s.config.name.as_str())
                        .collect::<Vec<_>>()
                        .join(", ")
                ),
            })
    }

    /// Answers a request now, or keeps the stream to answer later (replace).
    fn on_request(
        &mut self,
        request: Request,
        stream: UnixStream,
        now: Instant,
    ) -> Option<(UnixStream, Response)> {
        let response = match request {
            Request::Status => Response::Status {
                domain: self.domain.clone(),
                stages: self.stages.iter().map(|s| s.status(now)).collect(),
            },
            Request::Stop { stage } => match self.find(&stage) {
                Err(error) => error,
                Ok(index) => {
                    let s = &mut self.stages[index];
                    s.next_start = None;
                    match s.process.as_mut() {
                        Some(process) => process.terminate(Intent::Stop, now),
                        None => s.down = Some("stopped"),
                    }
                    Response::Done {
                        message: format!("stopping `{stage}`"),
                    }
                }
            },
            Request::Restart { stage } => match self.find(&stage) {
                Err(error) => error,
                Ok(index) => {
                    let s = &mut self.stages[index];
                    // A manual restart starts a fresh crash window.
                    s.crash_restarts.clear();
                    match s.process.as_mut() {
                        Some(process) => process.terminate(Intent::Restart, now),
                        None => self.start(index),
                    }
                    Response::Done {
                        message: format!("restarting `{stage}`"),
                    }
                }
            },
            Request::Replace {
                stage,
                command,
                args,
            } => match self.begin_replace(&stage, command, args) {
                Ok((index, pending)) => {
                    self.stages[index].candidate = Some(Candidate {
                        process: pending.process,
                        command: pending.command,
                        program: pending.program,
                        args: pending.args,
                        reply: stream,
                    });
                    return None;
                }
                Err(message) => Response::Error { message },
            },
        };
        Some((stream, response))
    }

    /// Starts the replacement process of a `ctl replace`; the caller keeps the stream.
    fn begin_replace(
        &mut self,
        stage: &str,
        command: String,
        args: Vec<String>,
    ) -> Result<(usize, PendingCandidate), String> {
        let index = match self.find(stage) {
            Ok(index) => index,
            Err(Response::Error { message }) => return Err(message),
            Err(_) => return Err(format!("no stage `{stage}`")),
        };
        if self.stages[index].candidate.is_some() {
            return Err(format!("a replacement for `{stage}` is already starting"));
        }
        let program = resolve_command(&command, &self.base_dir).map_err(|searched| {
            format!(
                "`{command}` not found (searched {})",
                searched
                    .iter()
                    .map(|p| p.display().to_string())
                    .collect::<Vec<_>>()
                    .join(", ")
            )
        })?;
        let supervised = &self.stages[index];
        let process = self
            .spawn(&supervised.config, &supervised.stderr, &program, &args)
            .map_err(|error| format!("cannot start `{command}`: {error}"))?;
        tracing::info!(stage, pid = process.pid, "replacement starting: {command}");
        Ok((
            index,
            PendingCandidate {
                process,
                command,
                program,
                args,
            },
        ))
    }

    fn serve_control(&mut self, listener: &UnixListener, now: Instant) {
        loop {
            let mut stream = match listener.accept() {
                Ok((stream, _)) => stream,
                Err(error) if error.kind() == ErrorKind::WouldBlock => return,
                Err(error) => {
                    tracing::warn!("control socket: {error}");
                    return;
                }
            };
            // The folder keeps other users out; this holds even if someone opened it up.
            if let Err(refusal) = crate::access::check_peer(&stream) {
                tracing::warn!("{refusal}");
                let _ = stream.set_write_timeout(Some(Duration::from_millis(100)));
                reply(
                    &mut stream,
                    &Response::Error {
                        message: refusal.to_string(),
                    },
                );
                continue;
            }
            let _ = stream.set_nonblocking(false);
            let _ = stream.set_read_timeout(Some(Duration::from_millis(500)));
            let _ = stream.set_write_timeout(Some(Duration::from_millis(500)));
            let mut line = String::new();
            if let Err(error) = BufReader::new(&stream).read_line(&mut line) {
                tracing::warn!("control request: {error}");
                continue;
            }
            let answer = match serde_json::from_str::<Request>(&line) {
                Ok(request) => self.on_request(request, stream, now),
                Err(error) => Some((
                    stream,
                    Response::Error {
                        message: format!("bad request: {error}"),
                    },
                )),
            };
            if let Some((mut stream, response)) = answer {
                reply(&mut stream, &response);
            }
        }
    }

    /// Stops every process: shutdown event, SIGTERM, then SIGKILL after the stop timeout.
    fn shutdown(&mut self) {
        let _ = self.events.publish(&LauncherEvent::Shutdown);
        let now = Instant::now();
        for stage in &mut self.stages {
            stage.next_start = None;
            if let Some(process) = stage.process.as_mut() {
                process.terminate(Intent::Stop, now);
            }
            if let Some(mut candidate) = stage.candidate.take() {
                candidate.process.kill_now();
                let _ = candidate.process.child.wait();
                reply(
                    &mut candidate.reply,
                    &Response::Error {
                        message: "the launcher is shutting down".into(),
                    },
                );
            }
            for old in &mut stage.retiring {
                old.terminate(Intent::Stop, now);
            }
        }
        loop {
            let now = Instant::now();
            let mut alive = 0;
            for stage in &mut self.stages {
                let processes = stage.process.iter_mut().chain(stage.retiring.iter_mut());
                for process in processes {
                    if matches!(process.child.try_wait(), Ok(None)) {
                        alive += 1;
                        if process
                            .term_sent
                            .is_some_and(|t| now.duration_since(t) > self.stop_timeout)
                        {
                            tracing::warn!(stage = %stage.config.name, pid = process.pid, "did not stop in time; killing");
                            process.kill_now();
                        }
                    }
                }
            }
            if alive == 0 {
                break;
            }
            std::thread::sleep(SUPERVISION_PERIOD);
        }
        for stage in &mut self.stages {
            if let Some(process) = stage.process.take() {
                if let Some(status) = process.child_status() {
                    stage.last_exit = Some(status);
                }
                if stage.down.is_none() {
                    stage.down = Some("stopped");
                }
            }
            stage.retiring.clear();
        }
        self.clean_stale_resources();
    }
}

impl Launcher {
    fn first_failure(&self) -> Option<StageFailure> {
        self.stages.iter().find_map(Supervised::failure)
    }
}

impl Process {
    fn child_status(mut self) -> Option<String> {
        self.child.try_wait().ok().flatten().map(|s| s.to_string())
    }
}

fn reply(stream: &mut UnixStream, response: &Response) {
    let Ok(mut line) = serde_json::to_string(response) else {
        return;
    };
    line.push('\n');
    if let Err(error) = stream.write_all(line.as_bytes()) {
        tracing::warn!("control reply: {error}");
    }
}

fn bind_control_socket(domain: &str) -> Result<UnixListener, LaunchError> {
    let path = socket_path(domain);
    let socket_error = |source| LaunchError::Socket {
        path: path.clone(),
        source,
    };
    // Owner-only folders, refused when another user made them first or opened them up.
    crate::access::ensure_private_dir(&crate::access::runtime_base())?;
    crate::access::ensure_private_dir(&domain_dir(domain))?;
    if UnixStream::connect(&path).is_ok() {
        return Err(LaunchError::AlreadyRunning {
            domain: domain.to_owned(),
            path,
        });
    }
    // Nobody answers: a leftover of a launcher that was killed.
    let _ = std::fs::remove_file(&path);
    let listener = UnixListener::bind(&path).map_err(socket_error)?;
    std::fs::set_permissions(&path, std::os::unix::fs::PermissionsExt::from_mode(0o600))
        .map_err(socket_error)?;
    listener.set_nonblocking(true).map_err(socket_error)?;
    Ok(listener)
}

/// Runs the graph until `run_for` passes or SIGTERM/SIGINT arrives, then stops every
/// stage. Fails if a stage ended in the `failed` state.
pub fn launch(options: LaunchOptions) -> Result<(), LaunchError> {
    let LaunchOptions {
        graph,
        domain,
        run_for,
        exit_on_failure,
    } = options;
    let listener = bind_control_socket(&domain)?;
    let bus = Bus::open(&domain, "launcher")?;
    let heartbeats = bus.subscriber::<Heartbeat>()?;
    let events = bus.publisher::<LauncherEvent>()?;
    let base_dir = graph
        .file
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from("."));
    let mut launcher = Launcher {
        domain: domain.clone(),
        stop_timeout: graph.stop_timeout,
        base_dir,
        stages: graph
            .stages
            .into_iter()
            .map(|config| Supervised {
                config,
                process: None,
                candidate: None,
                retiring: Vec::new(),
                started_once: false,
                restarts: 0,
                crash_restarts: VecDeque::new(),
                next_start: None,
                down: None,
                last_exit: None,
                stderr: LineTail::new(STDERR_LINES),
            })
            .collect(),
        events,
    };
    let started = Instant::now();
    tracing::info!(domain = %domain, stages = launcher.stages.len(), "launching {}", graph.file.display());
    for index in 0..launcher.stages.len() {
        launcher.start(index);
    }

    let mut bus_error = None;
    let exit = event_loop(&[&heartbeats], &[SUPERVISION_PERIOD], |wake| {
        let now = Instant::now();
        match wake {
            Wake::Input(_) => {
                let mut beats = Vec::new();
                if let Err(error) = heartbeats.receive_all(|beat| beats.push(beat)) {
                    bus_error = Some(error);
                    return ControlFlow::Break(());
                }
                for beat in beats {
                    match beat {
                        Ok(beat) => launcher.on_heartbeat(&beat, now),
                        Err(error) => tracing::warn!("undecodable heartbeat: {error}"),
                    }
                }
            }
            Wake::Timer(_) => {
                launcher.serve_control(&listener, now);
                launcher.supervise(now);
                if exit_on_failure && let Some(failure) = launcher.first_failure() {
                    tracing::error!(stage = %failure.stage, "stage failed; stopping the graph");
                    return ControlFlow::Break(());
                }
                if run_for.is_some_and(|limit| now.duration_since(started) >= limit) {
                    tracing::info!("--for elapsed; stopping the graph");
                    return ControlFlow::Break(());
                }
            }
        }
        ControlFlow::Continue(())
    });
    if matches!(exit, Ok(LoopExit::TerminationRequested)) {
        tracing::info!("termination requested; stopping the graph");
    }
    launcher.shutdown();
    let _ = std::fs::remove_file(socket_path(&domain));
    let _ = std::fs::remove_dir(domain_dir(&domain));
    exit?;
    if let Some(error) = bus_error {
        return Err(error.into());
    }
    let failures: Vec<StageFailure> = launcher
        .stages
        .iter()
        .filter_map(Supervised::failure)
        .collect();
    if failures.is_empty() {
        Ok(())
    } else {
        Err(LaunchError::StagesFailed { failures })
    }
}
