//! Real-time set-up of a process: `SCHED_FIFO`, locked memory, CPU
//! affinity, timer slack, and a PM QoS request on `/dev/cpu_dma_latency`.
//!
//! Each step is best effort. A developer machine or a container usually
//! refuses `SCHED_FIFO` and `mlockall`; the stack must still run there
//! (with worse jitter, which the histograms then show), so a refused step
//! becomes a warning in the [`RtReport`], never an error or a panic.

use thread_priority::{
    set_thread_priority_and_policy, thread_native_id, RealtimeThreadSchedulePolicy, ThreadPriority,
    ThreadSchedulePolicy,
};

/// What real-time treatment to ask for. The default asks for nothing.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct RtConfig {
    /// `SCHED_FIFO` priority 1..=99 for the calling thread (threads it
    /// spawns afterwards inherit it); `None` keeps normal scheduling.
    pub priority: Option<u8>,
    /// Lock all current and future memory (`mlockall`) so that the loop
    /// never waits for a page fault served from disk.
    ///
    /// With `MCL_FUTURE` every later mapping counts against the memlock
    /// limit too, including the shared memory of a peer that connects
    /// later (e.g. a restarted publisher): under a finite `ulimit -l` that
    /// mapping can fail. Run with `CAP_IPC_LOCK` or an unlimited memlock
    /// limit when locking memory.
    pub lock_memory: bool,
    /// Pin the calling thread to this CPU.
    pub cpu: Option<usize>,
    /// Hold a PM QoS request on `/dev/cpu_dma_latency` for this many µs
    /// while the process lives: the kernel then keeps idle CPUs out of the
    /// C-states that take longer than that to leave. An idle core's
    /// wake-up, not the code, is most of a blocking hand-off's latency on
    /// an idle machine (cyclictest holds 0 while it measures). The request
    /// covers the whole machine, and ends when the process exits.
    pub cpu_dma_latency_us: Option<u32>,
    /// The calling thread's timer slack, ns (`PR_SET_TIMERSLACK`; threads
    /// and processes it starts afterwards inherit it): how late the kernel
    /// may fire its timers to batch them. A normally scheduled thread has
    /// 50 µs, which shows as a 50-60 µs floor of `clock_nanosleep`
    /// wake-ups; a `SCHED_FIFO` thread has none whatever is asked (the
    /// kernel ignores it for real-time tasks). `None` keeps the slack.
    pub timer_slack_ns: Option<u64>,
}

/// What [`apply_rt`] obtained.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct RtReport {
    /// The thread runs under `SCHED_FIFO` at the requested priority.
    pub fifo_granted: bool,
    /// `mlockall(MCL_CURRENT | MCL_FUTURE)` succeeded.
    pub memory_locked: bool,
    /// The thread is pinned to the requested CPU.
    pub affinity_set: bool,
    /// The PM QoS request held on `/dev/cpu_dma_latency`, µs.
    pub cpu_dma_latency_us: Option<u32>,
    /// The thread's timer slack after the set-up, ns, as the kernel
    /// reports it (0 under `SCHED_FIFO`); `None`: not asked to set it.
    pub timer_slack_ns: Option<u64>,
    /// One line per step that was requested but not obtained, saying how to
    /// obtain it.
    pub warnings: Vec<String>,
}

