//! `cgfm soak`: run the demo graph for a long time, episodes back to back, and sample the
//! resident memory (VmRSS) and CPU of every stage process and the launcher from /proc.
//! Writes `soak.json`, `soak.csv` and `soak.png` (RSS over time, one colour per process)
//! into the run folder and prints start/end/max RSS per stage and the least-squares slope
//! over the second half of the run, the number that says whether memory is bounded.
//! See docs/drills.md.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::Context;
use serde::Serialize;

use cgfm_picture::plot::LinePlot;

use crate::drill::GraphRun;
use crate::episode_args::EpisodeShape;

/// Clock ticks per second of /proc/<pid>/stat times: USER_HZ, 100 in Linux's user ABI.
const USER_HZ: f64 = 100.0;

#[derive(clap::Args)]
#[command(mut_arg("min_subtasks", |a| a.default_value("3")))]
#[command(mut_arg("max_subtasks", |a| a.default_value("5")))]
#[command(mut_arg("max_steps", |a| a.default_value("300")))]
pub struct Args {
    /// The graph to launch.
    #[arg(long, default_value = "config/sim.toml")]
    config: PathBuf,
    #[arg(long, default_value_t = 1800.0)]
    duration_s: f64,
    #[arg(long, default_value_t = 5.0)]
    sample_every_s: f64,
    /// Seed of the first episode; each relaunch takes the next seed.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    #[command(flatten)]
    episode: EpisodeShape,
    /// Run folder [default: runs/soak].
    #[arg(long)]
    out: Option<PathBuf>,
    /// Target: every process's least-squares RSS slope over the run's second half at most
    /// this (KiB per minute).
    #[arg(long, default_value_t = 10.0)]
    max_slope_kib_per_min: f64,
    /// Target: every process's largest RSS after the first episode ended at most this
    /// fraction above its RSS when that episode ended.
    #[arg(long, default_value_t = 0.10)]
    max_growth: f64,
}

/// The two numbers that say memory is bounded (docs/drills.md, "Soak").
#[derive(Clone, Copy, Debug, Serialize)]
pub struct SoakTargets {
    pub max_slope_kib_per_min: f64,
    pub max_growth: f64,
}

#[derive(Clone, Debug, Serialize)]
pub struct Sample {
    /// Seconds since the soak began.
    pub t_s: f64,
    /// Stage name, or `launcher`.
    pub process: String,
    pub pid: u32,
    pub rss_kib: u64,
    /// VmRSS's parts ([`ProcReading`]): private, file-backed and shared-memory pages.
    pub anon_kib: Option<u64>,
    pub file_kib: Option<u64>,
    pub shmem_kib: Option<u64>,
    /// The stage's own heap gauges from its newest heartbeat (docs/drills.md, "Soak"):
    /// bytes in live allocations, and the heap's reservation (0: none; the launcher
    /// reports neither).
    pub heap_in_use_kib: Option<u64>,
    pub heap_reserved_kib: Option<u64>,
    /// CPU time over wall time since the previous sample of the same pid (100 = one core).
    pub cpu_percent: Option<f64>,
}

#[derive(Debug, Serialize)]
pub struct ProcessSummary {
    pub process: String,
    pub samples: usize,
    pub start_rss_kib: u64,
    pub end_rss_kib: u64,
    pub max_rss_kib: u64,
    /// Least-squares slope of RSS over the second half of the run.
    pub slope_kib_per_min: Option<f64>,
    pub mean_cpu_percent: Option<f64>,
    /// Distinct pids seen (a restart or relaunch starts a new process).
    pub pids: usize,
    /// RSS of the first sample taken once the first episode had ended.
    pub rss_after_first_episode_kib: Option<u64>,
    /// Largest RSS from then on.
    pub max_rss_after_first_episode_kib: Option<u64>,
    /// `max_rss_after_first_episode_kib / rss_after_first_episode_kib − 1`.
    pub growth_after_first_episode: Option<f64>,
    /// The stage's heap reservation (`heap_reserve_mib`), if it has one.
    pub heap_reserved_kib: Option<u64>,
    /// Bytes in live allocations: largest, and least-squares slope over the second half.
    /// Not part of the verdict (it swings with the house); with a reserved heap it is
    /// the number a leak moves before resident memory does.
    pub heap_in_use_max_kib: Option<u64>,
    pub heap_in_use_slope_kib_per_min: Option<f64>,
    /// Whether this process met both targets; `reasons` says why not.
    pub pass: bool,
    pub reasons: Vec<String>,
}

