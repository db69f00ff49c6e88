//! One emulated drive: its object dictionary, NMT, CiA 402 state machine,
//! stop ramps and PDOs; the [`super::Emulator`] holds eight.

use crate::can::CanFrame;
use crate::canopen::cia402::DriveState;
use crate::canopen::emcy::{self, Emergency};
use crate::canopen::nmt::{self, NmtCommand, NmtState};
use crate::canopen::pdo::{Tpdo1, COB_ID_INVALID};
use crate::canopen::sdo::{self, ObjectDictionary, SdoServer};
use crate::canopen::{cob, obj, MODE_CST};
use std::time::{Duration, Instant};

use super::EmuConfig;

#[derive(Debug, Clone)]
pub(super) struct Pdo {
    pub(super) cob_id: u32,
    pub(super) transmission: u8,
    pub(super) map: [u32; 8],
    pub(super) count: u8,
    /// Sub 3: the shortest time between two event-driven TPDOs, 100 µs.
    inhibit_100us: u16,
    /// Sub 5: an event-driven TPDO goes out at least this often, ms (0: off).
    pub(super) event_timer_ms: u16,
    /// The data last sent and when (TPDO only).
    pub(super) last_sent: Option<(Vec<u8>, Instant)>,
}

/// The manufacturer device name 0x1008: more than 4 bytes, so it is read
/// by segmented upload.
pub const DEVICE_NAME: &str = "hand drive-emu";

/// 0x6007 = -1, the emulator's own (manufacturer-specific) reaction to a
/// lost master: halt as 0x605D says, staying in Operation enabled.
pub const ABORT_CONNECTION_HALT: i16 = -1;

impl Pdo {
    pub(super) fn new(cob: u16) -> Self {
        Pdo {
            cob_id: u32::from(cob) | COB_ID_INVALID,
            transmission: 0xFF,
            map: [0; 8],
            count: 0,
            inhibit_100us: 0,
            event_timer_ms: 0,
            last_sent: None,
        }
    }
    pub(super) fn valid(&self) -> bool {
        self.cob_id & COB_ID_INVALID == 0
    }
}

#[derive(Debug, Clone)]
pub(super) struct Drive {
    pub(super) node: u8,
    pub(super) identity: [u32; 4],
    pub(super) supported_modes: u32,
    pub(super) rated_torque: u32,
    pub(super) nmt: NmtState,
    pub(super) cycle_period_us: u32,
    pub(super) consumer: u32,
    pub(super) producer_ms: u16,
    pub(super) rpdo: Pdo,
    pub(super) tpdo: Pdo,
    pub(super) abort_option: i16,
    pub(super) error_code: u16,
    pub(super) error_register: u8,
    pub(super) controlword: u16,
    pub(super) state: DriveState,
    pub(super) mode: i8,
    pub(super) position: i32,
    pub(super) target_torque: i16,
    pub(super) torque_actual: i16,
    pub(super) latched: Option<[u8; 8]>,
    pub(super) master_seen: Option<Instant>,
    pub(super) hb_tripped: bool,
    pub(super) next_heartbeat: Option<Instant>,
    pub(super) sync_count: u32,
    pub(super) sdo: SdoServer,
    /// 0x100C guard time, ms, and 0x100D life time factor: node guarding.
    pub(super) guard_time_ms: u16,
    pub(super) life_time_factor: u8,
    pub(super) guard_toggle: bool,
    pub(super) guard_seen: Option<Instant>,
    pub(super) guard_tripped: bool,
    /// 0x605A, 0x605D, 0x605E: what quick stop, halt and a fault do.
    pub(super) quick_stop_option: i16,
    pub(super) halt_option: i16,
    pub(super) fault_reaction_option: i16,
    /// 0x6087 torque slope, ‰ of the rated torque per second (0: no ramp).
    pub(super) torque_slope: u32,
    /// A stop ramp under way: the torque falls to 0 at the slope, then the
    /// drive enters this state.
    pub(super) ramp: Option<DriveState>,
    /// Halted (0x6007 = -1): no torque in Operation enabled.
    pub(super) halted: bool,
}

