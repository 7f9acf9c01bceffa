//! Checkpoint files: bincode through a temporary file, so a reader never sees half of one.

use std::path::Path;

use serde::Serialize;
use serde::de::DeserializeOwned;

use crate::StagesError;
use crate::files::write_bytes_atomic;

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

#[cfg(test)]
mod tests {
    use super::*;
    use cgfm_core::graph::SceneGraph;
    use cgfm_core::grid::OccupancyGrid;

    #[test]
    fn missing_is_none_garbage_is_an_error_and_a_checkpoint_round_trips() {
        let dir = std::env::temp_dir().join(format!("cgfm-stages-ckpt-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        let path = dir.join("mapping-checkpoint.bin");
        let read = |p: &Path| read_checkpoint::<crate::MappingCheckpoint>(p);
        assert!(read(&path).expect("missing is fine").is_none());
        std::fs::write(&path, [0xff, 0x00, 0x13]).expect("write");
        let error = read(&path).expect_err("garbage");
        assert!(
            error.to_string().contains("mapping-checkpoint.bin"),
            "{error}"
        );
        let checkpoint = crate::MappingCheckpoint {
            episode_id: Some("ep".to_owned()),
            last_batch: None,
            verdicts_through: Some(41),
            graph: SceneGraph::new(),
            grid: Some(OccupancyGrid::new(-1.0, -1.0, 0.05, 40, 40).expect("grid")),
        };
        write_checkpoint(&path, &checkpoint).expect("write");
        assert_eq!(read(&path).expect("read"), Some(checkpoint));
        let _ = std::fs::remove_dir_all(&dir);
    }
}
