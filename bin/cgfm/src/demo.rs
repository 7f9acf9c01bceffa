//! `cgfm demo`: the whole stack as a process graph (config/sim.toml) on the simulator for
//! one lock-step episode; writes `report.json` (the keys of `cgfm eval --json`),
//! `report.md` with the per-subtask table, the subtask pictures and the launcher's status
//! of the running graph into the run folder, and prints the table.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::Context;
use cgfm_eval::report::{PolicySummary, markdown_table};
use cgfm_launch::control::StageStatus;
use cgfm_launch::harness::{GraphSpec, LaunchedGraph};
use cgfm_sim_stage::EpisodeResult;
use nix::sys::signal::{Signal, kill};
use nix::unistd::Pid;

use crate::episode_args::EpisodeShape;
use crate::scene::write_text;

#[derive(clap::Args)]
#[command(mut_arg("min_subtasks", |a| a.default_value("3")))]
#[command(mut_arg("max_subtasks", |a| a.default_value("3")))]
#[command(mut_arg("max_steps", |a| a.default_value("300")))]
pub struct Args {
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Run folder [default: runs/demo-<seed>].
    #[arg(long)]
    out: Option<PathBuf>,
    /// The graph to launch.
    #[arg(long, default_value = "config/sim.toml")]
    config: PathBuf,
    #[command(flatten)]
    episode: EpisodeShape,
    /// rule (built-in, offline) or vlm (see docs/reasoning.md).
    #[arg(long, default_value = "rule")]
    reasoner: String,
    #[arg(long)]
    vlm_url: Option<String>,
    #[arg(long)]
    vlm_model: Option<String>,
    #[arg(long)]
    vlm_config: Option<PathBuf>,
    /// Give up after this many seconds.
    #[arg(long, default_value_t = 1800.0)]
    timeout_s: f64,
    /// Record every channel of the run into this MCAP file (`cgfm record --all`).
    #[arg(long)]
    record: Option<PathBuf>,
    /// Show the run live: `cgfm view` (a Foxglove WebSocket server on 127.0.0.1) for
    /// the length of the demo; open ws://127.0.0.1:PORT in Foxglove.
    #[arg(long)]
    view: bool,
    /// The viewer's port.
    #[arg(long, default_value_t = cgfm_view::ViewConfig::DEFAULT_PORT)]
    view_port: u16,
}

/// Launcher stderr lines quoted when it ends before the episode.
const LAUNCHER_TAIL_LINES: usize = cgfm_launch::harness::LOG_TAIL_LINES;

/// Fails if the launcher has ended before `what` finished, quoting the end of its log.
pub(crate) fn ensure_running(launcher: &mut LaunchedGraph, what: &str) -> anyhow::Result<()> {
    if let Some(exit) = launcher.exited()? {
        anyhow::bail!(
            "the launcher ended ({exit}) before {what} finished; the end of {}:\n{}",
            launcher.log_path().display(),
            cgfm_launch::harness::log_tail(launcher.log_path(), LAUNCHER_TAIL_LINES).join("\n")
        );
    }
    Ok(())
}

/// `cgfm launch config --domain domain --exit-on-failure` with `env`, its output into
/// `log_path` (not through a pipe to this process: a launcher writing into the pipe of a
/// dead parent would die of SIGPIPE before it stopped its stages cleanly); stopped
/// (SIGTERM: it shuts its stages down) when dropped.
pub(crate) fn launch_graph(
    config: &Path,
    domain: &str,
    env: &[(&str, std::ffi::OsString)],
    log_path: &Path,
) -> anyhow::Result<LaunchedGraph> {
    let exe = std::env::current_exe().context("finding the cgfm executable")?;
    let mut spec = GraphSpec::new(exe, config, domain, log_path).exit_on_failure();
    for (key, value) in env {
        spec = spec.env(key, value);
    }
    eprintln!("the launcher's log is {}", log_path.display());
    Ok(LaunchedGraph::start(spec)?)
}

