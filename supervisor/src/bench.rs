//! `supervisor bench`: latency and jitter of the stack's transport and
//! cycle, side by side with the baselines a user would otherwise pick,
//! measured in one run on one machine.
//!
//! Absolute figures on a shared machine move from run to run; what a run
//! can show is how the cases compare with each other under the same
//! conditions. So every case runs in the same invocation, records into an
//! HdrHistogram of the same shape, and is reported with the same
//! percentiles, beside the CPU time it cost (spinning buys latency with a
//! core).
//!
//! # Cases
//!
//! 1. **Round trips** ([`BenchCase::RoundTrip`]), one message outstanding,
//!    between this process and a `bench-peer` process, with the stack's
//!    state sample ([`hand_bus::PlantState`], 248 bytes) and with a
//!    640×480 mono8 frame ([`BenchFrame`], 307,200 bytes):
//!    iceoryx2 spinning, blocking on an event, spin-then-block; a blocking
//!    Unix domain socket (seqpacket, or stream for the frame where the
//!    kernel's datagram limit forbids it); and the floor of a blocking
//!    cross-process wake-up, an eventfd ping-pong with no payload.
//!    The blocking hand-offs (`roundtrip::HANDOFF_GROUP`) run in
//!    interleaved slices, unpinned and, as
//!    [`BenchCase::PinnedRoundTrip`], with both ends pinned to one CPU
//!    and to two ([`Placement`]): a wake-up without and with an
//!    inter-processor interrupt.
//!    The eventfds and socket ends are created here and inherited by the
//!    peer (close-on-exec cleared in the child only, see `proc`), which is
//!    simpler than passing them over a socket and needs no shared mapping.
//! 2. **Cycles** ([`BenchCase::Cycle`]) at 1 kHz for 10 s (2 s quick):
//!    `hand_bus::PeriodicCycle` against a bare `clock_nanosleep
//!    (TIMER_ABSTIME)` loop, each in a peer process at the same priority;
//!    and [`BenchCase::Cyclictest`] where `cyclictest` is installed (a note
//!    in the report where it is not; never a failure).
//! 3. **The whole stack** in real time is measured by a [`StackRunner`]
//!    given to [`run_bench_with`]; its rows join the report as kind
//!    `"stack"`, and their ratios to case 1 and 2 are computed.
//!    [`RealtimeStack`] is the runner over [`crate::run::run`] that
//!    `supervisor bench` uses.
//!
//! # Measurement rules
//!
//! - The producer writes the payload where the transport wants it before
//!   the timer starts; the timer covers send, wake-up, the echo and its
//!   receipt.
//! - Every echo's sequence number, kind and sentinels at both ends of the
//!   payload are checked; every 100th message is an extra, untimed one whose
//!   whole payload both ends check. A lost or corrupt message fails the
//!   case (and the run) with what was expected and what came.
//! - Warm-up messages or cycles go first and are not recorded; histograms
//!   hold exactly the samples asked for, never a per-sample vector.
//! - CPU time: the bench thread's own (`RUSAGE_THREAD`) and the peer's
//!   (`RUSAGE_SELF`, reported by it on exit), over the recorded part.
//!
//! # Output in `--out DIR`
//!
//! `bench.json` (`machine`, `cases`, `ratios`), `bench.md` (tables, the
//! issue's targets met or missed, what this machine's noise means), one
//! `<id>.hgrm` per case, `latency.svg` (all round trips, percentile plot,
//! log scale) and `cycle.svg` (wake-up latencies).

mod cycle;
mod iox;
mod payload;
mod peer;
mod plain;
mod proc;
mod report;
mod roundtrip;
mod sock;
mod stack;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use hand_bus::{BusError, WaitStrategy};
use hdrhistogram::Histogram;
use indicatif::{ProgressBar, ProgressStyle};
use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::histogram::HistStats;
use crate::plot::PlotError;

pub use cycle::parse_cyclictest_histogram;
pub use payload::{BenchFrame, FRAME_BYTES, STATE_BYTES};
pub use peer::peer_main;
pub use report::{MachineInfo, TargetCheck};
pub use stack::RealtimeStack;

/// The cycle period of case 2: 1 kHz, the stack's rate.
pub const CYCLE_PERIOD_NS: u64 = 1_000_000;
/// Histogram range given to `cyclictest -h`, µs.
pub const CYCLICTEST_MAX_US: u64 = 10_000;
/// Samples per round-trip case when none are asked for.
pub const DEFAULT_SAMPLES: u64 = 100_000;
/// Samples per round-trip case in quick mode when none are asked for.
pub const QUICK_SAMPLES: u64 = 2_000;

