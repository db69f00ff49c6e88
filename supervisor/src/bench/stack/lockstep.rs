//! Case 3's lockstep part: the paper's 21 s experiment run by the stack in
//! lockstep (`supervisor run --mode lockstep`: four processes exchanging
//! every sample over iceoryx2) against the same experiment in one process
//! (`supervisor simulate`), each timed as a whole process, start to exit,
//! as `/usr/bin/time` would. The two alternate, [`RUNS`] of each
//! ([`QUICK_RUNS`] in quick mode), so that
//! both see the same machine; the rows hold the runs' wall times and the
//! report compares their medians. The last run of each is kept, and their
//! `timeseries.csv` must be byte-identical (lockstep's promise), or the
//! case fails.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Instant;

use hdrhistogram::Histogram;

use super::failure;
use crate::bench::{BenchError, StackRole, StackRow};

/// Runs of each kind.
pub const RUNS: usize = 5;
/// Runs of each kind in quick mode.
pub const QUICK_RUNS: usize = 3;

/// The two rows' names.
pub const LOCKSTEP_ROW: &str = "stack-lockstep-wall";
/// See [`LOCKSTEP_ROW`].
pub const SIMULATE_ROW: &str = "stack-simulate-wall";

/// One of the two commands compared.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Kind {
    Simulate,
    Lockstep,
}

impl Kind {
    fn label(self) -> &'static str {
        match self {
            Kind::Simulate => "simulate",
            Kind::Lockstep => "lockstep",
        }
    }

    /// `supervisor`'s arguments for a run into `out`.
    fn args(self, out: &Path, instance: &str) -> Vec<String> {
        let out = out.display().to_string();
        match self {
            Kind::Simulate => vec!["simulate".into(), "--out".into(), out],
            Kind::Lockstep => vec![
                "run".into(),
                "--mode".into(),
                "lockstep".into(),
                "--instance".into(),
                instance.into(),
                "--out".into(),
                out,
            ],
        }
    }
}

/// Runs both `runs` times, alternating, with `supervisor` (this
/// executable) into `dir`; returns the two rows.
pub fn compare(supervisor: &Path, dir: &Path, runs: usize) -> Result<Vec<StackRow>, BenchError> {
    let instance = format!("bench{}-lockstep", std::process::id());
    let mut walls: [Vec<u64>; 2] = [Vec::new(), Vec::new()];
    for i in 0..runs {
        for (slot, kind) in [Kind::Simulate, Kind::Lockstep].into_iter().enumerate() {
            // Each run overwrites the last one's directory: only the last
            // of each kind is kept.
            let out = run_dir(dir, kind);
            let _ = std::fs::remove_dir_all(&out);
            let ns = timed_run(supervisor, kind, &out, &instance, i)?;
            walls[slot].push(ns);
        }
    }
    let identical = same_file(
        &run_dir(dir, Kind::Simulate).join("timeseries.csv"),
        &run_dir(dir, Kind::Lockstep).join("timeseries.csv"),
    )?;
    if !identical {
        return Err(failure(format!(
            "lockstep's timeseries.csv differs from simulate's ({} and {}): lockstep must reproduce the \
             in-process run byte for byte",
            run_dir(dir, Kind::Lockstep).display(),
            run_dir(dir, Kind::Simulate).display()
        )));
    }
    let [sim, lock] = walls;
    Ok(vec![
        wall_row(LOCKSTEP_ROW, Kind::Lockstep, &lock, dir)?,
        wall_row(SIMULATE_ROW, Kind::Simulate, &sim, dir)?,
    ])
}

fn run_dir(dir: &Path, kind: Kind) -> PathBuf {
    dir.join(kind.label())
}

/// One whole process, start to exit, ns; its output goes to a log beside
/// its report.
fn timed_run(
    supervisor: &Path,
    kind: Kind,
    out: &Path,
    instance: &str,
    run: usize,
) -> Result<u64, BenchError> {
    let log_path = out.with_extension("log");
    let log = std::fs::File::create(&log_path).map_err(|source| BenchError::Io {
        what: format!("creating {}", log_path.display()),
        source,
    })?;
    let err_log = log.try_clone().map_err(|source| BenchError::Io {
        what: format!("duplicating {}", log_path.display()),
        source,
    })?;
    let started = Instant::now();
    let status = Command::new(supervisor)
        .args(kind.args(out, instance))
        .stdin(Stdio::null())
        .stdout(log)
        .stderr(err_log)
        .status()
        .map_err(|source| BenchError::Io {
            what: format!("starting {} {}", supervisor.display(), kind.label()),
            source,
        })?;
    let ns = u64::try_from(started.elapsed().as_nanos()).unwrap_or(u64::MAX);
    if !status.success() {
        return Err(failure(format!(
            "`supervisor {}` (run {}) failed with {status}; its output is in {}",
            kind.args(out, instance).join(" "),
            run + 1,
            log_path.display()
        )));
    }
    Ok(ns)
}

fn same_file(a: &Path, b: &Path) -> Result<bool, BenchError> {
    let read = |p: &Path| {
        std::fs::read(p).map_err(|source| BenchError::Io {
            what: format!("reading {}", p.display()),
            source,
        })
    };
    Ok(read(a)? == read(b)?)
}

fn wall_row(name: &str, kind: Kind, walls: &[u64], dir: &Path) -> Result<StackRow, BenchError> {
    let mut hist = Histogram::<u64>::new(3).map_err(|e| failure(e.to_string()))?;
    for &w in walls {
        hist.record(w).map_err(|e| failure(e.to_string()))?;
    }
    let listed: Vec<String> = walls
        .iter()
        .map(|&w| format!("{:.3}", w as f64 * 1e-9))
        .collect();
    let what = match kind {
        Kind::Lockstep => {
            "`supervisor run --mode lockstep`: the supervisor and its three processes, every sample over iceoryx2"
        }
        Kind::Simulate => "`supervisor simulate`: the same experiment in one process",
    };
    Ok(StackRow {
        name: name.into(),
        role: StackRole::Info,
        payload_bytes: 0,
        hist,
        cpu_s: 0.0,
        wall_s: walls.iter().sum::<u64>() as f64 * 1e-9,
        slices: None,
        detail: format!(
            "wall time of the whole process, start to exit, of the paper's 21 s experiment (default \
             configuration): {what}; {} runs alternating with the other kind, s: {}; the last run's report \
             in {}; both timeseries.csv byte-identical; under the bench's PM QoS request and timer slack, as every case",
            walls.len(),
            listed.join(", "),
            run_dir(dir, kind).display()
        ),
    })
}
