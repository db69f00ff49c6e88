//! `supervisor run`: the stack as four processes over iceoryx2.
//!
//! The supervisor
//!
//! 1. refuses what cannot run before starting anything (configuration,
//!    instance name, missing process binaries: [`RunError::Refused`], exit
//!    code 2), cleans the iceoryx2 resources of dead processes, writes the
//!    effective configuration into the run directory, and opens its own
//!    ports (it subscribes to state, estimate, command and the three
//!    telemetry topics);
//! 2. starts `plant`, `vision-sim` and `controller` from the directory of
//!    its own executable, each in a process group of its own, and waits for
//!    their `READY` lines (each child says it only once all its peers'
//!    ports are connected) and for a publisher on each of its own
//!    subscriptions; then writes `start <t0>` to every child's stdin
//!    (protocol: [`crate::procs`]);
//! 3. records: a timeseries row per plant sample (built with
//!    [`timeseries_row`], as `supervisor simulate` does), the HDR
//!    histograms of the telemetry, the plant's safety counters; shows live
//!    progress on a terminal; watches the children (exit, or no telemetry
//!    for `supervisor.heartbeat_timeout_ms`);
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
//! # Lockstep
//!
//! The plant is the clock master. Rows are written in sample order from
//! state k, the estimate answering k and the command answering k; after
//! writing, the supervisor publishes the number of rows written on its
//! telemetry topic, and the plant never runs more than
//! [`LOCKSTEP_WINDOW`](crate::procs::LOCKSTEP_WINDOW) samples ahead of it, so no sample is ever
//! overwritten in a buffer. The run ends when every row is written (or the
//! plant reports a lost grasp); the children exit by themselves on the
//! plant's `STOPPING` state.
//!
//! # Real time
//!
//! The row of sample k uses state k, the command answering k and the
//! estimate that command used (looked up by its `estimate_seq`), times on
//! the run's axis (`t0` = 0). A sample whose command never came (the
//! controller skipped it) has no row; `run.rows_missing` counts them.
//! Telemetry of the cycles after the run's end is not recorded.

use std::collections::VecDeque;
use std::io::{BufRead, BufReader, IsTerminal, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdin, Command as OsCommand, ExitStatus, Stdio};
use std::sync::mpsc::{self, Receiver, Sender};
use std::time::{Duration, Instant};

use hand_bus::{
    cleanup_stale_resources, monotonic_ns, Bus, BusError, CycleTelemetry, PlantState, ProcessKind,
    Subscriber, TelemetryPublisher, TorqueCommand, VisionEstimate, NOT_MEASURED,
};
use hdrhistogram::Histogram;
use serde::Serialize;
use serde_json::json;

use crate::histogram::{write_hgrm, HistStats, LatencyRecorder};
use crate::plot::{plot_fig3, plot_percentiles};
use crate::report::{RunDir, Summary, SummaryBuilder, TimeseriesRow, TimeseriesWriter};
use crate::simulate::timeseries_row;
use hand_stack::child::{DoneReport, ReadyReport, DONE_PREFIX, READY_PREFIX, START_PREFIX};
use hand_stack::closed_loop::StartPoint;
use hand_stack::config::{Mode, StackConfig};
use hand_stack::convert::{command_of, estimate_of, observation_of};
use hand_stack::signals;

/// The process binaries, in the order they are started: plant, vision,
/// controller. (`ProcessKind` names are the service names' `<process>`.)
pub const CHILD_BINARIES: [&str; 3] = ["plant", "vision-sim", "controller"];

/// Environment variable naming the directory of the process binaries,
/// instead of the directory of the supervisor's own executable.
pub const BIN_DIR_ENV: &str = "HAND_STACK_BIN_DIR";

/// Time a child has to exit after SIGTERM before it gets SIGKILL.
pub const STOP_GRACE: Duration = Duration::from_secs(2);

/// Time the children have, from their start, to say `READY`.
pub const SETUP_TIMEOUT: Duration = Duration::from_secs(60);

/// How far ahead of "now" the real-time start `t0` is set, so that every
/// child has read its `start` line before the first deadline.
pub const START_LEAD_NS: u64 = 30_000_000;

/// Real time: how long after the run's last sample the supervisor waits
/// for the stragglers (last commands and telemetry) before stopping.
pub const END_GRACE_NS: u64 = 200_000_000;

/// Real time: how long the plant may take, after the controller stopped,
/// to go to its safe output before it is stopped anyway: its watchdog plus
/// this margin.
pub const SAFE_OUTPUT_MARGIN: Duration = Duration::from_millis(300);

const PROCESSES: [ProcessKind; 3] = [
    ProcessKind::Plant,
    ProcessKind::Vision,
    ProcessKind::Controller,
];
const PLANT: usize = 0;
const VISION: usize = 1;
const CONTROLLER: usize = 2;
/// The order in which the children are stopped.
const STOP_ORDER: [usize; 3] = [CONTROLLER, VISION, PLANT];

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

/// What went wrong with a child.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ChildFailure {
    /// `plant`, `vision` or `controller`.
    pub process: String,
    /// `exited`, `killed by signal`, `stopped publishing`, `did not start`.
    pub what: String,
    /// Exit code, if it exited.
    pub exit_code: Option<i32>,
    /// Signal that ended it, if one did (e.g. `SIGKILL`).
    pub signal: Option<String>,
    /// When, s: since the run's start, or, for a failure during the
    /// set-up (`what` says so), since the children were started.
    pub at_s: f64,
    /// The last lines the child wrote on stderr.
    pub stderr_tail: Vec<String>,
}

/// What a finished run produced.
#[derive(Debug, Clone)]
pub struct RunOutcome {
    /// The run's numbers, as written to `summary.json`.
    pub summary: Summary,
    /// The run's directory.
    pub dir: PathBuf,
    /// The first child failure, if any.
    pub failure: Option<ChildFailure>,
    /// The plant's physics stopped (lost grasp), with its message.
    pub stopped: Option<String>,
    /// The run was interrupted by this signal.
    pub interrupted: Option<i32>,
    /// Every histogram of `histograms/NAME.hgrm` by name, in ns, empty ones
    /// included (lockstep has no wake-ups): for callers that want them in
    /// memory, such as `supervisor bench`.
    pub histograms: Vec<(String, Histogram<u64>)>,
    /// Each child's CPU time (user + system) from the run's start to the
    /// end of its loop, s, by process name; `None` where it did not say.
    pub process_cpu_s: Vec<(String, Option<f64>)>,
}

