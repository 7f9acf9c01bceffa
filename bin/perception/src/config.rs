//! The stage's config file (`config/perception-stage-*.toml`): which detector, and its
//! settings.

use std::path::{Path, PathBuf};

use cgfm_sim_stage::simulated_detector::SimulatedConfig;
use serde::{Deserialize, Serialize};

#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StageConfig {
    pub chain: ChainChoice,
    /// `chain = "onnx"`: the model config (relative to this file).
    pub models: Option<PathBuf>,
    /// `chain = "simulated"`.
    pub simulated: Option<SimulatedConfig>,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum ChainChoice {
    Onnx,
    Simulated,
}

impl StageConfig {
    pub fn load(path: &Path) -> Result<Self, String> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| format!("reading {}: {e}", path.display()))?;
        let mut config: Self =
            toml::from_str(&text).map_err(|e| format!("{}: {e}", path.display()))?;
        let base = path.parent().unwrap_or(Path::new("."));
        if let Some(models) = config.models.as_mut().filter(|m| m.is_relative()) {
            *models = base.join(&*models);
        }
        if let Some(sim) = config.simulated.as_mut().filter(|s| s.scene.is_relative()) {
            sim.scene = base.join(&sim.scene);
        }
        match (config.chain, &config.models, &config.simulated) {
            (ChainChoice::Onnx, Some(_), _) | (ChainChoice::Simulated, _, Some(_)) => Ok(config),
            (ChainChoice::Onnx, None, _) => Err(format!(
                "{}: chain = \"onnx\" needs `models = \"<perception config>\"`",
                path.display()
            )),
            (ChainChoice::Simulated, _, None) => Err(format!(
                "{}: chain = \"simulated\" needs a [simulated] section with `scene`",
                path.display()
            )),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn config_needs_the_section_of_its_chain() {
        let dir =
            std::env::temp_dir().join(format!("cgfm-perception-stage-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        let write = |text: &str| {
            let path = dir.join("stage.toml");
            std::fs::write(&path, text).expect("write");
            StageConfig::load(&path)
        };
        let ok = write("chain = \"onnx\"\nmodels = \"m.toml\"\n").expect("valid");
        assert_eq!(ok.models, Some(dir.join("m.toml")));
        assert!(write("chain = \"onnx\"\n").is_err());
        assert!(write("chain = \"simulated\"\n").is_err());
        let unknown =
            write("chain = \"onnx\"\nmodels = \"m\"\nmodel = \"x\"\n").expect_err("unknown");
        assert!(unknown.contains("model"), "{unknown}");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
