//! Case 3: the whole stack in real time, as [`crate::run::run`] runs it,
//! measured by its own telemetry.
//!
//! [`RealtimeStack`] runs `plant`, `vision-sim` and `controller` (found
//! beside the executable, as `supervisor run` finds them) for the bench's
//! cycle time and turns the run's histograms into report rows:
//!
//! - `stack-s2a`, the sensor-to-actuator latency: the plant stamps state k
//!   just before publishing it; the controller wakes on it, takes the
//!   newest estimate, computes and publishes the command answering k; the
//!   plant, waiting for that command until its next deadline, receives it.
//!   That is one round trip through the state and command topics, waited
//!   for with the configured strategy at both ends, as in case 1's state
//!   round trip of the same strategy, plus the controller's work between
//!   the two (shown as `stack-controller-compute`);
//! - `stack-wake-plant`, `stack-wake-vision`: the wake-up latency of the two
//!   periodic processes, compared with the bare loop of case 2;
//! - `stack-wake-controller`: the controller has no timer; its "wake-up" is
//!   the state's publication → the controller running, a one-way hand-off,
//!   reported without a target;
//! - `stack-controller-compute`: the controller's wake → command published;
//! - `stack-lockstep-wall`, `stack-simulate-wall`: the paper's experiment
//!   in lockstep against the same in one process, whole-process wall
//!   times of alternating runs (see [`lockstep`]);
//! - `stack-s2a-recording-off`, `stack-s2a-recording-on`,
//!   `stack-s2a-viewers-0`, `stack-s2a-viewers-2`: the sensor-to-actuator
//!   latency of the same run by slice condition, and
//!   `stack-s2a-switch-seconds`, the seconds left out at the switches (see
//!   [`slices`]: the run is cut into interleaved slices with recording off
//!   and on, with no viewer and with two).
//!
//! Scheduling: a configuration without any `[realtime]` priority that waits
//! with `block` gets the layout [`RealtimeStack::effective_config`]
//! describes (the bench's priority for the plant, one less for the others,
//! plant and controller sharing a core), so that the wake-ups compare with
//! case 2's loops, which run at that priority. Measured on 2 cores (load
//! about 3): with the three at one priority and no pinning the median
//! sensor-to-actuator latency was 57 µs, of which the controller's wake-up
//! 30 µs and its compute 13 µs, because each hand-off woke the other core
//! (an inter-processor interrupt, in a VM an exit to the host); with the
//! plant and controller on one core 37 µs, and with the plant above the
//! controller there (it runs the moment the command is published) 32 µs.
//! The two never run at once (the plant waits for the command), so the
//! shared core costs nothing. Which core mattered for the plant's wake-up
//! tail on the quiet machine: pinned with vision alone on core 0, the
//! plant's p99 wake-up was 46 and 72 µs in two of three 5 s runs (a core
//! that idles between cycles is a halted vCPU, slow to wake); on core 0
//! with vision free, 23 and 22 µs, as unpinned (19, 27 µs). A handful of
//! runs, not a proof: the bench reports what it measured. A spinning strategy gets no such layout: a
//! spinner under `SCHED_FIFO` on a shared core starves its peer.

use std::path::Path;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

use hand_bus::WaitStrategy;
use hdrhistogram::Histogram;

use super::{BenchError, StackContext, StackRole, StackRow, StackRunner, STATE_BYTES};
use crate::run::{run, RecordingSwitch, RunError, RunOptions, RunOutcome};
use hand_stack::child::wait_strategy;
use hand_stack::config::StackConfig;
use hand_stack::config::{Mode, RealtimeConfig};
use slices::{SliceTally, Viewers, SLICE_S};

pub mod lockstep;
pub mod slices;

/// The whole stack in real-time mode, for [`super::run_bench_with`].
#[derive(Debug, Clone)]
pub struct RealtimeStack {
    /// The stack's configuration; the bench sets the duration and a unique
    /// instance name, and priorities when it has none.
    pub config: StackConfig,
}

impl RealtimeStack {
    /// A runner over `config` (e.g. `StackConfig::default()`: the paper's
    /// experiment, waiting with `block`).
    pub fn new(config: StackConfig) -> Self {
        Self { config }
    }

