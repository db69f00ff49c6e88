//! The plant process: the simulated hand behind the bus (backend `sim`;
//! the motor drives of backend `canopen` are [`super::plant_canopen`]).
//!
//! # Real time
//!
//! A [`PeriodicCycle`] at the control period, first deadline at the run's
//! start `t0`, [`MissedCycles::CatchUp`]: the simulated hand must take one
//! step per period of wall-clock time, so a late cycle is followed by
//! back-to-back ones, and state k always describes simulated time k·T.
//! Cycle k:
//!
//! 1. takes the commands that arrived late (after the previous wait);
//! 2. integrates one control sample (state k−1 → k, `substeps` RK4 steps)
//!    with the newest accepted command held (zero-order hold), or with the
//!    safe output if the watchdog has expired;
//! 3. publishes state k, stamped `t_sample_ns` = now;
//! 4. waits, until the next deadline, for the command answering k, and
//!    records the sensor-to-actuator latency: `t_sample_ns` of state k →
//!    the moment the plant receives that command (published in the cycle's
//!    telemetry as `latency_ns`). The command takes effect in the next
//!    integration, as in lockstep.
//!
//! # Lockstep
//!
//! No clock: state k (simulated time k·T) → wait for the command answering
//! k → integrate → state k + 1, for the run's `total_samples`, then a last
//! state flagged `STOPPING`. The plant also waits for the supervisor's
//! acknowledgement (its telemetry, `cycle` = rows written) so that it never
//! runs more than [`LOCKSTEP_WINDOW`](super::LOCKSTEP_WINDOW) samples ahead
//! of the recording: no sample can be overwritten in a subscriber buffer.
//! The watchdog does not apply: time stands still while the plant waits; a
//! silent controller is caught by the supervisor's heartbeat instead.
//!
//! # Safety
//!
//! - **Watchdog** (`plant.watchdog_ms`, default 20 ms), on the plant's own
//!   sample clock (the deadlines, i.e. the simulated hand's time): if no
//!   acceptable command arrived during the last `watchdog_ms`, the plant
//!   applies the [safe output](safe_torques) and flags its states
//!   `WATCHDOG_SAFE_OUTPUT`; each entry into the safe output counts one
//!   trip. The controller has one watchdog period from the start of the
//!   run to send its first command.
//! - **Refusal**: a command with a non-finite torque or one beyond
//!   [`TORQUE_LIMIT_NM`] is never applied; the previous command stays held,
//!   the next state is flagged `COMMAND_REFUSED`, and it is counted (in
//!   the states' `refused_commands` and the `DONE` report). A refused
//!   command does not feed the watchdog.

use core::time::Duration;

use hand_bus::CycleTelemetry;
use hand_bus::{
    monotonic_ns, Bus, MissedCycles, PeriodicCycle, PlantState, ProcessKind, Publisher, Subscriber,
    TelemetryPublisher, TorqueCommand, WaitOutcome, WaitStrategy, NOT_MEASURED,
};
use plant::JointTorques;

use super::alloc::AllocWindow;
use super::convert::{state_from_observation, torques_of};
use super::{
    apply_realtime, prepare_wait, print_line, stop_requested, wait_connected, wait_for_start,
    wait_strategy, ChildArgs, ChildError, DoneReport, Expect, Mode, ReadyReport, LOCKSTEP_WINDOW,
    READY_PREFIX,
};
use crate::config::{ControllerKind, StackConfig};
use crate::stack::{PlantSim, StartPoint};

/// Largest torque magnitude the plant applies at any joint, N·m.
///
/// The paper's run needs well under 1 N·m (the holding torques are a few
/// tenths); 5 N·m is several times what any configured gain produces in
/// a sane run, and still within what the small geared motors of such a
/// hand can deliver. A command beyond it is a bug or a corrupted sample,
/// and is refused.
pub const TORQUE_LIMIT_NM: f64 = 5.0;

