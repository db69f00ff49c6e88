//! The controller process: [`ControllerSim`] behind the bus.
//!
//! A controller, at its first start as after a restart, initialises its
//! law from the first state it answers: the STP integrator from the θ₁₁^d
//! the plant holds, the integral controller's ∫e likewise
//! ([`ControllerSim::resume`]). At the start of a run these are the initial
//! values; after a restart the loop resumes where the plant held it.
//!
//! # Lockstep
//!
//! For every plant state k, in order: wait for the estimate answering k
//! (unless the schedule has vision stalled or down at k: then the newest
//! estimate so far), call [`ControllerSim::step`] at t_k (the state's
//! simulated time) with it, publish the command answering k. Exactly what
//! `supervisor simulate` does in one process. The `[[faults]]` schedule
//! applies: a stall sends nothing for its samples (the law does not step);
//! a kill makes the process die (SIGKILL) at the first sample of its
//! window, and the restarted process answers from the sample after it.
//!
//! # Real time
//!
//! Answers each state as it arrives (waiting with the `[realtime]` wait
//! strategy), with the newest estimate received so far. If several states
//! are waiting, only the newest is answered (a command for an old state is
//! worth nothing to the plant) and the skipped ones count as sequence gaps.
//! The controller's "deadline" is the state's `t_sample_ns`: its wake-up
//! latency is the time from the plant's publication to the controller
//! running, and a deadline miss is a command finished more than one control
//! period after its state was sampled (the plant has moved on). The age of
//! the estimate at use, `t_computed_ns − capture_time_ns`, goes into the
//! command and the telemetry; `t_computed_ns` is the one clock reading the
//! decision used (taken before the law steps), so that the recorded command
//! says exactly how old the law saw its estimate. Faults are the
//! supervisor's to inject (signals), not this process's.
//!
//! # Replay
//!
//! With `--replay` (and `--mode lockstep`), the real-time decisions again,
//! on what `supervisor replay` presents: see [`crate::replay`].
//!
//! # Stale estimates
//!
//! An estimate older than the camera's bound (or `[controller]
//! max_estimate_age_ms`) holds the integrator; the PD stage runs on. The
//! samples and episodes are in the `DONE` report.

use core::time::Duration;

use hand_bus::{
    monotonic_ns, Bus, CycleTelemetry, PlantState, ProcessKind, TelemetryPublisher, VisionEstimate,
    NOT_MEASURED,
};

use hand_stack::alloc::AllocWindow;
use hand_stack::child::{
    apply_realtime, die_as_scheduled, prepare_wait, print_line, stop_requested, wait_connected,
    wait_for_start, wait_strategy, ChildArgs, ChildError, DoneReport, Expect, ReadyReport,
    READY_PREFIX,
};
use hand_stack::closed_loop::{CommandInfo, ControllerSim, StartPoint};
use hand_stack::config::{Mode, RealtimeConfig, StackConfig};
use hand_stack::convert::{estimate_at_use, joint_reading};
use hand_stack::faults::{Activity, FaultPlan, FaultProcess};

use crate::cycle::{answer, command_for, Ports};

