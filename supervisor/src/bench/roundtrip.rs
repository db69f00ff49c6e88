//! Case 1, the bench's side: one ping-pong per transport and payload, with
//! a `bench-peer` process as the other side.
//!
//! One message is outstanding at a time. For each message the bench
//! 1. writes the whole payload where the transport wants it (into the
//!    loaned sample for iceoryx2, into the send buffer for the socket),
//! 2. reads the clock, sends, waits for the echo, reads the clock,
//! 3. checks the echo's sequence number, kind and sentinels (and, on a
//!    check message, every word), outside the timed region.
//!
//! Warm-up messages go first and are not recorded; every
//! [`CHECK_EVERY`]th message is an extra, untimed check message. So the
//! histogram holds exactly `samples` round trips.

use std::os::fd::{AsRawFd, OwnedFd};
use std::path::Path;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Duration;

use hand_bus::{monotonic_ns, Bus, PlantState, ServiceNames, WaitStrategy};
use hdrhistogram::Histogram;
use indicatif::ProgressBar;

use super::iox::{FrameIn, FrameOut, FramePorts, StateEnd};
use super::payload::{
    check_body, check_header, check_state, fill_body, kind, make_state, stamp, touch_body,
    word_buffer, BenchFrame, CHECK_EVERY, FRAME_WORDS,
};
use super::proc::{current_cpu, thread_cpu_s, Peer, PeerOutput, ThreadPin};
use super::sock::{
    as_bytes, as_bytes_mut, efd_read, efd_write, eventfd, pair_for, recv_msg, send_msg,
    set_recv_timeout, SockKind,
};
use super::{BenchCase, BenchError, Payload, Placement, SliceMedians, Transport};
use crate::histogram::LatencyRecorder;

/// How long the bench waits for one echo before it calls the case failed.
const REPLY_TIMEOUT: Duration = Duration::from_secs(10);
/// The slice of [`REPLY_TIMEOUT`] after which a wait returns to check.
const WAIT_SLICE: Duration = Duration::from_millis(100);
const WAIT_SLICES: u32 = (REPLY_TIMEOUT.as_millis() / WAIT_SLICE.as_millis()) as u32;
/// [`REPLY_TIMEOUT`] in the 1 ms steps of a wait for a peer whose
/// subscriber is not connected yet (`StateEnd::wait_receive_connecting`).
const CONNECTING_WAIT_MS: u32 = REPLY_TIMEOUT.as_millis() as u32;

/// What one round-trip case measured.
pub(super) struct RoundTripResult {
    pub hist: Histogram<u64>,
    pub cpu_bench_s: f64,
    pub cpu_peer_s: f64,
    pub wall_s: f64,
    pub detail: String,
    /// The CPUs the bench's thread ran on (pinned cases only; `sched_getcpu`
    /// at the end of each run), ascending.
    pub bench_cpus: Vec<usize>,
    /// The CPUs the peer reported it ran on (pinned cases only).
    pub peer_cpus: Vec<usize>,
    /// Run in slices: the medians of the slices' p50 and p99.
    pub slices: Option<SliceMedians>,
}

/// Where the two ends of a pinned round trip run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) struct CpuPair {
    /// The bench's measuring thread.
    pub bench: usize,
    /// The peer process (`bench-peer --cpu`).
    pub peer: usize,
}

/// Everything a round-trip case needs to know.
pub(super) struct RoundTripPlan<'a> {
    pub case: &'a str,
    pub transport: Transport,
    pub payload: Payload,
    pub samples: u64,
    pub warmup: u64,
    pub spin_ns: u64,
    pub peer_exe: &'a Path,
    /// Unique within the machine: names the iceoryx2 services.
    pub tag: &'a str,
    /// Both ends pinned, or `None`: wherever the kernel puts them.
    pub pin: Option<CpuPair>,
}

/// The bench's end of a ping-pong.
trait PingSide {
    /// Writes message `seq` (untimed).
    fn prepare(&mut self, seq: u64, kind: u64) -> Result<(), String>;
    /// Sends it and waits for the echo (timed).
    fn exchange(&mut self) -> Result<(), String>;
    /// Checks the echo (untimed).
    fn verify(&mut self, seq: u64, kind: u64) -> Result<(), String>;
}

