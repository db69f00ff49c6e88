//! `supervisor`: the operator's command line of the hand stack.

use clap::{Parser, Subcommand, ValueEnum};
use hand_stack::config::Mode;
use hand_stack::config::{ConfigError, ControllerKind, StackConfig};
use std::path::PathBuf;
use std::process::ExitCode;
use supervisor::run::{run, RunError, RunOptions};
use supervisor::simulate::simulate;

#[derive(Parser)]
#[command(version, about = "Run, simulate and measure the hand control stack")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Clone, Copy, ValueEnum)]
enum ControllerArg {
    /// The STP controller, Eqs. (8)-(10).
    Stp,
    /// The encoderless integral controller, Eq. (12).
    Integral,
}

impl From<ControllerArg> for ControllerKind {
    fn from(c: ControllerArg) -> Self {
        match c {
            ControllerArg::Stp => ControllerKind::Stp,
            ControllerArg::Integral => ControllerKind::Integral,
        }
    }
}

#[derive(Subcommand)]
enum Command {
    /// Plant, camera and controller in one process, in simulated time, as
    /// fast as possible. Writes timeseries.csv, summary.json, fig3.svg and
    /// config.toml into DIR.
    Simulate {
        /// Output directory (created if missing).
        #[arg(long, value_name = "DIR")]
        out: PathBuf,
        /// Simulated seconds [default: the configuration's, 21].
        #[arg(long, value_name = "SECONDS")]
        duration: Option<f64>,
        /// Which controller runs [default: the configuration's, stp].
        #[arg(long, value_enum)]
        controller: Option<ControllerArg>,
        /// The stack's TOML configuration; without it, the paper's experiment.
        #[arg(long, value_name = "FILE")]
        config: Option<PathBuf>,
    },
    /// The stack as four processes over iceoryx2: starts plant, vision-sim
    /// and controller (found beside this executable), records, stops them
    /// in order, and writes the files of `simulate` plus histograms/ into
    /// DIR. Exit code 0: complete run; 1: a process failed or the grasp was
    /// lost (the report is still written); 2: refused before starting;
    /// 128 + signal: interrupted by SIGINT/SIGTERM (the report is written).
    Run {
        /// Output directory (created if missing).
        #[arg(long, value_name = "DIR")]
        out: PathBuf,
        /// Seconds: simulated in lockstep, wall-clock in real time
        /// [default: the configuration's, 21].
        #[arg(long, value_name = "SECONDS")]
        duration: Option<f64>,
        /// Real time (each process on its own clock) or lockstep (the
        /// plant is the clock master; bit-identical to `simulate`).
        #[arg(long, value_enum, default_value = "realtime")]
        mode: Mode,
        /// The stack's TOML configuration; without it, the paper's experiment.
        #[arg(long, value_name = "FILE")]
        config: Option<PathBuf>,
        /// Prefix of every service name [default: the configuration's, hand];
        /// two stacks with different instances never see each other.
        #[arg(long, value_name = "NAME")]
        instance: Option<String>,
        /// Which controller runs [default: the configuration's, stp].
        #[arg(long, value_enum)]
        controller: Option<ControllerArg>,
        #[command(flatten)]
        drives: DriveArgs,
    },
    /// The delay-robustness study: for every (controller, vision delay)
    /// point the loop answers one 3-degree step; writes DIR/sweep.csv,
    /// DIR/sweep.svg, DIR/sweep.json, each point's report under
    /// DIR/points/ and, with --find-critical, DIR/critical.json.
    Sweep {
        /// Output directory (created if missing).
        #[arg(long, value_name = "DIR")]
        out: PathBuf,
        /// Vision latencies to run, ms, comma-separated (e.g. 0,100,200,500,1000).
        #[arg(
            long,
            value_name = "LIST",
            value_delimiter = ',',
            required_unless_present = "find_critical"
        )]
        delays_ms: Vec<f64>,
        /// Controllers to run at every delay, comma-separated.
        #[arg(
            long,
            value_enum,
            value_delimiter = ',',
            default_value = "stp,integral"
        )]
        controllers: Vec<ControllerArg>,
        /// Latency jitter for every point, ms [default: the configuration's, 0].
        #[arg(long, value_name = "MS")]
        jitter_ms: Option<f64>,
        /// Simulated seconds per run [default: 60, or 30 with --quick].
        #[arg(long, value_name = "SECONDS")]
        duration: Option<f64>,
        /// Points run at once, each as its own stack instance [default: the number of cores].
        #[arg(long, value_name = "N")]
        jobs: Option<usize>,
        /// Bisect each controller's critical delay to 2% into DIR/critical.json.
        #[arg(long)]
        find_critical: bool,
        /// Shorter runs (30 s), for smoke tests; verdicts near the boundary see half as far.
        #[arg(long)]
        quick: bool,
        /// Run each point inside this process instead of as the three-process
        /// stack in lockstep: the same numbers bit for bit, about 5x faster.
        #[arg(long)]
        in_process: bool,
        /// The stack's TOML configuration for everything not swept; without it, the paper's.
        #[arg(long, value_name = "FILE")]
        config: Option<PathBuf>,
    },
    /// Changes a running stack's camera timing from its next frame on:
    /// latency, jitter and drop probability together (the ones left out
    /// are 0). Exit code 0: applied (the acknowledgement is printed); 2:
    /// refused, out of range (the stack keeps its timing); 1: no stack of
    /// that name answered.
    Inject {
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
    },
    /// Latency and jitter benchmarks against the baselines, each case as
    /// two processes: writes bench.json, bench.md, <case>.hgrm, latency.svg
    /// and cycle.svg into DIR.
    Bench {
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
        /// priorities and pinning); without it, the paper's experiment.
        #[arg(long, value_name = "FILE")]
        config: Option<PathBuf>,
    },
}

