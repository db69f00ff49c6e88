use super::*;
use crate::can::{CanFrame, TransportError};
use crate::canopen::pdo::{self, Rpdo1};
use crate::canopen::{nmt, obj, sdo};
use crate::emu::{
    paper_start, EmuConfig, Emulator, EmulatorBus, NodeOverride, Overcurrent, PaperStart,
};
use std::sync::{Arc, Mutex};

/// Records what the master sends.
struct Recording {
    inner: EmulatorBus,
    sent: Arc<Mutex<Vec<CanFrame>>>,
}

impl CanTransport for Recording {
    fn send(&mut self, f: &CanFrame) -> Result<(), TransportError> {
        self.sent.lock().unwrap().push(*f);
        self.inner.send(f)
    }
    fn recv_timeout(&mut self, t: Duration) -> Result<Option<CanFrame>, TransportError> {
        self.inner.recv_timeout(t)
    }
    fn try_recv(&mut self) -> Result<Option<CanFrame>, TransportError> {
        self.inner.try_recv()
    }
}

fn start() -> PaperStart {
    paper_start(5.0, 0.1).unwrap()
}

fn config(s: &PaperStart) -> CanopenConfig {
    let mut c = CanopenConfig::new(Bus::SocketCan {
        interface: "unused".into(),
    });
    c.tendon.joint_zero = s.joint_angles;
    c.hold_torques = s.hold_torques;
    c
}

fn plant_with(emu: EmuConfig, s: &PaperStart) -> Result<CanopenPlant<Recording>, CanopenError> {
    let bus = Recording {
        inner: EmulatorBus::new(Emulator::new(emu).unwrap()),
        sent: Arc::new(Mutex::new(Vec::new())),
    };
    CanopenPlant::with_transport(config(s), bus)
}

fn states(p: &CanopenPlant<Recording>) -> Vec<DriveState> {
    p.transport()
        .inner
        .emulator()
        .drive_states()
        .into_iter()
        .map(|(_, s)| s)
        .collect()
}

#[test]
fn start_up_configures_and_enables_every_drive() {
    let s = start();
    let mut p = plant_with(EmuConfig::paper(&s), &s).unwrap();
    let mut sent = p.transport().sent.lock().unwrap().clone();
    // The master's own heartbeat goes out throughout.
    assert!(sent.contains(&nmt::heartbeat_frame(0x7F, NmtState::Operational)));
    sent.retain(|f| f.cob_id() != Some(0x77F));
    // NMT reset of every node first, NMT start after the SDO set-up.
    assert_eq!(sent[0], nmt::command_frame(NmtCommand::ResetNode, 0));
    assert_eq!(sent[1], sdo::upload_request(1, obj::IDENTITY, 1));
    let start_at = sent
        .iter()
        .position(|f| *f == nmt::command_frame(NmtCommand::Start, 0))
        .unwrap();
    // Every drive got its PDO mapping written and read back before it.
    for n in 1..=8u8 {
        for (s, e) in pdo::TPDO1_MAPPING.iter().enumerate() {
            let w = sdo::download_request(n, obj::TPDO1_MAP, s as u8 + 1, &e.to_le_bytes());
            assert!(sent[..start_at].contains(&w), "node {n} mapping entry {s}");
            assert!(sent[..start_at].contains(&sdo::upload_request(
                n,
                obj::TPDO1_MAP,
                s as u8 + 1
            )));
        }
        assert!(sent[..start_at].contains(&sdo::download_request(
            n,
            obj::MODES_OF_OPERATION,
            0,
            &[10]
        )));
        assert!(sent[..start_at].contains(&sdo::download_request(
            n,
            obj::CONSUMER_HEARTBEAT,
            1,
            &(0x7F_u32 << 16 | 100).to_le_bytes()
        )));
        assert!(sent[..start_at].contains(&sdo::download_request(
            n,
            obj::ABORT_CONNECTION,
            0,
            &3i16.to_le_bytes()
        )));
    }
    // The controlwords of node 1 walk the state machine.
    let cws: Vec<u16> = sent[start_at..]
        .iter()
        .filter(|f| f.cob_id() == Some(0x201))
        .map(|f| Rpdo1::parse(f.payload()).unwrap().controlword)
        .collect();
    assert_eq!(
        cws,
        [
            cw::DISABLE_VOLTAGE,
            cw::SHUTDOWN,
            cw::SWITCH_ON,
            cw::ENABLE_OPERATION
        ]
    );
    assert!(p
        .drives()
        .iter()
        .all(|d| d.state == DriveState::OperationEnabled));
    assert!(p
        .drives()
        .iter()
        .all(|d| d.rated_torque_mnm == 30 && d.identity[0] == EMULATOR_VENDOR_ID));
    assert!(states(&p)
        .iter()
        .all(|&s| s == DriveState::OperationEnabled));
    // The holding torques are on the wires: MP motors at the bias only.
    let t = p.targets();
    assert_eq!(t[0], t[1]);
    assert_eq!(t[4], t[5]);
    assert!(t[2] > t[3] && t[6] > t[7], "{t:?}");
    let r = p.cycle(s.hold_torques).unwrap();
    assert_eq!(r.flags, 0);
    for j in 0..JOINTS {
        assert!((r.angles[j] - s.joint_angles[j]).abs() < 1e-3);
    }
    p.shutdown().unwrap();
    let emu = p.transport().inner.emulator();
    assert!(emu
        .drive_states()
        .iter()
        .all(|&(_, s)| s == DriveState::SwitchOnDisabled));
    assert!(emu
        .nmt_states()
        .iter()
        .all(|&(_, s)| s == NmtState::Stopped));
}