/// Runs one round-trip case; a pinned one with the bench's thread on its
/// CPU for the run (given back its CPUs after) and the peer told its own.
pub(super) fn run(
    plan: &RoundTripPlan<'_>,
    pb: &ProgressBar,
) -> Result<RoundTripResult, BenchError> {
    let Some(pin) = plan.pin else {
        return run_placed(plan, Vec::new(), pb);
    };
    let guard = ThreadPin::to(pin.bench).map_err(|e| {
        io_error(
            plan,
            &format!("pinning the bench thread to CPU {}", pin.bench),
            e,
        )
    })?;
    let r = run_placed(plan, vec!["--cpu".to_owned(), pin.peer.to_string()], pb);
    let bench_cpu = current_cpu();
    drop(guard);
    let mut r = r?;
    r.bench_cpus = bench_cpu.into_iter().collect();
    Ok(r)
}

/// Runs one round-trip case, the peer started with `placement` added to
/// its arguments.
fn run_placed(
    plan: &RoundTripPlan<'_>,
    placement: Vec<String>,
    pb: &ProgressBar,
) -> Result<RoundTripResult, BenchError> {
    let mut args = vec![
        "roundtrip".to_owned(),
        "--transport".to_owned(),
        plan.transport.peer_arg().to_owned(),
        "--payload".to_owned(),
        plan.payload.label().to_owned(),
    ];
    args.extend(placement);
    match (plan.transport, plan.payload) {
        (Transport::Eventfd, _) => run_eventfd(plan, args, pb),
        (Transport::Uds, _) => run_uds(plan, args, pb),
        (Transport::IoxBlockEvent, Payload::State) => run_iox_state_event(plan, args, pb),
        (Transport::IoxBlockEvent, _) => Err(BenchError::Options(
            "iceoryx2-block-event runs with the state sample only".into(),
        )),
        (_, Payload::State) => run_iox_state(plan, args, pb),
        (_, Payload::Frame) => run_iox_frame(plan, args, pb),
        (_, Payload::Empty) => Err(BenchError::Options(format!(
            "{} needs a payload (state or frame); only eventfd runs without one",
            plan.transport.name()
        ))),
    }
}

/// The error of a system call made for `plan`'s case.
fn io_error(plan: &RoundTripPlan<'_>, what: &str, source: std::io::Error) -> BenchError {
    BenchError::Io {
        what: format!("{what} for {}", plan.case),
        source,
    }
}

/// The eventfd floor: two eventfds the peer inherits.
fn run_eventfd(
    plan: &RoundTripPlan<'_>,
    mut args: Vec<String>,
    pb: &ProgressBar,
) -> Result<RoundTripResult, BenchError> {
    let ping = eventfd().map_err(|e| io_error(plan, "creating an eventfd", e))?;
    let pong = eventfd().map_err(|e| io_error(plan, "creating an eventfd", e))?;
    args.extend([
        "--fd".to_owned(),
        ping.as_raw_fd().to_string(),
        "--fd2".to_owned(),
        pong.as_raw_fd().to_string(),
    ]);
    let peer = Peer::spawn(
        plan.case,
        plan.peer_exe,
        &args,
        &[ping.as_raw_fd(), pong.as_raw_fd()],
    )?;
    let watchdog =
        Watchdog::start(&pong).map_err(|e| io_error(plan, "duplicating the eventfd", e))?;
    let mut side = EventfdPing {
        ping,
        pong,
        value: 0,
        got: 0,
        progress: watchdog.progress.clone(),
    };
    let r = drive(&mut side, peer, plan, pb);
    watchdog.stop();
    r.map(|m| result(m, "two eventfds, blocking read/write".into()))
}