/// An error of the bench. Each says what failed and what to do.
#[derive(Debug, Error)]
pub enum BenchError {
    /// The options cannot be run.
    #[error("invalid bench options: {0}")]
    Options(String),
    /// The peer binary is not where it is looked for.
    #[error(
        "the peer binary {} was not found; build it with `cargo build -p supervisor --bins` \
         (it is installed beside `supervisor`), or pass its path in BenchOptions::peer",
        path.display()
    )]
    PeerNotFound {
        /// Where it was looked for.
        path: PathBuf,
    },
    /// A case failed: a lost or corrupt message, a peer that died or hung.
    #[error("bench case {case} failed: {detail}")]
    Case {
        /// The case id.
        case: String,
        /// What happened, with the peer's own message when it has one.
        detail: String,
    },
    /// The iceoryx2 transport of `hand_bus` refused.
    #[error("{0}")]
    Bus(#[from] BusError),
    /// A file could not be written or a system resource created.
    #[error("{what}: {source}")]
    Io {
        /// What was being done.
        what: String,
        /// What the operating system said.
        source: std::io::Error,
    },
    /// A plot could not be drawn.
    #[error(transparent)]
    Plot(#[from] PlotError),
    /// The report could not be serialised.
    #[error("cannot write bench.json: {0}")]
    Json(#[from] serde_json::Error),
}

/// The transports of case 1.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Transport {
    /// iceoryx2 publish-subscribe, receiver spinning on the buffer.
    IoxSpin,
    /// iceoryx2 publish-subscribe, receiver blocking on the topic's futex
    /// word (the stack's default).
    IoxBlock,
    /// iceoryx2 publish-subscribe, receiver blocking on the iceoryx2 event
    /// (the stack's hand-off before the futex word).
    IoxBlockEvent,
    /// iceoryx2, spin for `spin_ns` then block: the stack's hybrid.
    IoxSpinThenBlock,
    /// iceoryx2, poll yielding the core for
    /// [`LOCKSTEP_YIELD_NS`](hand_stack::child::LOCKSTEP_YIELD_NS), then
    /// block: lockstep's hand-off.
    IoxYieldThenBlock,
    /// A blocking Unix domain socket.
    Uds,
    /// Two eventfds, no payload: the floor of a blocking wake-up.
    Eventfd,
}

impl Transport {
    /// Every transport, in report order.
    pub const ALL: [Transport; 7] = [
        Transport::IoxSpin,
        Transport::IoxBlock,
        Transport::IoxBlockEvent,
        Transport::IoxSpinThenBlock,
        Transport::IoxYieldThenBlock,
        Transport::Uds,
        Transport::Eventfd,
    ];

    /// The case name in the report.
    pub fn name(self) -> &'static str {
        match self {
            Transport::IoxSpin => "iceoryx2-spin",
            Transport::IoxBlock => "iceoryx2-block",
            Transport::IoxBlockEvent => "iceoryx2-block-event",
            Transport::IoxSpinThenBlock => "iceoryx2-spin-then-block",
            Transport::IoxYieldThenBlock => "iceoryx2-yield-then-block",
            Transport::Uds => "uds",
            Transport::Eventfd => "eventfd",
        }
    }

    /// The `hand_bus` wait strategy of an iceoryx2 transport.
    pub fn strategy(self, spin_ns: u64) -> Option<WaitStrategy> {
        match self {
            Transport::IoxSpin => Some(WaitStrategy::Spin),
            Transport::IoxBlock | Transport::IoxBlockEvent => Some(WaitStrategy::Block),
            Transport::IoxSpinThenBlock => Some(WaitStrategy::SpinThenBlock { spin_ns }),
            Transport::IoxYieldThenBlock => Some(WaitStrategy::YieldThenBlock {
                yield_ns: hand_stack::child::LOCKSTEP_YIELD_NS,
            }),
            Transport::Uds | Transport::Eventfd => None,
        }
    }

    /// The iceoryx2 transport that waits with `strategy` (to compare the
    /// stack's latency with the raw round trip of its strategy).
    pub fn for_strategy(strategy: WaitStrategy) -> Transport {
        match strategy {
            WaitStrategy::Spin => Transport::IoxSpin,
            WaitStrategy::Block => Transport::IoxBlock,
            WaitStrategy::SpinThenBlock { .. } => Transport::IoxSpinThenBlock,
            WaitStrategy::YieldThenBlock { .. } => Transport::IoxYieldThenBlock,
        }
    }

    /// Whether the receiver polls the buffer before it blocks (if at all).
    pub fn spins(self) -> bool {
        matches!(
            self,
            Transport::IoxSpin | Transport::IoxSpinThenBlock | Transport::IoxYieldThenBlock
        )
    }

    fn peer_arg(self) -> &'static str {
        match self {
            Transport::IoxSpin
            | Transport::IoxBlock
            | Transport::IoxSpinThenBlock
            | Transport::IoxYieldThenBlock => "iceoryx2",
            Transport::IoxBlockEvent => "iceoryx2-event",
            Transport::Uds => "uds",
            Transport::Eventfd => "eventfd",
        }
    }
}

/// What a round trip carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Payload {
    /// The stack's state sample, `hand_bus::PlantState`.
    State,
    /// A 640×480 mono8 camera frame, [`BenchFrame`].
    Frame,
    /// Nothing (the eventfd floor).
    Empty,
}

impl Payload {
    /// Payload size in bytes.
    pub fn bytes(self) -> usize {
        match self {
            Payload::State => STATE_BYTES,
            Payload::Frame => FRAME_BYTES,
            Payload::Empty => 0,
        }
    }

    /// `state`, `frame` or `none`.
    pub fn label(self) -> &'static str {
        match self {
            Payload::State => "state",
            Payload::Frame => "frame",
            Payload::Empty => "none",
        }
    }
}

/// Where the two ends of a pinned round trip run (`sched_setaffinity`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Placement {
    /// Both on one CPU: the wake-up needs no inter-processor interrupt
    /// (the woken end runs when the waker blocks).
    SameCore,
    /// On two CPUs: every wake-up is an inter-processor interrupt (on a
    /// VM, a VM exit).
    CrossCore,
}

impl Placement {
    /// `same-core` or `cross-core`, the suffix of the case's id.
    pub fn label(self) -> &'static str {
        match self {
            Placement::SameCore => "same-core",
            Placement::CrossCore => "cross-core",
        }
    }
}

/// The loops of case 2.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum CycleKind {
    /// `hand_bus::PeriodicCycle`, the stack's own cycle.
    Periodic,
    /// A bare `clock_nanosleep(TIMER_ABSTIME)` loop.
    Bare,
}

/// One case of cases 1 and 2. Case 3 comes from a [`StackRunner`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum BenchCase {
    /// A ping-pong between two processes.
    RoundTrip {
        /// How.
        transport: Transport,
        /// With what.
        payload: Payload,
    },
    /// A 1 kHz cycle in a process of its own.
    Cycle(CycleKind),
    /// `cyclictest`, where installed.
    Cyclictest,
    /// The floor of the spinning state round trip: iceoryx2's plain
    /// publish-subscribe, no `hand_bus` layer, two threads on two cores.
    PlainSpin,
    /// A blocking hand-off of `roundtrip::HANDOFF_GROUP` with both ends
    /// pinned to one CPU or two (the spinning cases are never put on one
    /// core, where two spinners at SCHED_FIFO never yield: they always run
    /// cross-core).
    PinnedRoundTrip {
        /// How.
        transport: Transport,
        /// With what.
        payload: Payload,
        /// Where.
        placement: Placement,
    },
}

impl BenchCase {
    /// Every case of cases 1 and 2, in report order: the state sample
    /// first, then the frame, the floor, the cycles.
    pub fn all() -> Vec<BenchCase> {
        let mut v = Vec::new();
        for payload in [Payload::State, Payload::Frame] {
            for transport in [
                Transport::IoxSpin,
                Transport::IoxBlock,
                Transport::IoxSpinThenBlock,
                Transport::Uds,
            ] {
                v.push(BenchCase::RoundTrip { transport, payload });
            }
        }
        v.insert(
            2,
            BenchCase::RoundTrip {
                transport: Transport::IoxBlockEvent,
                payload: Payload::State,
            },
        );
        v.push(BenchCase::RoundTrip {
            transport: Transport::Eventfd,
            payload: Payload::Empty,
        });
        for placement in [Placement::SameCore, Placement::CrossCore] {
            for (transport, payload) in roundtrip::HANDOFF_GROUP {
                v.push(BenchCase::PinnedRoundTrip {
                    transport,
                    payload,
                    placement,
                });
            }
        }
        v.push(BenchCase::PlainSpin);
        v.push(BenchCase::Cycle(CycleKind::Periodic));
        v.push(BenchCase::Cycle(CycleKind::Bare));
        v.push(BenchCase::Cyclictest);
        v
    }

