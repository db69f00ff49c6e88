//! The bench's report: the machine, the ratios and targets, and
//! the files `bench.json`, `bench.md`, `<id>.hgrm`, `latency.svg`,
//! `cycle.svg`.
//!
//! Ratios (keys of `bench.json`'s `ratios`):
//! - `iceoryx2_spin_over_uds_p50_state`, `…_frame`: iceoryx2-spin p50 over
//!   the Unix socket's p50, per payload (targets ≤ 1/3 and ≤ 1/20);
//! - `cycle_p99_over_bare_p99`: `PeriodicCycle`'s p99 wake-up over the bare
//!   loop's (target ≤ 1.5);
//! - with case 3, `<row>_p50_over_roundtrip_p50` for a sensor-to-actuator
//!   row over the state round trip of its wait strategy (target ≤ 1.5), and
//!   `<row>_p99_over_bare_p99` for each wake-up row (≤ 1.5), and
//!   `stack_lockstep_wall_p50_over_simulate_p50`, the 21 s experiment's
//!   lockstep run over its in-process simulation, whole-process wall times
//!   (≤ 2.5);
//! - `iceoryx2_block_state_over_eventfd_p50`, `…_p99`: the futex hand-off
//!   of the state over the eventfd floor, medians of the interleaved
//!   slices (targets ≤ 1.5 and ≤ 2), and the same with both ends pinned,
//!   suffixed `_same_core` and `_cross_core`.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::io::BufWriter;
use std::path::Path;

use hand_bus::{apply_rt, RtConfig};
use serde::{Deserialize, Serialize};

use super::{
    BenchCase, BenchError, BenchOptions, BenchReport, CaseKind, CaseRow, Measured, Payload,
    Placement, StackRole, Transport,
};
use crate::histogram::write_hgrm;
use crate::plot::plot_percentiles;

/// The machine a run measured, and the run's settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MachineInfo {
    /// Online CPUs.
    pub cores: usize,
    /// The CPUs the bench may run on (`sched_getaffinity`), where the
    /// pinned round trips take theirs: the first for same-core, the first
    /// two for cross-core.
    #[serde(default)]
    pub allowed_cpus: Vec<usize>,
    /// Kernel release (`uname -r`).
    pub kernel: String,
    /// Kernel build (`uname -v`; says PREEMPT_RT or PREEMPT_DYNAMIC).
    pub kernel_version: String,
    /// `SCHED_FIFO` at the requested priority was granted to the cycle
    /// processes (or, without cycle cases, to a probe thread).
    pub rt_granted: bool,
    /// `mlockall` succeeded in the cycle processes.
    pub memory_locked: bool,
    /// The PM QoS request on `/dev/cpu_dma_latency` held for the whole
    /// run, µs; `None`: none held.
    #[serde(default)]
    pub cpu_dma_latency_us: Option<u32>,
    /// The timer slack of the bench, which every process it starts
    /// inherits, ns; `None`: the kernel's default.
    #[serde(default)]
    pub timer_slack_ns: Option<u64>,
    /// CPU model (`/proc/cpuinfo`).
    pub cpu_model: String,
    /// Host name.
    pub hostname: String,
    /// When the run started, UTC, `YYYY-MM-DD HH:MM:SS`.
    pub date_utc: String,
    /// Load averages (1, 5, 15 min) when the run started.
    pub load_avg: [f64; 3],
    /// Where `cyclictest` is, or why it did not run.
    pub cyclictest: String,
    /// Quick mode.
    pub quick: bool,
    /// Recorded round trips per case.
    pub samples: u64,
    /// Warm-up round trips per case.
    pub warmup: u64,
    /// Seconds per cycle case.
    pub cycle_s: f64,
    /// `SCHED_FIFO` priority asked for the cycles.
    pub priority: u8,
    /// Spin time of the spin-then-block cases, ns.
    pub spin_ns: u64,
}