/// Object sizes and access: (size in bytes, writable, RPDO-mappable,
/// TPDO-mappable).
pub(super) fn object(index: u16, sub: u8) -> Result<(u8, bool, bool, bool), u32> {
    let r = match (index, sub) {
        (0x1000, 0) => (4, false, false, false),
        (0x1001, 0) => (1, false, false, true),
        (0x1006, 0) => (4, true, false, false),
        (0x1008, 0) => (DEVICE_NAME.len() as u8, false, false, false),
        (0x100C, 0) => (2, true, false, false),
        (0x100D, 0) => (1, true, false, false),
        (0x1016, 0) => (1, false, false, false),
        (0x1016, 1) => (4, true, false, false),
        (0x1017, 0) => (2, true, false, false),
        (0x1018, 0) => (1, false, false, false),
        (0x1018, 1..=4) => (4, false, false, false),
        (0x1400 | 0x1800, 0) => (1, false, false, false),
        (0x1400 | 0x1800, 1) => (4, true, false, false),
        (0x1400 | 0x1800, 2) => (1, true, false, false),
        (0x1800, 3 | 5) => (2, true, false, false),
        (0x1600 | 0x1A00, 0) => (1, true, false, false),
        (0x1600 | 0x1A00, 1..=8) => (4, true, false, false),
        (0x6007 | 0x605A | 0x605D | 0x605E, 0) => (2, true, false, false),
        (0x6087, 0) => (4, true, false, false),
        (0x603F, 0) => (2, false, false, true),
        (0x6040, 0) => (2, true, true, false),
        (0x6041, 0) => (2, false, false, true),
        (0x6060, 0) => (1, true, true, false),
        (0x6061, 0) => (1, false, false, true),
        (0x6064, 0) => (4, false, false, true),
        (0x6071, 0) => (2, true, true, false),
        (0x6076, 0) => (4, false, false, false),
        (0x6077, 0) => (2, false, false, true),
        (0x6502, 0) => (4, false, false, false),
        (0x1000 | 0x1001 | 0x1006 | 0x1008 | 0x100C | 0x100D, _)
        | (0x1016 | 0x1017 | 0x1018 | 0x605A | 0x605D | 0x605E | 0x6087, _)
        | (0x1400 | 0x1600 | 0x1800 | 0x1A00, _)
        | (0x6007 | 0x603F | 0x6040 | 0x6041 | 0x6060 | 0x6061, _)
        | (0x6064 | 0x6071 | 0x6076 | 0x6077 | 0x6502, _) => return Err(sdo::ABORT_NO_SUB),
        _ => return Err(sdo::ABORT_NO_OBJECT),
    };
    Ok(r)
}

impl Drive {
    pub(super) fn new(node: u8, cfg: &EmuConfig) -> Self {
        let o = cfg.overrides.iter().find(|o| o.node == node);
        Drive {
            node,
            identity: [
                o.and_then(|o| o.vendor_id).unwrap_or(cfg.vendor_id),
                cfg.product_code,
                cfg.revision,
                0x0000_1000 + u32::from(node),
            ],
            supported_modes: o
                .and_then(|o| o.supported_modes)
                .unwrap_or(cfg.supported_modes),
            rated_torque: cfg.rated_torque_mnm,
            nmt: NmtState::PreOperational,
            cycle_period_us: 0,
            consumer: 0,
            producer_ms: 0,
            rpdo: Pdo::new(cob::RPDO1 + u16::from(node)),
            tpdo: Pdo::new(cob::TPDO1 + u16::from(node)),
            abort_option: 1,
            error_code: 0,
            error_register: 0,
            controlword: 0,
            state: DriveState::SwitchOnDisabled,
            mode: 0,
            position: 0,
            target_torque: 0,
            torque_actual: 0,
            latched: None,
            master_seen: None,
            hb_tripped: false,
            next_heartbeat: None,
            sync_count: 0,
            sdo: SdoServer::new(),
            guard_time_ms: 0,
            life_time_factor: 0,
            guard_toggle: false,
            guard_seen: None,
            guard_tripped: false,
            // Stay in Quick stop active, the torque removed at once (the
            // quick stop ramp in torque mode here), until the master says.
            quick_stop_option: 6,
            halt_option: 1,
            fault_reaction_option: 2,
            torque_slope: 0,
            ramp: None,
            halted: false,
        }
    }

