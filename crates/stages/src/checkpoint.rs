//! Checkpoint files: durable, self-checking, refused by name when unusable.
//!
//! | bytes | field |
//! |---|---|
//! | 0..12 | the wire envelope's header: magic `CGFM`, schema id, version, body length |
//! | 12..n−4 | bincode 2 body, at most [`cgfm_wire::envelope`]'s 16 MiB |
//! | n−4..n | CRC-32 (IEEE) of bytes 0..n−4, little-endian |
//!
//! Written to a temporary file in the same folder, fsynced, renamed over the old one and
//! the folder fsynced, so after a crash or power cut the path holds the old checkpoint
//! or the new one, whole. A file that is truncated, corrupt (checksum), oversized, of
//! another schema version or not a checkpoint at all is a [`CheckpointError`] naming the
//! file and what is wrong with it; the stage then starts empty instead of crash-looping.

use std::io::Write;
use std::path::{Path, PathBuf};

use serde::Serialize;
use serde::de::DeserializeOwned;

use cgfm_wire::DecodeError;

/// Header bytes of the envelope.
const HEADER_BYTES: usize = 12;
/// The checksum after the envelope.
const CRC_BYTES: usize = 4;
/// Largest checkpoint file read: the envelope's body limit plus header and checksum.
pub const MAX_CHECKPOINT_BYTES: u64 = (16 << 20) + (HEADER_BYTES + CRC_BYTES) as u64;

/// A value kept in a checkpoint file, under its own schema id (in
/// [`cgfm_wire::FILE_SCHEMA_IDS`]) and version.
pub trait Checkpointed: Serialize + DeserializeOwned {
    const SCHEMA_ID: u16;
    /// Bump whenever the serialized shape changes; a checkpoint of another version is
    /// refused (and the stage starts empty) rather than misread.
    const VERSION: u16;
}

/// Why a checkpoint could not be read or written.
#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    #[error("checkpoint {path}: truncated ({len} bytes, {needed} expected)")]
    Truncated {
        path: PathBuf,
        len: u64,
        needed: u64,
    },
    #[error("checkpoint {path}: corrupt (CRC-32 {computed:08x}, the file says {stored:08x})")]
    Corrupt {
        path: PathBuf,
        stored: u32,
        computed: u32,
    },
    #[error("checkpoint {path}: {len} bytes, more than the limit of {MAX_CHECKPOINT_BYTES}")]
    Oversized { path: PathBuf, len: u64 },
    #[error(
        "checkpoint {path}: version {found}, this build reads version {expected} (written by another cgfm)"
    )]
    OtherVersion {
        path: PathBuf,
        found: u16,
        expected: u16,
    },
    #[error("checkpoint {path}: not a cgfm checkpoint of this kind ({reason})")]
    NotACheckpoint { path: PathBuf, reason: String },
    #[error("checkpoint {path}: malformed body: {reason}")]
    Malformed { path: PathBuf, reason: String },
    #[error("checkpoint {path}: cannot encode: {reason}")]
    Encode { path: PathBuf, reason: String },
    #[error("checkpoint {path}: {what}: {source}")]
    Io {
        path: PathBuf,
        what: &'static str,
        source: std::io::Error,
    },
}

impl CheckpointError {
    fn io(path: &Path, what: &'static str) -> impl FnOnce(std::io::Error) -> Self {
        let path = path.to_owned();
        move |source| CheckpointError::Io { path, what, source }
    }
}

/// Reads a checkpoint; `Ok(None)` when there is none.
pub fn read_checkpoint<T: Checkpointed>(path: &Path) -> Result<Option<T>, CheckpointError> {
    let file = match std::fs::File::open(path) {
        Ok(file) => file,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(source) => {
            return Err(CheckpointError::Io {
                path: path.to_owned(),
                what: "opening",
                source,
            });
        }
    };
    let len = file
        .metadata()
        .map_err(CheckpointError::io(path, "reading its size"))?
        .len();
    if len > MAX_CHECKPOINT_BYTES {
        return Err(CheckpointError::Oversized {
            path: path.to_owned(),
            len,
        });
    }
    let mut bytes = Vec::with_capacity(len as usize);
    std::io::Read::read_to_end(
        &mut std::io::Read::take(file, MAX_CHECKPOINT_BYTES + 1),
        &mut bytes,
    )
    .map_err(CheckpointError::io(path, "reading"))?;
    decode_checkpoint(path, &bytes).map(Some)
}

