//! `supervisor sweep`: the delay-robustness study.
//!
//! For every (controller, vision delay) point the closed loop answers one
//! step of θ_o^d; the study measures the error and judges stability
//! ([`metrics::classify`], defined in [`STABILITY_DEFINITION`]), writes
//! `DIR/sweep.csv`, `DIR/sweep.svg` (with the bisection's probes, if
//! any), `DIR/sweep.json` and every point's own report under
//! `DIR/points/<controller>_<delay>ms/` (beside the run's files, its
//! `sweep_point.json`: the measures and the verdict's grounds), and with
//! `find_critical` bisects each controller's critical delay into
//! `DIR/critical.json` beside the prediction of linear theory.
//!
//! How a point runs is a [`PointRunner`]: [`InProcessRunner`] calls
//! [`simulate`]; a multi-process runner starts `supervisor run --mode
//! lockstep` instead (its timeseries is bit-identical). Either way the
//! study reads its numbers back from the point's `timeseries.csv`, so they
//! are exactly what the point's report shows, whoever ran it.
//!
//! ## The study's trajectory and run length
//!
//! Each point answers a single step, θ_o^d = 0 → 3° at 1 s, held to the
//! end of a 60 s run (`quick`: 30 s). One step and a long hold, not the
//! paper's staircase, because stability is judged on the envelope of the
//! error's free decay: later steps would restart it. 60 s is about 55
//! loop time constants (1/K ≈ 0.9 s) and ten periods of the oscillation
//! at the critical delay (2π/K ≈ 5.9 s); the envelope is judged over the
//! last half of the windows (≥ three windows of 1.5 × 2π/K ≈ 8.8 s each),
//! so near the boundary, where it changes by only e^{σ·W}, a growth of a
//! few per cent is told from a decay (measured on STP: −0.005 s⁻¹ at
//! 1500 ms, +0.0036 s⁻¹ at 1532 ms, the two sides of its boundary at
//! ≈ 1.52 s; the verdict flips within one step of the bisection). Shorter
//! runs would leave the last half of the windows inside the first
//! overshoots. `quick` keeps the three windows that
//! the verdict needs at least, and is for tests and smoke runs: near the
//! boundary its verdicts see half as far. The trajectory is written into
//! every point's `config.toml`, so each point's report stands on its own.

pub mod cost;
pub mod critical;
pub mod jitter;
pub mod metrics;
pub mod plot;
pub mod results;

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::Mutex;
use std::time::Instant;

use indicatif::{ProgressBar, ProgressStyle};
use serde::Serialize;

use crate::report::{RunDir, Summary};
use crate::simulate::simulate;
use critical::{Bisection, BisectionOutcome};
use hand_stack::config::{
    ConfigError, ControllerKind, StackConfig, StaircaseConfig, TrajectoryConfig,
};
use hand_stack::prediction::{predict, LoopPrediction};
use metrics::{
    classify, overshoot_deg, read_trace, settling_time_s, Stability, StabilityCriteria, StepInput,
};

/// Simulated length of a sweep's run, s (see the module doc).
pub const DEFAULT_DURATION_S: f64 = 60.0;

/// Simulated length of a `quick` sweep's run, s: still three envelope
/// windows after the step at the default gains.
pub const QUICK_DURATION_S: f64 = 30.0;

/// Relative width to which `find_critical` brackets the critical delay.
pub const CRITICAL_TOLERANCE: f64 = 0.02;

/// The largest delay the configuration accepts (`vision.latency_ms`), ms:
/// the end of the search for a critical delay.
pub const MAX_DELAY_MS: f64 = 10_000.0;

/// The envelope windows are this many periods 2π/K of the oscillation
/// that linear theory expects at the critical delay: a window must hold
/// one full period, and the hand's own lags make the real period a little
/// longer than 2π/K.
pub const WINDOW_PERIODS: f64 = 1.5;

/// The shortest envelope window, s: five loop time constants.
pub const MIN_WINDOW_S: f64 = 5.0;

/// The columns of `sweep.csv`, in order.
pub const SWEEP_CSV_HEADER: &str = "controller,delay_ms,jitter_ms,rms_error_deg,\
max_steady_error_deg,settling_time_s,overshoot_deg,stable";

/// What `stable` means in `sweep.csv`, as written into `sweep.json` and
/// `critical.json` (the README quotes it).
pub const STABILITY_DEFINITION: &str = "A point is stable when (1) the grasp holds: the run \
reaches its planned end with d_n > 0 at both fingertips in every sample; (2) the error \
e = theta_o - theta_o^d stays bounded: |e| <= 10 x the step (at least 10 deg) everywhere; and \
(3) its envelope decays: the time after the step is cut into consecutive windows of \
W = max(5 s, 1.5 x 2 pi / K) (at least one period of the oscillation at the critical delay), \
and over the last half of the windows (at least three) either the last window's peak |e| is \
at or below a thousandth of the step without having risen again, or the least-squares slope \
of ln(peak |e|) against time is at most -0.002 1/s.";

