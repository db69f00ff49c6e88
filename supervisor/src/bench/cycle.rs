//! Case 2: cycle timing at 1 kHz. `hand_bus::PeriodicCycle` and a bare
//! `clock_nanosleep(TIMER_ABSTIME)` loop each run in a `bench-peer`
//! process of their own, at the same priority, and `cyclictest` where it
//! is installed, in interleaved slices so that all three see the same
//! machine.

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
    /// Each slice's p50 and p99, ns, in the order they ran (one slice when
    /// not interleaved).
    pub slices: Vec<(u64, u64)>,
}

impl CycleResult {
    fn new(hist: Histogram<u64>, cpu_s: f64) -> Self {
        let slices = vec![slice_stats(&hist)];
        CycleResult {
            hist,
            cpu_s,
            fifo_granted: false,
            memory_locked: false,
            warnings: Vec::new(),
            slices,
        }
    }

    /// Adds the slice `r` to this result.
    fn merge(&mut self, r: CycleResult, case: &str) -> Result<(), BenchError> {
        self.hist.add(&r.hist).map_err(|e| BenchError::Case {
            case: case.to_owned(),
            detail: format!("merging the slices' histograms: {e}"),
        })?;
        self.cpu_s += r.cpu_s;
        self.fifo_granted &= r.fifo_granted;
        self.memory_locked &= r.memory_locked;
        self.slices.extend(r.slices);
        for w in r.warnings {
            if !self.warnings.contains(&w) {
                self.warnings.push(w);
            }
        }
        Ok(())
    }
}

fn slice_stats(hist: &Histogram<u64>) -> (u64, u64) {
    (hist.value_at_quantile(0.5), hist.value_at_quantile(0.99))
}

/// The median of `values` (the lower middle one of an even count); 0 when
/// empty.
pub(super) fn median(values: impl IntoIterator<Item = u64>) -> u64 {
    let mut v: Vec<u64> = values.into_iter().collect();
    v.sort_unstable();
    v.get(v.len().saturating_sub(1) / 2).copied().unwrap_or(0)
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
    let mut r = CycleResult::new(hist, out.cpu_s);
    r.fifo_granted = out.values("fifo").any(|v| v == "true");
    r.memory_locked = out.values("mlock").any(|v| v == "true");
    r.warnings = out
        .stderr
        .lines()
        .map(|l| l.trim_start_matches("warning: ").to_owned())
        .filter(|l| !l.is_empty())
        .collect();
    Ok(r)
}

/// One member of an interleaved run: a loop in a peer, or cyclictest.
pub(super) enum Member<'a> {
    /// A `bench-peer` cycle loop.
    Loop(CyclePlan<'a>),
    /// `cyclictest` at `priority`, `cycles` loops of `period_ns` in all.
    Cyclictest {
        period_ns: u64,
        cycles: u64,
        priority: u8,
    },
}

impl Member<'_> {
    fn cycles(&self) -> u64 {
        match self {
            Member::Loop(p) => p.cycles,
            Member::Cyclictest { cycles, .. } => *cycles,
        }
    }
}

/// A member's merged slices, or why it dropped out (cyclictest failing is
/// a note, never the bench's failure).
pub(super) type MemberResult = Result<CycleResult, String>;

/// One slice of `member`: `share` cycles.
fn run_slice(
    member: &Member<'_>,
    share: u64,
    segments: u64,
    pb: &ProgressBar,
) -> Result<MemberResult, BenchError> {
    match member {
        Member::Loop(p) => {
            let slice = CyclePlan {
                cycles: share,
                warmup: (p.warmup / segments).max(50),
                ..*p
            };
            run(&slice, pb).map(Ok)
        }
        &Member::Cyclictest {
            period_ns,
            priority,
            ..
        } => {
            let r = match run_cyclictest(period_ns, share, priority, super::CYCLICTEST_MAX_US) {
                Cyclictest::Ran { hist, cpu_s, .. } => {
                    let mut r = CycleResult::new(hist, cpu_s);
                    r.fifo_granted = priority > 0;
                    r.memory_locked = true;
                    Ok(r)
                }
                Cyclictest::Missing(why) => Err(why),
            };
            pb.inc(share);
            Ok(r)
        }
    }
}

/// Runs the members (same period and priority) in `segments` slices,
/// each slice's members in turn, forwards then backwards (`A B C`, `C B A`,
/// …), each loop slice in a fresh peer, and merges each member's slices:
/// the load of a shared machine changes over seconds, and run one after
/// the other the loops would see different loads (measured here: the same
/// loop's p99 doubled between two consecutive 2 s runs). Each loop slice
/// warms up for `warmup / segments` cycles, at least 50; cyclictest
/// records from its first loop.
pub(super) fn run_interleaved(
    members: &[Member<'_>],
    segments: u64,
    pb: &ProgressBar,
) -> Result<Vec<MemberResult>, BenchError> {
    let fewest = members.iter().map(Member::cycles).min().unwrap_or(1);
    let segments = segments.clamp(1, fewest.max(1));
    for m in members {
        if let Member::Loop(p) = m {
            let extra = ((p.warmup / segments).max(50) * segments).saturating_sub(p.warmup);
            pb.inc_length(extra);
        }
    }
    let mut merged: Vec<Option<MemberResult>> = members.iter().map(|_| None).collect();
    for seg in 0..segments {
        let mut order: Vec<usize> = (0..members.len()).collect();
        if seg % 2 == 1 {
            order.reverse();
        }
        for i in order {
            if matches!(merged[i], Some(Err(_))) {
                continue;
            }
            let m = &members[i];
            let share = m.cycles() / segments + u64::from(seg < m.cycles() % segments);
            let r = run_slice(m, share, segments, pb)?;
            merged[i] = Some(match (merged[i].take(), r) {
                (None, r) => r,
                (Some(Ok(mut acc)), Ok(r)) => {
                    let case = match m {
                        Member::Loop(p) => p.case,
                        Member::Cyclictest { .. } => "cyclictest",
                    };
                    acc.merge(r, case)?;
                    Ok(acc)
                }
                (Some(_), Err(why)) | (Some(Err(why)), _) => Err(why),
            });
        }
    }
    Ok(merged
        .into_iter()
        .map(|r| r.unwrap_or_else(|| Err("no slice ran".into())))
        .collect())
}

/// `cyclictest` on `PATH`, if installed.
pub(super) fn find_cyclictest() -> Option<PathBuf> {
    let path = std::env::var_os("PATH")?;
    std::env::split_paths(&path)
        .map(|d| d.join("cyclictest"))
        .find(|p| p.is_file())
}

/// The cyclictest command line the bench runs, for the report, without
/// its `-l` (loops).
pub(super) fn cyclictest_command(period_ns: u64, priority: u8, max_us: u64) -> String {
    format!(
        "cyclictest -m -p {priority} -i {} -h {max_us} -q",
        (period_ns / 1000).max(1)
    )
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
    fn median_of_slices() {
        assert_eq!(median([5, 1, 3]), 3);
        assert_eq!(median([4, 1, 3, 2]), 2);
        assert_eq!(median([7]), 7);
        assert_eq!(median([]), 0);
    }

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
