//! `cgfm bench pipeline`: the whole launched graph on the simulator, free-running (the
//! camera at `--camera-hz`, every stage at its own pace), for a duration: per stage the
//! end-to-end latency from the frame's stamp to that stage's output (frame → delta →
//! field → order → action), inputs skipped, output rate, CPU % and RSS; optionally under
//! a synthetic CPU load. Writes `pipeline.json` and `pipeline.png` (p50 and p99 of frame
//! → action over time) into the run folder. See docs/bench.md.

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::Context;
use cgfm_launch::control::StageStatus;
use serde::Serialize;

use crate::drill::GraphRun;
use crate::episode_args::EpisodeEnv;
use crate::soak::{ProcReading, read_proc};
use cgfm_picture::plot::LinePlot;

/// Clock ticks per second of /proc/<pid>/stat times (USER_HZ).
const USER_HZ: f64 = 100.0;

#[derive(clap::Args)]
pub struct Args {
    /// The graph to launch (its `sim` stage's rate is set to --camera-hz).
    #[arg(long, default_value = "config/sim.toml")]
    config: PathBuf,
    #[arg(long, default_value_t = 20.0)]
    duration_s: f64,
    /// Frames per second the simulated camera renders.
    #[arg(long, default_value_t = 15.0)]
    camera_hz: f64,
    /// Camera resolution (the simulator's default is 160×120).
    #[arg(long)]
    width: Option<u32>,
    #[arg(long)]
    height: Option<u32>,
    /// Busy threads started beside the graph, to show how latency degrades under load.
    #[arg(long, default_value_t = 0)]
    hog_threads: usize,
    #[arg(long, default_value_t = 0.5)]
    sample_every_s: f64,
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Run folder [default: runs/bench-pipeline].
    #[arg(long)]
    out: Option<PathBuf>,
    /// Also write the JSON report here.
    #[arg(long)]
    json: Option<PathBuf>,
    /// Run a recorder stage (`cgfm record --all`) in the graph, writing this MCAP file:
    /// its CPU, RSS and the file's size join the report, so that a run with and one
    /// without show what recording costs.
    #[arg(long)]
    record: Option<PathBuf>,
    /// With --record: leave the camera images out of the viewer channels.
    #[arg(long, requires = "record")]
    record_no_images: bool,
}

/// One stage at the end of the run.
#[derive(Debug, Serialize)]
pub struct StageRow {
    pub stage: String,
    /// What the latency measures, e.g. `frame → graph/delta`.
    pub output: String,
    pub outputs: f64,
    pub p50_ms: Option<f64>,
    pub p90_ms: Option<f64>,
    pub p99_ms: Option<f64>,
    pub max_ms: Option<f64>,
    /// The first 3 s of outputs (first field build, caches filling) apart, and the
    /// steady state after them.
    pub warmup_max_ms: Option<f64>,
    pub warmup_outputs: f64,
    /// Building the stage before its loop ran (models loaded, checkpoint read).
    pub startup_ms: Option<f64>,
    pub steady_p50_ms: Option<f64>,
    pub steady_p99_ms: Option<f64>,
    pub steady_max_ms: Option<f64>,
    /// Inputs superseded before they were used (latest-only frames, fields).
    pub skipped: f64,
    /// Of those, the ones after the first 3 s.
    pub skipped_steady: f64,
    pub input_rate_hz: f64,
    pub mean_cpu_percent: Option<f64>,
    pub max_rss_kib: u64,
    pub restarts: u32,
}

#[derive(Debug, Serialize)]
pub struct Sample {
    pub t_s: f64,
    pub stage: String,
    pub p50_ms: Option<f64>,
    pub p99_ms: Option<f64>,
    pub rss_kib: Option<u64>,
    pub cpu_percent: Option<f64>,
}

#[derive(Debug, Serialize)]
pub struct PipelineReport {
    pub config: String,
    pub duration_s: f64,
    pub camera_hz: f64,
    pub width: Option<u32>,
    pub height: Option<u32>,
    pub hog_threads: usize,
    /// From launching the graph until every stage is reported running.
    pub startup_s: f64,
    /// Frames the simulator rendered, and how many mapping integrated.
    pub frames_rendered: u64,
    pub frames_mapped: f64,
    pub stages: Vec<StageRow>,
    pub samples: Vec<Sample>,
    /// With --record: the file's size, and per minute of the run.
    pub recording_mb: Option<f64>,
    pub recording_mb_per_min: Option<f64>,
}

