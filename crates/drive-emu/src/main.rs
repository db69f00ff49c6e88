//! `drive-emu`: 8 emulated CiA 402 drives of the hand on one cannelloni
//! UDP endpoint on loopback, backed by the simulated hand.
//!
//! ```text
//! drive-emu [--listen 127.0.0.1:20000] [--peer 127.0.0.1:PORT]
//!           [--duration-s 600] [--joint-stiffness 5] [--joint-friction 0.1]
//!           [--drop 0.0] [--delay-ms 0] [--reorder] [--seed 1]
//!           [--overcurrent-node N --overcurrent-at-s T] [--no-ground-truth]
//! ```
//!
//! Behind the TPDOs of every SYNC it sends the simulated object's pose on
//! extended CAN identifiers (`hand_io::truth`), so that the stack's
//! simulated camera can look at the emulated hand; `--no-ground-truth`
//! leaves them out, and the link then carries exactly what real drives
//! send.
//!
//! It prints `drive-emu: listening on ADDR` on stdout once bound (port 0
//! picks a free port), its events on stderr, and stops by itself on
//! SIGTERM or SIGINT or after the duration.

use hand_io::cannelloni::CannelloniTransport;
use hand_io::emu::{self, EmuConfig, Emulator, LinkFaults, Overcurrent};
use hand_stack::signals;
use std::io::Write;
use std::net::SocketAddr;
use std::process::ExitCode;
use std::time::Duration;

struct Args {
    listen: SocketAddr,
    peer: Option<SocketAddr>,
    duration: Duration,
    stiffness: f64,
    friction: f64,
    faults: LinkFaults,
    oc_node: Option<u8>,
    oc_at: Option<f64>,
    ground_truth: bool,
}

fn parse() -> Result<Args, String> {
    let mut a = Args {
        listen: "127.0.0.1:20000".parse().expect("valid"),
        peer: None,
        duration: Duration::from_secs(600),
        stiffness: 5.0,
        friction: 0.1,
        faults: LinkFaults::default(),
        oc_node: None,
        oc_at: None,
        ground_truth: true,
    };
    let mut it = std::env::args().skip(1);
    while let Some(k) = it.next() {
        if k == "--reorder" {
            a.faults.reorder = true;
            continue;
        }
        if k == "--no-ground-truth" {
            a.ground_truth = false;
            continue;
        }
        if k == "--help" || k == "-h" {
            return Err(String::new());
        }
        let v = it.next().ok_or_else(|| format!("{k} needs a value"))?;
        let num = |v: &str| {
            v.parse::<f64>()
                .map_err(|_| format!("{k} {v}: not a number"))
        };
        match k.as_str() {
            "--listen" => {
                a.listen = v
                    .parse()
                    .map_err(|_| format!("--listen {v}: not an address"))?
            }
            "--peer" => {
                a.peer = Some(
                    v.parse()
                        .map_err(|_| format!("--peer {v}: not an address"))?,
                )
            }
            "--duration-s" => {
                let s = num(&v)?;
                if !(s > 0.0 && s <= 86400.0) {
                    return Err(format!("--duration-s {v}: give 0 < seconds <= 86400"));
                }
                a.duration = Duration::from_secs_f64(s);
            }
            "--joint-stiffness" => a.stiffness = num(&v)?,
            "--joint-friction" => a.friction = num(&v)?,
            "--drop" => {
                let p = num(&v)?;
                if !(0.0..=1.0).contains(&p) {
                    return Err(format!("--drop {v}: a probability in [0, 1]"));
                }
                a.faults.drop_probability = p;
            }
            "--delay-ms" => {
                a.faults.delay = Duration::from_secs_f64(num(&v)?.clamp(0.0, 10_000.0) * 1e-3)
            }
            "--seed" => {
                a.faults.seed = v
                    .parse()
                    .map_err(|_| format!("--seed {v}: not an integer"))?
            }
            "--overcurrent-node" => {
                a.oc_node = Some(
                    v.parse()
                        .map_err(|_| format!("--overcurrent-node {v}: a node id 1..=127"))?,
                )
            }
            "--overcurrent-at-s" => a.oc_at = Some(num(&v)?),
            _ => return Err(format!("unknown option {k}")),
        }
    }
    for addr in [Some(a.listen), a.peer].into_iter().flatten() {
        if !addr.ip().is_loopback() {
            return Err(format!(
                "{addr}: the emulator serves loopback only (127.0.0.1); it is a test fixture, not a gateway"
            ));
        }
    }
    if a.oc_node.is_some() != a.oc_at.is_some() {
        return Err("--overcurrent-node and --overcurrent-at-s go together".into());
    }
    Ok(a)
}

fn main() -> ExitCode {
    let args = match parse() {
        Ok(a) => a,
        Err(e) => {
            if !e.is_empty() {
                eprintln!("drive-emu: {e}");
            }
            eprintln!("usage: drive-emu [--listen 127.0.0.1:PORT] [--peer 127.0.0.1:PORT] [--duration-s S] [--joint-stiffness K] [--joint-friction B] [--drop P] [--delay-ms D] [--reorder] [--seed N] [--overcurrent-node N --overcurrent-at-s T] [--no-ground-truth]");
            return ExitCode::from(2);
        }
    };
    signals::install_stop_handlers();
    let start = match emu::paper_start(args.stiffness, args.friction) {
        Ok(s) => s,
        Err(e) => {
            eprintln!("drive-emu: {e}");
            return ExitCode::FAILURE;
        }
    };
    let mut cfg = EmuConfig::paper(&start);
    cfg.ground_truth = args.ground_truth;
    if let (Some(node), Some(at_s)) = (args.oc_node, args.oc_at) {
        cfg.overcurrent = Some(Overcurrent { node, at_s });
    }
    let mut emu = match Emulator::new(cfg) {
        Ok(e) => e,
        Err(e) => {
            eprintln!("drive-emu: {e}");
            return ExitCode::FAILURE;
        }
    };
    let mut transport = match CannelloniTransport::bind(args.listen, args.peer) {
        Ok(t) => t,
        Err(e) => {
            eprintln!("drive-emu: {e}");
            return ExitCode::FAILURE;
        }
    };
    match transport.local_addr() {
        Ok(a) => {
            println!("drive-emu: listening on {a}");
            let _ = std::io::stdout().flush();
        }
        Err(e) => {
            eprintln!("drive-emu: {e}");
            return ExitCode::FAILURE;
        }
    }
    match emu::run(
        &mut emu,
        &mut transport,
        args.faults,
        signals::stop_flag(),
        args.duration,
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
