//! The monotonic clock shared by every process.
//!
//! All processes read `CLOCK_MONOTONIC`, a single system-wide clock that
//! never jumps (unlike the wall clock), so time stamps taken in different
//! processes can be subtracted directly.

/// Nanoseconds per second.
pub const NS_PER_SEC: u64 = 1_000_000_000;

/// Now, in nanoseconds of `CLOCK_MONOTONIC`.
///
/// Goes through the vDSO on Linux: no system call, no allocation, safe in a
/// real-time loop.
pub fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec; CLOCK_MONOTONIC always
    // exists on Linux, so the call cannot fail.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    debug_assert_eq!(rc, 0, "clock_gettime(CLOCK_MONOTONIC) failed");
    ts.tv_sec as u64 * NS_PER_SEC + ts.tv_nsec as u64
}

/// Sleeps until `CLOCK_MONOTONIC` reaches `deadline_ns` (returns at once if
/// it has passed).
///
/// Uses `clock_nanosleep(TIMER_ABSTIME)`: an absolute deadline does not
/// drift by the time spent computing the sleep, and a signal (EINTR) simply
/// resumes the sleep to the same deadline.
pub fn sleep_until_ns(deadline_ns: u64) {
    let ts = libc::timespec {
        tv_sec: (deadline_ns / NS_PER_SEC) as libc::time_t,
        tv_nsec: (deadline_ns % NS_PER_SEC) as libc::c_long,
    };
    loop {
        // SAFETY: `ts` is a valid timespec; with TIMER_ABSTIME the remaining
        // time pointer may be null.
        let rc = unsafe {
            libc::clock_nanosleep(
                libc::CLOCK_MONOTONIC,
                libc::TIMER_ABSTIME,
                &ts,
                core::ptr::null_mut(),
            )
        };
        // clock_nanosleep returns the error number instead of setting errno.
        if rc != libc::EINTR {
            debug_assert_eq!(rc, 0, "clock_nanosleep failed with {rc}");
            return;
        }
    }
}

/// Whose CPU time [`cpu_time_ns`] reads.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CpuScope {
    /// Every thread of this process.
    Process,
    /// The children of this process that have exited and been waited for.
    Children,
    /// The calling thread only.
    Thread,
}

/// CPU time (user + system) of `scope` so far, ns; 0 if the kernel does
/// not say.
pub fn cpu_time_ns(scope: CpuScope) -> u64 {
    let who = match scope {
        CpuScope::Process => libc::RUSAGE_SELF,
        CpuScope::Children => libc::RUSAGE_CHILDREN,
        CpuScope::Thread => libc::RUSAGE_THREAD,
    };
    // SAFETY: an all-zero rusage is valid; getrusage only writes it.
    let mut ru: libc::rusage = unsafe { core::mem::zeroed() };
    // SAFETY: `ru` is a valid, writable rusage.
    if unsafe { libc::getrusage(who, &mut ru) } != 0 {
        return 0;
    }
    let ns = |t: libc::timeval| t.tv_sec as u64 * NS_PER_SEC + t.tv_usec as u64 * 1_000;
    ns(ru.ru_utime) + ns(ru.ru_stime)
}

/// [`cpu_time_ns`] in seconds.
pub fn cpu_time_s(scope: CpuScope) -> f64 {
    cpu_time_ns(scope) as f64 * 1e-9
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn monotonic_never_goes_back() {
        let mut prev = monotonic_ns();
        assert!(prev > 0);
        for _ in 0..1000 {
            let now = monotonic_ns();
            assert!(now >= prev);
            prev = now;
        }
    }

    #[test]
    fn sleep_until_returns_not_before_the_deadline() {
        // Only a lower bound: this machine is noisy, the upper bound is not ours.
        let deadline = monotonic_ns() + 2_000_000;
        sleep_until_ns(deadline);
        assert!(monotonic_ns() >= deadline);
        // A deadline in the past returns at once (does not hang).
        sleep_until_ns(1);
    }

    #[test]
    fn cpu_time_never_goes_back() {
        for scope in [CpuScope::Process, CpuScope::Thread] {
            let before = cpu_time_ns(scope);
            let mut x = 0u64;
            for i in 0..1_000_000u64 {
                x = std::hint::black_box(x.wrapping_mul(31).wrapping_add(i));
            }
            let after = cpu_time_ns(scope);
            assert!(
                after >= before && after > 0,
                "{scope:?}: {before} -> {after}"
            );
        }
    }
}
