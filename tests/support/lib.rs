//! Shared helpers for the process-level integration tests in this folder: find the built
//! binaries, write graph files, run a launcher that is always torn down (even when a test
//! fails), poll `cgfm ctl status --json`.
//!
//! Binaries come from the target folder the tests were built into
//! (`scripts/test.sh` builds `--workspace --bins` first). Every test uses its own
//! `--domain`, so tests run in parallel without sharing iceoryx2 services.

// Test support, not production code: a helper that cannot do its job stops the test on
// the spot, with the message saying why.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::path::{Path, PathBuf};
use std::process::{Command, ExitStatus, Output};
use std::time::{Duration, Instant};

use cgfm_launch::control::StageStatus;
use cgfm_launch::harness::{GraphSpec, LaunchedGraph};
use cgfm_stage::examples::SinkReport;
use nix::sys::signal::{Signal, kill};
use nix::unistd::Pid;

/// `target/<profile>/<name>`, next to the folder holding the test executable.
pub fn binary(name: &str) -> PathBuf {
    let exe = std::env::current_exe().expect("test executable path");
    // target/<profile>/deps/<test> → target/<profile>
    let profile_dir = exe
        .parent()
        .and_then(Path::parent)
        .expect("test executable lives in target/<profile>/deps");
    let path = profile_dir.join(name);
    assert!(
        path.is_file(),
        "{} is missing: build the binaries first (`cargo build --workspace --bins --tests`, as scripts/test.sh does)",
        path.display()
    );
    path
}

/// A domain no other test (or earlier run) uses.
pub fn unique_domain(test: &str) -> String {
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.subsec_nanos())
        .unwrap_or(0);
    format!("t-{test}-{}-{nanos:x}", std::process::id())
}

/// A scratch folder for one test's files, removed on drop.
pub struct Scratch {
    pub dir: PathBuf,
}

impl Scratch {
    pub fn new(domain: &str) -> Self {
        let dir = std::env::temp_dir().join("cgfm-tests").join(domain);
        std::fs::create_dir_all(&dir).expect("create scratch folder");
        Self { dir }
    }

    pub fn write(&self, name: &str, text: &str) -> PathBuf {
        let path = self.dir.join(name);
        std::fs::write(&path, text).expect("write scratch file");
        path
    }

