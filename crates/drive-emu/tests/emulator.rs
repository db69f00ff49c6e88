//! The master against the real `drive-emu` binary over cannelloni UDP on
//! loopback: start-up, the torque loop, and the two safety paths (an EMCY
//! from a drive; a master that stops its heartbeat). Assertions are on
//! states, codes and counts, never on wall-clock times.

#![allow(clippy::needless_range_loop)]

use hand_io::canopen::cia402::DriveState;
use hand_io::canopen::emcy;
use hand_io::canopen::master::EMULATOR_VENDOR_ID;
use hand_io::emu::{paper_start, EmuConfig, HandSim, PaperStart};
use hand_io::{flags, Bus, CanopenConfig, CanopenPlant, StopReason};
use std::io::{BufRead, BufReader};
use std::net::SocketAddr;
use std::process::{Child, Command, Stdio};
use std::time::Duration;

/// The emulator process; stopped with SIGTERM when dropped.
struct DriveEmu {
    child: Child,
    addr: SocketAddr,
}

impl DriveEmu {
    fn spawn(extra: &[&str]) -> Self {
        let mut child = Command::new(env!("CARGO_BIN_EXE_drive-emu"))
            .args(["--listen", "127.0.0.1:0", "--duration-s", "120"])
            .args(extra)
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("drive-emu starts");
        let mut line = String::new();
        BufReader::new(child.stdout.take().expect("piped"))
            .read_line(&mut line)
            .expect("drive-emu prints its address");
        let addr = line
            .trim()
            .strip_prefix("drive-emu: listening on ")
            .unwrap_or_else(|| panic!("unexpected first line {line:?}"))
            .parse()
            .expect("an address");
        DriveEmu { child, addr }
    }
}

impl Drop for DriveEmu {
    fn drop(&mut self) {
        // SAFETY: signalling our own child by its pid.
        unsafe { libc::kill(self.child.id() as libc::pid_t, libc::SIGTERM) };
        let status = self.child.wait().expect("drive-emu exits");
        assert!(
            status.success() || std::thread::panicking(),
            "drive-emu: {status}"
        );
    }
}

fn config(emu: &DriveEmu, s: &PaperStart) -> CanopenConfig {
    let mut c = CanopenConfig::new(Bus::Cannelloni {
        local: "127.0.0.1:0".parse().unwrap(),
        remote: emu.addr,
    });
    c.tendon.joint_zero = s.joint_angles;
    c.hold_torques = s.hold_torques;
    // The two tests run side by side on a shared machine: tolerate a stall
    // of the emulator process (what is tested is the reaction to a fault,
    // not the machine's scheduling).
    c.tpdo_timeout = std::time::Duration::from_millis(500);
    c.missed_tpdo_limit = 10;
    c.drive_heartbeat_timeout = std::time::Duration::from_millis(500);
    c
}

