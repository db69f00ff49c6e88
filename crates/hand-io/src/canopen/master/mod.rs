//! The CANopen master of the hand's 8 CiA 402 drives, and the hardware
//! plant built on it: [`CanopenPlant`].
//!
//! [`CanopenPlant::connect`] brings the bus up: NMT reset and boot-up of
//! every drive; SDO configuration (identity 0x1018 and supported modes
//! 0x6502 checked, rated torque 0x6076 read, cycle period 0x1006, RPDO1 and
//! TPDO1 mapping written and read back, heartbeat producer 0x1017 and
//! consumer 0x1016, abort connection option 0x6007, mode 0x6060 = 10
//! confirmed by 0x6061); NMT start; then the CiA 402 state machine walked
//! to Operation enabled (shutdown → switch on → enable operation, each
//! confirmed by the statusword within a timeout) while the RPDOs already
//! carry the holding torques, so that the hand never goes limp.
//!
//! [`CanopenPlant::cycle`] is one control sample, a drop-in for the
//! simulated plant's step-and-observe: the joint torques go through the
//! tendon mapping to per-mille motor torques in the RPDOs, sent in the
//! window after the previous SYNC, then a SYNC, then every drive's TPDO is
//! awaited (statusword, position, torque) and the positions go back
//! through the mapping to joint angles. As on any CANopen bus the drives
//! act on an RPDO at the next SYNC (CiA 301 synchronous PDO), so a command
//! acts one sample later than in the simulation, and the readings of a
//! cycle are the drives' samples at its SYNC.
//!
//! Safety: every cycle checks that every drive's TPDO came (freshness),
//! that every drive's heartbeat is recent and says Operational, and that
//! no EMCY came and every drive is still in Operation enabled. Any breach
//! latches a [`StopReason`]: every drive is sent quick stop at once (an
//! extra SYNC makes it take effect without waiting for the next cycle),
//! and every later cycle keeps them there and reports the reason in the
//! readings' flags. Only an operator's [`CanopenPlant::fault_reset`]
//! clears it. [`CanopenPlant::shutdown`] (also run on drop) disables the
//! drives (shutdown, then disable voltage) and sends NMT stop.

// Index loops over joints, motors and pairs read as the maths they implement.
#![allow(clippy::needless_range_loop)]

mod bringup;
mod config;
mod error;
mod exchange;
mod status;
#[cfg(test)]
mod tests;

pub use config::{
    Bus, BusLoad, CanopenConfig, Identity, EMULATOR_PRODUCT_CODE, EMULATOR_VENDOR_ID,
};
pub use error::CanopenError;
pub use status::{flags, DriveStatus, JointReadings, StopReason};

use crate::can::CanTransport;
use crate::cannelloni::CannelloniTransport;
use crate::canopen::cia402::{cw, DriveState};
use crate::canopen::emcy::Emergency;
use crate::canopen::nmt::{NmtCommand, NmtState};
use crate::tendon::{TendonMap, JOINTS, MOTORS};
use crate::truth::{Assembler, GroundTruth};
use std::fmt;
use std::time::{Duration, Instant};

/// Emergency messages kept in [`CanopenPlant::emergencies`].
pub const MAX_KEPT_EMERGENCIES: usize = 64;

/// The hardware plant: the master, the tendon mapping, and the drives'
/// state. See the module documentation.
pub struct CanopenPlant<T: CanTransport = Box<dyn CanTransport>> {
    cfg: CanopenConfig,
    map: TendonMap,
    bus: T,
    drives: Vec<DriveStatus>,
    stop: Option<StopReason>,
    emergencies: Vec<Emergency>,
    operating: bool,
    controlwords: [u16; MOTORS],
    targets: [i16; MOTORS],
    last_angles: Option<[f64; JOINTS]>,
    next_heartbeat: Instant,
    syncs: u64,
    shut_down: bool,
    /// NMT start went out: the drives may be Operational and act on PDOs.
    /// Before it, a stop needs no SYNC nor RPDO, only NMT stop.
    nmt_started: bool,
    /// The last NMT command broadcast to every node.
    nmt_sent: Option<NmtCommand>,
    truth: Assembler,
}

