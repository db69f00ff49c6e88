//! The plant process with the `sim` backend: the simulated hand behind the
//! bus.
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
//! runs more than [`LOCKSTEP_WINDOW`] samples ahead
//! of the recording: no sample can be overwritten in a subscriber buffer.
//! The watchdog does not apply: time stands still while the plant waits; a
//! silent controller is caught by the supervisor's heartbeat instead.
//!
//! # Safety
//!
//! The watchdog and the refusal of bad commands are [`crate::command`]'s.

use core::time::Duration;

use hand_bus::{
    monotonic_ns, Bus, CycleTelemetry, MissedCycles, PeriodicCycle, PlantState, ProcessKind,
    Publisher, Subscriber, TelemetryPublisher, TorqueCommand, WaitStrategy, NOT_MEASURED,
};
use hand_model::JointTorques;
use hand_stack::alloc::AllocWindow;
use hand_stack::child::{
    apply_realtime, prepare_wait, print_line, stop_requested, wait_connected, wait_for_start,
    wait_strategy, ChildArgs, ChildError, DoneReport, Expect, ReadyReport, LOCKSTEP_WINDOW,
    READY_PREFIX,
};
use hand_stack::closed_loop::{PlantSim, StartPoint};
use hand_stack::config::{Mode, StackConfig};
use hand_stack::convert::state_from_observation;

use crate::command::{safe_torques, wait_answer_until, CommandHold, Watchdog};

struct Ports {
    states: Publisher<PlantState>,
    commands: Subscriber<TorqueCommand>,
    telemetry: TelemetryPublisher,
    /// The supervisor's acknowledgements (lockstep only).
    acks: Option<Subscriber<CycleTelemetry>>,
}

/// The plant process with the simulated hand: see the module documentation.
pub fn run(cfg: &StackConfig, args: &ChildArgs) -> Result<DoneReport, ChildError> {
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
