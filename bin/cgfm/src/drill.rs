//! `cgfm drill`: fault drill on a running process graph. During an episode, SIGKILL a
//! seeded random stage every few seconds and measure, per kill, how long until the
//! launcher has a new process of that stage heartbeating `running`, and the scene graph's
//! node count before and after; then whether the episode still completed and what
//! iceoryx2 resources of the domain are left after shutdown. See docs/drills.md.
//!
//! The launched graph and its status polling ([`GraphRun`]) are shared with `cgfm soak`.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant, SystemTime};

use anyhow::Context;
use cgfm_launch::control::StageStatus;
use cgfm_launch::harness::{GraphSpec, LaunchedGraph};
use nix::sys::signal::{Signal, kill};
use nix::unistd::Pid;
use rand::SeedableRng;
use rand::seq::IndexedRandom;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::episode_args::{EpisodeEnv, EpisodeShape};

#[derive(clap::Args)]
pub struct Args {
    /// The graph to launch.
    #[arg(long, default_value = "config/sim.toml")]
    config: PathBuf,
    /// How many stage processes to kill.
    #[arg(long, default_value_t = 10)]
    kills: usize,
    /// Pause between a respawn and the next kill.
    #[arg(long, default_value_t = 3.0)]
    every_s: f64,
    /// Seed of the choice of stage to kill.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Stages that may be killed, comma-separated [default: every stage except `sim`].
    #[arg(long, value_delimiter = ',')]
    stages: Vec<String>,
    /// Episode seed (CGFM_DEMO_SEED of the simulator stage).
    #[arg(long, default_value_t = 1)]
    episode_seed: u64,
    #[command(flatten)]
    episode: EpisodeShape,
    /// Run folder (result, checkpoint, launcher log) [default: runs/drill-<seed>].
    #[arg(long)]
    out: Option<PathBuf>,
    /// Write the drill's results here.
    #[arg(long)]
    json: Option<PathBuf>,
    /// Give up on a respawn after this long (the kill is then recorded without one).
    #[arg(long, default_value_t = 30.0)]
    respawn_timeout_s: f64,
    /// Wait this long for the episode's result after the last kill.
    #[arg(long, default_value_t = 900.0)]
    episode_timeout_s: f64,
    /// The respawn target (docs/drills.md: 1 s); a slower respawn is a missed target.
    #[arg(long, default_value_t = RESPAWN_TARGET_MS)]
    respawn_target_ms: f64,
}

/// One kill and what followed.
#[derive(Clone, Debug, Serialize)]
pub struct KillRecord {
    pub stage: String,
    /// Seconds since the graph was running.
    pub at_s: f64,
    pub killed_pid: u32,
    pub new_pid: Option<u32>,
    /// Kill → a new process of the stage heartbeating `running`; `None`: not within the timeout.
    pub respawn_ms: Option<f64>,
    /// Scene graph nodes just before the kill / once the new process reported them.
    pub nodes_before: Option<u64>,
    pub nodes_after: Option<u64>,
    /// Where the node counts came from: `gauge` (heartbeat) or `checkpoint` (file).
    pub nodes_source: Option<&'static str>,
}

#[derive(Debug, Serialize)]
pub struct DrillReport {
    pub config: String,
    pub domain: String,
    pub seed: u64,
    /// Kills done (fewer than asked when the episode ended first).
    pub kills: usize,
    pub kills_requested: usize,
    pub max_respawn_ms: Option<f64>,
    /// A kill after which no process came back within the timeout.
    pub respawn_missing: bool,
    pub node_count_dropped: bool,
    pub episode_completed: bool,
    /// Nodes and services of the domain still registered after shutdown.
    pub stale_resources: usize,
    pub stale_nodes: Vec<String>,
    pub stale_services: Vec<String>,
    /// Files under /dev/shm and /tmp/iceoryx2 created during the drill and still there
    /// after it: machine-wide, so other iceoryx2 users running at the same time add to it.
    pub new_files_left: usize,
    pub per_kill: Vec<KillRecord>,
    /// The respawn target this drill was held to.
    pub respawn_target_ms: f64,
}