impl MachineInfo {
    /// Reads the machine; probes `SCHED_FIFO` in a throw-away thread.
    pub fn probe(opts: &BenchOptions) -> MachineInfo {
        // SAFETY: an all-zero utsname is valid; uname only writes it.
        let mut u: libc::utsname = unsafe { core::mem::zeroed() };
        // SAFETY: `u` is writable.
        let ok = unsafe { libc::uname(&mut u) } == 0;
        let field = |f: &[libc::c_char]| {
            if !ok {
                return String::from("unknown");
            }
            let bytes: Vec<u8> = f
                .iter()
                .take_while(|&&c| c != 0)
                .map(|&c| c as u8)
                .collect();
            String::from_utf8_lossy(&bytes).into_owned()
        };
        let priority = opts.priority;
        let rt_granted = std::thread::spawn(move || {
            apply_rt(&RtConfig {
                priority: Some(priority),
                ..RtConfig::default()
            })
            .fifo_granted
        })
        .join()
        .unwrap_or(false);
        let cpu_model = std::fs::read_to_string("/proc/cpuinfo")
            .ok()
            .and_then(|s| {
                s.lines()
                    .find(|l| l.starts_with("model name"))
                    .and_then(|l| l.split_once(':'))
                    .map(|(_, v)| v.trim().to_owned())
            })
            .unwrap_or_else(|| "unknown".into());
        let load: Vec<f64> = std::fs::read_to_string("/proc/loadavg")
            .unwrap_or_default()
            .split_whitespace()
            .take(3)
            .filter_map(|v| v.parse().ok())
            .collect();
        let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
        MachineInfo {
            cores,
            allowed_cpus: super::proc::allowed_cpus(),
            kernel: field(&u.release),
            kernel_version: field(&u.version),
            rt_granted,
            memory_locked: false,
            cpu_dma_latency_us: None,
            timer_slack_ns: None,
            cpu_model,
            hostname: field(&u.nodename),
            date_utc: utc_now(),
            load_avg: [
                load.first().copied().unwrap_or(f64::NAN),
                load.get(1).copied().unwrap_or(f64::NAN),
                load.get(2).copied().unwrap_or(f64::NAN),
            ],
            cyclictest: super::cycle::find_cyclictest()
                .map_or_else(|| "not installed".into(), |p| p.display().to_string()),
            quick: opts.quick,
            samples: opts.samples,
            warmup: opts.warmup(),
            cycle_s: opts.cycle_s(),
            priority: opts.priority,
            spin_ns: opts.spin_ns,
        }
    }
}

/// Now, UTC, `YYYY-MM-DD HH:MM:SS` (civil-from-days, no time-zone data).
fn utc_now() -> String {
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs()) as i64;
    let (days, rem) = (secs.div_euclid(86_400), secs.rem_euclid(86_400));
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    format!(
        "{y:04}-{m:02}-{d:02} {:02}:{:02}:{:02}",
        rem / 3600,
        rem % 3600 / 60,
        rem % 60
    )
}

/// One target of the issue, checked against this run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TargetCheck {
    /// What is compared.
    pub what: String,
    /// The key in `ratios`.
    pub ratio: String,
    /// The ratio measured; `None` when a case it needs did not run.
    pub value: Option<f64>,
    /// The largest ratio that meets the target.
    pub limit: f64,
    /// Met, missed, or `None` (not measured).
    pub met: Option<bool>,
}

fn snake(s: &str) -> String {
    s.replace('-', "_")
}

fn find<'a>(m: &'a [Measured], name: &str, payload: usize) -> Option<&'a CaseRow> {
    m.iter()
        .map(|x| &x.row)
        .find(|r| r.name == name && r.payload_bytes == payload && r.kind != CaseKind::Stack)
}

/// The row of case 3 named `name`.
fn stack_row<'a>(m: &'a [Measured], name: &str) -> Option<&'a CaseRow> {
    m.iter()
        .map(|x| &x.row)
        .find(|r| r.kind == CaseKind::Stack && r.name == name)
}

/// The ratios measured and the targets they are held to, collected case
/// by case.
#[derive(Default)]
struct Comparisons {
    ratios: BTreeMap<String, f64>,
    /// What is compared, the key in `ratios`, the limit.
    targets: Vec<(String, String, f64)>,
}

impl Comparisons {
    /// Ratio `key` = `a / b`, where `b` is not zero.
    fn put(&mut self, key: &str, a: u64, b: u64) {
        if b > 0 {
            self.ratios.insert(key.to_owned(), a as f64 / b as f64);
        }
    }

