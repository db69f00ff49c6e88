//! `supervisor replay`.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Args;
use supervisor::replay::{replay, verdict_line, ReplayError, ReplayOptions};

use super::REFUSED;

/// Exit code of a replay whose commands differ from the recorded ones.
pub const DIFFERS: u8 = 3;

/// The arguments of `supervisor replay`.
#[derive(Args)]
pub struct ReplayArgs {
    /// The recording: a run's `run.mcap`.
    #[arg(value_name = "DIR/run.mcap")]
    recording: PathBuf,
    /// Where `replay.json`, `commands.csv` and `config.toml` go.
    #[arg(long, value_name = "DIR2")]
    out: PathBuf,
    /// Replay with this configuration instead of the recorded one (other
    /// gains, the other controller): the same inputs, open loop.
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
}

/// Replays and says the verdict: 0 identical, 3 differs, 2 bad input, 1
/// failed.
pub fn handle(args: ReplayArgs) -> ExitCode {
    let opts = ReplayOptions {
        recording: args.recording,
        out: args.out,
        config: args.config,
    };
    match replay(&opts) {
        Ok(report) => {
            println!("supervisor: replay {}", verdict_line(&report));
            if report.identical() {
                ExitCode::SUCCESS
            } else {
                ExitCode::from(DIFFERS)
            }
        }
        Err(e @ ReplayError::BadInput(_)) => {
            eprintln!("supervisor: replay refused: {e}");
            ExitCode::from(REFUSED)
        }
        Err(e @ ReplayError::Failed(_)) => {
            eprintln!("supervisor: replay failed: {e}");
            ExitCode::FAILURE
        }
    }
}
