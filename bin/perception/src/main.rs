//! `cgfm-perception`: the perception stage. Reads `sensor/rgbd` (latest-only), runs the
//! ONNX chain (CLIP / YOLO / SAM, see docs/perception.md) or the simulated detector as the
//! stage config says, publishes `perception/detections`, and writes its status (latency,
//! dropped frames) to `--status` as JSON on every tick. With `--sim-truth` (the demo
//! graph, config/sim.toml) it runs the simulator's detector on the labels the simulator
//! publishes with each frame (`sim/truth`), checkpointing the detector's random stream
//! to `--checkpoint` (default `$CGFM_RUN_DIR/perception-checkpoint.bin`). The stage itself
//! is `cgfm_stages::PerceptionStage`; the simulated detectors, the only part that needs
//! the simulator, come from `cgfm-sim-stage`.

mod config;

use std::path::PathBuf;

use cgfm_perception::{PerceptionChain, PerceptionConfig};
use cgfm_sim_stage::simulated_detector::SimulatedChain;
use cgfm_sim_stage::truth::TruthDetector;
use cgfm_stage::StageError;
use cgfm_stages::PerceptionStage;
use cgfm_stages::perception_stage::{Detector, OnnxDetector};
use clap::Parser;

use crate::config::{ChainChoice, StageConfig};

#[derive(Parser)]
#[command(about = "Detect objects in sensor/rgbd frames and publish perception/detections")]
struct Args {
    /// Stage config: `chain = "onnx"` with `models = "<perception-onnx.toml>"`, or
    /// `chain = "simulated"` with a [simulated] section (scene file, detector noise).
    #[arg(
        long,
        required_unless_present = "sim_truth",
        conflicts_with = "sim_truth"
    )]
    config: Option<PathBuf>,
    /// The simulator's detector on the simulator's labels (`sim/truth`), exactly as
    /// `cgfm eval` runs it: for a graph whose simulator runs with `--truth`.
    #[arg(long)]
    sim_truth: bool,
    /// `--sim-truth`: where the detector's stream position is checkpointed (default
    /// `$CGFM_RUN_DIR/perception-checkpoint.bin`; none without a run folder).
    #[arg(long, requires = "sim_truth")]
    checkpoint: Option<PathBuf>,
    /// Publish on `perception/raw_detections` instead of `perception/detections`, for a
    /// stage in between (e.g. examples/python's relay, docs/python.md).
    #[arg(long)]
    raw_detections: bool,
    /// Write the stage status (latency, dropped frames) as JSON here on every tick.
    #[arg(long)]
    status: Option<PathBuf>,
}

fn detector(config: &StageConfig) -> Result<Box<dyn Detector>, String> {
    match (config.chain, &config.models, &config.simulated) {
        (ChainChoice::Onnx, Some(models), _) => {
            let models = PerceptionConfig::load(models).map_err(|e| e.to_string())?;
            let chain = PerceptionChain::from_config(&models).map_err(|e| e.to_string())?;
            Ok(Box::new(OnnxDetector(Box::new(chain))))
        }
        (ChainChoice::Simulated, _, Some(sim)) => Ok(Box::new(SimulatedChain::load(
            &sim.scene,
            sim.detector.clone(),
        )?)),
        _ => Err("incomplete stage config".into()),
    }
}

fn main() -> std::process::ExitCode {
    let args = Args::parse();
    cgfm_stage::run_main("perception", 10.0, |_| {
        let failed = |reason: String| StageError::Failed {
            stage: "perception".into(),
            reason,
        };
        let chain: Box<dyn Detector> = match &args.config {
            Some(path) => {
                let config = StageConfig::load(path).map_err(failed)?;
                detector(&config).map_err(failed)?
            }
            None => {
                let checkpoint = args.checkpoint.clone().or_else(|| {
                    std::env::var_os("CGFM_RUN_DIR")
                        .map(|d| PathBuf::from(d).join("perception-checkpoint.bin"))
                });
                Box::new(TruthDetector::new(checkpoint))
            }
        };
        let output = if args.raw_detections {
            cgfm_wire::perception::RAW_DETECTIONS
        } else {
            cgfm_wire::perception::DETECTIONS
        };
        Ok(PerceptionStage::new(chain, args.status.clone()).with_output(output))
    })
}