/// The safe output: the bias torques that hold the initial grasp, i.e. the
/// [`StartPoint`]'s holding torques, at the joints the configured
/// controller drives (θ₁₁ and θ₂₁ for STP, θ₁₂ and θ₂₂ for the integral
/// controller, whose Eq. (12) adds them as its τ_i2). This is what either
/// controller outputs at rest at the grasp, so switching to it is
/// bumpless there. It holds the object for a while, not for ever: without
/// the controller's feedback the grasp's rolling mode is not stabilised.
pub fn safe_torques(cfg: &StackConfig, start: &StartPoint) -> JointTorques {
    let [index, thumb] = start.grasp.holding_torque;
    match cfg.controller_kind() {
        ControllerKind::Stp => JointTorques {
            index: [index, 0.0, 0.0],
            thumb: [thumb, 0.0],
        },
        ControllerKind::Integral => JointTorques {
            index: [0.0, index, 0.0],
            thumb: [0.0, thumb],
        },
    }
}

/// Why a command was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Refusal {
    /// A torque is NaN or infinite.
    NonFinite,
    /// A torque's magnitude exceeds [`TORQUE_LIMIT_NM`].
    OutOfRange,
}

/// The torques of `c`, or why they must not be applied.
pub fn check_command(c: &TorqueCommand) -> Result<JointTorques, Refusal> {
    if !c.is_finite() {
        return Err(Refusal::NonFinite);
    }
    if c.torques().iter().any(|u| u.abs() > TORQUE_LIMIT_NM) {
        return Err(Refusal::OutOfRange);
    }
    Ok(torques_of(c))
}

/// The plant's watchdog on its sample clock (ns of the plant's deadlines).
#[derive(Debug, Clone, Copy)]
pub struct Watchdog {
    timeout_ns: u64,
    last_fresh_ns: u64,
    tripped: bool,
    trips: u64,
}

impl Watchdog {
    /// A watchdog fed at `now_ns` (the start of the run).
    pub fn new(timeout_ns: u64, now_ns: u64) -> Self {
        Self {
            timeout_ns,
            last_fresh_ns: now_ns,
            tripped: false,
            trips: 0,
        }
    }

    /// An acceptable command arrived at `now_ns`.
    pub fn feed(&mut self, now_ns: u64) {
        self.last_fresh_ns = self.last_fresh_ns.max(now_ns);
    }

    /// Whether the safe output applies at `now_ns`: more than the timeout
    /// since the last acceptable command. Counts a trip on each entry.
    pub fn check(&mut self, now_ns: u64) -> bool {
        let expired = now_ns.saturating_sub(self.last_fresh_ns) > self.timeout_ns;
        if expired && !self.tripped {
            self.trips += 1;
        }
        self.tripped = expired;
        expired
    }

    /// Entries into the safe output so far.
    pub fn trips(&self) -> u64 {
        self.trips
    }
}

/// The command the plant holds and the bookkeeping of what it receives.
#[derive(Debug, Clone, Copy)]
pub struct CommandHold {
    torques: JointTorques,
    seq: u64,
    refused: u64,
    refused_since_state: bool,
}

impl CommandHold {
    /// Holding the safe output, no command received yet.
    pub fn new(safe: JointTorques) -> Self {
        Self {
            torques: safe,
            seq: NOT_MEASURED,
            refused: 0,
            refused_since_state: false,
        }
    }

    /// Takes a received command: holds it if acceptable (and returns true),
    /// refuses and counts it otherwise.
    pub fn take(&mut self, c: &TorqueCommand) -> bool {
        match check_command(c) {
            Ok(t) => {
                self.torques = t;
                self.seq = c.seq;
                true
            }
            Err(_) => {
                self.refused += 1;
                self.refused_since_state = true;
                false
            }
        }
    }

    /// The held torques.
    pub fn torques(&self) -> &JointTorques {
        &self.torques
    }

    /// `seq` of the held command, [`NOT_MEASURED`] before the first.
    pub fn seq(&self) -> u64 {
        self.seq
    }

