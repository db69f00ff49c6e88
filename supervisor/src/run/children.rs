//! The stack's three processes as the supervisor sees them: their
//! binaries, each started in a process group of its own with its output
//! read by two threads, their `READY` and `DONE` lines, how they ended,
//! and the stop in order.

use std::collections::VecDeque;
use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};
use std::process::{ChildStdin, Command, ExitStatus, Stdio};
use std::sync::mpsc::{self, Receiver, Sender};
use std::time::{Duration, Instant};

use hand_bus::{cleanup_stale_resources, monotonic_ns, ProcessKind};
use hand_stack::child::{DoneReport, ReadyReport, DONE_PREFIX, READY_PREFIX, START_PREFIX};
use hand_stack::config::Mode;
use hand_stack::signals;
use serde::Serialize;

use crate::process::{sibling_binary, BinaryNotFound, OwnedChild, BIN_DIR_ENV};

/// The process binaries, in the order they are started: plant, vision,
/// controller. (`ProcessKind` names are the service names' `<process>`.)
pub const CHILD_BINARIES: [&str; 3] = ["plant", "vision-sim", "controller"];

/// Time a child has to exit after SIGTERM before it gets SIGKILL.
pub const STOP_GRACE: Duration = Duration::from_secs(2);

/// How often the stop looks whether a child has exited (and takes what it
/// published meanwhile). A child exits within a few ms of its stop (its
/// ports remove their files); a look is a `waitpid` and a drain of the
/// ports, so looking often costs little and ends the run sooner: with
/// 2 ms the three stops of a lockstep run took 7–11 ms.
const STOP_POLL: Duration = Duration::from_micros(250);

/// The children by index, in the order of [`CHILD_BINARIES`].
pub(super) const PROCESSES: [ProcessKind; 3] = [
    ProcessKind::Plant,
    ProcessKind::Vision,
    ProcessKind::Controller,
];
pub(super) const PLANT: usize = 0;
pub(super) const VISION: usize = 1;
pub(super) const CONTROLLER: usize = 2;
/// The order in which the children are stopped.
const STOP_ORDER: [usize; 3] = [CONTROLLER, VISION, PLANT];

/// How many of a child's last stderr lines a failure keeps.
const STDERR_TAIL_LINES: usize = 20;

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

/// The process binaries, in [`CHILD_BINARIES`] order; the refusal's
/// message, naming the build command, if one is missing.
pub(super) fn find_child_binaries() -> Result<[PathBuf; 3], String> {
    let find = |name: &str| {
        sibling_binary(name).map_err(|e| match e {
            BinaryNotFound::NoOwnPath(e) => format!(
                "cannot find the supervisor's own executable ({e}), beside which the process binaries are; \
                 set {BIN_DIR_ENV} to the directory that holds plant, vision-sim and controller"
            ),
            BinaryNotFound::Missing { path, dir } => format!(
                "the process binary {} is missing; build the stack's binaries with `cargo build --release` \
                 (the supervisor starts plant, vision-sim and controller from the directory of its own \
                 executable, {}, or from ${BIN_DIR_ENV})",
                path.display(),
                dir.display()
            ),
        })
    };
    Ok([
        find(CHILD_BINARIES[PLANT])?,
        find(CHILD_BINARIES[VISION])?,
        find(CHILD_BINARIES[CONTROLLER])?,
    ])
}

/// A line a child wrote, by child index.
enum Event {
    Stdout(usize, String),
    Stderr(usize, String),
}

/// One child and what it has said.
pub(super) struct ChildProc {
    kind: ProcessKind,
    process: OwnedChild,
    stdin: Option<ChildStdin>,
    /// Its `READY` report.
    pub(super) ready: Option<ReadyReport>,
    /// Its `DONE` report.
    pub(super) done: Option<DoneReport>,
    exited_at_ns: u64,
    stderr_tail: VecDeque<String>,
    /// When its telemetry last arrived.
    pub(super) last_heartbeat_ns: u64,
    /// How many times it was restarted before this start.
    restart: u32,
    /// Whether it has been sent the `start` line.
    started: bool,
    /// Dead, to be started again no earlier than this (monotonic ns).
    awaiting_restart: Option<u64>,
    /// Silent (no telemetry for the heartbeat timeout) since then.
    silent_since_ns: Option<u64>,
}