/// The Unix socket: one end of a pair the peer inherits.
fn run_uds(
    plan: &RoundTripPlan<'_>,
    mut args: Vec<String>,
    pb: &ProgressBar,
) -> Result<RoundTripResult, BenchError> {
    let bytes = plan.payload.bytes();
    let (mine, theirs, kind) =
        pair_for(bytes).map_err(|e| io_error(plan, "creating a Unix socket pair", e))?;
    set_recv_timeout(mine.as_raw_fd(), WAIT_SLICE)
        .map_err(|e| io_error(plan, "setting SO_RCVTIMEO", e))?;
    args.extend([
        "--fd".to_owned(),
        theirs.as_raw_fd().to_string(),
        "--sock".to_owned(),
        kind.as_str().to_owned(),
    ]);
    let peer = Peer::spawn(plan.case, plan.peer_exe, &args, &[theirs.as_raw_fd()])?;
    // Only the peer holds its end now: its death is end-of-file here.
    drop(theirs);
    let mut side = UdsPing {
        fd: mine,
        kind,
        tx: word_buffer(bytes),
        rx: word_buffer(bytes),
    };
    let detail = match kind {
        SockKind::Seqpacket => "AF_UNIX SOCK_SEQPACKET socket pair, blocking".to_owned(),
        SockKind::Stream => format!(
            "AF_UNIX SOCK_STREAM socket pair, blocking (a {bytes}-byte datagram exceeds this kernel's limit, net.core.wmem_max)"
        ),
    };
    drive(&mut side, peer, plan, pb).map(|m| result(m, detail))
}

/// The wait strategy of an iceoryx2 case.
fn iox_strategy(plan: &RoundTripPlan<'_>) -> WaitStrategy {
    plan.transport
        .strategy(plan.spin_ns)
        .expect("an iceoryx2 transport has a strategy")
}

/// The state sample over `hand_bus`, as the stack sends it.
fn run_iox_state(
    plan: &RoundTripPlan<'_>,
    mut args: Vec<String>,
    pb: &ProgressBar,
) -> Result<RoundTripResult, BenchError> {
    let strategy = iox_strategy(plan);
    args.extend(strategy_args(strategy));
    let detail = format!(
        "hand_bus Publisher/Subscriber on plant_state topics (the stack's path and QoS: buffer 64, history 1; publish copies the value into the loan), {}",
        strategy_text(strategy)
    );
    run_state_ping_pong(plan, args, pb, detail, |tx, rx| {
        StateEnd::new(tx, rx, strategy)
    })
}

/// The state sample over `hand_bus`, both ends blocking on the topics'
/// iceoryx2 events instead of their futex words: the stack's hand-off
/// before the futex, measured beside it.
fn run_iox_state_event(
    plan: &RoundTripPlan<'_>,
    args: Vec<String>,
    pb: &ProgressBar,
) -> Result<RoundTripResult, BenchError> {
    let detail = "hand_bus Publisher/Subscriber on plant_state topics, both ends blocking on the iceoryx2 event (Subscriber::wait_on_iceoryx2_event: ppoll on the listener's socket, then its try_wait), the stack's hand-off before the futex word".to_owned();
    run_state_ping_pong(plan, args, pb, detail, StateEnd::on_iceoryx2_event)
}

/// The state ping-pong over `hand_bus` with the peer started on `args`,
/// this end made by `end` from its publisher and subscriber.
fn run_state_ping_pong(
    plan: &RoundTripPlan<'_>,
    mut args: Vec<String>,
    pb: &ProgressBar,
    detail: String,
    end: impl FnOnce(hand_bus::Publisher<PlantState>, hand_bus::Subscriber<PlantState>) -> StateEnd,
) -> Result<RoundTripResult, BenchError> {
    let ping = ServiceNames::new(&format!("{}-ping", plan.tag))?;
    let pong = ServiceNames::new(&format!("{}-pong", plan.tag))?;
    let bus = Bus::open(ping.instance(), "bench")?;
    let tx = bus.publisher(&ping.plant_state())?;
    let rx = bus.subscriber(&pong.plant_state())?;
    args.extend([
        "--tx".to_owned(),
        pong.instance().to_owned(),
        "--rx".to_owned(),
        ping.instance().to_owned(),
    ]);
    let peer = spawn_connected(plan, &args, || {
        tx.subscriber_count() >= 1 && rx.publisher_count() >= 1
    })?;
    let mut side = end(tx, rx);
    drive(&mut side, peer, plan, pb).map(|m| result(m, detail))
}

