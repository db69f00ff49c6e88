//! `supervisor faults`: the fault campaign.
//!
//! Runs the [matrix](cases::matrix) of faults as real-time runs of the
//! whole stack, each as its own `supervisor run` (so a case that goes
//! wrong cannot take the campaign with it) into `DIR/cases/<case>/`, with
//! the case's `[[faults]]` in its configuration (`case.toml`) and its
//! stderr in `stderr.log`; runs `simulate` of the same configuration
//! without faults into `DIR/simulate/`; [judges](judge::judge) every case
//! against the undisturbed run and `simulate`; and writes `DIR/faults.json`,
//! `DIR/faults.md` (the table the README shows) and `DIR/faults.svg` (each
//! case's move during its fault against its limit).
//!
//! Everything here is timing on a real machine: the figures belong in
//! the campaign's report, not in assertions of a test.

pub mod cases;
pub mod judge;
pub mod plot;
pub mod report;

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

use hand_stack::config::{ConfigError, StackConfig};
use serde_json::Value;

use crate::process::OwnedChild;
use crate::simulate::simulate;
use crate::sweep::metrics::{read_trace, TraceSample};
use cases::{Case, Load, BASELINE};
use judge::{judge, CaseResult, References, RunFacts, SecondStack};

/// Files of an earlier campaign, removed before a new one writes.
const CAMPAIGN_ENTRIES: &[&str] = &["faults.json", "faults.md", "faults.svg"];

/// The staircase points the faults strike at, s: just after the first
/// step (the loop moving), in the middle of a hold, just after the last
/// step.
pub const POINTS_S: [f64; 3] = [1.5, 8.0, 16.5];

/// `--quick`: the one point, and the run's length, s (the first step, and
/// four seconds of its hold after a fault of 500 ms at 1.5 s ends).
pub const QUICK_POINT_S: f64 = 1.5;
/// See [`QUICK_POINT_S`].
pub const QUICK_DURATION_S: f64 = 6.0;

/// What `supervisor faults` is asked to do.
#[derive(Debug, Clone)]
pub struct CampaignOptions {
    /// The report directory.
    pub out: PathBuf,
    /// The configuration every case starts from (its own `[[faults]]`
    /// are replaced by the case's).
    pub base: StackConfig,
    /// One point and one duration of each kind, shorter runs.
    pub quick: bool,
    /// The `supervisor` executable that runs the cases.
    pub exe: PathBuf,
}