/// What to sweep. [`Default`] is the study of the issue at the paper's
/// configuration: STP and integral, no jitter, 60 s runs.
#[derive(Debug, Clone)]
pub struct SweepOptions {
    /// Output directory (created if missing).
    pub out: PathBuf,
    /// Vision latencies to run, ms, each 0 to 10 000.
    pub delays_ms: Vec<f64>,
    /// Controllers to run, each at every delay.
    pub controllers: Vec<ControllerKind>,
    /// Latency jitter for every point, ms; `None` keeps the base
    /// configuration's.
    pub jitter_ms: Option<f64>,
    /// Simulated length of each run, s; `None`: [`DEFAULT_DURATION_S`], or
    /// [`QUICK_DURATION_S`] with `quick`.
    pub duration_s: Option<f64>,
    /// Points run at once; `None`: the number of cores.
    pub jobs: Option<usize>,
    /// Bisect each controller's critical delay into `critical.json`.
    pub find_critical: bool,
    /// Instead of the sweep, the jitter margins on top of each of
    /// `delays_ms` ([`jitter::run_jitter_margin`]).
    pub jitter_margin: bool,
    /// Seeds of the i.i.d. draws per latency with `jitter_margin`.
    pub iid_seeds: usize,
    /// Instead of the sweep, the quadratic cost at every latency of
    /// `delays_ms` and jitter of `cost_jitters_ms` ([`cost::run_cost`]).
    pub cost: bool,
    /// The jitters of `cost`, ms.
    pub cost_jitters_ms: Vec<f64>,
    /// Everything not swept: the plant, the gains, the camera (its latency
    /// and jitter are set per point, its trajectory replaced by the step).
    pub base: StackConfig,
    /// Shorter runs, for tests and smoke runs (see the module doc).
    pub quick: bool,
    /// The step each point answers.
    pub step: StepInput,
    /// Draw a progress bar on stderr (indicatif hides it anyway when
    /// stderr is not a terminal).
    pub progress: bool,
}

impl Default for SweepOptions {
    fn default() -> Self {
        SweepOptions {
            out: PathBuf::from("sweep"),
            delays_ms: vec![0.0, 100.0, 200.0, 500.0, 1000.0],
            controllers: vec![ControllerKind::Stp, ControllerKind::Integral],
            jitter_ms: None,
            duration_s: None,
            jobs: None,
            find_critical: false,
            jitter_margin: false,
            iid_seeds: jitter::DEFAULT_IID_SEEDS,
            cost: false,
            cost_jitters_ms: Vec::new(),
            base: StackConfig::default(),
            quick: false,
            step: StepInput::default(),
            progress: true,
        }
    }
}

impl SweepOptions {
    /// The run length in force, s.
    pub fn effective_duration_s(&self) -> f64 {
        self.duration_s.unwrap_or(if self.quick {
            QUICK_DURATION_S
        } else {
            DEFAULT_DURATION_S
        })
    }

    /// The number of points run at once.
    pub fn effective_jobs(&self) -> usize {
        self.jobs.unwrap_or_else(|| {
            std::thread::available_parallelism()
                .map(|n| n.get())
                .unwrap_or(1)
        })
    }
}

/// The error a [`PointRunner`] may give: anything, with its message.
pub type PointError = Box<dyn std::error::Error + Send + Sync + 'static>;

/// What a finished point run hands back. The study reads the rest from
/// the `timeseries.csv` the run left in its directory.
#[derive(Debug, Clone)]
pub struct PointResult {
    /// The run's `summary.json`.
    pub summary: Summary,
}

impl PointResult {
    /// Reads the `summary.json` a run wrote into `out_dir` (for runners
    /// that start the stack as processes).
    pub fn from_dir(out_dir: &Path) -> Result<PointResult, PointError> {
        let path = RunDir {
            dir: out_dir.to_path_buf(),
        }
        .summary_json();
        let text = std::fs::read_to_string(&path).map_err(|e| {
            format!(
                "cannot read {}: {e}; the run must write its summary there",
                path.display()
            )
        })?;
        let summary = serde_json::from_str(&text)
            .map_err(|e| format!("{} is not a run summary: {e}", path.display()))?;
        Ok(PointResult { summary })
    }
}

/// Runs one point of the study.
///
/// Called from several threads at once (`jobs`), each call with its own
/// `instance` name (`sweep-<pid>-<n>`, also set as
/// `cfg.supervisor.instance`) and its own empty `out_dir`; it must leave
/// the run's report there: at least `timeseries.csv` and `summary.json`.
/// A run that loses the grasp is a result, not an error: return `Err`
/// only when the run could not be made (a child failed to start, the
/// stack hung).
///
/// [`InProcessRunner`] runs the loop inside this process; [`LockstepRunner`]
/// runs the real multi-process stack in lockstep, which gives the same
/// timeseries bit for bit.
pub trait PointRunner: Sync {
    /// Runs the closed loop of `cfg` and writes its report into `out_dir`.
    fn run_point(
        &self,
        cfg: &StackConfig,
        instance: &str,
        out_dir: &Path,
    ) -> Result<PointResult, PointError>;
}

/// Runs points with [`simulate`], in this process.
#[derive(Debug, Clone, Copy, Default)]
pub struct InProcessRunner;

impl PointRunner for InProcessRunner {
    fn run_point(
        &self,
        cfg: &StackConfig,
        _instance: &str,
        out_dir: &Path,
    ) -> Result<PointResult, PointError> {
        let report = simulate(cfg, out_dir)?;
        Ok(PointResult {
            summary: report.summary,
        })
    }
}

/// Runs each point as the multi-process stack in lockstep:
/// `supervisor run --mode lockstep --instance <instance>` with the point's
/// configuration, three processes over iceoryx2. What the study's issue
/// asks for, and bit-identical to [`InProcessRunner`], which is faster.
#[derive(Debug, Clone)]
pub struct LockstepRunner {
    /// The `supervisor` executable (its children are found beside it).
    pub exe: std::path::PathBuf,
}

