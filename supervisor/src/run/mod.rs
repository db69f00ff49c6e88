//! `supervisor run`: the stack as four processes over iceoryx2.
//!
//! The supervisor
//!
//! 1. refuses what cannot run before starting anything (configuration,
//!    instance name, missing process binaries, another stack running with
//!    this instance: [`RunError::Refused`], exit code 2; every process
//!    takes its role's lock of the instance, `hand_bus::RoleLock`), cleans
//!    the iceoryx2 resources of dead processes, writes the
//!    effective configuration into the run directory, and opens its own
//!    ports (it subscribes to state, estimate, command and the three
//!    telemetry topics);
//! 2. starts `plant`, `vision-sim` and `controller` from the directory of
//!    its own executable, each in a process group of its own, and waits for
//!    their `READY` lines (each child says it only once all its peers'
//!    ports are connected) and for a publisher on each of its own
//!    subscriptions; then writes `start <t0>` to every child's stdin
//!    (protocol: [`hand_stack::child`]);
//! 3. records: a timeseries row per plant sample (built with
//!    [`timeseries_row`](crate::report::timeseries_row), as `supervisor
//!    simulate` does), the HDR histograms of the telemetry, the plant's
//!    safety counters; shows live progress on a terminal; watches the
//!    children (exit, or no telemetry for
//!    `supervisor.heartbeat_timeout_ms`);
//! 4. stops the children in order — controller, vision, plant — each with
//!    SIGTERM (and SIGCONT, so a stopped process can act on it), then
//!    SIGKILL after [`STOP_GRACE`]. In real time the plant is stopped last,
//!    after it has gone to its safe output (it is the process that holds
//!    the hand), and that transition is recorded;
//! 5. writes the report: the files of `simulate` (timeseries.csv,
//!    summary.json, fig3.svg, config.toml), `histograms/NAME.hgrm` and
//!    `histograms/latency.svg`, and in summary.json the sections `run`,
//!    `processes`, `latency`, `watchdog`.
//!
//! The submodules follow these steps: `children` (the processes: start,
//! their lines, their exits, the stop in order), `ports` and `recorder`
//! (what is recorded, and how samples become rows), `phases` (set-up,
//! start, recording, stop), `report` (the files, a function per section).
//!
//! # Lockstep
//!
//! The plant is the clock master. Rows are written in sample order from
//! state k, the estimate answering k and the command answering k; after
//! writing, the supervisor publishes the number of rows written on its
//! telemetry topic, and the plant never runs more than
//! [`LOCKSTEP_WINDOW`](hand_stack::child::LOCKSTEP_WINDOW) samples ahead
//! of it, so no sample is ever overwritten in a buffer. With
//! `--record-frames` the window shrinks to what the frame subscription
//! holds ([`crate::record::lockstep_window`]) and a row is acknowledged
//! only once every frame published before it is taken: lockstep records
//! every frame, at any camera rate. The run ends when
//! every row is written (or the plant reports a lost grasp); the children
//! exit by themselves on the plant's `STOPPING` state.
//!
//! # Real time
//!
//! The row of sample k uses state k, the command answering k and the
//! estimate that command used (looked up by its `estimate_seq`), times on
//! the run's axis (`t0` = 0). A sample whose command never came (the
//! controller skipped it) has no row; `run.rows_missing` counts them.
//! Telemetry of the cycles after the run's end is not recorded.

use std::path::PathBuf;

use hand_bus::{cleanup_stale_resources, monotonic_ns, Bus, BusError, ProcessKind, RoleLock};
use hand_stack::closed_loop::StartPoint;
use hand_stack::config::{Mode, StackConfig};
use hand_stack::signals;

use crate::report::{RunDir, TimeseriesWriter};

mod children;
mod csv_thread;
mod live;
mod phases;
mod ports;
mod progress;
mod recorder;
mod recording;
mod report;
mod rows;

