//! The checks of `supervisor doctor`, each a pure function over what the
//! kernel says (file contents, limits, capabilities), so that each verdict
//! is tested with sample contents.

use super::Finding;

/// The priority the stack's plant asks for by default (`[realtime]
/// plant_priority`).
pub const STACK_PRIORITY: u64 = 50;
/// The priority `supervisor bench` runs its cycles at (cyclictest's `-p80`).
pub const BENCH_PRIORITY: u64 = 80;
/// A memlock limit below this cannot hold a child's `mlockall`: its binary,
/// the 1 MiB allocation pool, and every iceoryx2 shared-memory segment it
/// maps (`MCL_FUTURE` counts later mappings too).
pub const MEMLOCK_ENOUGH_BYTES: u64 = 1 << 30;

/// `CAP_IPC_LOCK`: mlock beyond the memlock limit.
const CAP_IPC_LOCK: u32 = 14;
/// `CAP_SYS_NICE`: real-time scheduling beyond the rtprio limit.
const CAP_SYS_NICE: u32 = 23;

/// A resource limit: soft and hard values, `u64::MAX` for unlimited.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Limit {
    /// The value in force.
    pub soft: u64,
    /// The most the user may raise it to.
    pub hard: u64,
}

/// Whether this process may write `/dev/cpu_dma_latency`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum DeviceAccess {
    /// It may.
    Writable,
    /// It exists and may not be written: the system's reason.
    Refused(String),
    /// No such device (a kernel without PM QoS).
    Missing,
}

fn has_cap(cap_eff: Option<u64>, cap: u32) -> bool {
    cap_eff.is_some_and(|c| c & (1u64 << cap) != 0)
}

fn limit_text(v: u64) -> String {
    if v == u64::MAX {
        "unlimited".into()
    } else {
        v.to_string()
    }
}

/// The current mode of a `PREEMPT_DYNAMIC` kernel from
/// `/sys/kernel/debug/sched/preempt` (`none voluntary (full) lazy`): the
/// word in parentheses.
pub fn preempt_mode(text: &str) -> Option<&str> {
    text.split_whitespace()
        .find_map(|w| w.strip_prefix('(').and_then(|w| w.strip_suffix(')')))
}

/// The preemption model from `uname -v` (`/proc/sys/kernel/version`),
/// `/sys/kernel/realtime` and, on a `PREEMPT_DYNAMIC` kernel, its mode.
pub fn preemption(version: &str, realtime: Option<&str>, mode_text: Option<&str>) -> Finding {
    const CHECK: &str = "preemption";
    const RT: &str =
        "boot a PREEMPT_RT kernel (Debian: apt install linux-image-rt-amd64; mainline \
                      since 6.12 with CONFIG_PREEMPT_RT) for bounded kernel latencies";
    let words: Vec<&str> = version.split_whitespace().collect();
    if realtime.is_some_and(|r| r.trim() == "1") || words.contains(&"PREEMPT_RT") {
        return Finding::fine(CHECK, "PREEMPT_RT kernel (fully preemptible)");
    }
    if words.contains(&"PREEMPT_DYNAMIC") {
        return match mode_text.and_then(preempt_mode) {
            Some("none") => Finding::blocks(
                CHECK,
                "PREEMPT_DYNAMIC in mode none: the kernel is never preempted, a system call can hold a CPU for milliseconds",
                format!("boot with preempt=full; or {RT}"),
            ),
            Some(mode @ ("voluntary" | "lazy")) => Finding::degrades(
                CHECK,
                format!("PREEMPT_DYNAMIC in mode {mode}: kernel code runs to its next preemption point"),
                format!("boot with preempt=full; or {RT}"),
            ),
            Some(mode) => Finding::degrades(
                CHECK,
                format!("PREEMPT_DYNAMIC in mode {mode}: preemptible, but not a real-time kernel"),
                RT,
            ),
            None => Finding::degrades(
                CHECK,
                "PREEMPT_DYNAMIC, mode not readable (/sys/kernel/debug/sched/preempt: debugfs not mounted or not permitted)",
                format!("mount -t debugfs none /sys/kernel/debug to read the mode; boot with preempt=full to be sure of it; or {RT}"),
            ),
        };
    }
    if words.contains(&"PREEMPT") {
        return Finding::degrades(
            CHECK,
            "PREEMPT (fully preemptible, not a real-time kernel)",
            RT,
        );
    }
    Finding::degrades(
        CHECK,
        "neither PREEMPT nor PREEMPT_RT in the kernel version: PREEMPT_NONE or PREEMPT_VOLUNTARY",
        RT,
    )
}