/// `supervisor bench`.
fn bench_command(
    out: PathBuf,
    quick: bool,
    samples: Option<u64>,
    config: Option<PathBuf>,
) -> ExitCode {
    let mut opts = supervisor::bench::BenchOptions::new(out, quick);
    if let Some(n) = samples {
        opts.samples = n;
    }
    // Case 3: the whole stack in real time, with the given configuration
    // (default: the paper's experiment, wait strategy `block`).
    let config = match StackConfig::load(config.as_deref()) {
        Ok(c) => c,
        Err(e) => {
            eprintln!("supervisor: {e}");
            return ExitCode::from(ConfigError::EXIT_CODE as u8);
        }
    };
    let mut stack = supervisor::bench::RealtimeStack::new(config);
    match supervisor::bench::run_bench_with(&opts, Some(&mut stack)) {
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
            if matches!(e, supervisor::bench::BenchError::Options(_)) {
                ExitCode::from(ConfigError::EXIT_CODE as u8)
            } else {
                ExitCode::FAILURE
            }
        }
    }
}

/// `supervisor inject`.
fn inject_command(opts: supervisor::inject::InjectOptions) -> ExitCode {
    use supervisor::inject::{inject, timing_text, InjectOutcome};
    match inject(&opts) {
        Ok(InjectOutcome::Accepted(r)) => {
            println!(
                "supervisor: stack {} accepted: {} from its next frame",
                opts.instance,
                timing_text(&r)
            );
            ExitCode::SUCCESS
        }
        Ok(InjectOutcome::Refused(r, why)) => {
            eprintln!(
                "supervisor: stack {} refused the change: {why}; it keeps {}",
                opts.instance,
                timing_text(&r)
            );
            ExitCode::from(ConfigError::EXIT_CODE as u8)
        }
        Ok(InjectOutcome::NoStack(why)) => {
            eprintln!("supervisor: {why}");
            ExitCode::FAILURE
        }
        Err(e @ hand_bus::BusError::InvalidInstance { .. }) => {
            eprintln!("supervisor: {e}");
            ExitCode::from(ConfigError::EXIT_CODE as u8)
        }
        Err(e) => {
            eprintln!("supervisor: inject: {e}");
            ExitCode::FAILURE
        }
    }
}