    fn target(&mut self, what: String, key: String, limit: f64) {
        self.targets.push((what, key, limit));
    }

    /// iceoryx2-spin against the Unix socket, per payload.
    fn transports(&mut self, measured: &[Measured]) {
        for (p, limit) in [(Payload::State, 1.0 / 3.0), (Payload::Frame, 1.0 / 20.0)] {
            let key = format!("iceoryx2_spin_over_uds_p50_{}", p.label());
            if let (Some(s), Some(u)) = (
                find(measured, Transport::IoxSpin.name(), p.bytes()),
                find(measured, Transport::Uds.name(), p.bytes()),
            ) {
                self.put(&key, s.p50_ns, u.p50_ns);
            }
            self.target(
                format!(
                    "iceoryx2-spin p50 / uds p50, {} ({} B; the socket is what one would write instead, not a floor)",
                    if p == Payload::State {
                        "state sample"
                    } else {
                        "640×480 frame"
                    },
                    p.bytes()
                ),
                key,
                limit,
            );
        }
    }

    /// `hand_bus`'s spinning state round trip against iceoryx2's plain
    /// one.
    fn layer(&mut self, measured: &[Measured]) {
        let key = "iceoryx2_spin_over_plain_p50_state";
        if let (Some(s), Some(p)) = (
            find(measured, Transport::IoxSpin.name(), Payload::State.bytes()),
            find(measured, "iceoryx2-plain-spin", Payload::State.bytes()),
        ) {
            // Run interleaved, the medians of their slices; else the whole.
            let p50 = |r: &CaseRow| r.slices.map_or(r.p50_ns, |m| m.p50_ns);
            self.put(key, p50(s), p50(p));
        }
        self.target(
            "iceoryx2-spin p50 / iceoryx2 plain publish-subscribe p50, state sample (hand_bus's overhead; slice medians, interleaved)"
                .into(),
            key.into(),
            1.1,
        );
    }

    /// `PeriodicCycle` against the bare loop.
    fn cycles(&mut self, measured: &[Measured]) {
        if let (Some(c), Some(b)) = (
            find(measured, "periodic-cycle", 0),
            find(measured, "bare-loop", 0),
        ) {
            self.put("cycle_p99_over_bare_p99", c.p99_ns, b.p99_ns);
        }
        self.target(
            "PeriodicCycle p99 wake-up / bare loop p99".into(),
            "cycle_p99_over_bare_p99".into(),
            1.5,
        );
        // cyclictest counts whole µs (a bucket's lower edge): the cycle's
        // figure is cut to whole µs too, so both are read alike.
        if let (Some(c), Some(t)) = (
            find(measured, "periodic-cycle", 0),
            find(measured, "cyclictest", 0),
        ) {
            let whole_us = |ns: u64| ns / 1000;
            let (c50, c99) = c
                .slices
                .map_or((c.p50_ns, c.p99_ns), |m| (m.p50_ns, m.p99_ns));
            let (t50, t99) = t
                .slices
                .map_or((t.p50_ns, t.p99_ns), |m| (m.p50_ns, m.p99_ns));
            self.put(
                "cycle_p50_over_cyclictest_p50",
                whole_us(c50),
                whole_us(t50),
            );
            self.put(
                "cycle_p99_over_cyclictest_p99",
                whole_us(c99),
                whole_us(t99),
            );
        }
        for p in ["p50", "p99"] {
            self.target(
                format!("PeriodicCycle {p} wake-up / cyclictest {p} (medians over the interleaved slices, whole µs)"),
                format!("cycle_{p}_over_cyclictest_{p}"),
                1.1,
            );
        }
    }

