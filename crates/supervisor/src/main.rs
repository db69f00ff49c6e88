//! `supervisor`: the operator's command line of the hand stack.

use clap::{Parser, Subcommand, ValueEnum};
use std::path::PathBuf;
use std::process::ExitCode;
use supervisor::config::{ConfigError, ControllerKind, StackConfig};
use supervisor::simulate::simulate;

#[derive(Parser)]
#[command(version, about = "Run, simulate and measure the hand control stack")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Clone, Copy, ValueEnum)]
enum ControllerArg {
    /// The STP controller, Eqs. (8)-(10).
    Stp,
    /// The encoderless integral controller, Eq. (12).
    Integral,
}

impl From<ControllerArg> for ControllerKind {
    fn from(c: ControllerArg) -> Self {
        match c {
            ControllerArg::Stp => ControllerKind::Stp,
            ControllerArg::Integral => ControllerKind::Integral,
        }
    }
}

#[derive(Subcommand)]
enum Command {
    /// Plant, camera and controller in one process, in simulated time, as
    /// fast as possible. Writes timeseries.csv, summary.json, fig3.svg and
    /// config.toml into DIR.
    Simulate {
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
    },
}

/// Loads the configuration, applies the command-line overrides and
/// validates the result, so an override is checked like a file value.
fn load_config(
    path: Option<&std::path::Path>,
    duration: Option<f64>,
    controller: Option<ControllerArg>,
) -> Result<StackConfig, ConfigError> {
    let mut cfg = StackConfig::load(path)?;
    if let Some(d) = duration {
        cfg.supervisor.duration_s = d;
    }
    if let Some(c) = controller {
        cfg.controller.kind = c.into();
    }
    cfg.validate()?;
    Ok(cfg)
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match cli.command {
        Command::Simulate {
            out,
            duration,
            controller,
            config,
        } => {
            let cfg = match load_config(config.as_deref(), duration, controller) {
                Ok(c) => c,
                Err(e) => {
                    eprintln!("supervisor: {e}");
                    return ExitCode::from(ConfigError::EXIT_CODE as u8);
                }
            };
            match simulate(&cfg, &out) {
                Ok(report) => {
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
                Err(e) => {
                    eprintln!("supervisor: {e}");
                    ExitCode::FAILURE
                }
            }
        }
    }
}