#[derive(Debug, Serialize)]
pub struct SoakReport {
    pub config: String,
    pub duration_s: f64,
    pub sample_every_s: f64,
    /// `endless` (CGFM_DEMO_EPISODES=0 kept the simulator running episodes) or
    /// `relaunch` (the graph ended its episode and was launched again with the next seed).
    pub episodes_mode: String,
    /// Episode results written (result.json appearing or being rewritten).
    pub episodes_completed: u32,
    pub relaunches: u32,
    /// Seconds into the soak when the first episode ended (`None`: none ended).
    pub first_episode_end_s: Option<f64>,
    pub targets: SoakTargets,
    /// Every process met both targets and at least one episode ended.
    pub pass: bool,
    /// The whole graph's memory: the largest sum of every stage's RSS (the launcher not
    /// counted) over one round of samples.
    pub graph_max_rss_kib: Option<u64>,
    /// `graph_max_rss_kib` within [`GRAPH_RSS_TARGET_MB`] (not part of `pass`: it depends
    /// on which models a graph loads, not on whether memory is bounded).
    pub graph_rss_target_met: Option<bool>,
    pub summary: Vec<ProcessSummary>,
    pub samples: Vec<Sample>,
}

/// The demo graph's memory target: every stage together at most this many MB (10^6 bytes).
pub const GRAPH_RSS_TARGET_MB: f64 = 350.0;

/// The largest sum of the stages' RSS over one round of samples (samples of a round share
/// their `t_s`); the launcher is not a stage.
pub fn graph_max_rss_kib(samples: &[Sample]) -> Option<u64> {
    let mut rounds: BTreeMap<u64, u64> = BTreeMap::new();
    for sample in samples.iter().filter(|s| s.process != "launcher") {
        *rounds.entry(sample.t_s.to_bits()).or_default() += sample.rss_kib;
    }
    rounds.into_values().max()
}

/// One reading of a live process from /proc: resident memory and CPU time.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct ProcReading {
    /// VmRSS: every resident page.
    pub rss_kib: u64,
    /// The three parts of VmRSS (`None` on a kernel older than 4.5): private memory
    /// (RssAnon: the heap and stacks), file-backed pages (RssFile: the binary's code and
    /// libraries) and shared memory (RssShmem: the bus's segments mapped and touched).
    pub anon_kib: Option<u64>,
    pub file_kib: Option<u64>,
    pub shmem_kib: Option<u64>,
    /// utime + stime in clock ticks.
    pub ticks: u64,
}

/// Reads [`ProcReading`] of a live process.
pub(crate) fn read_proc(pid: u32) -> Option<ProcReading> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let field = |name: &str| {
        status
            .lines()
            .find_map(|l| l.strip_prefix(name)?.strip_prefix(':'))
            .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
    };
    let rss_kib = field("VmRSS")?;
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // Fields after the parenthesised command name (which may hold spaces): state is
    // field 3, utime 14 and stime 15.
    let fields: Vec<&str> = stat.rsplit_once(')')?.1.split_whitespace().collect();
    let utime: u64 = fields.get(11)?.parse().ok()?;
    let stime: u64 = fields.get(12)?.parse().ok()?;
    Some(ProcReading {
        rss_kib,
        anon_kib: field("RssAnon"),
        file_kib: field("RssFile"),
        shmem_kib: field("RssShmem"),
        ticks: utime + stime,
    })
}

/// Least-squares slope of `points` (x, y); `None` under two distinct x.
pub fn slope(points: &[(f64, f64)]) -> Option<f64> {
    let n = points.len() as f64;
    if points.len() < 2 {
        return None;
    }
    let mean_x = points.iter().map(|p| p.0).sum::<f64>() / n;
    let mean_y = points.iter().map(|p| p.1).sum::<f64>() / n;
    let sxx: f64 = points.iter().map(|p| (p.0 - mean_x).powi(2)).sum();
    let sxy: f64 = points.iter().map(|p| (p.0 - mean_x) * (p.1 - mean_y)).sum();
    (sxx > 0.0).then(|| sxy / sxx)
}