impl ChildProc {
    pub(super) fn name(&self) -> &'static str {
        self.kind.as_str()
    }

    pub(super) fn pid(&self) -> u32 {
        self.process.pid()
    }

    /// How it ended, once it has been reaped.
    pub(super) fn status(&self) -> Option<ExitStatus> {
        self.process.status()
    }

    /// Its last lines on stderr, oldest first.
    pub(super) fn stderr_tail(&self) -> Vec<String> {
        self.stderr_tail.iter().cloned().collect()
    }

    /// Whether it still runs; reaps it (and notes when) if it has exited.
    pub(super) fn alive(&mut self) -> bool {
        if self.process.status().is_some() {
            return false;
        }
        match self.process.try_wait() {
            Ok(Some(_)) => {
                self.exited_at_ns = monotonic_ns();
                false
            }
            Ok(None) => true,
            Err(_) => false,
        }
    }

    /// Waits for it to exit and reaps it.
    fn reap(&mut self) {
        if self.process.status().is_none() && self.process.wait().is_ok() {
            self.exited_at_ns = monotonic_ns();
        }
    }

    /// Its exit as a failure; `t0`: the time `at_s` counts from.
    fn failure(&self, status: &ExitStatus, t0: u64) -> ChildFailure {
        let (what, exit_code, signal) = describe_exit(status);
        ChildFailure {
            process: self.name().into(),
            what,
            exit_code,
            signal,
            at_s: (self.exited_at_ns as f64 - t0 as f64) * 1e-9,
            stderr_tail: self.stderr_tail(),
        }
    }

    fn take_stdout_line(&mut self, line: &str) {
        if let Some(json) = line.strip_prefix(READY_PREFIX) {
            match serde_json::from_str::<ReadyReport>(json) {
                // Its real-time warnings are said once for all children
                // (`Children::warn_realtime`).
                Ok(r) => self.ready = Some(r),
                Err(e) => eprintln!("supervisor: unreadable READY line of {}: {e}", self.name()),
            }
        } else if let Some(json) = line.strip_prefix(DONE_PREFIX) {
            match serde_json::from_str::<DoneReport>(json) {
                Ok(d) => self.done = Some(d),
                Err(e) => eprintln!("supervisor: unreadable DONE line of {}: {e}", self.name()),
            }
        } else {
            eprintln!("[{}] {line}", self.name());
        }
    }

    fn take_stderr_line(&mut self, line: String) {
        eprintln!("[{}] {line}", self.name());
        if self.stderr_tail.len() == STDERR_TAIL_LINES {
            self.stderr_tail.pop_front();
        }
        self.stderr_tail.push_back(line);
    }
}

/// How a child is started: the same for its first start and its restarts.
struct Launch {
    binaries: [PathBuf; 3],
    config: PathBuf,
    instance: String,
    mode: Mode,
    /// The plant's `--lockstep-window`, in lockstep.
    lockstep_window: u64,
    events: Sender<Event>,
}

fn spawn_child(launch: &Launch, index: usize, restart: u32) -> std::io::Result<ChildProc> {
    use std::os::unix::process::CommandExt;
    let binary = &launch.binaries[index];
    let events = &launch.events;
    let window = (index == PLANT && launch.mode == Mode::Lockstep).then(|| {
        [
            "--lockstep-window".to_string(),
            launch.lockstep_window.to_string(),
        ]
    });
    let mut process = OwnedChild::spawn(
        Command::new(binary)
            .arg("--config")
            .arg(&launch.config)
            .args([
                "--instance",
                &launch.instance,
                "--mode",
                launch.mode.as_str(),
            ])
            .args(["--restart", &restart.to_string()])
            .args(window.iter().flatten())
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            // Its own process group: a Ctrl-C at the terminal reaches the
            // supervisor only, which stops the children in order.
            .process_group(0),
        libc::SIGKILL,
    )
    .map_err(|e| {
        std::io::Error::new(e.kind(), format!("cannot start {}: {e}", binary.display()))
    })?;
    let stdout = process.take_stdout().expect("piped");
    let stderr = process.take_stderr().expect("piped");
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
        stdin: process.take_stdin(),
        process,
        ready: None,
        done: None,
        exited_at_ns: 0,
        stderr_tail: VecDeque::new(),
        last_heartbeat_ns: 0,
        restart,
        started: false,
        awaiting_restart: None,
        silent_since_ns: None,
    })
}

