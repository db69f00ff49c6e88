//! The peer process: finding it, starting it with the file descriptors it
//! needs, collecting what it reports; CPU time.
//!
//! File descriptors (socket ends, eventfds) are created close-on-exec and
//! made inheritable only in the child, between `fork` and `exec`: a second
//! bench running at the same time (tests run in parallel) never inherits
//! them, so a dead peer always shows as end-of-file or a timeout.

use std::io::Read;
use std::os::fd::RawFd;
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Command, ExitStatus, Stdio};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use hand_bus::{cpu_time_s, CpuScope};

use super::BenchError;
use crate::process::OwnedChild;

/// Name of the peer binary.
pub const PEER_BIN: &str = "bench-peer";

/// The peer binary: `explicit` if given, else `bench-peer` beside the
/// current executable (or one directory up, where a test binary in
/// `target/*/deps` finds it).
pub fn find_peer(explicit: Option<&Path>) -> Result<PathBuf, BenchError> {
    if let Some(p) = explicit {
        return if p.is_file() {
            Ok(p.to_path_buf())
        } else {
            Err(BenchError::PeerNotFound {
                path: p.to_path_buf(),
            })
        };
    }
    let exe = std::env::current_exe().map_err(|source| BenchError::Io {
        what: "finding the current executable".into(),
        source,
    })?;
    let dir = exe.parent().unwrap_or(Path::new("."));
    let mut candidates = vec![dir.join(PEER_BIN)];
    if let Some(up) = dir.parent() {
        candidates.push(up.join(PEER_BIN));
    }
    candidates
        .iter()
        .find(|p| p.is_file())
        .cloned()
        .ok_or_else(|| BenchError::PeerNotFound {
            path: candidates[0].clone(),
        })
}

/// CPU time (user + system) of the calling thread, s.
pub fn thread_cpu_s() -> f64 {
    cpu_time_s(CpuScope::Thread)
}

/// CPU time (user + system) of the whole process, s.
pub fn process_cpu_s() -> f64 {
    cpu_time_s(CpuScope::Process)
}

/// A running peer. Dropping it kills it if it still runs (it is our own
/// child, killed by its handle), so an error in the bench never leaves a
/// spinning peer behind.
pub struct Peer {
    case: String,
    child: OwnedChild,
    stdout: Option<JoinHandle<String>>,
    stderr: Option<JoinHandle<String>>,
}

/// What a peer printed, once it exited successfully.
#[derive(Debug, Clone, Default)]
pub struct PeerOutput {
    /// `key=value` lines of its standard output, in order.
    pub lines: Vec<(String, String)>,
    /// Its `cpu_s=` line: CPU time over the recorded part, s.
    pub cpu_s: f64,
    /// Its standard error (warnings).
    pub stderr: String,
}

impl PeerOutput {
    /// Every value of `key`, in order.
    pub fn values<'a>(&'a self, key: &'a str) -> impl Iterator<Item = &'a str> + 'a {
        self.lines
            .iter()
            .filter(move |(k, _)| k == key)
            .map(|(_, v)| v.as_str())
    }
}

fn drain<R: Read + Send + 'static>(r: Option<R>) -> Option<JoinHandle<String>> {
    r.map(|mut r| {
        std::thread::spawn(move || {
            let mut s = String::new();
            let _ = r.read_to_string(&mut s);
            s
        })
    })
}