    /// Commands refused so far.
    pub fn refused(&self) -> u64 {
        self.refused
    }

    /// Whether a command was refused since the last call (for the
    /// `COMMAND_REFUSED` flag of the next state).
    pub fn take_refused_flag(&mut self) -> bool {
        std::mem::take(&mut self.refused_since_state)
    }
}

struct Ports {
    states: Publisher<PlantState>,
    commands: Subscriber<TorqueCommand>,
    telemetry: TelemetryPublisher,
    /// The supervisor's acknowledgements (lockstep only).
    acks: Option<Subscriber<CycleTelemetry>>,
}

/// The plant process: see the module documentation.
pub fn run(cfg: &StackConfig, args: &ChildArgs) -> Result<DoneReport, ChildError> {
    if cfg.plant.backend == crate::config::PlantBackend::Canopen {
        return super::plant_canopen::run(cfg, args);
    }
    let start = StartPoint::new(cfg)?;
    let bus = Bus::open(&args.instance, "plant")?;
    let names = bus.names().clone();
    let ports = Ports {
        states: bus.publisher(&names.plant_state())?,
        commands: bus.subscriber(&names.controller_command())?,
        telemetry: TelemetryPublisher::open(&bus, ProcessKind::Plant)?,
        acks: match args.mode {
            Mode::Lockstep => Some(bus.subscriber(&names.telemetry(ProcessKind::Supervisor))?),
            Mode::Realtime => None,
        },
    };
    let mut expect = vec![
        // vision, controller, supervisor
        Expect::Subscribers(&ports.states, 3),
        Expect::Publisher(&ports.commands),
    ];
    if let Some(acks) = &ports.acks {
        expect.push(Expect::Publisher(acks));
    }
    let mut done = DoneReport {
        process: "plant".into(),
        ..Default::default()
    };
    if !wait_connected(&expect)? {
        return Ok(done);
    }
    prepare_wait(&ports.commands, wait_strategy(args.mode, cfg))?;
    if let Some(acks) = &ports.acks {
        prepare_wait(acks, WaitStrategy::Block)?;
    }
    let rt = apply_realtime(
        args.mode,
        cfg.realtime.plant_priority,
        cfg.realtime.plant_cpu,
        cfg,
    );
    print_line(
        READY_PREFIX,
        &ReadyReport {
            process: "plant".into(),
            pid: std::process::id(),
            rt,
        },
    );
    let Some(t0) = wait_for_start() else {
        return Ok(done);
    };
    let mut sim = PlantSim::new(cfg, &start);
    let safe = safe_torques(cfg, &start);
    match args.mode {
        Mode::Lockstep => lockstep(cfg, &ports, &mut sim, safe, &mut done)?,
        Mode::Realtime => realtime(cfg, &ports, &mut sim, safe, t0, &mut done)?,
    }
    Ok(done)
}

/// A state k with the observation of `sim` and the plant's bookkeeping.
fn state_now(
    sim: &PlantSim,
    seq: u64,
    sim_time_ns: u64,
    hold: &mut CommandHold,
    applied_seq: u64,
    watchdog_trips: u64,
    flags: u32,
) -> PlantState {
    let mut s = state_from_observation(&sim.observe());
    s.seq = seq;
    s.sim_time_ns = sim_time_ns;
    s.applied_command_seq = applied_seq;
    s.watchdog_trips = watchdog_trips;
    s.refused_commands = hold.refused();
    s.flags = flags
        | if hold.take_refused_flag() {
            PlantState::COMMAND_REFUSED
        } else {
            0
        };
    s
}