impl RunOutcome {
    /// The histogram `name` (e.g. `sensor_to_actuator`, `plant_wakeup`).
    pub fn histogram(&self, name: &str) -> Option<&Histogram<u64>> {
        self.histograms
            .iter()
            .find(|(n, _)| n == name)
            .map(|(_, h)| h)
    }

    /// The CPU time of child `process` (`plant`, `vision`, `controller`).
    pub fn cpu_s(&self, process: &str) -> Option<f64> {
        self.process_cpu_s
            .iter()
            .find(|(n, _)| n == process)
            .and_then(|(_, c)| *c)
    }

    /// The supervisor's exit code: 0 for a complete run, 128 + signal for
    /// an interrupted one, 1 for a failed one.
    pub fn exit_code(&self) -> u8 {
        if self.failure.is_some() || self.stopped.is_some() {
            1
        } else if let Some(sig) = self.interrupted {
            (128 + sig).clamp(0, 255) as u8
        } else {
            0
        }
    }
}

/// The directory of the process binaries, and each binary's path; an error
/// naming the build command if one is missing.
pub fn find_child_binaries() -> Result<[PathBuf; 3], RunError> {
    let dir = match std::env::var_os(BIN_DIR_ENV) {
        Some(d) => PathBuf::from(d),
        None => std::env::current_exe()
            .map_err(|e| {
                RunError::Refused(format!(
                    "cannot find the supervisor's own executable ({e}), beside which the process binaries are; \
                     set {BIN_DIR_ENV} to the directory that holds plant, vision-sim and controller"
                ))
            })?
            .parent()
            .map(Path::to_path_buf)
            .unwrap_or_default(),
    };
    let paths = CHILD_BINARIES.map(|b| dir.join(b));
    if let Some(missing) = paths.iter().find(|p| !p.is_file()) {
        return Err(RunError::Refused(format!(
            "the process binary {} is missing; build the stack's binaries with `cargo build --release` \
             (the supervisor starts plant, vision-sim and controller from the directory of its own \
             executable, {}, or from ${BIN_DIR_ENV})",
            missing.display(),
            dir.display()
        )));
    }
    Ok(paths)
}

// ---------------------------------------------------------------------------
// Children

enum Event {
    Stdout(usize, String),
    Stderr(usize, String),
}

struct ChildProc {
    kind: ProcessKind,
    child: Child,
    stdin: Option<ChildStdin>,
    ready: Option<ReadyReport>,
    done: Option<DoneReport>,
    status: Option<ExitStatus>,
    exited_at_ns: u64,
    stderr_tail: VecDeque<String>,
    last_heartbeat_ns: u64,
}

impl ChildProc {
    fn name(&self) -> &'static str {
        self.kind.as_str()
    }

    fn pid(&self) -> u32 {
        self.child.id()
    }

    fn alive(&mut self) -> bool {
        if self.status.is_some() {
            return false;
        }
        match self.child.try_wait() {
            Ok(Some(status)) => {
                self.status = Some(status);
                self.exited_at_ns = monotonic_ns();
                false
            }
            Ok(None) => true,
            Err(_) => false,
        }
    }

    fn signal(&self, sig: i32) {
        if self.status.is_none() {
            // SAFETY: kill with a pid we spawned and have not reaped (the
            // status is unknown, so the pid cannot have been reused).
            unsafe {
                libc::kill(self.pid() as libc::pid_t, sig);
            }
        }
    }
}

fn spawn_child(
    index: usize,
    binary: &Path,
    config: &Path,
    instance: &str,
    mode: Mode,
    events: &Sender<Event>,
) -> std::io::Result<ChildProc> {
    use std::os::unix::process::CommandExt;
    let mut child = OsCommand::new(binary)
        .arg("--config")
        .arg(config)
        .args(["--instance", instance, "--mode", mode.as_str()])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        // Its own process group: a Ctrl-C at the terminal reaches the
        // supervisor only, which stops the children in order.
        .process_group(0)
        .spawn()
        .map_err(|e| {
            std::io::Error::new(e.kind(), format!("cannot start {}: {e}", binary.display()))
        })?;
    let stdout = child.stdout.take().expect("piped");
    let stderr = child.stderr.take().expect("piped");
    let tx = events.clone();
    std::thread::spawn(move || {
        for line in BufReader::new(stdout).lines().map_while(Result::ok) {
            if tx.send(Event::Stdout(index, line)).is_err() {
                break;
            }
        }
    });
    let tx = events.clone();
    std::thread::spawn(move || {
        for line in BufReader::new(stderr).lines().map_while(Result::ok) {
            if tx.send(Event::Stderr(index, line)).is_err() {
                break;
            }
        }
    });
    Ok(ChildProc {
        kind: PROCESSES[index],
        stdin: child.stdin.take(),
        child,
        ready: None,
        done: None,
        status: None,
        exited_at_ns: 0,
        stderr_tail: VecDeque::new(),
        last_heartbeat_ns: 0,
    })
}

fn describe_exit(status: &ExitStatus) -> (String, Option<i32>, Option<String>) {
    use std::os::unix::process::ExitStatusExt;
    match (status.code(), status.signal()) {
        (Some(code), _) => ("exited".into(), Some(code), None),
        (None, Some(sig)) => (
            "killed by signal".into(),
            None,
            Some(signals::signal_name(sig)),
        ),
        _ => ("exited".into(), None, None),
    }
}

fn exit_text(status: Option<&ExitStatus>) -> String {
    match status {
        None => "running".into(),
        Some(s) => match describe_exit(s) {
            (_, Some(code), _) => format!("exit code {code}"),
            (_, _, Some(sig)) => format!("killed by {sig}"),
            _ => "exited".into(),
        },
    }
}

// ---------------------------------------------------------------------------
// Recording

/// A ring of the last samples by a key (their seq), for matching a command
/// with its state and estimate.
struct Ring<T: Copy> {
    slots: Vec<Option<(u64, T)>>,
    newest: Option<u64>,
}

impl<T: Copy> Ring<T> {
    fn new(size: usize) -> Self {
        Self {
            slots: vec![None; size],
            newest: None,
        }
    }

    fn insert(&mut self, key: u64, value: T) {
        let n = self.slots.len() as u64;
        self.slots[(key % n) as usize] = Some((key, value));
        self.newest = Some(self.newest.map_or(key, |k| k.max(key)));
    }

