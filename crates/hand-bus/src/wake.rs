//! The blocking hand-off: a futex on a sequence word in a small shared
//! segment per topic, beside the topic's iceoryx2 publish-subscribe service
//! (the data stays in iceoryx2's zero-copy samples; only the wake-up moves).
//!
//! # Why a futex, and why this protocol
//!
//! iceoryx2 0.10's event (a Unix datagram socket) costs seven system calls
//! per timed wait and a socket wake-up; a futex wake is one system call on
//! each side, the kernel's cheapest cross-process wake-up. The protocol is
//! the futex's own, so no notification can fall between a check and the
//! sleep:
//!
//! - the publisher sends the sample, then increments `seq`, then wakes the
//!   waiters if `waiters` is not zero;
//! - the subscriber reads `seq`, checks its buffer, and sleeps only if
//!   `seq` still holds what it read (`FUTEX_WAIT` compares and sleeps
//!   atomically in the kernel). A sample sent after the read changed `seq`,
//!   so the wait returns at once; a sample sent before it is found by the
//!   check, because the increment comes after the send.
//! - `waiters` spares the publisher the wake system call when nobody
//!   sleeps: the waiter increments it before the futex wait, the publisher
//!   reads it after its increment of `seq` (both sequentially consistent),
//!   so either the publisher sees the waiter or the waiter's futex wait
//!   sees the new `seq`.
//!
//! # The segment's lifetime
//!
//! The segment is a file in `/dev/shm` named after the service
//! ([`segment_name`]). Every port that uses it holds a shared `flock` on
//! it for as long as it lives; the kernel drops the lock when the process
//! ends, however it ends. Whoever gets the lock exclusively (a port being
//! dropped, or [`remove_stale_segments`] at start) knows nobody else uses it
//! and unlinks it while holding that lock; a port opening the file at that
//! moment gets its shared lock only after the unlink, sees the file
//! unlinked (link count 0) and opens a fresh one. So all live ports of a
//! topic always share one word.

use std::fs::{File, OpenOptions};
use std::io;
use std::os::fd::AsRawFd;
use std::os::unix::fs::{MetadataExt, OpenOptionsExt};
use std::path::{Path, PathBuf};
use std::ptr::NonNull;
use std::sync::atomic::{AtomicU32, Ordering};

use crate::clock::NS_PER_SEC;

/// Where the segments live: the machine's POSIX shared-memory directory.
pub(crate) const SEGMENT_DIR: &str = "/dev/shm";

/// The prefix of every segment's file name; the number is the layout of
/// [`WakeState`] (a build with another layout uses other files).
pub(crate) const SEGMENT_PREFIX: &str = "hand-bus-wake-v1.";

/// The file name of the segment of service `service` (`<instance>/<process>/<topic>`:
/// the instance never holds a `.`, so the name maps back one to one).
pub(crate) fn segment_name(service: &str) -> String {
    format!("{SEGMENT_PREFIX}{}", service.replace('/', "."))
}

/// Where the wake-up segment of service `service` lives (for tools and
/// tests that check what a run leaves behind).
pub fn segment_path(service: &str) -> PathBuf {
    Path::new(SEGMENT_DIR).join(segment_name(service))
}

/// The shared words. Zero-filled by `ftruncate` when the file is created,
/// which is the valid initial state.
#[repr(C, align(64))]
struct WakeState {
    /// Incremented once per sample published, after the sample was sent.
    seq: AtomicU32,
    /// Subscribers inside a futex wait on `seq` right now.
    waiters: AtomicU32,
}

const SEGMENT_BYTES: usize = core::mem::size_of::<WakeState>();

/// How a [`WakeWord::wait`] ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Wake {
    /// Woken, or the word had already changed: check the buffer again.
    Changed,
    /// The deadline passed.
    TimedOut,
    /// A signal interrupted the wait.
    Interrupted,
}