#[test]
fn the_states_reported_are_those_the_shutdown_left() {
    let s = start();
    let mut p = plant_with(EmuConfig::paper(&s), &s).unwrap();
    for (k, text) in p.end_states().iter().enumerate() {
        let want = format!("node {}: Operation enabled (statusword 0x", k + 1);
        assert!(text.starts_with(&want), "{text}");
        assert!(text.ends_with("NMT Operational"), "{text}");
    }
    p.shutdown().unwrap();
    // What the report says is what the drives were left in: their last
    // statusword and the heartbeat after NMT stop.
    assert_eq!(p.nmt_sent(), Some(NmtCommand::Stop));
    for (k, text) in p.end_states().iter().enumerate() {
        let d = &p.drives()[k];
        assert_eq!(d.state, DriveState::SwitchOnDisabled);
        assert_eq!(
            *text,
            format!(
                "node {}: Switch on disabled (statusword 0x{:04X}), NMT Stopped",
                k + 1,
                d.statusword
            )
        );
    }
}

#[test]
fn an_unconfirmed_nmt_command_is_reported_as_sent_with_the_state_last_heard() {
    let mut d = DriveStatus::new(4);
    assert_eq!(
        d.left_in(None),
        "node 4: no statusword received, NMT nothing"
    );
    d.statusword = 0x0237;
    d.state = DriveState::from_statusword(d.statusword);
    d.nmt = Some(NmtState::Operational);
    d.heard_since_nmt = false;
    assert_eq!(
        d.left_in(Some(NmtCommand::Stop)),
        "node 4: Operation enabled (statusword 0x0237), NMT stop sent, not confirmed by a heartbeat (last heard: Operational)"
    );
    d.heard_since_nmt = true;
    d.nmt = Some(NmtState::Stopped);
    assert_eq!(
        d.left_in(Some(NmtCommand::Stop)),
        "node 4: Operation enabled (statusword 0x0237), NMT Stopped"
    );
}

/// A start-up against `emu` that must fail: the error and every frame
/// the master sent, its drop (the stop after the refusal) included.
fn refused_start(emu: EmuConfig, s: &PaperStart) -> (CanopenError, Vec<CanFrame>) {
    let sent = Arc::new(Mutex::new(Vec::new()));
    let bus = Recording {
        inner: EmulatorBus::new(Emulator::new(emu).unwrap()),
        sent: sent.clone(),
    };
    let e = CanopenPlant::with_transport(config(s), bus).unwrap_err();
    let frames = sent.lock().unwrap().clone();
    (e, frames)
}

/// SYNCs and RPDO1s among `frames`.
fn syncs_and_rpdos(frames: &[CanFrame]) -> (usize, usize) {
    let syncs = frames.iter().filter(|f| **f == pdo::sync_frame()).count();
    let rpdos = frames
        .iter()
        .filter(|f| f.cob_id().is_some_and(|id| (0x201..=0x27F).contains(&id)))
        .count();
    (syncs, rpdos)
}