/// Per-process summary of `samples` and its verdict against `targets`; the growth is
/// measured from the first sample at or after `first_episode_end_s` (the start-up and
/// the first episode fill caches that are bounded, so growth before that is not a leak).
pub fn summarize(
    samples: &[Sample],
    duration_s: f64,
    first_episode_end_s: Option<f64>,
    targets: SoakTargets,
) -> Vec<ProcessSummary> {
    let mut names: Vec<&str> = Vec::new();
    for s in samples {
        if !names.contains(&s.process.as_str()) {
            names.push(&s.process);
        }
    }
    names
        .into_iter()
        .filter_map(|name| {
            let mine: Vec<&Sample> = samples.iter().filter(|s| s.process == name).collect();
            let first = mine.first()?;
            let last = mine.last()?;
            let second_half: Vec<&Sample> = mine
                .iter()
                .copied()
                .filter(|s| s.t_s >= duration_s / 2.0)
                .collect();
            let rss_second_half: Vec<(f64, f64)> = second_half
                .iter()
                .map(|s| (s.t_s / 60.0, s.rss_kib as f64))
                .collect();
            let cpu: Vec<f64> = mine.iter().filter_map(|s| s.cpu_percent).collect();
            let mut pids: Vec<u32> = mine.iter().map(|s| s.pid).collect();
            pids.sort_unstable();
            pids.dedup();
            let slope_kib_per_min = slope(&rss_second_half);
            let in_use_second_half: Vec<(f64, f64)> = second_half
                .iter()
                .filter_map(|s| Some((s.t_s / 60.0, s.heap_in_use_kib? as f64)))
                .collect();
            let after: Vec<u64> = first_episode_end_s.map_or_else(Vec::new, |t0| {
                mine.iter()
                    .filter(|s| s.t_s >= t0)
                    .map(|s| s.rss_kib)
                    .collect()
            });
            let rss_after = after.first().copied();
            let max_after = after.iter().copied().max();
            let growth = rss_after
                .zip(max_after)
                .filter(|(r, _)| *r > 0)
                .map(|(r, m)| m as f64 / r as f64 - 1.0);
            let mut reasons = Vec::new();
            match slope_kib_per_min {
                Some(v) if v > targets.max_slope_kib_per_min => reasons.push(format!(
                    "RSS slope over the second half {v:.1} KiB/min > {:.1}",
                    targets.max_slope_kib_per_min
                )),
                Some(_) => {}
                None => reasons.push("too few samples in the second half for a slope".into()),
            }
            match growth {
                Some(g) if g > targets.max_growth => reasons.push(format!(
                    "max RSS after the first episode {:.1} % above its RSS then (> {:.1} %)",
                    g * 100.0,
                    targets.max_growth * 100.0
                )),
                Some(_) => {}
                None => reasons.push("no sample after the first episode ended".into()),
            }
            Some(ProcessSummary {
                process: name.to_owned(),
                samples: mine.len(),
                start_rss_kib: first.rss_kib,
                end_rss_kib: last.rss_kib,
                max_rss_kib: mine.iter().map(|s| s.rss_kib).max().unwrap_or(0),
                slope_kib_per_min,
                mean_cpu_percent: (!cpu.is_empty())
                    .then(|| cpu.iter().sum::<f64>() / cpu.len() as f64),
                pids: pids.len(),
                rss_after_first_episode_kib: rss_after,
                max_rss_after_first_episode_kib: max_after,
                growth_after_first_episode: growth,
                heap_reserved_kib: mine
                    .iter()
                    .filter_map(|s| s.heap_reserved_kib)
                    .max()
                    .filter(|&kib| kib > 0),
                heap_in_use_max_kib: mine.iter().filter_map(|s| s.heap_in_use_kib).max(),
                heap_in_use_slope_kib_per_min: slope(&in_use_second_half),
                pass: reasons.is_empty(),
                reasons,
            })
        })
        .collect()
}

