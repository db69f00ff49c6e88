//! One process per role per stack instance.
//!
//! Two stacks with the same instance name would open the same services, and
//! the second plant or controller would take over the hand of the first. So
//! every process that publishes a stack's data (the supervisor, the plant,
//! vision, the controller) first takes an exclusive lock on a file named
//! after its instance and role, and refuses to start, naming the process
//! that holds it, if another one has it.
//!
//! The lock is an advisory `flock` on `<temp>/hand-stack-<uid>/<instance>.<role>.lock`
//! (std's [`File::try_lock`]): the kernel releases it when the holder exits,
//! however it exits, so a crashed process never leaves a stale lock behind
//! and its restarted successor takes it at once. The file holds the pid of
//! the holder, for the message. It is opened with `O_NOFOLLOW` and the
//! directory is the user's own (mode 0700, checked), so another user cannot
//! plant a symlink there. Readers that only send control requests (such as
//! `supervisor inject`) take no lock: they stay many-to-one.

use std::fs::{File, OpenOptions};
use std::io::{Read, Seek, Write};
use std::os::unix::fs::{DirBuilderExt, MetadataExt, OpenOptionsExt, PermissionsExt};
use std::path::{Path, PathBuf};

use crate::error::BusError;
use crate::names::ServiceNames;

/// The held lock of one role of one instance; released when dropped or when
/// the process ends.
#[derive(Debug)]
pub struct RoleLock {
    _file: File,
    path: PathBuf,
}

impl RoleLock {
    /// Takes the lock of `role` (e.g. `plant`) of stack `instance`, in the
    /// user's lock directory. Fails with [`BusError::InstanceBusy`] when
    /// another process holds it.
    pub fn acquire(instance: &str, role: &str) -> Result<Self, BusError> {
        Self::acquire_in(&lock_dir(), instance, role)
    }

    /// [`RoleLock::acquire`] in the directory `dir` (created if missing).
    pub fn acquire_in(dir: &Path, instance: &str, role: &str) -> Result<Self, BusError> {
        // The instance becomes part of a file name: the same rule as for
        // service names, so nothing can escape the directory.
        ServiceNames::new(instance)?;
        ensure_private_dir(dir)?;
        let path = dir.join(format!("{instance}.{role}.lock"));
        let lock_error = |detail: String| BusError::Lock {
            path: path.clone(),
            detail,
        };
        let mut file = OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .mode(0o600)
            .custom_flags(libc::O_NOFOLLOW)
            .open(&path)
            .map_err(|e| lock_error(e.to_string()))?;
        match file.try_lock() {
            Ok(()) => {}
            Err(std::fs::TryLockError::WouldBlock) => {
                let mut text = String::new();
                let _ = file.read_to_string(&mut text);
                return Err(BusError::InstanceBusy {
                    instance: instance.to_owned(),
                    role: role.to_owned(),
                    pid: text.trim().parse().ok(),
                    path,
                });
            }
            Err(std::fs::TryLockError::Error(e)) => return Err(lock_error(e.to_string())),
        }
        file.set_len(0)
            .and_then(|()| file.rewind())
            .and_then(|()| writeln!(file, "{}", std::process::id()))
            .and_then(|()| file.flush())
            .map_err(|e| lock_error(e.to_string()))?;
        Ok(Self { _file: file, path })
    }

    /// The lock file.
    pub fn path(&self) -> &Path {
        &self.path
    }
}

/// `<temp>/hand-stack-<uid>`: one directory per user, so that users never
/// share (or can tamper with) each other's locks.
pub fn lock_dir() -> PathBuf {
    // SAFETY: getuid has no preconditions and cannot fail.
    let uid = unsafe { libc::getuid() };
    std::env::temp_dir().join(format!("hand-stack-{uid}"))
}

/// Creates `dir` with mode 0700 if missing; refuses one that is a symlink,
/// not ours, or writable by others.
fn ensure_private_dir(dir: &Path) -> Result<(), BusError> {
    let refuse = |detail: String| BusError::Lock {
        path: dir.to_path_buf(),
        detail,
    };
    match std::fs::DirBuilder::new().mode(0o700).create(dir) {
        Ok(()) => return Ok(()),
        Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {}
        Err(e) => return Err(refuse(e.to_string())),
    }
    let meta = std::fs::symlink_metadata(dir).map_err(|e| refuse(e.to_string()))?;
    // SAFETY: getuid has no preconditions and cannot fail.
    let uid = unsafe { libc::getuid() };
    if !meta.is_dir() {
        return Err(refuse("it exists and is not a directory".into()));
    }
    if meta.uid() != uid || meta.permissions().mode() & 0o022 != 0 {
        return Err(refuse(format!(
            "it belongs to uid {} or is writable by others; remove it (it holds only lock files)",
            meta.uid()
        )));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn dir() -> tempfile::TempDir {
        tempfile::tempdir().unwrap()
    }

    #[test]
    fn a_second_holder_is_refused_with_the_pid_of_the_first() {
        let d = dir();
        let locks = d.path().join("locks");
        let first = RoleLock::acquire_in(&locks, "hand", "plant").unwrap();
        let text = std::fs::read_to_string(first.path()).unwrap();
        assert_eq!(text.trim(), std::process::id().to_string());
        match RoleLock::acquire_in(&locks, "hand", "plant") {
            Err(BusError::InstanceBusy { role, pid, .. }) => {
                assert_eq!(role, "plant");
                assert_eq!(pid, Some(std::process::id()));
            }
            other => panic!("expected InstanceBusy, got {other:?}"),
        }
        // Other roles and other instances are free.
        let _c = RoleLock::acquire_in(&locks, "hand", "controller").unwrap();
        let _o = RoleLock::acquire_in(&locks, "other", "plant").unwrap();
        // Released on drop: the next one takes it.
        drop(first);
        RoleLock::acquire_in(&locks, "hand", "plant").unwrap();
    }

    #[test]
    fn the_message_names_the_holder_and_what_to_do() {
        let d = dir();
        let _held = RoleLock::acquire_in(d.path(), "hand", "supervisor").unwrap();
        let e = RoleLock::acquire_in(d.path(), "hand", "supervisor").unwrap_err();
        let m = e.to_string();
        assert!(
            m.contains(&format!("process {}", std::process::id())),
            "{m}"
        );
        assert!(m.contains("--instance"), "{m}");
    }

    #[test]
    fn a_planted_symlink_is_not_followed() {
        let d = dir();
        let target = d.path().join("victim");
        std::fs::write(&target, "precious").unwrap();
        std::fs::set_permissions(d.path(), std::fs::Permissions::from_mode(0o700)).unwrap();
        std::os::unix::fs::symlink(&target, d.path().join("hand.plant.lock")).unwrap();
        let e = RoleLock::acquire_in(d.path(), "hand", "plant").unwrap_err();
        assert!(matches!(e, BusError::Lock { .. }), "{e:?}");
        assert_eq!(std::fs::read_to_string(&target).unwrap(), "precious");
    }

    #[test]
    fn an_instance_that_is_not_a_file_name_is_refused() {
        let d = dir();
        let e = RoleLock::acquire_in(d.path(), "../x", "plant").unwrap_err();
        assert!(matches!(e, BusError::InvalidInstance { .. }), "{e:?}");
    }
}