/// `supervisor sweep`.
fn sweep_command(opts: supervisor::sweep::SweepOptions, in_process: bool) -> ExitCode {
    use supervisor::sweep::{run_sweep, sweep_csv, InProcessRunner, LockstepRunner, SweepError};
    let result = if in_process {
        run_sweep(&opts, &InProcessRunner)
    } else {
        match LockstepRunner::this_executable() {
            Ok(runner) => run_sweep(&opts, &runner),
            Err(e) => {
                eprintln!("supervisor: cannot find this executable to start the stacks: {e}");
                return ExitCode::FAILURE;
            }
        }
    };
    match result {
        Ok(report) => {
            print!("{}", sweep_csv(&report.points));
            let ms = |d: Option<f64>| d.map_or("none".to_string(), |d| d.to_string());
            for c in &report.critical {
                println!(
                    "{}: critical delay {} ms (stable at {} ms; {} runs), linear theory {:.1} ms, measured/predicted {}",
                    c.controller,
                    ms(c.measured_critical_delay_ms),
                    ms(c.search.bracket_ms[0]),
                    c.search.runs,
                    c.predicted_critical_delay_ms,
                    c.ratio_measured_to_predicted
                        .map_or("-".into(), |r| format!("{r:.3}")),
                );
            }
            println!(
                "{} runs of {} s in {:.1} s; report: {}",
                report.runs,
                report.duration_s,
                report.wall_s,
                report.dir.display()
            );
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("supervisor: {e}");
            // Refused options or configuration: nothing ran.
            if matches!(e, SweepError::Options(_) | SweepError::Config { .. }) {
                ExitCode::from(ConfigError::EXIT_CODE as u8)
            } else {
                ExitCode::FAILURE
            }
        }
    }
}

/// Loads the configuration, applies the command-line overrides and
/// validates the result, so an override is checked like a file value.
fn load_config(
    path: Option<&std::path::Path>,
    duration: Option<f64>,
    controller: Option<ControllerArg>,
) -> Result<StackConfig, ConfigError> {
    load_config_with_instance(path, duration, controller, None)
}

/// [`load_config`] with the `--instance` override of `run`.
fn load_config_with_instance(
    path: Option<&std::path::Path>,
    duration: Option<f64>,
    controller: Option<ControllerArg>,
    instance: Option<String>,
) -> Result<StackConfig, ConfigError> {
    let mut cfg = StackConfig::load(path)?;
    if let Some(d) = duration {
        cfg.supervisor.duration_s = d;
    }
    if let Some(i) = instance {
        cfg.supervisor.instance = i;
    }
    if let Some(c) = controller {
        cfg.controller.kind = c.into();
    }
    cfg.validate()?;
    Ok(cfg)
}

/// `supervisor run`'s options for the motor drives (backend `canopen`).
#[derive(clap::Args)]
struct DriveArgs {
    /// The plant's backend [default: the configuration's, sim]. `canopen`
    /// drives the 8 CiA 402 drives of `[plant.canopen]` and sets the control
    /// period to the CAN cycle (plant.canopen.cycle_period_ms, 4 ms);
    /// real time only.
    #[arg(long, value_enum)]
    backend: Option<hand_stack::config::PlantBackend>,
    /// The cannelloni gateway (or drive emulator) to use, IP:PORT
    /// [default: plant.canopen.remote_udp, 127.0.0.1:20000]; implies
    /// `--backend canopen` over cannelloni.
    #[arg(long, value_name = "ADDR")]
    drive_udp: Option<std::net::SocketAddr>,
    /// Start the drive emulator (`drive-emu`, beside this executable) on a
    /// free loopback port for the run and drive it; implies `--backend
    /// canopen`. The whole stack against emulated drives in one command.
    #[arg(long, conflicts_with = "drive_udp")]
    start_emulator: bool,
    /// Arguments for the started emulator, in one string split at spaces:
    /// its fault injection, e.g. "--overcurrent-node 3 --overcurrent-at-s 1"
    /// (see `drive-emu --help`).
    #[arg(
        long,
        value_name = "ARGS",
        requires = "start_emulator",
        allow_hyphen_values = true
    )]
    emulator_args: Option<String>,
}

