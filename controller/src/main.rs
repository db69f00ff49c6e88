//! The controller process of the hand stack, started by `supervisor run`:
//! the configured controller (`hand_stack::closed_loop::ControllerSim`,
//! over the control laws of `control-laws`) behind the bus; [`run`] is its
//! loop. The protocol with the supervisor is `hand_stack::child`'s.
//! `supervisor replay` starts it with `--replay` ([`replay`]).

mod cycle;
mod replay;
mod run;

use clap::Parser;
use hand_stack::alloc::CountingAllocator;
use hand_stack::child::{child_main, ChildArgs};
use hand_stack::config::Mode;

/// Counts allocations, so the `DONE` report can show that the cycles
/// allocate nothing after start-up.
#[global_allocator]
static ALLOC: CountingAllocator = CountingAllocator;

/// The children's command line, and the controller's replay mode.
#[derive(Debug, clap::Parser)]
struct Args {
    #[command(flatten)]
    child: ChildArgs,
    /// Make the real-time decisions again on the states and estimates
    /// `supervisor replay` presents (with `--mode lockstep`: no real-time
    /// set-up, nothing waits on a clock).
    #[arg(long)]
    replay: bool,
}

fn main() -> std::process::ExitCode {
    let args = Args::parse();
    if args.replay && args.child.mode != Mode::Lockstep {
        eprintln!("controller: --replay runs with --mode lockstep (it waits on no clock)");
        return std::process::ExitCode::from(hand_stack::child::EXIT_BAD_CONFIG);
    }
    child_main("controller", &args.child, |cfg, child| {
        run::run(cfg, child, args.replay)
    })
}
