//! Files the stages write: results, status and checkpoints replaced atomically, and
//! append-only logs.

use std::path::Path;

use crate::StagesError;

/// Writes `text` to `path` through a temporary file, so readers never see half a file.
pub fn write_atomic(path: &Path, text: &str) -> Result<(), StagesError> {
    write_bytes_atomic(path, text.as_bytes())
}

/// [`write_atomic`] for bytes.
pub fn write_bytes_atomic(path: &Path, bytes: &[u8]) -> Result<(), StagesError> {
    let io = |source: std::io::Error| StagesError::Io {
        what: format!("writing {}", path.display()),
        source,
    };
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(io)?;
    }
    let tmp = path.with_extension("tmp");
    std::fs::write(&tmp, bytes).map_err(io)?;
    std::fs::rename(&tmp, path).map_err(io)
}

/// Appends one line to `path` (creating it).
pub fn append_line(path: &Path, line: &str) -> Result<(), StagesError> {
    use std::io::Write;
    let io = |source: std::io::Error| StagesError::Io {
        what: format!("appending to {}", path.display()),
        source,
    };
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(io)?;
    }
    let mut file = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(path)
        .map_err(io)?;
    writeln!(file, "{line}").map_err(io)
}
