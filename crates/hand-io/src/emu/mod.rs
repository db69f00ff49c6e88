//! An emulator of the hand's 8 CiA 402 drives, backed by the simulated
//! hand through the tendon mapping, so that the master can be proven here
//! where no CAN hardware exists.
//!
//! Each emulated drive has the object dictionary the master touches
//! (identity, supported modes, rated torque, cycle period, heartbeat
//! producer and consumer, PDO communication and mapping, abort connection,
//! quick stop, halt and fault reaction option codes, torque slope,
//! controlword/statusword, modes, position, torques) and a device name, an
//! NMT state machine with boot-up, an SDO server with expedited and
//! segmented transfers ([`SdoServer`](crate::canopen::sdo::SdoServer), which aborts a transfer
//! its client abandoned with 0x05040000), node guarding, the CiA 402
//! state machine, PDOs (RPDO data acted on at the next SYNC; TPDOs of
//! transmission type 0, 1–240 and 254/255), a heartbeat producer, and the
//! drive-side watchdog: when the master's heartbeat stops for the consumer
//! time of 0x1016 (or its guarding for the life time), the drive sends EMCY
//! 0x8130 and applies 0x6007. In torque mode a stop ramps the torque down
//! on the torque slope 0x6087 where the option code asks for the slow-down
//! ramp, and removes it at once otherwise.
//!
//! Once the master is lost, no SYNC comes: the drives and the hand then
//! run on the emulator's own clock, one cycle period per period of the
//! time given to [`Emulator::poll`], so that what the object does after
//! the master died can be seen (and tested on simulated time).
//!
//! The motor torques the drives apply move [`HandSim`], the paper's hand
//! (`hand_model::Hand`) integrated by RK4, and the encoder positions they
//! report come from its joint angles through the same tendon geometry.
//! The hand is SYNC-driven: each SYNC advances it by the cycle period of
//! 0x1006 with the torques applied since the previous SYNC, so the
//! emulator runs in lockstep with the master however fast or slow the
//! master cycles. It starts at the paper's initial grasp and is held there
//! (as by a fixture) until every drive has reached Operation enabled:
//! without torque the fingers would drop the object before the master had
//! a chance to hold it.
//!
//! [`Emulator`] is pure (time is passed in); [`EmulatorBus`] puts it behind
//! [`CanTransport`](crate::can::CanTransport) in memory for tests, and [`run`] serves it over a
//! cannelloni UDP endpoint with fault injection (frame drop, delay,
//! reorder), which is what the `drive-emu` binary does.

// Index loops over joints, motors and pairs read as the maths they implement.
#![allow(clippy::needless_range_loop)]

mod drive;
mod hand;
mod link;

pub use drive::{ABORT_CONNECTION_HALT, DEVICE_NAME};
pub use hand::{grasp_start, paper_start, HandSim, PaperStart};
pub use link::{run, DropFilter, EmulatorBus, LinkFaults, RunSummary};

use crate::can::{CanFrame, FrameKind};
use crate::canopen::cia402::DriveState;
use crate::canopen::emcy;
use crate::canopen::master::{EMULATOR_PRODUCT_CODE, EMULATOR_VENDOR_ID};
use crate::canopen::nmt::{self, NmtState};
use crate::canopen::{cob, MODE_CST, SUPPORTED_CST};
use crate::tendon::{TendonConfig, TendonError, MOTORS};
use crate::truth::GroundTruth;
use drive::Drive;
use hand_model::{Hand, HandState};
use std::time::{Duration, Instant};

/// A per-drive departure from the emulator's defaults, to test the
/// master's start-up checks.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct NodeOverride {
    /// The drive.
    pub node: u8,
    /// A different 0x1018:1.
    pub vendor_id: Option<u32>,
    /// A different 0x6502.
    pub supported_modes: Option<u32>,
}

/// An overcurrent to inject.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Overcurrent {
    /// The drive that faults.
    pub node: u8,
    /// When, in simulated time since the hand started moving, s.
    pub at_s: f64,
}

/// The emulator's configuration.
#[derive(Debug, Clone)]
pub struct EmuConfig {
    /// Node ids of motors 1..8.
    pub node_ids: [u8; MOTORS],
    /// 0x1018:1.
    pub vendor_id: u32,
    /// 0x1018:2.
    pub product_code: u32,
    /// 0x1018:3.
    pub revision: u32,
    /// 0x6502: CSP, CSV and CST by default.
    pub supported_modes: u32,
    /// Per-drive departures.
    pub overrides: Vec<NodeOverride>,
    /// 0x6076, mN·m.
    pub rated_torque_mnm: u32,
    /// Encoder increments per motor turn.
    pub encoder_increments_per_rev: f64,
    /// The wires (encoders zeroed at `tendon.joint_zero`).
    pub tendon: TendonConfig,
    /// The hand.
    pub hand: Hand,
    /// Where it starts.
    pub start: HandState,
    /// Cycle period used while 0x1006 is 0.
    pub default_period: Duration,
    /// Physics step, s.
    pub physics_step: f64,
    /// An overcurrent fault to inject.
    pub overcurrent: Option<Overcurrent>,
    /// Send the simulated object's pose behind the TPDOs of every SYNC
    /// ([`crate::truth`]): the simulated camera's view of a hand that only
    /// the emulator has. Off: the link carries what real drives send.
    pub ground_truth: bool,
}

