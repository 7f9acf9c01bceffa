//! `cgfm-mapping`: occupancy grid and scene graph; `map/occupancy`, `graph/delta` and
//! `graph/snapshot` out. Checkpoints to `--checkpoint` (default
//! `$CGFM_RUN_DIR/mapping-checkpoint.bin`) and reloads it on start.

use std::path::PathBuf;

use cgfm_agent::AgentConfig;
use cgfm_agent::mapping::MapBuilder;
use cgfm_graph_stages::{RunMode, run_file, text_embedder};
use cgfm_stage::StageError;
use cgfm_stages::{MappingStage, MappingStageConfig};
use clap::Parser;

#[derive(Parser)]
#[command(
    about = "Mapping stage: rgbd, detections, odometry, verdicts in; grid and graph deltas out"
)]
struct Args {
    #[arg(long, env = "CGFM_MODE", value_enum, default_value = "lockstep")]
    mode: RunMode,
    #[arg(long)]
    checkpoint: Option<PathBuf>,
    /// Frames between checkpoints (0: only on shutdown).
    #[arg(long, default_value_t = 1)]
    checkpoint_every: u32,
}

fn main() -> std::process::ExitCode {
    let args = Args::parse();
    cgfm_stage::run_main("mapping", 20.0, |_| {
        let builder = MapBuilder::new(AgentConfig::default(), text_embedder("mapping")?);
        MappingStage::new(
            builder,
            MappingStageConfig {
                lockstep: args.mode.is_lockstep(),
                checkpoint_path: args
                    .checkpoint
                    .clone()
                    .or_else(|| run_file("mapping-checkpoint.bin")),
                checkpoint_every_frames: args.checkpoint_every,
            },
        )
        .map_err(StageError::from)
    })
}
