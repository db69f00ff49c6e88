//! `supervisor replay`: a recorded run's controller decisions made again,
//! bit for bit, by the controller binary itself.
//!
//! # What a command depends on
//!
//! A real-time controller answers the newest plant state it has with the
//! newest valid estimate it has received, its age taken against one clock
//! reading (`controller`'s `cycle::answer`): the state's joint reading and
//! simulated time, the estimate's θ_o, exposure time and staleness bound,
//! the clock reading, the law's state (which steps once per command), and,
//! for the first state a process answers (at the start, and after every
//! restart), the set-point and integral the plant holds. A stale estimate
//! holds the integrator by that age; a hold of the plant reaches the
//! controller only through the held values in the state. The recording
//! holds the states and the estimates; each command names the state it
//! answers (`answers_state_seq`) and the estimate it used
//! (`estimate_seq`), and carries the clock reading (`t_computed_ns`) and
//! its number in its process (`seq`, from 0 again after a restart).
//! [`inputs`] joins them into one presentation per recorded command.
//!
//! # How: the real binary, not a copy of its code
//!
//! The controller binary runs in its replay mode (`--replay --mode
//! lockstep`, `controller/src/replay.rs`) on a private instance
//! (`replay-<pid>-<n>`, one per recorded controller lifetime, so that a
//! restart is a fresh process here too and nothing of another stack is
//! seen). The supervisor presents each decision's estimate and state and
//! takes the command answering it before presenting the next ([`controller`]);
//! the process answers with the very function its real-time loop calls.
//! A lockstep run's commands replay through the same function: its clock
//! reading is the simulated time, and before the first frame its loop
//! keeps vision's invalid estimate, whose latency is the configured one,
//! which is also what the real-time path reports without an estimate.
//! Running `ControllerSim` in-process would have been simpler, but would
//! not prove the process's own path (its bus samples, its resume, its
//! bookkeeping fields); this does, and costs one process start per
//! lifetime.
//!
//! # The verdict
//!
//! Every field of every command is compared by its bits ([`compare`]),
//! the bookkeeping fields included. The replay says `identical`, or the
//! first command and field that differ, on stdout and in `OUT/replay.json`,
//! and writes every replayed command to `OUT/commands.csv`. With `--config`
//! the same inputs go to a controller of that configuration, open loop (the
//! states are the recorded ones, whatever it commands).

pub mod compare;
pub mod controller;
pub mod inputs;
pub mod output;
pub mod source;

use std::path::{Path, PathBuf};

use hand_bus::{cleanup_stale_resources, TorqueCommand};
use hand_stack::config::StackConfig;
use serde::Serialize;

use crate::process::{sibling_binary, BinaryNotFound, BIN_DIR_ENV};
use compare::{first_difference, FieldDifference};
use inputs::{presentations, Lifetime};

/// What `supervisor replay` was asked.
#[derive(Debug, Clone)]
pub struct ReplayOptions {
    /// The recording, `DIR/run.mcap`.
    pub recording: PathBuf,
    /// Where the replay's files go.
    pub out: PathBuf,
    /// A configuration to replay with instead of the recorded one.
    pub config: Option<PathBuf>,
}

/// Why a replay gave no verdict.
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    /// The recording, the configuration or `--out` cannot be used: exit 2.
    #[error("{0}")]
    BadInput(String),
    /// The replay itself failed (the controller, the bus, a file): exit 1.
    #[error("{0}")]
    Failed(String),
}

/// The first command that differs.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct Difference {
    /// Its index among the recorded commands (0 for the first).
    pub index: usize,
    /// The controller lifetime it belongs to (0, then 1 after a restart…).
    pub lifetime: usize,
    /// The state it answers.
    pub answers_state_seq: u64,
    /// That state's simulated time, ns.
    pub sim_time_ns: u64,
    /// The field and both values.
    #[serde(flatten)]
    pub field: FieldDifference,
}

/// The replay's verdict, as `replay.json` holds it.
#[derive(Debug, Clone, Serialize)]
pub struct ReplayReport {
    /// `identical` or `differs`.
    pub verdict: &'static str,
    /// The recording replayed.
    pub recording: PathBuf,
    /// The configuration replayed with (`recorded`, or the `--config` file).
    pub config: String,
    /// The recorded commands, all replayed.
    pub commands: usize,
    /// How many controller processes the recorded run had (1 + restarts).
    pub lifetimes: usize,
    /// The first difference, if any.
    pub first_difference: Option<Difference>,
}