#[test]
fn a_refused_start_up_stops_the_drives_with_nmt_stop_and_no_pdo() {
    let s = start();
    let mut emu = EmuConfig::paper(&s);
    emu.overrides.push(NodeOverride {
        node: 3,
        vendor_id: None,
        supported_modes: Some(1 << 8),
    });
    let (e, sent) = refused_start(emu, &s);
    assert!(
        matches!(e, CanopenError::ModeUnsupported { node: 3, .. }),
        "{e}"
    );
    // Drives still Pre-operational act on no PDO: none went out, and
    // the stop is NMT stop, the last frame but the master's heartbeat.
    assert_eq!(syncs_and_rpdos(&sent), (0, 0));
    let last = sent
        .iter()
        .rev()
        .find(|f| f.cob_id() != Some(0x77F))
        .unwrap();
    assert_eq!(*last, nmt::command_frame(NmtCommand::Stop, 0));
    assert_eq!(
        sent.iter()
            .filter(|f| **f == nmt::command_frame(NmtCommand::Start, 0))
            .count(),
        0
    );
}

#[test]
fn a_wrong_identity_or_mode_is_refused_naming_drive_and_object() {
    let s = start();
    let mut emu = EmuConfig::paper(&s);
    emu.overrides.push(NodeOverride {
        node: 5,
        vendor_id: Some(0xFB),
        supported_modes: None,
    });
    let (e, sent) = refused_start(emu, &s);
    assert_eq!(syncs_and_rpdos(&sent), (0, 0));
    assert!(
        matches!(
            e,
            CanopenError::Identity {
                node: 5,
                found: 0xFB,
                ..
            }
        ),
        "{e}"
    );
    assert_eq!(
        e.to_string(),
        "drive node 5 answered, but is not the configured product: its 0x1018:1 (vendor id) \
         is 0x000000FB (Maxon), expected 0x48414E44 (the drive emulator); put the intended \
         drive on node 5, or, if this is the drive to run, configure the identity it reports"
    );
    let mut emu = EmuConfig::paper(&s);
    emu.overrides.push(NodeOverride {
        node: 2,
        vendor_id: None,
        supported_modes: Some(1 << 7),
    });
    let (e, _) = refused_start(emu, &s);
    assert!(
        matches!(
            e,
            CanopenError::ModeUnsupported {
                node: 2,
                supported: 0x80
            }
        ),
        "{e}"
    );
    let text = e.to_string();
    assert!(
        text.starts_with("drive node 2 answered, but cannot run the torque loop")
            && text.contains(
                "0x6502 (supported drive modes) is 0x00000080 (cyclic synchronous position)"
            )
            && text.contains("expected bit 9 set (cyclic synchronous torque, mode 10)"),
        "{e}"
    );
}

#[test]
fn a_dropped_tpdo_stops_every_drive() {
    let s = start();
    let mut p = plant_with(EmuConfig::paper(&s), &s).unwrap();
    p.cycle(s.hold_torques).unwrap();
    let mut once = true;
    p.transport_mut().inner.drop_filter = Some(Box::new(move |f: &CanFrame| {
        let hit = once && f.cob_id() == Some(0x184);
        once &= !hit;
        hit
    }));
    let r = p.cycle(s.hold_torques).unwrap();
    assert_eq!(
        p.stop_reason(),
        Some(&StopReason::TpdoMissing { node: 4, missed: 1 })
    );
    assert_eq!(r.flags, flags::TPDO_MISSING | flags::QUICK_STOP);
    assert!(p.stop_reason().unwrap().to_string().contains("node 4"));
    // The quick stop went out at once.
    assert!(states(&p).iter().all(|&s| s == DriveState::QuickStopActive));
    let r = p.cycle(s.hold_torques).unwrap();
    assert_eq!(r.flags, flags::TPDO_MISSING | flags::QUICK_STOP);
    assert_eq!(p.targets(), [0; MOTORS]);
}

#[test]
fn overcurrent_stops_everything_until_the_operator_resets() {
    let s = start();
    let mut emu = EmuConfig::paper(&s);
    emu.overcurrent = Some(Overcurrent {
        node: 6,
        at_s: 0.02,
    });
    let mut p = plant_with(emu, &s).unwrap();
    let mut n = 0;
    while p.stop_reason().is_none() && n < 100 {
        p.cycle(s.hold_torques).unwrap();
        n += 1;
    }
    match p.stop_reason() {
        Some(StopReason::Emergency(e)) => {
            assert_eq!((e.node, e.code), (6, emcy_codes::OVERCURRENT))
        }
        r => panic!("{r:?}"),
    }
    assert_eq!(n, 5, "0.02 s at 4 ms");
    let r = p.cycle(s.hold_torques).unwrap();
    assert_eq!(r.flags, flags::EMERGENCY | flags::QUICK_STOP);
    let st = states(&p);
    for (k, s) in st.iter().enumerate() {
        let want = if k == 5 {
            DriveState::Fault
        } else {
            DriveState::QuickStopActive
        };
        assert_eq!(*s, want, "motor {}", k + 1);
    }
    // Nothing but the operator's reset brings them back.
    for _ in 0..5 {
        p.cycle(s.hold_torques).unwrap();
    }
    assert!(p.stop_reason().is_some());
    p.fault_reset().unwrap();
    assert!(p.stop_reason().is_none());
    assert!(states(&p)
        .iter()
        .all(|&s| s == DriveState::OperationEnabled));
}

