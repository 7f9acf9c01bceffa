//! `cgfm replay`: publishes a recording's robot inputs (goal, detections, odometry,
//! frames) into a domain, timed (`--speed`) or lock-step, so that mapping, field,
//! reasoning and planner run again on recorded input. With `--lockstep --out DIR` it
//! launches those stages itself (config/replay.toml) and writes `DIR/report.json` from
//! the recorded subtask results when every action of the replayed graph equals the
//! recorded one — a recorded lock-step demo's report, bit for bit.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::Context;
use cgfm_agent::Modality;
use cgfm_eval::report::{StopMiss, SubtaskOutcome};
use cgfm_record::raw::{REPLAYABLE, parse_channel_list};
use cgfm_record::{RecordingEnd, ReplayConfig, ReplayMode, ReplayOutcome, ReplayStage};
use cgfm_sim_stage::EpisodeResult;
use cgfm_stage::StageOptions;

use crate::demo::{launch_graph, write_report};
use crate::scene::write_text;

#[derive(clap::Args)]
pub struct Args {
    /// The MCAP file (`cgfm record`, `cgfm demo --record`).
    file: PathBuf,
    /// The domain to publish into [default: $CGFM_DOMAIN, else cgfm; with --out a fresh
    /// one for the graph it launches].
    #[arg(long)]
    domain: Option<String>,
    /// Replay at this multiple of the recorded pace.
    #[arg(long, conflicts_with = "lockstep", default_value_t = 1.0)]
    speed: f64,
    /// The next frame only after the action for the current one (for a recording of a
    /// lock-step run).
    #[arg(long)]
    lockstep: bool,
    /// Channels to publish, comma-separated [default: task/goal, perception/detections,
    /// sensor/odometry, sensor/rgbd].
    #[arg(long)]
    channels: Option<String>,
    /// Launch the graph (--config) and write DIR/report.json, DIR/replay.json.
    #[arg(long, requires = "lockstep")]
    out: Option<PathBuf>,
    /// The graph --out launches: the robot's stages without the simulator.
    #[arg(long, default_value = "config/replay.toml")]
    config: PathBuf,
    /// Do not replay: draw what a viewer shows at the end of the recording (map, field,
    /// scene graph, destination, the robot's path; from its viewer channels) into this PNG.
    #[arg(long, conflicts_with_all = ["lockstep", "out", "domain", "channels"])]
    picture: Option<PathBuf>,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    if let Some(picture) = &args.picture {
        let glance = cgfm_record::read_glance(&args.file)?;
        println!("{}", crate::glance_picture::draw(&glance, picture)?);
        return Ok(());
    }
    anyhow::ensure!(
        args.speed.is_finite() && args.speed > 0.0,
        "--speed {}: expected a positive number",
        args.speed
    );
    let mode = if args.lockstep {
        ReplayMode::Lockstep
    } else {
        ReplayMode::Timed { speed: args.speed }
    };
    let mut config = ReplayConfig::new(args.file.clone(), mode);
    if let Some(list) = &args.channels {
        config.channels = parse_channel_list(list).context("--channels")?;
        if let Some(other) = config.channels.iter().find(|c| !REPLAYABLE.contains(c)) {
            anyhow::bail!(
                "--channels: {} is not replayed (replayable: {})",
                other.name,
                REPLAYABLE
                    .iter()
                    .map(|c| c.name)
                    .collect::<Vec<_>>()
                    .join(", ")
            );
        }
    }
    let mut stage =
        ReplayStage::new(config).with_context(|| format!("reading {}", args.file.display()))?;
    if let RecordingEnd::Truncated { .. } = stage.end() {
        eprintln!(
            "replay: {} is {}; replaying what is whole",
            args.file.display(),
            stage.end()
        );
    }
    let mut options = StageOptions::from_env("replay", 50.0)?;
    let out = match &args.out {
        Some(out) => {
            std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
            Some(std::path::absolute(out).context("run folder")?)
        }
        None => None,
    };
    options.domain = match (&args.domain, &out) {
        (Some(domain), _) => domain.clone(),
        (None, Some(_)) => format!("replay-{}", std::process::id()),
        (None, None) => options.domain,
    };
    cgfm_bus::validate_name(&options.domain).context("--domain")?;
    eprintln!(
        "replay: {} {} from {} into domain {}",
        stage.planned(),
        if args.lockstep { "frames" } else { "messages" },
        args.file.display(),
        options.domain
    );
    let started = Instant::now();
    let launcher = match (&out, &args.domain) {
        (Some(out), None) => {
            anyhow::ensure!(
                args.config.is_file(),
                "--config {}: no such graph file (run from the repository, or name it)",
                args.config.display()
            );
            // A fresh graph: no stage may restore an earlier run's checkpoint.
            cgfm_launch::harness::clear_stage_state(out);
            let env: [(&str, std::ffi::OsString); 2] = [
                ("CGFM_RUN_DIR", out.clone().into()),
                ("CGFM_MODE", "lockstep".into()),
            ];
            Some(launch_graph(
                &args.config,
                &options.domain,
                &env,
                &out.join("launcher.log"),
            )?)
        }
        _ => None,
    };
    let ran = cgfm_stage::run(&mut stage, &options);
    drop(launcher);
    let elapsed_s = started.elapsed().as_secs_f64();
    let outcome = stage.outcome().clone();
    eprintln!(
        "replay: published {} {} in {elapsed_s:.1} s ({:.1}/s); {} actions compared, {} differ",
        outcome.published,
        if args.lockstep { "frames" } else { "messages" },
        outcome.published as f64 / elapsed_s.max(1e-9),
        outcome.actions_compared,
        outcome.mismatches.len()
    );
    if let Some(out) = &out {
        write_replay_json(out, &args, &outcome, stage.end(), elapsed_s)?;
    }
    ran.context("replaying")?;
    if let RecordingEnd::Truncated { .. } = stage.end() {
        anyhow::bail!(
            "{} is {}; replayed the {} whole frames before the cut",
            args.file.display(),
            stage.end(),
            outcome.published
        );
    }
    if let Some((frame, recorded, replayed)) = outcome.mismatches.first() {
        anyhow::bail!(
            "the replayed graph acted differently on {} of {} frames, first on frame {frame} \
             (recorded {recorded:?}, replayed {replayed:?}); no report",
            outcome.mismatches.len(),
            outcome.actions_compared
        );
    }
    if let Some(out) = &out {
        write_replayed_report(out, &args, &outcome, elapsed_s)?;
    }
    Ok(())
}