impl DriveArgs {
    /// The configuration with these options applied (and checked), and the
    /// started emulator, if one was asked for. Errors come with their exit
    /// code: 2 refused, 1 the emulator did not start.
    fn apply(
        self,
        mut cfg: StackConfig,
        mode: Mode,
    ) -> Result<(StackConfig, Option<supervisor::hardware::DriveEmulator>), (String, u8)> {
        use hand_stack::config::{CanTransportKind, PlantBackend};
        let refused = |e: String| (e, ConfigError::EXIT_CODE as u8);
        let canopen = self.start_emulator || self.drive_udp.is_some();
        match self.backend {
            Some(PlantBackend::Sim) if canopen => {
                return Err(refused(
                    "--drive-udp and --start-emulator drive the canopen backend; leave out --backend sim".into(),
                ))
            }
            Some(b) => cfg.select_backend(b),
            None if canopen => cfg.select_backend(PlantBackend::Canopen),
            None => {}
        }
        if let Some(addr) = self.drive_udp {
            cfg.plant.canopen.transport = CanTransportKind::Cannelloni;
            cfg.plant.canopen.remote_udp = addr.to_string();
        }
        cfg.validate().map_err(|e| refused(e.to_string()))?;
        cfg.check_mode(mode).map_err(|e| refused(e.to_string()))?;
        if !self.start_emulator {
            return Ok((cfg, None));
        }
        // Set-up, the run, and the stop, with room to spare; the emulator
        // stops by itself after it should this process die.
        let life = std::time::Duration::from_secs_f64(cfg.duration_s() + 120.0);
        let extra: Vec<String> = self
            .emulator_args
            .as_deref()
            .unwrap_or("")
            .split_whitespace()
            .map(String::from)
            .collect();
        let emu = supervisor::hardware::DriveEmulator::start(life, &extra).map_err(|e| (e, 1))?;
        eprintln!(
            "supervisor: started drive-emu (pid {}) on {}",
            emu.pid(),
            emu.addr()
        );
        cfg.plant.canopen.transport = CanTransportKind::Cannelloni;
        cfg.plant.canopen.remote_udp = emu.addr().to_string();
        cfg.validate().map_err(|e| refused(e.to_string()))?;
        Ok((cfg, Some(emu)))
    }
}

