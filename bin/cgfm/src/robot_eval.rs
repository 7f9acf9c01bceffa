//! `cgfm robot-eval`: SR and SPL with continuous motion. For each policy and seed it
//! launches the robot graph on the robot-like simulator (config/sim-robot-eval.toml:
//! camera at 15 Hz, controller at 20 Hz, velocity commands integrated by the body) for
//! the seed's episodes, which the sim stage publishes and scores with GOAT-Bench's rule
//! on the true pose; then it prints the `cgfm eval` tables for those episodes, with the
//! paired comparison. The episodes are those of `cgfm eval --seed S` with the same shape,
//! so the discrete counterpart is one `cgfm eval` command away (the report names it).
//!
//! Free-running: every stage runs at its own rate in real time, so one episode takes as
//! long as the robot drives, and results depend on the machine's load.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::Context;
use cgfm_agent::Policy;
use cgfm_eval::report::{
    FailureBreakdown, PairedComparison, PolicySpread, PolicySummary, SeededOutcome, SubtaskOutcome,
    markdown_paired_table, markdown_spread_table, markdown_table,
};
use cgfm_sim_stage::EpisodeResult;

use crate::demo::{ensure_running, graph_status_after, launch_graph};
use crate::episode_args::EpisodeShape;
use crate::eval::{SeedList, paired_heading, parse_seeds};
use crate::scene::write_text;

#[derive(clap::Args)]
#[command(mut_arg("min_subtasks", |a| a.default_value("3")))]
#[command(mut_arg("max_subtasks", |a| a.default_value("3")))]
#[command(mut_arg("max_steps", |a| a.default_value("300")))]
pub struct Args {
    /// Benchmark seeds: "1", "1,2,3", "1-3".
    #[arg(long, default_value = "1", value_parser = parse_seeds)]
    seeds: SeedList,
    /// Episodes per seed (each in its own house).
    #[arg(long, default_value_t = 12)]
    episodes: usize,
    #[command(flatten)]
    episode: EpisodeShape,
    /// Time per subtask, simulated seconds: the continuous counterpart of --max-steps
    /// (300 steps of 0.25 m at the graph's 0.5 m/s are 150 s of driving).
    #[arg(long, default_value_t = 150.0)]
    subtask_time_s: f64,
    /// Policies, comma-separated (cgfm first: the others are paired against it).
    #[arg(long, default_value = "cgfm,nearest-frontier", value_delimiter = ',')]
    policies: Vec<String>,
    /// The graph to launch.
    #[arg(long, default_value = "config/sim-robot-eval.toml")]
    config: PathBuf,
    /// Run folder [default: runs/robot-eval]: report.md, report.json, and per run
    /// `<policy>-seed<S>/` with episodes.jsonl, launcher.log and the graph's status.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Give up on one (policy, seed) run after this many seconds [default: twice the
    /// subtasks' time, plus two minutes].
    #[arg(long)]
    timeout_s: Option<f64>,
    /// (policy, seed) runs at once, each its own graph on its own domain. With as many
    /// jobs as policies, every policy runs under the same machine load at the same time.
    #[arg(long, default_value_t = 1)]
    jobs: usize,
}

/// One (policy, seed) run's scored episodes.
struct Run {
    policy: Policy,
    seed: u64,
    episodes: Vec<EpisodeResult>,
    elapsed_s: f64,
}

impl Run {
    fn outcomes(&self) -> Vec<SubtaskOutcome> {
        self.episodes
            .iter()
            .flat_map(|e| e.outcomes.iter().cloned())
            .collect()
    }
}

