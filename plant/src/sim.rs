//! The plant process with the `sim` backend: the simulated hand behind the
//! bus.
//!
//! # Real time
//!
//! A [`PeriodicCycle`] at the control period, first deadline at the run's
//! start `t0`, [`MissedCycles::CatchUp`]: the simulated hand must take one
//! step per period of wall-clock time (physics does not stop when this
//! process is late), so a late cycle is followed by back-to-back ones, and
//! state k always describes simulated time k·T. Cycle k:
//!
//! 1. takes the commands that arrived late (after the previous wait);
//! 2. integrates sample k−1 (state k−1 → k, `substeps` RK4 steps) with the
//!    fresh command answering k−1 if it came, the plant's hold otherwise
//!    ([`crate::command`]), and publishes the record of sample k−1;
//! 3. publishes state k, stamped `t_sample_ns` = now;
//! 4. waits, until the next deadline, for the command answering k, and
//!    records the sensor-to-actuator latency: `t_sample_ns` of state k →
//!    the moment the plant receives that command (published in the cycle's
//!    telemetry as `latency_ns`).
//!
//! # Lockstep
//!
//! No clock: state k (simulated time k·T) → wait for the command answering
//! k → integrate → state k + 1 → the record and telemetry of k (see
//! [`Deferred`]), for the run's `total_samples`, then a last state flagged
//! `STOPPING`. The plant also waits for the
//! supervisor's acknowledgement (its telemetry, `cycle` = rows written) so
//! that it never runs more than
//! [`LOCKSTEP_WINDOW`](hand_stack::child::LOCKSTEP_WINDOW) samples ahead
//! of the recording (fewer with `--lockstep-window`, which the supervisor
//! gives when it records the camera's frames): no sample can be
//! overwritten in a subscriber buffer. The `[[faults]]` schedule applies: while the controller is stalled or down
//! the plant does not wait for it and holds; a plant stall holds too (and
//! the answers to its states are discarded); a plant kill ends the process
//! at the first sample of its window.

use core::time::Duration;

use hand_bus::{
    monotonic_ns, Bus, CycleTelemetry, MissedCycles, PeriodicCycle, PlantRecord, PlantState,
    ProcessKind, Publisher, Subscriber, TelemetryPublisher, TorqueCommand, VisionEstimate,
    WaitStrategy,
};
use hand_model::ModelError;
use hand_stack::alloc::AllocWindow;
use hand_stack::child::{
    apply_realtime, die_as_scheduled, prepare_wait, print_line, stop_requested, wait_connected,
    wait_for_start, wait_strategy, ChildArgs, ChildError, DoneReport, Expect, ReadyReport,
    READY_PREFIX,
};
use hand_stack::closed_loop::{JointReading, PlantSim, StartPoint};
use hand_stack::config::{Mode, RealtimeConfig, StackConfig};
use hand_stack::convert::state_from_observation;
use hand_stack::faults::{Activity, FaultPlan, FaultProcess};

use crate::command::Commands;

struct Ports {
    states: Publisher<PlantState>,
    records: Publisher<PlantRecord>,
    commands: Subscriber<TorqueCommand>,
    telemetry: TelemetryPublisher,
    /// The supervisor's acknowledgements (lockstep only).
    acks: Option<Subscriber<CycleTelemetry>>,
    /// Vision's answers, for the samples the controller does not answer
    /// (lockstep only: see [`wait_for_peers`]).
    estimates: Option<Subscriber<VisionEstimate>>,
}