pub fn run(args: Args) -> anyhow::Result<()> {
    args.episode.validate()?;
    anyhow::ensure!(
        args.reasoner == "rule" || args.reasoner == "vlm",
        "--reasoner {}: expected rule or vlm",
        args.reasoner
    );
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from(format!("runs/demo-{}", args.seed)));
    std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    let out = std::path::absolute(&out).context("run folder")?;
    let result_path = out.join("result.json");
    let _ = std::fs::remove_file(&result_path);
    // A fresh episode: no stage may continue an earlier run's graph or detector stream.
    cgfm_launch::harness::clear_stage_state(&out);
    let domain = format!("demo-{}", std::process::id());
    let mut env: Vec<(&str, std::ffi::OsString)> = args
        .episode
        .with_seed(args.seed)
        .vars()
        .into_iter()
        .map(|(k, v)| (k, v.into()))
        .collect();
    env.extend([
        ("CGFM_RUN_DIR", out.clone().into()),
        ("CGFM_REASONER", args.reasoner.clone().into()),
    ]);
    for (key, value) in [
        ("CGFM_VLM_URL", args.vlm_url.as_ref().map(|s| s.into())),
        ("CGFM_VLM_MODEL", args.vlm_model.as_ref().map(|s| s.into())),
        ("CGFM_VLM_CONFIG", args.vlm_config.clone().map(|p| p.into())),
    ] {
        if let Some(value) = value {
            env.push((key, value));
        }
    }
    let started = Instant::now();
    eprintln!(
        "demo: launching {} (domain {domain}), seed {}, run folder {}",
        args.config.display(),
        args.seed,
        out.display()
    );
    // The recorder and the viewer subscribe before the graph starts, so they see the
    // first frame.
    let recorder = match &args.record {
        Some(path) => {
            let mut command = vec!["record".into(), "--all".into(), "--out".into()];
            command.push(path.clone().into_os_string());
            let side = SideStage::start("recorder", &command, &domain, &out)?;
            eprintln!("demo: recording into {}", path.display());
            Some(side)
        }
        None => None,
    };
    let viewer = if args.view {
        let port = args.view_port.to_string();
        let side = SideStage::start(
            "view",
            &["view".into(), "--port".into(), port.into()],
            &domain,
            &out,
        )?;
        eprintln!(
            "demo: live view on ws://127.0.0.1:{} (Foxglove: Open connection → Foxglove WebSocket; layout config/foxglove-layout.json; the port is in {} when --view-port is 0)",
            args.view_port,
            out.join("view.log").display()
        );
        Some(side)
    } else {
        None
    };
    let log_path = out.join("launcher.log");
    let mut launcher = launch_graph(&args.config, &domain, &env, &log_path)?;
    let timeout = Duration::try_from_secs_f64(args.timeout_s).context("--timeout-s")?;
    let mut status_text: Option<String> = None;
    let result: EpisodeResult = loop {
        std::thread::sleep(Duration::from_millis(100));
        ensure_running(&mut launcher, "the episode")?;
        if status_text.is_none() && started.elapsed() > Duration::from_secs(2) {
            status_text = graph_status(&launcher);
        }
        if let Ok(text) = std::fs::read_to_string(&result_path) {
            break serde_json::from_str(&text)
                .with_context(|| format!("reading {}", result_path.display()))?;
        }
        anyhow::ensure!(
            started.elapsed() < timeout,
            "no result after {:.0} s",
            args.timeout_s
        );
    };
    if status_text.is_none() {
        status_text = graph_status(&launcher);
    }
    drop(launcher);
    if let Some(recorder) = recorder {
        recorder.stop()?;
        if let Some(path) = &args.record {
            eprintln!("demo: recorded {}", path.display());
        }
    }
    if let Some(viewer) = viewer {
        viewer.stop()?;
    }
    let elapsed_s = started.elapsed().as_secs_f64();
    let command = format!(
        "cgfm demo --seed {} --min-subtasks {} --max-subtasks {} --max-steps {} --reasoner {}",
        args.seed,
        args.episode.min_subtasks,
        args.episode.max_subtasks,
        args.episode.max_steps,
        args.reasoner
    );
    write_report(
        &out,
        &command,
        &args.config,
        &result,
        status_text.as_deref(),
        elapsed_s,
    )?;
    println!(
        "episode {} (seed {}), {} subtasks, {:.1} s; report in {}",
        result.episode_id,
        args.seed,
        result.outcomes.len(),
        elapsed_s,
        out.display()
    );
    Ok(())
}