/// The recorder stage --record adds.
const RECORDER: &str = "recorder";

const OUTPUTS: [(&str, &str); 6] = [
    ("perception", "frame → perception/detections"),
    ("mapping", "frame → graph/delta"),
    ("field", "frame → field/frontiers"),
    ("reasoning", "frame → nav/destination"),
    ("planner", "frame → nav/action"),
    (RECORDER, "(records every channel)"),
];

/// The warm-up the steady state leaves out (as the stages' latency gauges do).
const WARMUP_S: f64 = 3.0;

/// Inputs a stage skipped (latest-only frames or batches superseded before use).
fn skipped_of(stage: &StageStatus) -> f64 {
    stage
        .metrics
        .gauge("skipped_frames")
        .or_else(|| stage.metrics.gauge("skipped_batches"))
        .unwrap_or(0.0)
}

fn channel_messages(stage: &StageStatus, channel: &str) -> u64 {
    stage
        .metrics
        .channels
        .iter()
        .filter(|c| c.channel == channel)
        .map(|c| c.messages)
        .sum()
}

/// The graph file with the `sim` stage's rate set to the camera rate, and a recorder
/// stage writing `record` (`(file, images)`) when given.
fn graph_with_camera_rate(
    text: &str,
    camera_hz: f64,
    record: Option<(&std::path::Path, bool)>,
) -> anyhow::Result<String> {
    let mut value: toml::Value = toml::from_str(text).context("parsing the graph file")?;
    let stages = value
        .get_mut("stage")
        .and_then(|s| s.as_array_mut())
        .context("the graph file has no [[stage]]")?;
    if let Some((file, images)) = record {
        let mut args = vec!["record", "--all", "--out"];
        let file = file.to_str().context("--record: the path is not UTF-8")?;
        args.push(file);
        if !images {
            args.push("--no-images");
        }
        let stage = toml::toml! {
            name = "recorder"
            command = "cgfm"
            rate_hz = 20
            restart = "never"
        };
        let mut stage = toml::Value::Table(stage);
        if let Some(table) = stage.as_table_mut() {
            table.insert(
                "args".to_owned(),
                toml::Value::Array(
                    args.into_iter()
                        .map(|a| toml::Value::String(a.into()))
                        .collect(),
                ),
            );
        }
        stages.push(stage);
    }
    let sim = stages
        .iter_mut()
        .find(|s| s.get("name").and_then(|n| n.as_str()) == Some("sim"))
        .context("the graph has no stage named `sim`")?;
    let table = sim.as_table_mut().context("stage `sim` is not a table")?;
    table.insert("rate_hz".to_owned(), toml::Value::Float(camera_hz));
    toml::to_string(&value).context("writing the graph file")
}