#[test]
fn boot_torque_loop_and_overcurrent() {
    let s = paper_start(5.0, 0.1).unwrap();
    let emu = DriveEmu::spawn(&["--overcurrent-node", "3", "--overcurrent-at-s", "0.2"]);
    let mut p = CanopenPlant::connect(config(&emu, &s)).expect("start-up against the emulator");
    for d in p.drives() {
        assert_eq!(d.state, DriveState::OperationEnabled, "node {}", d.node);
        assert_eq!(d.identity[0], EMULATOR_VENDOR_ID);
        assert_eq!(d.rated_torque_mnm, 30);
    }

    // The same hand, in this process, fed the same per-mille torques with
    // the same one-SYNC lag: the encoders must tell exactly its story.
    let e = EmuConfig::paper(&s);
    let mut reference =
        HandSim::new(e.hand.clone(), e.start, e.tendon.clone(), 30, 4096.0, 1e-4).unwrap();
    let map = p.tendon().clone();
    let mut applied = p.targets();
    let mut squeeze = s.hold_torques;
    squeeze[4] += 0.02;
    let mut last = [0.0; 5];
    for k in 0..40 {
        let u = if k < 10 { s.hold_torques } else { squeeze };
        let r = p.cycle(u).unwrap();
        assert_eq!(r.flags, 0, "cycle {k}");
        reference.advance(&applied, 4e-3);
        applied = p.targets();
        let motor = reference
            .motor_increments()
            .map(|i| f64::from(i) * std::f64::consts::TAU / 4096.0);
        let want = map.joint_angles(&motor);
        for j in 0..5 {
            assert!(
                (r.angles[j] - want[j]).abs() < 1e-9,
                "cycle {k} joint {j}: {} vs {}",
                r.angles[j],
                want[j]
            );
            // The grasp holds: every joint stays near it.
            assert!(
                (r.angles[j] - s.joint_angles[j]).abs() < 0.01,
                "cycle {k} joint {j}"
            );
        }
        last = r.angles;
    }
    // The extra thumb torque closed the thumb (θ₂₁ grows toward grasping).
    assert!(
        last[3] - s.joint_angles[3] > 1e-4,
        "θ21 moved by {}",
        last[3] - s.joint_angles[3]
    );
    assert!(reference.lost().is_none());

    // The overcurrent comes at 0.2 s of simulated hand, 50 cycles in.
    let mut n = 40;
    while p.stop_reason().is_none() && n < 200 {
        p.cycle(squeeze).unwrap();
        n += 1;
    }
    assert_eq!(n, 50);
    match p.stop_reason() {
        Some(StopReason::Emergency(e)) => {
            assert_eq!((e.node, e.code), (3, emcy::OVERCURRENT));
            assert!(p.stop_reason().unwrap().to_string().contains("overcurrent"));
        }
        r => panic!("stopped for {r:?}"),
    }
    let r = p.cycle(squeeze).unwrap();
    assert_eq!(r.flags, flags::EMERGENCY | flags::QUICK_STOP);
    assert_eq!(p.targets(), [0; 8]);
    for d in p.drives() {
        let want = if d.node == 3 {
            DriveState::Fault
        } else {
            DriveState::QuickStopActive
        };
        assert_eq!(d.state, want, "node {}", d.node);
    }
    assert_eq!(
        p.emergencies()
            .iter()
            .filter(|e| e.code == emcy::OVERCURRENT)
            .count(),
        1
    );
    p.shutdown().unwrap();
}

#[test]
fn a_silent_master_makes_every_drive_quick_stop() {
    let s = paper_start(5.0, 0.1).unwrap();
    let emu = DriveEmu::spawn(&[]);
    let mut p = CanopenPlant::connect(config(&emu, &s)).expect("start-up against the emulator");
    for _ in 0..10 {
        assert_eq!(p.cycle(s.hold_torques).unwrap().flags, 0);
    }
    // The master hangs: no SYNC, no heartbeat, for several of the drives'
    // 100 ms consumer time.
    std::thread::sleep(Duration::from_millis(500));
    let r = p.cycle(s.hold_torques).unwrap();
    match p.stop_reason() {
        Some(StopReason::Emergency(e)) => assert_eq!(e.code, emcy::HEARTBEAT_ERROR),
        r => panic!("stopped for {r:?}"),
    }
    assert_eq!(
        r.flags & (flags::EMERGENCY | flags::QUICK_STOP),
        flags::EMERGENCY | flags::QUICK_STOP
    );
    let mut nodes: Vec<u8> = p
        .emergencies()
        .iter()
        .filter(|e| e.code == emcy::HEARTBEAT_ERROR)
        .map(|e| e.node)
        .collect();
    nodes.sort_unstable();
    assert_eq!(
        nodes,
        [1, 2, 3, 4, 5, 6, 7, 8],
        "every drive reported EMCY 0x8130"
    );
    p.cycle(s.hold_torques).unwrap();
    for d in p.drives() {
        assert_eq!(d.state, DriveState::QuickStopActive, "node {}", d.node);
    }
}