/// A `cgfm` subcommand run as a stage on the demo's domain beside the graph (the
/// recorder, the viewer): started before the graph, once its heartbeat shows, and
/// stopped after it (SIGTERM: it closes what it holds).
struct SideStage {
    child: Child,
    stage: &'static str,
    log_path: PathBuf,
}

/// How long a side stage may take to come up, and to stop.
const SIDE_STAGE_TIMEOUT: Duration = Duration::from_secs(30);

impl SideStage {
    fn start(
        stage: &'static str,
        args: &[std::ffi::OsString],
        domain: &str,
        run_dir: &Path,
    ) -> anyhow::Result<Self> {
        let bus = cgfm_bus::Bus::open(domain, "demo").context("opening the demo's bus node")?;
        let heartbeats = bus.subscriber::<cgfm_wire::status::Heartbeat>()?;
        let log_path = run_dir.join(format!("{stage}.log"));
        let log = std::fs::File::create(&log_path)
            .with_context(|| format!("creating {}", log_path.display()))?;
        let exe = std::env::current_exe().context("finding the cgfm executable")?;
        let mut command = Command::new(exe);
        command
            .args(args)
            .args(["--domain", domain])
            .env("CGFM_STAGE", stage)
            .stdin(Stdio::null())
            .stdout(log.try_clone().with_context(|| format!("{stage} log"))?)
            .stderr(log);
        cgfm_bus::die_with_parent_by(&mut command, Signal::SIGTERM);
        let mut child = command
            .spawn()
            .with_context(|| format!("starting the {stage}"))?;
        let started = Instant::now();
        loop {
            let mut up = false;
            heartbeats.receive_all(|beat| {
                up |= beat.is_ok_and(|b| b.stage == stage);
            })?;
            if up {
                break;
            }
            if let Some(exit) = child.try_wait()? {
                anyhow::bail!(
                    "the {stage} ended ({exit}) before it started; the end of {}:\n{}",
                    log_path.display(),
                    cgfm_launch::harness::log_tail(&log_path, LAUNCHER_TAIL_LINES).join("\n")
                );
            }
            if started.elapsed() > SIDE_STAGE_TIMEOUT {
                let _ = child.kill();
                anyhow::bail!("the {stage} did not come up within {SIDE_STAGE_TIMEOUT:?}");
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        Ok(Self {
            child,
            stage,
            log_path,
        })
    }

    fn stop(mut self) -> anyhow::Result<()> {
        let stage = self.stage;
        let _ = kill(Pid::from_raw(self.child.id() as i32), Signal::SIGTERM);
        let started = Instant::now();
        let exit = loop {
            if let Some(exit) = self.child.try_wait()? {
                break exit;
            }
            if started.elapsed() > SIDE_STAGE_TIMEOUT {
                let _ = self.child.kill();
                anyhow::bail!("the {stage} did not stop within {SIDE_STAGE_TIMEOUT:?}");
            }
            std::thread::sleep(Duration::from_millis(20));
        };
        anyhow::ensure!(
            exit.success(),
            "the {stage} failed ({exit}); the end of {}:\n{}",
            self.log_path.display(),
            cgfm_launch::harness::log_tail(&self.log_path, LAUNCHER_TAIL_LINES).join("\n")
        );
        Ok(())
    }
}

/// The launched graph's status as a Markdown table (`None` while the launcher does not
/// answer).
pub(crate) fn graph_status(launcher: &LaunchedGraph) -> Option<String> {
    launcher.try_status().map(|stages| status_table(&stages))
}

/// The graph's status once every live stage has sent a heartbeat after `since` (e.g. the
/// moment the result appeared), so its gauges count everything up to then; the newest
/// status when `patience` runs out first.
pub(crate) fn graph_status_after(
    launcher: &mut LaunchedGraph,
    since: Instant,
    patience: Duration,
) -> Option<String> {
    // A heartbeat received this long after `since` left its stage after `since`: the
    // launcher drains the bus far more often than that.
    const IN_FLIGHT: Duration = Duration::from_millis(50);
    let fresh = |stages: &[StageStatus]| {
        let asked = Instant::now();
        stages.iter().filter(|s| s.pid.is_some()).all(|s| {
            s.ms_since_heartbeat.is_some_and(|ms| {
                asked
                    .checked_sub(Duration::from_millis(ms))
                    .is_some_and(|received| received > since + IN_FLIGHT)
            })
        })
    };
    match launcher.wait_for(patience, "a heartbeat from every stage", fresh) {
        Ok(stages) => Some(status_table(&stages)),
        Err(_) => graph_status(launcher),
    }
}

fn status_table(stages: &[StageStatus]) -> String {
    let mut text = String::from(
        "| stage | state | pid | restarts | uptime s | heartbeat ms | rate Hz | in | out | last latency ms | rejected | gauges |\n|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|\n",
    );
    for s in stages {
        let gauges: Vec<String> = s
            .metrics
            .gauges
            .iter()
            .map(|(name, value)| format!("{name} {value}"))
            .collect();
        text.push_str(&format!(
            "| {} | {} | {} | {} | {:.1} | {} | {:.1} | {} | {} | {} | {} | {} |\n",
            s.name,
            s.state,
            s.pid.map_or("-".into(), |p| p.to_string()),
            s.restarts,
            s.uptime_s.unwrap_or(0.0),
            s.ms_since_heartbeat.map_or("-".into(), |m| m.to_string()),
            s.metrics.rate_hz,
            s.metrics.counters.messages_in,
            s.metrics.counters.messages_out,
            s.metrics
                .last_latency_ms
                .map_or("-".into(), |l| format!("{l:.2}")),
            s.metrics.counters.rejected_inputs,
            gauges.join(", ")
        ));
    }
    text
}

/// `report.json` (the keys of `cgfm eval --json`), `report.md` (titled by `command`) and
/// the per-subtask table on stdout.
pub(crate) fn write_report(
    out: &Path,
    command: &str,
    graph: &Path,
    result: &EpisodeResult,
    status: Option<&str>,
    elapsed_s: f64,
) -> anyhow::Result<()> {
    let summary = PolicySummary::new("cgfm", 1, &result.outcomes);
    write_text(
        &out.join("report.json"),
        &serde_json::to_string_pretty(&summary)?,
    )?;
    let mut subtasks = String::from(
        "| subtask | modality | goal | result | SPL | actions | path m | shortest m | picture |\n|---:|---|---|---|---:|---:|---:|---:|---|\n",
    );
    for o in &result.outcomes {
        subtasks.push_str(&format!(
            "| {} | {} | {} | {} | {:.2} | {} | {:.1} | {:.1} | [png](pictures/subtask_{:02}.png) |\n",
            o.subtask_index,
            o.modality.name(),
            o.goal.replace('|', "/"),
            if o.success { "success" } else { "failure" },
            o.spl,
            o.actions,
            o.path_m,
            o.shortest_m,
            o.subtask_index
        ));
    }
    let table = markdown_table(std::slice::from_ref(&summary));
    println!("{table}\n{subtasks}");
    let mut md = format!(
        "# cgfm demo\n\n`{command}` — graph {}, episode {}, {:.1} s\n\n{table}\n\n{subtasks}\n",
        graph.display(),
        result.episode_id,
        elapsed_s
    );
    md.push_str(
        "Pictures: grey unknown, white free, black obstacles, orange the field S(x|q), \
         green dots relevant nodes, black dots rejected nodes, blue the trajectory.\n",
    );
    if let Some(status) = status {
        md.push_str(&format!(
            "\n## The running graph (`cgfm ctl status`)\n\n{status}"
        ));
    }
    write_text(&out.join("report.md"), &md)
}
