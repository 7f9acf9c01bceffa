//! What the stage binaries share: the run mode, the text embedder with `cgfm eval`'s
//! settings, and the error a stage reports when it cannot start.

use std::sync::Arc;

use cgfm_embed::{EmbedderOptions, ModelPaths, TextEmbedder};
use cgfm_stage::StageError;

/// Lock-step (deterministic, the simulator waits for each action) or free-running.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum RunMode {
    Lockstep,
    Free,
}

impl RunMode {
    pub fn is_lockstep(self) -> bool {
        self == RunMode::Lockstep
    }
}

/// A start-up failure of `stage`.
pub fn failed(stage: &str, reason: impl std::fmt::Display) -> StageError {
    StageError::Failed {
        stage: stage.to_owned(),
        reason: reason.to_string(),
    }
}

/// MiniLM with one text per ONNX Runtime call, as `cgfm eval` runs it, so that the graph
/// and the in-process evaluation embed bit for bit alike.
pub fn text_embedder(stage: &str) -> Result<Arc<TextEmbedder>, StageError> {
    let paths = ModelPaths::discover().map_err(|e| failed(stage, format!("text embedder: {e}")))?;
    let embedder = TextEmbedder::new(
        &paths,
        EmbedderOptions {
            max_batch: 1,
            ..EmbedderOptions::default()
        },
    )
    .map_err(|e| failed(stage, format!("text embedder: {e}")))?;
    Ok(Arc::new(embedder))
}

/// `$CGFM_RUN_DIR/<name>` when the run folder is set.
pub fn run_file(name: &str) -> Option<std::path::PathBuf> {
    std::env::var_os("CGFM_RUN_DIR").map(|d| std::path::PathBuf::from(d).join(name))
}