    /// The configuration the bench runs: `self.config` with the duration
    /// and a unique instance. When it sets no priority and waits with
    /// `block`: `SCHED_FIFO` `priority` for the plant and `priority − 1`
    /// for the controller and vision, locked memory, and on two or more
    /// cores the plant and controller pinned to core 0, vision free (see
    /// the module documentation for why).
    pub fn effective_config(&self, duration_s: f64, priority: u8) -> StackConfig {
        static RUN: AtomicU64 = AtomicU64::new(0);
        let mut cfg = self.config.clone();
        cfg.supervisor.duration_s = duration_s;
        cfg.supervisor.instance = format!(
            "bench{}-stack{}",
            std::process::id(),
            RUN.fetch_add(1, Ordering::Relaxed)
        );
        let rt = &mut cfg.realtime;
        // The defaults get the bench's scheduling; a configuration of the
        // user's is run as it is.
        if *rt == hand_stack::config::RealtimeConfig::default() {
            let below = priority.saturating_sub(1).max(1);
            rt.plant_priority = priority;
            rt.controller_priority = below;
            rt.vision_priority = below;
            rt.lock_memory = true;
            let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
            if cores >= 2 && rt.plant_cpu.is_none() && rt.controller_cpu.is_none() {
                rt.plant_cpu = Some(0);
                rt.controller_cpu = Some(0);
            }
        }
        cfg
    }
}

fn strategy_text(s: WaitStrategy) -> String {
    match s {
        WaitStrategy::Block => "block".into(),
        WaitStrategy::Spin => "spin".into(),
        WaitStrategy::SpinThenBlock { spin_ns } => {
            format!("spin-then-block ({} µs)", spin_ns as f64 / 1e3)
        }
        WaitStrategy::YieldThenBlock { yield_ns } => {
            format!("yield-then-block ({} µs)", yield_ns as f64 / 1e3)
        }
    }
}

/// A failure of case 3.
fn failure(detail: String) -> BenchError {
    BenchError::Case {
        case: "stack".into(),
        detail,
    }
}

impl StackRunner for RealtimeStack {
    fn progress_units(&self, ctx_duration_s: f64) -> u64 {
        slices::slices_for(ctx_duration_s) * SLICE_S * 1000
    }

    fn run(&mut self, ctx: &StackContext<'_>) -> Result<Vec<StackRow>, BenchError> {
        let slice_count = slices::slices_for(ctx.duration_s);
        let cfg = self.effective_config((slice_count * SLICE_S) as f64, ctx.priority);
        cfg.validate()
            .map_err(|e| BenchError::Options(format!("the stack's configuration: {e}")))?;
        let out = ctx.out.join("stack");
        let switch = Arc::new(RecordingSwitch::default());
        let opts = RunOptions {
            config: cfg.clone(),
            out: out.clone(),
            mode: Mode::Realtime,
            linger: Default::default(),
            record: true,
            recording_switch: Some(switch.clone()),
            record_frames: false,
        };
        let supervisor = crate::process::sibling_binary("supervisor").map_err(|e| {
            failure(format!(
                "the slices' viewers are `supervisor top --headless`, and no supervisor binary was found \
                 ({e:?}): run the bench as `target/release/supervisor bench`, or set {}",
                crate::process::BIN_DIR_ENV
            ))
        })?;
        let supervisor_exe = supervisor.clone();
        let mut viewers = Viewers::new(supervisor, cfg.instance());
        // The run prints its own lines (and a progress line on a
        // terminal); keep the bench's bar out of their way.
        let (outcome, driven) = ctx
            .progress
            .suspend(|| run_in_slices(&opts, &switch, &mut viewers, slice_count));
        let outcome =
            outcome.map_err(|e| failure(format!("supervisor::run refused or failed: {e}")))?;
        ctx.progress.inc(self.progress_units(ctx.duration_s));
        check_outcome(&outcome, &out)?;
        driven.map_err(|e| failure(format!("the slices' viewers: {e}")))?;
        let mut all = rows(&outcome, &cfg, &out)?;
        all.extend(slice_rows(&outcome, &cfg, &out, slice_count)?);
        let lockstep_dir = ctx.out.join("lockstep");
        std::fs::create_dir_all(&lockstep_dir).map_err(|source| BenchError::Io {
            what: format!("creating {}", lockstep_dir.display()),
            source,
        })?;
        ctx.progress.set_message("stack-lockstep-wall");
        let runs = if ctx.quick {
            lockstep::QUICK_RUNS
        } else {
            lockstep::RUNS
        };
        all.extend(lockstep::compare(&supervisor_exe, &lockstep_dir, runs)?);
        Ok(all)
    }
}

