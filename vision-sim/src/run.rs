//! The vision process: the simulated camera and its link to the
//! controller, a [`DelayLine`](camera_model::DelayLine) fed with the plant's ground truth θ_o.
//!
//! # Lockstep
//!
//! For every plant state k, in order: step the delay line at t_k = k·T
//! (the state's simulated time) with θ_o of state k, and publish the
//! estimate answering k — `valid = 0` before the first frame arrives, so
//! that the controller, which waits for the estimate of its state, always
//! gets one. Exactly what `supervisor simulate` does in one process.
//!
//! # Real time
//!
//! A [`PeriodicCycle`] at the control period, half a period after the
//! plant's deadlines (so the plant's state of the same period has usually
//! arrived). Each cycle takes the newest state, steps the delay line on
//! `CLOCK_MONOTONIC` (frame 0 exposed at the run's start `t0`:
//! [`DelayLine::starting_at`](camera_model::DelayLine::starting_at)), and publishes an estimate only when a new
//! frame has been delivered. The camera's frame rate, latency, jitter and
//! drops are the delay line's: frames are exposed at `t0 + k·frame_period`
//! and delivered after their latency in real time; the cycle only sets the
//! granularity (one control period) at which a delivery is noticed.
//! Missed cycles are skipped ([`MissedCycles::Skip`]): the delay line is
//! stepped on the clock, so nothing is lost by skipping, only noticed
//! later.
//!
//! # The camera
//!
//! Both modes step a [`Camera`]: the delay line, and with `[vision]
//! estimator = "image"` the image path. For every frame due, the frame is
//! rendered at the ground-truth pose of the state in hand straight into a
//! loaned sample of `<instance>/vision/frame` (no copy of the image), its
//! θ_o estimated from the image moments and fed to the delay line, and the
//! sample sent. The cost shows in the `vision_compute` histogram and in the
//! report's `estimator.render_estimate_ms`.
//!
//! # Live delay changes
//!
//! Every cycle (lockstep: every state) first handles the `ControlRequest`s
//! of `<instance>/supervisor/control` (`supervisor inject`): each goes
//! through [`Camera::set_timing`], the path of the scheduled changes, so it
//! applies from the next captured frame, and gets a `ControlReply` on
//! `<instance>/vision/control_reply` with the timing now in force. A
//! refused request changes nothing. Every change is in the `DONE` report.

use core::time::Duration;

use camera_model::Estimate;
use hand_bus::{
    monotonic_ns, Bus, ControlReply, ControlRequest, CycleTelemetry, FrameHeader, MissedCycles,
    PeriodicCycle, PlantState, ProcessKind, Publisher, Subscriber, TelemetryPublisher,
    VisionEstimate, VisionFrame,
};
use hand_stack::alloc::AllocWindow;
use hand_stack::camera::{Camera, InjectionSource};
use hand_stack::child::{
    apply_realtime, die_as_scheduled, prepare_wait, print_line, stop_requested, wait_connected,
    wait_for_start, wait_strategy, ChildArgs, ChildError, DoneReport, Expect, ReadyReport,
    VisionCounters, READY_PREFIX,
};
use hand_stack::config::{EstimatorKind, Mode, RealtimeConfig, StackConfig};
use hand_stack::convert::estimate_sample;
use hand_stack::faults::FaultProcess;
use hand_stack::prediction::live_latency_limit;

struct Ports {
    states: Subscriber<PlantState>,
    estimates: Publisher<VisionEstimate>,
    telemetry: TelemetryPublisher,
    /// Estimator `image` only: a 4 MB pool of shared memory is not worth
    /// creating for frames nobody renders.
    frames: Option<Publisher<VisionFrame>>,
    control: Subscriber<ControlRequest>,
    replies: Publisher<ControlReply>,
}