pub fn run(args: Args) -> anyhow::Result<()> {
    args.episode.validate()?;
    let duration = Duration::try_from_secs_f64(args.duration_s).context("--duration-s")?;
    let every = Duration::try_from_secs_f64(args.sample_every_s)
        .ok()
        .filter(|d| !d.is_zero())
        .context("--sample-every-s: expected a positive number of seconds")?;
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from("runs/soak"));
    std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    let domain = format!("soak-{}", std::process::id());
    let mut seed = args.seed;
    let launch = |seed: u64| {
        GraphRun::start(
            &args.config,
            &domain,
            &out.join("graph"),
            &args.episode.with_seed(seed),
            // Endless episodes where the simulator stage supports it.
            &[("CGFM_DEMO_EPISODES", "0".to_owned())],
        )
    };
    eprintln!(
        "soak: {} for {:.0} s, a sample every {:.1} s, run folder {}",
        args.config.display(),
        args.duration_s,
        args.sample_every_s,
        out.display()
    );
    let mut graph = launch(seed)?;
    graph.wait_all_running(Duration::from_secs(60))?;
    let started = Instant::now();
    let mut samples: Vec<Sample> = Vec::new();
    let mut last_cpu: std::collections::HashMap<u32, (u64, Instant)> = Default::default();
    let mut episodes_completed = 0u32;
    // Episodes counted in earlier graphs (relaunch mode), and result files of this one.
    let mut episodes_before_graph = 0u32;
    let mut episodes_of_ended_graphs = 0u32;
    let mut relaunches = 0u32;
    let mut result_stamp: Option<std::time::SystemTime> = None;
    let mut first_episode_end_s: Option<f64> = None;
    // The simulator's messages_out and when it last grew: a finished episode stops it.
    let mut sim_progress: (u64, Instant) = (0, Instant::now());
    let mut next_sample = Instant::now();
    while started.elapsed() < duration {
        let now = Instant::now();
        if now < next_sample {
            std::thread::sleep((next_sample - now).min(Duration::from_millis(200)));
            continue;
        }
        next_sample += every;
        let t_s = started.elapsed().as_secs_f64();
        let status = graph.status();
        // Each process with its heap gauges (in use, reserved) in KiB.
        let mut processes: Vec<(String, u32, Option<u64>, Option<u64>)> =
            vec![("launcher".to_owned(), graph.pid(), None, None)];
        if let Some(status) = &status {
            for s in status {
                if let Some(pid) = s.pid {
                    let gauge = |name| s.metrics.gauge(name).map(|v| v as u64);
                    processes.push((
                        s.name.clone(),
                        pid,
                        gauge("heap_in_use_kib"),
                        gauge("heap_reserved_kib"),
                    ));
                }
            }
        }
        for (process, pid, heap_in_use_kib, heap_reserved_kib) in processes {
            let Some(reading) = read_proc(pid) else {
                continue;
            };
            let ticks = reading.ticks;
            let now = Instant::now();
            let cpu_percent = last_cpu.get(&pid).map(|(t0, w0)| {
                let wall = now.duration_since(*w0).as_secs_f64().max(1e-3);
                (ticks.saturating_sub(*t0) as f64 / USER_HZ) / wall * 100.0
            });
            last_cpu.insert(pid, (ticks, now));
            samples.push(Sample {
                t_s,
                process,
                pid,
                rss_kib: reading.rss_kib,
                anon_kib: reading.anon_kib,
                file_kib: reading.file_kib,
                shmem_kib: reading.shmem_kib,
                heap_in_use_kib,
                heap_reserved_kib,
                cpu_percent,
            });
        }
        // Episode bookkeeping: the simulator appends one line per finished episode to
        // episodes.jsonl (endless mode); a single-episode graph writes result.json.
        let stamp = std::fs::metadata(graph.run_dir.join("result.json"))
            .and_then(|m| m.modified())
            .ok();
        if stamp.is_some() && stamp != result_stamp {
            result_stamp = stamp;
            episodes_of_ended_graphs += 1;
        }
        let lines = std::fs::read_to_string(graph.run_dir.join("episodes.jsonl"))
            .map_or(0, |text| {
                text.lines().filter(|l| !l.trim().is_empty()).count() as u32
            });
        episodes_completed = episodes_before_graph + lines.max(episodes_of_ended_graphs);
        if episodes_completed > 0 && first_episode_end_s.is_none() {
            first_episode_end_s = Some(t_s);
        }
        let sim_out = status
            .as_ref()
            .and_then(|s| crate::drill::stage(s, "sim"))
            .map(|s| s.metrics.counters.messages_out);
        if let Some(out) = sim_out
            && out != sim_progress.0
        {
            sim_progress = (out, Instant::now());
        }
        // A launcher that failed (a stage gave up) ends the soak; one that ended cleanly
        // (its graph ran out of episodes) is launched again.
        let launcher_ended = match graph.ended()? {
            Some(exit) if !exit.success() => return Err(graph.ended_error(exit)),
            Some(_) => true,
            None => false,
        };
        let episode_over =
            result_stamp.is_some() && sim_progress.1.elapsed() > every.max(Duration::from_secs(5));
        if launcher_ended || episode_over {
            // No endless mode here: start the next episode in a new graph.
            graph.stop(Duration::from_secs(10))?;
            drop(graph);
            seed += 1;
            relaunches += 1;
            eprintln!("soak: episode over at {t_s:.0} s; relaunching with seed {seed}");
            graph = launch(seed)?;
            graph.wait_all_running(Duration::from_secs(60))?;
            result_stamp = None;
            episodes_before_graph = episodes_completed;
            episodes_of_ended_graphs = 0;
            sim_progress = (0, Instant::now());
        }
    }
    graph.stop(Duration::from_secs(10))?;
    drop(graph);

    let elapsed_s = started.elapsed().as_secs_f64();
    let targets = SoakTargets {
        max_slope_kib_per_min: args.max_slope_kib_per_min,
        max_growth: args.max_growth,
    };
    let summary = summarize(&samples, elapsed_s, first_episode_end_s, targets);
    let pass = first_episode_end_s.is_some() && summary.iter().all(|s| s.pass);
    let graph_max_rss_kib = graph_max_rss_kib(&samples);
    let report = SoakReport {
        config: args.config.display().to_string(),
        duration_s: elapsed_s,
        sample_every_s: args.sample_every_s,
        episodes_mode: if relaunches == 0 {
            "endless"
        } else {
            "relaunch"
        }
        .to_owned(),
        episodes_completed,
        relaunches,
        first_episode_end_s,
        targets,
        pass,
        graph_max_rss_kib,
        graph_rss_target_met: graph_max_rss_kib
            .map(|kib| kib as f64 * 1024.0 / 1e6 <= GRAPH_RSS_TARGET_MB),
        summary,
        samples,
    };
    write_outputs(&out, &report)?;
    print_summary(&report);
    if !report.pass {
        anyhow::bail!(
            "soak: memory targets MISSED (slope ≤ {:.1} KiB/min, growth ≤ {:.1} % after the first episode{}); see {}",
            targets.max_slope_kib_per_min,
            targets.max_growth * 100.0,
            if first_episode_end_s.is_none() {
                "; no episode ended"
            } else {
                ""
            },
            out.join("soak.json").display()
        );
    }
    Ok(())
}