impl LockstepRunner {
    /// The runner over this very executable: right for the `supervisor`
    /// binary itself. Tests pass `env!("CARGO_BIN_EXE_supervisor")`.
    pub fn this_executable() -> std::io::Result<Self> {
        Ok(LockstepRunner {
            exe: std::env::current_exe()?,
        })
    }
}

impl PointRunner for LockstepRunner {
    fn run_point(
        &self,
        cfg: &StackConfig,
        instance: &str,
        out_dir: &Path,
    ) -> Result<PointResult, PointError> {
        std::fs::create_dir_all(out_dir)?;
        // A report left by an earlier sweep into the same folder must not
        // pass for this run's.
        let summary = out_dir.join("summary.json");
        if summary.exists() {
            std::fs::remove_file(&summary)?;
        }
        let config = out_dir.join("point.toml");
        crate::files::write_new(&config, cfg.to_toml_string().as_bytes())?;
        let output = std::process::Command::new(&self.exe)
            .args(["run", "--mode", "lockstep", "--instance", instance])
            .arg("--config")
            .arg(&config)
            .arg("--out")
            .arg(out_dir)
            .stdin(std::process::Stdio::null())
            .output()
            .map_err(|e| format!("cannot start {}: {e}", self.exe.display()))?;
        let failed = || -> PointError {
            format!(
                "supervisor run for {instance} failed ({}): {}",
                output.status,
                String::from_utf8_lossy(&output.stderr).trim()
            )
            .into()
        };
        if output.status.success() {
            return PointResult::from_dir(out_dir);
        }
        // Exit 1 is also what a run that lost its grasp returns, with its
        // report: that is a result. A process that died or went silent
        // (`run.failure` set) is not, and must not pass for an unstable point.
        if output.status.code() != Some(1) {
            return Err(failed());
        }
        let result = PointResult::from_dir(out_dir).map_err(|_| failed())?;
        let process_failed = result
            .summary
            .sections
            .get("run")
            .and_then(|r| r.get("failure"))
            .is_some_and(|f| !f.is_null());
        if result.summary.grasp_lost && !process_failed {
            Ok(result)
        } else {
            Err(failed())
        }
    }
}

/// Why a sweep could not run or could not be written. Every message says
/// what to change.
#[derive(Debug, thiserror::Error)]
pub enum SweepError {
    /// The options make no study.
    #[error("invalid sweep: {0}")]
    Options(String),
    /// A point's configuration was refused.
    #[error("the configuration of point {point} is refused: {source}")]
    Config {
        /// `<controller>_<delay>ms`.
        point: String,
        /// What validation said.
        source: ConfigError,
    },
    /// No initial grasp (or no static gain) for the base configuration.
    #[error("cannot find the grasp of the {controller} controller: {source}; check the [plant] and [controller] sections of the configuration")]
    Grasp {
        /// `stp` or `integral`.
        controller: String,
        /// The solver's reason.
        source: hand_model::GraspError,
    },
    /// A point could not be run.
    #[error("point {point} failed (its files are in {}): {source}", dir.display())]
    Point {
        /// `<controller>_<delay>ms`.
        point: String,
        /// Its directory.
        dir: PathBuf,
        /// The runner's reason.
        source: PointError,
    },
    /// Reading a run's files or writing the study's failed.
    #[error("{0}")]
    Io(#[from] std::io::Error),
    /// Drawing `sweep.svg` failed.
    #[error("{0}")]
    Plot(#[from] crate::plot::PlotError),
}

/// One point's numbers: a row of `sweep.csv`, with the verdict's grounds.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PointMetrics {
    /// `stp` or `integral`.
    pub controller: String,
    /// The vision latency setting, ms.
    pub delay_ms: f64,
    /// The jitter setting, ms.
    pub jitter_ms: f64,
    /// RMS of e = θ_o − θ_o^d over the run (to the lost grasp, if lost),
    /// degrees.
    pub rms_error_deg: Option<f64>,
    /// The largest |e| over the last second before each step and before
    /// the end (the summary's
    /// `max_abs_error_last_second_of_each_step_deg`), degrees; `None` if
    /// the run did not reach one of those seconds.
    pub max_steady_error_deg: Option<f64>,
    /// [`metrics::settling_time_s`]: from the step until |e| stays within
    /// ±5 % of the step, s; `None`: never settled.
    pub settling_time_s: Option<f64>,
    /// [`metrics::overshoot_deg`]: beyond the target in the step's
    /// direction, degrees.
    pub overshoot_deg: Option<f64>,
    /// [`STABILITY_DEFINITION`].
    pub stable: bool,
    /// What the verdict was based on.
    pub stability: Stability,
    /// The point's report.
    pub dir: PathBuf,
}

/// One controller's critical delay, as written into `critical.json`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CriticalReport {
    /// `stp` or `integral`.
    pub controller: String,
    /// The smallest latency setting found not stable, ms (the bracket's
    /// upper end); `None`: stable up to 10 000 ms.
    pub measured_critical_delay_ms: Option<f64>,
    /// Linear theory's latency at the boundary, π/(2K) less what the
    /// camera adds, ms.
    pub predicted_critical_delay_ms: f64,
    /// measured / predicted.
    pub ratio_measured_to_predicted: Option<f64>,
    /// The bisection: bracket, runs, convergence, every result.
    pub search: BisectionOutcome,
    /// Points of the sweep the search started from (not counted in its
    /// runs).
    pub reused_sweep_points: usize,
    /// The prediction with its parts (static gain, K, period).
    pub prediction: LoopPrediction,
    /// The probes the search ran, with their verdicts.
    pub probes: Vec<PointMetrics>,
}