/// The plant process with the simulated hand: see the module documentation.
pub fn run(cfg: &StackConfig, args: &ChildArgs) -> Result<DoneReport, ChildError> {
    let start = StartPoint::new(cfg)?;
    let bus = Bus::open(&args.instance, "plant")?;
    let names = bus.names().clone();
    let ports = Ports {
        states: bus.publisher(&names.plant_state())?,
        records: bus.publisher(&names.plant_record())?,
        commands: bus.subscriber(&names.controller_command())?,
        telemetry: TelemetryPublisher::open(&bus, ProcessKind::Plant)?,
        acks: match args.mode {
            Mode::Lockstep => Some(bus.subscriber(&names.telemetry(ProcessKind::Supervisor))?),
            Mode::Realtime => None,
        },
        estimates: match args.mode {
            Mode::Lockstep => Some(bus.subscriber(&names.vision_estimate())?),
            Mode::Realtime => None,
        },
    };
    let mut expect = vec![
        // vision, controller, supervisor
        Expect::Subscribers(&ports.states, 3),
        // supervisor
        Expect::Subscribers(&ports.records, 1),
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
        RealtimeConfig::fifo(cfg.realtime.plant_priority),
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
    let plan = match args.mode {
        Mode::Lockstep => cfg.fault_plan(),
        // In real time faults are the supervisor's to inject (signals).
        Mode::Realtime => FaultPlan::default(),
    };
    let mut plant = Plant {
        ports: &ports,
        sim: PlantSim::new(cfg, &start),
        cmds: Commands::new(cfg, &start, plan.clone()),
        period: cfg.control_period_ns(),
        allocs: AllocWindow::default(),
    };
    match args.mode {
        Mode::Lockstep => lockstep(cfg, &plan, &mut plant, args.lockstep_window, &mut done)?,
        Mode::Realtime => realtime(cfg, &mut plant, t0, &mut done)?,
    }
    plant.cmds.report(&mut done);
    done.heap_allocations_in_cycles = plant.allocs.count();
    Ok(done)
}

/// What [`Plant::step`] returns: the torques applied, the model's error if
/// the grasp was lost, the sample's record.
type Stepped = (
    hand_stack::hold::Applied<TorqueCommand>,
    Option<ModelError>,
    PlantRecord,
);

/// Lockstep: the record and the telemetry of sample k, published just
/// after state k + 1 rather than before it. Vision and the controller work
/// on state k + 1 while the plant publishes them (the plant would only
/// poll for the command meanwhile), so two publishes leave the chain's
/// critical path: about 1 µs of the 16 µs a sample takes on the bench
/// machine. Whatever ends the loop publishes what is held first, so the
/// supervisor gets every record before the last state.
#[derive(Default)]
struct Deferred(Option<(PlantRecord, CycleTelemetry)>);

impl Deferred {
    /// Publishes the record and the telemetry held, if any.
    fn publish(&mut self, ports: &Ports) -> Result<(), ChildError> {
        if let Some((record, telemetry)) = self.0.take() {
            ports.records.publish(record)?;
            ports.telemetry.publish(telemetry)?;
        }
        Ok(())
    }
}

/// The simulated hand behind its ports, with its command path.
struct Plant<'a> {
    ports: &'a Ports,
    sim: PlantSim,
    cmds: Commands,
    period: u64,
    allocs: AllocWindow,
}

impl Plant<'_> {
    /// State `k`, stamped `t_sample_ns`, after the step `after` (none for
    /// the first state).
    fn state(
        &mut self,
        k: u64,
        t_sample_ns: u64,
        after: Option<&hand_stack::hold::Applied<TorqueCommand>>,
    ) -> PlantState {
        let mut s = state_from_observation(&self.sim.observe());
        s.seq = k;
        s.sim_time_ns = k * self.period;
        s.t_sample_ns = t_sample_ns;
        self.cmds.fill_state(&mut s, after);
        s
    }

    /// Sample `k`, from `state` (state k as published): the fresh command
    /// or the hold, one integration. Returns the step's torques, the
    /// model's error if the grasp was lost, and the sample's record (for
    /// the caller to publish).
    fn step(&mut self, state: &PlantState) -> Stepped {
        let joints = JointReading::of(&self.sim.observe());
        let applied = self.cmds.apply(state.seq, &joints);
        let stepped = self.sim.step(&applied.torques);
        let record = Commands::record(state, &applied);
        (applied, stepped.err(), record)
    }

    /// The state after a lost grasp, flagged `GRASP_LOST` and `STOPPING`.
    fn publish_lost(
        &mut self,
        k: u64,
        t_sample_ns: u64,
        after: &hand_stack::hold::Applied<TorqueCommand>,
        e: &ModelError,
        done: &mut DoneReport,
    ) -> Result<(), ChildError> {
        done.grasp_lost = Some(self.cmds.loss_message(e, k.saturating_sub(1), self.period));
        let mut s = self.state(k, t_sample_ns, Some(after));
        s.flags |= PlantState::GRASP_LOST | PlantState::STOPPING;
        self.ports.states.publish(s)?;
        Ok(())
    }

    /// The last state, flagged `STOPPING`.
    fn finish(
        &mut self,
        k: u64,
        after: Option<&hand_stack::hold::Applied<TorqueCommand>>,
    ) -> Result<(), ChildError> {
        let mut s = self.state(k, monotonic_ns(), after);
        s.flags |= PlantState::STOPPING;
        self.ports.states.publish(s)?;
        Ok(())
    }
}

/// Lockstep: waits, after publishing state `k`, for the peer that must
/// take it before the plant goes on, so that every process sees every
/// state it needs whatever the schedule: the controller's answer when the
/// controller runs at `k` (taken unless the plant is stalled at `k`), else
/// vision's sample when vision is up, else nobody. Returns when it came
/// (monotonic ns), or `None` on stop.
fn wait_for_peers(
    plant: &mut Plant<'_>,
    plan: &FaultPlan,
    k: u64,
    strategy: WaitStrategy,
) -> Result<Option<u64>, ChildError> {
    let ports = plant.ports;
    // A restarted peer connects while the plant waits: hand it the state
    // it needs (the history).
    let idle = || ports.states.update_connections().map_err(ChildError::from);
    if plan.runs(FaultProcess::Controller, k) {
        return plant.cmds.wait_answer(&ports.commands, k, strategy, idle);
    }
    plant.cmds.drain(&ports.commands)?;
    let vision_up = !matches!(
        plan.activity(FaultProcess::Vision, k),
        Activity::Down { .. }
    );
    match (&ports.estimates, vision_up) {
        (Some(estimates), true) => loop {
            while let Some(e) = estimates.receive()? {
                if e.answers_state_seq >= k {
                    return Ok(Some(monotonic_ns()));
                }
            }
            if stop_requested() {
                return Ok(None);
            }
            idle()?;
            estimates.wait(strategy, Duration::from_millis(100))?;
        },
        _ => Ok(Some(monotonic_ns())),
    }
}

