//! The plant process of the hand stack. Started by `supervisor run`; see
//! `supervisor::procs` for its protocol and `supervisor::procs::plant`
//! for its loop.

use clap::Parser;
use supervisor::procs::{self, alloc::CountingAllocator, ChildArgs};

/// Counts allocations, so the `DONE` report can show that the cycles
/// allocate nothing after start-up.
#[global_allocator]
static ALLOC: CountingAllocator = CountingAllocator;

fn main() -> std::process::ExitCode {
    let args = ChildArgs::parse();
    procs::child_main("plant", &args, procs::plant::run)
}
