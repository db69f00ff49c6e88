//! The plant process with the `canopen` backend: the I/O to the hand's 8
//! motor drives (CiA 402, cyclic synchronous torque) in place of the
//! simulated hand, publishing the same [`PlantState`] and taking the same
//! [`TorqueCommand`], so that the controller cannot tell the difference.
//!
//! # Start-up
//!
//! After its ports are connected, the plant brings the drives up
//! ([`CanopenPlant::connect`]: NMT, SDO configuration, the CiA 402 state
//! machine to Operation enabled) holding the initial command
//! (`hand_stack::hold::initial_command`): the torques that hold the initial
//! grasp. A drive that is missing,
//! of the wrong identity or faulted fails the start-up with the master's
//! message, which names the drive and the object; the plant exits 1 before
//! `READY`. From then until the supervisor's `start` line the plant keeps
//! cycling with the holding torques: the drives watch the master's
//! heartbeat and the master their TPDOs, and a silent master would make
//! every drive quick-stop after its consumer time.
//!
//! # The cycle (real time only)
//!
//! A [`PeriodicCycle`] at the CAN cycle (`plant.canopen.cycle_period_ms`,
//! which the configuration makes the control period), first deadline at the
//! run's `t0`, [`MissedCycles::Skip`]: the hardware keeps its own time, so
//! a late cycle is not made up with back-to-back SYNCs; state seq is the
//! deadline's index, and a skipped cycle leaves a gap. Cycle k:
//!
//! 1. takes the commands that arrived late;
//! 2. the torques, as in the simulated plant ([`crate::command`]): the
//!    fresh command answering the previous state, else the hold on the
//!    previous joints; the record of the previous sample;
//! 3. one master cycle ([`CanopenPlant::cycle`]): the torques through the
//!    tendon mapping into the RPDOs, SYNC k, every TPDO of SYNC k; the
//!    drives act on these torques at SYNC k + 1 (synchronous PDOs), one
//!    sample later than the simulation applies a command;
//! 4. publishes state k, stamped when the TPDOs were in: joint angles from
//!    the encoders, rates by difference, the master's flags (bits 8..15,
//!    `hand_io::flags`) OR-ed into the stack's; the object pose NaN (no
//!    drive knows it); and on `plant/ground_truth` the same state with the
//!    emulator's object pose where it offers one (see
//!    `hand_stack::config::canopen`);
//! 5. waits until the next deadline for the command answering k, and
//!    records the sensor-to-actuator latency, as the simulated plant does.
//!
//! # Safety
//!
//! The master's checks (every TPDO fresh, heartbeats, EMCY, drive states)
//! latch a stop: every drive goes to quick stop at once and stays there,
//! the command is ignored, and every later state carries
//! `hand_io::flags::QUICK_STOP` with the reason's bit. The plant keeps
//! running (holding the quick stop, publishing the flagged states) until
//! the supervisor, which ends the run on the first such state, stops it;
//! its `DONE` line says why ([`CanopenDone::stop_reason`]). Only an operator's
//! fault reset, not this process, brings the drives back. On SIGTERM the
//! drives are disabled and sent NMT stop (orderly shutdown); if this
//! process dies instead, the drives quick-stop by themselves when its
//! heartbeat stops (0x6007).

use core::time::Duration;

use hand_bus::{
    monotonic_ns, Bus, MissedCycles, PeriodicCycle, PlantRecord, PlantState, ProcessKind,
    Publisher, Subscriber, TelemetryPublisher, TorqueCommand, NOT_MEASURED,
};
use hand_io::cannelloni::CannelloniTransport;
use hand_io::canopen::master::{CanopenConfig, StopReason};
use hand_io::{flags, CanTransport, CanopenError, CanopenPlant, JointReadings};
use hand_model::JointTorques;
use hand_stack::alloc::AllocWindow;
use hand_stack::child::CanopenDone;
use hand_stack::child::{
    apply_realtime, prepare_wait, print_line, start_received, stop_requested, wait_connected,
    wait_for_start, wait_strategy, ChildArgs, ChildError, DoneReport, Expect, ReadyReport,
    READY_PREFIX,
};
use hand_stack::closed_loop::{JointReading, StartPoint};
use hand_stack::config::{Mode, RealtimeConfig, StackConfig};
use hand_stack::faults::FaultPlan;
use hand_stack::hold::{initial_command, Applied};