/// The drill's respawn target: a killed stage heartbeats again within this.
pub const RESPAWN_TARGET_MS: f64 = 1000.0;

impl DrillReport {
    /// Respawn ≤ 1 s, node count never drops, the episode completed, nothing stale.
    pub fn targets_met(&self) -> bool {
        self.missed_targets().is_empty()
    }

    /// Each target missed, said in words; empty when every target was met.
    pub fn missed_targets(&self) -> Vec<String> {
        let mut missed = Vec::new();
        if self.respawn_missing {
            missed.push("a killed stage did not come back".to_owned());
        }
        // No kill, no respawn to miss; a kill without a respawn is `respawn_missing`.
        let target = self.respawn_target_ms;
        if let Some(ms) = self.max_respawn_ms.filter(|ms| *ms > target) {
            missed.push(format!("respawn took {ms:.0} ms (target ≤ {target:.0} ms)"));
        }
        if self.node_count_dropped {
            missed.push("the scene graph's node count dropped after a kill".to_owned());
        }
        if !self.episode_completed {
            missed.push("the episode did not complete".to_owned());
        }
        if self.stale_resources > 0 {
            missed.push(format!(
                "{} stale iceoryx2 resources left",
                self.stale_resources
            ));
        }
        missed
    }
}

/// A graph launched for an episode run (`cgfm_launch::harness`): a fresh run folder (no
/// earlier result, no earlier memory), the episode and `CGFM_RUN_DIR` in its
/// environment, `--exit-on-failure`, stopped (SIGTERM, then SIGKILL) on drop.
pub(crate) struct GraphRun {
    pub run_dir: PathBuf,
    graph: LaunchedGraph,
}

impl GraphRun {
    pub fn start(
        config: &Path,
        domain: &str,
        run_dir: &Path,
        episode: &EpisodeEnv,
        extra_env: &[(&str, String)],
    ) -> anyhow::Result<Self> {
        std::fs::create_dir_all(run_dir)
            .with_context(|| format!("creating {}", run_dir.display()))?;
        let run_dir = std::path::absolute(run_dir).context("run folder")?;
        for stale in ["result.json", "episodes.jsonl"] {
            let _ = std::fs::remove_file(run_dir.join(stale));
        }
        cgfm_launch::harness::clear_stage_state(&run_dir);
        let mut spec = GraphSpec::new(
            std::env::current_exe().context("finding the cgfm executable")?,
            config,
            domain,
            run_dir.join("launcher.log"),
        )
        .exit_on_failure()
        .env("CGFM_RUN_DIR", &run_dir);
        for (key, value) in episode
            .vars()
            .iter()
            .map(|(k, v)| (*k, v.as_str()))
            .chain(extra_env.iter().map(|(k, v)| (*k, v.as_str())))
        {
            spec = spec.env(key, value);
        }
        Ok(Self {
            run_dir,
            graph: LaunchedGraph::start(spec)?,
        })
    }

    /// The launcher's process id.
    pub fn pid(&self) -> u32 {
        self.graph.pid()
    }

    /// Every stage's status, `None` while the launcher does not answer.
    pub fn status(&self) -> Option<Vec<StageStatus>> {
        self.graph.try_status()
    }

    /// Fails if the launcher already ended, quoting the end of its log.
    pub fn ensure_alive(&mut self) -> anyhow::Result<()> {
        Ok(self.graph.ensure_running()?)
    }

    /// The launcher's exit status, once it ended.
    pub fn ended(&mut self) -> anyhow::Result<Option<std::process::ExitStatus>> {
        Ok(self.graph.exited()?)
    }

    /// Why the run cannot go on after the launcher ended with `exit`.
    pub fn ended_error(&self, exit: std::process::ExitStatus) -> anyhow::Error {
        self.graph.ended_error(exit).into()
    }

    pub fn wait_all_running(&mut self, timeout: Duration) -> anyhow::Result<Vec<StageStatus>> {
        Ok(self.graph.wait_all_running(timeout)?)
    }