/// One emulator that several masters use in turn, as a bus outlives
/// the runs on it.
#[derive(Clone)]
struct SharedBus(Arc<Mutex<EmulatorBus>>);

impl CanTransport for SharedBus {
    fn send(&mut self, f: &CanFrame) -> Result<(), TransportError> {
        self.0.lock().unwrap().send(f)
    }
    fn recv_timeout(&mut self, t: Duration) -> Result<Option<CanFrame>, TransportError> {
        self.0.lock().unwrap().recv_timeout(t)
    }
    fn try_recv(&mut self) -> Result<Option<CanFrame>, TransportError> {
        self.0.lock().unwrap().try_recv()
    }
}

#[test]
fn without_a_node_reset_a_faulted_drive_needs_the_operators_fault_reset() {
    let s = start();
    let mut emu = EmuConfig::paper(&s);
    emu.overcurrent = Some(Overcurrent {
        node: 6,
        at_s: 0.02,
    });
    let bus = SharedBus(Arc::new(Mutex::new(EmulatorBus::new(
        Emulator::new(emu).unwrap(),
    ))));
    let mut p = CanopenPlant::with_transport(config(&s), bus.clone()).unwrap();
    while p.stop_reason().is_none() {
        p.cycle(s.hold_torques).unwrap();
    }
    p.shutdown().unwrap();
    assert!(p.end_states()[5].starts_with("node 6: Fault (statusword 0x"));
    assert!(p.end_states()[5].ends_with("NMT Stopped"));
    drop(p);
    // The next start without NMT reset: the drives, NMT Stopped, are
    // brought to Pre-operational for their SDO configuration, and the
    // faulted one refuses start-up without the operator's order.
    let mut cfg = config(&s);
    cfg.reset_nodes_at_start = false;
    let e = CanopenPlant::with_transport(cfg.clone(), bus.clone()).unwrap_err();
    assert!(
        matches!(
            e,
            CanopenError::DriveFault {
                node: 6,
                error_code: emcy_codes::OVERCURRENT
            }
        ),
        "{e}"
    );
    cfg.clear_faults_at_start = true;
    let p = CanopenPlant::with_transport(cfg, bus.clone()).unwrap();
    assert!(p
        .drives()
        .iter()
        .all(|d| d.state == DriveState::OperationEnabled));
}

#[test]
fn a_non_finite_command_is_refused() {
    let s = start();
    let mut p = plant_with(EmuConfig::paper(&s), &s).unwrap();
    let hold = p.targets();
    let r = p.cycle([f64::NAN, 0.0, 0.0, 0.0, 0.0]).unwrap();
    assert_eq!(r.flags, flags::COMMAND_REFUSED);
    assert_eq!(p.targets(), hold);
    let r = p.cycle([0.0, 5.0, 0.0, 0.0, 0.0]).unwrap();
    assert_eq!(r.flags & flags::TENSION_SATURATED, flags::TENSION_SATURATED);
}

#[test]
fn bus_load_rule() {
    assert_eq!(BusLoad::frame_bits(0), 55.0);
    assert_eq!(BusLoad::frame_bits(4), 95.0);
    assert_eq!(BusLoad::frame_bits(8), 135.0);
    let mut c = CanopenConfig::new(Bus::SocketCan {
        interface: "can0".into(),
    });
    let l = c.bus_load();
    assert_eq!(l.bits_per_cycle, 55.0 + 8.0 * (95.0 + 135.0));
    assert!(
        l.load < 0.6 && l.max_rate_hz > 350.0 && l.max_rate_hz < 450.0,
        "{l:?}"
    );
    c.validate().unwrap();
    c.cycle_period = Duration::from_millis(1);
    let e = c.validate().unwrap_err().to_string();
    assert!(
        e.contains("1000 Hz") && e.contains("highest rate that fits is 4"),
        "{e}"
    );
}

use crate::canopen::emcy as emcy_codes;
