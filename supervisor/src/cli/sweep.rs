//! `supervisor sweep`.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Args;
use supervisor::sweep::{
    run_sweep, sweep_csv, InProcessRunner, LockstepRunner, SweepError, SweepOptions, SweepReport,
};

use super::{load_config, ControllerArg, Overrides, REFUSED};

/// The arguments of `supervisor sweep`.
#[derive(Args)]
pub struct SweepArgs {
    /// Output directory (created if missing).
    #[arg(long, value_name = "DIR")]
    out: PathBuf,
    /// Vision latencies to run, ms, comma-separated (e.g. 0,100,200,500,1000).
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
    #[arg(long, value_name = "MS")]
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
        base,
        quick: args.quick,
        ..Default::default()
    };
    let result = if in_process {
        run_sweep(&opts, &InProcessRunner)
    } else {
        match LockstepRunner::this_executable() {
            Ok(runner) => run_sweep(&opts, &runner),
            Err(e) => {
                eprintln!("supervisor: cannot find this executable to start the stacks: {e}");
                return ExitCode::FAILURE;
            }
        }
    };
    match result {
        Ok(report) => {
            print_report(&report);
            ExitCode::SUCCESS
        }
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
    println!(
        "{} runs of {} s in {:.1} s; report: {}",
        report.runs,
        report.duration_s,
        report.wall_s,
        report.dir.display()
    );
}
