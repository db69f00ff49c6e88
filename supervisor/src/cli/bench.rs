//! `supervisor bench`.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Args;
use supervisor::bench::{run_bench_with, BenchError, BenchOptions, RealtimeStack};

use super::{load_config, Overrides, REFUSED};

/// The arguments of `supervisor bench`.
#[derive(Args)]
pub struct BenchArgs {
    /// Output directory (created if missing).
    #[arg(long, value_name = "DIR")]
    out: PathBuf,
    /// Short run: 2 s of cycles, short warm-up, 2000 samples unless --samples.
    #[arg(long)]
    quick: bool,
    /// Recorded round trips per transport case [default: 100000, 2000 with --quick].
    #[arg(long, value_name = "N")]
    samples: Option<u64>,
    /// The configuration of the stack case (its [realtime] wait strategy,
    /// priorities, pinning, and the PM QoS request every case runs under);
    /// without it, the paper's experiment.
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
}

/// Runs the benchmarks and names the report: 0 done (missed targets are
/// warnings), 2 refused, 1 a case failed.
pub fn handle(args: BenchArgs) -> ExitCode {
    let mut opts = BenchOptions::new(args.out, args.quick);
    if let Some(n) = args.samples {
        opts.samples = n;
    }
    // Case 3: the whole stack in real time, with the given configuration
    // (default: the paper's experiment, wait strategy `block`).
    let config = match load_config(args.config.as_deref(), Overrides::default()) {
        Ok(c) => c,
        Err(code) => return code,
    };
    // The bench runs every case under the stack's PM QoS set-up.
    opts.cpu_dma_latency_us = config
        .realtime
        .hold_cpu_dma_latency
        .then_some(config.realtime.cpu_dma_latency_us);
    opts.timer_slack_ns = config.realtime.timer_slack();
    let mut stack = RealtimeStack::new(config);
    match run_bench_with(&opts, Some(&mut stack)) {
        Ok(report) => {
            for t in report.targets.iter().filter(|t| t.met == Some(false)) {
                eprintln!(
                    "supervisor: bench target missed: {} = {:.3} (limit {:.3})",
                    t.what,
                    t.value.unwrap_or(f64::NAN),
                    t.limit
                );
            }
            println!("{}", opts.out.join("bench.md").display());
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("supervisor: bench: {e}");
            // Refused options: nothing ran.
            if matches!(e, BenchError::Options(_)) {
                ExitCode::from(REFUSED)
            } else {
                ExitCode::FAILURE
            }
        }
    }
}
