//! `cgfm-planner`: routes and primitive actions; `nav/action`, `nav/status` out.

use cgfm_agent::AgentConfig;
use cgfm_graph_stages::RunMode;
use cgfm_stages::{PlannerStage, PlannerStageConfig};
use clap::Parser;

#[derive(Parser)]
#[command(about = "Planner stage: orders, grid and odometry in; actions and route status out")]
struct Args {
    #[arg(long, env = "CGFM_MODE", value_enum, default_value = "lockstep")]
    mode: RunMode,
    /// Also publish each answer's route on `nav/path` (for `cgfm-controller`).
    #[arg(long)]
    publish_path: bool,
}

fn main() -> std::process::ExitCode {
    let args = Args::parse();
    cgfm_stage::run_main("planner", 20.0, |_| {
        Ok(PlannerStage::new(
            AgentConfig::default(),
            PlannerStageConfig {
                lockstep: args.mode.is_lockstep(),
                publish_path: args.publish_path,
            },
        ))
    })
}
