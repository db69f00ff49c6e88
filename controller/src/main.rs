//! The controller process of the hand stack, started by `supervisor run`:
//! the configured controller (`hand_stack::closed_loop::ControllerSim`,
//! over the control laws of `control-laws`) behind the bus; [`run`] is its
//! loop. The protocol with the supervisor is `hand_stack::child`'s.

mod run;

use clap::Parser;
use hand_stack::alloc::CountingAllocator;
use hand_stack::child::{child_main, ChildArgs};

/// Counts allocations, so the `DONE` report can show that the cycles
/// allocate nothing after start-up.
#[global_allocator]
static ALLOC: CountingAllocator = CountingAllocator;

fn main() -> std::process::ExitCode {
    let args = ChildArgs::parse();
    child_main("controller", &args, run::run)
}