/// The checks of [`read_checkpoint`] on the bytes of `path`.
fn decode_checkpoint<T: Checkpointed>(path: &Path, bytes: &[u8]) -> Result<T, CheckpointError> {
    let len = bytes.len() as u64;
    if len > MAX_CHECKPOINT_BYTES {
        return Err(CheckpointError::Oversized {
            path: path.to_owned(),
            len,
        });
    }
    let truncated = |needed: usize| CheckpointError::Truncated {
        path: path.to_owned(),
        len,
        needed: needed as u64,
    };
    if bytes.len() < 4 {
        return Err(truncated(HEADER_BYTES + CRC_BYTES));
    }
    if &bytes[..4] != b"CGFM" {
        return Err(CheckpointError::NotACheckpoint {
            path: path.to_owned(),
            reason: format!("starts with {:02x?}, not `CGFM`", &bytes[..4]),
        });
    }
    let Some(header) = bytes.get(..HEADER_BYTES) else {
        return Err(truncated(HEADER_BYTES + CRC_BYTES));
    };
    let body_len = u32::from_le_bytes([header[8], header[9], header[10], header[11]]) as usize;
    let needed = HEADER_BYTES + body_len + CRC_BYTES;
    if needed as u64 > MAX_CHECKPOINT_BYTES {
        return Err(CheckpointError::Oversized {
            path: path.to_owned(),
            len: needed as u64,
        });
    }
    if bytes.len() < needed {
        return Err(truncated(needed));
    }
    let (envelope, rest) = bytes.split_at(HEADER_BYTES + body_len);
    let [c0, c1, c2, c3] = *rest else {
        return Err(CheckpointError::Malformed {
            path: path.to_owned(),
            reason: format!("{} bytes after the checksum", rest.len() - CRC_BYTES),
        });
    };
    let stored = u32::from_le_bytes([c0, c1, c2, c3]);
    let computed = crc32fast::hash(envelope);
    if stored != computed {
        return Err(CheckpointError::Corrupt {
            path: path.to_owned(),
            stored,
            computed,
        });
    }
    cgfm_wire::decode_as(T::SCHEMA_ID, T::VERSION, envelope).map_err(|error| match error {
        DecodeError::WrongVersion {
            found, expected, ..
        } => CheckpointError::OtherVersion {
            path: path.to_owned(),
            found,
            expected,
        },
        DecodeError::MalformedBody { reason } => CheckpointError::Malformed {
            path: path.to_owned(),
            reason,
        },
        other => CheckpointError::NotACheckpoint {
            path: path.to_owned(),
            reason: other.to_string(),
        },
    })
}

/// The bytes [`write_checkpoint`] writes.
pub fn encode_checkpoint<T: Checkpointed>(
    path: &Path,
    value: &T,
) -> Result<Vec<u8>, CheckpointError> {
    let mut bytes = cgfm_wire::encode_as(T::SCHEMA_ID, T::VERSION, value).map_err(|e| {
        CheckpointError::Encode {
            path: path.to_owned(),
            reason: e.to_string(),
        }
    })?;
    let crc = crc32fast::hash(&bytes);
    bytes.extend_from_slice(&crc.to_le_bytes());
    Ok(bytes)
}

/// Writes a checkpoint durably: temporary file, fsync, rename, fsync of the folder; the
/// file's size in bytes. On failure (e.g. a full disk) the old checkpoint stays and the
/// temporary file is removed. A value whose body exceeds the envelope's limit is an
/// [`CheckpointError::Encode`] before any byte is written.
pub fn write_checkpoint<T: Checkpointed>(path: &Path, value: &T) -> Result<u64, CheckpointError> {
    let bytes = encode_checkpoint(path, value)?;
    write_durable(path, &bytes)?;
    Ok(bytes.len() as u64)
}

fn write_durable(path: &Path, bytes: &[u8]) -> Result<(), CheckpointError> {
    let dir = match path.parent().filter(|d| !d.as_os_str().is_empty()) {
        Some(dir) => dir.to_owned(),
        None => PathBuf::from("."),
    };
    std::fs::create_dir_all(&dir).map_err(CheckpointError::io(path, "creating its folder"))?;
    let file_name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "checkpoint".to_owned());
    let tmp = dir.join(format!(".{file_name}.{}.tmp", std::process::id()));
    let written = (|| {
        let mut file = std::fs::File::create(&tmp)
            .map_err(CheckpointError::io(path, "creating a temporary file"))?;
        file.write_all(bytes)
            .map_err(CheckpointError::io(path, "writing"))?;
        file.sync_all()
            .map_err(CheckpointError::io(path, "fsync"))?;
        std::fs::rename(&tmp, path).map_err(CheckpointError::io(path, "renaming into place"))
    })();
    if written.is_err() {
        let _ = std::fs::remove_file(&tmp);
        return written;
    }
    // The rename itself is durable once the folder is.
    std::fs::File::open(&dir)
        .and_then(|d| d.sync_all())
        .map_err(CheckpointError::io(path, "fsync of its folder"))
}