    /// Each stack row against the case it compares with; a note where
    /// that case did not run.
    fn stack(&mut self, measured: &[Measured], notes: &mut Vec<String>) {
        let bare = find(measured, "bare-loop", 0);
        let mut s2a_rows = 0;
        for m in measured {
            match m.stack_role {
                Some(StackRole::SensorToActuator { strategy }) => {
                    s2a_rows += 1;
                    let rt = Transport::for_strategy(strategy).name();
                    let key = format!("{}_p50_over_roundtrip_p50", snake(&m.row.name));
                    if let Some(r) = find(measured, rt, Payload::State.bytes()) {
                        self.put(&key, m.row.p50_ns, r.p50_ns);
                    } else {
                        notes.push(format!(
                            "{}: no {rt} state round trip in this run to compare with",
                            m.row.name
                        ));
                    }
                    self.target(
                        format!("{} p50 / {rt} state round trip p50", m.row.name),
                        key,
                        1.5,
                    );
                    self.s2a_over_handoff_and_compute(measured, &m.row, rt);
                }
                Some(StackRole::WakeUp) => {
                    let key = format!("{}_p99_over_bare_p99", snake(&m.row.name));
                    if let Some(b) = bare {
                        self.put(&key, m.row.p99_ns, b.p99_ns);
                    }
                    self.target(format!("{} p99 / bare loop p99", m.row.name), key, 1.5);
                }
                Some(StackRole::Info) | None => {}
            }
        }
        if s2a_rows == 0 {
            self.target(
                "stack sensor-to-actuator p50 / round trip of its wait strategy (case 3 not run)"
                    .into(),
                "stack_s2a_p50_over_roundtrip_p50".into(),
                1.5,
            );
        }
    }

    /// The stack's interleaved slices: sensor-to-actuator p50 with
    /// recording on against off, with two viewers against none, merged
    /// per condition within the one run.
    fn stack_slices(&mut self, measured: &[Measured]) {
        for (what, key, a, b) in [
            (
                "stack-s2a p50, slices recording run.mcap / slices with it paused (same run)",
                "stack_s2a_p50_recording_on_over_off",
                "stack-s2a-recording-on",
                "stack-s2a-recording-off",
            ),
            (
                "stack-s2a p50, slices with 2 live viewers / slices with none (same run)",
                "stack_s2a_p50_viewers_2_over_0",
                "stack-s2a-viewers-2",
                "stack-s2a-viewers-0",
            ),
        ] {
            if let (Some(a), Some(b)) = (stack_row(measured, a), stack_row(measured, b)) {
                self.put(key, a.p50_ns, b.p50_ns);
            }
            self.target(what.into(), key.into(), 1.1);
        }
    }

    /// Lockstep's whole-process wall time against the in-process
    /// simulation's, medians of the alternating runs.
    fn lockstep(&mut self, measured: &[Measured]) {
        let key = "stack_lockstep_wall_p50_over_simulate_p50";
        if let (Some(l), Some(s)) = (
            stack_row(measured, super::stack::lockstep::LOCKSTEP_ROW),
            stack_row(measured, super::stack::lockstep::SIMULATE_ROW),
        ) {
            self.put(key, l.p50_ns, s.p50_ns);
        }
        self.target(
            "lockstep run wall time / simulate wall time, the paper's 21 s experiment (medians of alternating runs, byte-identical timeseries)"
                .into(),
            key.into(),
            2.5,
        );
    }

    /// Sensor-to-actuator against what it is made of: the hand-off round
    /// trip of its strategy plus the controller's compute (both p50).
    fn s2a_over_handoff_and_compute(&mut self, measured: &[Measured], s2a: &CaseRow, rt: &str) {
        let key = format!("{}_p50_over_roundtrip_plus_compute_p50", snake(&s2a.name));
        let compute = measured
            .iter()
            .find(|x| x.row.name == "stack-controller-compute")
            .map(|x| x.row.p50_ns);
        if let (Some(r), Some(c)) = (find(measured, rt, Payload::State.bytes()), compute) {
            self.put(&key, s2a.p50_ns, r.p50_ns + c);
        }
        self.target(
            format!(
                "{} p50 / ({rt} state round trip p50 + controller compute p50)",
                s2a.name
            ),
            key,
            1.5,
        );
    }