/// `RLIMIT_RTPRIO` (with `CAP_SYS_NICE`, which bypasses it): may the stack
/// have SCHED_FIFO at its priorities?
pub fn rtprio(limit: Limit, cap_eff: Option<u64>) -> Finding {
    const CHECK: &str = "rtprio";
    const CHANGE: &str = "add '<user> - rtprio 99' to /etc/security/limits.conf (log in again), or grant \
                          CAP_SYS_NICE (setcap cap_sys_nice+ep on the binaries; in a container --cap-add=SYS_NICE)";
    let text = format!(
        "RLIMIT_RTPRIO {} (hard {})",
        limit_text(limit.soft),
        limit_text(limit.hard)
    );
    if has_cap(cap_eff, CAP_SYS_NICE) {
        return Finding::fine(
            CHECK,
            format!("{text}, CAP_SYS_NICE held: any SCHED_FIFO priority"),
        );
    }
    if limit.soft >= BENCH_PRIORITY {
        Finding::fine(
            CHECK,
            format!("{text}: SCHED_FIFO up to {}", limit_text(limit.soft)),
        )
    } else if limit.soft >= STACK_PRIORITY {
        Finding::degrades(
            CHECK,
            format!("{text}: the stack's default priorities fit, the bench's FIFO {BENCH_PRIORITY} does not"),
            CHANGE,
        )
    } else {
        Finding::blocks(
            CHECK,
            format!("{text}, no CAP_SYS_NICE: SCHED_FIFO {STACK_PRIORITY} (the plant's) is refused, the stack runs with normal scheduling"),
            CHANGE,
        )
    }
}

/// `RLIMIT_MEMLOCK` (with `CAP_IPC_LOCK`, which bypasses it): may the
/// stack lock its memory?
pub fn memlock(limit: Limit, cap_eff: Option<u64>) -> Finding {
    const CHECK: &str = "memlock";
    const CHANGE: &str =
        "add '<user> - memlock unlimited' to /etc/security/limits.conf (log in again; \
                          ulimit -l unlimited), or grant CAP_IPC_LOCK";
    let text = format!(
        "RLIMIT_MEMLOCK {} bytes (hard {})",
        limit_text(limit.soft),
        limit_text(limit.hard)
    );
    if has_cap(cap_eff, CAP_IPC_LOCK) {
        Finding::fine(
            CHECK,
            format!("{text}, CAP_IPC_LOCK held: no limit applies"),
        )
    } else if limit.soft == u64::MAX {
        Finding::fine(CHECK, text)
    } else if limit.soft >= MEMLOCK_ENOUGH_BYTES {
        Finding::degrades(
            CHECK,
            format!("{text}: a peer's shared memory mapped later counts against it (MCL_FUTURE) and may fail"),
            CHANGE,
        )
    } else {
        Finding::blocks(
            CHECK,
            format!("{text}, no CAP_IPC_LOCK: mlockall of a stack process (binary, pool, iceoryx2 shared memory) fails, its pages can be faulted out"),
            CHANGE,
        )
    }
}

/// Access to `/dev/cpu_dma_latency`, where the stack holds its PM QoS
/// request.
pub fn cpu_dma_latency(access: &DeviceAccess) -> Finding {
    const CHECK: &str = "cpu_dma_latency";
    match access {
        DeviceAccess::Writable => Finding::fine(
            CHECK,
            "/dev/cpu_dma_latency writable: each process holds its PM QoS request (realtime.hold_cpu_dma_latency)",
        ),
        DeviceAccess::Refused(e) => Finding::degrades(
            CHECK,
            format!("/dev/cpu_dma_latency not writable ({e}): idle CPUs may sleep deeply, blocked processes wake late"),
            "a udev rule: KERNEL==\"cpu_dma_latency\", GROUP=\"realtime\", MODE=\"0660\" (and the user in that group), or run as root",
        ),
        DeviceAccess::Missing => Finding::degrades(
            CHECK,
            "no /dev/cpu_dma_latency (a kernel without PM QoS)",
            "a kernel with CONFIG_CPU_IDLE's PM QoS, or boot with processor.max_cstate=1 idle=poll",
        ),
    }
}

