//! The phases of a run once its files and ports are open and its children
//! started: set-up (every child `READY`, every port connected), the start,
//! the recording, the stop in order.

use std::io::Write;
use std::time::{Duration, Instant};

use hand_bus::{monotonic_ns, BusError};
use hand_stack::config::{Mode, StackConfig};
use hand_stack::signals;

use super::children::{ChildFailure, Children, CONTROLLER, PLANT, VISION};
use super::live::{Linger, Live};
use super::ports::Ports;
use super::progress::Progress;
use super::recorder::Recorder;
use crate::fault_driver::{FaultAction, FaultDriver};
use crate::restart::RestartPolicy;
use hand_stack::faults::FaultProcess;

/// Time the children have, from their start, to say `READY`.
pub const SETUP_TIMEOUT: Duration = Duration::from_secs(60);

/// How far ahead of "now" the real-time start `t0` is set, so that every
/// child has read its `start` line before the first deadline.
pub const START_LEAD_NS: u64 = 30_000_000;

/// Real time: how long after the run's last sample the supervisor waits
/// for the stragglers (last commands and telemetry) before stopping.
pub const END_GRACE_NS: u64 = 200_000_000;

/// Real time: whether the recording is over at `now_ns` although rows are
/// still missing. Never before `END_GRACE_NS` past the run's last sample
/// (`end_ns`), and never while the plant's records still come: a plant
/// starved on a loaded machine runs behind the clock and catches up, and
/// every one of its samples is recorded. Only a plant that has sent no
/// record for `END_GRACE_NS` after the end is given up on (its rows are
/// then counted missing).
fn realtime_recording_over(now_ns: u64, end_ns: u64, last_record_ns: u64) -> bool {
    now_ns >= end_ns + END_GRACE_NS && now_ns >= last_record_ns + END_GRACE_NS
}

/// Real time: how long the plant may take, after the controller stopped,
/// to go to its safe output before it is stopped anyway: its watchdog plus
/// this margin.
pub const SAFE_OUTPUT_MARGIN: Duration = Duration::from_millis(300);

/// How the run ended.
pub(super) struct RunEnd {
    /// The first child failure, if any.
    pub(super) failure: Option<ChildFailure>,
    /// The signal that interrupted the run, if one did.
    pub(super) interrupted: Option<i32>,
    /// Wall-clock time of the recording (of the set-up, if the run never
    /// started), s.
    pub(super) wall_s: f64,
}

/// Why a phase ended before its time.
enum Halt {
    Failed(ChildFailure),
    Interrupted(i32),
    /// `timeseries.csv` could not be written (see
    /// [`Recorder::write_failure`]).
    WriteFailed,
}

/// Takes the children through set-up, start, recording and stop.
/// `failed_start`: the child that could not be started, if one could not
/// (the others are then only stopped); `setup_began_ns`: when the first was
/// started.
///
/// Returns how the run ended; a row that could not be written (a full
/// disk) is in [`Recorder::write_failure`], and must not cost the rest of
/// the report.
pub(super) fn run_phases(
    cfg: &StackConfig,
    ports: &Ports,
    (live, linger): (&Live, &Linger),
    rec: &mut Recorder,
    children: &mut Children,
    failed_start: Option<ChildFailure>,
    setup_began_ns: u64,
) -> RunEnd {
    let mut wall = Instant::now();
    let mut t0 = 0;
    let halt = match failed_start {
        Some(f) => Some(Halt::Failed(f)),
        None => wait_until_ready(ports, children, setup_began_ns),
    };
    let halt = match halt {
        Some(h) => Some(h),
        None => {
            t0 = start(rec, children, live);
            wall = Instant::now();
            record(cfg, (ports, live, linger), rec, children, t0)
        }
    };
    let wall_s = wall.elapsed().as_secs_f64();
    stop(cfg, ports, rec, children);
    let (failure, interrupted) = match halt {
        Some(Halt::Failed(f)) => (Some(f), None),
        Some(Halt::Interrupted(sig)) => (None, Some(sig)),
        Some(Halt::WriteFailed) | None => (None, None),
    };
    // A child that crashed while being stopped is still a failure.
    let failure = failure.or_else(|| children.crashed(t0));
    RunEnd {
        failure,
        interrupted,
        wall_s,
    }
}

/// Takes every sample that arrived into the recorder; a child whose
/// telemetry arrived is alive. `true` when every recorded frame published
/// so far is taken ([`Ports::drain_samples`]).
fn take_samples(
    ports: &Ports,
    rec: &mut Recorder,
    children: &mut Children,
) -> Result<bool, BusError> {
    let now = monotonic_ns();
    let heard = ports.drain_telemetry(rec)?;
    children.heard_from(heard, now);
    rec.record_restarts(&children.restarts, now);
    ports.drain_samples(rec)
}