    /// The futex hand-off against the eventfd floor, unpinned, on one
    /// core and across two, p50 and p99 of the slice medians (the whole
    /// run's where a case did not run in slices).
    fn handoffs(&mut self, measured: &[Measured]) {
        for placement in [None, Some(Placement::SameCore), Some(Placement::CrossCore)] {
            let case = |transport, payload| match placement {
                None => BenchCase::RoundTrip { transport, payload },
                Some(placement) => BenchCase::PinnedRoundTrip {
                    transport,
                    payload,
                    placement,
                },
            };
            let block = case(Transport::IoxBlock, Payload::State);
            let floor = case(Transport::Eventfd, Payload::Empty);
            let medians = |r: &CaseRow| {
                r.slices
                    .map_or((r.p50_ns, r.p99_ns), |m| (m.p50_ns, m.p99_ns))
            };
            let rows = (
                find(measured, block.name(), Payload::State.bytes()).map(medians),
                find(measured, floor.name(), 0).map(medians),
            );
            let (suffix, placed) = placement_words(placement);
            for (pct, limit) in [("p50", 1.5), ("p99", 2.0)] {
                let key = format!("iceoryx2_block_state_over_eventfd_{pct}{suffix}");
                if let (Some((b50, b99)), Some((f50, f99))) = rows {
                    let (b, f) = if pct == "p50" { (b50, f50) } else { (b99, f99) };
                    self.put(&key, b, f);
                }
                self.target(
                    format!(
                        "{} {pct} / {} {pct}, {placed} (the futex hand-off over the blocking wake-up floor; slice medians)",
                        block.id(),
                        floor.id()
                    ),
                    key,
                    limit,
                );
            }
        }
    }

    /// The ratios, and each target met, missed or not measured.
    fn checked(self) -> (BTreeMap<String, f64>, Vec<TargetCheck>) {
        let ratios = self.ratios;
        let targets = self
            .targets
            .into_iter()
            .map(|(what, ratio, limit)| {
                let value = ratios.get(&ratio).copied();
                TargetCheck {
                    what,
                    ratio,
                    value,
                    limit,
                    met: value.map(|v| v <= limit),
                }
            })
            .collect();
        (ratios, targets)
    }
}

/// Builds the report's ratios and targets from the measured rows.
pub(super) fn assemble(
    machine: MachineInfo,
    measured: &[Measured],
    mut notes: Vec<String>,
) -> BenchReport {
    let mut comparisons = Comparisons::default();
    comparisons.transports(measured);
    comparisons.layer(measured);
    comparisons.cycles(measured);
    comparisons.stack(measured, &mut notes);
    comparisons.stack_slices(measured);
    comparisons.lockstep(measured);
    comparisons.handoffs(measured);
    placement_note(measured, &mut notes);
    let (ratios, targets) = comparisons.checked();
    BenchReport {
        machine,
        cases: measured.iter().map(|m| m.row.clone()).collect(),
        ratios,
        targets,
        notes,
    }
}

/// The ratio key's suffix and the words for `placement` (`None`:
/// unpinned).
fn placement_words(placement: Option<Placement>) -> (String, &'static str) {
    match placement {
        None => (String::new(), "unpinned"),
        Some(p) => (
            format!("_{}", snake(p.label())),
            match p {
                Placement::SameCore => {
                    "both ends on one CPU: a wake-up without an inter-processor interrupt"
                }
                Placement::CrossCore => {
                    "both ends on two CPUs: an inter-processor interrupt per wake-up"
                }
            },
        ),
    }
}

/// Where the round trips ran, when some ran pinned: which ones, and why
/// the spinning pairs run cross-core only.
fn placement_note(measured: &[Measured], notes: &mut Vec<String>) {
    if !measured.iter().any(|m| m.row.pinned.is_some()) {
        return;
    }
    notes.push(
        "The `-same-core` and `-cross-core` rows are the blocking hand-offs with the bench's thread and its \
         peer pinned (sched_setaffinity) to one CPU, or to two (the first two the bench may use), in the same \
         interleaved slices as the unpinned ones. The spinning cases are never pinned to one core (two spinners \
         at SCHED_FIFO on one core never yield): they (spin, spin-then-block) run cross-core, the bench's thread \
         and its peer pinned to the first two CPUs the bench may use; iceoryx2-plain-spin pins its two threads \
         to CPUs 0 and 1. The other round trips (the sockets, the frame's blocking case) run where the kernel \
         puts them."
            .to_owned(),
    );
}

fn io_err(what: String) -> impl FnOnce(std::io::Error) -> BenchError {
    move |source| BenchError::Io { what, source }
}