impl EmuConfig {
    /// The paper's hand at its initial grasp, encoders zeroed there, drives
    /// 1..8 on nodes 1..8, 30 mN·m rated, 4096 increments per turn.
    pub fn paper(start: &PaperStart) -> Self {
        EmuConfig {
            node_ids: [1, 2, 3, 4, 5, 6, 7, 8],
            vendor_id: EMULATOR_VENDOR_ID,
            product_code: EMULATOR_PRODUCT_CODE,
            revision: 0x0001_0000,
            supported_modes: SUPPORTED_CST | 1 << 8 | 1 << 7,
            overrides: Vec::new(),
            rated_torque_mnm: 30,
            encoder_increments_per_rev: 4096.0,
            tendon: TendonConfig {
                joint_zero: start.joint_angles,
                ..TendonConfig::paper()
            },
            hand: start.hand.clone(),
            start: start.grasp.state,
            default_period: Duration::from_millis(4),
            physics_step: 1e-4,
            overcurrent: None,
            ground_truth: false,
        }
    }
}

/// The 8 emulated drives and the hand behind them.
#[derive(Debug, Clone)]
pub struct Emulator {
    cfg: EmuConfig,
    drives: Vec<Drive>,
    sim: HandSim,
    running: bool,
    overcurrent_done: bool,
    syncs: u64,
    events: Vec<String>,
    /// Since the master was lost: the drives' own clock (its start, and
    /// the cycles run on it), which moves the hand and the stop ramps
    /// while no SYNC comes.
    free_run: Option<(Instant, u64)>,
    /// Whether the stop after a lost master was reported.
    stop_reported: bool,
}

impl Emulator {
    /// The drives booting (their boot-up messages come from the first
    /// [`Emulator::poll`]).
    pub fn new(cfg: EmuConfig) -> Result<Self, TendonError> {
        let sim = HandSim::new(
            cfg.hand.clone(),
            cfg.start,
            cfg.tendon.clone(),
            cfg.rated_torque_mnm,
            cfg.encoder_increments_per_rev,
            cfg.physics_step,
        )?;
        let mut drives: Vec<Drive> = cfg.node_ids.iter().map(|&n| Drive::new(n, &cfg)).collect();
        let pos = sim.motor_increments();
        for (d, p) in drives.iter_mut().zip(pos) {
            d.position = p;
        }
        Ok(Emulator {
            drives,
            sim,
            running: false,
            overcurrent_done: false,
            syncs: 0,
            events: vec!["booting".into()],
            free_run: None,
            stop_reported: false,
            cfg,
        })
    }

    /// The boot-up message of every drive, to a peer that just became
    /// known (in place of the first [`Emulator::poll`]'s, if not yet sent).
    pub fn announce_boot_up(&mut self, out: &mut Vec<CanFrame>) {
        if self.events.first().is_some_and(|e| e == "booting") {
            self.events.remove(0);
        }
        out.extend(
            self.drives
                .iter()
                .map(|d| nmt::heartbeat_frame(d.node, NmtState::BootUp)),
        );
    }

    fn period(&self) -> f64 {
        match self.drives[0].cycle_period_us {
            0 => self.cfg.default_period.as_secs_f64(),
            us => f64::from(us) * 1e-6,
        }
    }

    /// Handles one frame from the master; replies go to `out`.
    pub fn on_frame(&mut self, f: &CanFrame, now: Instant, out: &mut Vec<CanFrame>) {
        if f.kind() == FrameKind::Remote {
            for d in &mut self.drives {
                if nmt::is_guard_request(f, d.node) {
                    out.push(nmt::guard_reply(d.node, d.nmt, d.guard_toggle));
                    d.guard_toggle = !d.guard_toggle;
                    d.guard_seen = Some(now);
                    if d.guard_tripped {
                        d.guard_tripped = false;
                        self.events
                            .push(format!("node {}: node guarding back", d.node));
                    }
                }
            }
            return;
        }
        let Some(id) = f.cob_id() else { return };
        if let Some((c, target)) = nmt::parse_command(f) {
            for d in &mut self.drives {
                if target == 0 || target == d.node {
                    d.nmt_command(c, &self.cfg, out);
                }
            }
            let pos = self.sim.motor_increments();
            for (d, p) in self.drives.iter_mut().zip(pos) {
                d.position = p;
            }
            return;
        }
        if id == cob::SYNC && f.payload().len() <= 1 {
            self.on_sync(now, out);
            return;
        }
        let events = &mut self.events;
        for d in &mut self.drives {
            if let Some((node, _)) = nmt::parse_heartbeat(f) {
                if d.consumer != 0 && u32::from(node) == (d.consumer >> 16) & 0x7F {
                    d.master_seen = Some(now);
                    if d.hb_tripped {
                        d.hb_tripped = false;
                        events.push(format!("node {}: master heartbeat back", d.node));
                    }
                }
                continue;
            }
            if d.nmt == NmtState::Stopped {
                continue;
            }
            if id == cob::SDO_RX + u16::from(d.node) {
                d.sdo_frame(f, now, out, events);
            } else if d.nmt == NmtState::Operational
                && d.rpdo.valid()
                && u32::from(id) == d.rpdo.cob_id & 0x7FF
            {
                d.rpdo_data(f.payload(), out, events);
            }
        }
    }

    /// One cycle of the drives and the hand: the hand moves `period` under
    /// the torques applied, then the stop ramps advance.
    fn advance_cycle(&mut self) {
        let period = self.period();
        if self.running {
            let torques: [i16; MOTORS] = std::array::from_fn(|k| self.drives[k].torque_actual);
            self.sim.advance(&torques, period);
            if let Some(e) = self.sim.lost() {
                let since = self.free_run.map_or(String::new(), |(_, done)| {
                    format!(
                        " ({} cycles, {:.0} ms, after the master was lost)",
                        done + 1,
                        (done + 1) as f64 * period * 1e3
                    )
                });
                self.events.push(format!(
                    "hand at t = {:.3} s{since}: {e}; the hand stays where it was",
                    self.sim.time()
                ));
                self.running = false;
            }
        }
        for d in &mut self.drives {
            d.tick(period);
        }
    }