    /// The case name in `bench.json` (several cases share one, told apart
    /// by `payload_bytes`).
    pub fn name(&self) -> &'static str {
        match self {
            BenchCase::RoundTrip { transport, .. } => transport.name(),
            BenchCase::Cycle(CycleKind::Periodic) => "periodic-cycle",
            BenchCase::Cycle(CycleKind::Bare) => "bare-loop",
            BenchCase::Cyclictest => "cyclictest",
            BenchCase::PlainSpin => "iceoryx2-plain-spin",
            BenchCase::PinnedRoundTrip {
                transport,
                placement,
                ..
            } => pinned_name(*transport, *placement),
        }
    }

    /// The unique id: the name, plus `-state` or `-frame` for a payload.
    /// The `.hgrm` file is `<id>.hgrm`.
    pub fn id(&self) -> String {
        match self {
            BenchCase::RoundTrip {
                transport,
                payload: p @ (Payload::State | Payload::Frame),
            } => format!("{}-{}", transport.name(), p.label()),
            BenchCase::PlainSpin => format!("{}-state", self.name()),
            BenchCase::PinnedRoundTrip {
                transport,
                payload,
                placement,
            } => format!(
                "{}-{}",
                BenchCase::RoundTrip {
                    transport: *transport,
                    payload: *payload
                }
                .id(),
                placement.label()
            ),
            other => other.name().to_owned(),
        }
    }
}

/// The name of a pinned blocking hand-off (its own, so that the report
/// never takes it for the unpinned case).
fn pinned_name(transport: Transport, placement: Placement) -> &'static str {
    match (transport, placement) {
        (Transport::IoxBlock, Placement::SameCore) => "iceoryx2-block-same-core",
        (Transport::IoxBlock, Placement::CrossCore) => "iceoryx2-block-cross-core",
        (Transport::IoxBlockEvent, Placement::SameCore) => "iceoryx2-block-event-same-core",
        (Transport::IoxBlockEvent, Placement::CrossCore) => "iceoryx2-block-event-cross-core",
        (Transport::Eventfd, Placement::SameCore) => "eventfd-same-core",
        (Transport::Eventfd, Placement::CrossCore) => "eventfd-cross-core",
        // Refused by `BenchOptions::validate`.
        _ => "pinned-round-trip",
    }
}

/// What `supervisor bench` was asked for.
#[derive(Debug, Clone)]
pub struct BenchOptions {
    /// Directory of the report (created if missing).
    pub out: PathBuf,
    /// Short run: 2 s of cycles, shorter warm-up.
    pub quick: bool,
    /// Recorded round trips per case of case 1.
    pub samples: u64,
    /// Warm-up round trips per case; `None`: 10 % of `samples`, at least
    /// 1000 (at most 200 in quick mode).
    pub warmup: Option<u64>,
    /// Seconds of each cycle case; `None`: 10, or 2 in quick mode.
    pub cycle_s: Option<f64>,
    /// `SCHED_FIFO` priority of the cycle loops (and cyclictest).
    pub priority: u8,
    /// Spin time of the spin-then-block cases, ns (the stack's default).
    pub spin_ns: u64,
    /// The `bench-peer` binary; `None`: beside the current executable.
    pub peer: Option<PathBuf>,
    /// Which cases; `None`: [`BenchCase::all`].
    pub cases: Option<Vec<BenchCase>>,
    /// Show a progress bar on standard error (hidden anyway when it is not
    /// a terminal).
    pub progress: bool,
    /// The PM QoS request on `/dev/cpu_dma_latency` the bench holds from
    /// its start to its end, µs, so that every case (the floors, the
    /// cycles, cyclictest, the stack) runs under the same set-up as the
    /// stack's default; `None`: none (the machine's own idle states).
    pub cpu_dma_latency_us: Option<u32>,
    /// The timer slack the bench sets on itself at its start, ns, which
    /// every peer process and cyclictest inherit (the stack's default,
    /// `[realtime] timer_slack_ns`); `None`: the kernel's default.
    pub timer_slack_ns: Option<u64>,
}

impl BenchOptions {
    /// Options for `supervisor bench --out out [--quick]` with the default
    /// number of samples.
    pub fn new(out: impl Into<PathBuf>, quick: bool) -> Self {
        Self {
            out: out.into(),
            quick,
            samples: if quick {
                QUICK_SAMPLES
            } else {
                DEFAULT_SAMPLES
            },
            warmup: None,
            cycle_s: None,
            priority: 80,
            spin_ns: 50_000,
            peer: None,
            cases: None,
            progress: true,
            cpu_dma_latency_us: Some(0),
            timer_slack_ns: Some(1),
        }
    }

    /// The warm-up round trips per case.
    pub fn warmup(&self) -> u64 {
        self.warmup.unwrap_or(if self.quick {
            (self.samples / 10).clamp(1, 200)
        } else {
            (self.samples / 10).max(1000)
        })
    }

    /// Seconds of each cycle case.
    pub fn cycle_s(&self) -> f64 {
        self.cycle_s.unwrap_or(if self.quick { 2.0 } else { 10.0 })
    }

    /// Recorded cycles per cycle case.
    pub fn cycles(&self) -> u64 {
        (self.cycle_s() * 1e9 / CYCLE_PERIOD_NS as f64).round() as u64
    }

    /// Warm-up cycles per cycle case.
    pub fn cycle_warmup(&self) -> u64 {
        if self.quick {
            100
        } else {
            500
        }
    }

    /// Units of the progress bar for `case`: its warm-up and recorded
    /// round trips or cycles.
    fn progress_units(&self, case: &BenchCase) -> u64 {
        match case {
            BenchCase::RoundTrip { .. }
            | BenchCase::PinnedRoundTrip { .. }
            | BenchCase::PlainSpin => self.warmup() + self.samples,
            BenchCase::Cycle(_) | BenchCase::Cyclictest => self.cycle_warmup() + self.cycles(),
        }
    }

    fn validate(&self) -> Result<(), BenchError> {
        if self.samples == 0 {
            return Err(BenchError::Options(
                "--samples must be at least 1 (e.g. 2000 for a quick look, 100000 for tails)"
                    .into(),
            ));
        }
        let c = self.cycle_s();
        if !(c.is_finite() && c > 0.0 && c <= 3600.0) {
            return Err(BenchError::Options(format!(
                "cycle_s {c} is outside (0, 3600] s"
            )));
        }
        let pinned_spinner = self.cases.iter().flatten().find(|c| {
            matches!(c, BenchCase::PinnedRoundTrip { transport, payload, .. }
                if !roundtrip::HANDOFF_GROUP.contains(&(*transport, *payload)))
        });
        if let Some(c) = pinned_spinner {
            return Err(BenchError::Options(format!(
                "{} cannot be pinned: only the blocking hand-offs (iceoryx2-block and iceoryx2-block-event with the state sample, eventfd) run pinned; a spinning pair on one core at SCHED_FIFO never yields",
                c.id()
            )));
        }
        if !(1..=99).contains(&self.priority) {
            return Err(BenchError::Options(format!(
                "priority {} is outside 1..=99 (SCHED_FIFO)",
                self.priority
            )));
        }
        Ok(())
    }
}

