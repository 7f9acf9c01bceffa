//! `cgfm-sim-stage`: the embedded simulator as the graph's robot: the episode
//! `cgfm eval --episodes 1 --seed S` runs (or `--episodes N` of them back to back, each
//! in its own house; 0 = endless, for soak runs), in lock-step or free-running. Writes
//! the scored episode to `--result` when the last one ends, and every episode as one
//! JSON line to `$CGFM_RUN_DIR/episodes.jsonl`. With `--robot` it is a robot instead
//! (docs/robot.md, robot-like simulator mode): the seed's house and start, no episode,
//! velocity commands in, the camera at `--camera-hz`, goals from the operator; with
//! `--robot --episode-goals` the robot runs the seed's episodes instead, its goals from
//! this stage, each subtask ended by a Stop or by `--subtask-time-s` and scored as in
//! episode mode (what `cgfm robot-eval` launches).

use std::path::PathBuf;

use cgfm_sim::body::AgentPose;
use cgfm_sim::noise::{DepthNoiseConfig, OdometryNoiseConfig};
use cgfm_sim_stage::{
    NextEpisode, RobotEpisodes, RobotSimConfig, RobotSimStage, SimStage, SimStageConfig,
    demo_episode, demo_episode_at,
};
use cgfm_stage::StageError;
use clap::Parser;

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
enum RunMode {
    Lockstep,
    Free,
}

#[derive(Parser)]
#[command(
    about = "Simulator stage: sensor/rgbd, sensor/odometry, perception/detections (or sim/truth), task/goal out; nav/action in"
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
    #[arg(long, env = "CGFM_SIM_RAW_DETECTIONS", conflicts_with = "truth")]
    raw_detections: bool,
    /// Publish each frame's instance labels on `sim/truth` instead of detections, for a
    /// perception stage that runs the simulated detector on them (`cgfm-perception
    /// --sim-truth`, as config/sim.toml does). Episode mode only.
    #[arg(long, env = "CGFM_SIM_TRUTH", conflicts_with = "robot")]
    truth: bool,
    /// Robot-like mode: the seed's house and start pose, no episode; applies
    /// control/cmd_vel continuously and publishes frames at --camera-hz (--mode and the
    /// episode settings do not apply). The stage's rate_hz should be at least
    /// --physics-hz.
    #[arg(long, env = "CGFM_SIM_ROBOT")]
    robot: bool,
    /// Robot mode: camera frames per second.
    #[arg(long, default_value_t = 15.0)]
    camera_hz: f64,
    /// Robot mode: body integration rate (fixed steps).
    #[arg(long, default_value_t = 50.0)]
    physics_hz: f64,
    /// Robot mode: the base stops when no velocity command came for this long.
    #[arg(long, default_value_t = 0.5)]
    command_timeout_s: f64,
    /// Robot mode: odometry drift, σ of the distance error after 1 m (0: none).
    #[arg(long, default_value_t = 0.0)]
    odometry_sigma_per_m: f64,
    /// Robot mode: odometry drift, σ of the heading error after 1 rad turned (0: none).
    #[arg(long, default_value_t = 0.0)]
    odometry_sigma_per_rad: f64,
    /// Robot mode: odometry drift, σ of the heading error after 1 m travelled (0: none).
    #[arg(long, default_value_t = 0.0)]
    odometry_heading_sigma_per_m: f64,
    /// Robot mode: depth noise σ per metre of depth (0: none).
    #[arg(long, default_value_t = 0.0)]
    depth_sigma_per_m: f64,
    /// Robot mode: run and score the seed's episodes (--episodes of them, each with
    /// --min-subtasks..--max-subtasks subtasks) instead of taking operator goals:
    /// task/goal out, nav/destination in, a subtask ends at a Stop order or after
    /// --subtask-time-s, scored as in episode mode.
    #[arg(long, env = "CGFM_SIM_EPISODE_GOALS", requires = "robot")]
    episode_goals: bool,
    /// Robot mode with --episode-goals: time per subtask, simulated seconds (the
    /// continuous counterpart of --max-steps).
    #[arg(long, env = "CGFM_SIM_SUBTASK_TIME_S", default_value_t = 150.0)]
    subtask_time_s: f64,
}

/// Robot mode's camera when none is given: a robot's RGB-D camera.
const ROBOT_DEFAULT_SIZE: (u32, u32) = (640, 480);

