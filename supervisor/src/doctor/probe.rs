//! Reads what the checks need from this machine: files of `/proc` and
//! `/sys`, this process's limits and capabilities, `systemd-detect-virt`.
//! Anything unreadable is `None` (or empty), and the check says so.

use std::path::Path;
use std::process::{Command, Stdio};

use super::checks::{DeviceAccess, Limit};

/// What [`super::diagnose`] judges, as read from the machine.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct MachineFacts {
    /// `/proc/sys/kernel/version` (what `uname -v` prints).
    pub kernel_version: String,
    /// `/sys/kernel/realtime` (`1` on a PREEMPT_RT kernel).
    pub realtime_flag: Option<String>,
    /// `/sys/kernel/debug/sched/preempt` (a PREEMPT_DYNAMIC kernel's mode).
    pub preempt_mode: Option<String>,
    /// `RLIMIT_RTPRIO`.
    pub rtprio: Limit,
    /// `RLIMIT_MEMLOCK`, bytes.
    pub memlock_bytes: Limit,
    /// `CapEff` of `/proc/self/status`.
    pub cap_eff: Option<u64>,
    /// Whether `/dev/cpu_dma_latency` opens for writing.
    pub cpu_dma_latency: DeviceAccess,
    /// `/sys/devices/system/cpu/isolated`.
    pub isolated: Option<String>,
    /// `/proc/cmdline`.
    pub cmdline: String,
    /// `/sys/devices/system/cpu/online`.
    pub online_cpus: Option<String>,
    /// `scaling_governor` of every CPU that has cpufreq.
    pub governors: Vec<String>,
    /// `/sys/devices/system/cpu/smt/active`.
    pub smt_active: Option<String>,
    /// `topology/thread_siblings_list` of every CPU.
    pub thread_siblings: Vec<String>,
    /// `/proc/swaps`.
    pub swaps: Option<String>,
    /// `/sys/class/dmi/id/sys_vendor`.
    pub sys_vendor: Option<String>,
    /// `/proc/cpuinfo`.
    pub cpuinfo: Option<String>,
    /// `systemd-detect-virt`'s output, where installed.
    pub detect_virt: Option<String>,
    /// `/proc/self/timerslack_ns`.
    pub timer_slack_ns: Option<String>,
}

fn read(path: impl AsRef<Path>) -> Option<String> {
    std::fs::read_to_string(path).ok()
}

fn limit(resource: libc::__rlimit_resource_t) -> Limit {
    let mut rl = libc::rlimit {
        rlim_cur: 0,
        rlim_max: 0,
    };
    // SAFETY: `rl` is a valid, writable rlimit.
    if unsafe { libc::getrlimit(resource, &mut rl) } != 0 {
        return Limit { soft: 0, hard: 0 };
    }
    let value = |v: libc::rlim_t| {
        if v == libc::RLIM_INFINITY {
            u64::MAX
        } else {
            v
        }
    };
    Limit {
        soft: value(rl.rlim_cur),
        hard: value(rl.rlim_max),
    }
}

/// `CapEff:` of a `/proc/<pid>/status` text.
pub fn effective_capabilities(status: &str) -> Option<u64> {
    status
        .lines()
        .find_map(|l| l.strip_prefix("CapEff:"))
        .and_then(|v| u64::from_str_radix(v.trim(), 16).ok())
}

/// Opening the device for writing adds a request at the default value (no
/// constraint) that closing removes: a harmless test of the access the
/// stack needs.
fn device_access(path: &str) -> DeviceAccess {
    match std::fs::OpenOptions::new().write(true).open(path) {
        Ok(_) => DeviceAccess::Writable,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => DeviceAccess::Missing,
        Err(e) => DeviceAccess::Refused(e.to_string()),
    }
}

/// The contents of `<cpu>/<file>` for every `cpuN` directory, in CPU
/// order, where readable.
fn per_cpu(file: &str) -> Vec<String> {
    let Ok(dir) = std::fs::read_dir("/sys/devices/system/cpu") else {
        return Vec::new();
    };
    let mut cpus: Vec<(u32, std::path::PathBuf)> = dir
        .filter_map(Result::ok)
        .filter_map(|e| {
            let n = e.file_name().to_str()?.strip_prefix("cpu")?.parse().ok()?;
            Some((n, e.path()))
        })
        .collect();
    cpus.sort();
    cpus.into_iter()
        .filter_map(|(_, p)| read(p.join(file)))
        .collect()
}

fn detect_virt() -> Option<String> {
    // Exits 1 with "none" on bare metal: the output is what counts.
    let out = Command::new("systemd-detect-virt")
        .stdin(Stdio::null())
        .stderr(Stdio::null())
        .output()
        .ok()?;
    Some(String::from_utf8_lossy(&out.stdout).into_owned())
}

/// Reads this machine.
pub fn probe() -> MachineFacts {
    MachineFacts {
        kernel_version: read("/proc/sys/kernel/version").unwrap_or_default(),
        realtime_flag: read("/sys/kernel/realtime"),
        preempt_mode: read("/sys/kernel/debug/sched/preempt"),
        rtprio: limit(libc::RLIMIT_RTPRIO),
        memlock_bytes: limit(libc::RLIMIT_MEMLOCK),
        cap_eff: read("/proc/self/status")
            .as_deref()
            .and_then(effective_capabilities),
        cpu_dma_latency: device_access("/dev/cpu_dma_latency"),
        isolated: read("/sys/devices/system/cpu/isolated"),
        cmdline: read("/proc/cmdline").unwrap_or_default(),
        online_cpus: read("/sys/devices/system/cpu/online"),
        governors: per_cpu("cpufreq/scaling_governor"),
        smt_active: read("/sys/devices/system/cpu/smt/active"),
        thread_siblings: per_cpu("topology/thread_siblings_list"),
        swaps: read("/proc/swaps"),
        sys_vendor: read("/sys/class/dmi/id/sys_vendor"),
        cpuinfo: read("/proc/cpuinfo"),
        detect_virt: detect_virt(),
        timer_slack_ns: read("/proc/self/timerslack_ns"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn capabilities_from_a_status_text() {
        let status = "Name:\tsupervisor\nCapInh:\t0000000000000000\nCapEff:\t000001ffffffffff\n";
        assert_eq!(effective_capabilities(status), Some(0x1ff_ffff_ffff));
        assert_eq!(effective_capabilities("Name: x\n"), None);
    }

    #[test]
    fn this_machine_reads_its_kernel_version() {
        let f = probe();
        assert!(f.kernel_version.starts_with('#'), "{:?}", f.kernel_version);
        assert!(f.rtprio.soft <= f.rtprio.hard);
    }
}
