//! The processes the supervisor starts: where their binaries are, and a
//! handle that never leaves one running behind.
//!
//! `supervisor run` starts the stack's processes, `--start-emulator` the
//! drive emulator, `supervisor bench` its peer. Each is an [`OwnedChild`]:
//! should the supervisor give up on it on any path (an error, a panic), the
//! handle's drop signals it and reaps it.

use std::path::{Path, PathBuf};
use std::process::{Child, ChildStderr, ChildStdin, ChildStdout, Command, ExitStatus};

/// Environment variable naming the directory of the stack's binaries,
/// instead of the directory of the supervisor's own executable.
pub const BIN_DIR_ENV: &str = "HAND_STACK_BIN_DIR";

/// Why [`sibling_binary`] found no binary; the caller says what to build.
#[derive(Debug)]
pub enum BinaryNotFound {
    /// `$HAND_STACK_BIN_DIR` is not set and the path of this executable is
    /// unknown.
    NoOwnPath(std::io::Error),
    /// The binary is not in the directory.
    Missing {
        /// Where it was looked for.
        path: PathBuf,
        /// The directory searched: `$HAND_STACK_BIN_DIR` or this
        /// executable's.
        dir: PathBuf,
    },
}

/// The stack's binary `name`: in `$HAND_STACK_BIN_DIR` if it is set, else
/// beside the supervisor's own executable (where cargo builds them all).
pub fn sibling_binary(name: &str) -> Result<PathBuf, BinaryNotFound> {
    let dir = match std::env::var_os(BIN_DIR_ENV) {
        Some(d) => PathBuf::from(d),
        None => std::env::current_exe()
            .map_err(BinaryNotFound::NoOwnPath)?
            .parent()
            .map(Path::to_path_buf)
            .unwrap_or_default(),
    };
    let path = dir.join(name);
    if path.is_file() {
        Ok(path)
    } else {
        Err(BinaryNotFound::Missing { path, dir })
    }
}

/// A child process of ours. Dropped while it may still run, it gets
/// `drop_signal` and is reaped.
#[derive(Debug)]
pub struct OwnedChild {
    child: Child,
    status: Option<ExitStatus>,
    drop_signal: i32,
}

impl OwnedChild {
    /// Spawns `command`; `drop_signal` is what the process gets if the
    /// handle is dropped before it was reaped (SIGKILL for one that must
    /// not outlive an error, SIGTERM for one that stops cleanly on it).
    pub fn spawn(command: &mut Command, drop_signal: i32) -> std::io::Result<Self> {
        Ok(Self {
            child: command.spawn()?,
            status: None,
            drop_signal,
        })
    }

    /// Its pid.
    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    /// Its stdin, if piped and not taken yet.
    pub fn take_stdin(&mut self) -> Option<ChildStdin> {
        self.child.stdin.take()
    }

    /// Its stdout, if piped and not taken yet.
    pub fn take_stdout(&mut self) -> Option<ChildStdout> {
        self.child.stdout.take()
    }

    /// Its stderr, if piped and not taken yet.
    pub fn take_stderr(&mut self) -> Option<ChildStderr> {
        self.child.stderr.take()
    }

    /// How it ended, once it has been reaped.
    pub fn status(&self) -> Option<ExitStatus> {
        self.status
    }

    /// Reaps it if it has exited, without waiting.
    pub fn try_wait(&mut self) -> std::io::Result<Option<ExitStatus>> {
        if self.status.is_none() {
            self.status = self.child.try_wait()?;
        }
        Ok(self.status)
    }

    /// Waits for it to exit and reaps it.
    pub fn wait(&mut self) -> std::io::Result<ExitStatus> {
        if let Some(status) = self.status {
            return Ok(status);
        }
        let status = self.child.wait()?;
        self.status = Some(status);
        Ok(status)
    }

    /// Sends `signal`, unless it has been reaped.
    pub fn signal(&self, signal: i32) {
        if self.status.is_none() {
            // SAFETY: kill with a pid we spawned and have not reaped (the
            // status is unknown, so the pid cannot have been reused).
            unsafe {
                libc::kill(self.pid() as libc::pid_t, signal);
            }
        }
    }

    /// SIGKILL unless it has exited, then reaps it.
    pub fn kill(&mut self) -> std::io::Result<ExitStatus> {
        if self.try_wait().ok().flatten().is_none() {
            self.signal(libc::SIGKILL);
        }
        self.wait()
    }
}

impl Drop for OwnedChild {
    fn drop(&mut self) {
        if self.status.is_none() {
            self.signal(self.drop_signal);
            let _ = self.wait();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::os::unix::process::ExitStatusExt;

    #[test]
    fn a_dropped_child_is_signalled_and_reaped() {
        let child = OwnedChild::spawn(Command::new("sleep").arg("30"), libc::SIGTERM).unwrap();
        let pid = child.pid() as libc::pid_t;
        drop(child);
        // Reaped: the pid is no child of ours any more.
        // SAFETY: waitpid on a pid with a null status pointer.
        let rc = unsafe { libc::waitpid(pid, std::ptr::null_mut(), libc::WNOHANG) };
        assert_eq!(rc, -1);
    }

    #[test]
    fn kill_reaps_and_keeps_the_status() {
        let mut child = OwnedChild::spawn(Command::new("sleep").arg("30"), libc::SIGTERM).unwrap();
        assert!(child.try_wait().unwrap().is_none());
        let status = child.kill().unwrap();
        assert_eq!(status.signal(), Some(libc::SIGKILL));
        assert_eq!(child.status(), Some(status));
        assert_eq!(child.wait().unwrap(), status);
    }

    #[test]
    fn a_missing_sibling_names_where_it_was_looked_for() {
        match sibling_binary("no-such-binary-of-the-stack") {
            Err(BinaryNotFound::Missing { path, dir }) => {
                assert_eq!(path, dir.join("no-such-binary-of-the-stack"));
            }
            other => panic!("{other:?}"),
        }
    }
}
