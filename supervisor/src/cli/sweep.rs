//! `supervisor sweep`.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Args;
use supervisor::sweep::cost::{cost_csv, run_cost};
use supervisor::sweep::jitter::{jitter_csv, run_jitter_margin, JitterReport};
use supervisor::sweep::{
    run_sweep, sweep_csv, InProcessRunner, LockstepRunner, PointRunner, SweepError, SweepOptions,
    SweepReport,
};

use super::{load_config, ControllerArg, Overrides, REFUSED};

/// The arguments of `supervisor sweep`.
#[derive(Args)]
pub struct SweepArgs {
    /// Output directory (created if missing).
    #[arg(long, value_name = "DIR")]
    out: PathBuf,
    /// Vision latencies to run, ms, comma-separated (e.g. 0,100,200,500,1000);
    /// with --jitter-margin, the constant latencies L to add jitter to.
    #[arg(
        long,
        value_name = "LIST",
        value_delimiter = ',',
        required_unless_present = "find_critical"
    )]
    delays_ms: Vec<f64>,
    /// Controllers to run at every delay, comma-separated.
    #[arg(
        long,
        value_enum,
        value_delimiter = ',',
        default_value = "stp,integral"
    )]
    controllers: Vec<ControllerArg>,
    /// Latency jitter for every point, ms [default: the configuration's, 0].
    #[arg(long, value_name = "MS", conflicts_with = "jitter_margin")]
    jitter_ms: Option<f64>,
    /// Simulated seconds per run [default: 60, or 30 with --quick].
    #[arg(long, value_name = "SECONDS")]
    duration: Option<f64>,
    /// Points run at once, each as its own stack instance [default: the number of cores].
    #[arg(long, value_name = "N")]
    jobs: Option<usize>,
    /// Bisect each controller's critical delay to 2% into DIR/critical.json.
    #[arg(long)]
    find_critical: bool,
    /// Instead of the sweep: at each latency L of --delays-ms, bisect the largest
    /// jitter J with delays in [L, L+J] drawn i.i.d. uniform (per seed) and the
    /// smallest J an adversarial camera destabilises, beside linear theory, into
    /// DIR/jitter.json, jitter.csv and jitter.svg (the constant critical delay is
    /// bisected first, as --find-critical does).
    #[arg(long, conflicts_with = "find_critical")]
    jitter_margin: bool,
    /// Instead of the sweep: the mean squared error after the step, measured and
    /// from the linear loop with the same camera, at every latency of --delays-ms
    /// and jitter of --cost-jitters-ms, into DIR/cost.json and cost.csv.
    #[arg(long, conflicts_with_all = ["find_critical", "jitter_margin", "jitter_ms"])]
    cost: bool,
    /// The jitters of --cost, ms, comma-separated (e.g. 0,250,500).
    #[arg(long, value_name = "LIST", value_delimiter = ',', requires = "cost")]
    cost_jitters_ms: Vec<f64>,
    /// Seeds of the i.i.d. delays per latency with --jitter-margin.
    #[arg(long, value_name = "N", default_value_t = supervisor::sweep::jitter::DEFAULT_IID_SEEDS, requires = "jitter_margin")]
    jitter_seeds: usize,
    /// Shorter runs (30 s), for smoke tests; verdicts near the boundary see half as far.
    #[arg(long)]
    quick: bool,
    /// Run each point inside this process instead of as the three-process
    /// stack in lockstep: the same numbers bit for bit, about 5x faster.
    #[arg(long)]
    in_process: bool,
    /// The stack's TOML configuration for everything not swept; without it, the paper's.
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
}

/// Runs the study and prints its table and verdicts: 0 done, 2 refused, 1
/// failed.
pub fn handle(args: SweepArgs) -> ExitCode {
    let base = match load_config(args.config.as_deref(), Overrides::default()) {
        Ok(c) => c,
        Err(code) => return code,
    };
    let in_process = args.in_process;
    let opts = SweepOptions {
        out: args.out,
        delays_ms: args.delays_ms,
        controllers: args.controllers.into_iter().map(Into::into).collect(),
        jitter_ms: args.jitter_ms,
        duration_s: args.duration,
        jobs: args.jobs,
        find_critical: args.find_critical,
        jitter_margin: args.jitter_margin,
        iid_seeds: args.jitter_seeds,
        cost: args.cost,
        cost_jitters_ms: args.cost_jitters_ms,
        base,
        quick: args.quick,
        ..Default::default()
    };
    let lockstep;
    let runner: &dyn PointRunner = if in_process {
        &InProcessRunner
    } else {
        match LockstepRunner::this_executable() {
            Ok(r) => {
                lockstep = r;
                &lockstep
            }
            Err(e) => {
                eprintln!("supervisor: cannot find this executable to start the stacks: {e}");
                return ExitCode::FAILURE;
            }
        }
    };
    let result = if opts.cost {
        run_cost(&opts, runner).map(|r| {
            print!("{}", cost_csv(&r.points));
            println!(
                "{} runs in {:.1} s; report: {}",
                r.runs,
                r.wall_s,
                r.dir.display()
            );
        })
    } else if opts.jitter_margin {
        run_jitter_margin(&opts, runner).map(|r| print_jitter_report(&r))
    } else {
        run_sweep(&opts, runner).map(|r| print_report(&r))
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("supervisor: {e}");
            // Refused options or configuration: nothing ran.
            if matches!(e, SweepError::Options(_) | SweepError::Config { .. }) {
                ExitCode::from(REFUSED)
            } else {
                ExitCode::FAILURE
            }
        }
    }
}

/// The table of points, each controller's critical delay, and where the
/// report is.
fn print_report(report: &SweepReport) {
    print!("{}", sweep_csv(&report.points));
    let ms = |d: Option<f64>| d.map_or("none".to_string(), |d| d.to_string());
    for c in &report.critical {
        println!(
            "{}: critical delay {} ms (stable at {} ms; {} runs), linear theory {:.1} ms, measured/predicted {}",
            c.controller,
            ms(c.measured_critical_delay_ms),
            ms(c.search.bracket_ms[0]),
            c.search.runs,
            c.predicted_critical_delay_ms,
            c.ratio_measured_to_predicted
                .map_or("-".into(), |r| format!("{r:.3}")),
        );
    }
    print_runs_footer(report.runs, report.duration_s, report.wall_s, &report.dir);
}

/// The jitter margins' table, each controller's constant critical delay,
/// and where the report is.
fn print_jitter_report(report: &JitterReport) {
    print!("{}", jitter_csv(&report.controllers));
    for c in &report.controllers {
        println!(
            "{}: K = {:.4} 1/s, constant critical delay {} ms (linear theory {:.1} ms)",
            c.controller,
            c.loop_gain_per_s,
            c.constant_critical_delay_ms
                .map_or("none".to_string(), |d| d.to_string()),
            c.predicted_critical_delay_ms,
        );
    }
    print_runs_footer(report.runs, report.duration_s, report.wall_s, &report.dir);
}

/// The last line of a study: how many runs, how long, and where the report is.
fn print_runs_footer(runs: usize, duration_s: f64, wall_s: f64, dir: &std::path::Path) {
    println!(
        "{runs} runs of {duration_s} s in {wall_s:.1} s; report: {}",
        dir.display()
    );
}