    pub fn result_written(&self) -> bool {
        self.run_dir.join("result.json").is_file()
    }

    /// SIGTERM (the launcher stops its stages and cleans up), SIGKILL after `grace`.
    pub fn stop(&mut self, grace: Duration) -> anyhow::Result<std::process::ExitStatus> {
        Ok(self.graph.stop(grace)?)
    }
}

/// The stage called `name`.
pub(crate) fn stage<'a>(stages: &'a [StageStatus], name: &str) -> Option<&'a StageStatus> {
    stages.iter().find(|s| s.name == name)
}

/// The scene graph's node count: the largest `graph_nodes` gauge any stage reports in
/// its heartbeat.
fn gauge_nodes(stages: &[StageStatus]) -> Option<u64> {
    stages
        .iter()
        .filter_map(|s| s.metrics.gauge("graph_nodes"))
        .map(|n| n as u64)
        .max()
}

/// The node count after a kill, counting what the new mapping process removed itself:
/// `graph_nodes + nodes_removed` (pruning and merges remove nodes by design; a kill must
/// not lose any, so the restored graph plus what was pruned since is compared with the
/// count before the kill).
fn gauge_nodes_kept_or_removed(stages: &[StageStatus]) -> Option<u64> {
    stages
        .iter()
        .filter_map(|s| {
            s.metrics
                .gauge("graph_nodes")
                .map(|n| n + s.metrics.gauge("nodes_removed").unwrap_or(0.0))
        })
        .map(|n| n as u64)
        .max()
}

/// When mapping reports no gauge (it is down): its checkpoint file and when it was written.
fn checkpoint_nodes(run_dir: &Path) -> Option<(u64, SystemTime)> {
    let path = run_dir.join("mapping-checkpoint.bin");
    let written = std::fs::metadata(&path).and_then(|m| m.modified()).ok()?;
    let checkpoint = cgfm_stages::MappingCheckpoint::read(&path).ok()??;
    Some((checkpoint.graph.node_count() as u64, written))
}

/// Every file under the folders iceoryx2 writes to.
fn iceoryx2_files() -> BTreeSet<PathBuf> {
    fn walk(dir: &Path, into: &mut BTreeSet<PathBuf>) {
        let Ok(entries) = std::fs::read_dir(dir) else {
            return;
        };
        for entry in entries.flatten() {
            let path = entry.path();
            match entry.file_type() {
                Ok(t) if t.is_dir() => walk(&path, into),
                Ok(_) => {
                    into.insert(path);
                }
                Err(_) => {}
            }
        }
    }
    let mut files = BTreeSet::new();
    for dir in ["/dev/shm", "/tmp/iceoryx2"] {
        walk(Path::new(dir), &mut files);
    }
    files
}

