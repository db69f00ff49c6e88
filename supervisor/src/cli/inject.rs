//! `supervisor inject`.

use std::process::ExitCode;

use clap::Args;
use supervisor::inject::{inject, margin_warning, timing_text, InjectOptions, InjectOutcome};

use super::REFUSED;

/// The arguments of `supervisor inject`.
#[derive(Args)]
pub struct InjectArgs {
    /// The running stack's instance name.
    #[arg(long, value_name = "NAME", default_value = hand_bus::DEFAULT_INSTANCE)]
    instance: String,
    /// New latency, ms.
    #[arg(long, value_name = "MS", allow_negative_numbers = true)]
    delay_ms: f64,
    /// New jitter, ms.
    #[arg(
        long,
        value_name = "MS",
        default_value_t = 0.0,
        allow_negative_numbers = true
    )]
    jitter_ms: f64,
    /// New probability of dropping a frame, 0 to 1.
    #[arg(
        long = "drop",
        value_name = "P",
        default_value_t = 0.0,
        allow_negative_numbers = true
    )]
    drop_probability: f64,
}

/// Sends the change and says what the stack answered: 0 applied, 2
/// refused, 1 no answer.
pub fn handle(args: InjectArgs) -> ExitCode {
    let opts = InjectOptions {
        instance: args.instance,
        delay_ms: args.delay_ms,
        jitter_ms: args.jitter_ms,
        drop_probability: args.drop_probability,
    };
    match inject(&opts) {
        Ok(InjectOutcome::Accepted(r)) => {
            println!(
                "supervisor: stack {} accepted: {} from its next frame",
                opts.instance,
                timing_text(&r)
            );
            if let Some(w) = margin_warning(opts.delay_ms, &r) {
                eprintln!("supervisor: warning: {w}");
            }
            ExitCode::SUCCESS
        }
        Ok(InjectOutcome::Refused(r, why)) => {
            eprintln!(
                "supervisor: stack {} refused the change: {why}; it keeps {}",
                opts.instance,
                timing_text(&r)
            );
            ExitCode::from(REFUSED)
        }
        Ok(InjectOutcome::NoStack(why)) => {
            eprintln!("supervisor: {why}");
            ExitCode::FAILURE
        }
        Err(e @ hand_bus::BusError::InvalidInstance { .. }) => {
            eprintln!("supervisor: {e}");
            ExitCode::from(REFUSED)
        }
        Err(e) => {
            eprintln!("supervisor: inject: {e}");
            ExitCode::FAILURE
        }
    }
}