/// The CPUs named by a kernel CPU list (`0-3,8,10-11`); an unparsable part
/// is skipped.
pub fn parse_cpu_list(text: &str) -> Vec<u32> {
    let mut cpus = Vec::new();
    for part in text.trim().split(',').filter(|p| !p.is_empty()) {
        match part.split_once('-') {
            Some((a, b)) => {
                if let (Ok(a), Ok(b)) = (a.trim().parse::<u32>(), b.trim().parse::<u32>()) {
                    cpus.extend(a..=b);
                }
            }
            None => cpus.extend(part.trim().parse::<u32>().ok()),
        }
    }
    cpus
}

/// The value of `name=` on the kernel command line.
pub fn cmdline_param<'a>(cmdline: &'a str, name: &str) -> Option<&'a str> {
    cmdline
        .split_whitespace()
        .take_while(|w| *w != "--")
        .find_map(|w| w.strip_prefix(name)?.strip_prefix('='))
}

/// Isolated CPUs (`/sys/devices/system/cpu/isolated`) and `nohz_full`
/// (`/proc/cmdline`); `online` (`/sys/devices/system/cpu/online`) names
/// the CPU to suggest isolating: the last one, leaving CPU 0 to the rest.
pub fn isolation(isolated: Option<&str>, cmdline: &str, online: Option<&str>) -> Finding {
    const CHECK: &str = "isolation";
    let cpus = isolated.map(parse_cpu_list).unwrap_or_default();
    let nohz = cmdline_param(cmdline, "nohz_full");
    if cpus.is_empty() {
        let last = online
            .map(parse_cpu_list)
            .and_then(|c| c.into_iter().max())
            .filter(|&c| c > 0);
        let change = match last {
            Some(c) => format!(
                "boot with isolcpus={c} nohz_full={c} rcu_nocbs={c} irqaffinity=0 and pin the loop there: \
                 [realtime] plant_cpu = {c}, controller_cpu = {c}"
            ),
            None => "a machine with a second CPU to isolate (isolcpus=, nohz_full=, rcu_nocbs=)".into(),
        };
        return Finding::degrades(
            CHECK,
            "no isolated CPUs: every CPU runs other tasks, interrupts and timer ticks",
            change,
        );
    }
    let found = format!("isolated CPUs {cpus:?}");
    match nohz {
        Some(n) => Finding::fine(CHECK, format!("{found}, nohz_full={n}")),
        None => Finding::degrades(
            CHECK,
            format!("{found}, no nohz_full: the isolated CPUs still take the scheduler tick"),
            format!(
                "add nohz_full={} rcu_nocbs={} to the kernel command line",
                isolated.unwrap_or("").trim(),
                isolated.unwrap_or("").trim()
            ),
        ),
    }
}

/// The CPU frequency governors, one per CPU that has cpufreq.
pub fn governor(governors: &[String]) -> Finding {
    const CHECK: &str = "governor";
    if governors.is_empty() {
        return Finding::fine(
            CHECK,
            "no cpufreq driver: the frequency is fixed or the host's (in a VM)",
        );
    }
    let mut others: Vec<&str> = governors
        .iter()
        .map(|g| g.trim())
        .filter(|g| *g != "performance")
        .collect();
    others.sort_unstable();
    others.dedup();
    if others.is_empty() {
        Finding::fine(CHECK, "every CPU's governor is performance")
    } else {
        Finding::degrades(
            CHECK,
            format!("governor {}: CPUs clock down when idle and wake slowly", others.join(", ")),
            "cpupower frequency-set -g performance (or echo performance | tee /sys/devices/system/cpu/cpu*/cpufreq/scaling_governor)",
        )
    }
}