    pub fn path(&self, name: &str) -> PathBuf {
        self.dir.join(name)
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

/// A `[[stage]]` entry for the example source with test-friendly policies.
pub fn source_stage(extra: &str) -> String {
    format!(
        "[[stage]]\nname = \"source\"\ncommand = \"{}\"\nargs = [\"--width\", \"64\", \"--height\", \"48\"]\nrate_hz = 50\nrestart_delay_ms = 50\nhealth_timeout_ms = 1000\n{extra}\n",
        binary("cgfm-frame-source").display()
    )
}

/// A `[[stage]]` entry for the example sink writing its report to `report`.
pub fn sink_stage(report: &Path, sink_args: &[&str], extra: &str) -> String {
    let mut args = vec!["--report".to_owned(), report.display().to_string()];
    args.extend(sink_args.iter().map(|a| a.to_string()));
    let args = args
        .iter()
        .map(|a| format!("{a:?}"))
        .collect::<Vec<_>>()
        .join(", ");
    format!(
        "[[stage]]\nname = \"sink\"\ncommand = \"{}\"\nargs = [{args}]\nrate_hz = 20\nrestart_delay_ms = 50\nhealth_timeout_ms = 1000\n{extra}\n",
        binary("cgfm-frame-sink").display()
    )
}

/// A running `cgfm launch`, in its own process group so that dropping it takes every
/// stage down with it, whatever state the test left it in.
/// A launched graph (`cgfm_launch::harness`) that a test can watch: waits panic with the
/// launcher's log; dropping it stops the graph, kills what its process group left, and
/// removes the domain's bus resources (and prints the log when the test failed).
pub struct Launcher {
    pub domain: String,
    graph: LaunchedGraph,
}

impl Launcher {
    pub fn start(graph: &Path, domain: &str, extra_args: &[&str]) -> Self {
        Self::start_with_env(graph, domain, extra_args, &[], Duration::from_secs(10))
    }

    pub fn start_with_env(
        graph: &Path,
        domain: &str,
        extra_args: &[&str],
        env: &[(&str, &std::ffi::OsStr)],
        running_within: Duration,
    ) -> Self {
        let mut spec = GraphSpec::new(binary("cgfm"), graph, domain, graph.with_extension("log"))
            .own_process_group()
            .env("CGFM_LOG", "info");
        for (key, value) in env {
            spec = spec.env(key, value);
        }
        for arg in extra_args {
            spec = spec.arg(arg);
        }
        let launcher = Self {
            domain: domain.to_owned(),
            graph: LaunchedGraph::start(spec).expect("start cgfm launch"),
        };
        launcher.wait_for(running_within, "every stage running", |stages| {
            stages.iter().all(|s| s.state == "running")
        });
        launcher
    }

    pub fn ctl(&self, args: &[&str]) -> Output {
        Command::new(binary("cgfm"))
            .arg("ctl")
            .args(["--domain", &self.domain])
            .args(args)
            .output()
            .expect("run cgfm ctl")
    }

    pub fn status(&self) -> Vec<StageStatus> {
        self.graph
            .status()
            .unwrap_or_else(|e| panic!("status: {e}\n{}", self.log_text()))
    }

    pub fn stage(&self, name: &str) -> StageStatus {
        self.status()
            .into_iter()
            .find(|s| s.name == name)
            .unwrap_or_else(|| panic!("no stage {name}"))
    }

    /// Polls the status until `done` holds. Unlike the harness's own wait it does not
    /// stop when the launcher has ended: tests of a launcher that exits on purpose read
    /// its end with [`Launcher::wait_exit`].
    pub fn wait_for(
        &self,
        timeout: Duration,
        what: &str,
        done: impl Fn(&[StageStatus]) -> bool,
    ) -> Vec<StageStatus> {
        let started = Instant::now();
        loop {
            if let Some(stages) = self.graph.try_status()
                && done(&stages)
            {
                return stages;
            }
            if started.elapsed() > timeout {
                panic!(
                    "timed out after {timeout:?} waiting for {what}; status {:?}\n--- launcher log ---\n{}",
                    self.graph.try_status(),
                    self.log_text()
                );
            }
            std::thread::sleep(Duration::from_millis(25));
        }
    }

    pub fn log_text(&self) -> String {
        self.graph.log_text()
    }

    pub fn wait_exit(&mut self, timeout: Duration) -> ExitStatus {
        match self.graph.wait_exit(timeout) {
            Ok(status) => status,
            Err(e) => panic!("{e}\n{}", self.log_text()),
        }
    }
}

impl Drop for Launcher {
    fn drop(&mut self) {
        let _ = self.graph.stop(Duration::from_secs(5));
        let _ = cgfm_bus::remove_stale_resources(&self.domain);
        if std::thread::panicking() {
            eprintln!(
                "--- launcher log ({}) ---\n{}",
                self.domain,
                self.log_text()
            );
        }
    }
}

pub fn read_report(path: &Path) -> Option<SinkReport> {
    let bytes = std::fs::read(path).ok()?;
    serde_json::from_slice(&bytes).ok()
}

/// Polls `probe` every 25 ms until it returns `Some`, panicking with `what` after `timeout`.
pub fn wait_until<T>(timeout: Duration, what: &str, mut probe: impl FnMut() -> Option<T>) -> T {
    let started = Instant::now();
    loop {
        if let Some(value) = probe() {
            return value;
        }
        assert!(
            started.elapsed() < timeout,
            "timed out after {timeout:?} waiting for {what}"
        );
        std::thread::sleep(Duration::from_millis(25));
    }
}

/// SIGKILL, as `kill -9` would.
pub fn kill_9(pid: u32) {
    kill(Pid::from_raw(pid as i32), Signal::SIGKILL).expect("kill -9");
}

/// Dead iceoryx2 nodes left in `domain` (stale resources).
pub fn dead_nodes(domain: &str) -> Vec<String> {
    cgfm_bus::list_nodes(domain)
        .expect("list nodes")
        .into_iter()
        .filter(|n| n.liveness == cgfm_bus::NodeLiveness::Dead)
        .map(|n| n.name)
        .collect()
}

/// One `[[stage]]` of a graph file for a system test: restarts on failure (50 ms delay),
/// generous health and start-up timeouts for debug builds on a loaded machine.
pub fn stage_toml(name: &str, command: &Path, args: &str, rate_hz: u32, restart: &str) -> String {
    format!(
        r#"
[[stage]]
name = "{name}"
command = "{command}"
args = [{args}]
rate_hz = {rate_hz}
restart = "{restart}"
restart_delay_ms = 50
health_timeout_ms = 20000
startup_timeout_ms = 30000
"#,
        command = command.display()
    )
}

/// The five-stage graph in free-running mode (docs/process-graph.md): the simulator at
/// 20 Hz with one short episode of two subtasks whose result goes to `result`, mapping
/// (checkpointing into `scratch`), field, reasoning and planner. No stage restarts.
pub fn free_running_graph(scratch: &Scratch, result: &Path, seed: u64, max_steps: u32) -> String {
    let mut graph = stage_toml(
        "sim",
        &binary("cgfm-sim-stage"),
        &format!(
            r#""--mode", "free", "--seed", "{seed}", "--min-subtasks", "2", "--max-subtasks", "2", "--max-steps", "{max_steps}", "--result", "{}""#,
            result.display()
        ),
        20,
        "never",
    );
    graph.push_str(&stage_toml(
        "mapping",
        &binary("cgfm-mapping"),
        &format!(
            r#""--mode", "free", "--checkpoint", "{}""#,
            scratch.path("mapping-checkpoint.bin").display()
        ),
        20,
        "never",
    ));
    graph.push_str(&stage_toml("field", &binary("cgfm-field"), "", 20, "never"));
    for name in ["reasoning", "planner"] {
        graph.push_str(&stage_toml(
            name,
            &binary(&format!("cgfm-{name}")),
            r#""--mode", "free""#,
            20,
            "never",
        ));
    }
    graph
}

/// Messages `stage` has counted on `channel` in direction `direction` (`In` or `Out`).
pub fn channel_messages(
    stages: &[StageStatus],
    stage: &str,
    channel: &str,
    direction: cgfm_wire::status::Direction,
) -> u64 {
    stages
        .iter()
        .find(|s| s.name == stage)
        .and_then(|s| {
            s.metrics
                .channels
                .iter()
                .find(|c| c.channel == channel && c.direction == direction)
        })
        .map_or(0, |c| c.messages)
}

/// The text embedder the in-process comparisons use (one session, batches of one: the
/// stages' settings, so embeddings are bit-identical to theirs).
pub fn test_embedder() -> std::sync::Arc<cgfm_embed::TextEmbedder> {
    std::sync::Arc::new(
        cgfm_embed::TextEmbedder::new(
            &cgfm_embed::ModelPaths::discover()
                .expect("text embedder (scripts/setup.sh installs it)"),
            cgfm_embed::EmbedderOptions {
                max_batch: 1,
                ..cgfm_embed::EmbedderOptions::default()
            },
        )
        .expect("load the text embedder"),
    )
}

/// `cgfm ctl --domain D status --json`'s stages, or `None` while no launcher answers.
pub fn ctl_status(domain: &str) -> Option<Vec<StageStatus>> {
    let output = Command::new(binary("cgfm"))
        .args(["ctl", "--domain", domain, "status", "--json"])
        .output()
        .ok()?;
    if !output.status.success() {
        return None;
    }
    let value: serde_json::Value = serde_json::from_slice(&output.stdout).ok()?;
    serde_json::from_value(value["stages"].clone()).ok()
}

/// The lock-step graph's field, reasoning and planner stages (default arguments,
/// restarted on failure): what follows mapping in every system test's graph.
pub fn downstream_stages_toml() -> String {
    let mut graph = String::new();
    for (name, bin) in [
        ("field", "cgfm-field"),
        ("reasoning", "cgfm-reasoning"),
        ("planner", "cgfm-planner"),
    ] {
        graph.push_str(&stage_toml(name, &binary(bin), "", 20, "on-failure"));
    }
    graph
}

/// `cgfm eval`'s in-process run of the episode the demo graph runs for `seed` (CGFM-Nav,
/// rule reasoner): the reference every process-graph result is compared with.
pub fn in_process_outcomes(
    seed: u64,
    subtasks: usize,
    max_steps: u32,
) -> Vec<cgfm_eval::report::SubtaskOutcome> {
    in_process_outcomes_at(seed, 0, subtasks, max_steps)
}

/// [`in_process_outcomes`] of the seed's episode `index` (the simulator stage's episode
/// after `index` others in one graph, `CGFM_DEMO_EPISODES`).
pub fn in_process_outcomes_at(
    seed: u64,
    index: usize,
    subtasks: usize,
    max_steps: u32,
) -> Vec<cgfm_eval::report::SubtaskOutcome> {
    let demo = cgfm_sim_stage::demo_episode_at(seed, index, (subtasks, subtasks), max_steps)
        .expect("the demo episode");
    cgfm_eval::runner::run_episode(
        &demo.scene,
        &demo.episode,
        cgfm_agent::Policy::Cgfm,
        &test_embedder(),
        &demo.run,
        false,
    )
    .expect("in-process episode")
    .into_iter()
    .map(|r| r.outcome)
    .collect()
}

/// Asserts that a graph's outcomes are bit for bit the in-process run's (`what` names the
/// run in the messages).
pub fn assert_same_outcomes(
    graph: &[cgfm_eval::report::SubtaskOutcome],
    in_process: &[cgfm_eval::report::SubtaskOutcome],
    what: &str,
) {
    assert_eq!(graph.len(), in_process.len(), "{what}: subtask count");
    for (g, p) in graph.iter().zip(in_process) {
        let what = format!("{what}, subtask {}", p.subtask_index);
        assert_eq!(g.subtask_index, p.subtask_index, "{what}");
        assert_eq!(g.modality, p.modality, "{what}: modality");
        assert_eq!(g.goal, p.goal, "{what}: goal");
        assert_eq!(g.success, p.success, "{what}: success");
        assert_eq!(g.actions, p.actions, "{what}: actions");
        // Bit-identical: the same code saw the same frames in the same order.
        assert_eq!(g.spl.to_bits(), p.spl.to_bits(), "{what}: SPL");
        assert_eq!(g.path_m.to_bits(), p.path_m.to_bits(), "{what}: path");
        assert_eq!(
            g.shortest_m.to_bits(),
            p.shortest_m.to_bits(),
            "{what}: shortest path"
        );
        assert!(g.actions > 0, "{what}: the agent acted");
    }
}
