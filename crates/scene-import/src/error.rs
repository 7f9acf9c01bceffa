//! Typed errors of the importers.

use thiserror::Error;

#[derive(Debug, Error)]
pub enum MeshImportError {
    /// The file is malformed or holds something the importer refuses.
    #[error("{file}: {what}")]
    Bad { file: String, what: String },
    #[error("{file}: {source}")]
    Io {
        file: String,
        source: std::io::Error,
    },
    /// The converted scene fails the scene format's validation.
    #[error("{file}: {source}")]
    Scene {
        file: String,
        source: cgfm_sim::SceneError,
    },
}

impl MeshImportError {
    pub fn bad(file: &str, what: impl Into<String>) -> Self {
        Self::Bad {
            file: file.to_owned(),
            what: what.into(),
        }
    }
}
