//! Checkpoint files: bincode through a temporary file, so a reader never sees half of one.

use std::path::Path;

use serde::Serialize;
use serde::de::DeserializeOwned;

use crate::StagesError;
use crate::picture::write_bytes_atomic;

/// Reads a checkpoint; `Ok(None)` when there is none, an error naming the file when it
/// cannot be decoded.
pub fn read_checkpoint<T: DeserializeOwned>(path: &Path) -> Result<Option<T>, StagesError> {
    let bytes = match std::fs::read(path) {
        Ok(bytes) => bytes,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(source) => {
            return Err(StagesError::Io {
                what: format!("reading {}", path.display()),
                source,
            });
        }
    };
    bincode::serde::decode_from_slice(&bytes, bincode::config::standard())
        .map(|(checkpoint, _)| Some(checkpoint))
        .map_err(|e| StagesError::Io {
            what: format!("decoding {}", path.display()),
            source: std::io::Error::other(e.to_string()),
        })
}

/// Writes a checkpoint atomically.
pub fn write_checkpoint<T: Serialize>(path: &Path, value: &T) -> Result<(), StagesError> {
    let bytes = bincode::serde::encode_to_vec(value, bincode::config::standard()).map_err(|e| {
        StagesError::Io {
            what: format!("encoding {}", path.display()),
            source: std::io::Error::other(e.to_string()),
        }
    })?;
    write_bytes_atomic(path, &bytes)
}
