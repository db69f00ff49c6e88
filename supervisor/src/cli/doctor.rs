//! `supervisor doctor`.

use std::process::ExitCode;

use clap::Args;
use supervisor::doctor::diagnose_this_machine;

/// The arguments of `supervisor doctor`.
#[derive(Args)]
pub struct DoctorArgs {
    /// Print the findings as JSON (`findings`: check, verdict, found,
    /// change; `ready`; `verdict`) instead of the table.
    #[arg(long)]
    json: bool,
}

/// Checks this machine: 0 when nothing blocks a real-time run, 1 otherwise.
pub fn handle(args: DoctorArgs) -> ExitCode {
    let d = diagnose_this_machine();
    if args.json {
        let v = serde_json::json!({
            "findings": d.findings,
            "ready": d.ready(),
            "verdict": d.one_line(),
        });
        println!("{v:#}");
    } else {
        print!("{}", d.render());
    }
    if d.ready() {
        ExitCode::SUCCESS
    } else {
        ExitCode::FAILURE
    }
}