/// Why the campaign could not run or report.
#[derive(Debug, thiserror::Error)]
pub enum CampaignError {
    /// Refused before anything ran (exit code 2).
    #[error("{0}")]
    Refused(String),
    /// A file could not be written or read.
    #[error("{0}")]
    Io(#[from] std::io::Error),
    /// `simulate` of the reference failed.
    #[error("simulate of the reference failed: {0}")]
    Simulate(String),
}

impl From<ConfigError> for CampaignError {
    fn from(e: ConfigError) -> Self {
        CampaignError::Refused(e.to_string())
    }
}

/// The campaign's outcome.
#[derive(Debug, Clone)]
pub struct CampaignReport {
    /// Every case's result, the undisturbed one first.
    pub results: Vec<CaseResult>,
    /// Where `faults.md` is.
    pub markdown: PathBuf,
}

impl CampaignReport {
    /// Whether every case passed.
    pub fn passed(&self) -> bool {
        self.results.iter().all(CaseResult::passed)
    }
}

/// Runs the campaign: see the module documentation. `progress` is told
/// each case's result as it comes.
pub fn run_campaign(
    opts: &CampaignOptions,
    mut progress: impl FnMut(usize, usize, &CaseResult),
) -> Result<CampaignReport, CampaignError> {
    let mut base = opts.base.clone();
    base.faults.clear();
    let points: Vec<f64> = if opts.quick {
        base.supervisor.duration_s = QUICK_DURATION_S;
        vec![QUICK_POINT_S]
    } else {
        POINTS_S
            .iter()
            .copied()
            .filter(|p| *p + 2.0 < base.duration_s())
            .collect()
    };
    if points.is_empty() {
        return Err(CampaignError::Refused(format!(
            "supervisor.duration_s = {} leaves no point for a fault; the campaign needs at least {} s",
            base.duration_s(),
            POINTS_S[0] + 2.0
        )));
    }
    base.validate()?;
    prepare(&opts.out)?;

    let simulate_dir = opts.out.join("simulate");
    simulate(&base, &simulate_dir).map_err(|e| CampaignError::Simulate(e.to_string()))?;
    let reference = read_trace(&simulate_dir.join("timeseries.csv"))?;

    let matrix = cases::matrix(opts.quick, &points);
    let total = matrix.len();
    let mut undisturbed = Value::Null;
    let mut undisturbed_trace = Vec::new();
    let mut results = Vec::with_capacity(total);
    for (i, case) in matrix.iter().enumerate() {
        let dir = opts.out.join("cases").join(&case.name);
        let (facts, trace) = run_case(opts, &base, case, &dir)?;
        if case.name == BASELINE {
            undisturbed = facts.summary.clone();
            undisturbed_trace.clone_from(&trace);
        }
        let refs = References {
            undisturbed: &undisturbed,
            undisturbed_trace: &undisturbed_trace,
            simulate: &reference,
        };
        let run = RunFacts {
            exit_code: facts.exit_code,
            summary: &facts.summary,
            trace: &trace,
            second_stack: facts.second_stack,
        };
        let result = judge(case, run, &refs);
        progress(i + 1, total, &result);
        results.push(result);
    }
    let markdown = opts.out.join("faults.md");
    report::write(&opts.out, &base, opts.quick, &results)?;
    if let Err(e) = plot::plot_campaign(&results, &opts.out.join("faults.svg")) {
        eprintln!("supervisor: faults.svg was not drawn: {e}");
    }
    Ok(CampaignReport { results, markdown })
}

/// Makes `dir` ready (as a run's report directory is), and removes an
/// earlier campaign's own files: `faults.json`, `faults.md`, and its cases
/// (the folders under `cases/` that hold a `case.toml`), so that a quick
/// campaign after a full one does not leave the full one's cases beside
/// its own. Anything else is left alone.
fn prepare(dir: &Path) -> Result<(), CampaignError> {
    crate::files::prepare_report_dir(dir).map_err(|e| CampaignError::Refused(e.to_string()))?;
    for name in CAMPAIGN_ENTRIES {
        match std::fs::remove_file(dir.join(name)) {
            Ok(()) => {}
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            Err(e) => return Err(e.into()),
        }
    }
    let Ok(cases) = std::fs::read_dir(dir.join("cases")) else {
        return Ok(());
    };
    for entry in cases {
        let path = entry?.path();
        let ours = std::fs::symlink_metadata(&path).is_ok_and(|m| m.is_dir())
            && path.join("case.toml").is_file();
        if ours {
            std::fs::remove_dir_all(&path)?;
        }
    }
    Ok(())
}

/// What one case's run left.
struct CaseFacts {
    exit_code: Option<i32>,
    summary: Value,
    second_stack: Option<SecondStack>,
}

/// Runs `case` as `supervisor run --mode realtime` into `dir`.
fn run_case(
    opts: &CampaignOptions,
    base: &StackConfig,
    case: &Case,
    dir: &Path,
) -> Result<(CaseFacts, Vec<TraceSample>), CampaignError> {
    std::fs::create_dir_all(dir)?;
    let mut cfg = base.clone();
    cfg.faults.clone_from(&case.faults);
    let config = dir.join("case.toml");
    crate::files::write_new(&config, cfg.to_toml_string().as_bytes())?;
    let stderr = crate::files::create_new(&dir.join("stderr.log"))?;
    let _hogs = match case.load {
        Load::CpuHog { processes } => start_hogs(processes)?,
        _ => Vec::new(),
    };
    let mut command = Command::new(&opts.exe);
    command
        .args(["run", "--mode", "realtime", "--instance", cfg.instance()])
        .arg("--config")
        .arg(&config)
        .arg("--out")
        .arg(dir)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(stderr);
    let mut first = OwnedChild::spawn(&mut command, libc::SIGTERM).map_err(|e| {
        std::io::Error::new(
            e.kind(),
            format!("cannot start {}: {e}", opts.exe.display()),
        )
    })?;
    let stdout = first.take_stdout().expect("piped");
    let mut second_stack = None;
    let mut lines = BufReader::new(stdout).lines();
    if case.load == Load::SecondStack {
        // Once the first runs: a second stack on its instance.
        if lines
            .by_ref()
            .map_while(Result::ok)
            .any(|l| l.contains("run started"))
        {
            second_stack = Some(start_second_stack(opts, &cfg, &config, dir, first.pid())?);
        }
    }
    // Drain stdout to the end so the run never blocks on a full pipe.
    for _ in lines.map_while(Result::ok) {}
    let status = first.wait()?;
    let summary = std::fs::read_to_string(dir.join("summary.json"))
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok())
        .unwrap_or(Value::Null);
    let trace = read_trace(&dir.join("timeseries.csv")).unwrap_or_default();
    Ok((
        CaseFacts {
            exit_code: status.code(),
            summary,
            second_stack,
        },
        trace,
    ))
}

/// `processes` busy loops at ordinary priority, stopped when dropped.
fn start_hogs(processes: usize) -> std::io::Result<Vec<OwnedChild>> {
    (0..processes)
        .map(|_| {
            OwnedChild::spawn(
                Command::new("/bin/sh")
                    .args(["-c", "while :; do :; done"])
                    .stdin(Stdio::null()),
                libc::SIGKILL,
            )
        })
        .collect()
}

/// A second `supervisor run` on the running stack's instance, into the
/// running one's directory even: it must be refused naming
/// `first_pid` and touch nothing.
fn start_second_stack(
    opts: &CampaignOptions,
    cfg: &StackConfig,
    config: &Path,
    dir: &Path,
    first_pid: u32,
) -> std::io::Result<SecondStack> {
    let output = Command::new(&opts.exe)
        .args(["run", "--mode", "realtime", "--instance", cfg.instance()])
        .arg("--config")
        .arg(config)
        .arg("--out")
        .arg(dir)
        .stdin(Stdio::null())
        .output()?;
    let stderr = String::from_utf8_lossy(&output.stderr);
    crate::files::write_new(&dir.join("second-stack.stderr.log"), stderr.as_bytes())?;
    Ok(SecondStack {
        exit_code: output.status.code(),
        named_the_running_pid: stderr.contains(&format!("its supervisor is process {first_pid}")),
    })
}