impl<T: CanTransport> fmt::Debug for CanopenPlant<T> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("CanopenPlant")
            .field("drives", &self.drives)
            .field("stop", &self.stop)
            .field("syncs", &self.syncs)
            .finish_non_exhaustive()
    }
}

impl CanopenPlant<Box<dyn CanTransport>> {
    /// Opens the configured bus and brings every drive to Operation
    /// enabled, holding `hold_torques`.
    pub fn connect(cfg: CanopenConfig) -> Result<Self, CanopenError> {
        cfg.validate()?;
        let bus: Box<dyn CanTransport> = match &cfg.bus {
            Bus::Cannelloni { local, remote } => {
                Box::new(CannelloniTransport::bind(*local, Some(*remote))?)
            }
            Bus::SocketCan { interface } => open_socketcan(interface)?,
        };
        Self::with_transport(cfg, bus)
    }
}

#[cfg(feature = "socketcan")]
fn open_socketcan(interface: &str) -> Result<Box<dyn CanTransport>, CanopenError> {
    Ok(Box::new(crate::socketcan::SocketCanTransport::open(
        interface,
    )?))
}

#[cfg(not(feature = "socketcan"))]
fn open_socketcan(interface: &str) -> Result<Box<dyn CanTransport>, CanopenError> {
    Err(CanopenError::Config(format!(
        "SocketCAN interface {interface}: this build has no SocketCAN support; rebuild hand-io \
         with `--features socketcan`, or reach the bus through a cannelloni gateway"
    )))
}

impl<T: CanTransport> CanopenPlant<T> {
    /// As [`CanopenPlant::connect`], over a transport already open.
    pub fn with_transport(cfg: CanopenConfig, bus: T) -> Result<Self, CanopenError> {
        cfg.validate()?;
        let map = TendonMap::new(cfg.tendon.clone())?;
        let drives = cfg.node_ids.iter().map(|&n| DriveStatus::new(n)).collect();
        let mut p = CanopenPlant {
            map,
            bus,
            drives,
            stop: None,
            emergencies: Vec::with_capacity(MAX_KEPT_EMERGENCIES),
            operating: false,
            controlwords: [cw::DISABLE_VOLTAGE; MOTORS],
            targets: [0; MOTORS],
            last_angles: None,
            next_heartbeat: Instant::now(),
            syncs: 0,
            shut_down: false,
            nmt_started: false,
            nmt_sent: None,
            truth: Assembler::default(),
            cfg,
        };
        p.start()?;
        Ok(p)
    }

    /// One control sample: `joint_torques` (N·m, θ₁₁ θ₁₂ θ₁₃ θ₂₁ θ₂₂) out
    /// to the drives, the readings of this cycle's SYNC back. After a stop
    /// the command is ignored, the drives are held in quick stop and the
    /// flags say why (see [`CanopenPlant::stop_reason`]). An error is a
    /// transport failure: the bus is gone.
    pub fn cycle(&mut self, joint_torques: [f64; JOINTS]) -> Result<JointReadings, CanopenError> {
        let mut fl = 0;
        if self.stop.is_none() {
            let u = if joint_torques.iter().all(|u| u.is_finite()) {
                joint_torques
            } else {
                fl |= flags::COMMAND_REFUSED;
                self.cfg.hold_torques
            };
            if self.set_targets(&u) {
                fl |= flags::TENSION_SATURATED;
            }
            self.controlwords = [cw::ENABLE_OPERATION; MOTORS];
        } else {
            self.hold_quick_stop();
        }
        let was_stopped = self.stop.is_some();
        self.sync_exchange()?;
        let now = Instant::now();
        for k in 0..MOTORS {
            let d = &self.drives[k];
            let (node, missed, last_hb) = (d.node, d.missed_tpdos, d.last_heartbeat);
            if missed > self.cfg.missed_tpdo_limit {
                self.latch(StopReason::TpdoMissing { node, missed });
            }
            let silent = last_hb.map_or(Duration::MAX, |t| now.saturating_duration_since(t));
            if silent > self.cfg.drive_heartbeat_timeout {
                let silent_ms = silent.as_millis().min(u128::from(u64::MAX)) as u64;
                self.latch(StopReason::HeartbeatLost { node, silent_ms });
            }
            let d = &self.drives[k];
            if !was_stopped && d.fresh && d.state != DriveState::OperationEnabled {
                let (state, statusword) = (d.state, d.statusword);
                self.latch(StopReason::DriveState {
                    node,
                    state,
                    statusword,
                });
            }
        }
        let readings = self.readings(fl);
        if !was_stopped && self.stop.is_some() {
            // Stop now, not one cycle later.
            self.hold_quick_stop();
            self.sync_exchange()?;
        }
        Ok(JointReadings {
            flags: readings.flags | self.stop_flags(),
            ..readings
        })
    }

