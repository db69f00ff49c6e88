//! The master against the real `drive-emu` binary over cannelloni UDP on
//! loopback: start-up, the torque loop, and the two safety paths (an EMCY
//! from a drive; a master that stops its heartbeat); and a bare CANopen
//! client against it: boot-up to a new peer, segmented SDO, node guarding,
//! and the link fault flags. Assertions are on states, codes, bytes and
//! counts, never on wall-clock times.

#![allow(clippy::needless_range_loop)]

use hand_io::can::{CanFrame, CanTransport};
use hand_io::cannelloni::CannelloniTransport;
use hand_io::canopen::cia402::DriveState;
use hand_io::canopen::emcy;
use hand_io::canopen::master::EMULATOR_VENDOR_ID;
use hand_io::canopen::nmt::{self, NmtCommand, NmtState};
use hand_io::canopen::sdo;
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
    stopped: bool,
}

impl DriveEmu {
    fn spawn(extra: &[&str]) -> Self {
        Self::spawn_with(extra, Stdio::inherit())
    }

    fn spawn_with(extra: &[&str], stderr: Stdio) -> Self {
        let mut child = Command::new(env!("CARGO_BIN_EXE_drive-emu"))
            .args(["--listen", "127.0.0.1:0", "--duration-s", "120"])
            .args(extra)
            .stdout(Stdio::piped())
            .stderr(stderr)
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
        DriveEmu {
            child,
            addr,
            stopped: false,
        }
    }

    /// SIGTERM, its exit, and what it wrote on stderr (if piped).
    fn stop(&mut self) -> String {
        // SAFETY: signalling our own child by its pid.
        unsafe { libc::kill(self.child.id() as libc::pid_t, libc::SIGTERM) };
        let mut err = String::new();
        if let Some(mut e) = self.child.stderr.take() {
            std::io::Read::read_to_string(&mut e, &mut err).expect("its stderr");
        }
        let status = self.child.wait().expect("drive-emu exits");
        self.stopped = true;
        assert!(status.success(), "drive-emu: {status}: {err}");
        err
    }
}