fn write_outputs(out: &Path, report: &SoakReport) -> anyhow::Result<()> {
    crate::scene::write_text(
        &out.join("soak.json"),
        &serde_json::to_string_pretty(report)?,
    )?;
    let mut csv = String::from(
        "t_s,process,pid,rss_kib,anon_kib,file_kib,shmem_kib,heap_in_use_kib,cpu_percent\n",
    );
    let kib = |v: Option<u64>| v.map_or(String::new(), |v| v.to_string());
    for s in &report.samples {
        csv.push_str(&format!(
            "{:.3},{},{},{},{},{},{},{},{}\n",
            s.t_s,
            s.process,
            s.pid,
            s.rss_kib,
            kib(s.anon_kib),
            kib(s.file_kib),
            kib(s.shmem_kib),
            kib(s.heap_in_use_kib),
            s.cpu_percent.map_or(String::new(), |c| format!("{c:.2}"))
        ));
    }
    crate::scene::write_text(&out.join("soak.csv"), &csv)?;
    let names: Vec<&str> = report.summary.iter().map(|s| s.process.as_str()).collect();
    let series: Vec<Vec<(f64, f64)>> = names
        .iter()
        .map(|name| {
            report
                .samples
                .iter()
                .filter(|s| s.process == *name)
                .map(|s| (s.t_s / 60.0, s.rss_kib as f64 / 1024.0))
                .collect()
        })
        .collect();
    let plot = LinePlot {
        title: "resident memory per process",
        x_label: "minutes",
        y_label: "RSS, MiB",
        series: names
            .iter()
            .copied()
            .zip(series.iter().map(Vec::as_slice))
            .collect(),
    };
    plot.write_png(&out.join("soak.png"))?;
    Ok(())
}