    fn hold_quick_stop(&mut self) {
        self.controlwords = [cw::QUICK_STOP; MOTORS];
        self.targets = [0; MOTORS];
    }

    fn stop_flags(&self) -> u32 {
        self.stop
            .as_ref()
            .map_or(0, |r| r.flag() | flags::QUICK_STOP)
    }

    fn readings(&mut self, fl: u32) -> JointReadings {
        let scale = std::f64::consts::TAU / self.cfg.encoder_increments_per_rev;
        let motor: [f64; MOTORS] =
            std::array::from_fn(|k| f64::from(self.drives[k].position) * scale);
        let angles = self.map.joint_angles(&motor);
        let dt = self.cfg.cycle_period.as_secs_f64();
        let rates = match self.last_angles {
            Some(prev) => std::array::from_fn(|j| (angles[j] - prev[j]) / dt),
            None => [0.0; JOINTS],
        };
        self.last_angles = Some(angles);
        JointReadings {
            angles,
            rates,
            flags: fl,
        }
    }

    /// Why the drives were stopped, if they were.
    pub fn stop_reason(&self) -> Option<&StopReason> {
        self.stop.as_ref()
    }

    /// What the master knows of each drive, motors 1..8.
    pub fn drives(&self) -> &[DriveStatus] {
        &self.drives
    }

    /// The emergency messages received, in order: the first
    /// [`MAX_KEPT_EMERGENCIES`] (every drive's own count is in its status).
    pub fn emergencies(&self) -> &[Emergency] {
        &self.emergencies
    }

    /// The target torques (per mille) of the last RPDOs.
    pub fn targets(&self) -> [i16; MOTORS] {
        self.targets
    }

    /// SYNCs sent so far.
    pub fn syncs(&self) -> u64 {
        self.syncs
    }

    /// The newest ground truth of the object, if the other end is the
    /// drive emulator offering it ([`crate::truth`]); never on real drives.
    /// Not used for control: the plant process passes it to the simulated
    /// camera.
    pub fn ground_truth(&self) -> Option<&GroundTruth> {
        self.truth.latest()
    }

    /// Complete ground-truth sets received so far.
    pub fn ground_truth_sets(&self) -> u64 {
        self.truth.sets()
    }

    /// The tendon mapping.
    pub fn tendon(&self) -> &TendonMap {
        &self.map
    }

    /// The configuration.
    pub fn config(&self) -> &CanopenConfig {
        &self.cfg
    }

    /// The transport.
    pub fn transport(&self) -> &T {
        &self.bus
    }

    /// The transport, mutably.
    pub fn transport_mut(&mut self) -> &mut T {
        &mut self.bus
    }

    /// The operator's stop: every drive to quick stop now.
    pub fn quick_stop(&mut self) -> Result<(), CanopenError> {
        self.latch(StopReason::Operator);
        self.hold_quick_stop();
        self.sync_exchange()?;
        Ok(())
    }