/// Set-up: waits until every child has said `READY` and every port of ours
/// is connected.
fn wait_until_ready(ports: &Ports, children: &mut Children, began_ns: u64) -> Option<Halt> {
    let deadline = Instant::now() + SETUP_TIMEOUT;
    loop {
        children.handle_events();
        if let Some(f) = children.first_exit(began_ns) {
            return Some(Halt::Failed(f));
        }
        if signals::stop_requested() {
            return Some(Halt::Interrupted(signals::last_signal()));
        }
        if children.all_ready() && ports.all_connected() {
            children.warn_realtime();
            return None;
        }
        if Instant::now() >= deadline {
            let slow = children.not_ready();
            return Some(Halt::Failed(ChildFailure {
                process: slow.first().copied().unwrap_or("supervisor").into(),
                what: format!(
                    "did not become ready within {} s ({} not ready)",
                    SETUP_TIMEOUT.as_secs(),
                    slow.join(", ")
                ),
                exit_code: None,
                signal: None,
                at_s: 0.0,
                stderr_tail: Vec::new(),
            }));
        }
        // Short: the run starts this much after the last `READY` at most.
        std::thread::sleep(Duration::from_micros(250));
    }
}

/// Sets the run's start `t0`, sends it to every child, and returns it.
fn start(rec: &mut Recorder, children: &mut Children, live: &Live) -> u64 {
    let lead = match rec.mode {
        Mode::Realtime => Duration::from_nanos(START_LEAD_NS),
        Mode::Lockstep => Duration::ZERO,
    };
    live.open_interval_logs(rec, lead);
    let (t0, epoch_ns) = match rec.mode {
        Mode::Realtime => {
            let t0 = monotonic_ns() + START_LEAD_NS;
            (t0, t0)
        }
        Mode::Lockstep => (monotonic_ns(), 0),
    };
    rec.epoch_ns = epoch_ns;
    children.send_start(t0);
    println!("supervisor: run started");
    let _ = std::io::stdout().flush();
    t0
}

/// The run phase: from `t0` until every row is written, the time is up, a
/// child fails, or a signal arrives.
fn record(
    cfg: &StackConfig,
    (ports, live, linger): (&Ports, &Live, &Linger),
    rec: &mut Recorder,
    children: &mut Children,
    t0: u64,
) -> Option<Halt> {
    let mode = rec.mode;
    let end_ns = t0 + rec.samples * rec.period_ns;
    let mut progress = Progress::new();
    let mut acked = 0;
    let mut watch = Watch::new(cfg, mode);
    let (mut rows_seen, mut last_record_ns) = (rec.next_row, monotonic_ns());
    let halt = loop {
        // A failed receive loses what it would have taken (the recording
        // counts it): nothing left to wait for.
        let frames_taken = take_samples(ports, rec, children).unwrap_or_else(|e| {
            eprintln!("supervisor: {e}");
            true
        });
        let _ = rec.write_rows();
        if rec.next_row != rows_seen {
            (rows_seen, last_record_ns) = (rec.next_row, monotonic_ns());
        }
        if rec.write_failure.is_some() {
            break Some(Halt::WriteFailed);
        }
        if mode == Mode::Lockstep && rec.next_row > acked && frames_taken {
            acked = rec.next_row;
            if let Err(e) = ports.acknowledge(acked) {
                eprintln!("supervisor: {e}");
            }
        }
        children.handle_events();
        live.tick(rec, children, linger);

        if rec.complete()
            || (mode == Mode::Realtime
                && realtime_recording_over(monotonic_ns(), end_ns, last_record_ns))
        {
            break None;
        }
        if signals::stop_requested() {
            break Some(Halt::Interrupted(signals::last_signal()));
        }
        if let Some(halt) = watch.children(ports, rec, children, t0) {
            break halt;
        }
        let shown_s = match mode {
            Mode::Realtime => monotonic_ns().saturating_sub(t0) as f64 * 1e-9,
            Mode::Lockstep => rec.seconds_at(rec.next_row),
        };
        progress.show(
            shown_s,
            cfg.duration_s(),
            rec.rows.last(),
            [0, 1, 2].map(|i| rec.procs[i].deadline_misses),
        );
        std::thread::sleep(match mode {
            Mode::Lockstep => Duration::from_micros(500),
            Mode::Realtime => Duration::from_millis(2),
        });
    };
    progress.clear();
    halt
}

/// What the recording watches besides the samples: the children's exits
/// and restarts, their silences, and (real time) the fault schedule.
struct Watch {
    mode: Mode,
    heartbeat_ns: u64,
    policy: RestartPolicy,
    faults: FaultDriver,
    /// By child index: the end of a scheduled kill's downtime.
    not_before_ns: [u64; 3],
}