    fn get(&self, key: u64) -> Option<&T> {
        let n = self.slots.len() as u64;
        match &self.slots[(key % n) as usize] {
            Some((k, v)) if *k == key => Some(v),
            _ => None,
        }
    }

    /// Whether a sample with `key` has been or will never be seen (a newer
    /// one already arrived), as opposed to "not yet".
    fn passed(&self, key: u64) -> bool {
        self.newest.is_some_and(|n| n >= key)
    }
}

#[derive(Default)]
struct ProcessStats {
    last_cycle: Option<u64>,
    sequence_gaps: u64,
    deadline_misses: u64,
    records: u64,
}

struct Histograms {
    wakeup: [LatencyRecorder; 3],
    compute: [LatencyRecorder; 3],
    sensor_to_actuator: LatencyRecorder,
    estimate_age: LatencyRecorder,
    /// Plant cycles whose command did not arrive before the next deadline.
    commands_late: u64,
}

impl Histograms {
    fn new() -> Self {
        Self {
            wakeup: Default::default(),
            compute: Default::default(),
            sensor_to_actuator: LatencyRecorder::new(),
            estimate_age: LatencyRecorder::new(),
            commands_late: 0,
        }
    }

    fn named(&self) -> Vec<(&'static str, &Histogram<u64>)> {
        vec![
            ("plant_wakeup", self.wakeup[PLANT].histogram()),
            ("vision_wakeup", self.wakeup[VISION].histogram()),
            ("controller_wakeup", self.wakeup[CONTROLLER].histogram()),
            ("plant_compute", self.compute[PLANT].histogram()),
            ("vision_compute", self.compute[VISION].histogram()),
            ("controller_compute", self.compute[CONTROLLER].histogram()),
            ("sensor_to_actuator", self.sensor_to_actuator.histogram()),
            ("estimate_age", self.estimate_age.histogram()),
        ]
    }
}

/// What the plant's states said about its safety.
#[derive(Default, Serialize)]
struct WatchdogRecord {
    /// Watchdog trips counted by the plant up to the run's last sample.
    trips_during_run: u64,
    /// Watchdog trips counted by the plant up to its last state.
    trips_total: u64,
    /// Commands refused, as the plant's states count them.
    refused_commands: u64,
    /// The state whose step used the last fresh command (the first state
    /// with the final `applied_command_seq`).
    last_command_applied_at_state: Option<u64>,
    /// The first state after it flagged `WATCHDOG_SAFE_OUTPUT`.
    safe_output_at_state: Option<u64>,
    /// The difference: cycles from the last command to the safe output.
    cycles_to_safe_output: Option<u64>,
    /// What the watchdog promises: watchdog_ms / control period + 1 cycles.
    cycles_to_safe_output_limit: u64,
    /// States flagged `WATCHDOG_SAFE_OUTPUT` during the run.
    safe_output_states_during_run: u64,
    /// States flagged `COMMAND_REFUSED`.
    refused_flag_states: u64,
}

struct Recorder {
    mode: Mode,
    period_ns: u64,
    samples: u64,
    /// Real time: `t0`; lockstep: 0 (times are simulated).
    epoch_ns: u64,
    default_delay_ms: f64,
    states: Ring<PlantState>,
    estimates: Ring<VisionEstimate>,
    pending: VecDeque<TorqueCommand>,
    next_row: u64,
    writer: TimeseriesWriter<std::fs::File>,
    summary: SummaryBuilder,
    rows: Vec<TimeseriesRow>,
    hist: Histograms,
    procs: [ProcessStats; 3],
    watchdog: WatchdogRecord,
    last_applied: u64,
    grasp_lost_seq: Option<u64>,
    /// Backend canopen: the first state saying every drive is in quick stop.
    drives_stopped_seq: Option<u64>,
    last_state_seq: Option<u64>,
    state_gaps: u64,
}

impl Recorder {
    fn take_state(&mut self, s: PlantState) {
        if let Some(last) = self.last_state_seq {
            self.state_gaps += s.seq.saturating_sub(last + 1);
        }
        self.last_state_seq = Some(s.seq);
        let w = &mut self.watchdog;
        w.trips_total = w.trips_total.max(s.watchdog_trips);
        w.refused_commands = w.refused_commands.max(s.refused_commands);
        if s.has_flag(PlantState::COMMAND_REFUSED) {
            w.refused_flag_states += 1;
        }
        if s.seq < self.samples {
            w.trips_during_run = w.trips_during_run.max(s.watchdog_trips);
            if s.has_flag(PlantState::WATCHDOG_SAFE_OUTPUT) {
                w.safe_output_states_during_run += 1;
            }
        }
        if s.applied_command_seq != NOT_MEASURED && s.applied_command_seq != self.last_applied {
            self.last_applied = s.applied_command_seq;
            w.last_command_applied_at_state = Some(s.seq);
            w.safe_output_at_state = None;
        }
        if s.has_flag(PlantState::WATCHDOG_SAFE_OUTPUT) && w.safe_output_at_state.is_none() {
            w.safe_output_at_state = Some(s.seq);
        }
        if s.has_flag(PlantState::GRASP_LOST) {
            self.grasp_lost_seq.get_or_insert(s.seq);
        }
        if s.flags & hand_io::flags::QUICK_STOP != 0 {
            self.drives_stopped_seq.get_or_insert(s.seq);
        }
        if !s.has_flag(PlantState::STOPPING) {
            self.states.insert(s.seq, s);
        }
    }

    fn take_estimate(&mut self, e: VisionEstimate) {
        // Lockstep: one estimate per state, found by the state it answers
        // (it may be invalid and still carry the delay in force). Real
        // time: the command names the estimate it used by its seq.
        let key = match self.mode {
            Mode::Lockstep => e.answers_state_seq,
            Mode::Realtime => e.seq,
        };
        self.estimates.insert(key, e);
    }