    fn on_sync(&mut self, now: Instant, out: &mut Vec<CanFrame>) {
        self.syncs += 1;
        // The master's SYNC drives the hand again.
        self.free_run = None;
        self.advance_cycle();
        if let Some(oc) = self.cfg.overcurrent {
            if !self.overcurrent_done && self.running && self.sim.time() >= oc.at_s - 1e-9 {
                self.overcurrent_done = true;
                if let Some(d) = self.drives.iter_mut().find(|d| d.node == oc.node) {
                    d.fault(emcy::OVERCURRENT, 0x03, false, out);
                    self.events.push(format!(
                        "node {}: overcurrent injected at t = {:.3} s (EMCY 0x2310, Fault)",
                        oc.node,
                        self.sim.time()
                    ));
                }
            }
        }
        let pos = self.sim.motor_increments();
        let events = &mut self.events;
        for (d, p) in self.drives.iter_mut().zip(pos) {
            if d.nmt != NmtState::Operational {
                continue;
            }
            if let Some(data) = d.latched.take() {
                d.apply_rpdo(&data, events, out);
            }
            d.position = p;
        }
        if !self.running
            && self.sim.lost().is_none()
            && self
                .drives
                .iter()
                .all(|d| d.state == DriveState::OperationEnabled && d.mode == MODE_CST)
        {
            self.running = true;
            self.events
                .push("every drive enabled: the hand is released and moves".into());
        }
        for d in &mut self.drives {
            if d.nmt != NmtState::Operational || !d.tpdo.valid() {
                continue;
            }
            let send = match d.tpdo.transmission {
                // Acyclic synchronous: at the SYNC, if the data changed.
                0 => {
                    let f = d.tpdo_frame();
                    d.tpdo.last_sent.as_ref().map(|(l, _)| &l[..]) != Some(f.payload())
                }
                n @ 1..=240 => {
                    d.sync_count += 1;
                    d.sync_count % u32::from(n) == 0
                }
                _ => false,
            };
            if send {
                d.send_tpdo(now, out);
            }
        }
        self.event_tpdos(now, out);
        if self.cfg.ground_truth {
            let o = self.sim.observe();
            let truth = GroundTruth {
                time_s: self.sim.time(),
                object: o.object,
                object_rate: o.object_rate,
                d_n: o.d_n,
                d_t: o.d_t,
                lost: self.sim.lost().is_some(),
            };
            out.extend(truth.frames());
        }
    }

    /// Event-driven TPDOs (254, 255): sent when the mapped data changed,
    /// no sooner than the inhibit time after the last, and at least every
    /// event timer.
    fn event_tpdos(&mut self, now: Instant, out: &mut Vec<CanFrame>) {
        for d in &mut self.drives {
            if d.nmt == NmtState::Operational
                && d.tpdo.valid()
                && d.tpdo.transmission >= 254
                && d.event_tpdo_due(now).is_some_and(|t| t <= now)
            {
                d.send_tpdo(now, out);
            }
        }
    }

    /// Time-driven work: boot-up after start, heartbeats, the watchdog.
    pub fn poll(&mut self, now: Instant, out: &mut Vec<CanFrame>) {
        if self.events.first().is_some_and(|e| e == "booting") {
            self.events.remove(0);
            for d in &self.drives {
                out.push(nmt::heartbeat_frame(d.node, NmtState::BootUp));
            }
        }
        for d in &mut self.drives {
            if let Some(abort) = d.sdo.poll(d.node, now) {
                out.push(abort);
                self.events.push(format!(
                    "node {}: SDO transfer aborted (0x05040000): no request from the client for {} ms",
                    d.node,
                    d.sdo.timeout().as_millis()
                ));
            }
            if let Some(t) = d.next_heartbeat {
                if now >= t {
                    out.push(nmt::heartbeat_frame(d.node, d.nmt));
                    let p = Duration::from_millis(u64::from(d.producer_ms));
                    let next = t + p;
                    d.next_heartbeat = Some(if next <= now { now + p } else { next });
                }
            }
            let timeout = Duration::from_millis(u64::from(d.consumer & 0xFFFF));
            // In NMT Stopped (the master's orderly stop) the drive carries no
            // torque and may send no EMCY: nothing for the watchdog to do.
            let watched = d.nmt != NmtState::Stopped;
            if let Some(seen) = d.master_seen.filter(|_| watched) {
                if !d.hb_tripped
                    && !timeout.is_zero()
                    && now.saturating_duration_since(seen) > timeout
                {
                    d.hb_tripped = true;
                    self.events.push(d.lose_master("master heartbeat", out));
                }
            }
            if let Some(life) = d.life_time().filter(|_| watched && !d.guard_tripped) {
                if d.guard_seen
                    .is_some_and(|s| now.saturating_duration_since(s) > life)
                {
                    d.guard_tripped = true;
                    self.events.push(d.lose_master("node guarding", out));
                }
            }
        }
        self.free_run_to(now);
        self.event_tpdos(now, out);
    }

    /// Whether some drive lost its master (heartbeat or guarding).
    pub fn master_lost(&self) -> bool {
        self.drives.iter().any(|d| d.hb_tripped || d.guard_tripped)
    }

