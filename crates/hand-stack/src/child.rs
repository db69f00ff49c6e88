//! The three processes of the stack (`plant`, `vision-sim`, `controller`)
//! as library code, so that the binaries stay thin and the logic is tested
//! without starting anything.
//!
//! # How a child process runs
//!
//! The supervisor starts each child with `--config RUN_DIR/config.toml`
//! (the effective configuration it has already validated), `--instance` and
//! `--mode`, in a process group of its own (so a Ctrl-C at the terminal
//! reaches the supervisor only, which then stops the children in order).
//! A child:
//!
//! 1. loads the configuration, finds the initial grasp ([`StartPoint`]),
//!    opens its ports, and waits until every peer's port is connected
//!    (publisher and subscriber counts, see [`Expect`]);
//! 2. in real-time mode applies `[realtime]` ([`hand_bus::apply_rt`]);
//! 3. prints one line `READY {json}` on stdout ([`ReadyReport`]: its pid and
//!    what real-time treatment it obtained);
//! 4. waits for the line `start <t0_ns>` on stdin: `t0_ns` is the common
//!    start of the run on `CLOCK_MONOTONIC` (real time: the plant's first
//!    deadline; lockstep ignores it);
//! 5. runs its loop until the run ends (lockstep: the plant's `STOPPING`
//!    state), SIGTERM/SIGINT, or the end of its stdin (the supervisor died);
//! 6. prints one line `DONE {json}` ([`DoneReport`]: its counters) and exits
//!    0, or prints the error on stderr and exits 1.
//!
//! Stdout carries nothing but these two lines; diagnostics go to stderr.
//!
//! [`StartPoint`]: crate::closed_loop::StartPoint

use std::io::{BufRead, Write};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::Duration;

use hand_bus::{cpu_time_ns, BusError, CpuScope, Publisher, Subscriber, WaitStrategy};
use serde::{Deserialize, Serialize};

use crate::config::{self, Mode, StackConfig};
use crate::signals;

/// Prefix of the line a child prints when its ports are connected.
pub const READY_PREFIX: &str = "READY ";
/// Prefix of the line a child prints when its loop has ended.
pub const DONE_PREFIX: &str = "DONE ";
/// The supervisor's start line: `start <t0_ns>`.
pub const START_PREFIX: &str = "start ";

/// Exit code of a child whose configuration or arguments were refused.
pub const EXIT_BAD_CONFIG: u8 = 2;

/// How long a child waits for its peers' ports at set-up before giving up.
/// Generous: finding the initial grasp and creating services is quick, but
/// a loaded machine with two stacks starting at once is slow.
pub const CONNECT_TIMEOUT: Duration = Duration::from_secs(30);

/// Lockstep flow control: the plant publishes state k only when the
/// supervisor has written the rows before k − WINDOW. The subscriber
/// buffers hold 64 samples, so with 48 the supervisor can never lose a
/// sample, while the three processes run ahead of its file writing by up
/// to 48 samples (it drains in batches).
pub const LOCKSTEP_WINDOW: u64 = 48;

/// Lockstep's wait: how long a process polls for its peer's answer,
/// yielding its core between polls, before it sleeps on the topic's futex
/// (see [`wait_strategy`]).
pub const LOCKSTEP_YIELD_NS: u64 = 50_000;

/// The command line shared by the three child binaries.
#[derive(Debug, Clone, clap::Parser)]
pub struct ChildArgs {
    /// The effective configuration (written by the supervisor into the run
    /// directory).
    #[arg(long, value_name = "FILE")]
    pub config: PathBuf,
    /// Stack instance: the prefix of every service name.
    #[arg(long, default_value = hand_bus::DEFAULT_INSTANCE)]
    pub instance: String,
    /// Real-time or lockstep.
    #[arg(long, value_enum)]
    pub mode: Mode,
    /// The plant's backend, instead of the configuration's `plant.backend`
    /// (`canopen` also makes the control period the CAN cycle, as
    /// `supervisor run --backend canopen` does; every process of a stack
    /// must be given the same).
    #[arg(long, value_enum)]
    pub backend: Option<config::PlantBackend>,
    /// How many times this process has been restarted in the run (0: its
    /// first start). A restarted child resumes from what the plant holds;
    /// in lockstep it also tells which scheduled kill it comes back from.
    #[arg(long, default_value_t = 0)]
    pub restart: u32,
    /// The plant's lockstep flow control: how many samples it may run
    /// ahead of the supervisor's recording. The supervisor lowers it when
    /// it records a fast camera's frames, whose buffer holds only a few
    /// (other processes ignore it).
    #[arg(long, value_name = "SAMPLES", default_value_t = LOCKSTEP_WINDOW,
          value_parser = clap::value_parser!(u64).range(1..=LOCKSTEP_WINDOW))]
    pub lockstep_window: u64,
}