/// The kind of a report row.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum CaseKind {
    /// Case 1.
    Roundtrip,
    /// Case 2.
    Cycle,
    /// Case 3.
    Stack,
}

/// One row of `bench.json`'s `cases`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CaseRow {
    /// Case name, e.g. `iceoryx2-spin` (shared by the payloads).
    pub name: String,
    /// Unique id, the `.hgrm` file's stem, e.g. `iceoryx2-spin-frame`.
    pub id: String,
    /// Payload size, bytes (0 for cycles and the eventfd floor).
    pub payload_bytes: usize,
    /// roundtrip, cycle or stack.
    pub kind: CaseKind,
    /// Samples recorded.
    pub count: u64,
    /// Median, ns.
    pub p50_ns: u64,
    /// 90th percentile, ns.
    pub p90_ns: u64,
    /// 99th percentile, ns.
    pub p99_ns: u64,
    /// 99.9th percentile, ns.
    pub p999_ns: u64,
    /// Maximum, ns.
    pub max_ns: u64,
    /// CPU time of every process of the case over the recorded part, s.
    pub cpu_s: f64,
    /// Of which the bench's (the measuring thread), s; `None` where the
    /// bench only waits (cycles).
    pub cpu_bench_s: Option<f64>,
    /// Of which the peer's (or the cycle process's), s.
    pub cpu_peer_s: Option<f64>,
    /// Wall time of the recorded part, s (CPU / wall = cores kept busy).
    pub wall_s: f64,
    /// How the case was run.
    pub detail: String,
    /// A cycle case run in slices: the median over the slices of each
    /// slice's p50 and p99 (what the cycle targets compare).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub slices: Option<SliceMedians>,
    /// A pinned round trip: where it was asked to run and where its two
    /// ends did run.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pinned: Option<PinnedCpus>,
}

/// Where a pinned round trip's two ends ran, as they reported it
/// (`sched_getcpu` at the end of every slice; the peer also at its start).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct PinnedCpus {
    /// Same core or cross core.
    pub placement: Placement,
    /// The CPU the bench's measuring thread was pinned to.
    pub bench_cpu: usize,
    /// The CPU the peer was pinned to.
    pub peer_cpu: usize,
    /// The CPUs the bench's thread was seen on, ascending.
    pub bench_ran_on: Vec<usize>,
    /// The CPUs the peer was seen on, ascending.
    pub peer_ran_on: Vec<usize>,
}

/// The medians over a cycle case's slices of their percentiles.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct SliceMedians {
    /// Slices run.
    pub slices: u64,
    /// Median of the slices' p50, ns.
    pub p50_ns: u64,
    /// Median of the slices' p99, ns.
    pub p99_ns: u64,
}

/// Everything a run produced; `bench.json` is its `machine`, `cases` and
/// `ratios`.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct BenchReport {
    /// The machine and the run's settings.
    pub machine: MachineInfo,
    /// One row per case, in the order they ran.
    pub cases: Vec<CaseRow>,
    /// The comparisons of the issue, see [`report`].
    pub ratios: BTreeMap<String, f64>,
    /// The targets, met or missed (in `bench.md`).
    #[serde(skip)]
    pub targets: Vec<TargetCheck>,
    /// Notes: skipped cases, warnings.
    #[serde(skip)]
    pub notes: Vec<String>,
}

impl BenchReport {
    /// The row of case `id`.
    pub fn case(&self, id: &str) -> Option<&CaseRow> {
        self.cases.iter().find(|c| c.id == id)
    }
}

/// What a row of case 3 measured.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StackRole {
    /// Sensor-to-actuator latency; compared with the state round trip of
    /// the same wait strategy.
    SensorToActuator {
        /// The wait strategy the stack ran with.
        strategy: WaitStrategy,
    },
    /// A process's cycle wake-up latency; compared with the bare loop.
    WakeUp,
    /// Reported beside the others, with no target (e.g. the controller's
    /// compute, part of the sensor-to-actuator latency).
    Info,
}

/// One histogram of case 3.
#[derive(Debug, Clone)]
pub struct StackRow {
    /// Row name, e.g. `stack-s2a` or `stack-wake-plant`; also the id.
    pub name: String,
    /// What it measures.
    pub role: StackRole,
    /// Payload size for the report (the state sample for latency rows).
    pub payload_bytes: usize,
    /// The histogram, ns.
    pub hist: Histogram<u64>,
    /// CPU time of the processes it covers, s.
    pub cpu_s: f64,
    /// Wall time of the recorded part, s.
    pub wall_s: f64,
    /// How it was run.
    pub detail: String,
    /// A row merged from slices: their count and the medians of their
    /// percentiles.
    pub slices: Option<SliceMedians>,
}

/// What a [`StackRunner`] gets.
pub struct StackContext<'a> {
    /// The report directory (the runner may write its own files there).
    pub out: &'a Path,
    /// How long to run the stack, s (10, or 2 in quick mode).
    pub duration_s: f64,
    /// Quick mode.
    pub quick: bool,
    /// `SCHED_FIFO` priority the cycles of case 2 used.
    pub priority: u8,
    /// The bench's progress bar; the runner may `inc` it by up to
    /// [`StackRunner::progress_units`].
    pub progress: &'a ProgressBar,
}

/// The hook for case 3: runs the whole stack in real-time mode and returns
/// its histograms (sensor-to-actuator latency, each process's wake-up).
pub trait StackRunner {
    /// Units of progress the runner will report (e.g. its cycles).
    fn progress_units(&self, ctx_duration_s: f64) -> u64 {
        (ctx_duration_s * 1000.0) as u64
    }