    /// Without SYNC after the master was lost, the drives and the hand run
    /// on their own clock, one cycle period at a time: a real hand does
    /// not wait for the master to fall.
    fn free_run_to(&mut self, now: Instant) {
        if !self.master_lost() {
            return;
        }
        let period = Duration::from_secs_f64(self.period());
        let (start, done) = *self.free_run.get_or_insert((now, 0));
        let due =
            (now.saturating_duration_since(start).as_nanos() / period.as_nanos().max(1)) as u64;
        for k in done..due {
            self.free_run = Some((start, k));
            self.advance_cycle();
            if !self.stop_reported && !self.stopping() && self.torques() == [0; MOTORS] {
                self.stop_reported = true;
                self.events.push(format!(
                    "every drive stopped {} cycles ({:.0} ms) after the master was lost: {}",
                    k + 1,
                    (k + 1) as f64 * period.as_secs_f64() * 1e3,
                    self.drives[0].state
                ));
            }
        }
        self.free_run = Some((start, due.max(done)));
        let pos = self.sim.motor_increments();
        for (d, p) in self.drives.iter_mut().zip(pos) {
            d.position = p;
        }
    }

    /// The earliest time [`Emulator::poll`] has work, if any.
    pub fn next_deadline(&self) -> Option<Instant> {
        self.drives
            .iter()
            .flat_map(|d| {
                let watched = d.nmt != NmtState::Stopped;
                let watchdog = d
                    .master_seen
                    .filter(|_| watched && !d.hb_tripped && d.consumer & 0xFFFF != 0)
                    .map(|s| s + Duration::from_millis(u64::from(d.consumer & 0xFFFF) + 1));
                let guard = d
                    .life_time()
                    .filter(|_| watched && !d.guard_tripped)
                    .and_then(|l| d.guard_seen.map(|s| s + l + Duration::from_millis(1)));
                let tpdo = (d.nmt == NmtState::Operational
                    && d.tpdo.valid()
                    && d.tpdo.transmission >= 254)
                    .then(|| d.event_tpdo_due_at())
                    .flatten();
                [d.next_heartbeat, watchdog, guard, tpdo, d.sdo.deadline()]
            })
            .flatten()
            .chain(self.free_run.map(|(start, done)| {
                start + Duration::from_secs_f64(self.period()) * (done as u32 + 1)
            }))
            .min()
    }

    /// Messages about what happened (faults, watchdog trips, the hand),
    /// taken out.
    pub fn take_events(&mut self) -> Vec<String> {
        let keep_boot = self.events.first().is_some_and(|e| e == "booting");
        let start = usize::from(keep_boot);
        self.events.drain(start..).collect()
    }

    /// The CiA 402 state of each drive.
    pub fn drive_states(&self) -> Vec<(u8, DriveState)> {
        self.drives.iter().map(|d| (d.node, d.state)).collect()
    }

    /// The NMT state of each drive.
    pub fn nmt_states(&self) -> Vec<(u8, NmtState)> {
        self.drives.iter().map(|d| (d.node, d.nmt)).collect()
    }

    /// Whether some drive is still on a stop ramp (torque falling).
    pub fn stopping(&self) -> bool {
        self.drives.iter().any(|d| d.ramp.is_some())
    }

    /// The torque each drive applies, ‰ of its rated torque.
    pub fn torques(&self) -> [i16; MOTORS] {
        std::array::from_fn(|k| self.drives[k].torque_actual)
    }

    /// The hand.
    pub fn sim(&self) -> &HandSim {
        &self.sim
    }

    /// SYNCs received.
    pub fn syncs(&self) -> u64 {
        self.syncs
    }