fn print_summary(report: &SoakReport) {
    println!(
        "soak of {} for {:.0} s: {} episodes completed, mode {} ({} relaunches)",
        report.config,
        report.duration_s,
        report.episodes_completed,
        report.episodes_mode,
        report.relaunches
    );
    println!(
        "| process | samples | pids | start RSS MiB | end RSS MiB | max RSS MiB | RSS after 1st episode MiB | growth after it % | slope 2nd half KiB/min | heap reserved MiB | heap in use max MiB / slope KiB/min | mean CPU % | verdict |"
    );
    println!("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|");
    let mib = |kib: u64| kib as f64 / 1024.0;
    for s in &report.summary {
        println!(
            "| {} | {} | {} | {:.1} | {:.1} | {:.1} | {} | {} | {} | {} | {} | {} | {} |",
            s.process,
            s.samples,
            s.pids,
            mib(s.start_rss_kib),
            mib(s.end_rss_kib),
            mib(s.max_rss_kib),
            s.rss_after_first_episode_kib
                .map_or("-".into(), |v| format!("{:.1}", mib(v))),
            s.growth_after_first_episode
                .map_or("-".into(), |g| format!("{:.1}", g * 100.0)),
            s.slope_kib_per_min
                .map_or("-".into(), |v| format!("{v:.1}")),
            s.heap_reserved_kib
                .map_or("-".into(), |v| format!("{:.0}", mib(v))),
            s.heap_in_use_max_kib.map_or("-".into(), |v| format!(
                "{:.1} / {}",
                mib(v),
                s.heap_in_use_slope_kib_per_min
                    .map_or("-".into(), |v| format!("{v:.1}"))
            )),
            s.mean_cpu_percent.map_or("-".into(), |v| format!("{v:.1}")),
            if s.pass {
                "met".to_owned()
            } else {
                format!("MISSED: {}", s.reasons.join("; "))
            }
        );
    }
    if let (Some(kib), Some(met)) = (report.graph_max_rss_kib, report.graph_rss_target_met) {
        println!(
            "graph RSS (every stage together, largest round): {:.1} MiB = {:.1} MB; target ≤ {GRAPH_RSS_TARGET_MB:.0} MB: {}",
            mib(kib),
            kib as f64 * 1024.0 / 1e6,
            if met { "met" } else { "MISSED" }
        );
    }
    println!(
        "soak: {}",
        if report.pass {
            "memory targets met"
        } else {
            "memory targets MISSED"
        }
    );
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A sample of VmRSS alone (no parts, no CPU).
    fn sample(t_s: f64, process: &str, pid: u32, rss_kib: u64) -> Sample {
        Sample {
            t_s,
            process: process.to_owned(),
            pid,
            rss_kib,
            anon_kib: None,
            file_kib: None,
            shmem_kib: None,
            heap_in_use_kib: None,
            heap_reserved_kib: None,
            cpu_percent: None,
        }
    }

    #[test]
    fn the_graphs_memory_is_the_largest_round_without_the_launcher() {
        let sample = |t_s: f64, process: &str, rss_kib: u64| sample(t_s, process, 1, rss_kib);
        let samples = [
            sample(0.0, "launcher", 9000),
            sample(0.0, "mapping", 100),
            sample(0.0, "field", 50),
            sample(5.0, "launcher", 9000),
            sample(5.0, "mapping", 120),
            sample(5.0, "field", 20),
            sample(10.0, "mapping", 130),
        ];
        // Rounds: 150, 140, 130 — not the per-process maxima summed (180).
        assert_eq!(graph_max_rss_kib(&samples), Some(150));
        assert_eq!(graph_max_rss_kib(&samples[..1]), None);
    }

    #[test]
    fn slope_of_a_line_and_of_flat_memory() {
        let line: Vec<(f64, f64)> = (0..10).map(|i| (i as f64, 3.0 * i as f64 + 7.0)).collect();
        assert!((slope(&line).expect("slope") - 3.0).abs() < 1e-9);
        let flat: Vec<(f64, f64)> = (0..10).map(|i| (i as f64, 100.0)).collect();
        assert_eq!(slope(&flat), Some(0.0));
        assert_eq!(slope(&[(1.0, 2.0)]), None);
        assert_eq!(slope(&[(1.0, 2.0), (1.0, 3.0)]), None);
    }

    #[test]
    fn summary_takes_the_slope_over_the_second_half_only() {
        let mut samples = Vec::new();
        for i in 0..=20 {
            let t_s = i as f64 * 6.0; // 0..120 s
            // Grows in the first minute (start-up), flat after.
            let rss_kib = if t_s < 60.0 { 1000 + i * 100 } else { 2000 };
            samples.push(Sample {
                cpu_percent: Some(50.0),
                ..sample(t_s, "agent", 7, rss_kib)
            });
        }
        let summary = summarize(&samples, 120.0, Some(60.0), TARGETS);
        assert_eq!(summary.len(), 1);
        let s = &summary[0];
        assert_eq!(
            (s.start_rss_kib, s.end_rss_kib, s.max_rss_kib),
            (1000, 2000, 2000)
        );
        assert_eq!(s.slope_kib_per_min, Some(0.0));
        assert_eq!(s.mean_cpu_percent, Some(50.0));
        assert_eq!(s.pids, 1);
        assert_eq!(s.rss_after_first_episode_kib, Some(2000));
        assert_eq!(s.growth_after_first_episode, Some(0.0));
        assert!(s.pass, "{:?}", s.reasons);
    }

    const TARGETS: SoakTargets = SoakTargets {
        max_slope_kib_per_min: 10.0,
        max_growth: 0.10,
    };

    fn series(rss: impl Fn(f64) -> u64) -> Vec<Sample> {
        (0..=60)
            .map(|i| {
                let t_s = i as f64 * 60.0; // an hour, a sample a minute
                sample(t_s, "mapping", 9, rss(t_s))
            })
            .collect()
    }

    #[test]
    fn a_slow_leak_misses_the_slope_target() {
        // 20 KiB a minute on 100 MiB: 1.2 % growth in the hour, but twice the slope bound.
        let samples = series(|t_s| 102_400 + (t_s / 60.0 * 20.0) as u64);
        let s = &summarize(&samples, 3600.0, Some(120.0), TARGETS)[0];
        assert!(!s.pass);
        assert_eq!(s.reasons.len(), 1, "{:?}", s.reasons);
        assert!(s.reasons[0].contains("slope"), "{:?}", s.reasons);
    }

    #[test]
    fn a_step_after_the_first_episode_misses_the_growth_target() {
        // Flat, but one step of 20 % at half an hour that then stays: the slope over the
        // second half is 0, the growth is not.
        let samples = series(|t_s| if t_s < 1700.0 { 100_000 } else { 120_000 });
        let s = &summarize(&samples, 3600.0, Some(120.0), TARGETS)[0];
        assert_eq!(s.slope_kib_per_min, Some(0.0));
        assert!(!s.pass);
        assert!(s.reasons[0].contains("20.0 %"), "{:?}", s.reasons);
        // Start-up growth before the first episode ended does not count.
        let samples = series(|t_s| if t_s < 100.0 { 50_000 } else { 100_000 });
        assert!(summarize(&samples, 3600.0, Some(120.0), TARGETS)[0].pass);
    }

    #[test]
    fn no_episode_is_no_verdict_of_bounded_memory() {
        let samples = series(|_| 100_000);
        let s = &summarize(&samples, 3600.0, None, TARGETS)[0];
        assert!(!s.pass);
        assert!(s.reasons[0].contains("first episode"), "{:?}", s.reasons);
    }

    #[test]
    fn own_process_is_readable_from_proc() {
        let r = read_proc(std::process::id()).expect("/proc/self");
        assert!(r.rss_kib > 100, "{} KiB", r.rss_kib);
        // The parts add up to the whole (one read of /proc/self/status).
        let parts = r.anon_kib.zip(r.file_kib).zip(r.shmem_kib);
        let ((anon, file), shmem) = parts.expect("RssAnon, RssFile, RssShmem");
        assert_eq!(anon + file + shmem, r.rss_kib);
        assert!(anon > 0 && file > 0, "{r:?}");
    }
}