    pub(super) fn get(&self, index: u16, sub: u8) -> Result<u32, u32> {
        object(index, sub)?;
        let pdo = |p: &Pdo, s: u8| match s {
            0 if p.cob_id & 0x780 == u32::from(cob::TPDO1) => 5,
            0 => 2,
            1 => p.cob_id,
            3 => u32::from(p.inhibit_100us),
            5 => u32::from(p.event_timer_ms),
            _ => u32::from(p.transmission),
        };
        let map = |p: &Pdo, s: u8| {
            if s == 0 {
                u32::from(p.count)
            } else {
                p.map[s as usize - 1]
            }
        };
        Ok(match index {
            0x1000 => 0x0002_0192,
            0x1001 => u32::from(self.error_register),
            0x1006 => self.cycle_period_us,
            0x100C => u32::from(self.guard_time_ms),
            0x100D => u32::from(self.life_time_factor),
            0x1016 => {
                if sub == 0 {
                    1
                } else {
                    self.consumer
                }
            }
            0x1017 => u32::from(self.producer_ms),
            0x1018 => {
                if sub == 0 {
                    4
                } else {
                    self.identity[sub as usize - 1]
                }
            }
            0x1400 => pdo(&self.rpdo, sub),
            0x1800 => pdo(&self.tpdo, sub),
            0x1600 => map(&self.rpdo, sub),
            0x1A00 => map(&self.tpdo, sub),
            0x6007 => self.abort_option as u16 as u32,
            0x605A => self.quick_stop_option as u16 as u32,
            0x605D => self.halt_option as u16 as u32,
            0x605E => self.fault_reaction_option as u16 as u32,
            0x6087 => self.torque_slope,
            0x603F => u32::from(self.error_code),
            0x6040 => u32::from(self.controlword),
            0x6041 => u32::from(self.statusword()),
            0x6060 | 0x6061 => self.mode as u8 as u32,
            0x6064 => self.position as u32,
            0x6071 => self.target_torque as u16 as u32,
            0x6076 => self.rated_torque,
            0x6077 => self.torque_actual as u16 as u32,
            0x6502 => self.supported_modes,
            _ => return Err(sdo::ABORT_NO_OBJECT),
        })
    }

    pub(super) fn statusword(&self) -> u16 {
        // Bit 9 (remote): the controlword is obeyed.
        self.state.statusword_bits() | 0x0200
    }

    pub(super) fn set(
        &mut self,
        index: u16,
        sub: u8,
        v: u32,
        now: Instant,
        ev: &mut Vec<String>,
        out: &mut Vec<CanFrame>,
    ) -> Result<(), u32> {
        let (_, writable, _, _) = object(index, sub)?;
        if !writable {
            return Err(sdo::ABORT_READ_ONLY);
        }
        match (index, sub) {
            (0x1006, _) => self.cycle_period_us = v,
            (0x100C, _) => self.guard_time_ms = v as u16,
            (0x100D, _) => self.life_time_factor = v as u8,
            (0x1016, _) => {
                self.consumer = v;
                self.master_seen = None;
                self.hb_tripped = false;
            }
            (0x1017, _) => {
                self.producer_ms = v as u16;
                self.next_heartbeat = (v > 0).then(|| now + Duration::from_millis(u64::from(v)));
            }
            (0x1400 | 0x1800, 1) => {
                let p = if index == 0x1400 {
                    &mut self.rpdo
                } else {
                    &mut self.tpdo
                };
                if p.valid() && v & COB_ID_INVALID == 0 && (v & 0x7FF) != (p.cob_id & 0x7FF) {
                    return Err(sdo::ABORT_VALUE);
                }
                p.cob_id = v;
            }
            (0x1800, 3) => self.tpdo.inhibit_100us = v as u16,
            (0x1800, 5) => self.tpdo.event_timer_ms = v as u16,
            (0x1400 | 0x1800, _) => {
                // 0 acyclic synchronous, 1..=240 every n-th SYNC, 254/255
                // event-driven; 241..=251 are reserved, and 252/253 (on
                // RTR only) are not served here.
                let t = v as u8;
                if !matches!(t, 0..=240 | 254 | 255) {
                    return Err(sdo::ABORT_VALUE);
                }
                let p = if index == 0x1400 {
                    &mut self.rpdo
                } else {
                    &mut self.tpdo
                };
                p.transmission = t;
                p.last_sent = None;
            }
            (0x1600 | 0x1A00, s) => self.set_mapping(index == 0x1600, s, v)?,
            (0x6007 | 0x605A | 0x605D | 0x605E, _) => {
                let o = v as u16 as i16;
                let valid = match index {
                    0x6007 => (ABORT_CONNECTION_HALT..=3).contains(&o),
                    0x605A => (0..=8).contains(&o),
                    0x605D => (1..=4).contains(&o),
                    _ => (0..=4).contains(&o),
                };
                if !valid {
                    return Err(sdo::ABORT_VALUE);
                }
                match index {
                    0x6007 => self.abort_option = o,
                    0x605A => self.quick_stop_option = o,
                    0x605D => self.halt_option = o,
                    _ => self.fault_reaction_option = o,
                }
            }
            (0x6087, _) => self.torque_slope = v,
            (0x6040, _) => self.controlword_in(v as u16, ev, out),
            (0x6060, _) => {
                let m = v as u8 as i8;
                if !(1..=10).contains(&m) || self.supported_modes & (1 << (m - 1)) == 0 {
                    return Err(sdo::ABORT_VALUE);
                }
                self.mode = m;
            }
            (0x6071, _) => self.target_torque = v as u16 as i16,
            _ => return Err(sdo::ABORT_READ_ONLY),
        }
        Ok(())
    }

