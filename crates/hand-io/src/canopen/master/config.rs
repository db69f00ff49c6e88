//! Where the drives are and how the master talks to them: [`CanopenConfig`],
//! and the bus load of its cyclic traffic.

use super::*;
use crate::tendon::{TendonConfig, JOINTS, MOTORS};
use std::net::SocketAddr;
use std::time::Duration;

/// Where the drives are.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Bus {
    /// A cannelloni UDP gateway (or the drive emulator).
    Cannelloni {
        /// Local address to bind (port 0: any).
        local: SocketAddr,
        /// The gateway's address.
        remote: SocketAddr,
    },
    /// A SocketCAN interface (needs the `socketcan` feature).
    SocketCan {
        /// Interface name, e.g. `can0`.
        interface: String,
    },
}

/// The identity a drive must report in 0x1018.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Identity {
    /// 0x1018:1, the CiA-assigned vendor id (Maxon: 0x000000FB).
    pub vendor_id: u32,
    /// 0x1018:2, the product code.
    pub product_code: u32,
}

/// The vendor id the drive emulator reports ("HAND" in ASCII; not a
/// CiA-assigned id, so that it is never mistaken for real hardware).
pub const EMULATOR_VENDOR_ID: u32 = 0x4841_4E44;
/// The product code the drive emulator reports.
pub const EMULATOR_PRODUCT_CODE: u32 = 0x0000_0402;

/// Everything the master needs.
#[derive(Debug, Clone, PartialEq)]
pub struct CanopenConfig {
    /// The bus.
    pub bus: Bus,
    /// Node id of the drive of each motor 1..8 (1..=127, distinct).
    pub node_ids: [u8; MOTORS],
    /// The master's own node id, for its heartbeat (not a drive's).
    pub master_node_id: u8,
    /// The identity every drive must report.
    pub identity: Identity,
    /// SYNC period (written to every drive's 0x1006); also the time base of
    /// the joint rates.
    pub cycle_period: Duration,
    /// The tendon geometry.
    pub tendon: TendonConfig,
    /// Motor encoder increments per motor turn (0x6064 units).
    pub encoder_increments_per_rev: f64,
    /// Joint torques (N·m, order θ₁₁ θ₁₂ θ₁₃ θ₂₁ θ₂₂) that hold the grasp:
    /// sent while the drives are enabled and in place of a refused
    /// (non-finite) command.
    pub hold_torques: [f64; JOINTS],
    /// The master's heartbeat period.
    pub master_heartbeat: Duration,
    /// How long the drives wait for the master's heartbeat before their
    /// abort connection option acts (written to 0x1016).
    pub master_heartbeat_timeout: Duration,
    /// The drives' heartbeat period (written to 0x1017).
    pub drive_heartbeat: Duration,
    /// How long the master waits for a drive's heartbeat before it stops
    /// every drive.
    pub drive_heartbeat_timeout: Duration,
    /// The drives' reaction to a lost master (0x6007): 0 none, 1 fault,
    /// 2 disable voltage, 3 quick stop.
    pub abort_connection_option: i16,
    /// How the drives quick-stop (0x605A), on the master's order or as the
    /// reaction above: 5 ramps the torque down on the torque slope and
    /// stays in Quick stop active, which keeps the grasp longest while
    /// bounding the stop (the README's measurements).
    pub quick_stop_option: i16,
    /// The torque slope of that ramp (0x6087), ‰ of the rated torque per
    /// second: 1000 stops any torque up to the rated one within 1 s.
    pub torque_slope_per_mille_per_s: u32,
    /// Reset every node at start (NMT reset node) and wait for their
    /// boot-up, so that they start from a known state.
    pub reset_nodes_at_start: bool,
    /// The operator's explicit order to reset drive faults at start; a
    /// faulted drive refuses start-up otherwise.
    pub clear_faults_at_start: bool,
    /// Wait for the boot-up of every drive at most this long.
    pub boot_timeout: Duration,
    /// Wait for each SDO answer at most this long.
    pub sdo_timeout: Duration,
    /// Wait for each CiA 402 transition at most this long.
    pub state_timeout: Duration,
    /// Wait for the TPDOs after a SYNC at most this long.
    pub tpdo_timeout: Duration,
    /// Consecutive cycles a drive's TPDO may be missing before every drive
    /// is stopped (0: the first missing one stops).
    pub missed_tpdo_limit: u32,
    /// Bit rate of the CAN bus behind the transport, bit/s.
    pub bitrate: u32,
    /// Highest bus load accepted (0..1).
    pub max_bus_load: f64,
}