/// `supervisor run`.
fn run_command(
    out: PathBuf,
    duration: Option<f64>,
    mode: Mode,
    config: Option<PathBuf>,
    instance: Option<String>,
    controller: Option<ControllerArg>,
    drives: DriveArgs,
) -> ExitCode {
    let cfg = match load_config_with_instance(config.as_deref(), duration, controller, instance) {
        Ok(c) => c,
        Err(e) => {
            eprintln!("supervisor: {e}");
            return ExitCode::from(ConfigError::EXIT_CODE as u8);
        }
    };
    // Held until the run's end: dropping it stops the emulator.
    let (cfg, _emulator) = match drives.apply(cfg, mode) {
        Ok(c) => c,
        Err((e, code)) => {
            eprintln!("supervisor: {e}");
            return ExitCode::from(code);
        }
    };
    let outcome = match run(&RunOptions {
        config: cfg,
        out,
        mode,
    }) {
        Ok(o) => o,
        Err(RunError::Refused(e)) => {
            eprintln!("supervisor: {e}");
            return ExitCode::from(ConfigError::EXIT_CODE as u8);
        }
        Err(e) => {
            eprintln!("supervisor: {e}");
            return ExitCode::FAILURE;
        }
    };
    let s = &outcome.summary;
    println!(
        "ran {} samples ({:.3} s) in {:.3} s: final |error| {:.4} deg, min d_n {:.3} mm",
        s.samples,
        s.simulated_s,
        s.wall_s,
        s.final_abs_error_deg.unwrap_or(f64::NAN),
        s.min_d_n_mm.unwrap_or(f64::NAN),
    );
    println!("report: {}", outcome.dir.display());
    if let Some(f) = &outcome.failure {
        eprintln!(
            "supervisor: the run failed: {} {}{}{} at {:.3} s",
            f.process,
            f.what,
            f.exit_code
                .map(|c| format!(" with code {c}"))
                .unwrap_or_default(),
            f.signal
                .as_ref()
                .map(|s| format!(" ({s})"))
                .unwrap_or_default(),
            f.at_s,
        );
    }
    if let Some(e) = &outcome.stopped {
        eprintln!("supervisor: the plant stopped: {e}");
    }
    if let Some(sig) = outcome.interrupted {
        eprintln!(
            "supervisor: interrupted by {}; the report covers the run so far",
            hand_stack::signals::signal_name(sig)
        );
    }
    ExitCode::from(outcome.exit_code())
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match cli.command {
        Command::Inject {
            instance,
            delay_ms,
            jitter_ms,
            drop_probability,
        } => inject_command(supervisor::inject::InjectOptions {
            instance,
            delay_ms,
            jitter_ms,
            drop_probability,
        }),
        Command::Bench {
            out,
            quick,
            samples,
            config,
        } => bench_command(out, quick, samples, config),
        Command::Sweep {
            out,
            delays_ms,
            controllers,
            jitter_ms,
            duration,
            jobs,
            find_critical,
            quick,
            in_process,
            config,
        } => {
            let base = match StackConfig::load(config.as_deref()) {
                Ok(c) => c,
                Err(e) => {
                    eprintln!("supervisor: {e}");
                    return ExitCode::from(ConfigError::EXIT_CODE as u8);
                }
            };
            let opts = supervisor::sweep::SweepOptions {
                out,
                delays_ms,
                controllers: controllers.into_iter().map(Into::into).collect(),
                jitter_ms,
                duration_s: duration,
                jobs,
                find_critical,
                base,
                quick,
                ..Default::default()
            };
            sweep_command(opts, in_process)
        }
        Command::Run {
            out,
            duration,
            mode,
            config,
            instance,
            controller,
            drives,
        } => run_command(out, duration, mode, config, instance, controller, drives),
        Command::Simulate {
            out,
            duration,
            controller,
            config,
        } => {
            let cfg = match load_config(config.as_deref(), duration, controller) {
                Ok(c) => c,
                Err(e) => {
                    eprintln!("supervisor: {e}");
                    return ExitCode::from(ConfigError::EXIT_CODE as u8);
                }
            };
            match simulate(&cfg, &out) {
                Ok(report) => {
                    let s = &report.summary;
                    println!(
                        "simulated {:.3} s in {:.3} s ({:.0}x real time): final |error| {:.4} deg, min d_n {:.3} mm",
                        s.simulated_s,
                        s.wall_s,
                        s.realtime_factor.unwrap_or(f64::NAN),
                        s.final_abs_error_deg.unwrap_or(f64::NAN),
                        s.min_d_n_mm.unwrap_or(f64::NAN),
                    );
                    println!("report: {}", report.dir.display());
                    match report.stopped {
                        None => ExitCode::SUCCESS,
                        Some(e) => {
                            eprintln!(
                                "supervisor: the run stopped at {:.3} s: {e}",
                                s.grasp_lost_at_s.unwrap_or(s.simulated_s)
                            );
                            ExitCode::FAILURE
                        }
                    }
                }
                Err(e) => {
                    eprintln!("supervisor: {e}");
                    ExitCode::FAILURE
                }
            }
        }
    }
}