/// One topic's sequence word, mapped into this process.
pub(crate) struct WakeWord {
    state: NonNull<WakeState>,
    file: File,
    path: PathBuf,
}

// SAFETY: the mapping belongs to the WakeWord alone and is reached only
// through atomics, which any thread (and process) may use at once.
unsafe impl Send for WakeWord {}
// SAFETY: as above; `&WakeWord` offers atomic operations only.
unsafe impl Sync for WakeWord {}

impl core::fmt::Debug for WakeWord {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("WakeWord")
            .field("path", &self.path)
            .finish_non_exhaustive()
    }
}

impl WakeWord {
    /// Opens (or creates) the segment of `service` in [`SEGMENT_DIR`].
    pub(crate) fn open(service: &str) -> io::Result<Self> {
        Self::open_at(&segment_path(service))
    }

    /// Opens (or creates) the segment at `path`, holding a shared lock on
    /// it; retries while another process unlinks the file it found.
    pub(crate) fn open_at(path: &Path) -> io::Result<Self> {
        loop {
            let file = OpenOptions::new()
                .read(true)
                .write(true)
                .create(true)
                .mode(0o600)
                .custom_flags(libc::O_NOFOLLOW | libc::O_CLOEXEC)
                .open(path)?;
            file.lock_shared()?;
            if file.metadata()?.nlink() == 0 {
                // Unlinked by its last user between our open and our lock.
                continue;
            }
            if file.metadata()?.len() < SEGMENT_BYTES as u64 {
                // Only grows a new file (zero-filled); never shrinks one.
                file.set_len(SEGMENT_BYTES as u64)?;
            }
            let state = map(&file)?;
            return Ok(Self {
                state,
                file,
                path: path.to_owned(),
            });
        }
    }

    fn state(&self) -> &WakeState {
        // SAFETY: `state` maps SEGMENT_BYTES of the file, shared and
        // writable, for as long as `self` lives; WakeState is two atomics,
        // valid for any bit pattern and shared through atomic operations
        // only.
        unsafe { self.state.as_ref() }
    }

    /// The sequence word now; read it before checking the buffer and pass
    /// it to [`wait`](Self::wait).
    pub(crate) fn sequence(&self) -> u32 {
        self.state().seq.load(Ordering::SeqCst)
    }

    /// Call after a sample was sent: advances the word and wakes every
    /// waiter (a system call only when one sleeps).
    pub(crate) fn notify(&self) -> io::Result<()> {
        let s = self.state();
        s.seq.fetch_add(1, Ordering::SeqCst);
        if s.waiters.load(Ordering::SeqCst) > 0 {
            futex_wake_all(&s.seq)?;
        }
        Ok(())
    }

    /// Sleeps until the word differs from `seen`, a notification, or the
    /// monotonic clock reaches `deadline_ns`. Returns at once when the word
    /// already differs. May return [`Wake::Changed`] spuriously.
    pub(crate) fn wait(&self, seen: u32, deadline_ns: u64) -> io::Result<Wake> {
        let s = self.state();
        s.waiters.fetch_add(1, Ordering::SeqCst);
        let r = futex_wait_until(&s.seq, seen, deadline_ns);
        s.waiters.fetch_sub(1, Ordering::SeqCst);
        r
    }
}

impl Drop for WakeWord {
    fn drop(&mut self) {
        // SAFETY: unmaps exactly the mapping made in `map`; no reference
        // into it outlives `self`.
        unsafe { libc::munmap(self.state.as_ptr().cast(), SEGMENT_BYTES) };
        // The last user removes the file (see the module docs); a failed
        // attempt means another port still holds it.
        if self.file.try_lock().is_ok() {
            let _ = std::fs::remove_file(&self.path);
        }
    }
}