fn lockstep(
    cfg: &StackConfig,
    ports: &Ports,
    sim: &mut PlantSim,
    safe: JointTorques,
    done: &mut DoneReport,
) -> Result<(), ChildError> {
    let period = cfg.control_period_ns();
    let samples = cfg.total_samples();
    let strategy = wait_strategy(Mode::Lockstep, cfg);
    let mut hold = CommandHold::new(safe);
    let mut applied = NOT_MEASURED;
    let mut acked = 0u64;
    let mut allocs = AllocWindow::default();
    let acks = ports
        .acks
        .as_ref()
        .expect("lockstep opens the acknowledgements");
    for k in 0..samples {
        // Flow control: never more than the window ahead of the recording.
        while k >= acked + LOCKSTEP_WINDOW {
            if let Some(a) = acks.receive_latest()? {
                acked = acked.max(a.cycle);
                continue;
            }
            if stop_requested() {
                return finish(
                    ports,
                    sim,
                    k,
                    k * period,
                    &mut hold,
                    applied,
                    0,
                    done,
                    allocs,
                );
            }
            acks.wait(WaitStrategy::Block, Duration::from_millis(100))?;
        }
        let begin = monotonic_ns();
        let t_ns = k * period;
        let mut state = state_now(sim, k, t_ns, &mut hold, applied, 0, 0);
        state.t_sample_ns = t_ns;
        let published = monotonic_ns();
        ports.states.publish(state)?;
        let Some(at) = wait_answer(&ports.commands, k, strategy, &mut hold)? else {
            return finish(
                ports,
                sim,
                k + 1,
                (k + 1) * period,
                &mut hold,
                applied,
                0,
                done,
                allocs,
            );
        };
        applied = hold.seq();
        let stepped = sim.step(hold.torques());
        let end = monotonic_ns();
        let mut rec = CycleTelemetry::new(ProcessKind::Plant, k);
        rec.deadline_ns = begin;
        rec.wake_ns = begin;
        rec.work_end_ns = end;
        rec.compute_ns = (published - begin) + (end - at);
        rec.latency_ns = at - published;
        ports.telemetry.publish(rec)?;
        done.cycles += 1;
        allocs.cycle_done();
        if let Err(e) = stepped {
            done.grasp_lost = Some(e.to_string());
            let mut s = state_now(sim, k + 1, t_ns + period, &mut hold, applied, 0, 0);
            s.t_sample_ns = t_ns + period;
            s.flags |= PlantState::GRASP_LOST | PlantState::STOPPING;
            ports.states.publish(s)?;
            done.refused_commands = hold.refused();
            done.heap_allocations_in_cycles = allocs.count();
            return Ok(());
        }
    }
    finish(
        ports,
        sim,
        samples,
        samples * period,
        &mut hold,
        applied,
        0,
        done,
        allocs,
    )
}

/// Waits for the command answering state `k`, taking (and counting) every
/// command on the way. Returns when it was received (monotonic ns), or
/// `None` when a stop was requested.
fn wait_answer(
    commands: &Subscriber<TorqueCommand>,
    k: u64,
    strategy: WaitStrategy,
    hold: &mut CommandHold,
) -> Result<Option<u64>, ChildError> {
    loop {
        while let Some(c) = commands.receive()? {
            hold.take(&c);
            if c.answers_state_seq == k {
                return Ok(Some(monotonic_ns()));
            }
        }
        if stop_requested() {
            return Ok(None);
        }
        commands.wait(strategy, Duration::from_millis(100))?;
    }
}

/// Real time: waits for the command answering state `k` (stamped at
/// `t_sample`) until `until_ns`, taking every command on the way (a fresh
/// one feeds the watchdog at `deadline`). Returns the sensor-to-actuator
/// latency, or [`NOT_MEASURED`] when the answer did not come in time (the
/// held command stays) or a stop was requested. Shared by the simulated
/// and the CANopen backends.
#[allow(clippy::too_many_arguments)]
pub(crate) fn wait_answer_until(
    commands: &Subscriber<TorqueCommand>,
    k: u64,
    strategy: WaitStrategy,
    until_ns: u64,
    t_sample: u64,
    hold: &mut CommandHold,
    watchdog: &mut Watchdog,
    deadline: u64,
) -> Result<u64, ChildError> {
    loop {
        let now = monotonic_ns();
        if now >= until_ns || stop_requested() {
            return Ok(NOT_MEASURED);
        }
        let outcome = commands.wait(strategy, Duration::from_nanos(until_ns - now))?;
        if outcome == WaitOutcome::TimedOut {
            return Ok(NOT_MEASURED);
        }
        while let Some(c) = commands.receive()? {
            let at = monotonic_ns();
            if hold.take(&c) {
                watchdog.feed(deadline);
            }
            if c.answers_state_seq == k {
                return Ok(at - t_sample);
            }
        }
    }
}