    /// Writes sub `s` of the RPDO (`rx`) or TPDO mapping: entries only
    /// while the PDO is invalid and its count 0; the count checks them.
    pub(super) fn set_mapping(&mut self, rx: bool, s: u8, v: u32) -> Result<(), u32> {
        let p = if rx { &mut self.rpdo } else { &mut self.tpdo };
        if p.valid() {
            return Err(sdo::ABORT_DEVICE_STATE);
        }
        if s == 0 {
            if v > 8 {
                return Err(0x0609_0031);
            }
            let mut bits = 0u32;
            for &e in &p.map[..v as usize] {
                let (size, _, rmap, tmap) = object((e >> 16) as u16, (e >> 8) as u8)
                    .map_err(|_| sdo::ABORT_NOT_MAPPABLE)?;
                if !(if rx { rmap } else { tmap }) || u32::from(size) * 8 != e & 0xFF {
                    return Err(sdo::ABORT_NOT_MAPPABLE);
                }
                bits += e & 0xFF;
            }
            if bits > 64 {
                return Err(sdo::ABORT_PDO_LENGTH);
            }
            p.count = v as u8;
        } else {
            if p.count != 0 {
                return Err(sdo::ABORT_DEVICE_STATE);
            }
            p.map[s as usize - 1] = v;
        }
        Ok(())
    }

    pub(super) fn controlword_in(
        &mut self,
        word: u16,
        ev: &mut Vec<String>,
        out: &mut Vec<CanFrame>,
    ) {
        let before = self.state;
        self.state = self.state.on_controlword(word, self.controlword);
        self.controlword = word;
        if before == DriveState::Fault && self.state != DriveState::Fault {
            self.error_code = 0;
            self.error_register = 0;
            // CiA 301: the error is gone, say so (EMCY 0x0000).
            self.emergency(emcy::NO_ERROR, 0, out);
            ev.push(format!("node {}: fault reset (EMCY 0x0000)", self.node));
        }
        if before != self.state {
            self.ramp = None;
            self.halted = false;
            if before == DriveState::OperationEnabled && self.state == DriveState::QuickStopActive {
                self.quick_stop();
            }
        }
        self.update_torque();
    }

    pub(super) fn update_torque(&mut self) {
        if self.ramp.is_some() {
            // The stop ramp owns the torque until it ends.
            return;
        }
        self.torque_actual = if self.state.torque_enabled() && self.mode == MODE_CST && !self.halted
        {
            self.target_torque
        } else {
            0
        };
    }