/// SMT: `/sys/devices/system/cpu/smt/active` and each CPU's
/// `topology/thread_siblings_list`.
pub fn smt(active: Option<&str>, siblings: &[String]) -> Finding {
    const CHECK: &str = "smt";
    let shared: Vec<&str> = siblings
        .iter()
        .map(|s| s.trim())
        .filter(|s| parse_cpu_list(s).len() > 1)
        .collect();
    if active.is_some_and(|a| a.trim() == "1") || !shared.is_empty() {
        let mut lists = shared;
        lists.sort_unstable();
        lists.dedup();
        Finding::degrades(
            CHECK,
            format!("SMT on: sibling CPUs {} share a core, a sibling's work slows the loop", lists.join(" ")),
            "echo off > /sys/devices/system/cpu/smt/control (or boot with nosmt), or keep the real-time CPU's sibling idle",
        )
    } else {
        Finding::fine(CHECK, "no SMT siblings: each CPU is a core of its own")
    }
}

/// The active swap areas in `/proc/swaps` (a header line, then one line
/// per area), as (name, size in KiB).
pub fn swap_areas(swaps: &str) -> Vec<(String, u64)> {
    swaps
        .lines()
        .skip(1)
        .filter_map(|l| {
            let cols: Vec<&str> = l.split_whitespace().collect();
            Some((cols.first()?.to_string(), cols.get(2)?.parse().ok()?))
        })
        .collect()
}

/// Swap, from `/proc/swaps`.
pub fn swap(swaps: Option<&str>) -> Finding {
    const CHECK: &str = "swap";
    let Some(text) = swaps else {
        return Finding::fine(CHECK, "no /proc/swaps: a kernel without swap");
    };
    let areas = swap_areas(text);
    if areas.is_empty() {
        return Finding::fine(CHECK, "no swap areas");
    }
    let kib: u64 = areas.iter().map(|a| a.1).sum();
    Finding::degrades(
        CHECK,
        format!(
            "{} swap area(s), {kib} KiB: locked memory keeps the stack's pages in, but the rest of the machine may stall on swapping",
            areas.len()
        ),
        "swapoff -a (and remove the swap lines from /etc/fstab)",
    )
}

/// Hypervisor vendors as `/sys/class/dmi/id/sys_vendor` names them.
const VM_VENDORS: [&str; 9] = [
    "QEMU",
    "KVM",
    "VMware",
    "Xen",
    "Microsoft Corporation",
    "innotek GmbH",
    "Amazon EC2",
    "Google",
    "Firecracker",
];

/// Whether `/proc/cpuinfo` has the `hypervisor` flag (set by the CPU when a
/// hypervisor runs the kernel).
pub fn cpuinfo_has_hypervisor(cpuinfo: &str) -> bool {
    cpuinfo
        .lines()
        .filter(|l| l.starts_with("flags"))
        .any(|l| l.split_whitespace().any(|w| w == "hypervisor"))
}

/// Whether the machine is a virtual machine (or a container), from the DMI
/// vendor, the `hypervisor` CPU flag and `systemd-detect-virt`'s output.
pub fn virtualisation(
    sys_vendor: Option<&str>,
    cpuinfo: Option<&str>,
    detect_virt: Option<&str>,
) -> Finding {
    const CHECK: &str = "vm";
    let mut signs = Vec::new();
    if let Some(v) = sys_vendor.map(str::trim) {
        if VM_VENDORS.iter().any(|k| v.contains(k)) {
            signs.push(format!("DMI vendor {v}"));
        }
    }
    if cpuinfo.is_some_and(cpuinfo_has_hypervisor) {
        signs.push("the hypervisor flag in /proc/cpuinfo".into());
    }
    if let Some(d) = detect_virt.map(str::trim) {
        if !d.is_empty() && d != "none" {
            signs.push(format!("systemd-detect-virt: {d}"));
        }
    }
    if signs.is_empty() {
        Finding::fine(CHECK, "bare metal (no hypervisor seen)")
    } else {
        Finding::degrades(
            CHECK,
            format!(
                "virtualised ({}): the host schedules the vCPUs, a cross-vCPU wake-up costs a VM exit",
                signs.join(", ")
            ),
            "quote tails from bare metal; in a VM pin the vCPUs to host cores the host keeps free",
        )
    }
}

/// Linux's default timer slack of a normally scheduled thread, ns.
pub const DEFAULT_TIMER_SLACK_NS: u64 = 50_000;

