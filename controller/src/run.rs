//! The controller process: [`ControllerSim`] behind the bus.
//!
//! # Lockstep
//!
//! For every plant state k, in order: wait for the estimate answering k,
//! call [`ControllerSim::step`] at t_k (the state's simulated time) with
//! that estimate, publish the command answering k. Exactly what
//! `supervisor simulate` does in one process.
//!
//! # Real time
//!
//! Answers each state as it arrives (waiting with the `[realtime]` wait
//! strategy), with the newest estimate received so far. If several states
//! are waiting, only the newest is answered (a command for an old state is
//! worth nothing to a zero-order-hold plant) and the skipped ones count as
//! sequence gaps. The controller's "deadline" is the state's `t_sample_ns`:
//! its wake-up latency is the time from the plant's publication to the
//! controller running, and a deadline miss is a command finished more than
//! one control period after its state was sampled (the plant has moved
//! on). The age of the estimate at use, `t_computed_ns − capture_time_ns`,
//! goes into the command and the telemetry.

use core::time::Duration;

use hand_bus::{
    monotonic_ns, Bus, CycleTelemetry, PlantState, ProcessKind, Publisher, Subscriber,
    TelemetryPublisher, TorqueCommand, VisionEstimate, NOT_MEASURED,
};

use hand_stack::alloc::AllocWindow;
use hand_stack::child::{
    apply_realtime, prepare_wait, print_line, stop_requested, wait_connected, wait_for_start,
    wait_strategy, ChildArgs, ChildError, DoneReport, Expect, ReadyReport, READY_PREFIX,
};
use hand_stack::closed_loop::{ControllerSim, StartPoint};
use hand_stack::config::{Mode, StackConfig};
use hand_stack::convert::{command_sample, joint_reading};

struct Ports {
    states: Subscriber<PlantState>,
    estimates: Subscriber<VisionEstimate>,
    commands: Publisher<TorqueCommand>,
    telemetry: TelemetryPublisher,
}

/// The controller process: see the module documentation.
pub fn run(cfg: &StackConfig, args: &ChildArgs) -> Result<DoneReport, ChildError> {
    let start = StartPoint::new(cfg)?;
    let bus = Bus::open(&args.instance, "controller")?;
    let names = bus.names().clone();
    let ports = Ports {
        states: bus.subscriber(&names.plant_state())?,
        estimates: bus.subscriber(&names.vision_estimate())?,
        commands: bus.publisher(&names.controller_command())?,
        telemetry: TelemetryPublisher::open(&bus, ProcessKind::Controller)?,
    };
    let mut done = DoneReport {
        process: "controller".into(),
        ..Default::default()
    };
    // plant, supervisor
    if !wait_connected(&[
        Expect::Publisher(&ports.states),
        Expect::Publisher(&ports.estimates),
        Expect::Subscribers(&ports.commands, 2),
    ])? {
        return Ok(done);
    }
    let strategy = wait_strategy(args.mode, cfg);
    prepare_wait(&ports.states, strategy)?;
    if args.mode == Mode::Lockstep {
        prepare_wait(&ports.estimates, strategy)?;
    }
    let rt = apply_realtime(
        args.mode,
        cfg.realtime.controller_priority,
        cfg.realtime.controller_cpu,
        cfg,
    );
    print_line(
        READY_PREFIX,
        &ReadyReport {
            process: "controller".into(),
            pid: std::process::id(),
            rt,
        },
    );
    if wait_for_start().is_none() {
        return Ok(done);
    }
    let mut controller = ControllerSim::new(cfg, &start);
    match args.mode {
        Mode::Lockstep => lockstep(cfg, &ports, &mut controller, &mut done)?,
        Mode::Realtime => realtime(cfg, &ports, &mut controller, &mut done)?,
    }
    Ok(done)
}

/// Waits for the next state (oldest first). `None` on stop or on the
/// plant's `STOPPING` state.
fn next_state(
    states: &Subscriber<PlantState>,
    strategy: hand_bus::WaitStrategy,
) -> Result<Option<PlantState>, ChildError> {
    loop {
        if let Some(s) = states.receive()? {
            return Ok((!s.has_flag(PlantState::STOPPING)).then_some(s));
        }
        if stop_requested() {
            return Ok(None);
        }
        states.wait(strategy, Duration::from_millis(100))?;
    }
}