impl ReplayReport {
    /// True when every command was reproduced bit for bit.
    pub fn identical(&self) -> bool {
        self.first_difference.is_none()
    }
}

/// Replays `opts.recording` (see the module documentation) and writes the
/// report into `opts.out`.
pub fn replay(opts: &ReplayOptions) -> Result<ReplayReport, ReplayError> {
    let recorded =
        source::read(&opts.recording).map_err(|e| ReplayError::BadInput(e.to_string()))?;
    let cfg = match &opts.config {
        Some(path) => {
            StackConfig::load(Some(path)).map_err(|e| ReplayError::BadInput(e.to_string()))?
        }
        None => recorded.config,
    };
    let lifetimes = presentations(&recorded.topics)
        .map_err(|e| ReplayError::BadInput(format!("{}: {e}", opts.recording.display())))?;
    let binary = controller_binary()?;
    let out =
        output::OutDir::create(&opts.out).map_err(|e| ReplayError::BadInput(e.to_string()))?;
    let failed = |e: std::io::Error| ReplayError::Failed(e.to_string());
    let config_path = out.write_config(&cfg).map_err(failed)?;
    cleanup_stale_resources().map_err(|e| ReplayError::Failed(e.to_string()))?;
    let replayed = replay_lifetimes(&binary, &config_path, &lifetimes)?;
    out.write_commands(&replayed).map_err(failed)?;
    let report = ReplayReport {
        verdict: "identical",
        recording: opts.recording.clone(),
        config: opts
            .config
            .as_ref()
            .map_or_else(|| "recorded".to_string(), |p| p.display().to_string()),
        commands: replayed.len(),
        lifetimes: lifetimes.len(),
        first_difference: compare_all(&lifetimes, &replayed),
    };
    let report = ReplayReport {
        verdict: if report.identical() {
            "identical"
        } else {
            "differs"
        },
        ..report
    };
    out.write_report(&report).map_err(failed)?;
    Ok(report)
}

/// The controller binary, beside this executable or in `$HAND_STACK_BIN_DIR`.
fn controller_binary() -> Result<PathBuf, ReplayError> {
    sibling_binary("controller").map_err(|e| {
        ReplayError::BadInput(match e {
            BinaryNotFound::NoOwnPath(e) => format!(
                "cannot find the supervisor's own executable ({e}); set {BIN_DIR_ENV} to the \
                 directory that holds the controller binary"
            ),
            BinaryNotFound::Missing { path, .. } => format!(
                "the controller binary {} is missing; build it with `cargo build --release -p controller`",
                path.display()
            ),
        })
    })
}

/// Every lifetime, each on its own private instance, in order.
fn replay_lifetimes(
    binary: &Path,
    config: &Path,
    lifetimes: &[Lifetime],
) -> Result<Vec<TorqueCommand>, ReplayError> {
    let mut replayed = Vec::new();
    for (n, lifetime) in lifetimes.iter().enumerate() {
        let instance = format!("replay-{}-{n}", std::process::id());
        let commands = controller::replay_lifetime(binary, config, &instance, lifetime)
            .map_err(|e| ReplayError::Failed(format!("replaying controller lifetime {n}: {e}")))?;
        replayed.extend(commands);
    }
    Ok(replayed)
}

/// The first replayed command that differs from its recorded one.
fn compare_all(lifetimes: &[Lifetime], replayed: &[TorqueCommand]) -> Option<Difference> {
    let recorded = lifetimes
        .iter()
        .enumerate()
        .flat_map(|(n, l)| l.iter().map(move |p| (n, p)));
    recorded
        .zip(replayed)
        .enumerate()
        .find_map(|(index, ((lifetime, p), again))| {
            first_difference(&p.recorded, again).map(|field| Difference {
                index,
                lifetime,
                answers_state_seq: p.state.seq,
                sim_time_ns: p.state.sim_time_ns,
                field,
            })
        })
}

/// The verdict as one line for stdout.
pub fn verdict_line(r: &ReplayReport) -> String {
    match &r.first_difference {
        None => format!(
            "identical: {} commands of {} controller lifetime(s) reproduced bit for bit",
            r.commands, r.lifetimes
        ),
        Some(d) => format!(
            "differs: first at command {} (lifetime {}, answering state {}, t = {:.3} s), field {}: recorded {} ({}), replayed {} ({})",
            d.index,
            d.lifetime,
            d.answers_state_seq,
            d.sim_time_ns as f64 * 1e-9,
            d.field.field,
            d.field.recorded,
            d.field.recorded_bits,
            d.field.replayed,
            d.field.replayed_bits
        ),
    }
}