/// Writes every file of the report into `dir`.
pub(super) fn write_all(
    dir: &Path,
    report: &BenchReport,
    measured: &[Measured],
) -> Result<(), BenchError> {
    let json = serde_json::to_string_pretty(report)?;
    let path = dir.join("bench.json");
    crate::files::write_new(&path, (json + "\n").as_bytes())
        .map_err(io_err(format!("writing {}", path.display())))?;

    for m in measured {
        let path = dir.join(format!("{}.hgrm", m.row.id));
        let f = crate::files::create_new(&path)
            .map_err(io_err(format!("creating {}", path.display())))?;
        write_hgrm(&m.hist, BufWriter::new(f), 1000.0)
            .map_err(io_err(format!("writing {}", path.display())))?;
    }

    plot_rows(
        measured,
        |m| {
            m.row.kind == CaseKind::Roundtrip
                || matches!(m.stack_role, Some(StackRole::SensorToActuator { .. }))
        },
        &dir.join("latency.svg"),
        "Round-trip latency, one message outstanding",
    )?;
    plot_rows(
        measured,
        |m| m.row.kind == CaseKind::Cycle || m.stack_role == Some(StackRole::WakeUp),
        &dir.join("cycle.svg"),
        "Cycle wake-up latency at 1 kHz",
    )?;

    let path = dir.join("bench.md");
    crate::files::write_new(&path, markdown(report).as_bytes())
        .map_err(io_err(format!("writing {}", path.display())))?;
    Ok(())
}

/// The percentile plot of the rows `wanted` picks, labelled by id (and
/// payload), into `path`; nothing where it picks none.
fn plot_rows(
    measured: &[Measured],
    wanted: impl Fn(&Measured) -> bool,
    path: &Path,
    title: &str,
) -> Result<(), BenchError> {
    let label = |r: &CaseRow| {
        if r.payload_bytes > 0 {
            format!("{} ({} B)", r.id, r.payload_bytes)
        } else {
            r.id.clone()
        }
    };
    let picked: Vec<(String, &Measured)> = measured
        .iter()
        .filter(|m| wanted(m))
        .map(|m| (label(&m.row), m))
        .collect();
    if !picked.is_empty() {
        let series: Vec<(&str, &hdrhistogram::Histogram<u64>)> =
            picked.iter().map(|(l, m)| (l.as_str(), &m.hist)).collect();
        plot_percentiles(&series, path, title)?;
    }
    Ok(())
}

/// A latency in µs with three significant digits.
fn us(ns: u64) -> String {
    let v = ns as f64 / 1000.0;
    if v < 10.0 {
        format!("{v:.2}")
    } else if v < 100.0 {
        format!("{v:.1}")
    } else {
        format!("{v:.0}")
    }
}

fn table(out: &mut String, rows: &[&CaseRow]) {
    out.push_str(
        "| case | payload | count | p50 µs | p90 µs | p99 µs | p99.9 µs | max µs | CPU s bench | CPU s peer | cores busy |\n\
         | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |\n",
    );
    for r in rows {
        let cpu = |c: Option<f64>| c.map_or("–".to_owned(), |c| format!("{c:.2}"));
        let busy = if r.wall_s > 0.0 {
            format!("{:.2}", r.cpu_s / r.wall_s)
        } else {
            "–".into()
        };
        let payload = if r.payload_bytes > 0 {
            format!("{} B", r.payload_bytes)
        } else {
            "–".into()
        };
        let _ = writeln!(
            out,
            "| {} | {payload} | {} | {} | {} | {} | {} | {} | {} | {} | {busy} |",
            r.name,
            r.count,
            us(r.p50_ns),
            us(r.p90_ns),
            us(r.p99_ns),
            us(r.p999_ns),
            us(r.max_ns),
            cpu(r.cpu_bench_s),
            cpu(r.cpu_peer_s),
        );
    }
}

/// The medians over the slices of the rows run in slices (what the
/// cycle targets compare).
fn slice_medians(out: &mut String, rows: &[&CaseRow]) {
    let sliced: Vec<String> = rows
        .iter()
        .filter_map(|r| {
            let m = r.slices?;
            Some(format!(
                "{} {} / {} µs over {} slices",
                r.name,
                us(m.p50_ns),
                us(m.p99_ns),
                m.slices
            ))
        })
        .collect();
    if !sliced.is_empty() {
        let _ = writeln!(
            out,
            "Medians of the slices' p50 / p99: {}.\n",
            sliced.join("; ")
        );
    }
}