    /// Whether the hand is moving (every drive was enabled, grasp held).
    pub fn running(&self) -> bool {
        self.running
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::canopen::emcy::Emergency;
    use crate::canopen::nmt::NmtCommand;
    use crate::canopen::pdo::{Tpdo1, COB_ID_INVALID};
    use crate::canopen::sdo;

    fn start() -> PaperStart {
        paper_start(5.0, 0.1).unwrap()
    }

    fn ms(t: Instant, ms: u64) -> Instant {
        t + Duration::from_millis(ms)
    }

    /// The emulator after its boot-up, and its frames taken.
    fn booted() -> (Emulator, Instant) {
        let mut emu = Emulator::new(EmuConfig::paper(&start())).unwrap();
        let now = Instant::now();
        emu.poll(now, &mut Vec::new());
        (emu, now)
    }

    fn write(
        emu: &mut Emulator,
        node: u8,
        index: u16,
        sub: u8,
        data: &[u8],
        t: Instant,
    ) -> CanFrame {
        let mut out = Vec::new();
        emu.on_frame(&sdo::download_request(node, index, sub, data), t, &mut out);
        assert_eq!(out.len(), 1, "one answer to {index:04X}:{sub}: {out:?}");
        out[0]
    }

    fn write_ok(emu: &mut Emulator, node: u8, index: u16, sub: u8, data: &[u8], t: Instant) {
        assert_eq!(
            write(emu, node, index, sub, data, t),
            sdo::download_reply(node, index, sub),
            "{index:04X}:{sub}"
        );
    }

    /// Node 1's TPDO1 mapped as the master maps it, with transmission type
    /// `kind`, and the node started.
    fn tpdo_of_node_1(emu: &mut Emulator, kind: u8, t: Instant) {
        let cob = 0x181u32;
        write_ok(emu, 1, 0x1800, 1, &(cob | COB_ID_INVALID).to_le_bytes(), t);
        write_ok(emu, 1, 0x1800, 2, &[kind], t);
        write_ok(emu, 1, 0x1A00, 0, &[0], t);
        for (k, e) in crate::canopen::pdo::TPDO1_MAPPING.iter().enumerate() {
            write_ok(emu, 1, 0x1A00, k as u8 + 1, &e.to_le_bytes(), t);
        }
        write_ok(emu, 1, 0x1A00, 0, &[3], t);
        write_ok(emu, 1, 0x1800, 1, &cob.to_le_bytes(), t);
        emu.on_frame(
            &nmt::command_frame(NmtCommand::Start, 1),
            t,
            &mut Vec::new(),
        );
    }

    fn tpdos(out: &[CanFrame]) -> usize {
        out.iter().filter(|f| f.cob_id() == Some(0x181)).count()
    }

    fn sync(emu: &mut Emulator, t: Instant) -> Vec<CanFrame> {
        let mut out = Vec::new();
        emu.on_frame(&crate::canopen::pdo::sync_frame(), t, &mut out);
        out
    }

    #[test]
    fn segmented_upload_of_the_device_name() {
        let (mut emu, t) = booted();
        let mut out = Vec::new();
        emu.on_frame(&sdo::upload_request(2, 0x1008, 0), t, &mut out);
        assert_eq!(out[0].payload(), &[0x41, 0x08, 0x10, 0, 14, 0, 0, 0]);
        let mut name = Vec::new();
        for toggle in [0x00u8, 0x10] {
            out.clear();
            let req = CanFrame::data(0x602, &[0x60 | toggle, 0, 0, 0, 0, 0, 0, 0]).unwrap();
            emu.on_frame(&req, t, &mut out);
            let d = out[0].payload();
            assert_eq!(d[0] & 0x10, toggle);
            name.extend_from_slice(&d[1..8 - usize::from((d[0] >> 1) & 7)]);
        }
        assert_eq!(name, DEVICE_NAME.as_bytes());
        // Segmented download of the 4-byte cycle period, then read back.
        out.clear();
        let seg = |b: [u8; 8]| CanFrame::data(0x602, &b).unwrap();
        emu.on_frame(&seg([0x21, 0x06, 0x10, 0, 4, 0, 0, 0]), t, &mut out);
        emu.on_frame(&seg([0x07, 0xA0, 0x0F, 0, 0, 0, 0, 0]), t, &mut out);
        assert_eq!(out[1].payload()[0], 0x20);
        out.clear();
        emu.on_frame(&sdo::upload_request(2, 0x1006, 0), t, &mut out);
        assert_eq!(
            out,
            vec![sdo::upload_reply(2, 0x1006, 0, &4000u32.to_le_bytes())]
        );
        // Toggle error: abort 0x05030000, nothing written.
        out.clear();
        emu.on_frame(&seg([0x21, 0x06, 0x10, 0, 4, 0, 0, 0]), t, &mut out);
        emu.on_frame(&seg([0x17, 0x10, 0x27, 0, 0, 0, 0, 0]), t, &mut out);
        assert_eq!(
            out[1],
            sdo::abort_frame(2, 0x1006, 0, sdo::ABORT_TOGGLE, false)
        );
    }

    #[test]
    fn a_segmented_upload_the_master_abandons_is_aborted_after_the_timeout() {
        let (mut emu, t) = booted();
        let mut out = Vec::new();
        emu.on_frame(&sdo::upload_request(2, 0x1008, 0), t, &mut out);
        assert_eq!(out[0].payload()[0], 0x41);
        emu.take_events();
        // The emulator's next work is the abort, unless a heartbeat comes
        // first; nothing happens before it.
        let abort_at = t + sdo::DEFAULT_SERVER_TIMEOUT;
        assert!(emu.next_deadline().is_some_and(|d| d <= abort_at));
        out.clear();
        emu.poll(abort_at - Duration::from_millis(1), &mut out);
        assert!(!out.iter().any(|f| f.cob_id() == Some(0x582)), "{out:?}");
        emu.poll(abort_at, &mut out);
        let aborts: Vec<_> = out.iter().filter(|f| f.cob_id() == Some(0x582)).collect();
        assert_eq!(
            aborts,
            [&sdo::abort_frame(2, 0x1008, 0, sdo::ABORT_TIMEOUT, false)]
        );
        assert!(
            emu.take_events()
                .iter()
                .any(|e| e.contains("node 2: SDO transfer aborted")),
            "the abort is reported"
        );
        // Once: later polls send nothing more, and the next upload works.
        out.clear();
        emu.poll(abort_at + Duration::from_secs(5), &mut out);
        assert!(!out.iter().any(|f| f.cob_id() == Some(0x582)), "{out:?}");
        emu.on_frame(&sdo::upload_request(2, 0x1008, 0), abort_at, &mut out);
        assert_eq!(out.last().unwrap().payload()[0], 0x41);
    }

    #[test]
    fn tpdo_transmission_types() {
        let (mut emu, t) = booted();
        // Reserved and RTR-only types are refused.
        for kind in [241u8, 251, 252, 253] {
            assert_eq!(
                write(&mut emu, 1, 0x1800, 2, &[kind], t),
                sdo::abort_frame(1, 0x1800, 2, sdo::ABORT_VALUE, false),
                "type {kind}"
            );
        }
        // Every 3rd SYNC.
        tpdo_of_node_1(&mut emu, 3, t);
        let n: usize = (0..9).map(|_| tpdos(&sync(&mut emu, t))).sum();
        assert_eq!(n, 3);
        // Acyclic synchronous: at a SYNC after the data changed only.
        let (mut emu, t) = booted();
        tpdo_of_node_1(&mut emu, 0, t);
        let n: Vec<usize> = (0..4).map(|_| tpdos(&sync(&mut emu, t))).collect();
        assert_eq!(n, [1, 0, 0, 0], "the first, then nothing changed");
        write_ok(&mut emu, 1, 0x6040, 0, &0x0006u16.to_le_bytes(), t);
        let n: Vec<usize> = (0..3).map(|_| tpdos(&sync(&mut emu, t))).collect();
        assert_eq!(n, [1, 0, 0], "the statusword changed once");
        // Event-driven with a 10 ms inhibit time and a 50 ms event timer.
        let (mut emu, t) = booted();
        tpdo_of_node_1(&mut emu, 254, t);
        write_ok(&mut emu, 1, 0x1800, 3, &100u16.to_le_bytes(), t);
        write_ok(&mut emu, 1, 0x1800, 5, &50u16.to_le_bytes(), t);
        let mut out = Vec::new();
        emu.poll(t, &mut out);
        assert_eq!(tpdos(&out), 1, "sent once operational");
        out.clear();
        assert_eq!(tpdos(&sync(&mut emu, ms(t, 1))), 0, "no SYNC trigger");
        write_ok(&mut emu, 1, 0x6040, 0, &0x0006u16.to_le_bytes(), ms(t, 2));
        emu.poll(ms(t, 5), &mut out);
        assert_eq!(tpdos(&out), 0, "inhibited until 10 ms");
        emu.poll(ms(t, 10), &mut out);
        assert_eq!(tpdos(&out), 1, "the change, when the inhibit time is over");
        assert_eq!(Tpdo1::parse(&out[0]).unwrap().1.statusword & 0x6F, 0x21);
        out.clear();
        emu.poll(ms(t, 40), &mut out);
        assert_eq!(tpdos(&out), 0);
        emu.poll(ms(t, 60), &mut out);
        assert_eq!(tpdos(&out), 1, "the event timer, 50 ms after the last");
    }

    #[test]
    fn node_guarding_and_life_guarding() {
        let (mut emu, t) = booted();
        let rtr = CanFrame::remote(
            embedded_can::Id::Standard(embedded_can::StandardId::new(0x704).unwrap()),
            1,
        )
        .unwrap();
        let mut out = Vec::new();
        for _ in 0..2 {
            emu.on_frame(&rtr, t, &mut out);
        }
        emu.on_frame(&nmt::command_frame(NmtCommand::Start, 4), t, &mut out);
        emu.on_frame(&rtr, t, &mut out);
        let b: Vec<u8> = out.iter().map(|f| f.payload()[0]).collect();
        assert!(out.iter().all(|f| f.cob_id() == Some(0x704)));
        assert_eq!(
            b,
            [0x7F, 0xFF, 0x05],
            "state with the alternating toggle bit"
        );
        // Life guarding: 10 ms × 3; the request stops.
        write_ok(&mut emu, 4, 0x100C, 0, &10u16.to_le_bytes(), t);
        write_ok(&mut emu, 4, 0x100D, 0, &[3], t);
        emu.on_frame(&rtr, t, &mut Vec::new());
        out.clear();
        emu.poll(ms(t, 30), &mut out);
        assert!(out.iter().all(|f| Emergency::parse(f).is_none()));
        emu.poll(ms(t, 32), &mut out);
        let e: Vec<Emergency> = out.iter().filter_map(Emergency::parse).collect();
        assert_eq!(e.len(), 1);
        assert_eq!((e[0].node, e[0].code), (4, emcy::HEARTBEAT_ERROR));
    }

    #[test]
    fn a_fault_reset_sends_emcy_0000() {
        let (mut emu, t) = booted();
        // Heartbeat consumer of node 0x7F, 100 ms, fault on loss.
        write_ok(
            &mut emu,
            5,
            0x1016,
            1,
            &(0x7Fu32 << 16 | 100).to_le_bytes(),
            t,
        );
        write_ok(&mut emu, 5, 0x6007, 0, &1i16.to_le_bytes(), t);
        emu.on_frame(
            &nmt::heartbeat_frame(0x7F, NmtState::Operational),
            t,
            &mut Vec::new(),
        );
        let mut out = Vec::new();
        emu.poll(ms(t, 150), &mut out);
        assert_eq!(emu.drive_states()[4].1, DriveState::Fault);
        assert!(out
            .iter()
            .filter_map(Emergency::parse)
            .all(|e| e.code == emcy::HEARTBEAT_ERROR));
        emu.on_frame(
            &nmt::heartbeat_frame(0x7F, NmtState::Operational),
            ms(t, 160),
            &mut out,
        );
        out.clear();
        emu.on_frame(
            &sdo::download_request(5, 0x6040, 0, &0x0080u16.to_le_bytes()),
            ms(t, 160),
            &mut out,
        );
        let e: Vec<Emergency> = out.iter().filter_map(Emergency::parse).collect();
        assert_eq!(
            e,
            [Emergency {
                node: 5,
                code: 0x0000,
                register: 0,
                vendor: [0; 5]
            }]
        );
        assert_eq!(emu.drive_states()[4].1, DriveState::SwitchOnDisabled);
    }

    #[test]
    fn boots_and_serves_sdo() {
        let mut emu = Emulator::new(EmuConfig::paper(&start())).unwrap();
        let now = Instant::now();
        let mut out = Vec::new();
        emu.poll(now, &mut out);
        assert_eq!(out.len(), 8, "eight boot-up messages");
        assert_eq!(out[2], nmt::heartbeat_frame(3, NmtState::BootUp));
        out.clear();
        emu.on_frame(&sdo::upload_request(3, 0x1018, 1), now, &mut out);
        assert_eq!(
            out,
            vec![sdo::upload_reply(
                3,
                0x1018,
                1,
                &EMULATOR_VENDOR_ID.to_le_bytes()
            )]
        );
        out.clear();
        emu.on_frame(&sdo::upload_request(3, 0x2000, 0), now, &mut out);
        assert_eq!(
            out,
            vec![sdo::abort_frame(3, 0x2000, 0, sdo::ABORT_NO_OBJECT, false)]
        );
        out.clear();
        emu.on_frame(&sdo::download_request(3, 0x6060, 0, &[4]), now, &mut out);
        assert_eq!(
            out,
            vec![sdo::abort_frame(3, 0x6060, 0, sdo::ABORT_VALUE, false)],
            "no torque profile mode"
        );
        out.clear();
        // Mapping entries only while the PDO is invalid and its count 0.
        emu.on_frame(
            &sdo::download_request(3, 0x1600, 1, &0x6041_0010u32.to_le_bytes()),
            now,
            &mut out,
        );
        emu.on_frame(&sdo::download_request(3, 0x1600, 0, &[1]), now, &mut out);
        assert_eq!(
            out[1],
            sdo::abort_frame(3, 0x1600, 0, sdo::ABORT_NOT_MAPPABLE, false),
            "statusword is not an RPDO object"
        );
        out.clear();
        emu.on_frame(&sdo::download_request(3, 0x6041, 0, &[0, 0]), now, &mut out);
        assert_eq!(
            out,
            vec![sdo::abort_frame(3, 0x6041, 0, sdo::ABORT_READ_ONLY, false)]
        );
    }

    use crate::canopen::master::{Bus, CanopenConfig, CanopenPlant};

    /// The project's master, started against the in-memory emulator and
    /// holding the grasp for a few cycles.
    fn holding_plant(s: &PaperStart) -> CanopenPlant<EmulatorBus> {
        let mut c = CanopenConfig::new(Bus::SocketCan {
            interface: "unused".into(),
        });
        c.tendon.joint_zero = s.joint_angles;
        c.hold_torques = s.hold_torques;
        let bus = EmulatorBus::new(Emulator::new(EmuConfig::paper(s)).unwrap());
        let mut p = CanopenPlant::with_transport(c, bus).expect("start-up");
        for _ in 0..5 {
            assert_eq!(p.cycle(s.hold_torques).unwrap().flags, 0);
        }
        p
    }

    #[test]
    fn no_heartbeat_alarm_after_an_orderly_stop() {
        let s = start();
        let mut p = holding_plant(&s);
        p.shutdown().unwrap();
        let emu = p.transport_mut().emulator_mut();
        emu.take_events();
        let mut out = Vec::new();
        // Long after the 100 ms consumer time.
        emu.poll(Instant::now() + Duration::from_secs(2), &mut out);
        assert!(emu
            .nmt_states()
            .iter()
            .all(|&(_, s)| s == NmtState::Stopped));
        assert!(
            emu.drive_states()
                .iter()
                .all(|&(_, s)| s == DriveState::SwitchOnDisabled),
            "{:?}",
            emu.drive_states()
        );
        assert_eq!(
            out.iter().filter_map(Emergency::parse).count(),
            0,
            "{out:?}"
        );
        let events = emu.take_events();
        assert!(
            !events.iter().any(|e| e.contains("heartbeat lost")),
            "{events:?}"
        );
        assert!(!emu.master_lost());
        // The next master's NMT pre-operational, seconds later: the
        // consumer waits for its heartbeat, and does not time out on the
        // last one of the stopped master.
        let later = Instant::now() + Duration::from_secs(3);
        let pre_op = nmt::command_frame(NmtCommand::PreOperational, 0);
        emu.on_frame(&pre_op, later, &mut out);
        emu.poll(later + Duration::from_millis(50), &mut out);
        assert!(!emu.master_lost(), "{:?}", emu.take_events());
        assert_eq!(out.iter().filter_map(Emergency::parse).count(), 0);
        // Silent past the consumer time from there on: lost, as it should.
        emu.poll(later + Duration::from_secs(1), &mut out);
        assert!(!emu.master_lost(), "no heartbeat heard since: not watched");
        let heartbeat = nmt::heartbeat_frame(127, NmtState::Operational);
        emu.on_frame(&heartbeat, later + Duration::from_secs(1), &mut out);
        emu.poll(later + Duration::from_secs(2), &mut out);
        assert!(emu.master_lost());
    }

    /// How the emulated object fares after the master dies: cycles of the
    /// drives' own clock from the heartbeat timeout until every drive is
    /// stopped, until the grasp is lost (if it is within `horizon`
    /// cycles), and θ_o's drift meanwhile.
    #[derive(Debug)]
    struct AfterLoss {
        stopped_at: Option<u64>,
        lost_at: Option<u64>,
        drift_at_stop: f64,
        drift_max: f64,
        states: Vec<DriveState>,
    }

    /// SDO writes to every drive: (index, value bytes) of sub-index 0.
    type Writes = Vec<(u16, Vec<u8>)>;

    /// The master holds the grasp, then dies: the emulator (a copy of the
    /// one the master ran) is driven on simulated time, one cycle period
    /// per poll, with the drives' reaction set by `writes` beforehand.
    fn master_dies(writes: &[(u16, Vec<u8>)], horizon: u64) -> AfterLoss {
        let s = start();
        let p = holding_plant(&s);
        let mut emu = p.transport().emulator().clone();
        drop(p);
        let t0 = Instant::now();
        for n in 1..=8u8 {
            for (index, v) in writes {
                write_ok(&mut emu, n, *index, 0, v, t0);
            }
        }
        let period = Duration::from_millis(4);
        let mut k = 0u64;
        let mut out = Vec::new();
        while !emu.master_lost() {
            k += 1;
            assert!(k < 1000, "the watchdog never tripped");
            emu.poll(t0 + period * k as u32, &mut out);
        }
        let theta0 = emu.sim().observe().object[2];
        let mut r = AfterLoss {
            stopped_at: None,
            lost_at: None,
            drift_at_stop: 0.0,
            drift_max: 0.0,
            states: Vec::new(),
        };
        for c in 0..=horizon {
            if c > 0 {
                emu.poll(t0 + period * (k + c) as u32, &mut out);
            }
            let drift = (emu.sim().observe().object[2] - theta0).abs();
            if emu.sim().lost().is_none() {
                r.drift_max = r.drift_max.max(drift);
            } else if r.lost_at.is_none() {
                r.lost_at = Some(c);
            }
            if r.stopped_at.is_none() && !emu.stopping() && emu.torques() == [0; MOTORS] {
                r.stopped_at = Some(c);
                r.drift_at_stop = drift;
                r.states = emu.drive_states().into_iter().map(|(_, s)| s).collect();
            }
        }
        r
    }

    /// The figures of the README's table (not assertions: run with
    /// `cargo test -p hand-io --lib measure_master_loss -- --ignored --nocapture`).
    #[test]
    #[ignore = "a measurement that prints its figures"]
    fn measure_master_loss_reactions() {
        let i16b = |v: i16| v.to_le_bytes().to_vec();
        let slope = |v: u32| (0x6087u16, v.to_le_bytes().to_vec());
        let s = start();
        let p = holding_plant(&s);
        println!("hold torques, per mille: {:?}", p.targets());
        drop(p);
        let horizon = 500; // 2 s at 4 ms
        let mut cases: Vec<(String, Writes)> = vec![
            ("6007=0 no action".into(), vec![(0x6007, i16b(0))]),
            ("6007=2 disable voltage".into(), vec![(0x6007, i16b(2))]),
            (
                "6007=1 fault, 605E=0 coast".into(),
                vec![(0x6007, i16b(1)), (0x605E, i16b(0))],
            ),
            (
                "6007=1 fault, 605E=2".into(),
                vec![(0x6007, i16b(1)), (0x605E, i16b(2))],
            ),
            (
                "6007=3 quick stop, 605A=0".into(),
                vec![(0x6007, i16b(3)), (0x605A, i16b(0))],
            ),
            (
                "6007=3 quick stop, 605A=2".into(),
                vec![(0x6007, i16b(3)), (0x605A, i16b(2))],
            ),
            (
                "6007=3 quick stop, 605A=6".into(),
                vec![(0x6007, i16b(3)), (0x605A, i16b(6))],
            ),
        ];
        for v in [250u32, 500, 1000, 2000, 4000] {
            cases.push((
                format!("6007=1 fault, 605E=1, 6087={v}"),
                vec![(0x6007, i16b(1)), (0x605E, i16b(1)), slope(v)],
            ));
            for q in [1i16, 5] {
                cases.push((
                    format!("6007=3 quick stop, 605A={q}, 6087={v}"),
                    vec![(0x6007, i16b(3)), (0x605A, i16b(q)), slope(v)],
                ));
            }
            cases.push((
                format!("6007=-1 halt, 605D=1, 6087={v}"),
                vec![(0x6007, i16b(-1)), (0x605D, i16b(1)), slope(v)],
            ));
        }
        for (name, w) in cases {
            let r = master_dies(&w, horizon);
            let ms = |c: Option<u64>| {
                c.map_or(format!("> {} ms", horizon * 4), |c| format!("{} ms", c * 4))
            };
            println!(
                "{name:45} stopped {:>9}  grasp lost {:>9}  θo drift at stop {:.4}°, max while held {:.4}°  end {:?}",
                ms(r.stopped_at),
                ms(r.lost_at),
                r.drift_at_stop.to_degrees(),
                r.drift_max.to_degrees(),
                r.states.first()
            );
        }
    }

    #[test]
    fn a_dead_master_stops_every_drive_on_the_torque_ramp_and_the_grasp_outlasts_it() {
        // The master's defaults: 0x6007 = 3 (quick stop), 0x605A = 5
        // (slow-down ramp, stay in Quick stop active), 0x6087 = 1000 ‰/s.
        let r = master_dies(&[], 100);
        // The largest holding torque, 266 ‰ (motor 7), falls 4 ‰ a 4 ms
        // cycle: every drive has stopped 67 cycles after the timeout.
        assert_eq!(r.stopped_at, Some(67), "{r:?}");
        assert!(
            r.states.iter().all(|&s| s == DriveState::QuickStopActive),
            "{r:?}"
        );
        let lost = r.lost_at.expect("without torque the object falls");
        assert!(
            lost > 67,
            "the grasp holds through the ramp: lost at cycle {lost}"
        );
        // Removing the torque at once (0x605A = 6) stops at once, and loses
        // the grasp in less than half the time.
        let at_once = master_dies(&[(0x605A, 6i16.to_le_bytes().to_vec())], 100);
        assert_eq!(at_once.stopped_at, Some(0));
        let lost_at_once = at_once.lost_at.expect("the object falls");
        assert!(2 * lost_at_once < lost, "{lost_at_once} vs {lost}");
    }
}