/// What a sweep produced.
#[derive(Debug, Clone)]
pub struct SweepReport {
    /// The output directory.
    pub dir: PathBuf,
    /// The sweep's points (not the bisection's probes), by controller and
    /// delay, as in `sweep.csv`.
    pub points: Vec<PointMetrics>,
    /// Linear theory per controller.
    pub predictions: Vec<LoopPrediction>,
    /// Per controller, with `find_critical`.
    pub critical: Vec<CriticalReport>,
    /// Simulated run length, s.
    pub duration_s: f64,
    /// Runs made, sweep and bisection.
    pub runs: usize,
    /// Wall-clock time of the whole sweep, s.
    pub wall_s: f64,
}

/// One run to make.
#[derive(Debug, Clone)]
struct PointSpec {
    kind: ControllerKind,
    delay_ms: f64,
    name: String,
    instance: String,
    dir: PathBuf,
    cfg: StackConfig,
    criteria: StabilityCriteria,
}

/// The configuration of one point: `base` with the controller, the
/// latency (and jitter, if given), the run length, the instance name and
/// the study's step trajectory set.
pub fn point_config(
    base: &StackConfig,
    kind: ControllerKind,
    delay_ms: f64,
    jitter_ms: Option<f64>,
    duration_s: f64,
    step: &StepInput,
    instance: &str,
) -> StackConfig {
    let mut cfg = base.clone();
    cfg.controller.kind = kind;
    cfg.vision.latency_ms = Some(delay_ms);
    if let Some(j) = jitter_ms {
        cfg.vision.jitter_ms = Some(j);
    }
    cfg.supervisor.duration_s = duration_s;
    cfg.supervisor.instance = instance.to_string();
    cfg.controller.trajectory = TrajectoryConfig::Staircase(StaircaseConfig {
        levels_deg: vec![0.0, step.size_deg],
        first_step_s: step.at_s,
        // One step: the period is never used; the run's length keeps it
        // valid and says "held to the end".
        step_period_s: duration_s.max(1e-3),
    });
    cfg
}

/// `<controller>_<delay>ms`, the point's directory name under `points/`.
pub fn point_name(kind: ControllerKind, delay_ms: f64) -> String {
    format!("{}_{}ms", kind.as_str(), delay_ms)
}

/// The window of the envelope test for a controller: max(5 s, 1.5 × 2π/K).
pub fn window_s(prediction: &LoopPrediction) -> f64 {
    (WINDOW_PERIODS * prediction.oscillation_period_s).max(MIN_WINDOW_S)
}

/// Per controller, what the study needs beside the points.
struct ControllerPlan {
    kind: ControllerKind,
    prediction: LoopPrediction,
    criteria: StabilityCriteria,
}

/// Runs the study of `opts`, each point through `runner`. See the module
/// doc for what is written where.
pub fn run_sweep(opts: &SweepOptions, runner: &dyn PointRunner) -> Result<SweepReport, SweepError> {
    let wall = Instant::now();
    let duration_s = opts.effective_duration_s();
    let jobs = opts.effective_jobs();
    let (controllers, delays) = check_options(opts, duration_s, jobs)?;
    let plans = controller_plans(opts, &controllers, duration_s)?;

    let dir = opts.out.clone();
    create_points_dir(&dir)?;
    let specs = PointSpecs {
        opts,
        duration_s,
        dir: &dir,
        counter: AtomicUsize::new(0),
    };

    // Every configuration is checked before anything runs.
    let mut sweep_specs = Vec::new();
    for plan in &plans {
        for &d in &delays {
            sweep_specs.push(specs.spec(plan, d)?);
        }
    }
    let bar = progress_bar(opts.progress, sweep_specs.len());
    let mut points = run_pool(&sweep_specs, runner, jobs, &bar)?;
    let mut runs = points.len();
    points.sort_by(|a, b| {
        let rank = |c: &str| controllers.iter().position(|k| k.as_str() == c);
        rank(&a.controller)
            .cmp(&rank(&b.controller))
            .then(a.delay_ms.total_cmp(&b.delay_ms))
    });
    write_text(&dir.join("sweep.csv"), &sweep_csv(&points))?;

    let critical = if opts.find_critical {
        let search = CriticalSearch {
            plans: &plans,
            specs: &specs,
            runner,
            jobs,
            bar: &bar,
        };
        let (critical, probes_run) = search.run(&points)?;
        runs += probes_run;
        write_critical_json(&dir, opts, duration_s, &critical)?;
        critical
    } else {
        Vec::new()
    };
    bar.finish_and_clear();

    // The bisection's probes are points of the same curves, and the only
    // unstable ones when the sweep's delays are all below the boundary.
    let mut plotted = points.clone();
    plotted.extend(critical.iter().flat_map(|c| c.probes.iter().cloned()));
    plot::plot_sweep(&plotted, &dir.join("sweep.svg"))?;

    let report = SweepReport {
        dir,
        points,
        predictions: plans.iter().map(|p| p.prediction.clone()).collect(),
        critical,
        duration_s,
        runs,
        wall_s: wall.elapsed().as_secs_f64(),
    };
    write_sweep_json(&report, opts, jobs, &plans)?;
    Ok(report)
}