pub fn run(args: Args) -> anyhow::Result<()> {
    args.episode.validate()?;
    anyhow::ensure!(args.episodes > 0, "--episodes must be at least 1");
    anyhow::ensure!(
        args.subtask_time_s.is_finite() && args.subtask_time_s > 0.0,
        "--subtask-time-s {}: must be a positive number of seconds",
        args.subtask_time_s
    );
    let policies: Vec<Policy> = args
        .policies
        .iter()
        .map(|name| {
            Policy::from_name(name).with_context(|| {
                format!("--policies: '{name}' is not cgfm, nearest-frontier or graph-only")
            })
        })
        .collect::<anyhow::Result<_>>()?;
    anyhow::ensure!(!policies.is_empty(), "--policies: no policy given");
    anyhow::ensure!(
        args.config.is_file(),
        "--config {}: no such graph file",
        args.config.display()
    );
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from("runs/robot-eval"));
    std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    let out = std::path::absolute(&out).context("run folder")?;
    let subtask_time = args.subtask_time_s * args.episode.max_subtasks as f64;
    let timeout_s = args
        .timeout_s
        .unwrap_or(2.0 * subtask_time * args.episodes as f64 + 120.0);
    let timeout = Duration::try_from_secs_f64(timeout_s).context("--timeout-s")?;
    anyhow::ensure!(args.jobs >= 1, "--jobs must be at least 1");
    let todo: Vec<(u64, Policy)> = args
        .seeds
        .0
        .iter()
        .flat_map(|&seed| policies.iter().map(move |&p| (seed, p)))
        .collect();
    let mut runs = Vec::new();
    for batch in todo.chunks(args.jobs) {
        let finished: Vec<anyhow::Result<Run>> = std::thread::scope(|scope| {
            let handles: Vec<_> = batch
                .iter()
                .map(|&(seed, policy)| {
                    let dir = out.join(format!("{}-seed{seed}", policy.name()));
                    let args = &args;
                    scope.spawn(move || run_graph(args, policy, seed, &dir, timeout))
                })
                .collect();
            handles
                .into_iter()
                .map(|h| {
                    h.join()
                        .unwrap_or_else(|_| Err(anyhow::anyhow!("a run's thread panicked")))
                })
                .collect()
        });
        for run in finished {
            runs.push(run?);
        }
    }
    let report = report(&args, &policies, &runs);
    println!("{}", report.markdown);
    write_text(&out.join("report.md"), &report.markdown)?;
    write_text(
        &out.join("report.json"),
        &serde_json::to_string_pretty(&report.json)?,
    )?;
    eprintln!("robot-eval: report in {}", out.display());
    Ok(())
}

/// Launches the graph for one policy and seed and waits for its last episode.
fn run_graph(
    args: &Args,
    policy: Policy,
    seed: u64,
    dir: &Path,
    timeout: Duration,
) -> anyhow::Result<Run> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let result_path = dir.join("result.json");
    let episodes_path = dir.join("episodes.jsonl");
    for stale in [&result_path, &episodes_path] {
        let _ = std::fs::remove_file(stale);
    }
    cgfm_launch::harness::clear_stage_state(dir);
    let domain = format!("robot-eval-{}-{seed}-{}", policy.name(), std::process::id());
    let mut env: Vec<(&str, std::ffi::OsString)> = args
        .episode
        .with_seed(seed)
        .vars()
        .into_iter()
        .map(|(k, v)| (k, v.into()))
        .collect();
    env.extend([
        ("CGFM_DEMO_EPISODES", args.episodes.to_string().into()),
        (
            "CGFM_SIM_SUBTASK_TIME_S",
            args.subtask_time_s.to_string().into(),
        ),
        ("CGFM_POLICY", policy.name().into()),
        ("CGFM_RUN_DIR", dir.as_os_str().to_owned()),
    ]);
    eprintln!(
        "robot-eval: {} on seed {seed}, {} episodes (domain {domain})",
        policy.name(),
        args.episodes
    );
    let log_path = dir.join("launcher.log");
    let started = Instant::now();
    let mut launcher = launch_graph(&args.config, &domain, &env, &log_path)?;
    let mut reported = 0;
    loop {
        std::thread::sleep(Duration::from_millis(500));
        ensure_running(&mut launcher, "the run")?;
        let done = std::fs::read_to_string(&episodes_path).map_or(0, |t| t.lines().count());
        if done > reported {
            reported = done;
            eprintln!(
                "robot-eval: {} seed {seed}: {done}/{} episodes, {:.0} s",
                policy.name(),
                args.episodes,
                started.elapsed().as_secs_f64()
            );
        }
        if result_path.is_file() {
            break;
        }
        anyhow::ensure!(
            started.elapsed() < timeout,
            "{} on seed {seed}: {reported} of {} episodes after {:.0} s (--timeout-s); the graph's log is {}",
            policy.name(),
            args.episodes,
            timeout.as_secs_f64(),
            log_path.display()
        );
    }
    // The graph's gauges at the end (frames skipped, collisions, stops, timeouts), from
    // heartbeats sent after the result: the last Stop is counted in them.
    if let Some(status) = graph_status_after(&mut launcher, Instant::now(), Duration::from_secs(5))
    {
        write_text(&dir.join("status.md"), &status)?;
    }
    drop(launcher);
    let text = std::fs::read_to_string(&episodes_path)
        .with_context(|| format!("reading {}", episodes_path.display()))?;
    let episodes = text
        .lines()
        .enumerate()
        .map(|(i, line)| {
            serde_json::from_str::<EpisodeResult>(line)
                .with_context(|| format!("{} line {}", episodes_path.display(), i + 1))
        })
        .collect::<anyhow::Result<Vec<_>>>()?;
    anyhow::ensure!(
        episodes.len() == args.episodes,
        "{}: {} episodes, expected {}",
        episodes_path.display(),
        episodes.len(),
        args.episodes
    );
    Ok(Run {
        policy,
        seed,
        episodes,
        elapsed_s: started.elapsed().as_secs_f64(),
    })
}

