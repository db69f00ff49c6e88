//! `supervisor faults`.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Args;
use supervisor::campaign::judge::CaseResult;
use supervisor::campaign::{run_campaign, CampaignError, CampaignOptions};

use super::{load_config, ControllerArg, Overrides, REFUSED};

/// The arguments of `supervisor faults`.
#[derive(Args)]
pub struct FaultsArgs {
    /// Output directory (created if missing).
    #[arg(long, value_name = "DIR")]
    out: PathBuf,
    /// One point (1.5 s) and one duration of each fault, 6 s runs: about
    /// a minute instead of a quarter of an hour.
    #[arg(long)]
    quick: bool,
    /// Which controller runs [default: the configuration's, stp].
    #[arg(long, value_enum)]
    controller: Option<ControllerArg>,
    /// The stack instance the cases run on [default: the configuration's
    /// with `-faults` appended, so that a stack of yours keeps running].
    #[arg(long, value_name = "NAME")]
    instance: Option<String>,
    /// The stack's TOML configuration the cases start from (its
    /// `[[faults]]` are replaced by each case's); without it, the paper's.
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
}

/// Runs the campaign, one line per case as it ends, then the table's
/// place: 0 every case passed, 1 one did not, 2 refused.
pub fn handle(args: FaultsArgs) -> ExitCode {
    let overrides = Overrides {
        controller: args.controller,
        instance: args.instance.clone(),
        ..Default::default()
    };
    let mut base = match load_config(args.config.as_deref(), overrides) {
        Ok(c) => c,
        Err(code) => return code,
    };
    if args.instance.is_none() {
        base.supervisor.instance = format!("{}-faults", base.instance());
    }
    let exe = match std::env::current_exe() {
        Ok(e) => e,
        Err(e) => {
            eprintln!("supervisor: cannot find this executable to run the cases: {e}");
            return ExitCode::FAILURE;
        }
    };
    let opts = CampaignOptions {
        out: args.out,
        base,
        quick: args.quick,
        exe,
    };
    match run_campaign(&opts, print_case) {
        Ok(report) => {
            println!("table: {}", report.markdown.display());
            if report.passed() {
                ExitCode::SUCCESS
            } else {
                ExitCode::FAILURE
            }
        }
        Err(e) => {
            eprintln!("supervisor: {e}");
            if matches!(e, CampaignError::Refused(_)) {
                ExitCode::from(REFUSED)
            } else {
                ExitCode::FAILURE
            }
        }
    }
}

/// One line per case: its place in the campaign, what it kept, its verdict.
fn print_case(done: usize, total: usize, r: &CaseResult) {
    let moved = r.max_move_during_fault_deg.map_or(String::new(), |m| {
        format!(", θ_o moved {m:.3}° during the fault")
    });
    let verdict = if r.passed() {
        "pass".to_string()
    } else {
        format!("FAIL: {}", r.failures.join("; "))
    };
    println!(
        "[{done}/{total}] {}: grasp {}{moved}, longest hold {:.0} ms, {} restarts, {} rows lost: {verdict}",
        r.name,
        if r.grasp_kept { "kept" } else { "LOST" },
        r.longest_hold_ms,
        r.restarts.len(),
        r.rows_lost,
    );
}