fn lockstep(
    cfg: &StackConfig,
    ports: &Ports,
    controller: &mut ControllerSim,
    done: &mut DoneReport,
) -> Result<(), ChildError> {
    let strategy = wait_strategy(Mode::Lockstep, cfg);
    let mut allocs = AllocWindow::default();
    let mut seq = 0u64;
    'states: while let Some(state) = next_state(&ports.states, strategy)? {
        let k = state.seq;
        let estimate = loop {
            if let Some(e) = ports.estimates.receive()? {
                if e.answers_state_seq == k {
                    break e;
                }
                continue; // an older one: never in lockstep, but harmless
            }
            if stop_requested() {
                break 'states;
            }
            ports.estimates.wait(strategy, Duration::from_millis(100))?;
        };
        let wake = monotonic_ns();
        let t_ns = state.sim_time_ns;
        let theta = estimate.is_valid().then_some(estimate.theta_o_measured);
        let cmd = controller.step(t_ns, theta, &joint_reading(&state));
        let mut sample = command_sample(&cmd);
        sample.seq = seq;
        sample.answers_state_seq = k;
        sample.t_computed_ns = t_ns;
        if estimate.is_valid() {
            sample.estimate_seq = estimate.seq;
            sample.estimate_age_ns = t_ns.saturating_sub(estimate.capture_time_ns);
        }
        ports.commands.publish(sample)?;
        let end = monotonic_ns();
        let mut rec = CycleTelemetry::new(ProcessKind::Controller, k);
        rec.deadline_ns = wake;
        rec.wake_ns = wake;
        rec.work_end_ns = end;
        rec.compute_ns = end - wake;
        rec.estimate_age_ns = sample.estimate_age_ns;
        ports.telemetry.publish(rec)?;
        seq += 1;
        done.cycles += 1;
        allocs.cycle_done();
    }
    done.heap_allocations_in_cycles = allocs.count();
    Ok(())
}

fn realtime(
    cfg: &StackConfig,
    ports: &Ports,
    controller: &mut ControllerSim,
    done: &mut DoneReport,
) -> Result<(), ChildError> {
    let strategy = wait_strategy(Mode::Realtime, cfg);
    let period = cfg.control_period_ns();
    let mut allocs = AllocWindow::default();
    let mut latest: Option<VisionEstimate> = None;
    let mut last_state: Option<u64> = None;
    let mut overruns = 0u64;
    let mut seq = 0u64;
    while !stop_requested() {
        ports.states.wait(strategy, Duration::from_millis(100))?;
        let wake = monotonic_ns();
        let Some(state) = ports.states.receive_latest()? else {
            continue;
        };
        if state.has_flag(PlantState::STOPPING) {
            break;
        }
        if let Some(last) = last_state {
            done.sequence_gaps += state.seq.saturating_sub(last + 1);
        }
        last_state = Some(state.seq);
        while let Some(e) = ports.estimates.receive()? {
            if e.is_valid() {
                latest = Some(e);
            }
        }
        let theta = latest.map(|e| e.theta_o_measured);
        let cmd = controller.step(state.sim_time_ns, theta, &joint_reading(&state));
        let mut sample = command_sample(&cmd);
        sample.seq = seq;
        sample.answers_state_seq = state.seq;
        let now = monotonic_ns();
        sample.t_computed_ns = now;
        if let Some(e) = latest {
            sample.estimate_seq = e.seq;
            sample.estimate_age_ns = now.saturating_sub(e.capture_time_ns);
        }
        ports.commands.publish(sample)?;
        let end = monotonic_ns();
        if end > state.t_sample_ns + period {
            overruns += 1;
        }
        let mut rec = CycleTelemetry::new(ProcessKind::Controller, state.seq);
        rec.deadline_ns = state.t_sample_ns;
        rec.wake_ns = wake;
        rec.work_end_ns = end;
        rec.compute_ns = end - wake;
        rec.overruns = overruns;
        rec.skipped_cycles = done.sequence_gaps;
        rec.latency_ns = NOT_MEASURED;
        rec.estimate_age_ns = sample.estimate_age_ns;
        ports.telemetry.publish(rec)?;
        seq += 1;
        done.cycles += 1;
        allocs.cycle_done();
    }
    done.deadline_misses = overruns;
    done.heap_allocations_in_cycles = allocs.count();
    Ok(())
}