/// The controller process: see the module documentation. `replay`: the
/// loop of [`crate::replay`] instead of the mode's.
pub fn run(cfg: &StackConfig, args: &ChildArgs, replay: bool) -> Result<DoneReport, ChildError> {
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
    // the plant
    if !wait_connected(&[
        Expect::Publisher(&ports.states),
        Expect::Publisher(&ports.estimates),
        Expect::Subscribers(&ports.commands, 1),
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
        RealtimeConfig::fifo(cfg.realtime.controller_priority),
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
        _ if replay => crate::replay::replay(cfg, &ports, &mut controller, &mut done)?,
        Mode::Lockstep => lockstep(cfg, args, &ports, &mut controller, &mut done)?,
        Mode::Realtime => realtime(cfg, &ports, &mut controller, &mut done)?,
    }
    let (episodes, total) = controller.stale_estimates().list();
    done.stale_estimate_samples = controller.stale_estimates().samples();
    done.stale_estimate_episodes_total = total;
    done.stale_estimate_episodes = episodes.iter().map(Into::into).collect();
    Ok(done)
}

/// Lockstep: the next state, oldest first; `None` on stop or on the
/// plant's `STOPPING` state. While vision is due to answer the state
/// expected next, this sleeps on vision's estimate topic, not on the state
/// topic: vision publishes its answer to state k only after the plant
/// published k, so that one wake-up finds both, where sleeping on the
/// state woke this process twice per sample (for the state, then again
/// for the estimate). It sleeps on the state topic where vision will not
/// answer: vision down at `expected`, the plant's last state (`STOPPING`,
/// after `total`), or an estimate already waiting. A state vision does not
/// answer after all (a lost grasp's `STOPPING`) is found at the wait's
/// time out; the values are the same either way.
fn next_state_lockstep(
    ports: &Ports,
    plan: &FaultPlan,
    (expected, total): (u64, u64),
    strategy: hand_bus::WaitStrategy,
) -> Result<Option<PlantState>, ChildError> {
    loop {
        if let Some(s) = ports.states.receive()? {
            return Ok((!s.has_flag(PlantState::STOPPING)).then_some(s));
        }
        if stop_requested() {
            return Ok(None);
        }
        let vision_answers = expected < total
            && !matches!(
                plan.activity(FaultProcess::Vision, expected),
                Activity::Down { .. }
            );
        if vision_answers && !ports.estimates.has_samples()? {
            ports.estimates.wait(strategy, Duration::from_millis(100))?;
        } else {
            ports.states.wait(strategy, Duration::from_millis(100))?;
        }
    }
}

/// Lockstep: waits for vision's sample for state `k` (vision answers every
/// state it takes; a later one means this process lagged while stalled or
/// down) and makes it the newest estimate unless vision withheld it. Does
/// not wait while the schedule has vision down at `k`, nor when a sample
/// for `k` or later was taken already (`seen`: the newest state vision's
/// samples answered): lagging through a stall, this process takes the
/// states and vision's samples from two buffers that overflow at different
/// samples, so it can take vision's answer to the stall's last state while
/// still on an earlier one, and must not then wait for it again: the plant
/// waits for this process's answer to that state, and vision has nothing
/// more to send (a deadlock at the stall's end, seen in CI). `false` on
/// stop.
fn estimate_for(
    ports: &Ports,
    plan: &FaultPlan,
    k: u64,
    newest: &mut Option<VisionEstimate>,
    seen: &mut Option<u64>,
    strategy: hand_bus::WaitStrategy,
) -> Result<bool, ChildError> {
    if matches!(
        plan.activity(FaultProcess::Vision, k),
        Activity::Down { .. }
    ) {
        return Ok(true);
    }
    loop {
        if seen.is_some_and(|s| s >= k) {
            return Ok(true);
        }
        while let Some(e) = ports.estimates.receive()? {
            if e.answers_state_seq >= k {
                *seen = Some(e.answers_state_seq);
                if !e.is_withheld() {
                    *newest = Some(e);
                }
                return Ok(true);
            }
        }
        if stop_requested() {
            return Ok(false);
        }
        ports.estimates.wait(strategy, Duration::from_millis(100))?;
    }
}

fn lockstep(
    cfg: &StackConfig,
    args: &ChildArgs,
    ports: &Ports,
    controller: &mut ControllerSim,
    done: &mut DoneReport,
) -> Result<(), ChildError> {
    let strategy = wait_strategy(Mode::Lockstep, cfg);
    let default_delay_ms = CommandInfo::initial(cfg).vision_delay_ms;
    let plan = cfg.fault_plan();
    let exit_at = plan.exit_window(FaultProcess::Controller, args.restart);
    let back_from = plan.back_from(FaultProcess::Controller, args.restart);
    let mut allocs = AllocWindow::default();
    let mut seq = 0u64;
    let mut newest: Option<VisionEstimate> = None;
    let mut seen: Option<u64> = None;
    let mut resumed = false;
    let total = cfg.total_samples();
    let mut expected = 0;
    while let Some(state) = next_state_lockstep(ports, &plan, (expected, total), strategy)? {
        let k = state.seq;
        expected = k + 1;
        if back_from.as_ref().is_some_and(|w| k < w.end) {
            continue; // still down: the plant holds these samples
        }
        if exit_at.as_ref().is_some_and(|w| k >= w.start) {
            die_as_scheduled("controller");
        }
        // The estimate first: vision answers every state it takes, whether
        // this process is stalled or not.
        if !estimate_for(ports, &plan, k, &mut newest, &mut seen, strategy)? {
            break;
        }
        if !plan.runs(FaultProcess::Controller, k) {
            continue; // stalled: nothing sent, the law does not step
        }
        if !resumed {
            controller.resume(state.held_theta11_desired, state.held_integral);
            resumed = true;
        }
        let wake = monotonic_ns();
        let t_ns = state.sim_time_ns;
        let used = newest.as_ref().and_then(|e| estimate_at_use(e, t_ns));
        let cmd = controller.step(k, t_ns, used, &joint_reading(&state));
        let sample = command_for(&cmd, seq, &state, newest.as_ref(), t_ns, default_delay_ms);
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
    let default_delay_ms = CommandInfo::initial(cfg).vision_delay_ms;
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
        match last_state {
            Some(last) => done.sequence_gaps += state.seq.saturating_sub(last + 1),
            None => controller.resume(state.held_theta11_desired, state.held_integral),
        }
        last_state = Some(state.seq);
        while let Some(e) = ports.estimates.receive()? {
            if e.is_valid() {
                latest = Some(e);
            }
        }
        let sample = answer(
            controller,
            seq,
            &state,
            latest.as_ref(),
            monotonic_ns(),
            default_delay_ms,
        );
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
