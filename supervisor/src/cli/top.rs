//! `supervisor top`.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use clap::Args;
use supervisor::top::app::{run_headless, run_view, TopOptions};

/// The arguments of `supervisor top`.
#[derive(Args)]
pub struct TopArgs {
    /// The running stack's instance name.
    #[arg(long, value_name = "NAME", default_value = hand_bus::DEFAULT_INSTANCE)]
    instance: String,
    /// Print one snapshot as plain text and exit.
    #[arg(long)]
    once: bool,
    /// Run the view's loop (the same polls and frames, ten a second)
    /// without a terminal, drawing off-screen, until SIGTERM: a viewer's
    /// load on the stack, as the bench attaches it.
    #[arg(long, conflicts_with = "once")]
    headless: bool,
    /// A `supervisor sweep --find-critical` directory: the headroom is
    /// taken from its measured critical delay (else the prediction π/(2K)).
    #[arg(long, value_name = "DIR")]
    study: Option<PathBuf>,
    /// Seconds to wait for the stack to appear (`run --top` starts the
    /// view before its stack).
    #[arg(long, value_name = "SECONDS", default_value_t = 1.5)]
    wait_s: f64,
}

/// Shows the stack: 0 done, 1 no such stack runs (or the view failed).
pub fn handle(args: TopArgs) -> ExitCode {
    hand_stack::signals::install_stop_handlers();
    let wait = Duration::from_secs_f64(args.wait_s.clamp(0.0, 3600.0));
    let result = if args.once {
        supervisor::top::once(&args.instance, args.study.as_deref(), wait).map(|text| {
            print!("{text}");
        })
    } else {
        let opts = TopOptions {
            instance: args.instance,
            study: args.study,
            wait,
        };
        if args.headless {
            run_headless(opts)
        } else {
            run_view(opts)
        }
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(why) => {
            eprintln!("supervisor: {why}");
            ExitCode::FAILURE
        }
    }
}