pub fn run(args: Args) -> anyhow::Result<()> {
    args.episode.validate()?;
    anyhow::ensure!(
        args.every_s.is_finite() && args.every_s >= 0.0,
        "--every-s {}: expected a non-negative number of seconds",
        args.every_s
    );
    let respawn_timeout =
        Duration::try_from_secs_f64(args.respawn_timeout_s).context("--respawn-timeout-s")?;
    let episode_timeout =
        Duration::try_from_secs_f64(args.episode_timeout_s).context("--episode-timeout-s")?;
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from(format!("runs/drill-{}", args.seed)));
    let domain = format!("drill-{}", std::process::id());
    let files_before = iceoryx2_files();
    eprintln!(
        "drill: launching {} (domain {domain}), {} kills every {} s, seed {}",
        args.config.display(),
        args.kills,
        args.every_s,
        args.seed
    );
    let mut graph = GraphRun::start(
        &args.config,
        &domain,
        &out,
        &args.episode.with_seed(args.episode_seed),
        &[],
    )?;
    let status = graph.wait_all_running(Duration::from_secs(60))?;
    let names: Vec<String> = status.iter().map(|s| s.name.clone()).collect();
    let victims: Vec<String> = if args.stages.is_empty() {
        names.iter().filter(|n| *n != "sim").cloned().collect()
    } else {
        for name in &args.stages {
            anyhow::ensure!(
                names.contains(name),
                "--stages: no stage `{name}` in {} (stages: {})",
                args.config.display(),
                names.join(", ")
            );
        }
        args.stages.clone()
    };
    anyhow::ensure!(!victims.is_empty(), "no stage to kill");

    let mut rng = ChaCha8Rng::seed_from_u64(args.seed);
    let running_since = Instant::now();
    let mut per_kill = Vec::new();
    for _ in 0..args.kills {
        sleep_unless_done(&mut graph, Duration::from_secs_f64(args.every_s))?;
        if graph.result_written() {
            eprintln!("drill: the episode ended before all kills were done");
            break;
        }
        let name = victims.choose(&mut rng).context("no stage to kill")?;
        let record = kill_and_watch(&mut graph, name, running_since, respawn_timeout)?;
        eprintln!(
            "kill {}: {} pid {} → {} after {} (nodes {} → {})",
            per_kill.len() + 1,
            record.stage,
            record.killed_pid,
            record.new_pid.map_or("-".into(), |p| p.to_string()),
            record
                .respawn_ms
                .map_or("no respawn".into(), |ms| format!("{ms:.0} ms")),
            record.nodes_before.map_or("-".into(), |n| n.to_string()),
            record.nodes_after.map_or("-".into(), |n| n.to_string()),
        );
        per_kill.push(record);
    }
    let waited = Instant::now();
    while !graph.result_written() && waited.elapsed() < episode_timeout {
        graph.ensure_alive()?;
        std::thread::sleep(Duration::from_millis(200));
    }
    let episode_completed = graph.result_written();
    graph.stop(Duration::from_secs(10))?;
    drop(graph);

    let stale_nodes: Vec<String> = cgfm_bus::list_nodes(&domain)
        .context("listing the domain's nodes")?
        .into_iter()
        .map(|n| format!("{} (pid {}, {:?})", n.name, n.pid, n.liveness))
        .collect();
    let stale_services = cgfm_bus::list_services(&domain).context("listing services")?;
    let new_files_left = iceoryx2_files().difference(&files_before).count();
    let max_respawn_ms = per_kill
        .iter()
        .filter_map(|k| k.respawn_ms)
        .max_by(f64::total_cmp);
    let report = DrillReport {
        config: args.config.display().to_string(),
        domain,
        seed: args.seed,
        kills: per_kill.len(),
        kills_requested: args.kills,
        max_respawn_ms,
        respawn_missing: per_kill.iter().any(|k| k.respawn_ms.is_none()),
        node_count_dropped: per_kill
            .iter()
            .any(|k| matches!((k.nodes_before, k.nodes_after), (Some(b), Some(a)) if a < b)),
        episode_completed,
        stale_resources: stale_nodes.len() + stale_services.len(),
        stale_nodes,
        stale_services,
        new_files_left,
        per_kill,
        respawn_target_ms: args.respawn_target_ms,
    };
    print_report(&report);
    if let Some(path) = &args.json {
        crate::scene::write_text(path, &serde_json::to_string_pretty(&report)?)?;
    }
    let missed = report.missed_targets();
    anyhow::ensure!(
        missed.is_empty(),
        "drill targets missed: {}",
        missed.join("; ")
    );
    Ok(())
}

/// Sleeps `pause`, returning early once the episode's result exists.
fn sleep_unless_done(graph: &mut GraphRun, pause: Duration) -> anyhow::Result<()> {
    let started = Instant::now();
    while started.elapsed() < pause && !graph.result_written() {
        graph.ensure_alive()?;
        std::thread::sleep(Duration::from_millis(20).min(pause));
    }
    Ok(())
}