    /// Writes the rows whose three samples are all in; returns how many.
    fn write_rows(&mut self) -> std::io::Result<u64> {
        let mut written = 0;
        while let Some(c) = self.pending.front().copied() {
            let k = c.answers_state_seq;
            if k < self.next_row || k >= self.samples {
                self.pending.pop_front(); // a duplicate, a foreign one, or after the run
                continue;
            }
            let Some(state) = self.states.get(k).copied() else {
                if self.states.passed(k) {
                    self.pending.pop_front(); // its state was lost
                    continue;
                }
                break; // not yet
            };
            let est_key = match self.mode {
                Mode::Lockstep => Some(k),
                Mode::Realtime => (c.estimate_seq != NOT_MEASURED).then_some(c.estimate_seq),
            };
            let estimate = match est_key {
                None => None,
                Some(key) => match self.estimates.get(key).copied() {
                    Some(e) => Some(e),
                    None if self.estimates.passed(key) => None,
                    None => break, // not yet
                },
            };
            self.pending.pop_front();
            let obs = observation_of(&state);
            let est = estimate.and_then(|e| estimate_of(&e, self.epoch_ns));
            let delay_ms = estimate.map_or(self.default_delay_ms, |e| e.delay_ms);
            let mut row = timeseries_row(
                state.sim_time_ns,
                &obs,
                est.as_ref(),
                &command_of(&c),
                delay_ms,
            );
            // In real time the controller uses the estimate later than the
            // sample time: its own measure of the age at use is the one the
            // column means. (In lockstep the two are the same number.)
            if self.mode == Mode::Realtime && c.estimate_age_ns != NOT_MEASURED {
                row.estimate_age_ms = c.estimate_age_ns as f64 * 1e-6;
            }
            self.writer.write_row(k, &row)?;
            self.summary.push(&row);
            self.rows.push(row);
            self.next_row = k + 1;
            written += 1;
        }
        Ok(written)
    }

    fn take_telemetry(&mut self, index: usize, r: &CycleTelemetry) {
        let in_run = match (self.mode, index) {
            (Mode::Realtime, VISION) => {
                r.deadline_ns < self.epoch_ns + self.samples * self.period_ns
            }
            _ => r.cycle < self.samples,
        };
        if !in_run {
            return;
        }
        let p = &mut self.procs[index];
        if let Some(last) = p.last_cycle {
            p.sequence_gaps += r.cycle.saturating_sub(last + 1);
        }
        p.last_cycle = Some(r.cycle);
        p.deadline_misses = p.deadline_misses.max(r.overruns);
        p.records += 1;
        if self.mode == Mode::Realtime {
            self.hist.wakeup[index].record_signed(r.wake_ns as i64 - r.deadline_ns as i64);
        }
        self.hist.compute[index].record(r.compute_ns);
        if index == PLANT {
            if r.latency_ns == NOT_MEASURED {
                self.hist.commands_late += 1;
            } else {
                self.hist.sensor_to_actuator.record(r.latency_ns);
            }
        }
        if index == CONTROLLER && r.estimate_age_ns != NOT_MEASURED {
            self.hist.estimate_age.record(r.estimate_age_ns);
        }
    }
}

struct Ports {
    states: Subscriber<PlantState>,
    estimates: Subscriber<VisionEstimate>,
    commands: Subscriber<TorqueCommand>,
    telemetry: [Subscriber<CycleTelemetry>; 3],
    acks: TelemetryPublisher,
}

impl Ports {
    fn open(bus: &Bus, cfg: &StackConfig) -> Result<Self, BusError> {
        let n = bus.names();
        Ok(Self {
            // The drives' backend publishes the object's pose, which the
            // report needs, only on its ground-truth topic (crate::hardware).
            states: bus.subscriber(&match cfg.plant.backend {
                hand_stack::config::PlantBackend::Sim => n.plant_state(),
                hand_stack::config::PlantBackend::Canopen => n.plant_ground_truth(),
            })?,
            estimates: bus.subscriber(&n.vision_estimate())?,
            commands: bus.subscriber(&n.controller_command())?,
            telemetry: [
                bus.subscriber(&n.telemetry(ProcessKind::Plant))?,
                bus.subscriber(&n.telemetry(ProcessKind::Vision))?,
                bus.subscriber(&n.telemetry(ProcessKind::Controller))?,
            ],
            acks: TelemetryPublisher::open(bus, ProcessKind::Supervisor)?,
        })
    }

    fn all_connected(&self) -> bool {
        self.states.publisher_count() >= 1
            && self.estimates.publisher_count() >= 1
            && self.commands.publisher_count() >= 1
            && self.telemetry.iter().all(|t| t.publisher_count() >= 1)
    }

    /// Drains every subscription into the recorder; returns the number of
    /// samples taken and refreshes the children's heartbeats.
    fn drain(&self, rec: &mut Recorder, children: &mut [ChildProc]) -> Result<usize, BusError> {
        let mut n = 0;
        let now = monotonic_ns();
        for (i, t) in self.telemetry.iter().enumerate() {
            let got = t.drain(|r| rec.take_telemetry(i, &r))?;
            if got > 0 {
                children[i].last_heartbeat_ns = now;
            }
            n += got;
        }
        n += self.states.drain(|s| rec.take_state(s))?;
        n += self.estimates.drain(|e| rec.take_estimate(e))?;
        n += self.commands.drain(|c| rec.pending.push_back(c))?;
        Ok(n)
    }
}

// ---------------------------------------------------------------------------
// The run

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
}

struct Progress {
    enabled: bool,
    last: Instant,
}

impl Progress {
    fn new() -> Self {
        Self {
            enabled: std::io::stderr().is_terminal(),
            last: Instant::now(),
        }
    }

    fn show(
        &mut self,
        elapsed_s: f64,
        total_s: f64,
        row: Option<&TimeseriesRow>,
        misses: [u64; 3],
    ) {
        if !self.enabled || self.last.elapsed() < Duration::from_millis(200) {
            return;
        }
        self.last = Instant::now();
        let (o, d) = row.map_or((f64::NAN, f64::NAN), |r| {
            (r.theta_o.to_degrees(), r.theta_o_desired.to_degrees())
        });
        eprint!(
            "\r\x1b[K{elapsed_s:6.2}/{total_s:.2} s  θo {o:+7.3}° (θo^d {d:+6.2}°)  deadline misses: plant {} vision {} controller {}",
            misses[PLANT], misses[VISION], misses[CONTROLLER]
        );
        let _ = std::io::stderr().flush();
    }

