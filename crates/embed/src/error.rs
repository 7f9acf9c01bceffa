use std::path::PathBuf;

use crate::paths::SETUP_COMMAND;

/// Why an embedder could not be built or could not embed.
#[derive(Debug, thiserror::Error)]
pub enum EmbedError {
    #[error(
        "no models directory found (looked in {searched}); run `{SETUP_COMMAND}` from the \
         workspace, or set CGFM_MODELS_DIR to the folder it created",
        searched = display_paths(searched)
    )]
    ModelsDirNotFound { searched: Vec<PathBuf> },

    #[error(
        "{what} not found at {path}; run `{SETUP_COMMAND}` to install and convert it{hint}",
        path = path.display()
    )]
    FileMissing {
        what: &'static str,
        path: PathBuf,
        hint: &'static str,
    },

    #[error(
        "could not load the ONNX Runtime library {path}: {reason}; run `{SETUP_COMMAND}` \
         (it copies the library from the PyPI onnxruntime wheel) or point ORT_DYLIB_PATH \
         at a libonnxruntime.so >= 1.31",
        path = path.display()
    )]
    RuntimeLibrary { path: PathBuf, reason: String },

    #[error("ONNX Runtime failed to {action}: {reason}")]
    Runtime {
        action: &'static str,
        reason: String,
    },

    #[error("could not read the tokenizer {path}: {reason}; run `{SETUP_COMMAND}` again", path = path.display())]
    TokenizerLoad { path: PathBuf, reason: String },

    #[error("tokenizing {text:?} failed: {reason}")]
    Tokenize { text: String, reason: String },

    #[error(
        "the model returned {got}, expected [batch, sequence, {expected_dim}]; was model.onnx made by scripts/export_minilm_onnx.py?"
    )]
    UnexpectedOutput { got: String, expected_dim: usize },

    #[error("the embedding service `{service}` {reason}")]
    Service { service: String, reason: String },
}

fn display_paths(paths: &[PathBuf]) -> String {
    if paths.is_empty() {
        return "nowhere".to_owned();
    }
    paths
        .iter()
        .map(|p| p.display().to_string())
        .collect::<Vec<_>>()
        .join(", ")
}