impl Peer {
    /// Starts `exe args…` for case `case`, making `keep_fds` inheritable in
    /// the child only. Its output is read by two threads, so a chatty peer
    /// never blocks on a full pipe.
    pub fn spawn(
        case: &str,
        exe: &Path,
        args: &[String],
        keep_fds: &[RawFd],
    ) -> Result<Peer, BenchError> {
        let mut cmd = Command::new(exe);
        cmd.args(args)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped());
        let fds = keep_fds.to_vec();
        // SAFETY: between fork and exec only async-signal-safe calls are
        // made (fcntl, prctl, getppid), on memory copied into the closure.
        unsafe {
            cmd.pre_exec(move || {
                for &fd in &fds {
                    let flags = libc::fcntl(fd, libc::F_GETFD);
                    if flags < 0 || libc::fcntl(fd, libc::F_SETFD, flags & !libc::FD_CLOEXEC) < 0 {
                        return Err(std::io::Error::last_os_error());
                    }
                }
                // Die with the bench: a spinning orphan would skew every
                // later measurement on the machine.
                libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL);
                if libc::getppid() == 1 {
                    return Err(std::io::Error::other("the bench exited during start-up"));
                }
                Ok(())
            });
        }
        let mut child =
            OwnedChild::spawn(&mut cmd, libc::SIGKILL).map_err(|e| BenchError::Case {
                case: case.to_owned(),
                detail: format!(
                    "cannot start {} ({e}); build it with `cargo build -p supervisor --bins`",
                    exe.display()
                ),
            })?;
        let stdout = drain(child.take_stdout());
        let stderr = drain(child.take_stderr());
        Ok(Peer {
            case: case.to_owned(),
            child,
            stdout,
            stderr,
        })
    }

    /// `Some(status)` when the peer has exited.
    pub fn exited(&mut self) -> Option<ExitStatus> {
        self.child.try_wait().ok().flatten()
    }

    /// An error describing why the case failed with `detail`, with the
    /// peer's state and standard error (the peer is killed first if it
    /// still runs).
    pub fn failure(mut self, detail: String) -> BenchError {
        let status = self.exited();
        let _ = self.child.kill();
        let stderr = self
            .stderr
            .take()
            .and_then(|h| h.join().ok())
            .unwrap_or_default();
        let peer = match status {
            Some(s) => format!("the peer exited ({s})"),
            None => "the peer was still running and was stopped".to_owned(),
        };
        let tail = stderr.trim();
        BenchError::Case {
            case: self.case.clone(),
            detail: if tail.is_empty() {
                format!("{detail}; {peer}")
            } else {
                format!("{detail}; {peer}; its stderr: {tail}")
            },
        }
    }

    /// Waits up to `timeout` for the peer to exit, then parses its output;
    /// an error if it fails, hangs or reports no `cpu_s`.
    pub fn finish(mut self, timeout: Duration) -> Result<PeerOutput, BenchError> {
        let start = Instant::now();
        let status = loop {
            if let Some(s) = self.exited() {
                break s;
            }
            if start.elapsed() > timeout {
                return Err(self.failure(format!(
                    "the peer did not exit within {:.0} s after the last message",
                    timeout.as_secs_f64()
                )));
            }
            std::thread::sleep(Duration::from_millis(2));
        };
        let stdout = self
            .stdout
            .take()
            .and_then(|h| h.join().ok())
            .unwrap_or_default();
        let stderr = self
            .stderr
            .take()
            .and_then(|h| h.join().ok())
            .unwrap_or_default();
        if !status.success() {
            return Err(BenchError::Case {
                case: self.case.clone(),
                detail: format!("the peer failed ({status}): {}", stderr.trim()),
            });
        }
        let lines: Vec<(String, String)> = stdout
            .lines()
            .filter_map(|l| l.split_once('='))
            .map(|(k, v)| (k.trim().to_owned(), v.trim().to_owned()))
            .collect();
        let cpu_s = lines
            .iter()
            .find(|(k, _)| k == "cpu_s")
            .and_then(|(_, v)| v.parse().ok())
            .ok_or_else(|| BenchError::Case {
                case: self.case.clone(),
                detail: format!("the peer reported no cpu_s line; its output was: {stdout:?}"),
            })?;
        Ok(PeerOutput {
            lines,
            cpu_s,
            stderr,
        })
    }
}

/// The CPUs the calling thread may run on (`sched_getaffinity`), in
/// ascending order; empty if the kernel does not say.
pub fn allowed_cpus() -> Vec<usize> {
    match thread_affinity() {
        // SAFETY: CPU_ISSET reads the set only, below CPU_SETSIZE.
        Ok(set) => (0..libc::CPU_SETSIZE as usize)
            .filter(|&c| unsafe { libc::CPU_ISSET(c, &set) })
            .collect(),
        Err(_) => Vec::new(),
    }
}

/// The CPU the calling thread runs on now (`sched_getcpu`).
pub fn current_cpu() -> Option<usize> {
    // SAFETY: sched_getcpu takes no argument.
    usize::try_from(unsafe { libc::sched_getcpu() }).ok()
}

fn thread_affinity() -> std::io::Result<libc::cpu_set_t> {
    // SAFETY: an all-zero cpu_set_t is the empty set; the kernel writes at
    // most its size.
    let mut set: libc::cpu_set_t = unsafe { core::mem::zeroed() };
    // SAFETY: `set` is writable and its size is passed.
    let rc = unsafe { libc::sched_getaffinity(0, core::mem::size_of_val(&set), &mut set) };
    if rc == 0 {
        Ok(set)
    } else {
        Err(std::io::Error::last_os_error())
    }
}

fn set_thread_affinity(set: &libc::cpu_set_t) -> std::io::Result<()> {
    // SAFETY: `set` is a valid cpu_set_t of the size passed.
    let rc = unsafe { libc::sched_setaffinity(0, core::mem::size_of_val(set), set) };
    if rc == 0 {
        Ok(())
    } else {
        Err(std::io::Error::last_os_error())
    }
}

/// Pins the calling thread to `cpu` for good (the peer, at its start;
/// every thread it creates later inherits it).
pub fn pin_thread(cpu: usize) -> std::io::Result<()> {
    hand_bus::pin_thread_to_cpu(cpu).map_err(std::io::Error::other)
}

/// The calling thread pinned to one CPU until this is dropped, which
/// gives it back the CPUs it had (the bench's thread, for one pinned
/// round trip; the cases after it run where the kernel puts them).
pub struct ThreadPin {
    previous: libc::cpu_set_t,
}

impl ThreadPin {
    /// Pins the calling thread to `cpu`.
    pub fn to(cpu: usize) -> std::io::Result<ThreadPin> {
        let previous = thread_affinity()?;
        pin_thread(cpu)?;
        Ok(ThreadPin { previous })
    }
}

impl Drop for ThreadPin {
    fn drop(&mut self) {
        if let Err(e) = set_thread_affinity(&self.previous) {
            eprintln!(
                "supervisor bench: the bench thread stays pinned ({e}); later cases run on one CPU"
            );
        }
    }
}
