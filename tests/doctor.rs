//! `supervisor doctor` on this machine: its verdicts agree with what the
//! test reads itself from /proc and /sys, its exit code with its verdicts,
//! and a real-time run reports the same one-line verdict.

use stack_tests::*;
use std::process::Command;

use serde_json::Value;

/// `supervisor doctor --json`'s findings and its exit code.
fn doctor() -> (Value, i32) {
    let out = Command::new(supervisor_bin())
        .args(["doctor", "--json"])
        .output()
        .expect("starting supervisor doctor");
    let text = String::from_utf8_lossy(&out.stdout);
    let json: Value =
        serde_json::from_str(&text).unwrap_or_else(|e| panic!("doctor --json: {e}:\n{text}"));
    (json, out.status.code().expect("doctor exited by a signal"))
}

fn finding<'a>(d: &'a Value, check: &str) -> &'a Value {
    d["findings"]
        .as_array()
        .expect("findings")
        .iter()
        .find(|f| f["check"] == check)
        .unwrap_or_else(|| panic!("no {check} finding in {d:#}"))
}

fn verdict(d: &Value, check: &str) -> String {
    finding(d, check)["verdict"]
        .as_str()
        .expect("a verdict")
        .to_owned()
}

fn read(path: &str) -> Option<String> {
    std::fs::read_to_string(path).ok()
}

#[test]
fn the_exit_code_and_the_verdict_line_agree_with_the_findings() {
    let (d, code) = doctor();
    let findings = d["findings"].as_array().unwrap();
    assert_eq!(findings.len(), 10, "{d:#}");
    let blocked: Vec<&str> = findings
        .iter()
        .filter(|f| f["verdict"] == "blocks")
        .map(|f| f["check"].as_str().unwrap())
        .collect();
    assert_eq!(code, if blocked.is_empty() { 0 } else { 1 }, "{d:#}");
    assert_eq!(d["ready"], blocked.is_empty());
    let line = d["verdict"].as_str().unwrap();
    if blocked.is_empty() {
        assert!(line.starts_with("ready for real-time runs"), "{line}");
    } else {
        assert!(
            line.contains(&format!("blocked by {}", blocked.join(", "))),
            "{line}"
        );
    }
    for f in findings {
        // What to change exactly where something is not fine.
        assert_eq!(f["change"].is_string(), f["verdict"] != "fine", "{f}");
        assert!(!f["found"].as_str().unwrap().is_empty(), "{f}");
    }
    // The table ends with the same verdict.
    let table = Command::new(supervisor_bin())
        .arg("doctor")
        .output()
        .expect("starting supervisor doctor");
    assert_eq!(table.status.code(), Some(code));
    let text = String::from_utf8_lossy(&table.stdout);
    assert_eq!(
        text.lines().last(),
        Some(format!("verdict: {line}").as_str())
    );
}

#[test]
fn swap_isolation_smt_and_vm_agree_with_proc_and_sys() {
    let (d, _) = doctor();
    let areas = read("/proc/swaps").map_or(0, |s| {
        s.lines().skip(1).filter(|l| !l.trim().is_empty()).count()
    });
    assert_eq!(
        verdict(&d, "swap"),
        if areas == 0 { "fine" } else { "degrades" }
    );
    if areas > 0 {
        let found = finding(&d, "swap")["found"].as_str().unwrap();
        assert!(found.starts_with(&format!("{areas} swap area")), "{found}");
    }

    let isolated = read("/sys/devices/system/cpu/isolated").unwrap_or_default();
    if isolated.trim().is_empty() {
        assert_eq!(verdict(&d, "isolation"), "degrades");
    }

    let hypervisor = read("/proc/cpuinfo").is_some_and(|c| {
        c.lines()
            .filter(|l| l.starts_with("flags"))
            .any(|l| l.split_whitespace().any(|w| w == "hypervisor"))
    });
    if hypervisor {
        assert_eq!(verdict(&d, "vm"), "degrades");
        let found = finding(&d, "vm")["found"].as_str().unwrap();
        assert!(found.contains("hypervisor flag"), "{found}");
    }

    // A sibling list naming two CPUs: "0,4" or "0-1".
    let shared = (0..256).any(|n| {
        read(&format!(
            "/sys/devices/system/cpu/cpu{n}/topology/thread_siblings_list"
        ))
        .is_some_and(|s| s.contains(',') || s.contains('-'))
    });
    let smt_active = read("/sys/devices/system/cpu/smt/active").is_some_and(|s| s.trim() == "1");
    assert_eq!(
        verdict(&d, "smt"),
        if shared || smt_active {
            "degrades"
        } else {
            "fine"
        }
    );
}

#[test]
fn pm_qos_access_and_the_kernel_agree_with_what_the_test_sees() {
    let (d, _) = doctor();
    let writable = std::fs::OpenOptions::new()
        .write(true)
        .open("/dev/cpu_dma_latency")
        .is_ok();
    assert_eq!(
        verdict(&d, "cpu_dma_latency"),
        if writable { "fine" } else { "degrades" }
    );

    let version = read("/proc/sys/kernel/version").unwrap();
    let rt = version.split_whitespace().any(|w| w == "PREEMPT_RT")
        || read("/sys/kernel/realtime").is_some_and(|r| r.trim() == "1");
    assert_eq!(verdict(&d, "preemption") == "fine", rt, "{version}");
}

#[test]
fn a_real_time_run_prints_and_reports_the_doctors_verdict() {
    let _serial = serial();
    let (d, _) = doctor();
    let dir = TempDir::new("doctor-run");
    let out = dir.join("run");
    let instance = unique_instance("doctor");
    let args = run_args(&out, "realtime", "1", None, &instance);
    let run = run_supervisor(&strs(&args), &[]);
    assert_eq!(run.code(), Some(0), "{}", run.stderr);
    let line = d["verdict"].as_str().unwrap();
    assert!(
        run.stderr.contains(&format!("supervisor: doctor: {line}")),
        "{}",
        run.stderr
    );
    let s = summary(&out);
    assert_eq!(s["doctor"]["verdict"], line, "{:#}", s["doctor"]);
    assert_eq!(s["doctor"]["ready"], d["ready"]);
    // Each process set the configured timer slack of 1 ns; under
    // SCHED_FIFO the kernel reports none (6.7 and later) or keeps the 1 ns
    // it ignores.
    for p in ["plant", "vision", "controller"] {
        let proc = &s["processes"][p];
        let slack = proc["timer_slack_ns"].as_u64();
        if proc["fifo_granted"] == true {
            assert!(matches!(slack, Some(0 | 1)), "{p}: {proc:#}");
        } else {
            assert_eq!(slack, Some(1), "{p}: {proc:#}");
        }
    }
}