/// Applies `config` to the calling thread (scheduling, affinity) and the
/// process (memory locking). Call it from the thread that runs the cycle,
/// after opening the ports (they allocate) and before the loop.
pub fn apply_rt(config: &RtConfig) -> RtReport {
    let mut report = RtReport::default();

    if config.lock_memory {
        match lock_memory() {
            Ok(()) => report.memory_locked = true,
            Err(w) => report.warnings.push(w),
        }
    }
    if let Some(cpu) = config.cpu {
        match pin_thread_to_cpu(cpu) {
            Ok(()) => report.affinity_set = true,
            Err(w) => report.warnings.push(w),
        }
    }
    // Before SCHED_FIFO: a real-time thread's slack cannot be set (it
    // has none), a normally scheduled one's can.
    if let Some(ns) = config.timer_slack_ns {
        if let Err(w) = set_timer_slack(ns) {
            report.warnings.push(w);
        }
    }
    if let Some(priority) = config.priority {
        match set_fifo(priority) {
            Ok(()) => report.fifo_granted = true,
            Err(w) => report.warnings.push(w),
        }
    }
    if let Some(us) = config.cpu_dma_latency_us {
        match hold_cpu_dma_latency(us) {
            Ok(()) => report.cpu_dma_latency_us = Some(us),
            Err(w) => report.warnings.push(w),
        }
    }
    if config.timer_slack_ns.is_some() {
        report.timer_slack_ns = timer_slack_ns();
    }
    report
}

/// Sets the calling thread's timer slack to `ns` (at least 1: 0 would
/// mean "back to the default").
fn set_timer_slack(ns: u64) -> Result<(), String> {
    let ns = ns.max(1);
    let value = libc::c_ulong::try_from(ns)
        .map_err(|_| format!("timer slack not set: {ns} ns does not fit the kernel's argument"))?;
    // SAFETY: PR_SET_TIMERSLACK takes an integer argument only.
    let rc = unsafe { libc::prctl(libc::PR_SET_TIMERSLACK, value, 0, 0, 0) };
    if rc != 0 {
        return Err(format!(
            "timer slack not set to {ns} ns: prctl(PR_SET_TIMERSLACK) failed ({}); continuing with the \
             thread's slack (50 µs by default, which delays every timed wake-up of a normally scheduled thread)",
            std::io::Error::last_os_error()
        ));
    }
    Ok(())
}

/// The calling thread's timer slack, ns, as the kernel reports it.
pub fn timer_slack_ns() -> Option<u64> {
    // SAFETY: PR_GET_TIMERSLACK takes no argument and returns the value.
    let rc = unsafe { libc::prctl(libc::PR_GET_TIMERSLACK, 0, 0, 0, 0) };
    u64::try_from(rc).ok()
}

/// The PM QoS device: the kernel honours a request while its file stays
/// open, so the process keeps it open until it exits.
const CPU_DMA_LATENCY: &str = "/dev/cpu_dma_latency";

/// The open request of this process, if any.
static PM_QOS_REQUEST: std::sync::Mutex<Option<std::fs::File>> = std::sync::Mutex::new(None);

/// Writes `us` to `/dev/cpu_dma_latency` as the binary 32-bit value the
/// kernel expects and keeps the file open (a later call replaces the
/// request).
fn hold_cpu_dma_latency(us: u32) -> Result<(), String> {
    use std::io::Write;
    let value = i32::try_from(us).map_err(|_| {
        format!("cpu_dma_latency not held: {us} µs is beyond the kernel's 32-bit signed value")
    })?;
    let mut file = std::fs::OpenOptions::new()
        .write(true)
        .open(CPU_DMA_LATENCY)
        .and_then(|mut f| f.write_all(&value.to_ne_bytes()).map(|()| f))
        .map_err(|e| {
            format!(
                "cpu_dma_latency not held: cannot write {CPU_DMA_LATENCY} ({e}); run as root, or give \
                 the user write access to it (a udev rule), or set realtime.hold_cpu_dma_latency = false; \
                 continuing with the machine's idle states (slower wake-ups from idle)"
            )
        })?;
    file.flush()
        .map_err(|e| format!("cpu_dma_latency not held: {e}"))?;
    *PM_QOS_REQUEST.lock().unwrap_or_else(|p| p.into_inner()) = Some(file);
    Ok(())
}

/// The wake-up latency the kernel keeps to now, µs: the smallest of every
/// process's request on `/dev/cpu_dma_latency` (2000 s when none holds
/// one).
pub fn cpu_dma_latency_in_force() -> std::io::Result<i32> {
    use std::io::Read;
    let mut bytes = [0u8; 4];
    std::fs::File::open(CPU_DMA_LATENCY)?.read_exact(&mut bytes)?;
    Ok(i32::from_ne_bytes(bytes))
}

