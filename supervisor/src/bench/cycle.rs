//! Case 2: cycle timing at 1 kHz. `hand_bus::PeriodicCycle` and a bare
//! `clock_nanosleep(TIMER_ABSTIME)` loop each run in a `bench-peer`
//! process of their own, at the same priority, one after the other; then
//! `cyclictest`, where it is installed.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use hand_bus::{cpu_time_s, CpuScope};
use hdrhistogram::Histogram;
use indicatif::ProgressBar;

use super::proc::Peer;
use super::{BenchError, CycleKind};
use crate::histogram::{new_latency_histogram, record_clamped};

/// What one cycle case measured.
pub(super) struct CycleResult {
    pub hist: Histogram<u64>,
    pub cpu_s: f64,
    pub fifo_granted: bool,
    pub memory_locked: bool,
    pub warnings: Vec<String>,
}

/// One cycle case.
#[derive(Clone, Copy)]
pub(super) struct CyclePlan<'a> {
    pub case: &'a str,
    pub kind: CycleKind,
    pub peer_exe: &'a Path,
    pub period_ns: u64,
    pub cycles: u64,
    pub warmup: u64,
    pub priority: u8,
}

/// Runs `warmup + cycles` cycles of `period_ns` in a peer; the progress
/// bar advances with the time.
pub(super) fn run(plan: &CyclePlan<'_>, pb: &ProgressBar) -> Result<CycleResult, BenchError> {
    let CyclePlan {
        case,
        kind,
        peer_exe,
        period_ns,
        cycles,
        warmup,
        priority,
    } = *plan;
    let args: Vec<String> = [
        "cycle",
        "--kind",
        match kind {
            CycleKind::Periodic => "periodic",
            CycleKind::Bare => "bare",
        },
        "--period-ns",
        &period_ns.to_string(),
        "--cycles",
        &cycles.to_string(),
        "--warmup",
        &warmup.to_string(),
        "--priority",
        &priority.to_string(),
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    let mut peer = Peer::spawn(case, peer_exe, &args, &[])?;
    let total = warmup + cycles;
    let expected = Duration::from_nanos(period_ns.saturating_mul(total));
    let start = Instant::now();
    let mut shown = 0;
    while peer.exited().is_none() && start.elapsed() < expected {
        std::thread::sleep(Duration::from_millis(100));
        let done = ((start.elapsed().as_secs_f64() / expected.as_secs_f64()) * total as f64) as u64;
        let done = done.min(total);
        pb.inc(done - shown);
        shown = done;
    }
    pb.inc(total - shown);
    // The peer runs late on a loaded machine; give it generous slack.
    let out = peer.finish(expected + Duration::from_secs(30))?;
    let mut hist = new_latency_histogram();
    for v in out.values("hist") {
        let parsed = v
            .split_once(':')
            .and_then(|(a, b)| Some((a.parse::<u64>().ok()?, b.parse::<u64>().ok()?)));
        let (value, count) = parsed.ok_or_else(|| BenchError::Case {
            case: case.to_owned(),
            detail: format!("the peer printed a malformed histogram line {v:?}"),
        })?;
        hist.saturating_record_n(value.min(hist.high()), count);
    }
    if hist.len() != cycles {
        return Err(BenchError::Case {
            case: case.to_owned(),
            detail: format!(
                "the peer recorded {} cycles, {cycles} were asked for",
                hist.len()
            ),
        });
    }
    let fifo_granted = out.values("fifo").any(|v| v == "true");
    let memory_locked = out.values("mlock").any(|v| v == "true");
    Ok(CycleResult {
        hist,
        cpu_s: out.cpu_s,
        fifo_granted,
        memory_locked,
        warnings: out
            .stderr
            .lines()
            .map(|l| l.trim_start_matches("warning: ").to_owned())
            .filter(|l| !l.is_empty())
            .collect(),
    })
}

/// Runs the two plans (same period and priority, each its own `cycles`
/// and `warmup`) in `segments` alternating slices, `A B`, `B A`, `A B`, …,
/// each in a fresh peer, and merges each plan's slices: the load of a
/// shared machine changes over seconds, and run one after the other the
/// two loops would see different loads (measured here: the same loop's p99
/// doubled between two consecutive 2 s runs). Each slice warms up for
/// `warmup / segments` cycles, at least 50.
pub(super) fn run_interleaved(
    plans: [&CyclePlan<'_>; 2],
    segments: u64,
    pb: &ProgressBar,
) -> Result<[CycleResult; 2], BenchError> {
    let segments = segments.clamp(1, plans[0].cycles.min(plans[1].cycles).max(1));
    let mut merged: [Option<CycleResult>; 2] = [None, None];
    for seg in 0..segments {
        let order = if seg % 2 == 0 { [0, 1] } else { [1, 0] };
        for i in order {
            let p = plans[i];
            let share = p.cycles / segments + u64::from(seg < p.cycles % segments);
            let warmup = (p.warmup / segments).max(50);
            let extra = (warmup * segments).saturating_sub(p.warmup);
            if seg == 0 && extra > 0 {
                pb.inc_length(extra);
            }
            let slice = CyclePlan {
                cycles: share,
                warmup,
                ..*p
            };
            let r = run(&slice, pb)?;
            merged[i] = Some(match merged[i].take() {
                None => r,
                Some(mut m) => {
                    m.hist.add(&r.hist).map_err(|e| BenchError::Case {
                        case: p.case.to_owned(),
                        detail: format!("merging the slices' histograms: {e}"),
                    })?;
                    m.cpu_s += r.cpu_s;
                    m.fifo_granted &= r.fifo_granted;
                    m.memory_locked &= r.memory_locked;
                    for w in r.warnings {
                        if !m.warnings.contains(&w) {
                            m.warnings.push(w);
                        }
                    }
                    m
                }
            });
        }
    }
    let [a, b] = merged;
    Ok([
        a.expect("one slice at least"),
        b.expect("one slice at least"),
    ])
}

/// `cyclictest` on `PATH`, if installed.
pub(super) fn find_cyclictest() -> Option<PathBuf> {
    let path = std::env::var_os("PATH")?;
    std::env::split_paths(&path)
        .map(|d| d.join("cyclictest"))
        .find(|p| p.is_file())
}

/// What running `cyclictest` gave: its histogram, or why there is none.
pub(super) enum Cyclictest {
    /// Ran and printed a histogram.
    Ran {
        hist: Histogram<u64>,
        cpu_s: f64,
        command: String,
    },
    /// Not installed, or failed: the reason, for the report.
    Missing(String),
}

/// Runs `cyclictest -m -p <prio> -i <µs> -l <loops> -h <max_us> -q` and
/// parses its histogram. Never an error: a missing or failing cyclictest
/// is a note in the report.
pub(super) fn run_cyclictest(period_ns: u64, loops: u64, priority: u8, max_us: u64) -> Cyclictest {
    let Some(exe) = find_cyclictest() else {
        return Cyclictest::Missing(
            "cyclictest is not installed (not on PATH); install it with the Debian/Ubuntu package rt-tests \
             to compare with it"
                .into(),
        );
    };
    let args = [
        "-m".to_owned(),
        "-p".to_owned(),
        priority.to_string(),
        "-i".to_owned(),
        (period_ns / 1000).max(1).to_string(),
        "-l".to_owned(),
        loops.to_string(),
        "-h".to_owned(),
        max_us.to_string(),
        "-q".to_owned(),
    ];
    let command = format!("{} {}", exe.display(), args.join(" "));
    let before = cpu_time_s(CpuScope::Children);
    let out = Command::new(&exe).args(&args).stdin(Stdio::null()).output();
    let out = match out {
        Ok(o) => o,
        Err(e) => return Cyclictest::Missing(format!("`{command}` could not start: {e}")),
    };
    let cpu_s = cpu_time_s(CpuScope::Children) - before;
    let stdout = String::from_utf8_lossy(&out.stdout);
    if !out.status.success() {
        let err = String::from_utf8_lossy(&out.stderr);
        return Cyclictest::Missing(format!(
            "`{command}` failed ({}): {}; it needs CAP_SYS_NICE for -p and a memlock limit for -m",
            out.status,
            err.trim().lines().next().unwrap_or("no message")
        ));
    }
    match parse_cyclictest_histogram(&stdout) {
        Ok(hist) if !hist.is_empty() => Cyclictest::Ran {
            hist,
            cpu_s,
            command,
        },
        Ok(_) => Cyclictest::Missing(format!("`{command}` printed no histogram")),
        Err(e) => Cyclictest::Missing(format!("`{command}`: {e}")),
    }
}

/// Parses the histogram `cyclictest -h` prints: one `<µs> <count>` line per
/// bucket (first thread's column), then `# Histogram Overflows:` and
/// `# Max Latencies:`. Bucket `k` holds latencies in [k, k+1) µs and is
/// recorded as k µs; overflows (beyond `-h`) are recorded at the reported
/// maximum.
pub fn parse_cyclictest_histogram(text: &str) -> Result<Histogram<u64>, String> {
    let mut hist = new_latency_histogram();
    let mut overflows = 0u64;
    let mut max_us = 0u64;
    let num = |s: &str| s.trim().parse::<u64>().ok();
    for line in text.lines() {
        let line = line.trim();
        if let Some(rest) = line.strip_prefix('#') {
            let rest = rest.trim();
            let first_value = |tag: &str| {
                rest.strip_prefix(tag)
                    .and_then(|v| v.split_whitespace().next().and_then(num))
            };
            if let Some(v) = first_value("Histogram Overflows:") {
                overflows = v;
            } else if let Some(v) = first_value("Max Latencies:") {
                max_us = v;
            }
            continue;
        }
        let mut cols = line.split_whitespace();
        let (Some(a), Some(b)) = (cols.next(), cols.next()) else {
            continue;
        };
        let (Some(us), Some(count)) = (num(a), num(b)) else {
            continue;
        };
        if count > 0 {
            record_n(&mut hist, us * 1000, count);
        }
    }
    if overflows > 0 {
        let at = max_us.max(if hist.is_empty() {
            0
        } else {
            hist.max() / 1000
        });
        record_n(&mut hist, at * 1000, overflows);
    }
    Ok(hist)
}

fn record_n(hist: &mut Histogram<u64>, value_ns: u64, count: u64) {
    if count == 1 {
        record_clamped(hist, value_ns);
    } else {
        hist.saturating_record_n(value_ns.min(hist.high()), count);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_a_cyclictest_histogram() {
        let text = "\
# /dev/cpu_dma_latency set to 0us
# Histogram
000000 000000
000001 000004
000002 000090
000003 000005
000150 000000
# Total: 000000100
# Min Latencies: 00001
# Avg Latencies: 00002
# Max Latencies: 00312
# Histogram Overflows: 00001
# Histogram Overflow at cycle number:
# Thread 0: 00042
";
        let h = parse_cyclictest_histogram(text).unwrap();
        assert_eq!(h.len(), 100);
        assert_eq!(h.value_at_quantile(0.5) / 1000, 2);
        assert!(h.equivalent(h.max(), 312_000), "{}", h.max());
        assert!(h.equivalent(h.min(), 1000));
        assert!(parse_cyclictest_histogram("nothing here")
            .unwrap()
            .is_empty());
    }
}