/// `dir/points/`, or what to do when it cannot be made.
fn create_points_dir(dir: &Path) -> std::io::Result<()> {
    std::fs::create_dir_all(dir.join("points")).map_err(|e| {
        std::io::Error::new(
            e.kind(),
            format!(
                "cannot create {}: {e}; choose another --out",
                dir.join("points").display()
            ),
        )
    })
}

/// Each controller's prediction and stability criteria, or why the runs
/// are too short to judge its stability.
fn controller_plans(
    opts: &SweepOptions,
    controllers: &[ControllerKind],
    duration_s: f64,
) -> Result<Vec<ControllerPlan>, SweepError> {
    let mut plans = Vec::new();
    for &kind in controllers {
        let mut cfg = opts.base.clone();
        if let Some(j) = opts.jitter_ms {
            cfg.vision.jitter_ms = Some(j);
        }
        let prediction = predict(&cfg, kind).map_err(|source| SweepError::Grasp {
            controller: kind.as_str().to_string(),
            source,
        })?;
        let criteria = StabilityCriteria::for_step(
            opts.step,
            duration_s,
            cfg.control_period_s(),
            window_s(&prediction),
            cfg.vision.resolved().noise_std_deg,
        );
        if duration_s + 1e-9 < criteria.min_duration_s() {
            return Err(SweepError::Options(format!(
                "runs of {duration_s} s are too short to judge the {kind} controller's stability: \
                 its envelope windows are {:.2} s (1.5 periods of 2π/K, K = {:.3} 1/s) and at least {} \
                 of them must follow the step at {} s; use a duration of at least {:.1} s",
                criteria.window_s,
                prediction.loop_gain_per_s,
                metrics::MIN_WINDOWS,
                opts.step.at_s,
                criteria.min_duration_s().ceil()
            )));
        }
        plans.push(ControllerPlan {
            kind,
            prediction,
            criteria,
        });
    }
    Ok(plans)
}

/// Makes the runs of a sweep, each with its own instance name and
/// directory under `dir/points/`.
struct PointSpecs<'a> {
    opts: &'a SweepOptions,
    duration_s: f64,
    dir: &'a Path,
    /// Numbers the instances, in the order the runs are made.
    counter: AtomicUsize,
}

impl PointSpecs<'_> {
    /// The run of `plan`'s controller at `delay_ms`, its configuration
    /// validated.
    fn spec(&self, plan: &ControllerPlan, delay_ms: f64) -> Result<PointSpec, SweepError> {
        let opts = self.opts;
        let name = point_name(plan.kind, delay_ms);
        let instance = format!(
            "sweep-{}-{}",
            std::process::id(),
            self.counter.fetch_add(1, Ordering::Relaxed)
        );
        let cfg = point_config(
            &opts.base,
            plan.kind,
            delay_ms,
            opts.jitter_ms,
            self.duration_s,
            &opts.step,
            &instance,
        );
        cfg.validate().map_err(|source| SweepError::Config {
            point: name.clone(),
            source,
        })?;
        Ok(PointSpec {
            kind: plan.kind,
            delay_ms,
            dir: self.dir.join("points").join(&name),
            name,
            instance,
            cfg,
            criteria: plan.criteria,
        })
    }
}

/// The bisection of every controller's critical delay, run in rounds
/// that share the jobs between the searches still going.
struct CriticalSearch<'a> {
    plans: &'a [ControllerPlan],
    specs: &'a PointSpecs<'a>,
    runner: &'a dyn PointRunner,
    jobs: usize,
    bar: &'a ProgressBar,
}

impl CriticalSearch<'_> {
    /// Bisects from the sweep's `points`; the reports, and the runs the
    /// probes took.
    fn run(&self, points: &[PointMetrics]) -> Result<(Vec<CriticalReport>, usize), SweepError> {
        let resolution_ms = self.specs.opts.base.plant.control_period_ms;
        let mut searches: Vec<(Bisection, Vec<PointMetrics>)> = self
            .plans
            .iter()
            .map(|plan| {
                let mut b = Bisection::new(CRITICAL_TOLERANCE, resolution_ms, MAX_DELAY_MS);
                for p in points.iter().filter(|p| p.controller == plan.kind.as_str()) {
                    b.seed(p.delay_ms, p.stable);
                }
                (b, Vec::new())
            })
            .collect();
        self.bar.set_message("bisecting the critical delays");
        let mut runs = 0;
        while let Some(round_runs) = self.round(&mut searches)? {
            runs += round_runs;
        }
        let reports = self
            .plans
            .iter()
            .zip(searches)
            .map(|(plan, (search, probes))| critical_report(plan, &search, probes))
            .collect();
        Ok((reports, runs))
    }

    /// Runs the next probes of every search not done; how many, or `None`
    /// when all are done.
    fn round(
        &self,
        searches: &mut [(Bisection, Vec<PointMetrics>)],
    ) -> Result<Option<usize>, SweepError> {
        let active: Vec<usize> = (0..searches.len())
            .filter(|&i| !searches[i].0.is_done())
            .collect();
        if active.is_empty() {
            return Ok(None);
        }
        let per_search = (self.jobs / active.len()).max(1);
        let mut round = Vec::new();
        for &i in &active {
            for d in searches[i].0.next_probes(per_search) {
                round.push((i, self.specs.spec(&self.plans[i], d)?));
            }
        }
        self.bar.inc_length(round.len() as u64);
        let round_specs: Vec<PointSpec> = round.iter().map(|(_, s)| s.clone()).collect();
        let results = run_pool(&round_specs, self.runner, self.jobs, self.bar)?;
        let runs = results.len();
        for ((i, _), r) in round.iter().zip(results) {
            searches[*i].0.record(r.delay_ms, r.stable);
            searches[*i].1.push(r);
        }
        Ok(Some(runs))
    }
}

