//! `drive-emu`: 8 emulated CiA 402 drives of the hand on one cannelloni
//! UDP endpoint on loopback, backed by the simulated hand. `drive-emu
//! --help` says what it serves.
//!
//! It prints `drive-emu: listening on ADDR` on stdout once bound (port 0
//! picks a free port), its events on stderr, and stops by itself on
//! SIGTERM or SIGINT or after the duration.

use clap::Parser;
use hand_io::cannelloni::CannelloniTransport;
use hand_io::emu::{self, EmuConfig, Emulator, LinkFaults, Overcurrent, PaperStart};
use hand_model::{GraspSetpoints, HandParams};
use hand_stack::config::StackConfig;
use hand_stack::signals;
use std::io::Write;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

const ABOUT: &str = "Eight emulated CiA 402 drives of the hand on one cannelloni UDP endpoint (loopback only), backed by the simulated hand.";

const LONG_ABOUT: &str = "\
Eight emulated CiA 402 drives of the hand on one cannelloni UDP endpoint
(loopback only), backed by the simulated hand: the hardware side of the
stack's CANopen backend where no hardware is.

What each drive serves (CiA 301 / CiA 402):
  NMT with boot-up (sent again to the first peer that writes when no
    --peer is given); heartbeat producer 0x1017 and consumer 0x1016;
  node guarding: a remote frame on 0x700 + node is answered with the NMT
    state and the toggle bit; with guard time 0x100C and life time factor
    0x100D both set, a missing guard request is a lost master;
  SDO: expedited and segmented download and upload (0x1008, the device
    name, is long enough to need a segmented upload); block transfers are
    refused with 0x05040001; a segmented transfer whose client sends no
    request for 1 s is aborted with 0x05040000;
  RPDO1 / TPDO1 with their mapping; TPDO transmission types 0 (at a SYNC
    when the data changed), 1..=240 (every n-th SYNC), 254 and 255 (on a
    change of the mapped data, no sooner than the inhibit time 0x1800:3,
    100 us units, and at least every event timer 0x1800:5, ms); 241..=251
    are refused with 0x06090030, and so are 252 and 253 (on RTR only);
  EMCY: 0x8130 on a lost master, 0x2310 on an injected overcurrent,
    0x8210 on a short RPDO, and 0x0000 once a fault reset cleared the error;
  the CiA 402 state machine in cyclic synchronous torque mode (10), and
    the reactions to a lost master 0x6007 (0 none, 1 fault, 2 disable
    voltage, 3 quick stop, -1 halt: this emulator's own), quick stop
    0x605A, halt 0x605D and fault reaction 0x605E. In torque mode the
    slow-down ramp is the torque slope 0x6087; the quick stop ramp and the
    current and voltage limits remove the torque at once.

The hand moves one cycle per SYNC with the torques the drives apply; once
the master is lost the drives and the hand run on their own clock.";

/// The emulator's command line.
#[derive(Debug, Parser)]
#[command(name = "drive-emu", version, about = ABOUT, long_about = LONG_ABOUT)]
struct Args {
    /// The UDP address to serve on (loopback; port 0 picks a free port).
    #[arg(long, default_value = "127.0.0.1:20000")]
    listen: SocketAddr,
    /// The master's cannelloni address; without it, the first that writes.
    #[arg(long)]
    peer: Option<SocketAddr>,
    /// Stop after this long, s (0 < S <= 86400).
    #[arg(long = "duration-s", default_value_t = 600.0)]
    duration_s: f64,
    /// The stack's configuration file: the hand (object, geometry, set-points),
    /// the node ids, identity, encoders, wires and cycle of [plant.canopen].
    /// Without it, the paper's hand on the default drives.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Passive MP stiffness, N·m/rad (the MP wires' co-contraction).
    /// Default: the configuration's integral_joint_stiffness_nm_per_rad (5).
    #[arg(long = "joint-stiffness")]
    joint_stiffness: Option<f64>,
    /// Viscous joint friction, N·m·s/rad. Default: the configuration's
    /// integral_joint_viscous_friction_nms_per_rad (0.1).
    #[arg(long = "joint-friction")]
    joint_friction: Option<f64>,
    /// Probability that a frame (either way) is lost.
    #[arg(long = "drop", default_value_t = 0.0)]
    drop_probability: f64,
    /// Delay of every frame the drives send, ms.
    #[arg(long = "delay-ms", default_value_t = 0.0)]
    delay_ms: f64,
    /// Shuffle the frames the drives send in one go (the TPDOs of a SYNC).
    #[arg(long)]
    reorder: bool,
    /// Seed of the fault injection's random choices.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// The drive that faults with an overcurrent (EMCY 0x2310).
    #[arg(long = "overcurrent-node", requires = "overcurrent_at_s")]
    overcurrent_node: Option<u8>,
    /// When, in simulated time since the hand started moving, s.
    #[arg(long = "overcurrent-at-s", requires = "overcurrent_node")]
    overcurrent_at_s: Option<f64>,
    /// Leave out the simulated object's pose behind the TPDOs: the link
    /// then carries exactly what real drives send.
    #[arg(long = "no-ground-truth")]
    no_ground_truth: bool,
}

impl Args {
    /// The checks clap does not do; the message says what to give.
    fn check(&self) -> Result<(), String> {
        for addr in [Some(self.listen), self.peer].into_iter().flatten() {
            if !addr.ip().is_loopback() {
                return Err(format!(
                    "{addr}: the emulator serves loopback only (127.0.0.1); it is a test fixture, not a gateway"
                ));
            }
        }
        if !(self.duration_s > 0.0 && self.duration_s <= 86400.0) {
            return Err(format!(
                "--duration-s {}: give 0 < seconds <= 86400",
                self.duration_s
            ));
        }
        if !(0.0..=1.0).contains(&self.drop_probability) {
            return Err(format!(
                "--drop {}: a probability in [0, 1]",
                self.drop_probability
            ));
        }
        if !(0.0..=10_000.0).contains(&self.delay_ms) {
            return Err(format!("--delay-ms {}: 0 to 10000 ms", self.delay_ms));
        }
        Ok(())
    }

    fn faults(&self) -> LinkFaults {
        LinkFaults {
            drop_probability: self.drop_probability,
            delay: Duration::from_secs_f64(self.delay_ms * 1e-3),
            reorder: self.reorder,
            seed: self.seed,
        }
    }
}

/// The emulator's configuration for the stack's `cfg`: its hand at its
/// initial grasp under its STP set-points, with the MP wires' stiffness
/// and friction (`stiffness`, `friction` in place of the configuration's
/// `integral_` values where given: the emulated drives always hold the
/// bias co-contraction), and the drives of `[plant.canopen]`.
fn emu_config(
    cfg: &StackConfig,
    stiffness: Option<f64>,
    friction: Option<f64>,
) -> Result<(EmuConfig, PaperStart), String> {
    let gains = cfg.stp_gains();
    let params = HandParams {
        joint_stiffness: stiffness.unwrap_or(cfg.plant.integral_joint_stiffness_nm_per_rad),
        joint_viscous_friction: friction
            .unwrap_or(cfg.plant.integral_joint_viscous_friction_nms_per_rad),
        ..cfg.hand_params()
    };
    let start = emu::grasp_start(
        params,
        &GraspSetpoints {
            kp_index: gains.kp_index,
            kp_thumb: gains.kp_thumb,
            thumb_squeeze: cfg.thumb_squeeze_rad(),
        },
    )
    .map_err(|e| format!("the configured hand has no initial grasp: {e}"))?;
    let c = &cfg.plant.canopen;
    let mut e = EmuConfig::paper(&start);
    e.node_ids = c.node_ids;
    e.vendor_id = c.vendor_id;
    e.product_code = c.product_code;
    e.encoder_increments_per_rev = c.encoder_increments_per_rev;
    e.tendon = c.tendon.to_config(start.joint_angles);
    e.default_period = Duration::from_secs_f64(c.cycle_period_ms * 1e-3);
    e.physics_step = cfg.physics_step_s();
    Ok((e, start))
}

fn setup(args: &Args) -> Result<Emulator, String> {
    args.check()?;
    let cfg = StackConfig::load(args.config.as_deref()).map_err(|e| e.to_string())?;
    let (mut e, _) = emu_config(&cfg, args.joint_stiffness, args.joint_friction)?;
    e.ground_truth = !args.no_ground_truth;
    if let (Some(node), Some(at_s)) = (args.overcurrent_node, args.overcurrent_at_s) {
        e.overcurrent = Some(Overcurrent { node, at_s });
    }
    Emulator::new(e).map_err(|e| e.to_string())
}

fn main() -> ExitCode {
    let args = Args::parse();
    let mut emu = match setup(&args) {
        Ok(e) => e,
        Err(e) => {
            eprintln!("drive-emu: {e}");
            return ExitCode::from(2);
        }
    };
    signals::install_stop_handlers();
    let bound = CannelloniTransport::bind(args.listen, args.peer)
        .and_then(|t| t.local_addr().map(|a| (t, a)));
    let mut transport = match bound {
        Ok((t, a)) => {
            println!("drive-emu: listening on {a}");
            let _ = std::io::stdout().flush();
            t
        }
        Err(e) => {
            eprintln!("drive-emu: {e}");
            return ExitCode::FAILURE;
        }
    };
    match emu::run(
        &mut emu,
        &mut transport,
        args.faults(),
        signals::stop_flag(),
        Duration::from_secs_f64(args.duration_s),
    ) {
        Ok(s) => {
            eprintln!(
                "drive-emu: stopped after {} SYNCs, {:.3} s of simulated hand, {} frames dropped on purpose",
                s.syncs, s.sim_time, s.dropped
            );
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("drive-emu: {e}");
            ExitCode::FAILURE
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_default_configuration_is_the_papers_hand() {
        let (e, start) = emu_config(&StackConfig::default(), None, None).unwrap();
        let paper = emu::paper_start(5.0, 0.1).unwrap();
        assert_eq!(start.joint_angles, paper.joint_angles);
        assert_eq!(start.hold_torques, paper.hold_torques);
        assert_eq!(e.node_ids, [1, 2, 3, 4, 5, 6, 7, 8]);
        assert_eq!(e.default_period, Duration::from_millis(4));
    }

    #[test]
    fn the_configuration_file_sets_the_hand_and_the_drives() {
        let text = "[plant]\nobject_width_mm = 60.0\nobject_mass_g = 50.0\n\
                    [plant.canopen]\nnode_ids = [11, 12, 13, 14, 15, 16, 17, 18]\n\
                    encoder_increments_per_rev = 2048.0\n";
        let cfg = StackConfig::from_toml_str(text, std::path::Path::new("<test>")).unwrap();
        let (e, start) = emu_config(&cfg, Some(4.0), None).unwrap();
        assert_eq!(e.node_ids, [11, 12, 13, 14, 15, 16, 17, 18]);
        assert_eq!(e.encoder_increments_per_rev, 2048.0);
        let p = e.hand.params();
        assert!((p.object_width - 0.060).abs() < 1e-12);
        assert!((p.object_mass - 0.050).abs() < 1e-12);
        assert_eq!(p.joint_stiffness, 4.0);
        assert_eq!(p.joint_viscous_friction, 0.1);
        // Another object, another grasp.
        let paper = emu::paper_start(4.0, 0.1).unwrap();
        assert_ne!(start.hold_torques, paper.hold_torques);
        // The encoders are zeroed at this grasp.
        assert_eq!(e.tendon.joint_zero, start.joint_angles);
    }

    #[test]
    fn the_flags_parse_as_before() {
        let a = Args::try_parse_from([
            "drive-emu",
            "--listen",
            "127.0.0.1:0",
            "--drop",
            "0.25",
            "--delay-ms",
            "3",
            "--reorder",
            "--seed",
            "7",
            "--overcurrent-node",
            "3",
            "--overcurrent-at-s",
            "0.2",
            "--no-ground-truth",
        ])
        .unwrap();
        a.check().unwrap();
        assert_eq!(
            a.faults(),
            LinkFaults {
                drop_probability: 0.25,
                delay: Duration::from_millis(3),
                reorder: true,
                seed: 7
            }
        );
        assert!(a.no_ground_truth);
        assert!(
            Args::try_parse_from(["drive-emu", "--overcurrent-node", "3"]).is_err(),
            "the node and the time go together"
        );
        let remote = Args::try_parse_from(["drive-emu", "--listen", "0.0.0.0:0"]).unwrap();
        assert!(remote.check().unwrap_err().contains("loopback only"));
        let drop = Args::try_parse_from(["drive-emu", "--drop", "2"]).unwrap();
        assert!(drop.check().unwrap_err().contains("[0, 1]"));
    }
}