impl Watch {
    fn new(cfg: &StackConfig, mode: Mode) -> Self {
        let s = &cfg.supervisor;
        Self {
            mode,
            heartbeat_ns: cfg.heartbeat_timeout_ns(),
            policy: RestartPolicy::new(
                s.on_child_failure,
                s.max_restarts,
                (s.restart_window_s * 1e9) as u64,
            ),
            // Lockstep: every process reads the schedule itself.
            faults: match mode {
                Mode::Realtime => FaultDriver::new(&cfg.faults),
                Mode::Lockstep => FaultDriver::default(),
            },
            not_before_ns: [0; 3],
        }
    }

    /// One look at the children at the run's time since `t0`: the faults
    /// due, the exits (restarted, or the end of the run), the restarts
    /// due, the silences. `Some` when the run must end.
    fn children(
        &mut self,
        ports: &Ports,
        rec: &mut Recorder,
        children: &mut Children,
        t0: u64,
    ) -> Option<Option<Halt>> {
        let now = monotonic_ns();
        for &(_, action) in self.faults.due(now.saturating_sub(t0)) {
            let (process, signal) = match action {
                FaultAction::Stop(p) => (p, libc::SIGSTOP),
                FaultAction::Continue(p) => (p, libc::SIGCONT),
                FaultAction::Kill {
                    process,
                    not_before_ns,
                } => {
                    self.not_before_ns[index_of(process)] = t0 + not_before_ns;
                    (process, libc::SIGKILL)
                }
            };
            let at_s = now.saturating_sub(t0) as f64 * 1e-9;
            let name = signals::signal_name(signal);
            eprintln!(
                "supervisor: [[faults]] {name} to {} at {at_s:.3} s",
                process.as_str(),
            );
            children.signal(index_of(process), signal);
            rec.record_fault(process, signal, at_s, now);
        }
        if let Some(i) = children.exited() {
            // Take what it published before it went, then judge.
            let _ = take_samples(ports, rec, children);
            let _ = rec.write_rows();
            children.handle_events();
            // Lockstep: every child exits by itself after the plant's last
            // state; a lost grasp also ends the run (not a child failure).
            let run_over = rec.next_row >= rec.samples
                || rec.grasp_lost_seq.is_some()
                || rec.drives_stopped_seq.is_some();
            let failure = children.exit_failure(i, t0, run_over)?;
            if i == PLANT || run_over {
                return Some(Some(Halt::Failed(failure)));
            }
            match self.policy.allow(PROCESS_OF[i], now) {
                Ok(()) => {
                    let died_at_s = rec.run_time_s();
                    children.plan_restart(i, self.not_before_ns[i].max(now), died_at_s);
                    rec.rows.watch_restart(PROCESS_OF[i], died_at_s);
                }
                Err(why) => {
                    let mut failure = failure;
                    failure.what = format!("{} (not restarted: {why})", failure.what);
                    return Some(Some(Halt::Failed(failure)));
                }
            }
        }
        if let Some(f) = children.restart_due(now) {
            return Some(Some(Halt::Failed(f)));
        }
        children.start_restarted();
        if self.mode == Mode::Realtime || rec.next_row > 0 {
            children.note_silences(now, self.heartbeat_ns);
        }
        None
    }
}

/// The fault schedule's processes by child index.
const PROCESS_OF: [FaultProcess; 3] = [
    FaultProcess::Plant,
    FaultProcess::Vision,
    FaultProcess::Controller,
];

fn index_of(process: FaultProcess) -> usize {
    match process {
        FaultProcess::Plant => PLANT,
        FaultProcess::Vision => VISION,
        FaultProcess::Controller => CONTROLLER,
    }
}

/// Stops the children in order, still recording (the plant's last
/// states), then writes the rows that are complete.
fn stop(cfg: &StackConfig, ports: &Ports, rec: &mut Recorder, children: &mut Children) {
    // In real time the plant holds the hand: once the controller is gone it
    // must reach its safe output, and that is recorded.
    let plant_patience = (rec.mode == Mode::Realtime)
        .then(|| Duration::from_nanos(cfg.watchdog_ns()) + SAFE_OUTPUT_MARGIN);
    children.stop_in_order(plant_patience, |children| {
        let _ = take_samples(ports, rec, children);
        rec.at_safe_output()
    });
    let _ = take_samples(ports, rec, children);
    let _ = rec.write_rows();
    children.handle_events();
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_plant_behind_the_clock_is_waited_for_while_its_records_come() {
        let end = 6_000_000_000;
        // Before the grace: never over.
        assert!(!realtime_recording_over(end + END_GRACE_NS - 1, end, 0));
        // Past it, with the plant's last record long ago: over.
        assert!(realtime_recording_over(end + END_GRACE_NS, end, end));
        // A second later, but a record came 10 ms ago: wait for the rest.
        let now = end + 1_000_000_000;
        assert!(!realtime_recording_over(now, end, now - 10_000_000));
        // Silent for the grace: given up on.
        assert!(realtime_recording_over(now, end, now - END_GRACE_NS));
    }
}