    fn clear(&mut self) {
        if self.enabled {
            eprint!("\r\x1b[K");
        }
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
    let binaries = find_child_binaries()?;
    signals::install_stop_handlers();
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
    let start = StartPoint::new(cfg)?;
    let instance = cfg.instance().to_string();
    let bus = Bus::open(&instance, "supervisor")?;
    let ports = Ports::open(&bus, cfg)?;

    let dir = RunDir::create(&opts.out)?;
    dir.write_config(cfg)?;
    let period_ns = cfg.control_period_ns();
    let samples = cfg.total_samples();
    let writer = TimeseriesWriter::create(&dir.timeseries_csv(), period_ns)?;
    let mut rec = Recorder {
        mode,
        period_ns,
        samples,
        epoch_ns: 0,
        default_delay_ms: cfg.camera().latency_ns as f64 * 1e-6,
        states: Ring::new(1024),
        estimates: Ring::new(1024),
        pending: VecDeque::new(),
        next_row: 0,
        writer,
        summary: SummaryBuilder::new(
            cfg.controller_kind().as_str(),
            &cfg.trajectory(),
            cfg.duration_s(),
        ),
        rows: Vec::with_capacity(samples.min(600_000) as usize),
        hist: Histograms::new(),
        procs: Default::default(),
        watchdog: WatchdogRecord {
            cycles_to_safe_output_limit: cfg.watchdog_ns() / period_ns + 1,
            ..Default::default()
        },
        last_applied: NOT_MEASURED,
        grasp_lost_seq: None,
        drives_stopped_seq: None,
        last_state_seq: None,
        state_gaps: 0,
    };

    let (tx, events) = mpsc::channel();
    let mut children = Vec::new();
    let mut failure = None;
    let setup_began = monotonic_ns();
    for (i, binary) in binaries.iter().enumerate() {
        match spawn_child(i, binary, &dir.config_toml(), &instance, mode, &tx) {
            Ok(c) => children.push(c),
            Err(e) => {
                failure = Some(ChildFailure {
                    process: PROCESSES[i].as_str().into(),
                    what: "did not start".into(),
                    exit_code: None,
                    signal: None,
                    at_s: 0.0,
                    stderr_tail: vec![e.to_string()],
                });
                break;
            }
        }
    }
    drop(tx);
    for c in &children {
        eprintln!("supervisor: started {} (pid {})", c.name(), c.pid());
    }
    println!(
        "supervisor: instance {instance}, mode {}, pids plant {} vision {} controller {}",
        mode.as_str(),
        children.first().map_or(0, |c| c.pid()),
        children.get(1).map_or(0, |c| c.pid()),
        children.get(2).map_or(0, |c| c.pid()),
    );
    let _ = std::io::stdout().flush();

    let mut interrupted = None;
    let mut t0 = 0;
    let mut wall = Instant::now();
    if failure.is_none() {
        // Set-up: every child READY, every port of ours connected.
        let deadline = Instant::now() + SETUP_TIMEOUT;
        loop {
            handle_events(&events, &mut children);
            if let Some(f) = check_exits(&mut children, setup_began) {
                failure = Some(f);
                break;
            }
            if signals::stop_requested() {
                interrupted = Some(signals::last_signal());
                break;
            }
            if children.iter().all(|c| c.ready.is_some()) && ports.all_connected() {
                break;
            }
            if Instant::now() >= deadline {
                let slow: Vec<&str> = children
                    .iter()
                    .filter(|c| c.ready.is_none())
                    .map(|c| c.name())
                    .collect();
                failure = Some(ChildFailure {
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
                });
                break;
            }
            std::thread::sleep(Duration::from_millis(2));
        }
    }

    if failure.is_none() && interrupted.is_none() {
        t0 = match mode {
            Mode::Realtime => monotonic_ns() + START_LEAD_NS,
            Mode::Lockstep => monotonic_ns(),
        };
        rec.epoch_ns = match mode {
            Mode::Realtime => t0,
            Mode::Lockstep => 0,
        };
        for c in &mut children {
            c.last_heartbeat_ns = t0;
            if let Some(stdin) = c.stdin.as_mut() {
                // A child that died meanwhile is found by check_exits below.
                let _ = writeln!(stdin, "{START_PREFIX}{t0}");
                let _ = stdin.flush();
            }
        }
        println!("supervisor: run started");
        let _ = std::io::stdout().flush();
        wall = Instant::now();
        let outcome = record(cfg, &ports, &mut rec, &mut children, &events, t0);
        failure = outcome.failure;
        interrupted = outcome.interrupted;
    }
    let wall_s = wall.elapsed().as_secs_f64();

    // Stop in order, still recording (the plant's last states).
    stop_children(cfg, mode, &ports, &mut rec, &mut children, &events);
    let _ = ports.drain(&mut rec, &mut children);
    // A row that cannot be written (a full disk) must not cost the rest of
    // the report: try to write it anyway, then say what failed.
    let rows_written = rec.write_rows();
    if let Err(e) = &rows_written {
        eprintln!("supervisor: the last rows could not be written: {e}");
    }
    handle_events(&events, &mut children);
    if failure.is_none() {
        // A child that crashed while being stopped is still a failure.
        failure = children.iter().find_map(|c| {
            let status = c.status?;
            (!status.success() && !stopped_by_us(&status)).then(|| failure_of(c, &status, t0))
        });
    }

    write_report(
        cfg,
        mode,
        &start,
        &dir,
        rec,
        &children,
        failure,
        interrupted,
        wall_s,
    )
    .and_then(|outcome| rows_written.map(|_| outcome).map_err(Into::into))
}

/// True for the exits our own stop sequence causes (SIGTERM, SIGKILL).
fn stopped_by_us(status: &ExitStatus) -> bool {
    use std::os::unix::process::ExitStatusExt;
    matches!(status.signal(), Some(libc::SIGTERM) | Some(libc::SIGKILL))
}

fn failure_of(c: &ChildProc, status: &ExitStatus, t0: u64) -> ChildFailure {
    let (what, exit_code, signal) = describe_exit(status);
    ChildFailure {
        process: c.name().into(),
        what,
        exit_code,
        signal,
        at_s: (c.exited_at_ns as f64 - t0 as f64) * 1e-9,
        stderr_tail: c.stderr_tail.iter().cloned().collect(),
    }
}

fn handle_events(events: &Receiver<Event>, children: &mut [ChildProc]) {
    while let Ok(ev) = events.try_recv() {
        match ev {
            Event::Stdout(i, line) => {
                if let Some(json) = line.strip_prefix(READY_PREFIX) {
                    match serde_json::from_str::<ReadyReport>(json) {
                        Ok(r) => {
                            for w in &r.rt.warnings {
                                eprintln!("[{}] warning: {w}", children[i].name());
                            }
                            children[i].ready = Some(r);
                        }
                        Err(e) => eprintln!(
                            "supervisor: unreadable READY line of {}: {e}",
                            children[i].name()
                        ),
                    }
                } else if let Some(json) = line.strip_prefix(DONE_PREFIX) {
                    match serde_json::from_str::<DoneReport>(json) {
                        Ok(d) => children[i].done = Some(d),
                        Err(e) => eprintln!(
                            "supervisor: unreadable DONE line of {}: {e}",
                            children[i].name()
                        ),
                    }
                } else {
                    eprintln!("[{}] {line}", children[i].name());
                }
            }
            Event::Stderr(i, line) => {
                eprintln!("[{}] {line}", children[i].name());
                let tail = &mut children[i].stderr_tail;
                if tail.len() == 20 {
                    tail.pop_front();
                }
                tail.push_back(line);
            }
        }
    }
}

/// The first child found to have exited, as a failure.
fn check_exits(children: &mut [ChildProc], t0: u64) -> Option<ChildFailure> {
    for c in children.iter_mut() {
        if !c.alive() {
            let status = c.status?;
            return Some(failure_of(c, &status, t0));
        }
    }
    None
}

struct Recorded {
    failure: Option<ChildFailure>,
    interrupted: Option<i32>,
}

/// The run phase: from `start` until every row is written, the time is
/// up, a child fails, or a signal arrives.
fn record(
    cfg: &StackConfig,
    ports: &Ports,
    rec: &mut Recorder,
    children: &mut [ChildProc],
    events: &Receiver<Event>,
    t0: u64,
) -> Recorded {
    let mode = rec.mode;
    let samples = rec.samples;
    let end_ns = t0 + samples * rec.period_ns;
    let heartbeat_ns = cfg.heartbeat_timeout_ns();
    let mut progress = Progress::new();
    let mut acked = 0;
    let wall = Instant::now();
    let result = loop {
        if let Err(e) = ports.drain(rec, children) {
            eprintln!("supervisor: {e}");
        }
        if let Err(e) = rec.write_rows() {
            eprintln!("supervisor: writing the timeseries failed: {e}");
        }
        if mode == Mode::Lockstep && rec.next_row > acked {
            acked = rec.next_row;
            let mut ack = CycleTelemetry::new(ProcessKind::Supervisor, acked);
            ack.wake_ns = monotonic_ns();
            if let Err(e) = ports.acks.publish(ack) {
                eprintln!("supervisor: {e}");
            }
        }
        handle_events(events, children);

        let finished = rec.next_row >= samples
            || rec
                .grasp_lost_seq
                .is_some_and(|s| rec.next_row >= s.min(samples))
            // The drives were stopped: nothing more to control.
            || rec.drives_stopped_seq.is_some()
            || (mode == Mode::Realtime && monotonic_ns() >= end_ns + END_GRACE_NS);
        if finished {
            break Recorded {
                failure: None,
                interrupted: None,
            };
        }
        if signals::stop_requested() {
            break Recorded {
                failure: None,
                interrupted: Some(signals::last_signal()),
            };
        }
        let exited = children.iter_mut().position(|c| !c.alive());
        if let Some(i) = exited {
            // Take what it published before it went, then judge.
            let _ = ports.drain(rec, children);
            let _ = rec.write_rows();
            handle_events(events, children);
            let status = children[i].status.expect("exited");
            // Lockstep: every child exits by itself after the plant's last
            // state; a lost grasp also ends the run (not a child failure).
            let expected = status.success()
                && (rec.next_row >= samples
                    || rec.grasp_lost_seq.is_some()
                    || rec.drives_stopped_seq.is_some());
            break Recorded {
                failure: (!expected).then(|| failure_of(&children[i], &status, t0)),
                interrupted: None,
            };
        }
        let now = monotonic_ns();
        let silent = children
            .iter()
            .find(|c| now.saturating_sub(c.last_heartbeat_ns) > heartbeat_ns && c.status.is_none());
        if let Some(c) = silent {
            break Recorded {
                failure: Some(ChildFailure {
                    process: c.name().into(),
                    what: format!(
                        "stopped publishing (no telemetry for {} ms, supervisor.heartbeat_timeout_ms)",
                        cfg.supervisor.heartbeat_timeout_ms
                    ),
                    exit_code: None,
                    signal: None,
                    at_s: (now as f64 - t0 as f64) * 1e-9,
                    stderr_tail: c.stderr_tail.iter().cloned().collect(),
                }),
                interrupted: None,
            };
        }
        let elapsed_s = match mode {
            Mode::Realtime => (now.saturating_sub(t0)) as f64 * 1e-9,
            Mode::Lockstep => wall.elapsed().as_secs_f64(),
        };
        progress.show(
            match mode {
                Mode::Realtime => elapsed_s,
                Mode::Lockstep => rec.next_row as f64 * rec.period_ns as f64 * 1e-9,
            },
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
    result
}

/// Stops the children in [`STOP_ORDER`], recording meanwhile.
fn stop_children(
    cfg: &StackConfig,
    mode: Mode,
    ports: &Ports,
    rec: &mut Recorder,
    children: &mut [ChildProc],
    events: &Receiver<Event>,
) {
    for &i in &STOP_ORDER {
        if i >= children.len() {
            continue;
        }
        let controller_gone = children.get(CONTROLLER).is_none_or(|c| c.status.is_some());
        if i == PLANT && mode == Mode::Realtime && controller_gone && children[i].alive() {
            // The controller is gone: let the plant reach its safe output
            // (and record it) before stopping it.
            let patience = Duration::from_nanos(cfg.watchdog_ns()) + SAFE_OUTPUT_MARGIN;
            let until = Instant::now() + patience;
            while Instant::now() < until && children[i].alive() {
                let _ = ports.drain(rec, children);
                handle_events(events, children);
                if rec.watchdog.safe_output_at_state.is_some() {
                    break;
                }
                std::thread::sleep(Duration::from_millis(1));
            }
        }
        let c = &mut children[i];
        if !c.alive() {
            continue;
        }
        c.signal(libc::SIGTERM);
        c.signal(libc::SIGCONT);
        let until = Instant::now() + STOP_GRACE;
        while Instant::now() < until && children[i].alive() {
            let _ = ports.drain(rec, children);
            handle_events(events, children);
            std::thread::sleep(Duration::from_millis(2));
        }
        let c = &mut children[i];
        if c.alive() {
            eprintln!(
                "supervisor: {} did not stop within {} s of SIGTERM; sending SIGKILL",
                c.name(),
                STOP_GRACE.as_secs()
            );
            c.signal(libc::SIGKILL);
            if let Ok(status) = c.child.wait() {
                c.status = Some(status);
                c.exited_at_ns = monotonic_ns();
            }
        }
    }
    // Reap every child and let the reader threads deliver their last lines.
    for c in children.iter_mut() {
        if c.status.is_none() {
            if let Ok(status) = c.child.wait() {
                c.status = Some(status);
            }
        }
        c.stdin = None;
    }
    let until = Instant::now() + Duration::from_millis(500);
    while Instant::now() < until
        && children
            .iter()
            .any(|c| c.done.is_none() && c.status.is_some_and(|s| s.success()))
    {
        handle_events(events, children);
        std::thread::sleep(Duration::from_millis(2));
    }
    handle_events(events, children);
}

#[allow(clippy::too_many_arguments)]
fn write_report(
    cfg: &StackConfig,
    mode: Mode,
    start: &StartPoint,
    dir: &RunDir,
    rec: Recorder,
    children: &[ChildProc],
    failure: Option<ChildFailure>,
    interrupted: Option<i32>,
    wall_s: f64,
) -> Result<RunOutcome, RunError> {
    let Recorder {
        writer,
        mut summary,
        rows,
        hist,
        procs,
        mut watchdog,
        next_row,
        grasp_lost_seq,
        drives_stopped_seq,
        period_ns,
        samples,
        state_gaps,
        ..
    } = rec;
    writer.finish()?;
    if let (Some(last), Some(safe)) = (
        watchdog.last_command_applied_at_state,
        watchdog.safe_output_at_state,
    ) {
        watchdog.cycles_to_safe_output = Some(safe.saturating_sub(last));
    }
    let plant_done = children.get(PLANT).and_then(|c| c.done.clone());
    let drives = plant_done.as_ref().and_then(|d| d.canopen.clone());
    let stopped = plant_done
        .as_ref()
        .and_then(|d| d.grasp_lost.clone())
        .or_else(|| {
            let reason = drives.as_ref().and_then(|c| c.stop_reason.clone());
            drives_stopped_seq.map(|seq| {
                format!(
                    "every drive was stopped (quick stop) at {:.3} s: {}",
                    seq as f64 * period_ns as f64 * 1e-9,
                    reason.as_deref().unwrap_or("the plant did not report why")
                )
            })
        });
    if let Some(seq) = grasp_lost_seq {
        summary.grasp_lost(seq as f64 * period_ns as f64 * 1e-9);
    }
    let mut summary = summary.finish(wall_s);
    let section = |summary: &mut Summary, name: &str, value: serde_json::Value| {
        summary
            .insert_section(name, value)
            .map_err(std::io::Error::other)
    };
    if let Some(v) = children
        .get(VISION)
        .and_then(|c| c.done.as_ref())
        .and_then(|d| d.vision)
    {
        section(
            &mut summary,
            "vision",
            serde_json::to_value(v).map_err(std::io::Error::other)?,
        )?;
    }
    section(
        &mut summary,
        "initial_grasp",
        json!({
            "theta11_desired_deg": start.grasp.theta11_desired.to_degrees(),
            "theta21_desired_deg": start.grasp.theta21_desired.to_degrees(),
            "holding_torque_nm": start.grasp.holding_torque,
            "d_n_mm": rows.first().map(|r| [r.d_n1 * 1e3, r.d_n2 * 1e3]),
        }),
    )?;
    // The camera's changes and image path, as `simulate` reports them.
    let vision_done = children.get(VISION).and_then(|c| c.done.as_ref());
    for (name, value) in hand_stack::camera::report_sections(
        vision_done.map_or(&[][..], |d| &d.injections[..]),
        vision_done.and_then(|d| d.estimator.as_ref()),
    ) {
        section(&mut summary, name, value)?;
    }
    if let Some(e) = &stopped {
        section(&mut summary, "stopped", json!(e))?;
    }
    if let Some(c) = &drives {
        let mut v = serde_json::to_value(c).map_err(std::io::Error::other)?;
        v["drives_stopped_at_s"] =
            json!(drives_stopped_seq.map(|seq| seq as f64 * period_ns as f64 * 1e-9));
        section(&mut summary, "canopen", v)?;
    }

    // Histograms.
    let hist_dir = dir.dir.join("histograms");
    std::fs::create_dir_all(&hist_dir).map_err(|e| {
        std::io::Error::new(
            e.kind(),
            format!("cannot create {}: {e}", hist_dir.display()),
        )
    })?;
    // A previous run into the same directory may have left histograms
    // this run does not write (lockstep has no wake-up latencies).
    if let Ok(entries) = std::fs::read_dir(&hist_dir) {
        for e in entries.flatten() {
            if e.path().extension().is_some_and(|x| x == "hgrm") {
                let _ = std::fs::remove_file(e.path());
            }
        }
    }
    let named = hist.named();
    let mut latency = serde_json::Map::new();
    for (name, h) in &named {
        latency.insert(
            (*name).into(),
            serde_json::to_value(HistStats::from_histogram(h)).map_err(std::io::Error::other)?,
        );
        if !h.is_empty() {
            let path = hist_dir.join(format!("{name}.hgrm"));
            let file = std::fs::File::create(&path).map_err(|e| {
                std::io::Error::new(e.kind(), format!("cannot create {}: {e}", path.display()))
            })?;
            write_hgrm(h, std::io::BufWriter::new(file), 1000.0)?;
        }
    }
    let non_empty: Vec<(&str, &Histogram<u64>)> = named
        .iter()
        .filter(|(_, h)| !h.is_empty())
        .map(|(n, h)| (*n, *h))
        .collect();
    if !non_empty.is_empty() {
        let title = format!("hand stack, {} mode: latency by percentile", mode.as_str());
        if let Err(e) = plot_percentiles(&non_empty, &hist_dir.join("latency.svg"), &title) {
            eprintln!("supervisor: the percentile plot was not drawn: {e}");
        }
    }
    section(&mut summary, "latency", serde_json::Value::Object(latency))?;
    section(
        &mut summary,
        "latency_notes",
        json!({
            "unit": "ns",
            "sensor_to_actuator": match mode {
                Mode::Realtime => "plant: state k stamped -> the command answering k received",
                Mode::Lockstep => "plant: state k published -> the command answering k received (the round trip of three hand-offs, wall clock)",
            },
            "estimate_age": match mode {
                Mode::Realtime => "controller: command computed -> exposure of the estimate it used (CLOCK_MONOTONIC)",
                Mode::Lockstep => "controller: sample time -> exposure of the estimate it used (simulated time)",
            },
            "wakeup": "real time only: wake-up time minus deadline (controller: minus the state's sample time)",
            "plant_commands_late": hist.commands_late,
        }),
    )?;

    // Processes.
    let expected_rows = grasp_lost_seq.map_or(samples, |s| s.min(samples));
    let rows_written = summary.samples;
    let mut processes = serde_json::Map::new();
    let mut all_granted = true;
    for (i, c) in children.iter().enumerate() {
        let rt = c.ready.as_ref().map(|r| r.rt.clone()).unwrap_or_default();
        all_granted &= rt.fifo_granted;
        let done = c.done.clone();
        let d = done.clone().unwrap_or_default();
        let p = &procs[i];
        processes.insert(
            c.name().into(),
            json!({
                "pid": c.pid(),
                "exit": exit_text(c.status.as_ref()),
                "fifo_requested": rt.fifo_requested,
                "fifo_granted": rt.fifo_granted,
                "memory_locked": rt.memory_locked,
                "affinity_set": rt.affinity_set,
                "rt_warnings": rt.warnings,
                "telemetry_records": p.records,
                "deadline_misses": p.deadline_misses.max(d.deadline_misses),
                "sequence_gaps": p.sequence_gaps,
                "cycles": d.cycles,
                "heap_allocations_in_cycles": done.as_ref().map(|d| d.heap_allocations_in_cycles),
                "watchdog_trips": d.watchdog_trips,
                "safe_output_cycles": d.safe_output_cycles,
                "refused_commands": d.refused_commands,
                "inputs_skipped": d.sequence_gaps,
                "reported_done": done.is_some(),
                "cpu_s": d.cpu_s,
            }),
        );
    }
    section(
        &mut summary,
        "processes",
        serde_json::Value::Object(processes),
    )?;
    section(
        &mut summary,
        "watchdog",
        serde_json::to_value(&watchdog).map_err(std::io::Error::other)?,
    )?;
    section(
        &mut summary,
        "run",
        json!({
            "mode": mode.as_str(),
            "instance": cfg.instance(),
            "samples_expected": expected_rows,
            "rows_written": rows_written,
            "rows_missing": expected_rows.saturating_sub(rows_written),
            "next_row": next_row,
            "plant_state_gaps": state_gaps,
            "realtime_scheduling_granted": all_granted && children.len() == 3,
            "interrupted": interrupted.map(signals::signal_name),
            "failure": failure,
            "torque_limit_nm": hand_stack::closed_loop::TORQUE_LIMIT_NM,
        }),
    )?;
    summary.write_json(&dir.summary_json())?;
    if rows.is_empty() {
        eprintln!("supervisor: no sample was recorded; fig3.svg is not drawn");
    } else if let Err(e) = plot_fig3(&rows, &dir.fig3_svg()) {
        eprintln!("supervisor: fig3.svg was not drawn: {e}");
    }
    let histograms = named
        .iter()
        .map(|(n, h)| ((*n).to_owned(), (*h).clone()))
        .collect();
    let process_cpu_s = children
        .iter()
        .map(|c| (c.name().to_owned(), c.done.as_ref().and_then(|d| d.cpu_s)))
        .collect();
    Ok(RunOutcome {
        summary,
        dir: dir.dir.clone(),
        failure,
        stopped,
        interrupted,
        histograms,
        process_cpu_s,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ring_finds_by_key_and_tells_lost_from_not_yet() {
        let mut r: Ring<u32> = Ring::new(4);
        assert!(!r.passed(0));
        r.insert(0, 10);
        r.insert(1, 11);
        assert_eq!(r.get(1), Some(&11));
        assert_eq!(r.get(2), None);
        assert!(!r.passed(2), "2 may still come");
        r.insert(5, 15); // overwrites the slot of 1
        assert_eq!(r.get(1), None);
        assert!(r.passed(1), "1 was overwritten: it will never be found");
        assert_eq!(r.get(5), Some(&15));
        assert_eq!(r.get(0), Some(&10));
    }

    #[test]
    fn exits_are_described_by_code_or_signal() {
        use std::os::unix::process::ExitStatusExt;
        let code = ExitStatus::from_raw(3 << 8);
        assert_eq!(describe_exit(&code), ("exited".into(), Some(3), None));
        assert_eq!(exit_text(Some(&code)), "exit code 3");
        let killed = ExitStatus::from_raw(libc::SIGKILL);
        assert_eq!(
            describe_exit(&killed),
            ("killed by signal".into(), None, Some("SIGKILL".into()))
        );
        assert!(stopped_by_us(&killed));
        assert!(!stopped_by_us(&ExitStatus::from_raw(libc::SIGSEGV)));
        assert_eq!(exit_text(None), "running");
    }

    #[test]
    fn exit_code_says_how_the_run_ended() {
        let outcome = |failure: bool, stopped: bool, interrupted: Option<i32>| RunOutcome {
            summary: Summary::from_rows(&[], "stp", &control_laws::Trajectory::default(), 1.0, 1.0),
            dir: PathBuf::new(),
            failure: failure.then(|| ChildFailure {
                process: "controller".into(),
                what: "exited".into(),
                exit_code: Some(1),
                signal: None,
                at_s: 0.5,
                stderr_tail: vec![],
            }),
            stopped: stopped.then(|| "grasp lost".into()),
            interrupted,
            histograms: Vec::new(),
            process_cpu_s: Vec::new(),
        };
        assert_eq!(outcome(false, false, None).exit_code(), 0);
        assert_eq!(outcome(true, false, None).exit_code(), 1);
        assert_eq!(outcome(false, true, None).exit_code(), 1);
        assert_eq!(outcome(false, false, Some(libc::SIGINT)).exit_code(), 130);
        assert_eq!(outcome(false, false, Some(libc::SIGTERM)).exit_code(), 143);
        assert_eq!(outcome(true, false, Some(libc::SIGINT)).exit_code(), 1);
    }
}
