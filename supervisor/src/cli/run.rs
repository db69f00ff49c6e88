//! `supervisor run`.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Args;
use hand_stack::config::{CanTransportKind, EstimatorKind, Mode, PlantBackend, StackConfig};
use supervisor::hardware::DriveEmulator;
use supervisor::run::{run, Linger, RunError, RunOptions, RunOutcome, Viewer};

use super::{load_config, ControllerArg, Overrides, REFUSED};

/// The arguments of `supervisor run`.
#[derive(Args)]
pub struct RunArgs {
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
    /// Open the live view (`supervisor top`) on this terminal for the
    /// run. The run goes on as usual: its own lines go to DIR/supervisor.log
    /// while the view is open; quitting the view (q) mid-run leaves the run
    /// going (its lines come back to the terminal). Once the report is
    /// written the view shows its final figures, and the run exits when the
    /// view is quit.
    #[arg(long)]
    top: bool,
    /// Seconds to keep the final figures published for viewers after the
    /// report is written (`supervisor top --once` then reads the report's
    /// own figures); SIGINT or SIGTERM ends the wait.
    #[arg(long, value_name = "SECONDS")]
    linger: Option<f64>,
    /// Record every topic into DIR/run.mcap [default: in real time yes,
    /// in lockstep no (its speed is the loop's)].
    #[arg(long, conflicts_with = "no_record")]
    record: bool,
    /// Do not write DIR/run.mcap.
    #[arg(long)]
    no_record: bool,
    /// Record the camera's frames too, on run.mcap's /vision/frame
    /// (foxglove.RawImage, about 400 KB per frame); implies --record.
    /// Needs a configuration whose estimator renders them
    /// ([vision] estimator = "image").
    #[arg(long, conflicts_with = "no_record")]
    record_frames: bool,
    #[command(flatten)]
    drives: DriveArgs,
}

/// `supervisor run`'s options for the motor drives (backend `canopen`).
#[derive(Args)]
struct DriveArgs {
    /// The plant's backend [default: the configuration's, sim]. `canopen`
    /// drives the 8 CiA 402 drives of `[plant.canopen]` and sets the control
    /// period to the CAN cycle (plant.canopen.cycle_period_ms, 4 ms);
    /// real time only.
    #[arg(long, value_enum)]
    backend: Option<PlantBackend>,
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
    /// The operator's fault reset at start-up: a drive found in Fault is
    /// reset (controlword bit 7) and enabled, instead of refusing the start
    /// (plant.canopen.clear_faults_at_start = true, recorded in the run's
    /// config.toml). Use it after a run ended in a drive fault (an EMCY),
    /// once its cause is found and removed; never to get past a fault you
    /// have not understood. Drives that an NMT reset clears
    /// (plant.canopen.reset_nodes_at_start, on by default) rarely need it.
    /// canopen backend only.
    #[arg(long)]
    clear_faults: bool,
}

impl DriveArgs {
    /// The configuration with these options applied (and checked), and the
    /// started emulator, if one was asked for. Errors come with their exit
    /// code: 2 refused, 1 the emulator did not start.
    fn apply(
        self,
        mut cfg: StackConfig,
        mode: Mode,
    ) -> Result<(StackConfig, Option<DriveEmulator>), (String, u8)> {
        let refused = |e: String| (e, REFUSED);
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
        if self.clear_faults {
            if cfg.plant.backend != PlantBackend::Canopen {
                return Err(refused(
                    "--clear-faults resets the motor drives' faults: it needs the canopen backend (--backend canopen, --drive-udp or --start-emulator)".into(),
                ));
            }
            cfg.plant.canopen.clear_faults_at_start = true;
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
        let emu = DriveEmulator::start(life, &extra, &cfg).map_err(|e| (e, 1))?;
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

/// Runs the stack and says how it went; the exit code is
/// [`RunOutcome::exit_code`]'s, or 2 refused, 1 the run could not start
/// or report.
pub fn handle(args: RunArgs) -> ExitCode {
    let overrides = Overrides {
        duration_s: args.duration,
        controller: args.controller,
        instance: args.instance,
    };
    let cfg = match load_config(args.config.as_deref(), overrides) {
        Ok(c) => c,
        Err(code) => return code,
    };
    // Held until the run's end: dropping it stops the emulator.
    let (cfg, _emulator) = match args.drives.apply(cfg, args.mode) {
        Ok(c) => c,
        Err((e, code)) => {
            eprintln!("supervisor: {e}");
            return ExitCode::from(code);
        }
    };
    if args.record_frames && cfg.vision.estimator != EstimatorKind::Image {
        eprintln!(
            "supervisor: --record-frames records the camera's rendered frames, and this configuration renders none (vision.estimator = \"truth\"); set [vision] estimator = \"image\" in --config, or leave out --record-frames"
        );
        return ExitCode::from(REFUSED);
    }
    if let Some(w) = args
        .record_frames
        .then(|| {
            supervisor::record::frame_rate_warning(cfg.vision.resolved().frame_rate_hz, args.mode)
        })
        .flatten()
    {
        eprintln!("supervisor: warning: {w}");
    }
    let linger = match linger_of(args.top, args.linger, cfg.instance(), &args.out) {
        Ok(l) => l,
        Err(e) => {
            eprintln!("supervisor: {e}");
            return ExitCode::FAILURE;
        }
    };
    let opts = RunOptions {
        config: cfg,
        out: args.out,
        mode: args.mode,
        linger,
        record: (RunOptions::default_record(args.mode) || args.record || args.record_frames)
            && !args.no_record,
        record_frames: args.record_frames,
        recording_switch: None,
    };
    let result = run(&opts);
    if let Linger::UntilViewerQuits(v) = &opts.linger {
        v.close();
    }
    match result {
        Ok(outcome) => {
            print_outcome(&outcome);
            ExitCode::from(outcome.exit_code())
        }
        Err(e) => {
            eprintln!("supervisor: {e}");
            if matches!(e, RunError::Refused(_)) {
                ExitCode::from(REFUSED)
            } else {
                ExitCode::FAILURE
            }
        }
    }
}

/// What the run does for its viewers: `--top` starts one on this terminal
/// (its lines go to `DIR/supervisor.log` meanwhile), `--linger` keeps the
/// final figures published.
fn linger_of(
    top: bool,
    linger_s: Option<f64>,
    instance: &str,
    out: &std::path::Path,
) -> Result<Linger, String> {
    if top {
        std::fs::create_dir_all(out)
            .map_err(|e| format!("cannot create {}: {e}", out.display()))?;
        let log = out.join("supervisor.log");
        let viewer = Viewer::start(instance, &log)
            .map_err(|e| format!("cannot start the live view: {e}"))?;
        return Ok(Linger::UntilViewerQuits(std::sync::Arc::new(viewer)));
    }
    Ok(match linger_s {
        Some(s) if s > 0.0 => Linger::For(std::time::Duration::from_secs_f64(s.min(86_400.0))),
        _ => Linger::No,
    })
}

/// The run's numbers and report on stdout; its failure, stop or
/// interruption on stderr.
fn print_outcome(outcome: &RunOutcome) {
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
}