fn map(file: &File) -> io::Result<NonNull<WakeState>> {
    // SAFETY: maps SEGMENT_BYTES (the file is at least that long) of a
    // descriptor we hold, shared, readable and writable; the result is
    // checked against MAP_FAILED. Page alignment exceeds WakeState's.
    let p = unsafe {
        libc::mmap(
            core::ptr::null_mut(),
            SEGMENT_BYTES,
            libc::PROT_READ | libc::PROT_WRITE,
            libc::MAP_SHARED,
            file.as_raw_fd(),
            0,
        )
    };
    if p == libc::MAP_FAILED {
        return Err(io::Error::last_os_error());
    }
    NonNull::new(p.cast()).ok_or_else(|| io::Error::other("mmap returned null"))
}

/// `FUTEX_WAIT_BITSET` (shared, not private: the word is in a file mapped
/// by several processes) with an absolute `CLOCK_MONOTONIC` deadline, so a
/// retried wait never stretches the timeout.
fn futex_wait_until(word: &AtomicU32, expected: u32, deadline_ns: u64) -> io::Result<Wake> {
    let deadline = libc::timespec {
        tv_sec: (deadline_ns / NS_PER_SEC) as libc::time_t,
        tv_nsec: (deadline_ns % NS_PER_SEC) as libc::c_long,
    };
    // SAFETY: `word` is a valid, aligned u32 for the whole call; the
    // timespec is valid; FUTEX_WAIT_BITSET reads the word and the timeout
    // only, and ignores the second address.
    let r = unsafe {
        libc::syscall(
            libc::SYS_futex,
            word.as_ptr(),
            libc::FUTEX_WAIT_BITSET,
            expected,
            &deadline as *const libc::timespec,
            core::ptr::null::<u32>(),
            libc::FUTEX_BITSET_MATCH_ANY,
        )
    };
    if r == 0 {
        return Ok(Wake::Changed);
    }
    let e = io::Error::last_os_error();
    match e.raw_os_error() {
        Some(libc::EAGAIN) => Ok(Wake::Changed),
        Some(libc::ETIMEDOUT) => Ok(Wake::TimedOut),
        Some(libc::EINTR) => Ok(Wake::Interrupted),
        _ => Err(e),
    }
}

fn futex_wake_all(word: &AtomicU32) -> io::Result<()> {
    // SAFETY: `word` is a valid, aligned u32; FUTEX_WAKE reads no memory.
    let r = unsafe {
        libc::syscall(
            libc::SYS_futex,
            word.as_ptr(),
            libc::FUTEX_WAKE,
            i32::MAX,
            core::ptr::null::<libc::timespec>(),
            core::ptr::null::<u32>(),
            0u32,
        )
    };
    if r < 0 {
        Err(io::Error::last_os_error())
    } else {
        Ok(())
    }
}

/// What [`remove_stale_segments`] did.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub(crate) struct SegmentSweep {
    /// Segments no process held, removed.
    pub removed: usize,
    /// Segments in use (left alone).
    pub in_use: usize,
}