/// What this machine's noise means for the figures, in one sentence.
pub fn noise_sentence(report: &BenchReport) -> String {
    let m = &report.machine;
    let load = m.load_avg[0];
    let per_core = load / m.cores.max(1) as f64;
    let mut evidence = Vec::new();
    if let Some(b) = report.cases.iter().find(|c| c.name == "bare-loop") {
        evidence.push(format!(
            "the bare 1 kHz loop woke {} µs late at p50 and {} µs at p99 (max {} µs)",
            us(b.p50_ns),
            us(b.p99_ns),
            us(b.max_ns)
        ));
    }
    if let Some(f) = report.cases.iter().find(|c| c.name == "eventfd") {
        if f.p50_ns > 0 {
            evidence.push(format!(
                "the eventfd floor's p99.9 is {:.1}× its p50",
                f.p999_ns as f64 / f.p50_ns as f64
            ));
        }
    }
    let evidence = if evidence.is_empty() {
        String::new()
    } else {
        format!("; {}", evidence.join(" and "))
    };
    let mut reasons = Vec::new();
    if per_core > 0.5 {
        reasons.push(format!(
            "other work was running (load average {load:.2} on {} cores at the start)",
            m.cores
        ));
    }
    if !m.rt_granted {
        reasons
            .push("SCHED_FIFO was refused, so every loop ran under normal scheduling".to_owned());
    }
    if m.cores < 4 {
        reasons.push(format!(
            "{} cores cannot keep a spinning pair of processes apart from the rest of the system: any third \
             runnable task preempts a spinner for a whole time slice (milliseconds)",
            m.cores
        ));
    }
    if reasons.is_empty() {
        format!(
            "This machine was quiet (load average {load:.2} on {} cores at the start, SCHED_FIFO granted{evidence}): \
             the tails are mostly the kernel's and the transports' own, though absolute figures still move by several \
             per cent from run to run, so the ratios are the figures to compare.",
            m.cores
        )
    } else {
        format!(
            "This machine was noisy for real-time work: {}{evidence}. So the tails (p99 and beyond) mostly show other \
             tasks taking the CPU, not the transports: compare the cases of this run with each other (the ratios), \
             not with figures from another run or machine, and measure again on an idle machine with SCHED_FIFO \
             granted and isolated cores before quoting tail latencies.",
            reasons.join("; ")
        )
    }
}

/// `bench.md`.
pub fn markdown(report: &BenchReport) -> String {
    let mut out = String::new();
    let _ = writeln!(out, "# Latency and jitter benchmark\n");
    machine_section(&mut out, &report.machine);
    case_tables(&mut out, &report.cases);
    targets_section(&mut out, &report.targets);
    out.push_str("\n## Noise\n\n");
    out.push_str(&noise_sentence(report));
    method_section(&mut out, &report.cases);
    if !report.notes.is_empty() {
        out.push_str("\n## Notes\n\n");
        for n in &report.notes {
            let _ = writeln!(out, "- {n}");
        }
    }
    out.push_str(
        "\nFiles: `bench.json`, one `<case>.hgrm` per case (HdrHistogram percentile format, µs), \
         `latency.svg`, `cycle.svg`.\n",
    );
    out
}

/// The machine, the run's settings and how to reproduce it.
fn machine_section(out: &mut String, m: &MachineInfo) {
    let _ = writeln!(
        out,
        "{} UTC on `{}`: {} cores ({}), kernel {} (`{}`), SCHED_FIFO {} at priority {}, memory {}, \
         {} for the whole run, {}; load average {:.2} / {:.2} / {:.2} at the start.\n",
        m.date_utc,
        m.hostname,
        m.cores,
        m.cpu_model,
        m.kernel,
        m.kernel_version,
        if m.rt_granted { "granted" } else { "refused" },
        m.priority,
        if m.memory_locked { "locked" } else { "not locked" },
        m.cpu_dma_latency_us.map_or_else(
            || "no PM QoS request (the machine's own idle states)".to_string(),
            |us| format!("idle CPUs held to {us} µs wake-up by /dev/cpu_dma_latency, as in the stack's default")
        ),
        m.timer_slack_ns.map_or_else(
            || "the kernel's default timer slack (50 µs for normally scheduled threads)".to_string(),
            |ns| format!("timer slack {ns} ns in every process (inherited; SCHED_FIFO threads have none)")
        ),
        m.load_avg[0],
        m.load_avg[1],
        m.load_avg[2],
    );
    let _ = writeln!(
        out,
        "{} round trips recorded per case after {} warm-up ones{}; cycles for {} s each at 1 kHz. \
         Reproduce with `supervisor bench --out runs/bench{}`.\n",
        m.samples,
        m.warmup,
        if m.quick { " (quick mode)" } else { "" },
        m.cycle_s,
        if m.quick { " --quick" } else { "" },
    );
}