pub use crate::process::BIN_DIR_ENV;
pub use children::{ChildFailure, CHILD_BINARIES, STOP_GRACE};
pub use live::{Linger, Viewer, PUBLISH_PERIOD};
pub use phases::{END_GRACE_NS, SAFE_OUTPUT_MARGIN, SETUP_TIMEOUT, START_LEAD_NS};
pub use recording::RecordingSwitch;
pub use report::RunOutcome;

use children::{find_child_binaries, Children};
use ports::Ports;
use recorder::Recorder;

/// Why `supervisor run` could not run or could not report.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    /// Refused before anything started (exit code 2).
    #[error("{0}")]
    Refused(String),
    /// The supervisor's own iceoryx2 set-up failed; nothing was started.
    #[error("{0}")]
    Bus(#[from] BusError),
    /// No initial grasp for this configuration; nothing was started.
    #[error("{0}")]
    Grasp(#[from] hand_model::GraspError),
    /// Writing the report failed.
    #[error("{0}")]
    Io(#[from] std::io::Error),
}

/// What `supervisor run` is asked to do.
#[derive(Debug, Clone)]
pub struct RunOptions {
    /// The validated configuration (with `--instance` and `--duration`
    /// applied).
    pub config: StackConfig,
    /// The run directory.
    pub out: PathBuf,
    /// Real time or lockstep.
    pub mode: Mode,
    /// What the run does for its live viewers once the report is written.
    pub linger: Linger,
    /// Whether the run writes `run.mcap` (by default real-time runs do,
    /// lockstep ones do not: see [`RunOptions::default_record`]).
    pub record: bool,
    /// A switch that pauses and resumes the recording during the run (the
    /// bench's slices); `None`: it records throughout.
    pub recording_switch: Option<std::sync::Arc<RecordingSwitch>>,
    /// Whether `run.mcap` also holds the camera's frames (`--record-frames`;
    /// with `record` only, and estimator `image`).
    pub record_frames: bool,
}

impl RunOptions {
    /// Whether a run in `mode` records `run.mcap` unless told otherwise:
    /// real time does; lockstep (and the sweep's points) only when asked,
    /// so that their speed is the loop's.
    pub fn default_record(mode: Mode) -> bool {
        mode == Mode::Realtime
    }
}

/// Runs the stack; see the module documentation. Refusals come back as
/// [`RunError::Refused`] before anything has started; once the children
/// run, every outcome (a child's death included) writes the report and
/// comes back as a [`RunOutcome`].
pub fn run(opts: &RunOptions) -> Result<RunOutcome, RunError> {
    let cfg = &opts.config;
    let mode = opts.mode;
    cfg.check_mode(mode)
        .map_err(|e| RunError::Refused(e.to_string()))?;
    let binaries = find_child_binaries().map_err(RunError::Refused)?;
    // One stack per instance, before anything is touched (the run
    // directory of the running one included): held to the end of the run.
    let _lock = RoleLock::acquire(cfg.instance(), ProcessKind::Supervisor.as_str())
        .map_err(|e| RunError::Refused(e.to_string()))?;
    signals::install_stop_handlers();
    let instance = cfg.instance();
    // The start point (an equilibrium to solve, a few ms) is found on a
    // second thread while the bus is opened: both come before anything
    // starts, and its refusal first, as when they ran one after the other.
    let (start, opened) = std::thread::scope(|scope| {
        let start = scope.spawn(|| StartPoint::new(cfg));
        let opened = clean_up_after_dead_processes().and_then(|()| {
            let bus = Bus::open(instance, "supervisor")?;
            let ports = Ports::open(&bus, cfg, opts.record, opts.record_frames)?;
            Ok((bus, ports))
        });
        let start = start
            .join()
            .unwrap_or_else(|panic| std::panic::resume_unwind(panic));
        (start, opened)
    });
    let start = start?;
    let (bus, ports) = opened?;

    // Refused before anything starts: the directory cannot hold a report.
    let dir = RunDir::create(&opts.out).map_err(|e| RunError::Refused(e.to_string()))?;
    dir.write_config(cfg)?;
    // The machine's readiness for real time, once, where it matters.
    let doctor = (mode == Mode::Realtime).then(crate::doctor::diagnose_this_machine);
    if let Some(w) = (mode == Mode::Lockstep)
        .then(hand_stack::child::lockstep_wait_warning)
        .flatten()
    {
        eprintln!("supervisor: warning: {w}");
    }
    if let Some(d) = &doctor {
        eprintln!("supervisor: doctor: {}", d.one_line());
    }
    // The children start once the supervisor's ports are open (a service
    // of another layout is refused before anything starts), and create
    // their own while the supervisor opens its files; an error from here on
    // stops them (each is dropped with a signal and reaped).
    let setup_began = monotonic_ns();
    let (mut children, failed_start) = Children::start(
        &binaries,
        &dir.config_toml(),
        instance,
        (mode, plant_lockstep_window(cfg, opts.record_frames)),
    );
    children.announce(instance, mode);
    let writer = TimeseriesWriter::create(&dir.timeseries_csv(), cfg.control_period_ns())?;
    // In lockstep its thread runs on idle CPU time only (csv_thread).
    let csv = csv_thread::TimeseriesOutput::start(writer, mode == Mode::Lockstep)?;
    let mut rec = Recorder::new(cfg, mode, csv);
    if opts.record {
        let canopen = cfg.plant.backend == hand_stack::config::PlantBackend::Canopen;
        let path = dir.dir.join(crate::record::format::FILE_NAME);
        let writer = crate::record::RecordingWriter::create(
            &path,
            canopen,
            opts.record_frames,
            monotonic_ns(),
        )?;
        rec.recording = Some(recording::Recording::new(
            writer,
            opts.recording_switch.clone(),
        ));
    }
    let histograms_dir = dir.dir.join("histograms");
    let live = live::Live::open(&bus, cfg, histograms_dir.clone())?;
    let end = phases::run_phases(
        cfg,
        &ports,
        (&live, &opts.linger),
        &mut rec,
        &mut children,
        failed_start,
        setup_began,
    );
    // A full disk stopped the run: the report says how far it got, and
    // the run fails with the one message that says what to do.
    let write_failure = rec.write_failure.clone();
    live::finish_intervals(&mut rec.hist, &histograms_dir, mode);
    let last = live.snapshot(&rec, &children, hand_bus::StackAggregates::PHASE_FINISHED);
    let outcome = report::write_report(cfg, &start, &dir, rec, &children, end, doctor.as_ref());
    // The viewers read the report's own figures before the run exits.
    live.linger(last, &opts.linger);
    match (write_failure, outcome) {
        (None, outcome) => Ok(outcome?),
        (Some(why), Ok(_)) => Err(RunError::Io(std::io::Error::other(why))),
        (Some(why), Err(e)) => Err(RunError::Io(std::io::Error::other(format!(
            "{why}; the rest of the report could not be written either: {e}"
        )))),
    }
}

/// The plant's lockstep window: [`LOCKSTEP_WINDOW`] unless the camera's
/// frames are recorded, then what their subscription holds.
///
/// [`LOCKSTEP_WINDOW`]: hand_stack::child::LOCKSTEP_WINDOW
fn plant_lockstep_window(cfg: &StackConfig, record_frames: bool) -> u64 {
    if !record_frames {
        return hand_stack::child::LOCKSTEP_WINDOW;
    }
    crate::record::lockstep_window(
        cfg.camera().frame_period_ns,
        cfg.control_period_ns(),
        hand_bus::Qos::FRAME.recorder_buffer as u64,
    )
}

/// Removes the iceoryx2 resources that dead processes left, saying so.
fn clean_up_after_dead_processes() -> Result<(), BusError> {
    let cleanup = cleanup_stale_resources()?;
    if cleanup.removed_dead_nodes > 0 {
        eprintln!(
            "supervisor: removed the iceoryx2 resources of {} dead process(es)",
            cleanup.removed_dead_nodes
        );
    }
    for w in &cleanup.warnings {
        eprintln!("supervisor: warning: {w}");
    }
    Ok(())
}