impl CanopenConfig {
    /// Defaults for the paper's hand on one 1 Mbit/s bus at 250 Hz, drives
    /// 1..8 on nodes 1..8, expecting the emulator's identity (set
    /// `identity` for real drives).
    pub fn new(bus: Bus) -> Self {
        CanopenConfig {
            bus,
            node_ids: [1, 2, 3, 4, 5, 6, 7, 8],
            master_node_id: 0x7F,
            identity: Identity {
                vendor_id: EMULATOR_VENDOR_ID,
                product_code: EMULATOR_PRODUCT_CODE,
            },
            cycle_period: Duration::from_millis(4),
            tendon: TendonConfig::paper(),
            encoder_increments_per_rev: 4096.0,
            hold_torques: [0.0; JOINTS],
            master_heartbeat: Duration::from_millis(20),
            master_heartbeat_timeout: Duration::from_millis(100),
            drive_heartbeat: Duration::from_millis(20),
            drive_heartbeat_timeout: Duration::from_millis(100),
            abort_connection_option: 3,
            quick_stop_option: 5,
            torque_slope_per_mille_per_s: 1000,
            reset_nodes_at_start: true,
            clear_faults_at_start: false,
            boot_timeout: Duration::from_secs(5),
            sdo_timeout: Duration::from_millis(500),
            state_timeout: Duration::from_millis(500),
            tpdo_timeout: Duration::from_millis(50),
            missed_tpdo_limit: 0,
            bitrate: 1_000_000,
            max_bus_load: 0.8,
        }
    }

    /// The bus load of this configuration.
    pub fn bus_load(&self) -> BusLoad {
        BusLoad::of(self)
    }