    /// Starts a stop: the torque falls to 0 at the torque slope 0x6087
    /// (`slow`), or at once, then the drive enters `then`.
    pub(super) fn stop_ramp(&mut self, slow: bool, then: DriveState) {
        if slow && self.torque_slope > 0 && self.torque_actual != 0 {
            self.ramp = Some(then);
        } else {
            self.ramp = None;
            self.torque_actual = 0;
            self.state = then;
        }
    }

    /// Operation enabled → Quick stop active, as 0x605A says. In torque
    /// mode the slow-down ramp (1, 5) is the torque slope 0x6087; the quick
    /// stop ramp and the current and voltage limits (2–4, 6–8) remove the
    /// torque at once, since this emulation has no velocity loop to follow
    /// the quick stop deceleration 0x6085; 0 lets the motor coast. 1–4 end
    /// in Switch on disabled, 5–8 stay in Quick stop active.
    pub(super) fn quick_stop(&mut self) {
        self.state = DriveState::QuickStopActive;
        let then = if (5..=8).contains(&self.quick_stop_option) {
            DriveState::QuickStopActive
        } else {
            DriveState::SwitchOnDisabled
        };
        self.stop_ramp(matches!(self.quick_stop_option, 1 | 5), then);
    }

    /// Advances a stop ramp by `dt` seconds.
    pub(super) fn tick(&mut self, dt: f64) {
        let Some(then) = self.ramp else { return };
        let step = (f64::from(self.torque_slope) * dt).round().max(1.0);
        let t = f64::from(self.torque_actual);
        self.torque_actual = if t.abs() <= step {
            0
        } else {
            (t - step * t.signum()) as i16
        };
        if self.torque_actual == 0 {
            self.ramp = None;
            self.state = then;
        }
    }

    pub(super) fn emergency(&mut self, code: u16, register: u8, out: &mut Vec<CanFrame>) {
        self.error_register |= register;
        if self.nmt == NmtState::Stopped {
            // CiA 301: a stopped node sends no EMCY.
            return;
        }
        out.push(
            Emergency {
                node: self.node,
                code,
                register: self.error_register,
                vendor: [0; 5],
            }
            .frame(),
        );
    }

    /// A fault: EMCY, then the fault reaction 0x605E where `reaction`
    /// (1 slows down on the torque slope through Fault reaction active;
    /// anything else removes the torque at once), then Fault.
    pub(super) fn fault(
        &mut self,
        code: u16,
        register: u8,
        reaction: bool,
        out: &mut Vec<CanFrame>,
    ) {
        self.emergency(code, register, out);
        self.enter_fault(code, reaction);
    }

    /// The fault's state change without its EMCY (already sent).
    pub(super) fn enter_fault(&mut self, code: u16, reaction: bool) {
        self.error_code = code;
        self.halted = false;
        let slow = reaction && self.fault_reaction_option == 1 && self.state.torque_enabled();
        if slow {
            self.state = DriveState::FaultReactionActive;
        }
        self.stop_ramp(slow, DriveState::Fault);
        self.update_torque();
    }

    /// What 0x6007 says to do when the master is lost.
    pub(super) fn abort_connection(&mut self) {
        match self.abort_option {
            // The caller sent the EMCY 0x8130 already.
            1 => self.enter_fault(emcy::HEARTBEAT_ERROR, true),
            2 if !matches!(
                self.state,
                DriveState::Fault | DriveState::NotReadyToSwitchOn
            ) =>
            {
                self.ramp = None;
                self.state = DriveState::SwitchOnDisabled;
            }
            3 => match self.state {
                DriveState::OperationEnabled => self.quick_stop(),
                DriveState::ReadyToSwitchOn | DriveState::SwitchedOn => {
                    self.state = DriveState::SwitchOnDisabled
                }
                _ => {}
            },
            ABORT_CONNECTION_HALT if self.state == DriveState::OperationEnabled => {
                // 0x605D: 1 on the slow-down ramp (torque slope), 2–4 at once.
                self.halted = true;
                self.stop_ramp(self.halt_option == 1, DriveState::OperationEnabled);
            }
            _ => {}
        }
        self.update_torque();
    }