use crate::command::Commands;

struct Ports {
    states: Publisher<PlantState>,
    truth: Publisher<PlantState>,
    records: Publisher<PlantRecord>,
    commands: Subscriber<TorqueCommand>,
    telemetry: TelemetryPublisher,
}

fn joints(t: &JointTorques) -> [f64; 5] {
    [t.index[0], t.index[1], t.index[2], t.thumb[0], t.thumb[1]]
}

/// The plant process with the canopen backend: see the module
/// documentation.
pub fn run(cfg: &StackConfig, args: &ChildArgs) -> Result<DoneReport, ChildError> {
    let start = StartPoint::new(cfg)?;
    let bus = Bus::open(&args.instance, "plant")?;
    let names = bus.names().clone();
    let ports = Ports {
        states: bus.publisher(&names.plant_state())?,
        truth: bus.publisher(&names.plant_ground_truth())?,
        records: bus.publisher(&names.plant_record())?,
        commands: bus.subscriber(&names.controller_command())?,
        telemetry: TelemetryPublisher::open(&bus, ProcessKind::Plant)?,
    };
    let mut done = DoneReport {
        process: "plant".into(),
        ..Default::default()
    };
    if !wait_connected(&[
        // controller
        Expect::Subscribers(&ports.states, 1),
        // vision, supervisor
        Expect::Subscribers(&ports.truth, 2),
        // supervisor
        Expect::Subscribers(&ports.records, 1),
        Expect::Publisher(&ports.commands),
    ])? {
        return Ok(done);
    }
    prepare_wait(&ports.commands, wait_strategy(args.mode, cfg))?;
    let safe = initial_command(cfg, &start).torques;
    let (mut drives, mut report) = connect_drives(cfg, &start, &safe)?;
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
    hold_until_start(&mut drives, joints(&safe), cfg.control_period_ns())?;
    let result = match wait_for_start() {
        Some(t0) => {
            let mut can = CanLoop {
                cfg,
                ports: &ports,
                drives: &mut drives,
                cmds: Commands::new(cfg, &start, FaultPlan::default()),
                report: &mut report,
                period: cfg.control_period_ns(),
                samples: cfg.total_samples(),
                previous: None,
                after: None,
            };
            realtime(&mut can, t0, &mut done)
        }
        None => Ok(()),
    };
    shut_down(&mut drives, &mut report);
    done.canopen = Some(report);
    result.map(|()| done)
}

/// Brings the 8 drives up holding the safe output (encoders zeroed at the
/// initial grasp unless the table gives a homing pose), and starts the
/// report of the drives.
fn connect_drives(
    cfg: &StackConfig,
    start: &StartPoint,
    safe: &JointTorques,
) -> Result<(CanopenPlant, CanopenDone), ChildError> {
    let o = start.hand.observe(&start.grasp.state);
    let grasp_joints = [
        o.index_joints[0],
        o.index_joints[1],
        o.index_joints[2],
        o.thumb_joints[0],
        o.thumb_joints[1],
    ];
    let can_cfg = cfg.plant.canopen.to_config(grasp_joints, joints(safe))?;
    let bus_text = format!("{:?}", can_cfg.bus);
    let load = can_cfg.bus_load();
    eprintln!(
        "plant: starting 8 drives (nodes {:?}) over {bus_text}, {:.0} Hz, bus load {:.0}%",
        can_cfg.node_ids,
        1.0 / can_cfg.cycle_period.as_secs_f64(),
        100.0 * load.load
    );
    let drives = open_drives(&can_cfg).map_err(|e| {
        let hint = start_failure_hint(&e, &can_cfg.bus);
        ChildError::Drives(format!("the drives did not start: {e}{hint}"))
    })?;
    let report = CanopenDone {
        bus: bus_text,
        nodes: can_cfg.node_ids.to_vec(),
        enabled_at_start: drives
            .drives()
            .iter()
            .filter(|d| d.state == hand_io::canopen::cia402::DriveState::OperationEnabled)
            .count(),
        rated_torque_mnm: drives.drives().iter().map(|d| d.rated_torque_mnm).collect(),
        bus_load: load.load,
        max_rate_hz: load.max_rate_hz,
        ..Default::default()
    };
    eprintln!(
        "plant: {} of 8 drives in Operation enabled, holding the grasp",
        report.enabled_at_start
    );
    Ok((drives, report))
}