    /// The operator's fault reset: after the cause is found and removed,
    /// resets drive faults (rising edge of controlword bit 7), clears the
    /// stop, and walks every drive back to Operation enabled holding the
    /// holding torques. The only way out of a stop.
    pub fn fault_reset(&mut self) -> Result<(), CanopenError> {
        self.operating = false;
        self.stop = None;
        // Bit 7 low first, so that the reset is an edge.
        self.controlwords = [cw::DISABLE_VOLTAGE; MOTORS];
        self.sync_exchange()?;
        self.controlwords = [cw::FAULT_RESET; MOTORS];
        self.sync_exchange()?;
        for d in &mut self.drives {
            d.last_heartbeat = Some(Instant::now());
        }
        let hold = self.cfg.hold_torques;
        self.set_targets(&hold);
        let clear = self.cfg.clear_faults_at_start;
        self.cfg.clear_faults_at_start = true;
        let r = self.enable_all();
        self.cfg.clear_faults_at_start = clear;
        r?;
        self.operating = true;
        self.last_angles = None;
        Ok(())
    }

    /// Orderly shutdown: shutdown, then disable voltage (each confirmed by
    /// the statusword, best effort within the state timeout), then NMT
    /// stop to every node, and their heartbeats awaited (at most the
    /// drive heartbeat timeout) so that [`CanopenPlant::end_states`] says
    /// what they were left in. Before NMT start (a start-up refused during
    /// the SDO configuration) the drives are Pre-operational and act on no
    /// PDO: only NMT stop goes out, no SYNC nor RPDO. Also run on drop.
    pub fn shutdown(&mut self) -> Result<(), CanopenError> {
        if self.shut_down {
            return Ok(());
        }
        self.shut_down = true;
        self.operating = false;
        self.targets = [0; MOTORS];
        if !self.nmt_started {
            return self.send_nmt(NmtCommand::Stop);
        }
        for (word, done) in [
            (
                cw::SHUTDOWN,
                &[
                    DriveState::ReadyToSwitchOn,
                    DriveState::SwitchOnDisabled,
                    DriveState::QuickStopActive,
                ][..],
            ),
            (cw::DISABLE_VOLTAGE, &[DriveState::SwitchOnDisabled][..]),
        ] {
            self.controlwords = [word; MOTORS];
            let deadline = Instant::now() + self.cfg.state_timeout;
            for _ in 0..10_000 {
                self.sync_exchange()?;
                let settled = self.drives.iter().all(|d| {
                    done.contains(&d.state)
                        || matches!(d.state, DriveState::Fault | DriveState::NotReadyToSwitchOn)
                });
                if settled || Instant::now() >= deadline {
                    break;
                }
            }
        }
        self.send_nmt(NmtCommand::Stop)?;
        self.await_nmt_state(NmtState::Stopped)
    }

    /// Handles frames until every drive's heartbeat says `state`, for at
    /// most the drive heartbeat timeout (a drive that stays silent keeps
    /// its last state heard).
    fn await_nmt_state(&mut self, state: NmtState) -> Result<(), CanopenError> {
        let deadline = Instant::now() + self.cfg.drive_heartbeat_timeout;
        while self
            .drives
            .iter()
            .any(|d| !(d.heard_since_nmt && d.nmt == Some(state)))
            && Instant::now() < deadline
        {
            let wait = deadline.saturating_duration_since(Instant::now());
            self.pump(wait)?;
        }
        Ok(())
    }

    /// The last NMT command broadcast to every node, if any.
    pub fn nmt_sent(&self) -> Option<NmtCommand> {
        self.nmt_sent
    }

    /// What each drive was left in, motors 1..8, from its last statusword
    /// and heartbeat and the last NMT command sent (see
    /// [`DriveStatus::left_in`]); after [`CanopenPlant::shutdown`], the
    /// states the drives were really left in.
    pub fn end_states(&self) -> Vec<String> {
        self.drives
            .iter()
            .map(|d| d.left_in(self.nmt_sent))
            .collect()
    }
}

impl<T: CanTransport> Drop for CanopenPlant<T> {
    fn drop(&mut self) {
        let _ = self.shutdown();
    }
}