/// The frame over iceoryx2 directly, written in the loan.
fn run_iox_frame(
    plan: &RoundTripPlan<'_>,
    mut args: Vec<String>,
    pb: &ProgressBar,
) -> Result<RoundTripResult, BenchError> {
    let strategy = iox_strategy(plan);
    let tx = format!("{}/frame/ping", plan.tag);
    let rx = format!("{}/frame/pong", plan.tag);
    let ports = FramePorts::open(&format!("{}/bench", plan.tag), &tx, &rx).map_err(|d| {
        BenchError::Case {
            case: plan.case.to_owned(),
            detail: d,
        }
    })?;
    args.extend(strategy_args(strategy));
    args.extend(["--tx".to_owned(), rx, "--rx".to_owned(), tx]);
    let peer = spawn_connected(plan, &args, || ports.connected())?;
    let mut side = IoxFramePing {
        ports,
        strategy,
        out: None,
        got: None,
    };
    let detail = format!(
        "iceoryx2 loan_uninit, written in place, send + notify; {}",
        // The frame's ports wait on their iceoryx2 event, not on hand_bus's
        // futex word.
        strategy_text(strategy).replace("the topics' futex words", "the iceoryx2 event")
    );
    drive(&mut side, peer, plan, pb).map(|m| result(m, detail))
}

/// The blocking hand-offs compared in interleaved slices: the stack's
/// futex word, the iceoryx2 event, and the eventfd floor.
pub(super) const HANDOFF_GROUP: [(Transport, Payload); 3] = [
    (Transport::IoxBlock, Payload::State),
    (Transport::IoxBlockEvent, Payload::State),
    (Transport::Eventfd, Payload::Empty),
];

/// The CPUs of `placement` from the CPUs the bench may run on: the first
/// allowed for both ends on one core; the first two for two cores (`None`
/// with fewer than two: the case is skipped).
pub(super) fn cpu_pair(placement: Placement, allowed: &[usize]) -> Option<CpuPair> {
    match (placement, allowed) {
        (Placement::SameCore, [cpu, ..]) => Some(CpuPair {
            bench: *cpu,
            peer: *cpu,
        }),
        (Placement::CrossCore, [bench, peer, ..]) => Some(CpuPair {
            bench: *bench,
            peer: *peer,
        }),
        _ => None,
    }
}

/// The cases of `cases` run interleaved as one group, each with its CPUs:
/// when every blocking hand-off of [`HANDOFF_GROUP`] is there, those
/// unpinned, then the pinned ones of `cases` that `allowed` has the CPUs
/// for; else none.
pub(super) fn handoff_group(
    cases: &[BenchCase],
    allowed: &[usize],
) -> Vec<(BenchCase, Option<CpuPair>)> {
    let unpinned =
        HANDOFF_GROUP.map(|(transport, payload)| BenchCase::RoundTrip { transport, payload });
    if !unpinned.iter().all(|c| cases.contains(c)) {
        return Vec::new();
    }
    let pinned = cases.iter().filter_map(|&c| match c {
        BenchCase::PinnedRoundTrip {
            transport,
            payload,
            placement,
        } if HANDOFF_GROUP.contains(&(transport, payload)) => {
            cpu_pair(placement, allowed).map(|pin| (c, Some(pin)))
        }
        _ => None,
    });
    unpinned
        .into_iter()
        .map(|c| (c, None))
        .chain(pinned)
        .collect()
}

/// The transport and payload of a hand-off group member.
pub(super) fn handoff_of(case: &BenchCase) -> (Transport, Payload) {
    match *case {
        BenchCase::RoundTrip { transport, payload }
        | BenchCase::PinnedRoundTrip {
            transport, payload, ..
        } => (transport, payload),
        _ => unreachable!("the hand-off group holds round trips only"),
    }
}