/// What a child obtained of the real-time set-up, as reported in its
/// `READY` line and in `summary.json`.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct RtStatus {
    /// SCHED_FIFO was asked for (a priority is configured, real-time mode).
    pub fifo_requested: bool,
    /// SCHED_FIFO was granted.
    pub fifo_granted: bool,
    /// mlockall succeeded.
    pub memory_locked: bool,
    /// CPU affinity was set.
    pub affinity_set: bool,
    /// The PM QoS request held on `/dev/cpu_dma_latency`, µs; `None`: none
    /// asked for, or refused (see `warnings`).
    #[serde(default)]
    pub cpu_dma_latency_us: Option<u32>,
    /// The loop thread's timer slack after the set-up, ns (0 under
    /// SCHED_FIFO); `None`: left as it was.
    #[serde(default)]
    pub timer_slack_ns: Option<u64>,
    /// Why something asked for was not obtained, and how to obtain it.
    pub warnings: Vec<String>,
}

/// The `READY` line.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct ReadyReport {
    /// `plant`, `vision` or `controller`.
    pub process: String,
    /// The child's pid.
    pub pid: u32,
    /// Real-time set-up.
    pub rt: RtStatus,
}

/// Frame counters of the camera, as `supervisor simulate` reports them.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct VisionCounters {
    /// Frames exposed.
    pub frames_captured: u64,
    /// Frames lost by the camera model.
    pub frames_dropped: u64,
    /// Frames delivered and used.
    pub frames_delivered: u64,
    /// Frames overtaken by a newer one.
    pub frames_superseded: u64,
}

/// The `DONE` line: a child's counters at the end of its loop.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct DoneReport {
    /// `plant`, `vision` or `controller`.
    pub process: String,
    /// Cycles run (states published, frames polled, commands sent).
    pub cycles: u64,
    /// Cycles whose work ended after the next deadline.
    pub deadline_misses: u64,
    /// Inputs skipped (real time: a newer state had arrived).
    pub sequence_gaps: u64,
    /// Heap allocations counted by the process's global allocator during
    /// its cycles after the first one (the start-up is allowed to allocate).
    pub heap_allocations_in_cycles: u64,
    /// Plant: watchdog trips (entries into the safe output).
    pub watchdog_trips: u64,
    /// Plant: cycles run on the safe output.
    pub safe_output_cycles: u64,
    /// Plant: commands refused (non-finite or beyond the torque limit).
    pub refused_commands: u64,
    /// Plant: why the physics stopped (the grasp was lost), if it did.
    pub grasp_lost: Option<String>,
    /// Vision: the camera's frame counters.
    pub vision: Option<VisionCounters>,
    /// CPU time (user + system, the whole process) from the `start` line
    /// to the end of its loop, s; `None` when it never started.
    #[serde(default)]
    pub cpu_s: Option<f64>,
    /// Vision: every timing change, scheduled or live, applied or refused.
    #[serde(default)]
    pub injections: Vec<crate::camera::InjectionRecord>,
    /// Vision, estimator `image`: error and cost of the image path.
    #[serde(default)]
    pub estimator: Option<crate::camera::EstimatorReport>,
    /// Plant, backend `canopen`: the drives (start-up, stop reason,
    /// cycle rate).
    #[serde(default)]
    pub canopen: Option<CanopenDone>,
    /// Plant: commands clamped to the torque limit.
    #[serde(default)]
    pub clamped_commands: u64,
    /// Plant: samples run on its hold (no fresh command).
    #[serde(default)]
    pub held_samples: u64,
    /// Plant: the episodes on the hold (the first ones, see
    /// `hold_episodes_total`).
    #[serde(default)]
    pub hold_episodes: Vec<EpisodeReport>,
    /// Plant: how many episodes on the hold there were.
    #[serde(default)]
    pub hold_episodes_total: u64,
    /// Controller: samples whose estimate was stale (integrator held).
    #[serde(default)]
    pub stale_estimate_samples: u64,
    /// Controller: the episodes on a stale estimate.
    #[serde(default)]
    pub stale_estimate_episodes: Vec<EpisodeReport>,
    /// Controller: how many such episodes there were.
    #[serde(default)]
    pub stale_estimate_episodes_total: u64,
}