/// One controller's entry of `critical.json`: the search's outcome beside
/// the prediction, with its probes by delay.
fn critical_report(
    plan: &ControllerPlan,
    search: &Bisection,
    mut probes: Vec<PointMetrics>,
) -> CriticalReport {
    probes.sort_by(|a, b| a.delay_ms.total_cmp(&b.delay_ms));
    let outcome = search.outcome();
    let predicted = plan.prediction.critical_latency_ms;
    CriticalReport {
        controller: plan.kind.as_str().to_string(),
        measured_critical_delay_ms: outcome.critical_delay_ms,
        predicted_critical_delay_ms: predicted,
        ratio_measured_to_predicted: outcome.critical_delay_ms.map(|m| m / predicted),
        reused_sweep_points: outcome.results.len() - outcome.runs,
        search: outcome,
        prediction: plan.prediction.clone(),
        probes,
    }
}

/// `critical.json`.
fn write_critical_json(
    dir: &Path,
    opts: &SweepOptions,
    duration_s: f64,
    critical: &[CriticalReport],
) -> std::io::Result<()> {
    write_json(
        &dir.join("critical.json"),
        &serde_json::json!({
            "tolerance": CRITICAL_TOLERANCE,
            "delay_resolution_ms": opts.base.plant.control_period_ms,
            "duration_s": duration_s,
            "stability_definition": STABILITY_DEFINITION,
            "note": "delays are vision latency settings; with a camera slower than the loop \
                     (or jitter) the loop's mean delay is larger by camera_extra_delay_ms, \
                     which the prediction subtracts",
            "controllers": critical,
        }),
    )
}

/// `sweep.json`.
fn write_sweep_json(
    report: &SweepReport,
    opts: &SweepOptions,
    jobs: usize,
    plans: &[ControllerPlan],
) -> std::io::Result<()> {
    write_json(
        &report.dir.join("sweep.json"),
        &serde_json::json!({
            "duration_s": report.duration_s,
            "step": opts.step,
            "jobs": jobs,
            "runs": report.runs,
            "wall_s": report.wall_s,
            "stability_definition": STABILITY_DEFINITION,
            "criteria": plans.iter().map(|p| serde_json::json!({
                "controller": p.kind.as_str(),
                "criteria": p.criteria,
            })).collect::<Vec<_>>(),
            "predictions": report.predictions,
            "points": report.points,
        }),
    )
}

/// The controllers (deduplicated, in order) and delays (deduplicated,
/// ascending), or what is wrong with the options.
fn check_options(
    opts: &SweepOptions,
    duration_s: f64,
    jobs: usize,
) -> Result<(Vec<ControllerKind>, Vec<f64>), SweepError> {
    let mut controllers = Vec::new();
    for &c in &opts.controllers {
        if !controllers.contains(&c) {
            controllers.push(c);
        }
    }
    if controllers.is_empty() {
        return Err(SweepError::Options(
            "no controller to sweep; give --controllers stp,integral (or one of them)".into(),
        ));
    }
    if opts.delays_ms.is_empty() && !opts.find_critical {
        return Err(SweepError::Options(
            "no delay to run; give --delays-ms, e.g. 0,100,200,500,1000 (or --find-critical)"
                .into(),
        ));
    }
    for &d in &opts.delays_ms {
        if !(d.is_finite() && (0.0..=MAX_DELAY_MS).contains(&d)) {
            return Err(SweepError::Options(format!(
                "delay {d} ms is out of range; accepted: 0 to {MAX_DELAY_MS} ms"
            )));
        }
    }
    if let Some(j) = opts.jitter_ms {
        if !(j.is_finite() && (0.0..=MAX_DELAY_MS).contains(&j)) {
            return Err(SweepError::Options(format!(
                "jitter {j} ms is out of range; accepted: 0 to {MAX_DELAY_MS} ms"
            )));
        }
    }
    if !(duration_s.is_finite() && duration_s > 0.0) {
        return Err(SweepError::Options(format!(
            "duration {duration_s} s is not a positive number of seconds; \
             leave it out for {DEFAULT_DURATION_S} s"
        )));
    }
    if jobs == 0 {
        return Err(SweepError::Options(
            "--jobs 0 would run nothing; give at least 1 (default: the number of cores)".into(),
        ));
    }
    if !(opts.step.size_deg.is_finite() && opts.step.size_deg != 0.0) {
        return Err(SweepError::Options(format!(
            "step of {} deg: the study needs a non-zero, finite step",
            opts.step.size_deg
        )));
    }
    let mut delays = opts.delays_ms.clone();
    delays.sort_by(f64::total_cmp);
    delays.dedup();
    Ok((controllers, delays))
}

fn progress_bar(enabled: bool, len: usize) -> ProgressBar {
    if !enabled {
        return ProgressBar::hidden();
    }
    let bar = ProgressBar::new(len as u64);
    bar.set_style(
        ProgressStyle::with_template("{bar:40} {pos}/{len} points [{elapsed}] {msg}")
            .expect("a constant, valid template"),
    );
    bar
}