impl Drop for DriveEmu {
    fn drop(&mut self) {
        if self.stopped {
            return;
        }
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

/// A bare cannelloni client: what a CANopen tool other than the project's
/// master would be.
fn client(emu: &DriveEmu) -> CannelloniTransport {
    CannelloniTransport::bind("127.0.0.1:0".parse().unwrap(), Some(emu.addr)).unwrap()
}

/// Frames received until `until` matches one (included), at most 2 s.
fn collect_until(
    bus: &mut CannelloniTransport,
    until: impl Fn(&CanFrame) -> bool,
) -> Vec<CanFrame> {
    let mut got = Vec::new();
    for _ in 0..200 {
        if let Some(f) = bus.recv_timeout(Duration::from_millis(10)).unwrap() {
            let done = until(&f);
            got.push(f);
            if done {
                return got;
            }
        }
    }
    panic!("no awaited frame in {got:?}");
}

fn is_sdo_reply(node: u8) -> impl Fn(&CanFrame) -> bool {
    move |f| f.cob_id() == Some(0x580 + u16::from(node))
}

#[test]
fn a_new_peer_gets_boot_up_and_segmented_sdo() {
    let emu = DriveEmu::spawn(&["--no-ground-truth"]);
    // Well past the first poll: its boot-up went nowhere.
    std::thread::sleep(Duration::from_millis(100));
    let mut bus = client(&emu);
    bus.send(&sdo::upload_request(2, 0x1008, 0)).unwrap();
    let got = collect_until(&mut bus, is_sdo_reply(2));
    let boot: Vec<u16> = got
        .iter()
        .filter(|f| nmt::parse_heartbeat(f).is_some_and(|(_, s)| s == NmtState::BootUp))
        .filter_map(|f| f.cob_id())
        .collect();
    assert_eq!(boot, (0x701..=0x708).collect::<Vec<u16>>(), "{got:?}");
    // The device name, 14 bytes, by segmented upload.
    assert_eq!(
        got.last().unwrap().payload(),
        &[0x41, 0x08, 0x10, 0, 14, 0, 0, 0]
    );
    let mut name = Vec::new();
    for toggle in [0x00u8, 0x10] {
        bus.send(&CanFrame::data(0x602, &[0x60 | toggle, 0, 0, 0, 0, 0, 0, 0]).unwrap())
            .unwrap();
        let f = *collect_until(&mut bus, is_sdo_reply(2)).last().unwrap();
        let d = f.payload();
        assert_eq!(d[0] & 0x10, toggle);
        name.extend_from_slice(&d[1..8 - usize::from((d[0] >> 1) & 7)]);
    }
    assert_eq!(name, b"hand drive-emu");
    // Segmented download of the torque slope (4 bytes), read back.
    bus.send(&CanFrame::data(0x602, &[0x21, 0x87, 0x60, 0, 4, 0, 0, 0]).unwrap())
        .unwrap();
    let f = *collect_until(&mut bus, is_sdo_reply(2)).last().unwrap();
    assert_eq!(f.payload(), &[0x60, 0x87, 0x60, 0, 0, 0, 0, 0]);
    bus.send(&CanFrame::data(0x602, &[0x07, 0xD0, 0x07, 0, 0, 0, 0, 0]).unwrap())
        .unwrap();
    let f = *collect_until(&mut bus, is_sdo_reply(2)).last().unwrap();
    assert_eq!(f.payload()[0], 0x20);
    bus.send(&sdo::upload_request(2, 0x6087, 0)).unwrap();
    let f = *collect_until(&mut bus, is_sdo_reply(2)).last().unwrap();
    assert_eq!(f, sdo::upload_reply(2, 0x6087, 0, &2000u32.to_le_bytes()));
    // A toggle bit that did not alternate: abort 0x05030000.
    bus.send(&CanFrame::data(0x602, &[0x21, 0x87, 0x60, 0, 4, 0, 0, 0]).unwrap())
        .unwrap();
    collect_until(&mut bus, is_sdo_reply(2));
    bus.send(&CanFrame::data(0x602, &[0x17, 0, 0, 0, 0, 0, 0, 0]).unwrap())
        .unwrap();
    let f = *collect_until(&mut bus, is_sdo_reply(2)).last().unwrap();
    assert_eq!(f, sdo::abort_frame(2, 0x6087, 0, sdo::ABORT_TOGGLE, false));
    // Node guarding over the same link (cannelloni carries the RTR flag).
    let rtr = CanFrame::remote(
        embedded_can::Id::Standard(embedded_can::StandardId::new(0x706).unwrap()),
        1,
    )
    .unwrap();
    let mut answers = Vec::new();
    for _ in 0..2 {
        bus.send(&rtr).unwrap();
        let f = *collect_until(&mut bus, |f| f.cob_id() == Some(0x706))
            .last()
            .unwrap();
        answers.push(f.payload()[0]);
    }
    assert_eq!(answers, [0x7F, 0xFF]);
}

/// The boot-up bursts of `resets` NMT reset-node commands to every node.
fn boot_up_bursts(emu: &DriveEmu, resets: usize) -> Vec<Vec<u8>> {
    let mut bus = client(emu);
    // Become known, and take the boot-up announced to a new peer.
    bus.send(&sdo::upload_request(1, 0x1000, 0)).unwrap();
    collect_until(&mut bus, is_sdo_reply(1));
    while bus
        .recv_timeout(Duration::from_millis(50))
        .unwrap()
        .is_some()
    {}
    let mut bursts = Vec::new();
    for _ in 0..resets {
        bus.send(&nmt::command_frame(NmtCommand::ResetNode, 0))
            .unwrap();
        let mut nodes = Vec::new();
        while nodes.len() < 8 {
            let f = collect_until(&mut bus, |f| nmt::parse_heartbeat(f).is_some());
            for f in f {
                if let Some((n, NmtState::BootUp)) = nmt::parse_heartbeat(&f) {
                    nodes.push(n);
                }
            }
        }
        bursts.push(nodes);
    }
    bursts
}

#[test]
fn reorder_shuffles_a_burst_and_drop_loses_frames() {
    // Without --reorder each burst of boot-ups comes in node order; with
    // it, the same eight in other orders.
    let emu = DriveEmu::spawn(&["--no-ground-truth"]);
    let in_order = boot_up_bursts(&emu, 3);
    drop(emu);
    for b in &in_order {
        assert_eq!(b, &[1, 2, 3, 4, 5, 6, 7, 8]);
    }
    let emu = DriveEmu::spawn(&["--no-ground-truth", "--reorder", "--seed", "3"]);
    let bursts = boot_up_bursts(&emu, 6);
    drop(emu);
    let mut shuffled = 0;
    for b in &bursts {
        let mut s = b.clone();
        s.sort_unstable();
        assert_eq!(s, [1, 2, 3, 4, 5, 6, 7, 8], "{b:?}");
        shuffled += usize::from(b != &s);
    }
    assert!(shuffled >= 3, "{bursts:?}");
    // --drop 1: nothing answers, and the emulator counts what it lost.
    let mut emu = DriveEmu::spawn_with(&["--no-ground-truth", "--drop", "1"], Stdio::piped());
    let mut bus = client(&emu);
    for k in 0..10u8 {
        bus.send(&sdo::upload_request(1 + k % 8, 0x1000, 0))
            .unwrap();
    }
    let mut answered = 0;
    for _ in 0..20 {
        answered += usize::from(
            bus.recv_timeout(Duration::from_millis(10))
                .unwrap()
                .is_some(),
        );
    }
    assert_eq!(answered, 0);
    let err = emu.stop();
    let dropped: u64 = err
        .lines()
        .find_map(|l| l.split(" SYNCs, ").nth(1))
        .and_then(|l| l.split(", ").nth(1))
        .and_then(|l| l.split_whitespace().next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("no summary in {err}"));
    assert!(dropped >= 10, "the 10 requests at least: {err}");
}