/// Opens the bus, saying on stderr which addresses it uses (the port bound
/// included), and brings the drives up.
fn open_drives(cfg: &CanopenConfig) -> Result<CanopenPlant, CanopenError> {
    match &cfg.bus {
        hand_io::Bus::Cannelloni { local, remote } => {
            let transport = CannelloniTransport::bind(*local, Some(*remote))?;
            let bound = transport.local_addr()?;
            let reach = if bound.ip().is_loopback() && remote.ip().is_loopback() {
                "loopback only"
            } else {
                "off loopback: plant.canopen.allow_remote = true"
            };
            eprintln!(
                "plant: the CAN bus is cannelloni UDP from {bound} to the gateway {remote} ({reach})"
            );
            let transport: Box<dyn CanTransport> = Box::new(transport);
            CanopenPlant::with_transport(cfg.clone(), transport)
        }
        hand_io::Bus::SocketCan { .. } => CanopenPlant::connect(cfg.clone()),
    }
}

/// What the operator can do about a failed start-up, beyond the master's
/// message: silence on loopback is most likely no emulator; a drive that
/// answered with another identity is named in the configuration's terms;
/// a faulted one needs the operator's fault reset.
fn start_failure_hint(e: &CanopenError, bus: &hand_io::Bus) -> String {
    match e {
        CanopenError::Timeout { .. } => match bus {
            hand_io::Bus::Cannelloni { remote, .. } if remote.ip().is_loopback() => format!(
                " (nothing answering at {remote}? `supervisor run --backend canopen --start-emulator` starts the drive emulator)"
            ),
            _ => String::new(),
        },
        CanopenError::Identity { object, found, .. } => {
            let key = if object.starts_with("0x1018:1") {
                "vendor_id"
            } else {
                "product_code"
            };
            format!(
                " (if it is: plant.canopen.{key} = 0x{found:08X} in the configuration's [plant.canopen])"
            )
        }
        CanopenError::DriveFault { .. } => " (on the command line: `supervisor run --clear-faults`)".into(),
        _ => String::new(),
    }
}

/// Keeps cycling the drives with `hold` until the run starts (or a stop
/// is asked for): the drives watch the master's heartbeat and the master
/// their TPDOs, so a silent master would quick-stop every drive.
fn hold_until_start(
    drives: &mut CanopenPlant,
    hold: [f64; 5],
    period_ns: u64,
) -> Result<(), ChildError> {
    let mut next = monotonic_ns();
    while !start_received() && !stop_requested() {
        drives
            .cycle(hold)
            .map_err(|e| ChildError::Drives(format!("the drives' bus failed: {e}")))?;
        next += period_ns;
        let now = monotonic_ns();
        if next > now {
            std::thread::sleep(Duration::from_nanos(next - now));
        } else {
            next = now;
        }
    }
    Ok(())
}

/// The drives' end of the report (SYNCs, EMCYs, stop reason, states), then
/// the orderly shutdown: disable and NMT stop.
fn shut_down(drives: &mut CanopenPlant, report: &mut CanopenDone) {
    report.syncs_total = drives.syncs();
    report.ground_truth_sets = drives.ground_truth_sets();
    report.emergencies = drives.emergencies().iter().map(|e| e.to_string()).collect();
    if let Some(r) = drives.stop_reason() {
        report.stop_reason.get_or_insert_with(|| r.to_string());
        note_stop(report, r);
    }
    report.drive_states_before_shutdown = drives.end_states();
    if let Err(e) = drives.shutdown() {
        eprintln!("plant: the orderly shutdown of the drives failed: {e}");
        report.shutdown_error = Some(e.to_string());
    }
    // After the shutdown: what the drives were really left in.
    report.drive_states_at_end = drives.end_states();
}

/// The drive and the emergency code of a stop, into the report.
fn note_stop(report: &mut CanopenDone, reason: &StopReason) {
    report.stop_node = reason.node();
    report.stop_emergency_code = match reason {
        StopReason::Emergency(e) => Some(e.code),
        _ => None,
    };
}