/// Runs `specs` on `jobs` threads taking the next point from a shared
/// index; the results in the order of `specs`. The first failure stops
/// the workers from taking new points and is returned.
fn run_pool(
    specs: &[PointSpec],
    runner: &dyn PointRunner,
    jobs: usize,
    bar: &ProgressBar,
) -> Result<Vec<PointMetrics>, SweepError> {
    let next = AtomicUsize::new(0);
    let failed = AtomicBool::new(false);
    let results: Mutex<Vec<Option<Result<PointMetrics, SweepError>>>> =
        Mutex::new((0..specs.len()).map(|_| None).collect());
    std::thread::scope(|scope| {
        for _ in 0..jobs.min(specs.len()) {
            scope.spawn(|| loop {
                if failed.load(Ordering::Relaxed) {
                    break;
                }
                let i = next.fetch_add(1, Ordering::Relaxed);
                let Some(spec) = specs.get(i) else { break };
                let r = evaluate(spec, runner);
                if r.is_err() {
                    failed.store(true, Ordering::Relaxed);
                }
                bar.inc(1);
                bar.set_message(spec.name.clone());
                results.lock().unwrap_or_else(|e| e.into_inner())[i] = Some(r);
            });
        }
    });
    let results = results.into_inner().unwrap_or_else(|e| e.into_inner());
    let mut out = Vec::with_capacity(specs.len());
    for r in results {
        // `None`: not run because another point failed first; that
        // failure comes earlier or later in the list and is returned.
        match r {
            Some(Ok(m)) => out.push(m),
            Some(Err(e)) => return Err(e),
            None => {}
        }
    }
    Ok(out)
}

/// Runs one point and measures it; writes `sweep_point.json` beside its
/// report.
fn evaluate(spec: &PointSpec, runner: &dyn PointRunner) -> Result<PointMetrics, SweepError> {
    let result = runner
        .run_point(&spec.cfg, &spec.instance, &spec.dir)
        .map_err(|source| SweepError::Point {
            point: spec.name.clone(),
            dir: spec.dir.clone(),
            source,
        })?;
    let run = RunDir {
        dir: spec.dir.clone(),
    };
    let trace = read_trace(&run.timeseries_csv())?;
    let s = &result.summary;
    let stability = classify(&trace, s.grasp_lost, &spec.criteria);
    let steady = &s.max_abs_error_last_second_of_each_step_deg;
    let max_steady_error_deg = if steady.is_empty() || steady.iter().any(Option::is_none) {
        None
    } else {
        steady.iter().flatten().copied().reduce(f64::max)
    };
    let metrics = PointMetrics {
        controller: spec.kind.as_str().to_string(),
        delay_ms: spec.delay_ms,
        jitter_ms: spec.cfg.vision.resolved().jitter_ms,
        rms_error_deg: s.rms_error_deg,
        max_steady_error_deg,
        settling_time_s: settling_time_s(&trace, &spec.criteria.step),
        overshoot_deg: overshoot_deg(&trace, &spec.criteria.step),
        stable: stability.stable,
        stability,
        dir: spec.dir.clone(),
    };
    write_json(
        &spec.dir.join("sweep_point.json"),
        &serde_json::json!({
            "point": metrics,
            "criteria": spec.criteria,
            "stability_definition": STABILITY_DEFINITION,
        }),
    )?;
    Ok(metrics)
}

fn write_json(path: &Path, value: &serde_json::Value) -> std::io::Result<()> {
    let mut text = serde_json::to_string_pretty(value).map_err(std::io::Error::other)?;
    text.push('\n');
    write_text(path, &text)
}

/// Writes `text` to `path`, saying which file could not be written.
fn write_text(path: &Path, text: &str) -> std::io::Result<()> {
    crate::files::write_new(path, text.as_bytes())
}

/// A study's table: `header`, then one line per row, written by the `csv`
/// crate from each row's serde fields: numbers as their shortest
/// round-trip decimal (`ryu`: `250.0`, `1e-7`), `true`/`false`, an empty
/// field for `None`, and quotes where a field needs them. The header is
/// given rather than taken from the first row so that a table without
/// rows still has it; [`table_header_of`] checks the two agree.
pub(crate) fn csv_table<R: Serialize>(header: &str, rows: impl IntoIterator<Item = R>) -> String {
    let mut table = csv::WriterBuilder::new()
        .has_headers(false)
        .from_writer(Vec::new());
    let written = table
        .write_record(header.split(','))
        .and_then(|()| rows.into_iter().try_for_each(|row| table.serialize(row)));
    // Into memory, of rows of plain fields (the unit tests serialize every
    // row type): nothing here can fail but a programming error.
    written.expect("a study table row is a flat record of numbers, text and flags");
    let bytes = table
        .into_inner()
        .expect("flushing a table held in memory cannot fail");
    String::from_utf8(bytes).expect("a table of UTF-8 fields is UTF-8")
}

/// The header the `csv` crate derives from a row's field names: the
/// tables' header constants are checked against it.
#[cfg(test)]
pub(crate) fn table_header_of<R: Serialize>(row: R) -> String {
    let mut table = csv::Writer::from_writer(Vec::new());
    table.serialize(row).unwrap();
    let text = String::from_utf8(table.into_inner().unwrap()).unwrap();
    text.lines().next().unwrap().to_string()
}

