//! Owner-only iceoryx2 files.
//!
//! iceoryx2 creates its data segments, port and node files owner-only (0600/0400), but its
//! folders under `/tmp/iceoryx2` 0750 and the machine-wide management segment
//! (`/dev/shm/iox2_…node.<version>.global_mgmt`, a node counter) 0666 on purpose, so that
//! every user's processes can share it. [`restrict_own_files`] takes group and other
//! access away from every such file or folder this user owns; it runs whenever a node
//! opens ([`crate::Bus::open`]). What another user created first stays as it is (only its
//! owner could change it) and is reported, so that a cgfm process sharing the machine
//! with other iceoryx2 users knows.

use std::os::unix::fs::{MetadataExt, PermissionsExt};
use std::path::{Path, PathBuf};

use nix::unistd::geteuid;

use crate::config;

/// POSIX shared memory on Linux.
const SHM_DIR: &str = "/dev/shm";

/// What [`restrict_own_files`] changed and what it could not.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct Restricted {
    /// Own files and folders whose group/other permissions were removed.
    pub narrowed: Vec<PathBuf>,
    /// iceoryx2 files or folders of other users that others may access.
    pub foreign_open: Vec<PathBuf>,
}

/// Takes group and other permissions away from this user's iceoryx2 files: everything
/// under iceoryx2's root folder (two levels: `nodes/<id>/…`, `services/…`) and the
/// iceoryx2 files in `/dev/shm`.
pub fn restrict_own_files() -> Restricted {
    let mut restricted = Restricted::default();
    let root = PathBuf::from(config().global.root_path().as_str());
    let prefix = config().global.prefix.to_string();
    visit(&root, 3, &mut |path| restrict(path, &mut restricted));
    if let Ok(entries) = std::fs::read_dir(SHM_DIR) {
        for entry in entries.flatten() {
            if entry.file_name().to_string_lossy().starts_with(&prefix) {
                restrict(&entry.path(), &mut restricted);
            }
        }
    }
    restricted
}

/// `path` and everything below it, down to `depth` levels; symlinks are not followed.
fn visit(path: &Path, depth: usize, each: &mut dyn FnMut(&Path)) {
    each(path);
    if depth == 0 {
        return;
    }
    let is_dir = std::fs::symlink_metadata(path).is_ok_and(|m| m.file_type().is_dir());
    if !is_dir {
        return;
    }
    if let Ok(entries) = std::fs::read_dir(path) {
        for entry in entries.flatten() {
            visit(&entry.path(), depth - 1, each);
        }
    }
}

fn restrict(path: &Path, restricted: &mut Restricted) {
    let Ok(metadata) = std::fs::symlink_metadata(path) else {
        return;
    };
    let mode = metadata.permissions().mode();
    if metadata.file_type().is_symlink() || mode & 0o077 == 0 {
        return;
    }
    if metadata.uid() != geteuid().as_raw() {
        restricted.foreign_open.push(path.to_owned());
        return;
    }
    // Gone in between (another process removed it) is fine.
    if std::fs::set_permissions(path, std::fs::Permissions::from_mode(mode & 0o7700)).is_ok() {
        restricted.narrowed.push(path.to_owned());
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn own_files_lose_group_and_other_access() {
        let dir = std::env::temp_dir().join(format!("cgfm-restrict-{}", std::process::id()));
        std::fs::create_dir_all(dir.join("nodes")).unwrap();
        std::fs::write(dir.join("nodes/open"), b"").unwrap();
        std::fs::set_permissions(dir.join("nodes/open"), PermissionsExt::from_mode(0o666)).unwrap();
        std::fs::set_permissions(dir.join("nodes"), PermissionsExt::from_mode(0o750)).unwrap();
        let mut restricted = Restricted::default();
        visit(&dir, 3, &mut |path| restrict(path, &mut restricted));
        for (path, mode) in [("nodes/open", 0o600), ("nodes", 0o700)] {
            let actual = std::fs::metadata(dir.join(path))
                .unwrap()
                .permissions()
                .mode();
            assert_eq!(actual & 0o777, mode, "{path}");
        }
        assert!(restricted.narrowed.contains(&dir.join("nodes/open")));
        assert!(restricted.foreign_open.is_empty());
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