/// Lockstep flow control: waits until the recording is within `window`
/// samples of `k` (`--lockstep-window`, at most
/// [`LOCKSTEP_WINDOW`](hand_stack::child::LOCKSTEP_WINDOW)). `false` on
/// stop.
fn wait_for_recording(
    acks: &Subscriber<CycleTelemetry>,
    acked: &mut u64,
    k: u64,
    window: u64,
) -> Result<bool, ChildError> {
    while k >= *acked + window {
        if let Some(a) = acks.receive_latest()? {
            *acked = (*acked).max(a.cycle);
            continue;
        }
        if stop_requested() {
            return Ok(false);
        }
        acks.wait(WaitStrategy::Block, Duration::from_millis(100))?;
    }
    Ok(true)
}

fn lockstep(
    cfg: &StackConfig,
    plan: &FaultPlan,
    plant: &mut Plant<'_>,
    window: u64,
    done: &mut DoneReport,
) -> Result<(), ChildError> {
    let period = plant.period;
    let samples = cfg.total_samples();
    let strategy = wait_strategy(Mode::Lockstep, cfg);
    let ports = plant.ports;
    let acks = ports
        .acks
        .as_ref()
        .expect("lockstep opens the acknowledgements");
    let mut acked = 0u64;
    let mut after = None;
    let mut deferred = Deferred::default();
    for k in 0..samples {
        if !wait_for_recording(acks, &mut acked, k, window)? {
            deferred.publish(ports)?;
            return plant.finish(k, after.as_ref());
        }
        if plan
            .exit_window(FaultProcess::Plant, 0)
            .is_some_and(|w| k >= w.start)
        {
            deferred.publish(ports)?;
            die_as_scheduled("plant");
        }
        let begin = monotonic_ns();
        let t_ns = k * period;
        let state = plant.state(k, t_ns, after.as_ref());
        let published = monotonic_ns();
        ports.states.publish(state)?;
        deferred.publish(ports)?;
        let Some(at) = wait_for_peers(plant, plan, k, strategy)? else {
            return plant.finish(k + 1, after.as_ref());
        };
        let answered = plan.runs(FaultProcess::Controller, k) && plan.runs(FaultProcess::Plant, k);
        let (applied, lost, record) = plant.step(&state);
        let end = monotonic_ns();
        let mut rec = CycleTelemetry::new(ProcessKind::Plant, k);
        rec.deadline_ns = begin;
        rec.wake_ns = begin;
        rec.work_end_ns = end;
        rec.compute_ns = (published - begin) + (end - at);
        rec.latency_ns = if answered {
            at - published
        } else {
            hand_bus::NOT_MEASURED
        };
        deferred.0 = Some((record, rec));
        done.cycles += 1;
        plant.allocs.cycle_done();
        if let Some(e) = lost {
            deferred.publish(ports)?;
            return plant.publish_lost(k + 1, t_ns + period, &applied, &e, done);
        }
        after = Some(applied);
    }
    deferred.publish(ports)?;
    plant.finish(samples, after.as_ref())
}

fn realtime(
    cfg: &StackConfig,
    plant: &mut Plant<'_>,
    t0: u64,
    done: &mut DoneReport,
) -> Result<(), ChildError> {
    let period = plant.period;
    let strategy = wait_strategy(Mode::Realtime, cfg);
    let ports = plant.ports;
    let mut cycle = PeriodicCycle::with_first_deadline(t0, period, MissedCycles::CatchUp);
    let mut k = 0u64;
    let mut previous: Option<PlantState> = None;
    let mut after = None;
    while !stop_requested() {
        let start = cycle.wait();
        // Commands that arrived after the previous cycle stopped waiting.
        plant.cmds.drain(&ports.commands)?;
        if let Some(prev) = previous {
            let (applied, lost, record) = plant.step(&prev);
            ports.records.publish(record)?;
            if let Some(e) = lost {
                return plant.publish_lost(k, monotonic_ns(), &applied, &e, done);
            }
            after = Some(applied);
        }
        let t_sample = monotonic_ns();
        let state = plant.state(k, t_sample, after.as_ref());
        ports.states.publish(state)?;
        previous = Some(state);
        let end = cycle.end();
        if end.overrun {
            done.deadline_misses += 1;
        }
        // Wait for the answer to k until the next deadline.
        let latency = plant.cmds.wait_answer_until(
            &ports.commands,
            k,
            strategy,
            end.next_deadline_ns,
            t_sample,
        )?;
        ports.telemetry.publish_cycle(&start, &end, |r| {
            r.latency_ns = latency;
            r.compute_ns = t_sample - start.wake_ns;
        })?;
        done.cycles += 1;
        plant.allocs.cycle_done();
        k += 1;
    }
    plant.finish(k, after.as_ref())
}