/// State k from the master's readings: what the drives measure, NaN for
/// what they cannot.
fn state_of(r: &JointReadings, seq: u64, sim_time_ns: u64) -> PlantState {
    let mut s = PlantState {
        seq,
        sim_time_ns,
        x_o: f64::NAN,
        y_o: f64::NAN,
        theta_o: f64::NAN,
        dx_o: f64::NAN,
        dy_o: f64::NAN,
        dtheta_o: f64::NAN,
        d_n: [f64::NAN; 2],
        d_t: [f64::NAN; 2],
        applied_command_seq: NOT_MEASURED,
        ..Default::default()
    };
    s.set_joint_angles(r.angles);
    s.set_joint_rates(r.rates);
    s
}

/// The state with the emulator's object pose, if it offers one.
fn with_truth(s: &PlantState, truth: Option<&hand_io::truth::GroundTruth>) -> PlantState {
    let mut t = *s;
    if let Some(g) = truth {
        [t.x_o, t.y_o, t.theta_o] = g.object;
        [t.dx_o, t.dy_o, t.dtheta_o] = g.object_rate;
        t.d_n = g.d_n;
        t.d_t = g.d_t;
        if g.lost {
            t.flags |= PlantState::GRASP_LOST;
        }
    }
    t
}

/// The CAN cycle of one run: the drives, the command path, the report.
struct CanLoop<'a> {
    cfg: &'a StackConfig,
    ports: &'a Ports,
    drives: &'a mut CanopenPlant,
    cmds: Commands,
    report: &'a mut CanopenDone,
    period: u64,
    samples: u64,
    /// The previous cycle's state (with the ground truth) and joints.
    previous: Option<(PlantState, JointReading)>,
    after: Option<Applied<TorqueCommand>>,
}

fn bus_failed(e: hand_io::CanopenError) -> ChildError {
    ChildError::Drives(format!("the drives' bus failed: {e}"))
}

impl CanLoop<'_> {
    /// The torques of this cycle: the fresh command answering the previous
    /// state, or the hold on the previous joints; the record of the
    /// previous sample. Before any state: the initial command's.
    fn torques(&mut self) -> Result<[f64; 5], ChildError> {
        let Some((prev, j)) = self.previous else {
            return Ok(joints(&self.cmds.initial_torques()));
        };
        let applied = self.cmds.apply(prev.seq, &j);
        self.ports
            .records
            .publish(Commands::record(&prev, &applied))?;
        self.after = Some(applied);
        Ok(joints(&applied.torques))
    }

    /// One cycle's exchange with the drives and state `k` published (on
    /// `plant/state` as the drives measure it, on `plant/ground_truth` with
    /// the emulator's object pose). Returns the sample time.
    fn exchange(&mut self, k: u64, done: &mut DoneReport) -> Result<u64, ChildError> {
        let torques = self.torques()?;
        let r = self.drives.cycle(torques).map_err(bus_failed)?;
        let t_sample = monotonic_ns();
        let mut state = state_of(&r, k, k * self.period);
        state.t_sample_ns = t_sample;
        self.cmds.fill_state(&mut state, self.after.as_ref());
        state.flags |= r.flags;
        self.ports.states.publish(state)?;
        let truth = with_truth(&state, self.drives.ground_truth());
        self.ports.truth.publish(truth)?;
        if truth.has_flag(PlantState::GRASP_LOST) && done.grasp_lost.is_none() {
            done.grasp_lost = Some(format!(
                "the emulated hand lost the grasp by {:.3} s of the run (the drive emulator's ground truth)",
                k as f64 * self.period as f64 * 1e-9
            ));
        }
        note_drive_flags(self.report, self.drives, r.flags, k, k < self.samples);
        let j = JointReading {
            theta11: r.angles[0],
            theta11_dot: r.rates[0],
            theta21: r.angles[3],
            theta21_dot: r.rates[3],
        };
        self.previous = Some((truth, j));
        Ok(t_sample)
    }

    /// The last state, flagged `STOPPING`, with the drives' last readings
    /// on the initial command's torques.
    fn finish(&mut self, k: u64) -> Result<(), ChildError> {
        let r = self
            .drives
            .cycle(joints(&self.cmds.initial_torques()))
            .map_err(bus_failed)?;
        let mut s = state_of(&r, k + 1, (k + 1) * self.period);
        s.t_sample_ns = monotonic_ns();
        self.cmds.fill_state(&mut s, self.after.as_ref());
        s.flags |= r.flags | PlantState::STOPPING;
        self.ports.states.publish(s)?;
        self.ports
            .truth
            .publish(with_truth(&s, self.drives.ground_truth()))?;
        Ok(())
    }
}