fn errno() -> i32 {
    std::io::Error::last_os_error().raw_os_error().unwrap_or(0)
}

fn lock_memory() -> Result<(), String> {
    // SAFETY: mlockall takes flags only.
    let rc = unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) };
    if rc != 0 {
        let e = errno();
        return Err(format!(
            "memory not locked: mlockall failed ({}); grant CAP_IPC_LOCK or raise the memlock limit \
             (ulimit -l unlimited, or 'memlock' in /etc/security/limits.conf); continuing with pageable memory",
            std::io::Error::from_raw_os_error(e)
        ));
    }
    prefault_stack();
    Ok(())
}

/// Touches the next 256 KiB of stack so that the pages the loop will use
/// are mapped (and, with `MCL_FUTURE`, locked) now rather than faulted in
/// during the first cycles.
#[inline(never)]
fn prefault_stack() {
    let mut buf = [0u8; 256 * 1024];
    for i in (0..buf.len()).step_by(4096) {
        buf[i] = 1;
    }
    std::hint::black_box(&mut buf);
}

/// Pins the calling thread to `cpu` (`sched_setaffinity`); the error says
/// why not and what to pick instead. Threads it creates later inherit it.
pub fn pin_thread_to_cpu(cpu: usize) -> Result<(), String> {
    let max = libc::CPU_SETSIZE as usize;
    if cpu >= max {
        return Err(format!(
            "affinity not set: CPU {cpu} is beyond the {max} CPUs a cpu set can name; continuing unpinned"
        ));
    }
    // SAFETY: an all-zero cpu_set_t is a valid empty set; CPU_SET stays in
    // bounds as checked above; pid 0 is the calling thread.
    let rc = unsafe {
        let mut set: libc::cpu_set_t = core::mem::zeroed();
        libc::CPU_SET(cpu, &mut set);
        libc::sched_setaffinity(0, core::mem::size_of::<libc::cpu_set_t>(), &set)
    };
    if rc != 0 {
        let e = errno();
        // SAFETY: sysconf has no preconditions.
        let online = unsafe { libc::sysconf(libc::_SC_NPROCESSORS_ONLN) };
        return Err(format!(
            "affinity not set: sched_setaffinity(CPU {cpu}) failed ({}); this machine has {online} online CPUs \
             and the process may be restricted by its cgroup or taskset: pick an allowed CPU; continuing unpinned",
            std::io::Error::from_raw_os_error(e)
        ));
    }
    Ok(())
}

/// Puts the calling thread under `SCHED_IDLE`: it runs only on a CPU no
/// other thread wants, and gives it up as soon as one does. For background
/// work that must never delay the stack (the supervisor's file writing);
/// no privilege is needed. The error says why not.
pub fn run_thread_on_idle_time() -> Result<(), String> {
    use thread_priority::unix::{
        set_thread_priority_and_policy, thread_native_id, NormalThreadSchedulePolicy,
        ThreadSchedulePolicy,
    };
    set_thread_priority_and_policy(
        thread_native_id(),
        thread_priority::ThreadPriority::Min,
        ThreadSchedulePolicy::Normal(NormalThreadSchedulePolicy::Idle),
    )
    .map_err(|e| format!("SCHED_IDLE not set ({e:?}); the thread runs with normal scheduling"))
}