/// A row of `sweep.csv`: [`PointMetrics`] without the verdict's grounds
/// and the point's directory.
#[derive(Serialize)]
struct SweepCsvRow<'a> {
    controller: &'a str,
    delay_ms: f64,
    jitter_ms: f64,
    rms_error_deg: Option<f64>,
    max_steady_error_deg: Option<f64>,
    settling_time_s: Option<f64>,
    overshoot_deg: Option<f64>,
    stable: bool,
}

impl<'a> From<&'a PointMetrics> for SweepCsvRow<'a> {
    fn from(p: &'a PointMetrics) -> Self {
        SweepCsvRow {
            controller: &p.controller,
            delay_ms: p.delay_ms,
            jitter_ms: p.jitter_ms,
            rms_error_deg: p.rms_error_deg,
            max_steady_error_deg: p.max_steady_error_deg,
            settling_time_s: p.settling_time_s,
            overshoot_deg: p.overshoot_deg,
            stable: p.stable,
        }
    }
}

/// `sweep.csv`: [`SWEEP_CSV_HEADER`] and one row per point ([`csv_table`]:
/// an empty field where a measure has no value, a run that never settled
/// or stopped before its last second).
pub fn sweep_csv(points: &[PointMetrics]) -> String {
    csv_table(SWEEP_CSV_HEADER, points.iter().map(SweepCsvRow::from))
}

#[cfg(test)]
mod table_tests {
    use super::jitter::{JitterController, JitterPoint, JITTER_CSV_HEADER};
    use super::*;

    fn point(controller: &str, delay_ms: f64, settling_time_s: Option<f64>) -> PointMetrics {
        PointMetrics {
            controller: controller.into(),
            delay_ms,
            jitter_ms: 0.0,
            rms_error_deg: Some(0.125),
            max_steady_error_deg: Some(1e-7),
            settling_time_s,
            overshoot_deg: None,
            stable: settling_time_s.is_some(),
            stability: Stability {
                stable: settling_time_s.is_some(),
                grasp_held: true,
                bounded: true,
                decays: settling_time_s.is_some(),
                max_abs_error_deg: Some(3.0),
                window_peaks_deg: vec![3.0, 1.0],
                decay_rate_per_s: None,
                reason: "made up for the table".into(),
            },
            dir: PathBuf::from("points/x"),
        }
    }

    /// Reads a table back with the `csv` crate: the header and every
    /// row's fields.
    fn read_back(text: &str) -> (Vec<String>, Vec<Vec<String>>) {
        let mut table = csv::Reader::from_reader(text.as_bytes());
        let header = table.headers().unwrap().iter().map(String::from).collect();
        let rows = table
            .records()
            .map(|r| r.unwrap().iter().map(String::from).collect())
            .collect();
        (header, rows)
    }

    #[test]
    fn every_header_constant_is_its_row_types_field_names() {
        let p = point("stp", 250.0, Some(4.5));
        assert_eq!(table_header_of(SweepCsvRow::from(&p)), SWEEP_CSV_HEADER);
        let cost = super::cost::CostPoint {
            controller: "stp".into(),
            frame_rate_hz: 1000.0,
            latency_ms: 0.0,
            jitter_ms: 0.0,
            measured_mse_deg2: None,
            linear_mse_deg2: None,
            linear_to_measured: None,
            stable: true,
        };
        assert_eq!(table_header_of(&cost), super::cost::COST_CSV_HEADER);
        let jitter = JitterController {
            controller: "integral".into(),
            loop_gain_per_s: 1.0,
            constant_critical_delay_ms: None,
            predicted_critical_delay_ms: 1500.0,
            points: vec![JitterPoint {
                latency_ms: 1000.0,
                iid_uniform_jitter_ms: 5000.0,
                iid_capped: true,
                worst_case_jitter_ms: Some(312.5),
                small_gain_bound_ms: 100.0,
                predicted_worst_case_jitter_ms: 500.0,
                constant_margin_jitter_ms: 570.0,
                linear_adversary_jitter_ms: None,
                iid_brackets_ms: vec![[Some(5000.0), None]],
                worst_case_bracket_ms: [Some(300.0), Some(312.5)],
            }],
        };
        let text = jitter::jitter_csv(&[jitter]);
        assert_eq!(
            text,
            format!("{JITTER_CSV_HEADER}\nintegral,1000.0,5000.0,true,312.5,,100.0,500.0,570.0\n")
        );
    }

    #[test]
    fn a_sweep_table_reads_back_to_its_points() {
        // A name with a comma is quoted, not split; a measure without a
        // value is an empty field; numbers read back to the same f64.
        let points = [point("stp", 250.0, Some(4.5)), point("a,b", 1e4, None)];
        let (header, rows) = read_back(&sweep_csv(&points));
        assert_eq!(header.join(","), SWEEP_CSV_HEADER);
        assert_eq!(rows.len(), 2);
        assert_eq!(
            rows[0],
            ["stp", "250.0", "0.0", "0.125", "1e-7", "4.5", "", "true"]
        );
        assert_eq!(rows[1][0], "a,b");
        assert_eq!(rows[1][1].parse::<f64>().unwrap(), 1e4);
        assert_eq!(rows[1][5], "");
        assert_eq!(rows[1][7], "false");
    }

    #[test]
    fn a_table_without_rows_still_has_its_header() {
        assert_eq!(sweep_csv(&[]), format!("{SWEEP_CSV_HEADER}\n"));
        assert_eq!(
            super::cost::cost_csv(&[]),
            format!("{}\n", super::cost::COST_CSV_HEADER)
        );
    }
}