    /// Runs the stack; rows are appended to the report as kind `stack`.
    fn run(&mut self, ctx: &StackContext<'_>) -> Result<Vec<StackRow>, BenchError>;
}

/// A histogram with its row, kept until the report is written.
pub(crate) struct Measured {
    pub row: CaseRow,
    pub hist: Histogram<u64>,
    pub stack_role: Option<StackRole>,
}

/// CPU and wall time of a case's recorded part.
struct Costs {
    bench_s: Option<f64>,
    peer_s: Option<f64>,
    wall_s: f64,
}

fn row(
    name: &str,
    id: String,
    payload_bytes: usize,
    kind: CaseKind,
    hist: &Histogram<u64>,
    costs: Costs,
    detail: String,
) -> CaseRow {
    let Costs {
        bench_s,
        peer_s,
        wall_s,
    } = costs;
    let s = HistStats::from_histogram(hist);
    CaseRow {
        name: name.to_owned(),
        id,
        payload_bytes,
        kind,
        count: s.count,
        p50_ns: s.p50_ns,
        p90_ns: s.p90_ns,
        p99_ns: s.p99_ns,
        p999_ns: s.p999_ns,
        max_ns: s.max_ns,
        cpu_s: bench_s.unwrap_or(0.0) + peer_s.unwrap_or(0.0),
        cpu_bench_s: bench_s,
        cpu_peer_s: peer_s,
        wall_s,
        detail,
        slices: None,
        pinned: None,
    }
}

/// Runs cases 1 and 2 and writes the report; see the module docs.
pub fn run_bench(opts: &BenchOptions) -> Result<BenchReport, BenchError> {
    run_bench_with(opts, None)
}

/// [`run_bench`], plus case 3 from `stack` when given.
pub fn run_bench_with(
    opts: &BenchOptions,
    stack: Option<&mut dyn StackRunner>,
) -> Result<BenchReport, BenchError> {
    opts.validate()?;
    std::fs::create_dir_all(&opts.out).map_err(|source| BenchError::Io {
        what: format!("creating the report directory {}", opts.out.display()),
        source,
    })?;
    let peer_exe = proc::find_peer(opts.peer.as_deref())?;
    let mut notes = Vec::new();
    // Held by this process until it exits, and the timer slack inherited
    // by every process it starts: every case below runs under them.
    let pm_qos = hand_bus::apply_rt(&hand_bus::RtConfig {
        cpu_dma_latency_us: opts.cpu_dma_latency_us,
        timer_slack_ns: opts.timer_slack_ns,
        ..hand_bus::RtConfig::default()
    });
    notes.extend(pm_qos.warnings);
    match hand_bus::cleanup_stale_resources() {
        Ok(r) => notes.extend(r.warnings),
        Err(e) => notes.push(format!("stale iceoryx2 resources not checked: {e}")),
    }
    let mut machine = MachineInfo::probe(opts);
    machine.cpu_dma_latency_us = pm_qos.cpu_dma_latency_us;
    machine.timer_slack_ns = pm_qos.timer_slack_ns;
    let cases = opts.cases.clone().unwrap_or_else(BenchCase::all);
    let stack_units = stack
        .as_deref()
        .map_or(0, |s| s.progress_units(opts.cycle_s()));
    let pb = progress_bar(opts, &cases, stack_units);

    let mut run = CaseRun::new(opts, &peer_exe, &pb, machine, notes, &cases);
    for (i, case) in cases.iter().enumerate() {
        pb.set_message(case.id());
        match *case {
            BenchCase::RoundTrip { transport, payload } => run.round_trip(i, transport, payload)?,
            BenchCase::PinnedRoundTrip {
                transport,
                payload,
                placement,
            } => run.pinned_round_trip(i, transport, payload, placement)?,
            BenchCase::Cycle(kind) => run.cycle(kind)?,
            BenchCase::Cyclictest => run.cyclictest()?,
            BenchCase::PlainSpin => run.plain_spin(i)?,
        }
    }
    if let Some(cf) = run.cycle_fifo {
        run.machine.rt_granted = cf;
    }
    if let Some(runner) = stack {
        run.stack(runner)?;
    }
    pb.finish_and_clear();

    let report = report::assemble(run.machine, &run.measured, run.notes);
    report::write_all(&opts.out, &report, &run.measured)?;
    Ok(report)
}

/// `detail`, and where the round trip ran when it was pinned.
fn pinned_detail(detail: String, pin: Option<roundtrip::CpuPair>) -> String {
    match pin {
        Some(p) => format!(
            "{detail}; the bench's thread pinned to CPU {}, the peer to CPU {} (a spinning pair runs cross-core only)",
            p.bench, p.peer
        ),
        None => detail,
    }
}

/// `warmup + samples` round trips of the plain iceoryx2 floor (see
/// `plain`), as a round-trip result.
fn plain_result(
    id: &str,
    tag: &str,
    samples: u64,
    warmup: u64,
    pb: &ProgressBar,
) -> Result<roundtrip::RoundTripResult, BenchError> {
    let r = plain::run(tag, samples, warmup).map_err(|detail| BenchError::Case {
        case: id.to_owned(),
        detail,
    })?;
    pb.inc(warmup + samples);
    Ok(roundtrip::RoundTripResult {
        hist: r.hist,
        cpu_bench_s: r.cpu_bench_s,
        cpu_peer_s: r.cpu_echo_s,
        wall_s: r.wall_s,
        detail: "iceoryx2 publish-subscribe as in its own example (service defaults, loan_uninit, \
                 write_payload, send; receive polled), no hand_bus layer; both ends spin, in two \
                 threads of the bench pinned to CPUs 0 and 1 (CPU s peer: the echo thread's)"
            .into(),
        bench_cpus: vec![0],
        peer_cpus: vec![1],
        slices: None,
    })
}

/// The bench's progress bar, `stack_units` long for case 3 beside the
/// units of `cases`.
fn progress_bar(opts: &BenchOptions, cases: &[BenchCase], stack_units: u64) -> ProgressBar {
    let total: u64 = cases.iter().map(|c| opts.progress_units(c)).sum::<u64>() + stack_units;
    let pb = if opts.progress {
        ProgressBar::new(total)
    } else {
        ProgressBar::hidden()
    };
    pb.set_style(
        ProgressStyle::with_template(
            "{spinner} [{elapsed_precise}] {wide_bar} {percent:>3}% {msg}",
        )
        .expect("a valid template")
        .progress_chars("=> "),
    );
    pb
}

/// The cycle cases of `cases` to run interleaved: the loops, and
/// cyclictest where it is installed, when at least two of them are asked
/// for.
fn interleaved_cycle_cases(cases: &[BenchCase]) -> Vec<BenchCase> {
    let v: Vec<BenchCase> = cases
        .iter()
        .copied()
        .filter(|c| match c {
            BenchCase::Cycle(_) => true,
            BenchCase::Cyclictest => cycle::find_cyclictest().is_some(),
            BenchCase::RoundTrip { .. }
            | BenchCase::PinnedRoundTrip { .. }
            | BenchCase::PlainSpin => false,
        })
        .collect();
    if v.len() >= 2 {
        v
    } else {
        Vec::new()
    }
}

/// One run of the bench while its cases run: what they measured, and what
/// the cycles learned about the machine.
struct CaseRun<'a> {
    opts: &'a BenchOptions,
    peer_exe: &'a Path,
    pb: &'a ProgressBar,
    /// Numbers the runs of one process apart in the iceoryx2 service names.
    run_no: u64,
    machine: MachineInfo,
    notes: Vec<String>,
    measured: Vec<Measured>,
    /// Whether every cycle process got `SCHED_FIFO`; `None` before the
    /// first.
    cycle_fifo: Option<bool>,
    /// The cycle cases run interleaved (see `cycle::run_interleaved`):
    /// both loops and cyclictest where it is installed, when at least two
    /// of them are in the list. The first of them to be reached runs them
    /// all; the others find their results in `cycle_done`.
    interleaved: Vec<BenchCase>,
    cycle_done: Vec<(BenchCase, cycle::MemberResult)>,
    /// With every blocking hand-off of `roundtrip::HANDOFF_GROUP` in the
    /// list: those, and the pinned ones of the list that this machine's
    /// CPUs allow, each with its CPUs, run interleaved in slices; the
    /// later ones find their results (by case id) in `handoff_done`.
    handoff_group: Vec<(BenchCase, Option<roundtrip::CpuPair>)>,
    handoff_done: Vec<(String, roundtrip::RoundTripResult)>,
    /// The CPUs the bench may run on, where the pinned cases pick theirs.
    allowed_cpus: Vec<usize>,
    /// Every case of [`SPIN_GROUP`] is in the list: they run interleaved
    /// in slices, the later ones find their results in `spin_done`.
    spin_group: bool,
    spin_done: Vec<(String, roundtrip::RoundTripResult)>,
}