/// What the plant process reports of the drives in its `DONE` line, and
/// the supervisor in `summary.json` (`canopen`).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct CanopenDone {
    /// The bus, as configured.
    pub bus: String,
    /// Node ids of motors 1..8.
    pub nodes: Vec<u8>,
    /// Drives in Operation enabled when start-up finished (8 when it
    /// succeeded).
    pub enabled_at_start: usize,
    /// Each drive's rated torque (0x6076), mN·m.
    pub rated_torque_mnm: Vec<u32>,
    /// The configured cycle's share of the bus (worst-case stuffing).
    pub bus_load: f64,
    /// The highest cycle rate the bus would carry, Hz.
    pub max_rate_hz: f64,
    /// SYNCs sent from the run's start to the end of the loop.
    pub syncs_in_run: u64,
    /// SYNCs sent in all (start-up and holding before the run included).
    pub syncs_total: u64,
    /// Cycles achieved per second of the run (plant cycles over wall time;
    /// a stop adds an extra SYNC, so `syncs_in_run` can be larger).
    pub cycle_rate_hz: f64,
    /// Cycles whose command needed more tension than a wire carries.
    pub tension_saturated_cycles: u64,
    /// Complete ground-truth sets from the emulator (0: real drives, or
    /// an emulator started with `--no-ground-truth`).
    pub ground_truth_sets: u64,
    /// Why every drive was stopped, if it was.
    pub stop_reason: Option<String>,
    /// The drive concerned, if one.
    pub stop_node: Option<u8>,
    /// The error code of the emergency message that stopped the drives,
    /// if one did.
    pub stop_emergency_code: Option<u16>,
    /// Cycle (state seq) at which the stop was first reported.
    pub stopped_at_state: Option<u64>,
    /// The `hand_io::flags` bits seen in any cycle of the run, OR-ed.
    pub flags_seen: u32,
    /// Every emergency message received, as text.
    pub emergencies: Vec<String>,
    /// Each drive's CiA 402 state at the end of the loop, before the
    /// orderly shutdown (a stop's quick stop shows here).
    pub drive_states_before_shutdown: Vec<String>,
    /// What each drive was left in after the orderly shutdown: CiA 402
    /// state with its last statusword, and NMT state (heard, or the command
    /// sent).
    pub drive_states_at_end: Vec<String>,
    /// The orderly shutdown (disable, NMT stop) failed with this.
    pub shutdown_error: Option<String>,
}

/// A run of samples in some condition, as reported.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct EpisodeReport {
    /// The first sample.
    pub start_sample: u64,
    /// How many samples.
    pub samples: u64,
    /// What began it.
    pub cause: String,
}

impl From<&crate::episodes::Episode<()>> for EpisodeReport {
    fn from(e: &crate::episodes::Episode<()>) -> Self {
        Self {
            start_sample: e.start_sample,
            samples: e.samples,
            cause: "stale estimate".into(),
        }
    }
}

impl From<&crate::hold::HoldEpisode> for EpisodeReport {
    fn from(e: &crate::hold::HoldEpisode) -> Self {
        Self {
            start_sample: e.start_sample,
            samples: e.samples,
            cause: e.cause.as_str().into(),
        }
    }
}

/// Set by SIGTERM/SIGINT or by the end of stdin: the loop must end.
pub fn stop_requested() -> bool {
    signals::stop_requested() || STDIN_CLOSED.load(Ordering::Relaxed)
}

static STDIN_CLOSED: AtomicBool = AtomicBool::new(false);
static START_NS: AtomicU64 = AtomicU64::new(u64::MAX);
/// The process's CPU time at the start of the run, ns; `u64::MAX` before.
static START_CPU_NS: AtomicU64 = AtomicU64::new(u64::MAX);