/// Runs `plans` in `slices` rounds, each round one slice of every plan in
/// turn (a fresh peer per slice, each with the plan's warm-up), so that
/// the cases see the same machine; see [`interleave`].
pub(super) fn run_interleaved(
    plans: &[RoundTripPlan<'_>],
    slices: u64,
    pb: &ProgressBar,
) -> Result<Vec<RoundTripResult>, BenchError> {
    let members: Vec<(&str, u64)> = plans.iter().map(|p| (p.case, p.samples)).collect();
    interleave(
        &members,
        slices,
        "the other blocking hand-offs",
        |i, k, n| {
            let tag = format!("{}-s{k}", plans[i].tag);
            run(
                &RoundTripPlan {
                    samples: n,
                    tag: &tag,
                    ..plans[i]
                },
                pb,
            )
        },
    )
}

/// Runs `members` (case id, samples) in `slices` rounds, each round one
/// slice of every member in turn (`run_slice(member, slice, samples)`),
/// so that the cases see the same machine; merges each member's slices
/// and adds the medians of the slices' p50 and p99 to its detail and its
/// `slices`. A member's samples are split over the slices; the merged
/// histogram holds exactly that many.
pub(super) fn interleave(
    members: &[(&str, u64)],
    slices: u64,
    interleaved_with: &str,
    mut run_slice: impl FnMut(usize, u64, u64) -> Result<RoundTripResult, BenchError>,
) -> Result<Vec<RoundTripResult>, BenchError> {
    let slices = slices.max(1);
    let mut merged: Vec<Option<RoundTripResult>> = members.iter().map(|_| None).collect();
    let mut figures: Vec<(Vec<f64>, Vec<f64>)> = vec![(Vec::new(), Vec::new()); members.len()];
    for k in 0..slices {
        for (i, &(case, samples)) in members.iter().enumerate() {
            let n = samples / slices + u64::from(k < samples % slices);
            let r = run_slice(i, k, n)?;
            figures[i]
                .0
                .push(r.hist.value_at_quantile(0.5) as f64 / 1e3);
            figures[i]
                .1
                .push(r.hist.value_at_quantile(0.99) as f64 / 1e3);
            merged[i] = Some(match merged[i].take() {
                None => r,
                Some(mut m) => {
                    m.hist.add(&r.hist).map_err(|e| BenchError::Case {
                        case: case.to_owned(),
                        detail: format!("merging slice {k}: {e}"),
                    })?;
                    m.cpu_bench_s += r.cpu_bench_s;
                    m.cpu_peer_s += r.cpu_peer_s;
                    m.wall_s += r.wall_s;
                    m.bench_cpus = union(m.bench_cpus, r.bench_cpus);
                    m.peer_cpus = union(m.peer_cpus, r.peer_cpus);
                    m
                }
            });
        }
    }
    Ok(merged
        .into_iter()
        .zip(figures)
        .map(|(m, (p50, p99))| {
            let mut m = m.expect("every member ran at least one slice");
            let (p50, p99) = (median(p50), median(p99));
            m.detail = format!(
                "{}; {slices} slices interleaved with {interleaved_with}, slice medians p50 {p50:.2} µs, p99 {p99:.2} µs",
                m.detail,
            );
            m.slices = Some(SliceMedians {
                slices,
                p50_ns: (p50 * 1e3).round() as u64,
                p99_ns: (p99 * 1e3).round() as u64,
            });
            m
        })
        .collect())
}

/// The median of `v` (the mean of the middle two for an even count).
pub(super) fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    match n {
        0 => f64::NAN,
        _ if n % 2 == 1 => v[n / 2],
        _ => 0.5 * (v[n / 2 - 1] + v[n / 2]),
    }
}

/// The CPUs of `a` and `b`, ascending, each once.
fn union(mut a: Vec<usize>, b: Vec<usize>) -> Vec<usize> {
    a.extend(b);
    a.sort_unstable();
    a.dedup();
    a
}

fn result(
    (hist, cpu_bench_s, wall_s, out): (Histogram<u64>, f64, f64, PeerOutput),
    detail: String,
) -> RoundTripResult {
    let peer_cpus = union(
        Vec::new(),
        out.values("cpu").filter_map(|v| v.parse().ok()).collect(),
    );
    RoundTripResult {
        hist,
        cpu_bench_s,
        wall_s,
        cpu_peer_s: out.cpu_s,
        detail,
        bench_cpus: Vec::new(),
        peer_cpus,
        slices: None,
    }
}

/// The peer's command-line arguments for `strategy`.
fn strategy_args(strategy: WaitStrategy) -> Vec<String> {
    match strategy {
        WaitStrategy::Spin => vec!["--strategy".into(), "spin".into()],
        WaitStrategy::Block => vec!["--strategy".into(), "block".into()],
        WaitStrategy::SpinThenBlock { spin_ns } => vec![
            "--strategy".into(),
            "spin-then-block".into(),
            "--spin-ns".into(),
            spin_ns.to_string(),
        ],
        WaitStrategy::YieldThenBlock { yield_ns } => vec![
            "--strategy".into(),
            "yield-then-block".into(),
            "--spin-ns".into(),
            yield_ns.to_string(),
        ],
    }
}