/// The spinning state and frame round trips and their floor, run
/// interleaved in slices: their ratios compare the same moments of the
/// machine (a 2-vCPU VM's spinning round trip moved between about 1.2 and
/// 2.8 µs from one run to the next, whatever the sample).
const SPIN_GROUP: [BenchCase; 3] = [
    BenchCase::RoundTrip {
        transport: Transport::IoxSpin,
        payload: Payload::State,
    },
    BenchCase::RoundTrip {
        transport: Transport::IoxSpin,
        payload: Payload::Frame,
    },
    BenchCase::PlainSpin,
];

impl<'a> CaseRun<'a> {
    fn new(
        opts: &'a BenchOptions,
        peer_exe: &'a Path,
        pb: &'a ProgressBar,
        machine: MachineInfo,
        notes: Vec<String>,
        cases: &[BenchCase],
    ) -> Self {
        static RUN: AtomicU64 = AtomicU64::new(0);
        let allowed_cpus = proc::allowed_cpus();
        CaseRun {
            opts,
            peer_exe,
            pb,
            run_no: RUN.fetch_add(1, Ordering::Relaxed),
            machine,
            notes,
            measured: Vec::new(),
            cycle_fifo: None,
            interleaved: interleaved_cycle_cases(cases),
            cycle_done: Vec::new(),
            handoff_group: roundtrip::handoff_group(cases, &allowed_cpus),
            handoff_done: Vec::new(),
            allowed_cpus,
            spin_group: SPIN_GROUP.iter().all(|c| cases.contains(c)),
            spin_done: Vec::new(),
        }
    }

    /// The slices of the interleaved cycle cases (at least 5: each
    /// cycle target is a median over slices).
    fn segments(&self) -> u64 {
        if self.opts.quick {
            5
        } else {
            10
        }
    }

    /// The wall time of a cycle case's recorded cycles, s.
    fn cycle_wall_s(&self) -> f64 {
        self.opts.cycles() as f64 * CYCLE_PERIOD_NS as f64 * 1e-9
    }

    /// Case 1: the round trip of `payload` over `transport`, the `index`th
    /// case of the run.
    fn round_trip(
        &mut self,
        index: usize,
        transport: Transport,
        payload: Payload,
    ) -> Result<(), BenchError> {
        let case = BenchCase::RoundTrip { transport, payload };
        let id = case.id();
        let payload = if transport == Transport::Eventfd {
            Payload::Empty
        } else if payload == Payload::Empty {
            return Err(BenchError::Options(format!(
                "{} needs a payload (state or frame)",
                transport.name()
            )));
        } else {
            payload
        };
        let tag = format!("bench{}-{}-{index}", std::process::id(), self.run_no);
        let r = if self.spin_group && SPIN_GROUP.contains(&case) {
            self.spin_result(case, &tag)?
        } else {
            let pin = self.spin_pin(transport);
            let plan = self.plan(&id, (transport, payload), &tag, pin);
            let mut r = self.round_trip_result(&plan)?;
            r.detail = pinned_detail(r.detail, pin);
            r
        };
        self.push_round_trip(case, payload, r, None)
    }

    /// A spinning pair always runs cross-core, where there are two CPUs:
    /// on one, the spinner holds the core its peer needs to answer (the
    /// spin-then-block state case took 112 µs where the kernel had put
    /// both ends on one core, 2.6 µs across two).
    fn spin_pin(&self, transport: Transport) -> Option<roundtrip::CpuPair> {
        transport
            .spins()
            .then(|| roundtrip::cpu_pair(Placement::CrossCore, &self.allowed_cpus))
            .flatten()
    }

