//! `supervisor simulate`.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Args;
use supervisor::simulate::{simulate, SimError};

use super::{load_config, ControllerArg, Overrides, REFUSED};

/// The arguments of `supervisor simulate`.
#[derive(Args)]
pub struct SimulateArgs {
    /// Output directory (created if missing).
    #[arg(long, value_name = "DIR")]
    out: PathBuf,
    /// Simulated seconds [default: the configuration's, 21].
    #[arg(long, value_name = "SECONDS")]
    duration: Option<f64>,
    /// Which controller runs [default: the configuration's, stp].
    #[arg(long, value_enum)]
    controller: Option<ControllerArg>,
    /// The stack's TOML configuration; without it, the paper's experiment.
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
}

/// Runs the closed loop in this process and says how it went: 0 a complete
/// run, 1 a run that stopped early or could not be written, 2 refused.
pub fn handle(args: SimulateArgs) -> ExitCode {
    let overrides = Overrides {
        duration_s: args.duration,
        controller: args.controller,
        instance: None,
    };
    let cfg = match load_config(args.config.as_deref(), overrides) {
        Ok(c) => c,
        Err(code) => return code,
    };
    let report = match simulate(&cfg, &args.out) {
        Ok(r) => r,
        Err(e) => {
            eprintln!("supervisor: {e}");
            return match e {
                SimError::OutDir(_) => ExitCode::from(REFUSED),
                _ => ExitCode::FAILURE,
            };
        }
    };
    let s = &report.summary;
    println!(
        "simulated {:.3} s in {:.3} s ({:.0}x real time): final |error| {:.4} deg, min d_n {:.3} mm",
        s.simulated_s,
        s.wall_s,
        s.realtime_factor.unwrap_or(f64::NAN),
        s.final_abs_error_deg.unwrap_or(f64::NAN),
        s.min_d_n_mm.unwrap_or(f64::NAN),
    );
    println!("report: {}", report.dir.display());
    match report.stopped {
        None => ExitCode::SUCCESS,
        Some(e) => {
            eprintln!(
                "supervisor: the run stopped at {:.3} s: {e}",
                s.grasp_lost_at_s.unwrap_or(s.simulated_s)
            );
            ExitCode::FAILURE
        }
    }
}