fn strategy_text(strategy: WaitStrategy) -> String {
    match strategy {
        WaitStrategy::Spin => "both ends spin on the buffer".into(),
        WaitStrategy::Block => "both ends block on the topics' futex words".into(),
        WaitStrategy::SpinThenBlock { spin_ns } => {
            format!(
                "both ends spin {} µs, then block on the event",
                spin_ns as f64 / 1e3
            )
        }
        WaitStrategy::YieldThenBlock { yield_ns } => {
            format!(
                "both ends poll {} µs yielding the core between polls, then block on the futex word",
                yield_ns as f64 / 1e3
            )
        }
    }
}

/// Starts the peer of an iceoryx2 case and waits until `connected()` (its
/// ports exist), up to 10 s.
fn spawn_connected(
    plan: &RoundTripPlan<'_>,
    args: &[String],
    connected: impl Fn() -> bool,
) -> Result<Peer, BenchError> {
    let mut peer = Peer::spawn(plan.case, plan.peer_exe, args, &[])?;
    let deadline = monotonic_ns() + REPLY_TIMEOUT.as_nanos() as u64;
    while !connected() {
        if let Some(status) = peer.exited() {
            return Err(peer.failure(format!("the peer exited ({status}) before connecting")));
        }
        if monotonic_ns() > deadline {
            return Err(peer
                .failure("the peer did not connect to the iceoryx2 services within 10 s".into()));
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    Ok(peer)
}

/// The message loop shared by every transport; see the module docs.
fn drive<S: PingSide>(
    side: &mut S,
    peer: Peer,
    plan: &RoundTripPlan<'_>,
    pb: &ProgressBar,
) -> Result<(Histogram<u64>, f64, f64, PeerOutput), BenchError> {
    let mut rec = LatencyRecorder::new();
    let mut seq = 0u64;
    let mut timed = 0u64;
    let total = plan.warmup + plan.samples;
    let mut cpu0 = None;
    let mut shown = 0u64;
    let run = |side: &mut S, seq: u64, kind: u64| -> Result<u64, String> {
        side.prepare(seq, kind)?;
        let t0 = monotonic_ns();
        side.exchange()?;
        let t1 = monotonic_ns();
        side.verify(seq, kind)?;
        Ok(t1 - t0)
    };
    let outcome = (|| -> Result<(), String> {
        while timed < total {
            seq += 1;
            let measuring = timed >= plan.warmup;
            let mut k = if seq.is_multiple_of(CHECK_EVERY) {
                kind::CHECK
            } else {
                kind::NORMAL
            };
            if k == kind::NORMAL && measuring && cpu0.is_none() {
                k = kind::MARK;
                cpu0 = Some((thread_cpu_s(), monotonic_ns()));
            }
            let ns = run(side, seq, k)?;
            if k == kind::CHECK {
                continue;
            }
            if measuring {
                rec.record(ns);
            }
            timed += 1;
            if timed - shown >= 1024 {
                pb.inc(timed - shown);
                shown = timed;
            }
        }
        Ok(())
    })();
    let (cpu_bench, wall) = cpu0.map_or((0.0, 0.0), |(c0, w0)| {
        (thread_cpu_s() - c0, (monotonic_ns() - w0) as f64 * 1e-9)
    });
    pb.inc(timed - shown);
    if let Err(d) = outcome.and_then(|()| run(side, seq + 1, kind::STOP).map(|_| ())) {
        return Err(peer.failure(format!("message {seq}: {d}")));
    }
    let out = peer.finish(Duration::from_secs(10))?;
    Ok((rec.histogram().clone(), cpu_bench, wall, out))
}

/// The producer's write of the whole body before the timer: the checkable
/// word pattern on check messages, a `memset` otherwise.
///
/// # Safety
///
/// `ptr` must be valid for writes of `words` aligned `u64`s.
unsafe fn write_body(ptr: *mut u64, words: usize, seq: u64, k: u64) {
    // SAFETY: the caller upholds this function's `# Safety` contract,
    // which is what every pointer access below needs.
    unsafe {
        if k & kind::CHECK != 0 {
            fill_body(ptr, words, seq);
        } else {
            touch_body(ptr, words, seq);
        }
    }
}

impl PingSide for StateEnd {
    fn prepare(&mut self, seq: u64, kind: u64) -> Result<(), String> {
        self.out = make_state(seq, kind);
        Ok(())
    }

    #[inline]
    fn exchange(&mut self) -> Result<(), String> {
        let echoed = if self.send()? == 0 {
            self.wait_receive_connecting(CONNECTING_WAIT_MS)?
        } else {
            self.wait_receive(WAIT_SLICE, WAIT_SLICES)?
        };
        if echoed {
            Ok(())
        } else {
            Err("no echo within 10 s".into())
        }
    }

    fn verify(&mut self, seq: u64, kind: u64) -> Result<(), String> {
        check_state(&self.got, seq, kind, kind & kind::CHECK != 0)
    }
}

struct IoxFramePing {
    ports: FramePorts,
    strategy: WaitStrategy,
    out: Option<FrameOut>,
    got: Option<FrameIn>,
}

impl PingSide for IoxFramePing {
    fn prepare(&mut self, seq: u64, kind: u64) -> Result<(), String> {
        let mut loan = self.ports.loan()?;
        let p = loan.payload_mut().as_mut_ptr().cast::<u64>();
        // SAFETY: the loan is one BenchFrame of FRAME_WORDS aligned words
        // with no padding; stamp initialises every field that is not
        // MaybeUninit, so assume_init is sound.
        unsafe {
            stamp(p, FRAME_WORDS, seq, kind);
            write_body(p, FRAME_WORDS, seq, kind);
            self.out = Some(loan.assume_init());
        }
        Ok(())
    }

    #[inline]
    fn exchange(&mut self) -> Result<(), String> {
        let out = self.out.take().ok_or("no frame prepared")?;
        self.ports.send(out)?;
        self.got = self
            .ports
            .wait_receive(self.strategy, WAIT_SLICE, WAIT_SLICES)?;
        if self.got.is_some() {
            Ok(())
        } else {
            Err("no echo within 10 s".into())
        }
    }

    fn verify(&mut self, seq: u64, kind: u64) -> Result<(), String> {
        let s = self.got.take().ok_or("no frame received")?;
        let p = (s.payload() as *const BenchFrame).cast::<u64>();
        // SAFETY: the header and tail are initialised by the peer's stamp;
        // the body is read only on check messages, which the peer writes
        // whole.
        unsafe {
            check_header(p, FRAME_WORDS, seq, kind)?;
            if kind & kind::CHECK != 0 {
                check_body(p, FRAME_WORDS, seq)?;
            }
        }
        Ok(())
    }
}

struct UdsPing {
    fd: OwnedFd,
    kind: SockKind,
    tx: Vec<u64>,
    rx: Vec<u64>,
}

impl PingSide for UdsPing {
    fn prepare(&mut self, seq: u64, kind: u64) -> Result<(), String> {
        let n = self.tx.len();
        // SAFETY: `tx` holds `n` words.
        unsafe {
            stamp(self.tx.as_mut_ptr(), n, seq, kind);
            write_body(self.tx.as_mut_ptr(), n, seq, kind);
        }
        Ok(())
    }

    #[inline]
    fn exchange(&mut self) -> Result<(), String> {
        send_msg(self.fd.as_raw_fd(), as_bytes(&self.tx), self.kind)?;
        recv_msg(
            self.fd.as_raw_fd(),
            as_bytes_mut(&mut self.rx),
            self.kind,
            WAIT_SLICES,
        )
    }

    fn verify(&mut self, seq: u64, kind: u64) -> Result<(), String> {
        let n = self.rx.len();
        // SAFETY: `rx` holds `n` initialised words.
        unsafe {
            check_header(self.rx.as_ptr(), n, seq, kind)?;
            if kind & kind::CHECK != 0 {
                check_body(self.rx.as_ptr(), n, seq)?;
            }
        }
        Ok(())
    }
}

/// Written into the bench's own reply eventfd by the watchdog when the
/// peer stalls: far above any value the protocol uses.
const POISON: u64 = 1 << 40;

struct EventfdPing {
    ping: OwnedFd,
    pong: OwnedFd,
    value: u64,
    got: u64,
    progress: Arc<AtomicU64>,
}

impl PingSide for EventfdPing {
    fn prepare(&mut self, _seq: u64, kind: u64) -> Result<(), String> {
        // No payload: the counter value carries the kind (1..=8), and the
        // echo must return exactly it.
        self.value = 1 + kind;
        Ok(())
    }

    #[inline]
    fn exchange(&mut self) -> Result<(), String> {
        efd_write(self.ping.as_raw_fd(), self.value)?;
        self.got = efd_read(self.pong.as_raw_fd())?;
        Ok(())
    }

    fn verify(&mut self, _seq: u64, _kind: u64) -> Result<(), String> {
        self.progress.fetch_add(1, Ordering::Relaxed);
        if self.got >= POISON {
            return Err("no echo within 10 s".into());
        }
        if self.got != self.value {
            return Err(format!(
                "the eventfd read {} instead of {}: a wake-up was lost or doubled",
                self.got, self.value
            ));
        }
        Ok(())
    }
}

/// A blocking eventfd read has no timeout; this thread stands in for one,
/// waking the bench with [`POISON`] when no message completes for 10 s.
/// It sleeps in 100 ms steps, outside every timed region.
struct Watchdog {
    progress: Arc<AtomicU64>,
    done: Arc<AtomicBool>,
    thread: std::thread::JoinHandle<()>,
}

impl Watchdog {
    fn start(pong: &OwnedFd) -> std::io::Result<Watchdog> {
        let fd = pong.try_clone()?;
        let progress = Arc::new(AtomicU64::new(0));
        let done = Arc::new(AtomicBool::new(false));
        let (p, d) = (progress.clone(), done.clone());
        let thread = std::thread::spawn(move || {
            let mut last = u64::MAX;
            let mut still = 0u32;
            while !d.load(Ordering::Relaxed) {
                std::thread::sleep(WAIT_SLICE);
                let now = p.load(Ordering::Relaxed);
                if now == last {
                    still += 1;
                    if still >= WAIT_SLICES {
                        let _ = efd_write(fd.as_raw_fd(), POISON);
                        return;
                    }
                } else {
                    still = 0;
                    last = now;
                }
            }
        });
        Ok(Watchdog {
            progress,
            done,
            thread,
        })
    }

    fn stop(self) {
        self.done.store(true, Ordering::Relaxed);
        let _ = self.thread.join();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn same_core_takes_the_first_allowed_cpu_for_both_ends() {
        assert_eq!(
            cpu_pair(Placement::SameCore, &[3, 5]),
            Some(CpuPair { bench: 3, peer: 3 })
        );
        assert_eq!(
            cpu_pair(Placement::SameCore, &[7]),
            Some(CpuPair { bench: 7, peer: 7 })
        );
        assert_eq!(cpu_pair(Placement::SameCore, &[]), None);
    }

    #[test]
    fn cross_core_takes_the_first_two_and_needs_them() {
        assert_eq!(
            cpu_pair(Placement::CrossCore, &[3, 5, 6]),
            Some(CpuPair { bench: 3, peer: 5 })
        );
        assert_eq!(cpu_pair(Placement::CrossCore, &[3]), None);
    }

    #[test]
    fn the_group_holds_the_unpinned_hand_offs_then_the_pinned_ones_it_can_place() {
        let all = BenchCase::all();
        let ids = |g: &[(BenchCase, Option<CpuPair>)]| -> Vec<String> {
            g.iter().map(|(c, _)| c.id()).collect()
        };
        let two = handoff_group(&all, &[0, 1]);
        assert_eq!(
            ids(&two),
            [
                "iceoryx2-block-state",
                "iceoryx2-block-event-state",
                "eventfd",
                "iceoryx2-block-state-same-core",
                "iceoryx2-block-event-state-same-core",
                "eventfd-same-core",
                "iceoryx2-block-state-cross-core",
                "iceoryx2-block-event-state-cross-core",
                "eventfd-cross-core",
            ]
        );
        assert!(two[..3].iter().all(|(_, pin)| pin.is_none()));
        assert_eq!(two[3].1, Some(CpuPair { bench: 0, peer: 0 }));
        assert_eq!(two[8].1, Some(CpuPair { bench: 0, peer: 1 }));

        let one = handoff_group(&all, &[1]);
        assert_eq!(ids(&one).len(), 6);
        assert!(one.iter().all(|(c, _)| !c.id().ends_with("cross-core")));

        let without_floor: Vec<BenchCase> =
            all.into_iter().filter(|c| c.id() != "eventfd").collect();
        assert!(handoff_group(&without_floor, &[0, 1]).is_empty());
    }

    #[test]
    fn union_sorts_and_keeps_each_cpu_once() {
        assert_eq!(union(vec![3, 1], vec![1, 2, 3]), [1, 2, 3]);
        assert!(union(Vec::new(), Vec::new()).is_empty());
    }
}