/// The robot-like simulator for `args`: the house and start pose of the seed's episode
/// (its tasks unused), noise seeded from the seed.
fn robot_stage(args: &Args) -> Result<RobotSimStage, StageError> {
    let subtasks = if args.episode_goals {
        (args.min_subtasks, args.max_subtasks)
    } else {
        (1, 1)
    };
    let demo = demo_episode(args.seed, subtasks, args.max_steps).map_err(StageError::from)?;
    let start = demo.episode.start_state();
    let mut sim_config = demo.run.sim;
    sim_config.camera.width = args.width.unwrap_or(ROBOT_DEFAULT_SIZE.0);
    sim_config.camera.height = args.height.unwrap_or(ROBOT_DEFAULT_SIZE.1);
    let command_timeout = positive_seconds("--command-timeout-s", args.command_timeout_s)?;
    let config = RobotSimConfig {
        physics_hz: args.physics_hz,
        camera_hz: args.camera_hz,
        command_timeout,
        odometry_noise: OdometryNoiseConfig {
            translation_sigma_per_m: args.odometry_sigma_per_m,
            rotation_sigma_per_rad: args.odometry_sigma_per_rad,
            heading_sigma_per_m: args.odometry_heading_sigma_per_m,
            seed: args.seed,
        },
        depth_noise: DepthNoiseConfig {
            sigma_per_m: args.depth_sigma_per_m,
            seed: args.seed.wrapping_add(1),
        },
        detections_channel: if args.raw_detections {
            cgfm_wire::perception::RAW_DETECTIONS
        } else {
            cgfm_wire::perception::DETECTIONS
        },
        ..RobotSimConfig::default()
    };
    let pose = AgentPose {
        x_m: start.position[0],
        y_m: start.position[1],
        yaw_rad: start.yaw_rad(),
    };
    tracing::info!(
        seed = args.seed,
        x_m = pose.x_m,
        y_m = pose.y_m,
        width = sim_config.camera.width,
        height = sim_config.camera.height,
        camera_hz = args.camera_hz,
        "robot-like simulator"
    );
    let stage =
        RobotSimStage::new(demo.scene, pose, sim_config, config).map_err(StageError::from)?;
    if !args.episode_goals {
        return Ok(stage);
    }
    let subtask_time = positive_seconds("--subtask-time-s", args.subtask_time_s)?;
    let run_dir = std::env::var_os("CGFM_RUN_DIR").map(PathBuf::from);
    stage
        .with_episodes(RobotEpisodes {
            episode: demo.episode,
            subtask_time,
            result_path: args
                .result
                .clone()
                .or_else(|| run_dir.as_ref().map(|d| d.join("result.json"))),
            episodes_path: run_dir.as_ref().map(|d| d.join("episodes.jsonl")),
            next: Some(next_episodes(args, subtasks)),
        })
        .map_err(StageError::from)
}

/// `value` seconds of `flag`, refused unless a positive finite number.
fn positive_seconds(flag: &str, value: f64) -> Result<std::time::Duration, StageError> {
    if !(value.is_finite() && value > 0.0) {
        return Err(StageError::Failed {
            stage: "sim".to_owned(),
            reason: format!("{flag} {value}: must be a positive number of seconds"),
        });
    }
    Ok(std::time::Duration::from_secs_f64(value))
}

/// Episodes 1, 2, … of the seed after the first, until --episodes ran (0: endless).
fn next_episodes(args: &Args, subtasks: (usize, usize)) -> NextEpisode {
    let (seed, episodes, max_steps) = (args.seed, args.episodes, args.max_steps);
    Box::new(move |done| {
        if episodes != 0 && done >= episodes {
            return Ok(None);
        }
        let demo = demo_episode_at(seed, done, subtasks, max_steps)?;
        Ok(Some((demo.scene, demo.episode, demo.run.sim)))
    })
}

fn main() -> std::process::ExitCode {
    let args = Args::parse();
    if args.robot {
        return cgfm_stage::run_main("sim", 50.0, |_| robot_stage(&args));
    }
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
                truth: args.truth,
                ..SimStageConfig::default()
            },
        )
        .map_err(StageError::from)?;
        Ok(stage.with_next_episodes(next_episodes(&args, subtasks)))
    })
}