fn realtime(can: &mut CanLoop<'_>, t0: u64, done: &mut DoneReport) -> Result<(), ChildError> {
    let strategy = wait_strategy(Mode::Realtime, can.cfg);
    let mut cycle = PeriodicCycle::with_first_deadline(t0, can.period, MissedCycles::Skip);
    let mut allocs = AllocWindow::default();
    let syncs_at_start = can.drives.syncs();
    let mut k = 0;
    while !stop_requested() {
        let start = cycle.wait();
        k = start.cycle;
        can.cmds.drain(&can.ports.commands)?;
        let t_sample = can.exchange(k, done)?;
        let end = cycle.end();
        if end.overrun {
            done.deadline_misses += 1;
        }
        let latency = can.cmds.wait_answer_until(
            &can.ports.commands,
            k,
            strategy,
            end.next_deadline_ns,
            t_sample,
        )?;
        can.ports.telemetry.publish_cycle(&start, &end, |t| {
            t.latency_ns = latency;
            t.compute_ns = t_sample - start.wake_ns;
        })?;
        done.cycles += 1;
        allocs.cycle_done();
    }
    let wall_s = monotonic_ns().saturating_sub(t0) as f64 * 1e-9;
    can.report.syncs_in_run = can.drives.syncs() - syncs_at_start;
    can.report.cycle_rate_hz = if wall_s > 0.0 {
        done.cycles as f64 / wall_s
    } else {
        0.0
    };
    done.heap_allocations_in_cycles = allocs.count();
    can.cmds.report(done);
    can.finish(k)
}

/// The master's flags of cycle `k` into the drives' report: what was seen
/// during the run, tension saturation, and the first quick stop with its
/// reason.
fn note_drive_flags(
    report: &mut CanopenDone,
    drives: &CanopenPlant,
    cycle_flags: u32,
    k: u64,
    in_run: bool,
) {
    if in_run {
        report.flags_seen |= cycle_flags;
        if cycle_flags & flags::TENSION_SATURATED != 0 {
            report.tension_saturated_cycles += 1;
        }
    }
    if cycle_flags & flags::QUICK_STOP != 0 && report.stopped_at_state.is_none() {
        report.stopped_at_state = Some(k);
        if let Some(reason) = drives.stop_reason() {
            eprintln!("plant: every drive is in quick stop: {reason}");
            report.stop_reason = Some(reason.to_string());
            note_stop(report, reason);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::net::SocketAddr;

    fn cannelloni(remote: &str) -> hand_io::Bus {
        hand_io::Bus::Cannelloni {
            local: "127.0.0.1:0".parse().unwrap(),
            remote: remote.parse::<SocketAddr>().unwrap(),
        }
    }

    #[test]
    fn a_drive_that_answered_is_not_taken_for_silence() {
        let bus = cannelloni("127.0.0.1:20000");
        let silent = CanopenError::Timeout {
            node: 1,
            what: "NMT reset node".into(),
        };
        assert!(start_failure_hint(&silent, &bus).contains("nothing answering at 127.0.0.1:20000"));
        let wrong = CanopenError::Identity {
            node: 5,
            object: "0x1018:1 (vendor id)",
            expected: 0x4841_4E44,
            found: 0xFB,
        };
        let hint = start_failure_hint(&wrong, &bus);
        assert_eq!(
            hint,
            " (if it is: plant.canopen.vendor_id = 0x000000FB in the configuration's [plant.canopen])"
        );
        let product = CanopenError::Identity {
            node: 5,
            object: "0x1018:2 (product code)",
            expected: 0x402,
            found: 0x1234,
        };
        assert!(
            start_failure_hint(&product, &bus).contains("plant.canopen.product_code = 0x00001234")
        );
        let modes = CanopenError::ModeUnsupported {
            node: 2,
            supported: 0x80,
        };
        assert_eq!(start_failure_hint(&modes, &bus), "");
        let faulted = CanopenError::DriveFault {
            node: 3,
            error_code: 0x2310,
        };
        assert!(start_failure_hint(&faulted, &bus).contains("supervisor run --clear-faults"));
        // Off loopback the silence has other causes than a missing emulator.
        assert_eq!(
            start_failure_hint(&silent, &cannelloni("10.0.0.2:20000")),
            ""
        );
    }
}
