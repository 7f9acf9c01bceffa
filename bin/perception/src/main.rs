//! `cgfm-perception`: the perception stage. Reads `sensor/rgbd` (latest-only), runs the
//! ONNX chain (CLIP / YOLO / SAM, see docs/perception.md) or the simulated detector as the
//! stage config says, publishes `perception/detections`, and writes its status (latency,
//! dropped frames) to `--status` as JSON on every tick. The stage itself is
//! `cgfm_stages::PerceptionStage`; the simulated detector, the only part that needs the
//! simulator, comes from `cgfm-sim-stage`.

mod config;

use std::path::PathBuf;

use cgfm_perception::{PerceptionChain, PerceptionConfig};
use cgfm_sim_stage::simulated_detector::SimulatedChain;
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
    #[arg(long)]
    config: PathBuf,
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
        let config = StageConfig::load(&args.config).map_err(failed)?;
        let chain = detector(&config).map_err(failed)?;
        Ok(PerceptionStage::new(chain, args.status))
    })
}
