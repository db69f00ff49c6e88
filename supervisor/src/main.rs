//! `supervisor`: the operator's command line of the hand stack.

use std::process::ExitCode;

use clap::{Parser, Subcommand};

mod cli;

#[derive(Parser)]
#[command(version, about = "Run, simulate and measure the hand control stack")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Plant, camera and controller in one process, in simulated time, as
    /// fast as possible. Writes timeseries.csv, summary.json, fig3.svg and
    /// config.toml into DIR.
    Simulate(cli::simulate::SimulateArgs),
    /// The stack as four processes over iceoryx2: starts plant, vision-sim
    /// and controller (found beside this executable), records, stops them
    /// in order, and writes the files of `simulate` plus histograms/ into
    /// DIR. Exit code 0: complete run; 1: a process failed or the grasp was
    /// lost (the report is still written); 2: refused before starting;
    /// 128 + signal: interrupted by SIGINT/SIGTERM (the report is written).
    Run(cli::run::RunArgs),
    /// The delay-robustness study: for every (controller, vision delay)
    /// point the loop answers one 3-degree step; writes DIR/sweep.csv,
    /// DIR/sweep.svg, DIR/sweep.json, each point's report under
    /// DIR/points/ and, with --find-critical, DIR/critical.json.
    Sweep(cli::sweep::SweepArgs),
    /// Changes a running stack's camera timing from its next frame on:
    /// latency, jitter and drop probability together (the ones left out
    /// are 0). Exit code 0: applied (the acknowledgement is printed); 2:
    /// refused, out of range (the stack keeps its timing); 1: no stack of
    /// that name answered.
    Inject(cli::inject::InjectArgs),
    /// Latency and jitter benchmarks against the baselines, each case as
    /// two processes: writes bench.json, bench.md, <case>.hgrm, latency.svg
    /// and cycle.svg into DIR.
    Bench(cli::bench::BenchArgs),
    /// The fault campaign: real-time runs with a process stopped, killed,
    /// the camera lost, the CPU loaded, a second stack started; writes
    /// DIR/faults.md (the table), DIR/faults.json, DIR/faults.svg and
    /// each case's report under DIR/cases/. Exit code 0: every case kept
    /// its grasp and its limits; 1: one did not (see faults.md); 2:
    /// refused.
    Faults(cli::faults::FaultsArgs),
    /// A live view of a running stack: its processes, latency histograms
    /// (last second and since the start), θ_o and the joint errors, the
    /// camera timing and the delay headroom; keys change the camera delay
    /// (as `inject`) and quit. --once prints one snapshot. Exit code 0;
    /// 1: no stack of that name runs.
    Top(cli::top::TopArgs),
    /// Checks this machine's readiness for real-time runs: preemption
    /// model, rtprio and memlock limits, /dev/cpu_dma_latency, isolated
    /// CPUs, governor, SMT, swap, virtualisation, timer slack; for each
    /// what it found and what to change. Exit code 0: nothing blocks a
    /// real-time run; 1: something does.
    Doctor(cli::doctor::DoctorArgs),
    /// A recorded run's controller decisions made again by the controller
    /// binary, on the recorded states and estimates, compared bit for bit
    /// with the recorded commands; writes DIR2/replay.json,
    /// DIR2/commands.csv and DIR2/config.toml. Exit code 0: identical; 3:
    /// a command differs (the first one and its field are printed); 2: the
    /// recording or the arguments cannot be used; 1: the replay failed.
    Replay(cli::replay::ReplayArgs),
}

fn main() -> ExitCode {
    match Cli::parse().command {
        Command::Simulate(args) => cli::simulate::handle(args),
        Command::Run(args) => cli::run::handle(args),
        Command::Sweep(args) => cli::sweep::handle(args),
        Command::Inject(args) => cli::inject::handle(args),
        Command::Bench(args) => cli::bench::handle(args),
        Command::Faults(args) => cli::faults::handle(args),
        Command::Top(args) => cli::top::handle(args),
        Command::Doctor(args) => cli::doctor::handle(args),
        Command::Replay(args) => cli::replay::handle(args),
    }
}