#[cfg(test)]
mod tests {
    use super::*;
    use cgfm_core::graph::SceneGraph;
    use cgfm_core::grid::OccupancyGrid;

    use crate::MappingCheckpoint;

    fn scratch(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("cgfm-ckpt-{name}-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        dir
    }

    fn checkpoint() -> MappingCheckpoint {
        MappingCheckpoint {
            episode_id: Some("ep".to_owned()),
            last_batch: None,
            verdicts_through: Some(41),
            graph: SceneGraph::new(),
            grid: Some(OccupancyGrid::new(-1.0, -1.0, 0.05, 40, 40).expect("grid")),
        }
    }

    fn read(path: &Path) -> Result<Option<MappingCheckpoint>, CheckpointError> {
        read_checkpoint(path)
    }

    #[test]
    fn missing_is_none_and_a_checkpoint_round_trips_without_leftovers() {
        let dir = scratch("round-trip");
        let path = dir.join("mapping-checkpoint.bin");
        assert!(read(&path).expect("missing is fine").is_none());
        write_checkpoint(&path, &checkpoint()).expect("write");
        write_checkpoint(&path, &checkpoint()).expect("write over");
        assert_eq!(read(&path).expect("read"), Some(checkpoint()));
        let files: Vec<_> = std::fs::read_dir(&dir).expect("dir").flatten().collect();
        assert_eq!(files.len(), 1, "no temporary file left: {files:?}");
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn each_unusable_checkpoint_is_a_named_error() {
        let dir = scratch("bad");
        let path = dir.join("mapping-checkpoint.bin");
        let good = encode_checkpoint(&path, &checkpoint()).expect("encode");
        let mut flipped = good.clone();
        flipped[HEADER_BYTES + 3] ^= 0x40;
        // Another version, whole: its checksum matches.
        let mut other_version = good[..good.len() - CRC_BYTES].to_vec();
        other_version[6..8].copy_from_slice(&(MappingCheckpoint::VERSION + 1).to_le_bytes());
        let crc = crc32fast::hash(&other_version);
        other_version.extend_from_slice(&crc.to_le_bytes());
        let mut huge = good[..HEADER_BYTES].to_vec();
        huge[8..12].copy_from_slice(&u32::MAX.to_le_bytes());
        let old_bincode = bincode::serde::encode_to_vec(checkpoint(), bincode::config::standard())
            .expect("bincode");
        type Expected = fn(&CheckpointError) -> bool;
        let cases: [(&str, Vec<u8>, Expected); 6] = [
            ("truncated", good[..good.len() / 2].to_vec(), |e| {
                matches!(e, CheckpointError::Truncated { .. })
            }),
            ("empty", Vec::new(), |e| {
                matches!(e, CheckpointError::Truncated { .. })
            }),
            ("corrupt", flipped, |e| {
                matches!(e, CheckpointError::Corrupt { .. })
            }),
            (
                "other version",
                other_version,
                |e| matches!(e, CheckpointError::OtherVersion { found, .. } if *found == MappingCheckpoint::VERSION + 1),
            ),
            ("oversized length", huge, |e| {
                matches!(e, CheckpointError::Oversized { .. })
            }),
            ("unversioned bincode", old_bincode, |e| {
                matches!(e, CheckpointError::NotACheckpoint { .. })
            }),
        ];
        for (what, bytes, expected) in cases {
            std::fs::write(&path, &bytes).expect("write");
            let error = read(&path).expect_err(what);
            assert!(expected(&error), "{what}: {error}");
            assert!(
                error.to_string().contains("mapping-checkpoint.bin"),
                "{what}: {error}"
            );
        }
        // A file larger than the limit is refused before it is read.
        let file = std::fs::File::create(&path).expect("create");
        file.set_len(MAX_CHECKPOINT_BYTES + 1).expect("sparse file");
        assert!(matches!(
            read(&path),
            Err(CheckpointError::Oversized { .. })
        ));
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_failed_write_keeps_the_old_checkpoint() {
        let dir = scratch("failed-write");
        let path = dir.join("mapping-checkpoint.bin");
        write_checkpoint(&path, &checkpoint()).expect("write");
        // Renaming onto a folder fails after the temporary file was written.
        let blocked = dir.join("blocked");
        std::fs::create_dir_all(blocked.join("inside")).expect("dir");
        assert!(write_checkpoint(&blocked, &checkpoint()).is_err());
        assert_eq!(read(&path).expect("read"), Some(checkpoint()));
        let names: Vec<String> = std::fs::read_dir(&dir)
            .expect("dir")
            .flatten()
            .map(|e| e.file_name().to_string_lossy().into_owned())
            .collect();
        assert!(!names.iter().any(|n| n.ends_with(".tmp")), "{names:?}");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