    /// The master is lost (its `watch`, heartbeat or node guarding, timed
    /// out): EMCY 0x8130, then the reaction of 0x6007. Returns the event.
    pub(super) fn lose_master(&mut self, watch: &str, out: &mut Vec<CanFrame>) -> String {
        self.emergency(emcy::HEARTBEAT_ERROR, 0x11, out);
        let before = self.state;
        self.abort_connection();
        format!(
            "node {}: {watch} lost (EMCY 0x8130); abort connection option {}: {before} → {}",
            self.node, self.abort_option, self.state
        )
    }

    pub(super) fn nmt_command(&mut self, c: NmtCommand, cfg: &EmuConfig, out: &mut Vec<CanFrame>) {
        let operational = self.nmt == NmtState::Operational;
        let was_stopped = self.nmt == NmtState::Stopped;
        match c {
            NmtCommand::Start => self.nmt = NmtState::Operational,
            NmtCommand::Stop => self.nmt = NmtState::Stopped,
            NmtCommand::PreOperational => self.nmt = NmtState::PreOperational,
            NmtCommand::ResetNode | NmtCommand::ResetCommunication => {
                let app = (
                    self.state,
                    self.mode,
                    self.error_code,
                    self.error_register,
                    self.abort_option,
                );
                *self = Drive::new(self.node, cfg);
                if c == NmtCommand::ResetCommunication {
                    (
                        self.state,
                        self.mode,
                        self.error_code,
                        self.error_register,
                        self.abort_option,
                    ) = app;
                }
                out.push(nmt::heartbeat_frame(self.node, NmtState::BootUp));
                return;
            }
        }
        if was_stopped && self.nmt != NmtState::Stopped {
            // Out of Stopped, where nothing watched the master, the
            // consumer starts over: it waits for the master's next
            // heartbeat (or guard request) instead of timing out at once
            // on the last one heard before the stop.
            self.master_seen = None;
            self.guard_seen = None;
        }
        if operational
            && self.nmt != NmtState::Operational
            && self.state == DriveState::OperationEnabled
        {
            self.abort_connection();
        }
    }

    /// Serves an SDO request frame through the drive's server.
    pub(super) fn sdo_frame(
        &mut self,
        f: &CanFrame,
        now: Instant,
        out: &mut Vec<CanFrame>,
        ev: &mut Vec<String>,
    ) {
        let mut server = std::mem::take(&mut self.sdo);
        let mut od = DriveDictionary {
            drive: self,
            now,
            ev,
            out: Vec::new(),
        };
        let reply = server.handle(od.drive.node, f, &mut od, now);
        let side = od.out;
        self.sdo = server;
        out.extend(reply);
        out.extend(side);
    }

    pub(super) fn rpdo_data(&mut self, data: &[u8], out: &mut Vec<CanFrame>, ev: &mut Vec<String>) {
        if !self.rpdo_long_enough(data, out) {
            return;
        }
        let mut d = [0u8; 8];
        d[..data.len()].copy_from_slice(data);
        if self.rpdo.transmission <= 240 {
            self.latched = Some(d);
        } else {
            self.apply_rpdo(&d, ev, out);
        }
    }

    pub(super) fn rpdo_long_enough(&mut self, data: &[u8], out: &mut Vec<CanFrame>) -> bool {
        let need: u32 = self.rpdo.map[..self.rpdo.count as usize]
            .iter()
            .map(|e| e & 0xFF)
            .sum::<u32>()
            / 8;
        if (data.len() as u32) < need {
            self.emergency(emcy::PDO_LENGTH, 0x10, out);
            return false;
        }
        true
    }

    pub(super) fn apply_rpdo(
        &mut self,
        d: &[u8; 8],
        ev: &mut Vec<String>,
        out: &mut Vec<CanFrame>,
    ) {
        let mut at = 0usize;
        let mut new_cw = None;
        for &e in &self.rpdo.map[..self.rpdo.count as usize] {
            let bytes = (e & 0xFF) as usize / 8;
            let mut v = [0u8; 4];
            v[..bytes].copy_from_slice(&d[at..at + bytes]);
            at += bytes;
            let v = u32::from_le_bytes(v);
            match (e >> 16) as u16 {
                obj::CONTROLWORD => new_cw = Some(v as u16),
                obj::TARGET_TORQUE => self.target_torque = v as u16 as i16,
                obj::MODES_OF_OPERATION => {
                    let m = v as u8 as i8;
                    if (1..=10).contains(&m) && self.supported_modes & (1 << (m - 1)) != 0 {
                        self.mode = m;
                    }
                }
                _ => {}
            }
        }
        match new_cw {
            Some(c) => self.controlword_in(c, ev, out),
            None => self.update_torque(),
        }
    }