/// One table per kind of case that ran, the stack's with what its
/// sensor-to-actuator row covers.
fn case_tables(out: &mut String, cases: &[CaseRow]) {
    for (kind, heading) in [
        (
            CaseKind::Roundtrip,
            "## Transport round trips (two processes, one message outstanding)",
        ),
        (CaseKind::Cycle, "## Cycle wake-up latency at 1 kHz"),
        (CaseKind::Stack, "## The whole stack in real time"),
    ] {
        let rows: Vec<&CaseRow> = cases.iter().filter(|c| c.kind == kind).collect();
        if !rows.is_empty() {
            let _ = writeln!(out, "{heading}\n");
            table(out, &rows);
            out.push('\n');
            slice_medians(out, &rows);
        }
    }
    if cases
        .iter()
        .any(|r| r.kind == CaseKind::Stack && r.name == "stack-s2a")
    {
        out.push_str(
            "`stack-s2a` (sensor to actuator) runs from the plant stamping state k, just before it publishes \
             it, to the plant receiving the command that answers k: one round trip through the state and \
             command topics, waited for with the same strategy at both ends, so it compares with case 1's \
             state round trip of that strategy. On top of that round trip it includes the controller's \
             compute (taking the newest state and estimate, the control law, publishing; the \
             `stack-controller-compute` row) and the plant's wait loop (it waits for the command until its \
             next deadline); the state also goes to vision and the supervisor, which poll, so neither adds a \
             notification. Commands that come after the plant's next deadline have no sample. \
             `stack-wake-controller` is the one-way hand-off of the state to the controller (it has no timer, \
             so no target); the plant's and vision's wake-ups are timer wake-ups, compared with the bare \
             loop.\n\n",
        );
    }
}

/// The targets, met or missed.
fn targets_section(out: &mut String, targets: &[TargetCheck]) {
    out.push_str(
        "## Targets\n\n| target | measured | limit | result |\n| --- | ---: | ---: | --- |\n",
    );
    for t in targets {
        let _ = writeln!(
            out,
            "| {} | {} | ≤ {:.3} | {} |",
            t.what,
            t.value.map_or("–".into(), |v| format!("{v:.3}")),
            t.limit,
            match t.met {
                Some(true) => "met",
                Some(false) => "**missed**",
                None => "not measured",
            }
        );
    }
}

/// How each case ran, and what every case's timer and checks cover.
fn method_section(out: &mut String, cases: &[CaseRow]) {
    out.push_str("\n\n## How each case ran\n\n");
    for c in cases {
        let _ = writeln!(out, "- `{}`: {}", c.id, c.detail);
    }
    out.push_str(
        "\nThe timer covers send, wake-up, the echo and its receipt; the payload is written before it starts. \
         Every echo's sequence number and the sentinels at both ends are checked, and every 100th message is an \
         extra, untimed one whose whole payload both ends check. CPU time is over the recorded part: the bench's \
         measuring thread and the peer process; \"cores busy\" is their sum over the wall time.\n",
    );
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn utc_date_has_the_shape() {
        let d = utc_now();
        assert_eq!(d.len(), 19, "{d}");
        assert!(d.starts_with("20"), "{d}");
    }

    #[test]
    fn us_keeps_three_digits() {
        assert_eq!(us(1_234), "1.23");
        assert_eq!(us(12_345), "12.3");
        assert_eq!(us(123_456), "123");
    }
}