/// The timer slack `/proc/self/timerslack_ns` gives (this process's, which
/// its children inherit).
pub fn timer_slack(text: Option<&str>) -> Finding {
    const CHECK: &str = "timer_slack";
    let Some(ns) = text.and_then(|t| t.trim().parse::<u64>().ok()) else {
        return Finding::fine(
            CHECK,
            "not readable; the stack sets its own (realtime.timer_slack_ns) at start",
        );
    };
    let found = format!(
        "{ns} ns here; the stack's processes set realtime.timer_slack_ns (default 1 ns) at start, and SCHED_FIFO threads get none"
    );
    if ns <= DEFAULT_TIMER_SLACK_NS {
        Finding::fine(CHECK, found)
    } else {
        Finding::degrades(
            CHECK,
            format!("{found}; above the kernel's default {DEFAULT_TIMER_SLACK_NS} ns (a power manager raised it)"),
            "keep realtime.timer_slack_ns = 1; undo the power manager's timer slack setting for other tools",
        )
    }
}

#[cfg(test)]
mod tests {
    use super::super::Verdict::{self, Blocks, Degrades, Fine};
    use super::*;

    fn v(f: Finding) -> Verdict {
        assert_eq!(f.change.is_some(), f.verdict != Fine, "{f:?}");
        f.verdict
    }

    #[test]
    fn preemption_models() {
        let dynamic = "#1 SMP PREEMPT_DYNAMIC Debian 6.12.6-1";
        assert_eq!(
            v(preemption("#1 SMP PREEMPT_RT Debian 6.12", None, None)),
            Fine
        );
        assert_eq!(v(preemption("#1 SMP", Some("1\n"), None)), Fine);
        assert_eq!(
            v(preemption(
                dynamic,
                None,
                Some("none voluntary (full) lazy\n")
            )),
            Degrades
        );
        assert_eq!(
            v(preemption(
                dynamic,
                None,
                Some("(none) voluntary full lazy")
            )),
            Blocks
        );
        let f = preemption(dynamic, Some("0"), Some("none (voluntary) full"));
        assert!(f.found.contains("voluntary") && f.change.unwrap().contains("preempt=full"));
        let f = preemption("#1 SMP PREEMPT_DYNAMIC @0", None, None);
        assert_eq!(f.verdict, Degrades);
        assert!(f.found.contains("not readable"), "{}", f.found);
        assert_eq!(
            v(preemption("#1 SMP PREEMPT Thu Jan 1", None, None)),
            Degrades
        );
        let f = preemption("#1 SMP Thu Jan 1", None, None);
        assert!(f.found.contains("PREEMPT_VOLUNTARY"));
        assert_eq!(preempt_mode("none voluntary (full) lazy"), Some("full"));
        assert_eq!(preempt_mode("none voluntary full"), None);
    }

    #[test]
    fn rtprio_and_memlock_with_and_without_capabilities() {
        let l = |soft, hard| Limit { soft, hard };
        let nice = 1u64 << CAP_SYS_NICE;
        let ipc = 1u64 << CAP_IPC_LOCK;
        assert_eq!(v(rtprio(l(0, 0), Some(nice))), Fine);
        assert_eq!(v(rtprio(l(0, 0), Some(ipc))), Blocks);
        assert_eq!(v(rtprio(l(0, 0), None)), Blocks);
        assert_eq!(v(rtprio(l(60, 99), Some(0))), Degrades);
        assert_eq!(v(rtprio(l(99, 99), Some(0))), Fine);
        let f = rtprio(l(0, 0), Some(0));
        assert!(f.change.unwrap().contains("rtprio"));

        assert_eq!(v(memlock(l(8 << 20, 8 << 20), Some(ipc))), Fine);
        assert_eq!(v(memlock(l(8 << 20, 8 << 20), Some(nice))), Blocks);
        assert_eq!(v(memlock(l(u64::MAX, u64::MAX), None)), Fine);
        assert_eq!(v(memlock(l(4 << 30, u64::MAX), None)), Degrades);
        assert!(memlock(l(8 << 20, 8 << 20), None).found.contains("8388608"));
    }

    #[test]
    fn pm_qos_device() {
        assert_eq!(v(cpu_dma_latency(&DeviceAccess::Writable)), Fine);
        let f = cpu_dma_latency(&DeviceAccess::Refused("Permission denied".into()));
        assert_eq!(f.verdict, Degrades);
        assert!(f.found.contains("Permission denied") && f.change.unwrap().contains("udev"));
        assert_eq!(v(cpu_dma_latency(&DeviceAccess::Missing)), Degrades);
    }