/// The vision process: see the module documentation.
pub fn run(cfg: &StackConfig, args: &ChildArgs) -> Result<DoneReport, ChildError> {
    let bus = Bus::open(&args.instance, "vision")?;
    let names = bus.names().clone();
    let ports = Ports {
        // The camera looks at the world: with the drives' backend that is
        // the plant's ground truth (the emulated hand's object), not what
        // the drives measure (`hand_stack::config::canopen`).
        states: bus.subscriber(&match cfg.plant.backend {
            hand_stack::config::PlantBackend::Sim => names.plant_state(),
            hand_stack::config::PlantBackend::Canopen => names.plant_ground_truth(),
        })?,
        estimates: bus.publisher(&names.vision_estimate())?,
        telemetry: TelemetryPublisher::open(&bus, ProcessKind::Vision)?,
        frames: match cfg.vision.estimator {
            EstimatorKind::Image => Some(bus.publisher(&names.vision_frame())?),
            EstimatorKind::Truth => None,
        },
        control: bus.subscriber(&names.supervisor_control())?,
        replies: bus.publisher(&names.control_reply(ProcessKind::Vision))?,
    };
    let mut done = DoneReport {
        process: "vision".into(),
        ..Default::default()
    };
    // the controller
    if !wait_connected(&[
        Expect::Publisher(&ports.states),
        Expect::Subscribers(&ports.estimates, 1),
    ])? {
        return Ok(done);
    }
    if args.mode == Mode::Lockstep {
        prepare_wait(&ports.states, wait_strategy(args.mode, cfg))?;
    }
    let rt = apply_realtime(
        args.mode,
        RealtimeConfig::fifo(cfg.realtime.vision_priority),
        cfg.realtime.vision_cpu,
        cfg,
    );
    print_line(
        READY_PREFIX,
        &ReadyReport {
            process: "vision".into(),
            pid: std::process::id(),
            rt,
        },
    );
    let Some(t0) = wait_for_start() else {
        return Ok(done);
    };
    let camera = match args.mode {
        Mode::Lockstep => lockstep(cfg, args, &ports, &mut done)?,
        Mode::Realtime => realtime(cfg, &ports, t0, &mut done)?,
    };
    let c = camera.counters();
    done.vision = Some(VisionCounters {
        frames_captured: c.captured,
        frames_dropped: c.dropped,
        frames_delivered: c.delivered,
        frames_superseded: c.superseded,
    });
    done.injections = camera.injections().to_vec();
    done.estimator = camera.estimator_report();
    Ok(done)
}

/// Answers every pending `ControlRequest` at `now_ns` (see the module
/// documentation).
fn handle_control(
    ports: &Ports,
    camera: &mut Camera,
    now_ns: u64,
    predicted_critical_ms: f64,
) -> Result<(), ChildError> {
    while let Some(req) = ports.control.receive()? {
        let result = camera.set_timing(
            now_ns,
            req.delay_ms,
            req.jitter_ms,
            req.drop_probability,
            InjectionSource::Live,
            Some(req.seq),
        );
        let (delay_ms, jitter_ms, drop_probability) = camera.timing();
        ports.replies.publish(ControlReply {
            answers_seq: req.seq,
            delay_ms,
            jitter_ms,
            drop_probability,
            max_delay_ms: camera.live_latency_limit_ms(),
            predicted_critical_delay_ms: predicted_critical_ms,
            accepted: u32::from(result.is_ok()),
            error_code: result.err().map_or(ControlReply::OK, |r| r.code),
        })?;
    }
    Ok(())
}

/// Steps the camera at `now_ns` with the ground-truth `pose`; a frame due
/// is rendered into a loaned frame sample and published.
fn step_camera(
    ports: &Ports,
    camera: &mut Camera,
    now_ns: u64,
    pose: [f64; 3],
) -> Result<Option<Estimate>, ChildError> {
    let due = camera.frame_due(now_ns).zip(camera.image_size());
    match (&ports.frames, due) {
        (Some(frames), Some(((seq, capture_ns), (width, height)))) => {
            let header = FrameHeader {
                seq,
                capture_time_ns: capture_ns,
                // Through the previous step: the frames due with this
                // one are counted by the step that renders it, and are
                // reported by the next frame.
                frames_without_image: camera.frames_without_own_image(),
                width,
                height,
            };
            let mut estimate = None;
            frames.publish_frame(header, |pixels| {
                estimate = camera.step(now_ns, pose, Some(pixels));
                Ok::<(), ChildError>(())
            })?;
            Ok(estimate)
        }
        _ => Ok(camera.step(now_ns, pose, None)),
    }
}

/// The next state, oldest first; `None` on stop or on the plant's
/// `STOPPING` state.
fn next_state(
    ports: &Ports,
    strategy: hand_bus::WaitStrategy,
) -> Result<Option<PlantState>, ChildError> {
    loop {
        if let Some(state) = ports.states.receive()? {
            return Ok((!state.has_flag(PlantState::STOPPING)).then_some(state));
        }
        if stop_requested() {
            return Ok(None);
        }
        // A restarted controller connects while this waits: hand it the
        // last estimate (the history), which it needs to go on.
        ports.estimates.update_connections()?;
        ports.states.wait(strategy, Duration::from_millis(100))?;
    }
}

