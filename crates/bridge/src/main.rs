//! `cgfm-bridge`: the Zenoh bridge stage. Its configuration is the graph file's
//! `[stage.bridge]` table, which the launcher passes in `CGFM_BRIDGE_CONFIG`, or a TOML
//! file with the same keys given as `--config FILE`.

use cgfm_bridge::{BridgeConfig, BridgeStage, CONFIG_ENV};
use cgfm_stage::StageError;

fn config_text() -> Result<String, StageError> {
    let mut args = std::env::args().skip(1);
    match (args.next().as_deref(), args.next()) {
        (Some("--config"), Some(path)) => {
            std::fs::read_to_string(&path).map_err(|source| StageError::Io {
                what: format!("reading bridge config {path}"),
                source,
            })
        }
        (None, _) => std::env::var(CONFIG_ENV).map_err(|_| StageError::Option {
            key: CONFIG_ENV,
            reason:
                "not set: give the stage a [stage.bridge] table in the graph file, or --config FILE"
                    .into(),
        }),
        _ => Err(StageError::Option {
            key: "arguments",
            reason: "usage: cgfm-bridge [--config FILE]".into(),
        }),
    }
}

fn main() -> std::process::ExitCode {
    cgfm_stage::run_main("bridge", 500.0, |_options| {
        let text = config_text()?;
        let config = BridgeConfig::parse(&text).map_err(|e| StageError::Option {
            key: CONFIG_ENV,
            reason: e.to_string(),
        })?;
        BridgeStage::open(config)
    })
}
