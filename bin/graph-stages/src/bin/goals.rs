//! `cgfm-goals`: operator goals on a robot; serves `task/command`, `task/goal` and
//! `task/status` out.

use std::time::Duration;

use cgfm_graph_stages::failed;
use cgfm_stages::{GoalStage, GoalStageConfig};
use clap::Parser;

#[derive(Parser)]
#[command(
    about = "Goal stage: operator goals queued, published on task/goal, followed to their end"
)]
struct Args {
    /// A goal still active after this many seconds fails.
    #[arg(long, default_value_t = 600.0)]
    time_budget_s: f64,
    /// The lifelong episode the goals belong to (the scene graph persists within it).
    #[arg(long, default_value = "operator")]
    episode: String,
}

fn main() -> std::process::ExitCode {
    let args = Args::parse();
    cgfm_stage::run_main("goals", 10.0, |_| {
        if !(args.time_budget_s.is_finite() && args.time_budget_s > 0.0) {
            return Err(failed(
                "goals",
                format!(
                    "--time-budget-s {}: must be a positive number",
                    args.time_budget_s
                ),
            ));
        }
        Ok(GoalStage::new(GoalStageConfig {
            episode_id: args.episode.clone(),
            time_budget: Duration::from_secs_f64(args.time_budget_s),
            ..GoalStageConfig::default()
        }))
    })
}