/// The last state, flagged `STOPPING`, and the final counters.
#[allow(clippy::too_many_arguments)]
fn finish(
    ports: &Ports,
    sim: &PlantSim,
    seq: u64,
    sim_time_ns: u64,
    hold: &mut CommandHold,
    applied: u64,
    trips: u64,
    done: &mut DoneReport,
    allocs: AllocWindow,
) -> Result<(), ChildError> {
    done.heap_allocations_in_cycles = allocs.count();
    done.refused_commands = hold.refused();
    done.watchdog_trips = trips;
    let mut s = state_now(
        sim,
        seq,
        sim_time_ns,
        hold,
        applied,
        trips,
        PlantState::STOPPING,
    );
    s.t_sample_ns = monotonic_ns();
    ports.states.publish(s)?;
    Ok(())
}

fn realtime(
    cfg: &StackConfig,
    ports: &Ports,
    sim: &mut PlantSim,
    safe: JointTorques,
    t0: u64,
    done: &mut DoneReport,
) -> Result<(), ChildError> {
    let period = cfg.control_period_ns();
    let strategy = wait_strategy(Mode::Realtime, cfg);
    let mut cycle = PeriodicCycle::with_first_deadline(t0, period, MissedCycles::CatchUp);
    let mut hold = CommandHold::new(safe);
    let mut watchdog = Watchdog::new(cfg.watchdog_ns(), t0);
    let mut allocs = AllocWindow::default();
    let mut applied = NOT_MEASURED;
    let mut k = 0u64;
    while !stop_requested() {
        let start = cycle.wait();
        let deadline = start.deadline_ns;
        // Commands that arrived after the previous cycle stopped waiting.
        while let Some(c) = ports.commands.receive()? {
            if hold.take(&c) {
                watchdog.feed(deadline);
            }
        }
        let safe_now = watchdog.check(deadline);
        if safe_now {
            done.safe_output_cycles += 1;
        }
        let mut flags = 0;
        if k > 0 {
            let (torques, seq) = if safe_now {
                flags |= PlantState::WATCHDOG_SAFE_OUTPUT;
                (&safe, NOT_MEASURED)
            } else {
                (hold.torques(), hold.seq())
            };
            applied = seq;
            if let Err(e) = sim.step(torques) {
                done.grasp_lost = Some(e.to_string());
                let mut s = state_now(sim, k, k * period, &mut hold, applied, watchdog.trips(), 0);
                s.t_sample_ns = monotonic_ns();
                s.flags |= PlantState::GRASP_LOST | PlantState::STOPPING;
                ports.states.publish(s)?;
                done.refused_commands = hold.refused();
                done.watchdog_trips = watchdog.trips();
                done.heap_allocations_in_cycles = allocs.count();
                return Ok(());
            }
        }
        let mut state = state_now(
            sim,
            k,
            k * period,
            &mut hold,
            applied,
            watchdog.trips(),
            flags,
        );
        let t_sample = monotonic_ns();
        state.t_sample_ns = t_sample;
        ports.states.publish(state)?;
        let end = cycle.end();
        if end.overrun {
            done.deadline_misses += 1;
        }

        // Wait for the answer to k until the next deadline.
        let latency = wait_answer_until(
            &ports.commands,
            k,
            strategy,
            end.next_deadline_ns,
            t_sample,
            &mut hold,
            &mut watchdog,
            deadline,
        )?;
        ports.telemetry.publish_cycle(&start, &end, |r| {
            r.latency_ns = latency;
            r.compute_ns = t_sample - start.wake_ns;
        })?;
        done.cycles += 1;
        allocs.cycle_done();
        k += 1;
    }
    finish(
        ports,
        sim,
        k,
        k * period,
        &mut hold,
        applied,
        watchdog.trips(),
        done,
        allocs,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn command(u: [f64; 5]) -> TorqueCommand {
        let mut c = TorqueCommand::default();
        c.set_torques(u);
        c
    }

    #[test]
    fn commands_beyond_the_limit_or_non_finite_are_refused() {
        assert!(check_command(&command([0.1, 0.0, 0.0, -0.2, 0.0])).is_ok());
        let edge = command([TORQUE_LIMIT_NM, 0.0, 0.0, -TORQUE_LIMIT_NM, 0.0]);
        assert!(check_command(&edge).is_ok());
        assert_eq!(
            check_command(&command([0.0, 0.0, f64::NAN, 0.0, 0.0])),
            Err(Refusal::NonFinite)
        );
        assert_eq!(
            check_command(&command([0.0, f64::NEG_INFINITY, 0.0, 0.0, 0.0])),
            Err(Refusal::NonFinite)
        );
        assert_eq!(
            check_command(&command([0.0, 0.0, 0.0, 0.0, TORQUE_LIMIT_NM * 1.001])),
            Err(Refusal::OutOfRange)
        );
    }

    #[test]
    fn a_refused_command_keeps_the_previous_one_held_and_is_counted() {
        let safe = JointTorques {
            index: [0.3, 0.0, 0.0],
            thumb: [-0.1, 0.0],
        };
        let mut hold = CommandHold::new(safe);
        assert_eq!((hold.seq(), *hold.torques()), (NOT_MEASURED, safe));
        let mut good = command([0.2, 0.0, 0.0, 0.1, 0.0]);
        good.seq = 7;
        assert!(hold.take(&good));
        let mut bad = command([f64::NAN; 5]);
        bad.seq = 8;
        assert!(!hold.take(&bad));
        assert_eq!(hold.seq(), 7);
        assert_eq!(hold.torques().index[0], 0.2);
        assert_eq!(hold.refused(), 1);
        assert!(hold.take_refused_flag());
        assert!(!hold.take_refused_flag(), "the flag is for one state");
    }

    #[test]
    fn watchdog_trips_after_the_timeout_and_counts_entries() {
        let mut w = Watchdog::new(20, 100);
        assert!(!w.check(110));
        assert!(!w.check(120), "exactly the timeout is still fresh");
        assert!(w.check(121));
        assert!(w.check(150));
        assert_eq!(w.trips(), 1, "one entry, however long it lasts");
        w.feed(150);
        assert!(!w.check(151));
        assert!(w.check(171));
        assert_eq!(w.trips(), 2);
        // Feeding with an older time never moves the watchdog back.
        w.feed(10);
        assert!(w.check(172));
    }

    #[test]
    fn safe_output_is_the_holding_torque_at_the_driven_joints() {
        let cfg = StackConfig::default();
        let start = StartPoint::new(&cfg).unwrap();
        let [hi, ht] = start.grasp.holding_torque;
        let t = safe_torques(&cfg, &start);
        assert_eq!((t.index, t.thumb), ([hi, 0.0, 0.0], [ht, 0.0]));
        let mut cfg = StackConfig::default();
        cfg.controller.kind = ControllerKind::Integral;
        let start = StartPoint::new(&cfg).unwrap();
        let [hi, ht] = start.grasp.holding_torque;
        let t = safe_torques(&cfg, &start);
        assert_eq!((t.index, t.thumb), ([0.0, hi, 0.0], [0.0, ht]));
        assert!(hi.abs() < TORQUE_LIMIT_NM && ht.abs() < TORQUE_LIMIT_NM);
    }
}