fn kill_and_watch(
    graph: &mut GraphRun,
    name: &str,
    running_since: Instant,
    respawn_timeout: Duration,
) -> anyhow::Result<KillRecord> {
    // The victim must be up (a previous kill of it may still be respawning).
    let started = Instant::now();
    let (status, pid) = loop {
        graph.ensure_alive()?;
        if let Some(status) = graph.status()
            && let Some(s) = stage(&status, name)
            && s.state == "running"
            && let Some(pid) = s.pid
        {
            break (status, pid);
        }
        anyhow::ensure!(
            started.elapsed() < respawn_timeout,
            "stage `{name}` not running for {:.0} s",
            respawn_timeout.as_secs_f64()
        );
        std::thread::sleep(Duration::from_millis(20));
    };
    let checkpoint_before = checkpoint_nodes(&graph.run_dir);
    let (nodes_before, nodes_source) = match gauge_nodes(&status) {
        Some(n) => (Some(n), Some("gauge")),
        None => match checkpoint_before {
            Some((n, _)) => (Some(n), Some("checkpoint")),
            None => (None, None),
        },
    };
    let at_s = running_since.elapsed().as_secs_f64();
    let killed = Instant::now();
    let killed_wall = SystemTime::now();
    kill(Pid::from_raw(pid as i32), Signal::SIGKILL)
        .with_context(|| format!("kill -9 {pid} (stage {name})"))?;
    let mut new_pid = None;
    let mut respawn_ms = None;
    while killed.elapsed() < respawn_timeout {
        graph.ensure_alive()?;
        if let Some(status) = graph.status()
            && let Some(s) = stage(&status, name)
            && s.state == "running"
            && let Some(p) = s.pid.filter(|p| *p != pid)
        {
            respawn_ms = Some(killed.elapsed().as_secs_f64() * 1e3);
            new_pid = Some(p);
            break;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    // The count after: once the new process has reported it (its gauge), or has written
    // its own checkpoint; at most a few seconds.
    let mut nodes_after = None;
    if new_pid.is_some() {
        let waited = Instant::now();
        while nodes_after.is_none() && waited.elapsed() < Duration::from_secs(5) {
            nodes_after = match nodes_source {
                Some("gauge") => graph.status().and_then(|s| gauge_nodes_kept_or_removed(&s)),
                Some(_) => checkpoint_nodes(&graph.run_dir)
                    .filter(|(_, written)| *written > killed_wall)
                    .map(|(n, _)| n),
                None => None,
            };
            if nodes_after.is_none() {
                if graph.result_written() {
                    break;
                }
                std::thread::sleep(Duration::from_millis(20));
            }
        }
    }
    Ok(KillRecord {
        stage: name.to_owned(),
        at_s,
        killed_pid: pid,
        new_pid,
        respawn_ms,
        nodes_before,
        nodes_after,
        nodes_source,
    })
}

fn print_report(report: &DrillReport) {
    println!("| # | stage | at s | respawn ms | nodes before | nodes after |");
    println!("|---:|---|---:|---:|---:|---:|");
    let show = |n: Option<u64>| n.map_or("-".to_owned(), |n| n.to_string());
    for (i, k) in report.per_kill.iter().enumerate() {
        println!(
            "| {} | {} | {:.1} | {} | {} | {} |",
            i + 1,
            k.stage,
            k.at_s,
            k.respawn_ms.map_or("none".into(), |ms| format!("{ms:.0}")),
            show(k.nodes_before),
            show(k.nodes_after)
        );
    }
    println!(
        "kills {}/{}, max respawn {}, node count dropped: {}, episode completed: {}, stale resources: {} (nodes {:?}, services {:?}), new iceoryx2 files left on the machine: {}",
        report.kills,
        report.kills_requested,
        report
            .max_respawn_ms
            .map_or("-".into(), |ms| format!("{ms:.0} ms")),
        report.node_count_dropped,
        report.episode_completed,
        report.stale_resources,
        report.stale_nodes,
        report.stale_services,
        report.new_files_left
    );
    println!(
        "targets (respawn ≤ 1 s, node count never drops, episode completed, 0 stale): {}",
        if report.targets_met() {
            "met"
        } else {
            "MISSED"
        }
    );
}
