//! The plant process of the hand stack, started by `supervisor run`: the
//! simulated hand ([`sim`]) or the I/O to the real hand's motor drives
//! ([`canopen`]), behind the same bus topics, with the command path of
//! [`command`] in front of either. The protocol with the supervisor is
//! `hand_stack::child`'s.

mod canopen;
mod command;
mod sim;

use clap::Parser;
use hand_stack::alloc::CountingAllocator;
use hand_stack::child::{child_main, ChildArgs};
use hand_stack::config::PlantBackend;

/// Counts allocations, so the `DONE` report can show that the cycles
/// allocate nothing after start-up.
#[global_allocator]
static ALLOC: CountingAllocator = CountingAllocator;

fn main() -> std::process::ExitCode {
    let args = ChildArgs::parse();
    child_main("plant", &args, |cfg, args| match cfg.plant.backend {
        PlantBackend::Sim => sim::run(cfg, args),
        PlantBackend::Canopen => canopen::run(cfg, args),
    })
}