/// Removes the wake segments in `dir` that no live process holds (left by
/// processes killed before their ports were dropped). Safe while stacks
/// run: a held segment is never touched.
pub(crate) fn remove_stale_segments(dir: &Path) -> io::Result<SegmentSweep> {
    let mut sweep = SegmentSweep::default();
    for entry in std::fs::read_dir(dir)? {
        let entry = entry?;
        let name = entry.file_name();
        if !name.to_string_lossy().starts_with(SEGMENT_PREFIX) {
            continue;
        }
        let Ok(file) = OpenOptions::new()
            .read(true)
            .custom_flags(libc::O_NOFOLLOW | libc::O_CLOEXEC)
            .open(entry.path())
        else {
            // Gone already, or another user's: not ours to remove.
            continue;
        };
        if file.try_lock().is_ok() {
            if std::fs::remove_file(entry.path()).is_ok() {
                sweep.removed += 1;
            }
        } else {
            sweep.in_use += 1;
        }
    }
    Ok(sweep)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::clock::monotonic_ns;
    use std::sync::Arc;
    use std::time::Duration;

    fn temp_segment(tag: &str) -> PathBuf {
        std::env::temp_dir().join(format!("{SEGMENT_PREFIX}test-{}-{tag}", std::process::id()))
    }

    /// Generous: reached only when a wake-up is lost.
    const PATIENCE_NS: u64 = 10 * NS_PER_SEC;

    #[test]
    fn a_waiter_is_woken_by_a_notifier_in_another_thread() {
        let path = temp_segment("thread");
        let waiter = Arc::new(WakeWord::open_at(&path).unwrap());
        let notifier = WakeWord::open_at(&path).unwrap();
        const ROUNDS: u32 = 200;
        let w = waiter.clone();
        // Read before the notifier starts, so every increment is counted.
        let mut seen = waiter.sequence();
        let t = std::thread::spawn(move || {
            let mut wakes = 0;
            while wakes < ROUNDS {
                match w.wait(seen, monotonic_ns() + PATIENCE_NS).unwrap() {
                    Wake::Changed => {
                        let now = w.sequence();
                        wakes += now.wrapping_sub(seen);
                        seen = now;
                    }
                    other => panic!("after {wakes} wake-ups: {other:?}"),
                }
            }
            wakes
        });
        for _ in 0..ROUNDS {
            notifier.notify().unwrap();
            std::thread::sleep(Duration::from_micros(50));
        }
        assert_eq!(t.join().unwrap(), ROUNDS);
        assert_eq!(notifier.sequence(), ROUNDS);
    }

    #[test]
    fn a_notify_before_the_wait_is_not_lost() {
        let path = temp_segment("before");
        let word = WakeWord::open_at(&path).unwrap();
        let other = WakeWord::open_at(&path).unwrap();
        let seen = word.sequence();
        other.notify().unwrap();
        // The deadline is far: only the changed word can end this wait.
        let before = monotonic_ns();
        assert_eq!(
            word.wait(seen, before + PATIENCE_NS).unwrap(),
            Wake::Changed
        );
        assert_eq!(word.sequence(), seen + 1);
    }

    #[test]
    fn a_wait_without_a_notify_times_out() {
        let path = temp_segment("timeout");
        let word = WakeWord::open_at(&path).unwrap();
        let seen = word.sequence();
        let deadline = monotonic_ns() + 2_000_000;
        assert_eq!(word.wait(seen, deadline).unwrap(), Wake::TimedOut);
        assert!(monotonic_ns() >= deadline, "returned before its deadline");
        // A deadline already past times out at once, without sleeping.
        assert_eq!(word.wait(seen, 0).unwrap(), Wake::TimedOut);
        assert_eq!(word.sequence(), seen);
    }

    #[test]
    fn the_last_user_removes_the_segment_and_a_held_one_survives_the_sweep() {
        let dir = std::env::temp_dir().join(format!("hand-bus-wake-sweep-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let held = dir.join(format!("{SEGMENT_PREFIX}held"));
        let stale = dir.join(format!("{SEGMENT_PREFIX}stale"));
        std::fs::write(&stale, [0u8; SEGMENT_BYTES]).unwrap();
        std::fs::write(dir.join("unrelated"), b"x").unwrap();

        let a = WakeWord::open_at(&held).unwrap();
        let b = WakeWord::open_at(&held).unwrap();
        let sweep = remove_stale_segments(&dir).unwrap();
        assert_eq!(
            sweep,
            SegmentSweep {
                removed: 1,
                in_use: 1
            }
        );
        assert!(!stale.exists() && held.exists() && dir.join("unrelated").exists());

        a.notify().unwrap();
        drop(a);
        assert!(held.exists(), "b still uses it");
        assert_eq!(b.sequence(), 1, "both ports shared one word");
        drop(b);
        assert!(!held.exists(), "the last user removed it");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn service_names_map_to_one_flat_file_name() {
        assert_eq!(
            segment_name("hand/plant/state"),
            format!("{SEGMENT_PREFIX}hand.plant.state")
        );
    }
}