    /// Checks the configuration; the error says which field and why.
    pub fn validate(&self) -> Result<(), CanopenError> {
        let bad = |s: String| Err(CanopenError::Config(s));
        for (i, &n) in self.node_ids.iter().enumerate() {
            if !(1..=127).contains(&n) {
                return bad(format!("node_ids[{i}] = {n}: CANopen node ids are 1..=127"));
            }
            if self.node_ids[..i].contains(&n) {
                return bad(format!("node_ids: node {n} is given to two motors"));
            }
        }
        if !(1..=127).contains(&self.master_node_id) || self.node_ids.contains(&self.master_node_id)
        {
            return bad(format!(
                "master_node_id = {} must be in 1..=127 and differ from every drive's",
                self.master_node_id
            ));
        }
        if self.cycle_period.is_zero() || self.cycle_period > Duration::from_secs(1) {
            return bad(format!(
                "cycle_period = {:?}: must be within (0, 1 s]",
                self.cycle_period
            ));
        }
        let ms = |d: Duration| d.as_millis();
        for (name, d) in [
            ("master_heartbeat", self.master_heartbeat),
            ("master_heartbeat_timeout", self.master_heartbeat_timeout),
            ("drive_heartbeat", self.drive_heartbeat),
            ("drive_heartbeat_timeout", self.drive_heartbeat_timeout),
        ] {
            if ms(d) == 0 || ms(d) > 65535 {
                return bad(format!(
                    "{name} = {d:?}: must be 1 ms .. 65.535 s (a u16 of ms on the bus)"
                ));
            }
        }
        if self.master_heartbeat_timeout <= self.master_heartbeat {
            return bad(format!(
                "master_heartbeat_timeout ({:?}) must exceed master_heartbeat ({:?}), or the drives stop between two heartbeats",
                self.master_heartbeat_timeout, self.master_heartbeat
            ));
        }
        if self.drive_heartbeat_timeout <= self.drive_heartbeat {
            return bad(format!(
                "drive_heartbeat_timeout ({:?}) must exceed drive_heartbeat ({:?})",
                self.drive_heartbeat_timeout, self.drive_heartbeat
            ));
        }
        if !(0..=3).contains(&self.abort_connection_option) {
            return bad(format!(
                "abort_connection_option = {}: use 0 (none), 1 (fault), 2 (disable voltage) or 3 (quick stop)",
                self.abort_connection_option
            ));
        }
        if !(0..=8).contains(&self.quick_stop_option) {
            return bad(format!(
                "quick_stop_option = {}: use a CiA 402 0x605A code 0..=8 (5: slow-down ramp, stay in quick stop)",
                self.quick_stop_option
            ));
        }
        if !(self.encoder_increments_per_rev.is_finite() && self.encoder_increments_per_rev > 0.0) {
            return bad(format!(
                "encoder_increments_per_rev = {} must be > 0",
                self.encoder_increments_per_rev
            ));
        }
        if !self.hold_torques.iter().all(|u| u.is_finite()) {
            return bad("hold_torques must be finite".into());
        }
        for (name, d) in [
            ("boot_timeout", self.boot_timeout),
            ("sdo_timeout", self.sdo_timeout),
            ("state_timeout", self.state_timeout),
            ("tpdo_timeout", self.tpdo_timeout),
        ] {
            if d.is_zero() {
                return bad(format!("{name} must be > 0"));
            }
        }
        let load = self.bus_load();
        if !(self.max_bus_load > 0.0 && self.max_bus_load <= 1.0) {
            return bad(format!(
                "max_bus_load = {} must be within (0, 1]",
                self.max_bus_load
            ));
        }
        if load.load > self.max_bus_load {
            return bad(format!(
                "a {:.0} Hz cycle needs {:.0}% of the {} kbit/s bus (limit {:.0}%): the highest \
                 rate that fits is {:.0} Hz; lower the rate (cycle_period), or put the drives on \
                 two buses",
                1.0 / self.cycle_period.as_secs_f64(),
                100.0 * load.load,
                self.bitrate / 1000,
                100.0 * self.max_bus_load,
                load.max_rate_hz
            ));
        }
        Ok(())
    }
}

/// The bus load of the cyclic traffic, with worst-case bit stuffing.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BusLoad {
    /// Bits on the bus per cycle: one SYNC, 8 RPDOs of 4 bytes, 8 TPDOs of
    /// 8 bytes.
    pub bits_per_cycle: f64,
    /// Bits per second, heartbeats included.
    pub bits_per_second: f64,
    /// Fraction of the bit rate.
    pub load: f64,
    /// The highest cycle rate within `max_bus_load`, Hz.
    pub max_rate_hz: f64,
}

impl BusLoad {
    /// Bits of a standard-id data frame with `n` bytes: 47 fixed bits plus
    /// the data, plus one stuff bit per 4 of the 34 + 8n stuffable bits at
    /// worst.
    pub fn frame_bits(n: u32) -> f64 {
        let stuffable = 34 + 8 * n;
        (47 + 8 * n + (stuffable - 1) / 4) as f64
    }

    fn of(cfg: &CanopenConfig) -> Self {
        let drives = MOTORS as f64;
        let per_cycle = Self::frame_bits(0) + drives * (Self::frame_bits(4) + Self::frame_bits(8));
        let hb = Self::frame_bits(1);
        let hb_per_s = drives * hb / cfg.drive_heartbeat.as_secs_f64().max(1e-3)
            + hb / cfg.master_heartbeat.as_secs_f64().max(1e-3);
        let rate = 1.0 / cfg.cycle_period.as_secs_f64();
        let bps = per_cycle * rate + hb_per_s;
        let bitrate = f64::from(cfg.bitrate.max(1));
        BusLoad {
            bits_per_cycle: per_cycle,
            bits_per_second: bps,
            load: bps / bitrate,
            max_rate_hz: ((cfg.max_bus_load * bitrate - hb_per_s) / per_cycle).max(0.0),
        }
    }
}