fn set_fifo(priority: u8) -> Result<(), String> {
    if !(1..=99).contains(&priority) {
        return Err(format!(
            "SCHED_FIFO not set: priority {priority} is outside 1..=99; continuing with normal scheduling"
        ));
    }
    let value = priority.try_into().map_err(|e| {
        format!("SCHED_FIFO not set: priority {priority} refused ({e}); continuing with normal scheduling")
    })?;
    set_thread_priority_and_policy(
        thread_native_id(),
        ThreadPriority::Crossplatform(value),
        ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::Fifo),
    )
    .map_err(|e| {
        let hint = match e {
            thread_priority::Error::OS(code) if code == libc::EPERM => {
                "not permitted: grant CAP_SYS_NICE (e.g. setcap cap_sys_nice+ep on the binary) or an rtprio limit \
                 ('rtprio' in /etc/security/limits.conf); in a container also --cap-add=SYS_NICE"
                    .to_owned()
            }
            other => other.to_string(),
        };
        format!(
            "SCHED_FIFO priority {priority} not granted ({hint}); continuing with normal scheduling"
        )
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_cpu_dma_latency_request_is_held_while_the_process_lives() {
        let r = apply_rt(&RtConfig {
            cpu_dma_latency_us: Some(0),
            ..RtConfig::default()
        });
        match r.cpu_dma_latency_us {
            // Held: the kernel keeps to it (or to a smaller one), now.
            Some(0) => assert_eq!(cpu_dma_latency_in_force().unwrap(), 0),
            Some(other) => panic!("held {other} µs, asked for 0"),
            // Refused: said so, with what to do.
            None => {
                assert!(
                    r.warnings.iter().any(|w| w.contains("/dev/cpu_dma_latency")
                        && w.contains("hold_cpu_dma_latency")),
                    "{:?}",
                    r.warnings
                )
            }
        }
    }

    #[test]
    fn timer_slack_is_set_and_reported_for_a_normal_thread() {
        // A thread of its own: the slack must not leak into other tests.
        let (r, read_back) = std::thread::spawn(|| {
            let r = apply_rt(&RtConfig {
                timer_slack_ns: Some(1),
                ..RtConfig::default()
            });
            (r, timer_slack_ns())
        })
        .join()
        .unwrap();
        assert!(r.warnings.is_empty(), "{:?}", r.warnings);
        assert_eq!(r.timer_slack_ns, Some(1));
        assert_eq!(read_back, Some(1));
        // Asked for 0, it is 1: 0 would restore the 50 µs default.
        let r = std::thread::spawn(|| {
            apply_rt(&RtConfig {
                timer_slack_ns: Some(0),
                ..RtConfig::default()
            })
        })
        .join()
        .unwrap();
        assert_eq!(r.timer_slack_ns, Some(1));
    }

    #[test]
    fn nothing_requested_nothing_done() {
        let r = apply_rt(&RtConfig::default());
        assert_eq!(r, RtReport::default());
    }

    #[test]
    fn impossible_requests_warn_instead_of_failing() {
        // Run in a thread of its own: a granted FIFO or pinning must not
        // leak into the other tests' threads.
        let r = std::thread::spawn(|| {
            apply_rt(&RtConfig {
                priority: Some(0),
                lock_memory: false,
                cpu: Some(1 << 20),
                cpu_dma_latency_us: None,
                timer_slack_ns: None,
            })
        })
        .join()
        .unwrap();
        assert!(!r.fifo_granted && !r.affinity_set && !r.memory_locked);
        assert_eq!(r.warnings.len(), 2, "{:?}", r.warnings);
        assert!(r.warnings.iter().any(|w| w.contains("1..=99")));
        assert!(r.warnings.iter().any(|w| w.contains("affinity")));
    }

    #[test]
    fn fifo_request_is_granted_or_explained() {
        let r = std::thread::spawn(|| {
            apply_rt(&RtConfig {
                priority: Some(10),
                lock_memory: false,
                cpu: Some(0),
                cpu_dma_latency_us: None,
                timer_slack_ns: None,
            })
        })
        .join()
        .unwrap();
        // Either outcome is legitimate on a test machine; a refusal must
        // come with a warning that says how to get it.
        assert_eq!(
            r.fifo_granted,
            !r.warnings.iter().any(|w| w.contains("SCHED_FIFO"))
        );
        assert_eq!(
            r.affinity_set,
            !r.warnings.iter().any(|w| w.contains("affinity"))
        );
    }
}