struct Report {
    markdown: String,
    json: serde_json::Value,
}

fn report(args: &Args, policies: &[Policy], runs: &[Run]) -> Report {
    let seeds = &args.seeds.0;
    let seeds_text: Vec<String> = seeds.iter().map(u64::to_string).collect();
    let seeds_text = seeds_text.join(",");
    let shape = format!(
        "--min-subtasks {} --max-subtasks {}",
        args.episode.min_subtasks, args.episode.max_subtasks
    );
    let mut md = format!(
        "# cgfm robot-eval\n\n`cgfm robot-eval --seeds {seeds_text} --episodes {} {shape} --subtask-time-s {} --policies {}`\n\n\
         Continuous motion on the robot-like simulator ({}), scored with GOAT-Bench's rule on the true pose. \
         The same episodes in discrete steps: `cgfm eval --seeds {seeds_text} --episodes {} {shape} --max-steps {} --policy all`.\n\n",
        args.episodes,
        args.subtask_time_s,
        args.policies.join(","),
        args.config.display(),
        args.episodes,
        args.episode.max_steps,
    );
    let per_seed: Vec<Vec<PolicySummary>> = seeds
        .iter()
        .map(|&seed| {
            runs.iter()
                .filter(|r| r.seed == seed)
                .map(|r| PolicySummary::new(r.policy.name(), r.episodes.len(), &r.outcomes()))
                .collect()
        })
        .collect();
    for (seed, rows) in seeds.iter().zip(&per_seed) {
        md.push_str(&format!("### seed {seed}\n\n{}\n", markdown_table(rows)));
    }
    let spreads: Vec<PolicySpread> = (0..policies.len())
        .map(|k| PolicySpread::over(&per_seed.iter().map(|rows| &rows[k]).collect::<Vec<_>>()))
        .collect();
    if seeds.len() > 1 {
        md.push_str(&format!(
            "### over {} seeds: mean ± sd over seeds\n\n{}\n",
            seeds.len(),
            markdown_spread_table(&spreads)
        ));
    }
    let seeded = |policy: Policy| -> Vec<SeededOutcome> {
        runs.iter()
            .filter(|r| r.policy == policy)
            .flat_map(|r| {
                r.outcomes().into_iter().map(move |outcome| SeededOutcome {
                    seed: r.seed,
                    outcome,
                })
            })
            .collect()
    };
    let paired: Vec<PairedComparison> = match policies.split_first() {
        Some((&reference, others)) => others
            .iter()
            .map(|&p| {
                PairedComparison::of(reference.name(), &seeded(reference), p.name(), &seeded(p))
            })
            .collect(),
        None => Vec::new(),
    };
    if !paired.is_empty() {
        md.push_str(&paired_heading(&paired));
        md.push_str(&markdown_paired_table(&paired));
        md.push('\n');
    }
    for &policy in policies {
        let outcomes: Vec<SubtaskOutcome> = runs
            .iter()
            .filter(|r| r.policy == policy)
            .flat_map(Run::outcomes)
            .collect();
        md.push_str(&format!(
            "failures — {}: {}\n",
            policy.name(),
            FailureBreakdown::of(&outcomes).line()
        ));
    }
    md.push('\n');
    for r in runs {
        let outcomes = r.outcomes();
        let path_m: f64 = outcomes.iter().map(|o| o.path_m).sum();
        md.push_str(&format!(
            "{} seed {}: {:.0} s wall time, {} subtasks, {:.0} m driven\n",
            r.policy.name(),
            r.seed,
            r.elapsed_s,
            outcomes.len(),
            path_m
        ));
    }
    let json = serde_json::json!({
        "seeds": seeds,
        "episodes": args.episodes,
        "subtask_time_s": args.subtask_time_s,
        "per_seed": per_seed,
        "policies": spreads,
        "paired": paired,
    });
    Report { markdown: md, json }
}