/// Runs the stack on a thread of its own while this one drives the
/// slices' conditions.
fn run_in_slices(
    opts: &RunOptions,
    switch: &RecordingSwitch,
    viewers: &mut Viewers,
    slice_count: u64,
) -> (Result<RunOutcome, RunError>, Result<(), String>) {
    std::thread::scope(|s| {
        let stack = s.spawn(|| run(opts));
        let driven = slices::drive(switch, viewers, slice_count, || !stack.is_finished());
        let outcome = stack.join().unwrap_or_else(|_| {
            Err(RunError::Io(std::io::Error::other(
                "the run's thread panicked",
            )))
        });
        (outcome, driven)
    })
}

/// The rows of the slices: sensor-to-actuator merged per condition from
/// the run's per-second intervals, and the seconds left out.
fn slice_rows(
    outcome: &RunOutcome,
    cfg: &StackConfig,
    out: &Path,
    slice_count: u64,
) -> Result<Vec<StackRow>, BenchError> {
    let hlog = out.join("histograms").join("sensor_to_actuator.hlog");
    let tally = SliceTally::of(&slices::read_intervals(&hlog)?, slice_count);
    let cpu = outcome.cpu_s("plant").unwrap_or(0.0) + outcome.cpu_s("controller").unwrap_or(0.0);
    let common = format!(
        "{slice_count} slices of {SLICE_S} s in one run (recording off/on every slice, 0/{v} viewers \
         every two), the first second of each slice left out; from {}",
        hlog.display(),
        v = slices::VIEWERS,
    );
    let [rec_off, rec_on] = tally.recording;
    let [view_0, view_2] = tally.viewers;
    let conditions = [
        (
            "stack-s2a-recording-off",
            rec_off,
            "recording paused (drained and counted, not written)",
        ),
        ("stack-s2a-recording-on", rec_on, "recording run.mcap"),
        ("stack-s2a-viewers-0", view_0, "no viewer"),
        (
            "stack-s2a-viewers-2",
            view_2,
            "two `supervisor top --headless` viewers attached",
        ),
    ];
    let wall_share = |slices: u64| (slices * (SLICE_S - 1)) as f64;
    let mut rows: Vec<StackRow> = conditions
        .into_iter()
        .map(|(name, m, what)| StackRow {
            name: name.into(),
            role: StackRole::Info,
            payload_bytes: STATE_BYTES,
            slices: Some(m.medians()),
            wall_s: wall_share(m.slices.len() as u64),
            hist: m.hist,
            cpu_s: cpu,
            detail: format!(
                "sensor to actuator in the slices with {what}, merged over the other factor's levels; \
                 CPU: the whole run's plant + controller; {common}"
            ),
        })
        .collect();
    rows.push(StackRow {
        name: "stack-s2a-switch-seconds".into(),
        role: StackRole::Info,
        payload_bytes: STATE_BYTES,
        hist: tally.left_out,
        cpu_s: cpu,
        wall_s: tally.left_out_seconds.len() as f64,
        slices: None,
        detail: format!(
            "sensor to actuator in the seconds left out (at each switch, and any after the last slice): \
             seconds {:?}; {common}; run length {} s",
            tally.left_out_seconds,
            cfg.duration_s()
        ),
    });
    Ok(rows)
}

/// The run's failure, if it had one: a process that failed, the plant
/// stopping, a signal.
fn check_outcome(outcome: &RunOutcome, out: &Path) -> Result<(), BenchError> {
    if let Some(f) = &outcome.failure {
        return Err(failure(format!(
            "the stack's {} {} at {:.3} s (report in {}): {}",
            f.process,
            f.what,
            f.at_s,
            out.display(),
            f.stderr_tail.join(" | ")
        )));
    }
    if let Some(e) = &outcome.stopped {
        return Err(failure(format!(
            "the stack's plant stopped: {e} (report in {})",
            out.display()
        )));
    }
    if let Some(sig) = outcome.interrupted {
        return Err(failure(format!(
            "the stack's run was interrupted by signal {sig}"
        )));
    }
    Ok(())
}

