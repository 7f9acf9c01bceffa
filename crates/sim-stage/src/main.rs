//! `cgfm-sim-stage`: the embedded simulator as the graph's robot: the episode
//! `cgfm eval --episodes 1 --seed S` runs (or `--episodes N` of them back to back, each
//! in its own house; 0 = endless, for soak runs), in lock-step or free-running. Writes
//! the scored episode to `--result` when the last one ends, and every episode as one
//! JSON line to `$CGFM_RUN_DIR/episodes.jsonl`.

use std::path::PathBuf;

use cgfm_sim_stage::{SimStage, SimStageConfig, demo_episode, demo_episode_at};
use cgfm_stage::StageError;
use clap::Parser;

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
enum RunMode {
    Lockstep,
    Free,
}

#[derive(Parser)]
#[command(
    about = "Simulator stage: sensor/rgbd, sensor/odometry, perception/detections, task/goal out; nav/action in"
)]
struct Args {
    /// Episode seed (`cgfm demo --seed` sets CGFM_DEMO_SEED).
    #[arg(long, env = "CGFM_DEMO_SEED", default_value_t = 1)]
    seed: u64,
    #[arg(long, env = "CGFM_DEMO_MIN_SUBTASKS", default_value_t = 5)]
    min_subtasks: usize,
    #[arg(long, env = "CGFM_DEMO_MAX_SUBTASKS", default_value_t = 8)]
    max_subtasks: usize,
    /// Step budget per subtask.
    #[arg(long, env = "CGFM_DEMO_MAX_STEPS", default_value_t = 500)]
    max_steps: u32,
    /// Episodes back to back (0: endless).
    #[arg(long, env = "CGFM_DEMO_EPISODES", default_value_t = 1)]
    episodes: usize,
    /// lockstep: the next frame after each action; free: a frame every tick (the stage's
    /// rate_hz is the camera rate).
    #[arg(long, env = "CGFM_MODE", value_enum, default_value = "lockstep")]
    mode: RunMode,
    /// Camera resolution (default: the simulator's, 160×120; at most 640×480).
    #[arg(long, env = "CGFM_SIM_WIDTH")]
    width: Option<u32>,
    #[arg(long, env = "CGFM_SIM_HEIGHT")]
    height: Option<u32>,
    /// Where to write the episode's result (JSON) when it ends (default:
    /// $CGFM_RUN_DIR/result.json when CGFM_RUN_DIR is set).
    #[arg(long)]
    result: Option<PathBuf>,
    /// Publish the simulated detector's batches on `perception/raw_detections` instead of
    /// `perception/detections`, for a stage in between (e.g. examples/python's relay).
    #[arg(long, env = "CGFM_SIM_RAW_DETECTIONS")]
    raw_detections: bool,
}

fn main() -> std::process::ExitCode {
    let args = Args::parse();
    cgfm_stage::run_main("sim", 20.0, |_| {
        let subtasks = (args.min_subtasks, args.max_subtasks);
        let demo = demo_episode(args.seed, subtasks, args.max_steps).map_err(StageError::from)?;
        let mut sim_config = demo.run.sim;
        if let Some(w) = args.width {
            sim_config.camera.width = w;
        }
        if let Some(h) = args.height {
            sim_config.camera.height = h;
        }
        let camera = sim_config.camera;
        let run_dir = std::env::var_os("CGFM_RUN_DIR").map(PathBuf::from);
        let stage = SimStage::new(
            demo.scene,
            demo.episode,
            sim_config,
            SimStageConfig {
                result_path: args
                    .result
                    .clone()
                    .or_else(|| run_dir.as_ref().map(|d| d.join("result.json"))),
                episodes_path: run_dir.as_ref().map(|d| d.join("episodes.jsonl")),
                free_running: args.mode == RunMode::Free,
                detections_channel: if args.raw_detections {
                    cgfm_wire::perception::RAW_DETECTIONS
                } else {
                    cgfm_wire::perception::DETECTIONS
                },
                ..SimStageConfig::default()
            },
        )
        .map_err(StageError::from)?;
        let (seed, episodes, max_steps) = (args.seed, args.episodes, args.max_steps);
        Ok(stage.with_next_episodes(Box::new(move |done| {
            if episodes != 0 && done >= episodes {
                return Ok(None);
            }
            let demo = demo_episode_at(seed, done, subtasks, max_steps)?;
            let mut sim_config = demo.run.sim;
            sim_config.camera = camera;
            Ok(Some((demo.scene, demo.episode, sim_config)))
        })))
    })
}