pub fn run(args: Args) -> anyhow::Result<()> {
    anyhow::ensure!(
        args.camera_hz.is_finite() && args.camera_hz > 0.0,
        "--camera-hz {}: expected a positive rate",
        args.camera_hz
    );
    anyhow::ensure!(
        args.duration_s.is_finite() && args.duration_s > 0.0,
        "--duration-s {}: expected a positive duration",
        args.duration_s
    );
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from("runs/bench-pipeline"));
    std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    cgfm_launch::harness::clear_stage_state(&out);
    let text = std::fs::read_to_string(&args.config)
        .with_context(|| format!("reading {}", args.config.display()))?;
    let graph = out.join("graph.toml");
    let record = match &args.record {
        Some(path) => {
            let _ = std::fs::remove_file(path);
            Some(std::path::absolute(path).context("--record")?)
        }
        None => None,
    };
    let recorder = record.as_deref().map(|p| (p, !args.record_no_images));
    std::fs::write(
        &graph,
        graph_with_camera_rate(&text, args.camera_hz, recorder)?,
    )
    .with_context(|| format!("writing {}", graph.display()))?;
    // Relative commands resolve next to cgfm; the config's own directory is not needed.
    let mut env = vec![
        ("CGFM_MODE", "free".to_owned()),
        ("CGFM_DEMO_EPISODES", "0".to_owned()),
        ("CGFM_LOG", "warn".to_owned()),
    ];
    if let Some(w) = args.width {
        env.push(("CGFM_SIM_WIDTH", w.to_string()));
    }
    if let Some(h) = args.height {
        env.push(("CGFM_SIM_HEIGHT", h.to_string()));
    }
    let domain = format!("bench-pipeline-{}", std::process::id());
    let mut run = GraphRun::start(
        &graph,
        &domain,
        &out,
        &EpisodeEnv {
            seed: args.seed,
            min_subtasks: 3,
            max_subtasks: 5,
            max_steps: 300,
        },
        &env,
    )?;
    let launched = Instant::now();
    run.wait_all_running(Duration::from_secs(60))?;
    let startup_s = launched.elapsed().as_secs_f64();

    let stop = Arc::new(AtomicBool::new(false));
    let hogs: Vec<_> = (0..args.hog_threads)
        .map(|_| {
            let stop = stop.clone();
            std::thread::spawn(move || {
                let mut x = 0u64;
                while !stop.load(Ordering::Relaxed) {
                    x = x.wrapping_mul(6364136223846793005).wrapping_add(1);
                    std::hint::black_box(x);
                }
            })
        })
        .collect();

    eprintln!(
        "bench pipeline: {} free-running, camera {} Hz{}, {} s{}",
        args.config.display(),
        args.camera_hz,
        match (args.width, args.height) {
            (Some(w), Some(h)) => format!(" at {w}×{h}"),
            _ => String::new(),
        },
        args.duration_s,
        if args.hog_threads > 0 {
            format!(", {} CPU hog threads", args.hog_threads)
        } else {
            String::new()
        }
    );
    let started = Instant::now();
    let every =
        Duration::try_from_secs_f64(args.sample_every_s.max(0.05)).context("--sample-every-s")?;
    let mut samples = Vec::new();
    let mut cpu_last: std::collections::BTreeMap<u32, (u64, f64)> = Default::default();
    let mut cpu_sums: std::collections::BTreeMap<String, (f64, usize, u64)> = Default::default();
    let mut last_status = Vec::new();
    // Each stage's skipped inputs when the warm-up ended.
    let mut skipped_at_warmup: std::collections::BTreeMap<String, f64> = Default::default();
    while started.elapsed().as_secs_f64() < args.duration_s {
        std::thread::sleep(every);
        run.ensure_alive()?;
        let t_s = started.elapsed().as_secs_f64();
        let Some(stages) = run.status() else {
            continue;
        };
        for s in &stages {
            if t_s >= WARMUP_S {
                skipped_at_warmup
                    .entry(s.name.clone())
                    .or_insert_with(|| skipped_of(s));
            }
            let proc = s.pid.and_then(read_proc);
            let cpu = match (s.pid, proc) {
                (Some(pid), Some(reading)) => {
                    let ticks = reading.ticks;
                    let cpu = cpu_last.get(&pid).and_then(|(t0, s0)| {
                        let dt = t_s - s0;
                        (dt > 0.0).then(|| (ticks - t0) as f64 / USER_HZ / dt * 100.0)
                    });
                    cpu_last.insert(pid, (ticks, t_s));
                    cpu
                }
                _ => None,
            };
            let entry = cpu_sums.entry(s.name.clone()).or_default();
            if let Some(c) = cpu {
                entry.0 += c;
                entry.1 += 1;
            }
            if let Some(ProcReading { rss_kib: rss, .. }) = proc {
                entry.2 = entry.2.max(rss);
            }
            samples.push(Sample {
                t_s,
                stage: s.name.clone(),
                p50_ms: s.metrics.gauge("e2e_p50_ms"),
                p99_ms: s.metrics.gauge("e2e_p99_ms"),
                rss_kib: proc.map(|r| r.rss_kib),
                cpu_percent: cpu,
            });
        }
        last_status = stages;
    }
    stop.store(true, Ordering::Relaxed);
    for h in hogs {
        let _ = h.join();
    }
    run.stop(Duration::from_secs(5))?;
    let recording_mb = match &record {
        Some(path) => Some(
            std::fs::metadata(path)
                .with_context(|| format!("the recording {}", path.display()))?
                .len() as f64
                / 1e6,
        ),
        None => None,
    };

    let stage_of = |name: &str| last_status.iter().find(|s| s.name == name);
    let rows: Vec<StageRow> = OUTPUTS
        .iter()
        .filter_map(|(name, output)| {
            let s = stage_of(name)?;
            let (cpu_sum, cpu_n, rss) = cpu_sums.get(*name).copied().unwrap_or_default();
            Some(StageRow {
                stage: (*name).to_owned(),
                output: (*output).to_owned(),
                outputs: s.metrics.gauge("e2e_samples").unwrap_or(0.0),
                p50_ms: s.metrics.gauge("e2e_p50_ms"),
                p90_ms: s.metrics.gauge("e2e_p90_ms"),
                p99_ms: s.metrics.gauge("e2e_p99_ms"),
                max_ms: s.metrics.gauge("e2e_max_ms"),
                warmup_max_ms: s.metrics.gauge("warmup_max_ms"),
                warmup_outputs: s.metrics.gauge("warmup_samples").unwrap_or(0.0),
                startup_ms: s.metrics.gauge("startup_ms"),
                steady_p50_ms: s.metrics.gauge("steady_p50_ms"),
                steady_p99_ms: s.metrics.gauge("steady_p99_ms"),
                steady_max_ms: s.metrics.gauge("steady_max_ms"),
                skipped: skipped_of(s),
                skipped_steady: skipped_of(s)
                    - skipped_at_warmup.get(*name).copied().unwrap_or(0.0),
                input_rate_hz: s.metrics.rate_hz,
                mean_cpu_percent: (cpu_n > 0).then(|| cpu_sum / cpu_n as f64),
                max_rss_kib: rss,
                restarts: s.restarts,
            })
        })
        .collect();
    anyhow::ensure!(
        !rows.is_empty(),
        "no stage of {} reported (mapping, field, reasoning, planner expected)",
        args.config.display()
    );
    let report = PipelineReport {
        config: args.config.display().to_string(),
        duration_s: args.duration_s,
        camera_hz: args.camera_hz,
        width: args.width,
        height: args.height,
        hog_threads: args.hog_threads,
        startup_s,
        frames_rendered: stage_of("sim").map_or(0, |s| channel_messages(s, "sensor/rgbd")),
        frames_mapped: stage_of("mapping")
            .and_then(|s| s.metrics.gauge("e2e_samples"))
            .unwrap_or(0.0),
        stages: rows,
        samples,
        recording_mb,
        recording_mb_per_min: recording_mb.map(|mb| mb / (args.duration_s / 60.0)),
    };
    print_table(&report);
    print_targets(&report);
    let json = serde_json::to_string_pretty(&report)?;
    std::fs::write(out.join("pipeline.json"), &json)
        .with_context(|| format!("writing {}", out.join("pipeline.json").display()))?;
    if let Some(path) = &args.json {
        std::fs::write(path, &json).with_context(|| format!("writing {}", path.display()))?;
    }
    let series_of = |pick: fn(&Sample) -> Option<f64>| -> Vec<(f64, f64)> {
        report
            .samples
            .iter()
            .filter(|s| s.stage == "planner")
            .filter_map(|s| pick(s).map(|v| (s.t_s, v)))
            .collect()
    };
    let p50 = series_of(|s| s.p50_ms);
    let p99 = series_of(|s| s.p99_ms);
    LinePlot {
        title: "frame to action latency (planner, last 4096 actions)",
        x_label: "seconds",
        y_label: "ms",
        series: vec![("p50", &p50), ("p99", &p99)],
    }
    .write_png(&out.join("pipeline.png"))?;
    eprintln!(
        "report: {} and {}",
        out.join("pipeline.json").display(),
        out.join("pipeline.png").display()
    );
    Ok(())
}