/// Reads the supervisor's lines from stdin in a thread of its own: the
/// `start` line, then nothing until EOF, which means the supervisor is
/// gone and the child must stop (a SIGKILLed supervisor cannot send
/// SIGTERM).
fn spawn_stdin_watcher() {
    std::thread::Builder::new()
        .name("stdin".into())
        .spawn(|| {
            let stdin = std::io::stdin();
            for line in stdin.lock().lines() {
                let Ok(line) = line else { break };
                if let Some(t0) = line.trim().strip_prefix(START_PREFIX.trim_end()) {
                    if let Ok(t0) = t0.trim().parse::<u64>() {
                        START_NS.store(t0, Ordering::Release);
                    }
                }
            }
            STDIN_CLOSED.store(true, Ordering::Relaxed);
        })
        .expect("spawning the stdin thread at start-up");
}

/// Whether the `start` line has arrived (then [`wait_for_start`] returns at
/// once). For a process that must keep working while it waits: the
/// canopen plant keeps the drives' SYNC and heartbeats going.
pub fn start_received() -> bool {
    START_NS.load(Ordering::Acquire) != u64::MAX
}

/// Waits for the `start` line. `None` when the child must stop instead.
pub fn wait_for_start() -> Option<u64> {
    loop {
        let t0 = START_NS.load(Ordering::Acquire);
        if t0 != u64::MAX {
            START_CPU_NS.store(cpu_time_ns(CpuScope::Process), Ordering::Relaxed);
            return Some(t0);
        }
        if stop_requested() {
            return None;
        }
        std::thread::sleep(Duration::from_micros(200));
    }
}

/// A kill of the `[[faults]]` schedule (lockstep), as a real one would be:
/// SIGKILL, no report, no cleanup.
pub fn die_as_scheduled(name: &str) -> ! {
    eprintln!("{name}: killed as scheduled ([[faults]])");
    // SAFETY: raising a signal at this process has no preconditions.
    unsafe {
        libc::raise(libc::SIGKILL);
    }
    unreachable!("SIGKILL can be neither caught nor ignored")
}

/// Prints one protocol line on stdout and flushes it.
pub fn print_line(prefix: &str, value: &impl Serialize) {
    let json = serde_json::to_string(value).expect("protocol reports are plain data");
    let mut out = std::io::stdout().lock();
    // A closed stdout means the supervisor is gone; the stdin watcher
    // stops the loop, nothing else to do here.
    let _ = writeln!(out, "{prefix}{json}");
    let _ = out.flush();
}

