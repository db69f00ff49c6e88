//! The vision process of the hand stack, started by `supervisor run`: the
//! simulated camera (`hand_stack::camera::Camera`, over the delay line,
//! renderer and estimator of `camera-model`) behind the bus, with live
//! timing changes; [`run`] is its loop. The protocol with the supervisor
//! is `hand_stack::child`'s.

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
    child_main("vision-sim", &args, run::run)
}
