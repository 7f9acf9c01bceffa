//! `cgfm-controller`: continuous base control (regulated pure pursuit) with its safety
//! stops; `control/cmd_vel` out at the stage's rate (20 Hz by default).

use std::time::Duration;

use cgfm_core::pursuit::{ClearanceConfig, PursuitConfig};
use cgfm_graph_stages::failed;
use cgfm_stages::{ControllerStage, ControllerStageConfig};
use clap::Parser;

#[derive(Parser)]
#[command(about = "Controller stage: route, odometry, depth and e-stop in; velocity commands out")]
struct Args {
    #[arg(long, default_value_t = PursuitConfig::default().max_linear_m_s)]
    max_linear_m_s: f64,
    #[arg(long, default_value_t = PursuitConfig::default().max_angular_rad_s)]
    max_angular_rad_s: f64,
    #[arg(long, default_value_t = PursuitConfig::default().max_linear_accel_m_s2)]
    max_linear_accel_m_s2: f64,
    #[arg(long, default_value_t = PursuitConfig::default().max_angular_accel_rad_s2)]
    max_angular_accel_rad_s2: f64,
    #[arg(long, default_value_t = PursuitConfig::default().min_lookahead_m)]
    min_lookahead_m: f64,
    #[arg(long, default_value_t = PursuitConfig::default().max_lookahead_m)]
    max_lookahead_m: f64,
    /// Extra distance kept beyond the braking distance to an obstacle in the depth image.
    #[arg(long, default_value_t = PursuitConfig::default().stop_margin_m)]
    stop_margin_m: f64,
    /// Half the robot's width plus a margin: the corridor checked in the depth image.
    #[arg(long, default_value_t = ClearanceConfig::default().half_width_m)]
    half_width_m: f64,
    /// Odometry or a route older than this stops the base, milliseconds.
    #[arg(long, default_value_t = 500)]
    max_input_age_ms: u64,
    /// Move even when no operator goal is active (no goal stage in the graph).
    #[arg(long)]
    no_goal_required: bool,
}

fn main() -> std::process::ExitCode {
    let args = Args::parse();
    cgfm_stage::run_main("controller", 20.0, |_| {
        let pursuit = PursuitConfig {
            max_linear_m_s: args.max_linear_m_s,
            max_angular_rad_s: args.max_angular_rad_s,
            max_linear_accel_m_s2: args.max_linear_accel_m_s2,
            max_angular_accel_rad_s2: args.max_angular_accel_rad_s2,
            min_lookahead_m: args.min_lookahead_m,
            max_lookahead_m: args.max_lookahead_m,
            stop_margin_m: args.stop_margin_m,
            ..PursuitConfig::default()
        };
        let clearance = ClearanceConfig {
            half_width_m: args.half_width_m,
            ..ClearanceConfig::default()
        };
        if !(clearance.half_width_m.is_finite() && clearance.half_width_m > 0.0) {
            return Err(failed(
                "controller",
                format!(
                    "--half-width-m {}: must be a positive number",
                    args.half_width_m
                ),
            ));
        }
        ControllerStage::new(ControllerStageConfig {
            pursuit,
            clearance,
            max_input_age: Duration::from_millis(args.max_input_age_ms),
            require_goal: !args.no_goal_required,
            ..ControllerStageConfig::default()
        })
        .map_err(|reason| failed("controller", format!("bad controller parameter: {reason}")))
    })
}
