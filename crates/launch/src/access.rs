//! Owner-only access to a launcher: whoever can connect to its control socket can
//! `replace` a stage with any command, so only the user running it may.
//!
//! - The launcher's files live in `$XDG_RUNTIME_DIR/cgfm/<domain>` (a folder only its
//!   user can enter), else `/tmp/cgfm-<uid>/<domain>`. Both levels are created 0700 and
//!   refused when they exist owned by someone else, wider than 0700, or as a symlink: a
//!   folder another user created first cannot be used to intercept requests or pose as
//!   the launcher.
//! - Each connection's peer is checked with `SO_PEERCRED`: the launcher answers only its
//!   own uid, and `cgfm ctl` talks only to a launcher of its own uid.

use std::io::ErrorKind;
use std::os::unix::fs::{DirBuilderExt, MetadataExt, PermissionsExt};
use std::os::unix::net::UnixStream;
use std::path::{Path, PathBuf};

use nix::sys::socket::{getsockopt, sockopt::PeerCredentials};
use nix::unistd::geteuid;

/// Why a launcher folder or a control connection was refused.
#[derive(Debug, thiserror::Error)]
pub enum AccessError {
    #[error(
        "{path} belongs to uid {owner}, not to you (uid {uid}): another user may have created it to \
         intercept the launcher; remove it or set XDG_RUNTIME_DIR to a folder of yours"
    )]
    NotOwned { path: PathBuf, owner: u32, uid: u32 },
    #[error(
        "{path} has permissions {mode:04o}, wider than 0700: other users could reach the control \
         socket; `chmod 700 {path}` or remove it"
    )]
    TooOpen { path: PathBuf, mode: u32 },
    #[error("{path} is not a folder (a symlink or a file); remove it")]
    NotAFolder { path: PathBuf },
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error(
        "refused a control connection from uid {peer_uid} (pid {peer_pid}): only uid {uid} may"
    )]
    PeerRefused {
        peer_uid: u32,
        peer_pid: i32,
        uid: u32,
    },
    #[error("cannot read the peer's credentials (SO_PEERCRED): {0}")]
    PeerUnknown(nix::Error),
}

/// The folder holding every domain's launcher folder: `$XDG_RUNTIME_DIR/cgfm` when that
/// variable names an absolute path, else `/tmp/cgfm-<uid>`.
pub fn runtime_base() -> PathBuf {
    match std::env::var_os("XDG_RUNTIME_DIR").map(PathBuf::from) {
        Some(dir) if dir.is_absolute() => dir.join("cgfm"),
        _ => PathBuf::from(format!("/tmp/cgfm-{}", geteuid().as_raw())),
    }
}

/// Checks that `path` is a real folder owned by this user with no access for anyone
/// else. `Ok(false)`: it does not exist.
pub fn check_private_dir(path: &Path) -> Result<bool, AccessError> {
    let metadata = match std::fs::symlink_metadata(path) {
        Ok(metadata) => metadata,
        Err(error) if error.kind() == ErrorKind::NotFound => return Ok(false),
        Err(source) => {
            return Err(AccessError::Io {
                path: path.to_owned(),
                source,
            });
        }
    };
    if !metadata.file_type().is_dir() {
        return Err(AccessError::NotAFolder {
            path: path.to_owned(),
        });
    }
    let uid = geteuid().as_raw();
    if metadata.uid() != uid {
        return Err(AccessError::NotOwned {
            path: path.to_owned(),
            owner: metadata.uid(),
            uid,
        });
    }
    let mode = metadata.permissions().mode() & 0o7777;
    if mode & 0o077 != 0 {
        return Err(AccessError::TooOpen {
            path: path.to_owned(),
            mode,
        });
    }
    Ok(true)
}

/// Creates `path` 0700 if it is missing (its parent must exist), then checks it as
/// [`check_private_dir`] does — also when another process created it in between.
pub fn ensure_private_dir(path: &Path) -> Result<(), AccessError> {
    if check_private_dir(path)? {
        return Ok(());
    }
    match std::fs::DirBuilder::new().mode(0o700).create(path) {
        // Ours: the umask can only have narrowed 0700; make it exactly that.
        Ok(()) => std::fs::set_permissions(path, std::fs::Permissions::from_mode(0o700)).map_err(
            |source| AccessError::Io {
                path: path.to_owned(),
                source,
            },
        )?,
        // Created by someone else in between: checked below like any existing folder.
        Err(error) if error.kind() == ErrorKind::AlreadyExists => {}
        Err(source) => {
            return Err(AccessError::Io {
                path: path.to_owned(),
                source,
            });
        }
    }
    match check_private_dir(path)? {
        true => Ok(()),
        false => Err(AccessError::Io {
            path: path.to_owned(),
            source: ErrorKind::NotFound.into(),
        }),
    }
}

/// The uid of the process at the other end of `stream`, must be this process's own.
pub fn check_peer(stream: &UnixStream) -> Result<(), AccessError> {
    let credentials = getsockopt(stream, PeerCredentials).map_err(AccessError::PeerUnknown)?;
    let uid = geteuid().as_raw();
    if credentials.uid() != uid {
        return Err(AccessError::PeerRefused {
            peer_uid: credentials.uid(),
            peer_pid: credentials.pid(),
            uid,
        });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scratch(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("cgfm-access-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        dir
    }

    #[test]
    fn creates_owner_only_and_refuses_wider_permissions() {
        let dir = scratch("mode");
        ensure_private_dir(&dir).unwrap();
        let mode = std::fs::metadata(&dir).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode, 0o700);
        // Again: it exists and is fine.
        ensure_private_dir(&dir).unwrap();
        std::fs::set_permissions(&dir, std::fs::Permissions::from_mode(0o755)).unwrap();
        let error = ensure_private_dir(&dir).unwrap_err();
        assert!(
            matches!(error, AccessError::TooOpen { mode: 0o755, .. }),
            "{error}"
        );
        assert!(error.to_string().contains("0755"), "{error}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn refuses_a_symlink_or_a_file() {
        let dir = scratch("link");
        std::fs::create_dir_all(&dir).unwrap();
        let target = dir.join("target");
        std::fs::DirBuilder::new()
            .mode(0o700)
            .create(&target)
            .unwrap();
        let link = dir.join("link");
        std::os::unix::fs::symlink(&target, &link).unwrap();
        assert!(matches!(
            check_private_dir(&link),
            Err(AccessError::NotAFolder { .. })
        ));
        let file = dir.join("file");
        std::fs::write(&file, b"").unwrap();
        assert!(matches!(
            ensure_private_dir(&file),
            Err(AccessError::NotAFolder { .. })
        ));
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_missing_folder_is_not_an_error_to_check() {
        assert!(!check_private_dir(&scratch("missing")).unwrap());
    }

    #[test]
    fn own_peer_is_accepted() {
        let (a, _b) = UnixStream::pair().unwrap();
        check_peer(&a).unwrap();
    }
}