fn modality(name: &str) -> anyhow::Result<Modality> {
    Modality::ALL
        .into_iter()
        .find(|m| m.name() == name)
        .with_context(|| format!("recorded subtask result with unknown modality `{name}`"))
}

/// The recorded subtask results as the simulator stage's `result.json`, read back like
/// `cgfm demo` reads it, then the demo's report.
fn write_replayed_report(
    out: &std::path::Path,
    args: &Args,
    outcome: &ReplayOutcome,
    elapsed_s: f64,
) -> anyhow::Result<()> {
    anyhow::ensure!(
        !outcome.results.is_empty(),
        "{} holds no task/result: nothing to report (record with task/result, e.g. \
         `cgfm demo --record`)",
        args.file.display()
    );
    let outcomes = outcome
        .results
        .iter()
        .map(|r| {
            Ok(SubtaskOutcome {
                episode_id: r.episode_id.clone(),
                subtask_index: r.subtask_index as usize,
                modality: modality(&r.modality)?,
                goal: r.goal.clone(),
                success: r.success,
                spl: r.spl,
                actions: r.actions,
                path_m: r.path_m,
                shortest_m: r.shortest_m,
                end_reason: r.end_reason.clone(),
                kind: None,
                goal_rejected: None,
                stop_cell_viewpoint_m: None,
                stop_miss: r.stop_miss.map(|m| {
                    if m.beside_goal {
                        StopMiss::BesideGoal {
                            viewpoint_m: m.viewpoint_m,
                        }
                    } else {
                        StopMiss::WrongObject {
                            viewpoint_m: m.viewpoint_m,
                        }
                    }
                }),
            })
        })
        .collect::<anyhow::Result<Vec<_>>>()?;
    let result = EpisodeResult {
        episode_id: outcome.episode_id.clone().unwrap_or_default(),
        outcomes,
        trajectories: outcome.trajectories.clone(),
        viewpoints: Vec::new(),
    };
    let result_path = out.join("result.json");
    write_text(&result_path, &serde_json::to_string_pretty(&result)?)?;
    let text = std::fs::read_to_string(&result_path)
        .with_context(|| format!("reading {}", result_path.display()))?;
    let result: EpisodeResult = serde_json::from_str(&text)
        .with_context(|| format!("reading {}", result_path.display()))?;
    let command = format!("cgfm replay {} --lockstep", args.file.display());
    write_report(out, &command, &args.config, &result, None, elapsed_s)
}

fn write_replay_json(
    out: &std::path::Path,
    args: &Args,
    outcome: &ReplayOutcome,
    end: &RecordingEnd,
    elapsed_s: f64,
) -> anyhow::Result<()> {
    let mismatches: Vec<serde_json::Value> = outcome
        .mismatches
        .iter()
        .map(|(frame, recorded, replayed)| {
            serde_json::json!({
                "frame": frame,
                "recorded": format!("{recorded:?}"),
                "replayed": format!("{replayed:?}"),
            })
        })
        .collect();
    let summary = serde_json::json!({
        "file": args.file.display().to_string(),
        "recording": end.to_string(),
        "truncated": matches!(end, RecordingEnd::Truncated { .. }),
        "frames_published": outcome.published,
        "actions_compared": outcome.actions_compared,
        "mismatches": mismatches,
        "subtask_results": outcome.results.len(),
        "elapsed_s": elapsed_s,
        "frames_per_s": outcome.published as f64 / elapsed_s.max(1e-9),
    });
    write_text(
        &out.join("replay.json"),
        &serde_json::to_string_pretty(&summary)?,
    )
}