    #[test]
    fn cpu_lists_and_isolation() {
        assert_eq!(parse_cpu_list("0-3,8,10-11\n"), vec![0, 1, 2, 3, 8, 10, 11]);
        assert_eq!(parse_cpu_list("\n"), Vec::<u32>::new());
        assert_eq!(parse_cpu_list("1"), vec![1]);
        let cmd = "quiet isolcpus=1 nohz_full=1 rcu_nocbs=1 -- --init nohz_full=7";
        assert_eq!(cmdline_param(cmd, "nohz_full"), Some("1"));
        assert_eq!(cmdline_param("quiet -- nohz_full=7", "nohz_full"), None);
        assert_eq!(v(isolation(Some("1\n"), cmd, Some("0-1\n"))), Fine);
        let f = isolation(Some("1\n"), "quiet isolcpus=1", Some("0-1"));
        assert_eq!(f.verdict, Degrades);
        assert!(f.change.unwrap().contains("nohz_full=1"));
        let f = isolation(Some("\n"), "quiet", Some("0-7\n"));
        assert_eq!(f.verdict, Degrades);
        assert!(f.change.unwrap().contains("isolcpus=7 nohz_full=7"));
        let f = isolation(None, "", Some("0"));
        assert_eq!(f.verdict, Degrades);
        assert!(f.change.unwrap().contains("second CPU"));
    }

    #[test]
    fn governors_and_smt() {
        let s = |v: &[&str]| v.iter().map(|x| x.to_string()).collect::<Vec<_>>();
        assert_eq!(v(governor(&[])), Fine);
        assert_eq!(v(governor(&s(&["performance\n", "performance"]))), Fine);
        let f = governor(&s(&["performance", "powersave\n", "powersave"]));
        assert_eq!(f.verdict, Degrades);
        assert!(f.found.contains("powersave") && !f.found.contains("performance"));

        assert_eq!(v(smt(Some("0\n"), &s(&["0\n", "1\n"]))), Fine);
        assert_eq!(v(smt(None, &s(&["0,4", "1,5", "0,4"]))), Degrades);
        assert_eq!(v(smt(Some("1"), &[])), Degrades);
        assert!(smt(None, &s(&["0-1", "0-1"])).found.contains("0-1"));
    }

    #[test]
    fn swap_from_proc_swaps() {
        let header = "Filename\t\t\t\tType\t\tSize\t\tUsed\t\tPriority\n";
        assert_eq!(v(swap(Some(header))), Fine);
        let one = format!(
            "{header}/dev/vda2                               partition\t2097148\t\t0\t\t-2\n"
        );
        assert_eq!(swap_areas(&one), vec![("/dev/vda2".to_owned(), 2_097_148)]);
        let f = swap(Some(&one));
        assert_eq!(f.verdict, Degrades);
        assert!(f.found.contains("1 swap area") && f.found.contains("2097148"));
        assert_eq!(v(swap(None)), Fine);
    }

    #[test]
    fn virtual_machines_and_containers() {
        let flags = "processor\t: 0\nflags\t\t: fpu vme de hypervisor lahf_lm\n";
        assert!(cpuinfo_has_hypervisor(flags));
        assert!(!cpuinfo_has_hypervisor(
            "flags : fpu vme\nmodel name : hypervisor-ish\n"
        ));
        assert_eq!(v(virtualisation(None, Some(flags), None)), Degrades);
        assert_eq!(v(virtualisation(Some("QEMU\n"), None, None)), Degrades);
        assert_eq!(v(virtualisation(None, None, Some("docker\n"))), Degrades);
        assert_eq!(
            v(virtualisation(
                Some("Dell Inc."),
                Some("flags : fpu"),
                Some("none\n")
            )),
            Fine
        );
        let f = virtualisation(Some("QEMU"), Some(flags), Some("kvm"));
        assert!(
            f.found.contains("QEMU")
                && f.found.contains("hypervisor flag")
                && f.found.contains("kvm")
        );
    }

    #[test]
    fn timer_slack_values() {
        assert_eq!(v(timer_slack(Some("50000\n"))), Fine);
        assert_eq!(v(timer_slack(Some("1"))), Fine);
        assert_eq!(v(timer_slack(Some("200000"))), Degrades);
        assert_eq!(v(timer_slack(None)), Fine);
    }
}