/// A restart of a child during the run, for the report.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Restart {
    /// `vision` or `controller`.
    pub process: String,
    /// Which restart of that process (1 for the first).
    pub restart: u32,
    /// How the previous one ended (`killed by signal (SIGKILL)`, `exited
    /// with code 101`).
    pub how: String,
    /// When it died, s since the run's start (wall clock).
    pub died_at_s: f64,
    /// When it died by the plant's clock, s: the time of the newest plant
    /// state then (in real time within a sample of `died_at_s`; in
    /// lockstep the simulated time the stack had reached). The rows'
    /// clock: the downtime is measured from it.
    pub died_at_run_s: f64,
    /// When it was started again, s.
    pub restarted_at_s: f64,
    /// When the new one said `READY`, s.
    pub ready_at_s: Option<f64>,
    /// Its last lines on stderr before it died.
    pub stderr_tail: Vec<String>,
}

/// A child that published no telemetry for the heartbeat timeout: held,
/// reported, not killed for being slow.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Silence {
    /// `plant`, `vision` or `controller`.
    pub process: String,
    /// When its last telemetry arrived, s since the run's start.
    pub from_s: f64,
    /// When it was heard again, s; `None` if never.
    pub to_s: Option<f64>,
}

/// The children started so far, and the lines they write.
pub(super) struct Children {
    procs: Vec<ChildProc>,
    events: Receiver<Event>,
    launch: Launch,
    t0: Option<u64>,
    /// Every restart so far.
    pub(super) restarts: Vec<Restart>,
    /// Every silence so far, the open ones included.
    pub(super) silences: Vec<Silence>,
}