fn lockstep(
    cfg: &StackConfig,
    args: &ChildArgs,
    ports: &Ports,
    done: &mut DoneReport,
) -> Result<Camera, ChildError> {
    let strategy = wait_strategy(Mode::Lockstep, cfg);
    let plan = cfg.fault_plan();
    let exit_at = plan.exit_window(FaultProcess::Vision, args.restart);
    let back_from = plan.back_from(FaultProcess::Vision, args.restart);
    // A restarted camera starts afresh at the first sample it is back.
    let mut camera = match &back_from {
        Some(w) => Camera::restarted_at(cfg, w.end * cfg.control_period_ns()),
        None => Camera::new(cfg),
    };
    let (limit_ms, predicted_ms) = live_latency_limit(cfg);
    camera.limit_live_latency(limit_ms);
    let mut allocs = AllocWindow::default();
    let mut seq = 0u64;
    while let Some(state) = next_state(ports, strategy)? {
        let k = state.seq;
        if back_from.as_ref().is_some_and(|w| k < w.end) {
            continue; // still down
        }
        if exit_at.as_ref().is_some_and(|w| k >= w.start) {
            die_as_scheduled("vision");
        }
        let wake = monotonic_ns();
        let t_ns = state.sim_time_ns;
        handle_control(ports, &mut camera, t_ns, predicted_ms)?;
        let pose = [state.x_o, state.y_o, state.theta_o];
        let estimate = step_camera(ports, &mut camera, t_ns, pose)?;
        let delay_ms = camera.current_latency_ns() as f64 * 1e-6;
        let mut sample = estimate_sample(estimate.as_ref(), delay_ms, camera.fresh_age_bound_ns());
        sample.seq = seq;
        sample.answers_state_seq = k;
        // Stalled: the camera's clock runs on, but no estimate goes out;
        // the sample only tells the others that vision has taken state k.
        sample.withheld = u32::from(!plan.runs(FaultProcess::Vision, k));
        ports.estimates.publish(sample)?;
        let end = monotonic_ns();
        let mut rec = CycleTelemetry::new(ProcessKind::Vision, k);
        rec.deadline_ns = wake;
        rec.wake_ns = wake;
        rec.work_end_ns = end;
        rec.compute_ns = end - wake;
        ports.telemetry.publish(rec)?;
        seq += 1;
        done.cycles += 1;
        allocs.cycle_done();
    }
    done.heap_allocations_in_cycles = allocs.count();
    Ok(camera)
}

fn realtime(
    cfg: &StackConfig,
    ports: &Ports,
    t0: u64,
    done: &mut DoneReport,
) -> Result<Camera, ChildError> {
    let period = cfg.control_period_ns();
    let mut camera = Camera::starting_at(cfg, t0);
    let (limit_ms, predicted_ms) = live_latency_limit(cfg);
    camera.limit_live_latency(limit_ms);
    let mut cycle = PeriodicCycle::with_first_deadline(t0 + period / 2, period, MissedCycles::Skip);
    let mut allocs = AllocWindow::default();
    let mut truth: Option<(u64, [f64; 3])> = None;
    let mut last_frame = None;
    let mut seq = 0u64;
    while !stop_requested() {
        let start = cycle.wait();
        if let Some(s) = ports.states.receive_latest()? {
            if s.has_flag(PlantState::STOPPING) {
                break;
            }
            if let Some((last, _)) = truth {
                done.sequence_gaps += s.seq.saturating_sub(last + 1);
            }
            truth = Some((s.seq, [s.x_o, s.y_o, s.theta_o]));
        }
        handle_control(ports, &mut camera, start.wake_ns, predicted_ms)?;
        if let Some((state_seq, pose)) = truth {
            let estimate = step_camera(ports, &mut camera, start.wake_ns, pose)?;
            if let Some(e) = estimate.filter(|e| Some(e.frame_seq) != last_frame) {
                last_frame = Some(e.frame_seq);
                let delay_ms = camera.current_latency_ns() as f64 * 1e-6;
                let mut sample = estimate_sample(Some(&e), delay_ms, camera.fresh_age_bound_ns());
                sample.seq = seq;
                sample.answers_state_seq = state_seq;
                ports.estimates.publish(sample)?;
                seq += 1;
            }
        }
        let end = cycle.end();
        if end.overrun {
            done.deadline_misses += 1;
        }
        ports.telemetry.publish_cycle(&start, &end, |_| {})?;
        done.cycles += 1;
        allocs.cycle_done();
    }
    done.heap_allocations_in_cycles = allocs.count();
    Ok(camera)
}