/// The targets for the release graph at 15 Hz, 640×480, steady state.
fn print_targets(report: &PipelineReport) {
    let verdict = |ok: bool| if ok { "met" } else { "MISSED" };
    let at = match (report.width, report.height) {
        (Some(w), Some(h)) => format!("{w}×{h}"),
        _ => "the default camera".to_owned(),
    };
    let note =
        if (report.width, report.height) == (Some(640), Some(480)) && report.camera_hz == 15.0 {
            String::new()
        } else {
            format!(
                " (targets are for 640×480 at 15 Hz; this run: {at} at {} Hz)",
                report.camera_hz
            )
        };
    let row = |stage: &str| report.stages.iter().find(|r| r.stage == stage);
    if let Some(p99) = row("planner").and_then(|r| r.steady_p99_ms) {
        println!(
            "target: steady frame → nav/action p99 ≤ 100 ms: {p99:.1} ms, {}{note}",
            verdict(p99 <= 100.0)
        );
    }
    if let Some(mapping) = row("mapping") {
        println!(
            "target: mapping skips no frame in the steady state: {:.0}, {}{note}",
            mapping.skipped_steady,
            verdict(mapping.skipped_steady == 0.0)
        );
    }
}

fn print_table(report: &PipelineReport) {
    let ms = |v: Option<f64>| v.map_or("-".to_owned(), |v| format!("{v:.1}"));
    println!(
        "frames rendered {} (camera {} Hz), frames mapped {:.0}, {} s{}",
        report.frames_rendered,
        report.camera_hz,
        report.frames_mapped,
        report.duration_s,
        if report.hog_threads > 0 {
            format!(", {} hog threads", report.hog_threads)
        } else {
            String::new()
        }
    );
    println!(
        "launch → every stage running: {:.1} s; startup ms = building each stage (models, checkpoint); warm-up = each stage's first 3 s of outputs",
        report.startup_s
    );
    if let (Some(mb), Some(per_min)) = (report.recording_mb, report.recording_mb_per_min) {
        println!("recording: {mb:.1} MB, {per_min:.1} MB/min");
    }
    println!(
        "| stage | latency of | outputs | p50 ms | p90 ms | p99 ms | max ms | startup ms | warm-up max ms | steady p50 / p99 / max ms | skipped (steady) | in Hz | CPU % | RSS MiB |"
    );
    println!("|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|");
    for r in &report.stages {
        println!(
            "| {} | {} | {:.0} | {} | {} | {} | {} | {} | {} | {} / {} / {} | {:.0} ({:.0}) | {:.1} | {} | {:.1} |",
            r.stage,
            r.output,
            r.outputs,
            ms(r.p50_ms),
            ms(r.p90_ms),
            ms(r.p99_ms),
            ms(r.max_ms),
            ms(r.startup_ms),
            ms(r.warmup_max_ms),
            ms(r.steady_p50_ms),
            ms(r.steady_p99_ms),
            ms(r.steady_max_ms),
            r.skipped,
            r.skipped_steady,
            r.input_rate_hz,
            r.mean_cpu_percent
                .map_or("-".to_owned(), |c| format!("{c:.0}")),
            r.max_rss_kib as f64 / 1024.0
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn camera_rate_is_set_on_the_sim_stage_only() {
        let text = "domain = \"d\"\n[[stage]]\nname = \"sim\"\ncommand = \"cgfm-sim-stage\"\nrate_hz = 20\n[[stage]]\nname = \"planner\"\ncommand = \"cgfm-planner\"\nrate_hz = 20\n";
        let out = graph_with_camera_rate(text, 7.5, None).expect("rewritten");
        let value: toml::Value = toml::from_str(&out).expect("valid toml");
        let stages = value["stage"].as_array().expect("stages");
        assert_eq!(stages[0]["rate_hz"].as_float(), Some(7.5));
        assert_eq!(stages[1]["rate_hz"].as_integer(), Some(20));
        assert!(graph_with_camera_rate("domain = \"d\"\n", 1.0, None).is_err());
        let out =
            graph_with_camera_rate(text, 7.5, Some((std::path::Path::new("/r/x.mcap"), false)))
                .expect("rewritten");
        let value: toml::Value = toml::from_str(&out).expect("valid toml");
        let recorder = &value["stage"].as_array().expect("stages")[2];
        assert_eq!(recorder["name"].as_str(), Some("recorder"));
        let args: Vec<&str> = recorder["args"]
            .as_array()
            .expect("args")
            .iter()
            .filter_map(|a| a.as_str())
            .collect();
        assert_eq!(
            args,
            ["record", "--all", "--out", "/r/x.mcap", "--no-images"]
        );
    }
}