/// A child's failure, printed on stderr.
#[derive(Debug, thiserror::Error)]
pub enum ChildError {
    /// The configuration file was refused.
    #[error("{0}")]
    Config(#[from] config::ConfigError),
    /// No initial grasp for this configuration.
    #[error("{0}")]
    Grasp(#[from] ::hand_model::GraspError),
    /// The bus failed.
    #[error("{0}")]
    Bus(#[from] BusError),
    /// The peers did not connect in time.
    #[error("{0}")]
    NotConnected(String),
    /// The motor drives could not be started, or their bus failed.
    #[error("{0}")]
    Drives(String),
}

/// The configuration a child runs: its `--config` file, with `--backend`
/// applied, checked against `--mode`.
fn child_config(args: &ChildArgs) -> Result<StackConfig, config::ConfigError> {
    let mut cfg = StackConfig::load(Some(&args.config))?;
    if let Some(backend) = args.backend {
        cfg.select_backend(backend);
        cfg.validate()?;
    }
    cfg.check_mode(args.mode)?;
    Ok(cfg)
}

/// Runs a child: signal handlers, stdin watcher, configuration, then
/// `body`; prints `DONE` on success. Returns the process exit code.
pub fn child_main(
    name: &str,
    args: &ChildArgs,
    body: impl FnOnce(&StackConfig, &ChildArgs) -> Result<DoneReport, ChildError>,
) -> std::process::ExitCode {
    signals::install_stop_handlers();
    // One process per role per instance, before anything is touched: a
    // second stack on a running instance must not take over its hand.
    let role = if name == "vision-sim" { "vision" } else { name };
    let _lock = match hand_bus::RoleLock::acquire(&args.instance, role) {
        Ok(lock) => lock,
        Err(e) => {
            eprintln!("{name}: {e}");
            return std::process::ExitCode::from(EXIT_BAD_CONFIG);
        }
    };
    let cfg = match child_config(args) {
        Ok(c) => c,
        Err(e) => {
            eprintln!("{name}: {e}");
            return std::process::ExitCode::from(EXIT_BAD_CONFIG);
        }
    };
    spawn_stdin_watcher();
    match body(&cfg, args) {
        Ok(mut done) => {
            let cpu0 = START_CPU_NS.load(Ordering::Relaxed);
            if cpu0 != u64::MAX {
                done.cpu_s =
                    Some(cpu_time_ns(CpuScope::Process).saturating_sub(cpu0) as f64 * 1e-9);
            }
            print_line(DONE_PREFIX, &done);
            std::process::ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("{name}: {e}");
            let code = match e {
                ChildError::Config(_) => EXIT_BAD_CONFIG,
                _ => 1,
            };
            std::process::ExitCode::from(code)
        }
    }
}

/// How a process of `mode` waits for a sample: in real time the strategy
/// of `[realtime]`; in lockstep [`WaitStrategy::YieldThenBlock`] for
/// [`LOCKSTEP_YIELD_NS`]. The lockstep processes form a chain in which
/// only one works at a time and each answers its peer within µs. Measured
/// on a 2-core virtual machine, the 21 s lockstep run took 0.84–1.05 s
/// blocking on the futex word (the wake-up of an idle vCPU costs more than
/// the work between two hops), 2.5 s with `spin-then-block` 50 µs (a
/// spinner holds the core the next process of the chain needs), and
/// 0.52–0.82 s polling with a yield between polls (at one moment, medians
/// of five interleaved runs: 0.72 s against 1.00 s blocking).
///
/// `HAND_STACK_LOCKSTEP_WAIT=block` in the supervisor's environment (the
/// processes inherit it) makes lockstep block instead, to compare the two
/// on a machine (`yield`, or unset: the default; the supervisor warns of
/// anything else); the results are the same either way.
pub fn wait_strategy(mode: Mode, cfg: &StackConfig) -> WaitStrategy {
    if mode == Mode::Lockstep {
        return lockstep_wait(std::env::var(LOCKSTEP_WAIT_ENV).ok().as_deref());
    }
    match cfg.realtime.wait_strategy {
        config::WaitStrategy::Block => WaitStrategy::Block,
        config::WaitStrategy::Spin => WaitStrategy::Spin,
        config::WaitStrategy::SpinThenBlock => WaitStrategy::SpinThenBlock {
            spin_ns: cfg.realtime.spin_ns,
        },
    }
}

/// The environment variable that picks lockstep's wait (see
/// [`wait_strategy`]).
pub const LOCKSTEP_WAIT_ENV: &str = "HAND_STACK_LOCKSTEP_WAIT";

/// Lockstep's wait for the value of [`LOCKSTEP_WAIT_ENV`]: `block`, or
/// (`yield`, unset, or anything else: see [`lockstep_wait_warning`])
/// yield-then-block.
fn lockstep_wait(choice: Option<&str>) -> WaitStrategy {
    match choice {
        Some("block") => WaitStrategy::Block,
        _ => WaitStrategy::YieldThenBlock {
            yield_ns: LOCKSTEP_YIELD_NS,
        },
    }
}

/// What to tell the user, once (the supervisor does, before it starts a
/// lockstep run), when [`LOCKSTEP_WAIT_ENV`] holds neither `block` nor
/// `yield`: a typo is not a silent choice.
pub fn lockstep_wait_warning() -> Option<String> {
    let value = std::env::var(LOCKSTEP_WAIT_ENV).ok()?;
    unknown_lockstep_wait(&value)
}

fn unknown_lockstep_wait(value: &str) -> Option<String> {
    (!matches!(value, "block" | "yield")).then(|| {
        format!(
            "{LOCKSTEP_WAIT_ENV}={value:?} is neither \"block\" nor \"yield\"; lockstep waits with \
             yield-then-block (unset it, or set it to \"block\" to compare)"
        )
    })
}

/// Applies `[realtime]` for one process in real-time mode; lockstep asks
/// for nothing (it never sleeps on a deadline, and a SCHED_FIFO process
/// that spins would starve its peers on a small machine).
pub fn apply_realtime(
    mode: Mode,
    priority: Option<u8>,
    cpu: Option<u16>,
    cfg: &StackConfig,
) -> RtStatus {
    if mode != Mode::Realtime {
        return RtStatus::default();
    }
    let report = hand_bus::apply_rt(&hand_bus::RtConfig {
        priority,
        lock_memory: cfg.realtime.lock_memory,
        cpu: cpu.map(usize::from),
        cpu_dma_latency_us: cfg
            .realtime
            .hold_cpu_dma_latency
            .then_some(cfg.realtime.cpu_dma_latency_us),
        timer_slack_ns: cfg.realtime.timer_slack(),
    });
    RtStatus {
        fifo_requested: priority.is_some(),
        fifo_granted: report.fifo_granted,
        memory_locked: report.memory_locked,
        affinity_set: report.affinity_set,
        cpu_dma_latency_us: report.cpu_dma_latency_us,
        timer_slack_ns: report.timer_slack_ns,
        warnings: report.warnings,
    }
}

/// Gets a subscriber ready to block, at start-up: a zero-timeout blocking
/// wait runs the blocking path once before the run (the wake-up word is
/// mapped when the subscriber is opened, so nothing in it allocates today;
/// this keeps any first-use cost of a wait out of the cycles). Nothing to
/// do for [`WaitStrategy::Spin`].
pub fn prepare_wait<T: hand_bus::BusSample>(
    sub: &Subscriber<T>,
    strategy: WaitStrategy,
) -> Result<(), BusError> {
    if strategy != WaitStrategy::Spin {
        sub.wait(WaitStrategy::Block, Duration::ZERO)?;
    }
    Ok(())
}

/// One connection a child waits for before it says `READY`.
pub enum Expect<'a> {
    /// At least `n` subscribers on a publisher's service.
    Subscribers(&'a dyn CountPorts, usize),
    /// At least one publisher on a subscriber's service.
    Publisher(&'a dyn CountPorts),
}

/// A port whose service's peers can be counted.
pub trait CountPorts {
    /// Peers on the other side (subscribers of a publisher, publishers of
    /// a subscriber).
    fn peers(&self) -> usize;
    /// The service name, for messages.
    fn service(&self) -> &str;
}

impl<T: hand_bus::BusSample> CountPorts for Publisher<T> {
    fn peers(&self) -> usize {
        self.subscriber_count()
    }
    fn service(&self) -> &str {
        self.service_name()
    }
}

impl<T: hand_bus::BusSample> CountPorts for Subscriber<T> {
    fn peers(&self) -> usize {
        self.publisher_count()
    }
    fn service(&self) -> &str {
        self.service_name()
    }
}

/// Waits until every expectation holds ([`CONNECT_TIMEOUT`]). Returns
/// `Ok(false)` when a stop was requested meanwhile.
///
/// Counts are lower bounds: a test may add its own ports to a service.
pub fn wait_connected(expect: &[Expect<'_>]) -> Result<bool, ChildError> {
    let deadline = std::time::Instant::now() + CONNECT_TIMEOUT;
    loop {
        let missing = expect.iter().find_map(|e| match e {
            Expect::Subscribers(p, n) if p.peers() < *n => Some(format!(
                "{} has {} of its {n} subscribers",
                p.service(),
                p.peers()
            )),
            Expect::Publisher(p) if p.peers() < 1 => {
                Some(format!("{} has no publisher", p.service()))
            }
            _ => None,
        });
        let Some(missing) = missing else {
            return Ok(true);
        };
        if stop_requested() {
            return Ok(false);
        }
        if std::time::Instant::now() >= deadline {
            return Err(ChildError::NotConnected(format!(
                "the other processes of the stack did not connect within {} s ({missing}); \
                 start the stack with `supervisor run`, which starts every process",
                CONNECT_TIMEOUT.as_secs()
            )));
        }
        // Short: the process says `READY` this much after its peers connect
        // at most, and set-up is part of every lockstep run's time.
        std::thread::sleep(Duration::from_micros(250));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lockstep_blocks_only_when_asked() {
        assert_eq!(lockstep_wait(Some("block")), WaitStrategy::Block);
        let yielding = WaitStrategy::YieldThenBlock {
            yield_ns: LOCKSTEP_YIELD_NS,
        };
        assert_eq!(lockstep_wait(None), yielding);
        assert_eq!(lockstep_wait(Some("yield")), yielding);
        // A typo keeps the default, and is warned about.
        assert_eq!(lockstep_wait(Some("Block")), yielding);
        assert!(unknown_lockstep_wait("Block").is_some_and(|w| w.contains("\"Block\"")));
        assert_eq!(unknown_lockstep_wait("block"), None);
        assert_eq!(unknown_lockstep_wait("yield"), None);
    }
}