/// How the stack ran, for every row's detail: length, wait strategy,
/// scheduling, the report's directory.
fn layout_text(cfg: &StackConfig, strategy: WaitStrategy, out: &Path) -> String {
    let rt = &cfg.realtime;
    let prio = |p: Option<u8>, cpu: Option<u16>| {
        let p = p.map_or("normal".to_owned(), |p| format!("FIFO {p}"));
        cpu.map_or(p.clone(), |c| format!("{p} on CPU {c}"))
    };
    format!(
        "{} s in real time, wait strategy {}, plant {} / controller {} / vision {}, memory {}; report in {}",
        cfg.duration_s(),
        strategy_text(strategy),
        prio(RealtimeConfig::fifo(rt.plant_priority), rt.plant_cpu),
        prio(RealtimeConfig::fifo(rt.controller_priority), rt.controller_cpu),
        prio(RealtimeConfig::fifo(rt.vision_priority), rt.vision_cpu),
        if rt.lock_memory { "locked" } else { "not locked" },
        out.display(),
    )
}

/// The report rows of a finished run (see the module documentation).
fn rows(outcome: &RunOutcome, cfg: &StackConfig, out: &Path) -> Result<Vec<StackRow>, BenchError> {
    let strategy = wait_strategy(Mode::Realtime, cfg);
    let hist = |name: &str| -> Result<Histogram<u64>, BenchError> {
        match outcome.histogram(name) {
            Some(h) if !h.is_empty() => Ok(h.clone()),
            _ => Err(failure(format!(
                "the run recorded no {name} histogram (report in {})",
                out.display()
            ))),
        }
    };
    let cpu = |p: &str| outcome.cpu_s(p).unwrap_or(0.0);
    let wall_s = cfg.duration_s();
    let s2a = hist("sensor_to_actuator")?;
    let plant_wake = hist("plant_wakeup")?;
    // Plant cycles whose command came after the next deadline have no
    // sensor-to-actuator sample.
    let late = plant_wake.len().saturating_sub(s2a.len());
    let common = layout_text(cfg, strategy, out);
    Ok(vec![
        StackRow {
            name: "stack-s2a".into(),
            role: StackRole::SensorToActuator { strategy },
            payload_bytes: STATE_BYTES,
            hist: s2a,
            slices: None,
            cpu_s: cpu("plant") + cpu("controller"),
            wall_s,
            detail: format!(
                "sensor to actuator: the plant stamps state k and publishes it; the controller wakes ({s}), \
                 takes the newest state and estimate, computes and publishes the command answering k; the plant, \
                 waiting ({s}) until its next deadline, receives it. One round trip through the state and command \
                 topics like case 1's state round trip, plus the controller's compute (stack-controller-compute) \
                 and the delivery to the other subscribers (vision, supervisor: they poll, so no extra \
                 notification); commands that came after the next deadline are not in it ({late} of them). CPU: plant + \
                 controller. {common}",
                s = strategy_text(strategy),
            ),
        },
        StackRow {
            name: "stack-wake-plant".into(),
            role: StackRole::WakeUp,
            payload_bytes: 0,
            hist: plant_wake,
            slices: None,
            cpu_s: cpu("plant"),
            wall_s,
            detail: format!(
                "plant's PeriodicCycle (CatchUp) wake-up latency, the stack's clock; {common}"
            ),
        },
        StackRow {
            name: "stack-wake-vision".into(),
            role: StackRole::WakeUp,
            payload_bytes: 0,
            hist: hist("vision_wakeup")?,
            slices: None,
            cpu_s: cpu("vision"),
            wall_s,
            detail: format!(
                "vision's PeriodicCycle (Skip) wake-up latency, half a period after the plant; {common}"
            ),
        },
        StackRow {
            name: "stack-wake-controller".into(),
            role: StackRole::Info,
            payload_bytes: STATE_BYTES,
            hist: hist("controller_wakeup")?,
            slices: None,
            cpu_s: cpu("controller"),
            wall_s,
            detail: format!(
                "controller: state stamped → controller running, a one-way hand-off (it has no timer; no \
                 target); {common}"
            ),
        },
        StackRow {
            name: "stack-controller-compute".into(),
            role: StackRole::Info,
            payload_bytes: 0,
            hist: hist("controller_compute")?,
            slices: None,
            cpu_s: cpu("controller"),
            wall_s,
            detail: format!(
                "controller: wake → command published (receive the newest state, drain the estimates, the \
                 control law, publish and notify the plant); part of stack-s2a; {common}"
            ),
        },
    ])
}