    /// Node guarding's life time (guard time × life time factor), if on.
    pub(super) fn life_time(&self) -> Option<Duration> {
        let ms = u64::from(self.guard_time_ms) * u64::from(self.life_time_factor);
        (ms > 0).then(|| Duration::from_millis(ms))
    }

    pub(super) fn send_tpdo(&mut self, now: Instant, out: &mut Vec<CanFrame>) {
        let f = self.tpdo_frame();
        self.tpdo.last_sent = Some((f.payload().to_vec(), now));
        out.push(f);
    }

    /// When the event-driven TPDO is due (at once if never sent): after
    /// the inhibit time if the data changed, after the event timer if not.
    pub(super) fn event_tpdo_due(&self, now: Instant) -> Option<Instant> {
        let Some((last, at)) = &self.tpdo.last_sent else {
            return Some(now);
        };
        let inhibit = Duration::from_micros(u64::from(self.tpdo.inhibit_100us) * 100);
        if self.tpdo_frame().payload() != &last[..] {
            return Some(*at + inhibit);
        }
        (self.tpdo.event_timer_ms > 0)
            .then(|| *at + Duration::from_millis(u64::from(self.tpdo.event_timer_ms)).max(inhibit))
    }

    /// [`Drive::event_tpdo_due`] once sent (before, the next poll sends it).
    pub(super) fn event_tpdo_due_at(&self) -> Option<Instant> {
        self.tpdo
            .last_sent
            .as_ref()
            .and_then(|(_, at)| self.event_tpdo_due(*at))
    }

    pub(super) fn tpdo_frame(&self) -> CanFrame {
        if self.tpdo.count == 3 && self.tpdo.map[..3] == crate::canopen::pdo::TPDO1_MAPPING {
            return Tpdo1 {
                statusword: self.statusword(),
                position: self.position,
                torque: self.torque_actual,
            }
            .frame(self.node);
        }
        let mut d = Vec::with_capacity(8);
        for &e in &self.tpdo.map[..self.tpdo.count as usize] {
            let v = self.get((e >> 16) as u16, (e >> 8) as u8).unwrap_or(0);
            d.extend_from_slice(&v.to_le_bytes()[..(e & 0xFF) as usize / 8]);
        }
        CanFrame::data((self.tpdo.cob_id & 0x7FF) as u16, &d).expect("at most 64 mapped bits")
    }
}

/// A drive's object dictionary as its SDO server sees it: values in the
/// little-endian bytes of their type, sizes checked, writes acted on.
struct DriveDictionary<'a> {
    drive: &'a mut Drive,
    now: Instant,
    ev: &'a mut Vec<String>,
    out: Vec<CanFrame>,
}

impl ObjectDictionary for DriveDictionary<'_> {
    fn read(&mut self, index: u16, sub: u8) -> Result<Vec<u8>, u32> {
        let (size, ..) = object(index, sub)?;
        if (index, sub) == (0x1008, 0) {
            return Ok(DEVICE_NAME.as_bytes().to_vec());
        }
        let v = self.drive.get(index, sub)?;
        Ok(v.to_le_bytes()[..usize::from(size)].to_vec())
    }

    fn write(&mut self, index: u16, sub: u8, data: &[u8]) -> Result<(), u32> {
        let (size, writable, ..) = object(index, sub)?;
        if !writable {
            return Err(sdo::ABORT_READ_ONLY);
        }
        if data.len() != usize::from(size) {
            return Err(sdo::ABORT_LENGTH);
        }
        let mut v = [0u8; 4];
        v[..data.len()].copy_from_slice(data);
        self.drive.set(
            index,
            sub,
            u32::from_le_bytes(v),
            self.now,
            self.ev,
            &mut self.out,
        )
    }
}