impl Children {
    /// Starts `binaries` in order, each with the run's configuration file,
    /// instance and mode (the plant in lockstep with `lockstep_window`);
    /// stops at the first that cannot start, which comes back as the
    /// failure.
    pub(super) fn start(
        binaries: &[PathBuf; 3],
        config: &Path,
        instance: &str,
        (mode, lockstep_window): (Mode, u64),
    ) -> (Children, Option<ChildFailure>) {
        let (tx, events) = mpsc::channel();
        let launch = Launch {
            binaries: binaries.clone(),
            config: config.to_path_buf(),
            instance: instance.to_owned(),
            mode,
            lockstep_window,
            events: tx,
        };
        let mut procs = Vec::new();
        let mut failure = None;
        for (i, process) in PROCESSES.iter().enumerate() {
            match spawn_child(&launch, i, 0) {
                Ok(c) => procs.push(c),
                Err(e) => {
                    failure = Some(ChildFailure {
                        process: process.as_str().into(),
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
        let children = Children {
            procs,
            events,
            launch,
            t0: None,
            restarts: Vec::new(),
            silences: Vec::new(),
        };
        (children, failure)
    }

    /// Says which children run under which pid: one line each on stderr,
    /// and all of them in one line on stdout.
    pub(super) fn announce(&self, instance: &str, mode: Mode) {
        for c in &self.procs {
            eprintln!("supervisor: started {} (pid {})", c.name(), c.pid());
        }
        println!(
            "supervisor: instance {instance}, mode {}, pids plant {} vision {} controller {}",
            mode.as_str(),
            self.procs.get(PLANT).map_or(0, |c| c.pid()),
            self.procs.get(VISION).map_or(0, |c| c.pid()),
            self.procs.get(CONTROLLER).map_or(0, |c| c.pid()),
        );
        let _ = std::io::stdout().flush();
    }

    /// Every child started, in [`CHILD_BINARIES`] order.
    pub(super) fn iter(&self) -> impl Iterator<Item = &ChildProc> {
        self.procs.iter()
    }

    /// How many started.
    pub(super) fn len(&self) -> usize {
        self.procs.len()
    }

    /// The `DONE` report of child `index`, if it gave one.
    pub(super) fn done(&self, index: usize) -> Option<&DoneReport> {
        self.procs.get(index).and_then(|c| c.done.as_ref())
    }

    /// Whether every child has said `READY`.
    pub(super) fn all_ready(&self) -> bool {
        self.procs.iter().all(|c| c.ready.is_some())
    }

    /// Says, once for all children that said `READY`, what they asked of
    /// the real-time set-up and did not get (the run goes on with ordinary
    /// scheduling; `summary.json` has it per process).
    pub(super) fn warn_realtime(&self) {
        let short: Vec<(&str, &str)> = self
            .procs
            .iter()
            .filter_map(|c| {
                let w = c.ready.as_ref()?.rt.warnings.first()?;
                Some((c.name(), w.as_str()))
            })
            .collect();
        if let Some((_, first)) = short.first() {
            let names: Vec<&str> = short.iter().map(|(n, _)| *n).collect();
            eprintln!(
                "supervisor: warning: the real-time set-up asked for was not all granted ({}): {first}; the run goes on, summary.json lists what each process got",
                names.join(", ")
            );
        }
    }

    /// The children that have not said `READY`.
    pub(super) fn not_ready(&self) -> Vec<&'static str> {
        self.procs
            .iter()
            .filter(|c| c.ready.is_none())
            .map(|c| c.name())
            .collect()
    }

    /// Notes that the telemetry of the children flagged in `heard` arrived
    /// at `now_ns`; a silence of theirs ends.
    pub(super) fn heard_from(&mut self, heard: [bool; 3], now_ns: u64) {
        let at_s = self.seconds(now_ns);
        for (i, c) in self.procs.iter_mut().enumerate() {
            if !heard.get(i).copied().unwrap_or(false) {
                continue;
            }
            c.last_heartbeat_ns = now_ns;
            if c.silent_since_ns.take().is_some() {
                if let Some(s) = self
                    .silences
                    .iter_mut()
                    .rev()
                    .find(|s| s.process == c.name() && s.to_s.is_none())
                {
                    s.to_s = Some(at_s);
                }
            }
        }
    }

    /// Opens a silence for every running child whose telemetry is older
    /// than `timeout_ns` at `now_ns`, saying so once: it is held and
    /// reported, not killed for being slow.
    pub(super) fn note_silences(&mut self, now_ns: u64, timeout_ns: u64) {
        let t0 = self.t0.unwrap_or(0);
        for c in &mut self.procs {
            let silent = now_ns.saturating_sub(c.last_heartbeat_ns) > timeout_ns
                && c.status().is_none()
                && c.awaiting_restart.is_none()
                && c.started;
            if silent && c.silent_since_ns.is_none() {
                c.silent_since_ns = Some(c.last_heartbeat_ns);
                let from_s = c.last_heartbeat_ns.saturating_sub(t0) as f64 * 1e-9;
                eprintln!(
                    "supervisor: {} has published nothing for {} ms (since {from_s:.3} s); the plant holds meanwhile",
                    c.name(),
                    timeout_ns / 1_000_000
                );
                self.silences.push(Silence {
                    process: c.name().into(),
                    from_s,
                    to_s: None,
                });
            }
        }
    }

    /// `now_ns` as s since the run's start (0 before it).
    fn seconds(&self, now_ns: u64) -> f64 {
        now_ns.saturating_sub(self.t0.unwrap_or(now_ns)) as f64 * 1e-9
    }

    /// Writes `start <t0>` to every child, whose heartbeat counts from
    /// there.
    pub(super) fn send_start(&mut self, t0: u64) {
        self.t0 = Some(t0);
        for c in &mut self.procs {
            c.last_heartbeat_ns = t0;
            send_start_line(c, t0);
        }
    }

    /// Sends the run's start to a restarted child once it is `READY`.
    pub(super) fn start_restarted(&mut self) {
        let Some(t0) = self.t0 else { return };
        let now = monotonic_ns();
        let at_s = self.seconds(now);
        for c in &mut self.procs {
            if c.ready.is_some() && !c.started {
                c.last_heartbeat_ns = now;
                send_start_line(c, t0);
                if let Some(r) = self
                    .restarts
                    .iter_mut()
                    .rev()
                    .find(|r| r.process == c.name() && r.restart == c.restart)
                {
                    r.ready_at_s = Some(at_s);
                }
            }
        }
    }

    /// Child `index` died during the run, at `run_time_s` by the plant's
    /// clock: it is to be started again no earlier than `not_before_ns`.
    pub(super) fn plan_restart(&mut self, index: usize, not_before_ns: u64, run_time_s: f64) {
        let died_at_s = self.seconds(self.procs[index].exited_at_ns);
        let c = &mut self.procs[index];
        let how = exit_text(c.status().as_ref());
        eprintln!(
            "supervisor: {} {how} at {died_at_s:.3} s; it is restarted (supervisor.on_child_failure), the plant holds meanwhile",
            c.name()
        );
        c.awaiting_restart = Some(not_before_ns);
        self.restarts.push(Restart {
            process: c.name().into(),
            restart: c.restart + 1,
            how,
            died_at_s,
            died_at_run_s: run_time_s,
            restarted_at_s: f64::NAN,
            ready_at_s: None,
            stderr_tail: c.stderr_tail(),
        });
    }

    /// Starts again, at `now_ns`, every dead child whose restart is due.
    /// The stale iceoryx2 resources of the dead one are removed first.
    pub(super) fn restart_due(&mut self, now_ns: u64) -> Option<ChildFailure> {
        for (i, process) in PROCESSES.iter().enumerate().take(self.procs.len()) {
            let due = self.procs[i].awaiting_restart.is_some_and(|t| t <= now_ns);
            if !due {
                continue;
            }
            if let Err(e) = cleanup_stale_resources() {
                eprintln!("supervisor: the dead process's resources were not removed: {e}");
            }
            let restart = self.procs[i].restart + 1;
            match spawn_child(&self.launch, i, restart) {
                Ok(c) => {
                    eprintln!("supervisor: restarted {} (pid {})", c.name(), c.pid());
                    self.procs[i] = c;
                    let at_s = self.seconds(now_ns);
                    if let Some(r) = self.restarts.last_mut() {
                        r.restarted_at_s = at_s;
                    }
                }
                Err(e) => {
                    return Some(ChildFailure {
                        process: process.as_str().into(),
                        what: "could not be restarted".into(),
                        exit_code: None,
                        signal: None,
                        at_s: self.seconds(now_ns),
                        stderr_tail: vec![e.to_string()],
                    })
                }
            }
        }
        None
    }

    /// Sends `sig` to child `index` (the fault schedule of a real-time
    /// run), if it runs.
    pub(super) fn signal(&mut self, index: usize, sig: i32) {
        if let Some(c) = self.procs.get_mut(index) {
            if c.alive() {
                c.process.signal(sig);
            }
        }
    }

    /// Takes the lines the children wrote: their `READY` and `DONE`
    /// reports; everything else is passed on to stderr, prefixed with the
    /// child's name.
    pub(super) fn handle_events(&mut self) {
        while let Ok(ev) = self.events.try_recv() {
            match ev {
                Event::Stdout(i, line) => self.procs[i].take_stdout_line(&line),
                Event::Stderr(i, line) => self.procs[i].take_stderr_line(line),
            }
        }
    }

    /// The index of the first child found to have exited (and not yet
    /// planned for a restart).
    pub(super) fn exited(&mut self) -> Option<usize> {
        self.procs
            .iter_mut()
            .position(|c| c.awaiting_restart.is_none() && !c.alive())
    }

    /// The first child found to have exited, as a failure; `t0`: the time
    /// its `at_s` counts from.
    pub(super) fn first_exit(&mut self, t0: u64) -> Option<ChildFailure> {
        let i = self.exited()?;
        let c = &self.procs[i];
        Some(c.failure(&c.status()?, t0))
    }

    /// Child `index`'s exit as a failure, unless it exited cleanly with
    /// the run over (`run_over`): then it ended as it should.
    pub(super) fn exit_failure(
        &self,
        index: usize,
        t0: u64,
        run_over: bool,
    ) -> Option<ChildFailure> {
        let c = &self.procs[index];
        let status = c.status().expect("exited");
        (!(status.success() && run_over)).then(|| c.failure(&status, t0))
    }

    /// The first child that ended on its own with an error (not by our
    /// SIGTERM or SIGKILL), as a failure.
    pub(super) fn crashed(&self, t0: u64) -> Option<ChildFailure> {
        self.procs.iter().find_map(|c| {
            let status = c.status()?;
            (!status.success() && !stopped_by_us(&status)).then(|| c.failure(&status, t0))
        })
    }

    /// Stops the children in [`STOP_ORDER`], each with SIGTERM (and
    /// SIGCONT, so a stopped process can act on it), then SIGKILL after
    /// [`STOP_GRACE`]; reaps them all and gives those that exited cleanly
    /// a moment to deliver their `DONE` lines.
    ///
    /// `plant_patience`: how long the plant may take, once the controller
    /// is gone, to reach its safe output before it is stopped anyway
    /// (real time). `record` is called every millisecond or two while
    /// waiting: it takes what arrived, and says whether the plant has
    /// reached its safe output.
    pub(super) fn stop_in_order(
        &mut self,
        plant_patience: Option<Duration>,
        mut record: impl FnMut(&mut Children) -> bool,
    ) {
        for &i in &STOP_ORDER {
            if i >= self.procs.len() {
                continue;
            }
            let controller_gone = self
                .procs
                .get(CONTROLLER)
                .is_none_or(|c| c.status().is_some());
            if let Some(patience) = plant_patience.filter(|_| i == PLANT && controller_gone) {
                // The controller is gone: let the plant reach its safe
                // output (and record it) before stopping it.
                let until = Instant::now() + patience;
                while Instant::now() < until && self.procs[i].alive() {
                    let safe = record(self);
                    self.handle_events();
                    if safe {
                        break;
                    }
                    std::thread::sleep(Duration::from_millis(1));
                }
            }
            self.terminate(i, &mut record);
        }
        self.reap_all();
    }

    /// SIGTERM (and SIGCONT) for child `i`, recording while it stops;
    /// SIGKILL if it has not after [`STOP_GRACE`].
    fn terminate(&mut self, i: usize, record: &mut impl FnMut(&mut Children) -> bool) {
        if !self.procs[i].alive() {
            return;
        }
        self.procs[i].process.signal(libc::SIGTERM);
        self.procs[i].process.signal(libc::SIGCONT);
        let until = Instant::now() + STOP_GRACE;
        while Instant::now() < until && self.procs[i].alive() {
            record(self);
            self.handle_events();
            std::thread::sleep(STOP_POLL);
        }
        let c = &mut self.procs[i];
        if c.alive() {
            eprintln!(
                "supervisor: {} did not stop within {} s of SIGTERM; sending SIGKILL",
                c.name(),
                STOP_GRACE.as_secs()
            );
            c.process.signal(libc::SIGKILL);
            c.reap();
        }
    }

    /// Reaps every child and lets the reader threads deliver their last
    /// lines.
    fn reap_all(&mut self) {
        for c in &mut self.procs {
            c.reap();
            c.stdin = None;
        }
        let until = Instant::now() + Duration::from_millis(500);
        while Instant::now() < until
            && self
                .procs
                .iter()
                .any(|c| c.done.is_none() && c.status().is_some_and(|s| s.success()))
        {
            self.handle_events();
            std::thread::sleep(STOP_POLL);
        }
        self.handle_events();
    }
}

/// Writes `start <t0>` to child `c`.
fn send_start_line(c: &mut ChildProc, t0: u64) {
    c.started = true;
    if let Some(stdin) = c.stdin.as_mut() {
        // A child that died meanwhile is found by its exit.
        let _ = writeln!(stdin, "{START_PREFIX}{t0}");
        let _ = stdin.flush();
    }
}

/// True for the exits our own stop sequence causes (SIGTERM, SIGKILL).
fn stopped_by_us(status: &ExitStatus) -> bool {
    use std::os::unix::process::ExitStatusExt;
    matches!(status.signal(), Some(libc::SIGTERM) | Some(libc::SIGKILL))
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

/// How a child ended, for the report: `running`, `exit code 3`, `killed
/// by SIGKILL`.
pub(super) fn exit_text(status: Option<&ExitStatus>) -> String {
    match status {
        None => "running".into(),
        Some(s) => match describe_exit(s) {
            (_, Some(code), _) => format!("exit code {code}"),
            (_, _, Some(sig)) => format!("killed by {sig}"),
            _ => "exited".into(),
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;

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
}