    /// The plan of round trip `id` with the run's samples and warm-up.
    fn plan<'p>(
        &self,
        id: &'p str,
        (transport, payload): (Transport, Payload),
        tag: &'p str,
        pin: Option<roundtrip::CpuPair>,
    ) -> roundtrip::RoundTripPlan<'p>
    where
        'a: 'p,
    {
        roundtrip::RoundTripPlan {
            case: id,
            transport,
            payload,
            samples: self.opts.samples,
            warmup: self.opts.warmup(),
            spin_ns: self.opts.spin_ns,
            peer_exe: self.peer_exe,
            tag,
            pin,
        }
    }

    /// The result of `case` of [`SPIN_GROUP`]: kept from, or run now with,
    /// the interleaved slices of the whole group.
    fn spin_result(
        &mut self,
        case: BenchCase,
        tag: &str,
    ) -> Result<roundtrip::RoundTripResult, BenchError> {
        let id = case.id();
        if let Some(k) = self.spin_done.iter().position(|(i, _)| *i == id) {
            return Ok(self.spin_done.swap_remove(k).1);
        }
        let ids = SPIN_GROUP.map(|c| c.id());
        let members: Vec<(&str, u64)> = ids
            .iter()
            .map(|i| (i.as_str(), self.opts.samples))
            .collect();
        let pin = self.spin_pin(Transport::IoxSpin);
        let warmup = self.opts.warmup();
        let results = roundtrip::interleave(
            &members,
            self.segments(),
            "the other spinning round trips",
            |i, k, n| {
                let slice_tag = format!("{tag}-{}-s{k}", ids[i]);
                match SPIN_GROUP[i] {
                    BenchCase::RoundTrip { transport, payload } => {
                        let plan = roundtrip::RoundTripPlan {
                            samples: n,
                            ..self.plan(&ids[i], (transport, payload), &slice_tag, pin)
                        };
                        let mut r = roundtrip::run(&plan, self.pb)?;
                        r.detail = pinned_detail(r.detail, pin);
                        Ok(r)
                    }
                    _ => plain_result(&ids[i], &slice_tag, n, warmup, self.pb),
                }
            },
        )?;
        for (i, r) in ids.into_iter().zip(results) {
            if i == id {
                return Ok(r);
            }
            self.spin_done.push((i, r));
        }
        unreachable!("{id} is in the spin group")
    }

    /// Case 1, a blocking hand-off with both ends pinned to the CPUs of
    /// `placement`; skipped with a note where only one CPU is allowed
    /// for two.
    fn pinned_round_trip(
        &mut self,
        index: usize,
        transport: Transport,
        payload: Payload,
        placement: Placement,
    ) -> Result<(), BenchError> {
        let case = BenchCase::PinnedRoundTrip {
            transport,
            payload,
            placement,
        };
        let id = case.id();
        let opts = self.opts;
        let Some(pin) = roundtrip::cpu_pair(placement, &self.allowed_cpus) else {
            let note = format!(
                "the cross-core cases were skipped: this process may run on CPU {:?} only (sched_getaffinity)",
                self.allowed_cpus
            );
            if !self.notes.contains(&note) {
                self.notes.push(note);
            }
            self.pb.inc(opts.progress_units(&case));
            return Ok(());
        };
        let tag = format!("bench{}-{}-{index}", std::process::id(), self.run_no);
        let plan = roundtrip::RoundTripPlan {
            case: &id,
            transport,
            payload,
            samples: opts.samples,
            warmup: opts.warmup(),
            spin_ns: opts.spin_ns,
            peer_exe: self.peer_exe,
            tag: &tag,
            pin: Some(pin),
        };
        let mut r = self.round_trip_result(&plan)?;
        r.detail = format!(
            "{}; {}: the bench's thread pinned to CPU {}, the peer to CPU {} (seen on CPUs {:?} and {:?})",
            r.detail,
            placement.label(),
            pin.bench,
            pin.peer,
            r.bench_cpus,
            r.peer_cpus
        );
        let pinned = PinnedCpus {
            placement,
            bench_cpu: pin.bench,
            peer_cpu: pin.peer,
            bench_ran_on: r.bench_cpus.clone(),
            peer_ran_on: r.peer_cpus.clone(),
        };
        self.push_round_trip(case, payload, r, Some(pinned))
    }

    /// The row of round trip `case` from its result `r`, which must hold
    /// exactly the samples asked for.
    fn push_round_trip(
        &mut self,
        case: BenchCase,
        payload: Payload,
        r: roundtrip::RoundTripResult,
        pinned: Option<PinnedCpus>,
    ) -> Result<(), BenchError> {
        let id = case.id();
        let count = r.hist.len();
        if count != self.opts.samples {
            return Err(BenchError::Case {
                case: id,
                detail: format!("{count} samples recorded, {} asked for", self.opts.samples),
            });
        }
        let mut row = row(
            case.name(),
            id,
            payload.bytes(),
            CaseKind::Roundtrip,
            &r.hist,
            Costs {
                bench_s: Some(r.cpu_bench_s),
                peer_s: Some(r.cpu_peer_s),
                wall_s: r.wall_s,
            },
            r.detail,
        );
        row.slices = r.slices;
        row.pinned = pinned;
        self.measured.push(Measured {
            row,
            hist: r.hist,
            stack_role: None,
        });
        Ok(())
    }

    /// The result of round trip `plan`: run alone, or, for a member of the
    /// hand-off group, kept from (or run now with) the interleaved slices
    /// of the whole group.
    fn round_trip_result(
        &mut self,
        plan: &roundtrip::RoundTripPlan<'_>,
    ) -> Result<roundtrip::RoundTripResult, BenchError> {
        let ids: Vec<String> = self.handoff_group.iter().map(|(c, _)| c.id()).collect();
        if !ids.iter().any(|id| id == plan.case) {
            return roundtrip::run(plan, self.pb);
        }
        if let Some(k) = self.handoff_done.iter().position(|(id, _)| id == plan.case) {
            return Ok(self.handoff_done.swap_remove(k).1);
        }
        let tags: Vec<String> = ids.iter().map(|id| format!("{}-{id}", plan.tag)).collect();
        let plans: Vec<roundtrip::RoundTripPlan<'_>> = self
            .handoff_group
            .iter()
            .zip(ids.iter().zip(&tags))
            .map(|((case, pin), (id, tag))| {
                let (transport, payload) = roundtrip::handoff_of(case);
                roundtrip::RoundTripPlan {
                    case: id,
                    transport,
                    payload,
                    tag,
                    pin: *pin,
                    ..*plan
                }
            })
            .collect();
        let slices = if self.opts.quick { 5 } else { 10 };
        let mut results = roundtrip::run_interleaved(&plans, slices, self.pb)?;
        let mine = ids
            .iter()
            .position(|id| id == plan.case)
            .expect("the plan is in its group");
        let mine = results.remove(mine);
        self.handoff_done
            .extend(ids.into_iter().filter(|id| id != plan.case).zip(results));
        Ok(mine)
    }

    /// Case 1's floor of the spinning state round trip, the `index`th
    /// case of the run (see `plain`).
    fn plain_spin(&mut self, index: usize) -> Result<(), BenchError> {
        let case = BenchCase::PlainSpin;
        let tag = format!("bench{}-{}-{index}", std::process::id(), self.run_no);
        let r = if self.spin_group {
            self.spin_result(case, &tag)?
        } else {
            plain_result(
                &case.id(),
                &tag,
                self.opts.samples,
                self.opts.warmup(),
                self.pb,
            )?
        };
        self.push_round_trip(case, Payload::State, r, None)
    }

    /// Case 2: the cycle loop `kind`, with the other loop when both run.
    fn cycle(&mut self, kind: CycleKind) -> Result<(), BenchError> {
        let case = BenchCase::Cycle(kind);
        let id = case.id();
        let r = self.cycle_result(kind, &id)?;
        for w in &r.warnings {
            if !self.notes.contains(w) {
                self.notes.push(w.clone());
            }
        }
        self.machine.memory_locked |= r.memory_locked;
        self.cycle_fifo = Some(self.cycle_fifo.unwrap_or(true) && r.fifo_granted);
        let detail = self.cycle_detail(kind, r.fifo_granted);
        self.push_cycle(case, r, detail);
        Ok(())
    }

    /// The row of cycle case `case` from its (merged) result.
    fn push_cycle(&mut self, case: BenchCase, r: cycle::CycleResult, detail: String) {
        let mut row = row(
            case.name(),
            case.id(),
            0,
            CaseKind::Cycle,
            &r.hist,
            Costs {
                bench_s: None,
                peer_s: Some(r.cpu_s),
                wall_s: self.cycle_wall_s(),
            },
            detail,
        );
        row.slices = Some(SliceMedians {
            slices: r.slices.len() as u64,
            p50_ns: cycle::median(r.slices.iter().map(|s| s.0)),
            p99_ns: cycle::median(r.slices.iter().map(|s| s.1)),
        });
        self.measured.push(Measured {
            row,
            hist: r.hist,
            stack_role: None,
        });
    }

    /// The result of cycle loop `kind`: from the interleaved run of the
    /// cycle cases, or run now on its own.
    fn cycle_result(
        &mut self,
        kind: CycleKind,
        id: &str,
    ) -> Result<cycle::CycleResult, BenchError> {
        if let Some(r) = self.interleaved_result(BenchCase::Cycle(kind))? {
            return r.map_err(|detail| BenchError::Case {
                case: id.to_owned(),
                detail,
            });
        }
        cycle::run(&self.cycle_plan(kind, id), self.pb)
    }

    /// The plan of cycle loop `kind`, case id `id`.
    fn cycle_plan<'p>(&self, kind: CycleKind, id: &'p str) -> cycle::CyclePlan<'p>
    where
        'a: 'p,
    {
        cycle::CyclePlan {
            case: id,
            kind,
            peer_exe: self.peer_exe,
            period_ns: CYCLE_PERIOD_NS,
            cycles: self.opts.cycles(),
            warmup: self.opts.cycle_warmup(),
            priority: self.opts.priority,
        }
    }

    /// The priority cyclictest runs at: the cycles' where the machine
    /// grants it, else ordinary scheduling.
    fn cyclictest_priority(&self) -> u8 {
        if self.cycle_fifo.unwrap_or(self.machine.rt_granted) {
            self.opts.priority
        } else {
            0
        }
    }

    /// `case`'s result from the interleaved run of the cycle cases (run
    /// now if it has not run yet); `None` when `case` is not interleaved.
    fn interleaved_result(
        &mut self,
        case: BenchCase,
    ) -> Result<Option<cycle::MemberResult>, BenchError> {
        if !self.interleaved.contains(&case) {
            return Ok(None);
        }
        if self.cycle_done.is_empty() {
            let ids: Vec<String> = self.interleaved.iter().map(BenchCase::id).collect();
            let members: Vec<cycle::Member<'_>> = self
                .interleaved
                .iter()
                .zip(&ids)
                .map(|(c, id)| match c {
                    BenchCase::Cycle(kind) => cycle::Member::Loop(self.cycle_plan(*kind, id)),
                    _ => cycle::Member::Cyclictest {
                        period_ns: CYCLE_PERIOD_NS,
                        cycles: self.opts.cycles(),
                        priority: self.cyclictest_priority(),
                    },
                })
                .collect();
            let results = cycle::run_interleaved(&members, self.segments(), self.pb)?;
            self.cycle_done = self.interleaved.iter().copied().zip(results).collect();
        }
        Ok(self
            .cycle_done
            .iter()
            .position(|(c, _)| *c == case)
            .map(|k| self.cycle_done.swap_remove(k).1))
    }

    /// How cycle loop `kind` ran, for the report.
    fn cycle_detail(&self, kind: CycleKind, fifo_granted: bool) -> String {
        let what = match kind {
            CycleKind::Periodic => "hand_bus::PeriodicCycle (MissedCycles::Skip)",
            CycleKind::Bare => "bare clock_nanosleep(TIMER_ABSTIME) loop, passed deadlines skipped",
        };
        format!(
            "{what}, 1 kHz, wake-up latency; SCHED_FIFO {} {}{}",
            self.opts.priority,
            if fifo_granted {
                "granted"
            } else {
                "refused (normal scheduling)"
            },
            self.slices_detail(BenchCase::Cycle(kind))
        )
    }

    /// How an interleaved cycle case ran, for its detail.
    fn slices_detail(&self, case: BenchCase) -> String {
        if !self.interleaved.contains(&case) {
            return String::new();
        }
        let others: Vec<String> = self
            .interleaved
            .iter()
            .filter(|c| **c != case)
            .map(BenchCase::id)
            .collect();
        format!(
            "; run in {} slices alternating with {}, merged (targets: the median of the slices' percentiles)",
            self.segments(),
            others.join(" and ")
        )
    }

    /// Case 2's `cyclictest`, at the cycles' priority where they got it;
    /// a note where it is not installed.
    fn cyclictest(&mut self) -> Result<(), BenchError> {
        let opts = self.opts;
        let prio = self.cyclictest_priority();
        let command = cycle::cyclictest_command(CYCLE_PERIOD_NS, prio, CYCLICTEST_MAX_US);
        match self.interleaved_result(BenchCase::Cyclictest)? {
            Some(Ok(r)) => {
                let detail = format!(
                    "`{command}` (-l: the slice's cycles), 1 µs buckets recorded at their lower edge{}",
                    self.slices_detail(BenchCase::Cyclictest)
                );
                self.push_cycle(BenchCase::Cyclictest, r, detail);
                return Ok(());
            }
            Some(Err(why)) => {
                self.machine.cyclictest = why.clone();
                self.notes.push(why);
                return Ok(());
            }
            None => {}
        }
        match cycle::run_cyclictest(CYCLE_PERIOD_NS, opts.cycles(), prio, CYCLICTEST_MAX_US) {
            cycle::Cyclictest::Ran {
                hist,
                cpu_s,
                command,
            } => self.measured.push(Measured {
                row: row(
                    BenchCase::Cyclictest.name(),
                    BenchCase::Cyclictest.id(),
                    0,
                    CaseKind::Cycle,
                    &hist,
                    Costs {
                        bench_s: None,
                        peer_s: Some(cpu_s),
                        wall_s: self.cycle_wall_s(),
                    },
                    format!("`{command}`, 1 µs buckets recorded at their lower edge"),
                ),
                hist,
                stack_role: None,
            }),
            cycle::Cyclictest::Missing(why) => {
                self.machine.cyclictest = why.clone();
                self.notes.push(why);
            }
        }
        self.pb.inc(opts.progress_units(&BenchCase::Cyclictest));
        Ok(())
    }

    /// Case 3: the rows of `runner`.
    fn stack(&mut self, runner: &mut dyn StackRunner) -> Result<(), BenchError> {
        self.pb.set_message("stack");
        let ctx = StackContext {
            out: &self.opts.out,
            duration_s: self.opts.cycle_s(),
            quick: self.opts.quick,
            priority: self.opts.priority,
            progress: self.pb,
        };
        for r in runner.run(&ctx)? {
            let mut case = row(
                &r.name,
                r.name.clone(),
                r.payload_bytes,
                CaseKind::Stack,
                &r.hist,
                Costs {
                    bench_s: None,
                    peer_s: Some(r.cpu_s),
                    wall_s: r.wall_s,
                },
                r.detail,
            );
            case.slices = r.slices;
            self.measured.push(Measured {
                row: case,
                hist: r.hist,
                stack_role: Some(r.role),
            });
        }
        Ok(())
    }
}
