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

use super::cia402::{cw, supported_modes_text, DriveState};
use super::emcy::Emergency;
use super::nmt::{self, NmtCommand, NmtState};
use super::pdo::{self, Rpdo1, Tpdo1};
use super::sdo::{self, AbortCode, Reply};
use super::{cob, obj, MODE_CST, SUPPORTED_CST};
use crate::can::{CanFrame, CanTransport, TransportError};
use crate::cannelloni::CannelloniTransport;
use crate::tendon::{TendonConfig, TendonError, TendonMap, JOINTS, MOTORS};

/// Emergency messages kept in [`CanopenPlant::emergencies`].
pub const MAX_KEPT_EMERGENCIES: usize = 64;
use crate::truth::{Assembler, GroundTruth};
use std::fmt;
use std::net::SocketAddr;
use std::time::{Duration, Instant};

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

/// Bits of [`JointReadings::flags`]. They start at bit 8 so that the plant
/// process can OR them into `hand_bus::PlantState::flags` (bits 0–3).
pub mod flags {
    /// A drive's TPDO did not come.
    pub const TPDO_MISSING: u32 = 1 << 8;
    /// A drive's heartbeat stopped or reported a state other than Operational.
    pub const HEARTBEAT_LOST: u32 = 1 << 9;
    /// A drive sent an emergency message.
    pub const EMERGENCY: u32 = 1 << 10;
    /// A drive left Operation enabled by itself (fault, or a local stop).
    pub const DRIVE_STATE: u32 = 1 << 11;
    /// Every drive is held in quick stop; the reason is in another bit.
    pub const QUICK_STOP: u32 = 1 << 12;
    /// The command needed more tension than a wire may carry; cut.
    pub const TENSION_SATURATED: u32 = 1 << 13;
    /// The command was not finite; the holding torques went out instead.
    pub const COMMAND_REFUSED: u32 = 1 << 14;
    /// The operator stopped the drives.
    pub const OPERATOR_STOP: u32 = 1 << 15;
}

/// Why every drive was stopped.
#[derive(Debug, Clone, PartialEq)]
pub enum StopReason {
    /// A drive's TPDO was missing for more cycles than allowed.
    TpdoMissing {
        /// The drive.
        node: u8,
        /// Consecutive cycles without its TPDO.
        missed: u32,
    },
    /// A drive's heartbeat stopped.
    HeartbeatLost {
        /// The drive.
        node: u8,
        /// Time since its last heartbeat, ms.
        silent_ms: u64,
    },
    /// A drive reported an NMT state other than Operational (or booted).
    NmtState {
        /// The drive.
        node: u8,
        /// The state it reported.
        state: NmtState,
    },
    /// A drive sent an emergency message.
    Emergency(Emergency),
    /// A drive left Operation enabled without being told.
    DriveState {
        /// The drive.
        node: u8,
        /// Its state.
        state: DriveState,
        /// Its statusword.
        statusword: u16,
    },
    /// The operator stopped the drives.
    Operator,
}

impl StopReason {
    /// The flag bit of this reason (besides [`flags::QUICK_STOP`]).
    pub fn flag(&self) -> u32 {
        match self {
            Self::TpdoMissing { .. } => flags::TPDO_MISSING,
            Self::HeartbeatLost { .. } | Self::NmtState { .. } => flags::HEARTBEAT_LOST,
            Self::Emergency(_) => flags::EMERGENCY,
            Self::DriveState { .. } => flags::DRIVE_STATE,
            Self::Operator => flags::OPERATOR_STOP,
        }
    }

    /// The drive concerned, if one.
    pub fn node(&self) -> Option<u8> {
        match self {
            Self::TpdoMissing { node, .. }
            | Self::HeartbeatLost { node, .. }
            | Self::NmtState { node, .. }
            | Self::DriveState { node, .. } => Some(*node),
            Self::Emergency(e) => Some(e.node),
            Self::Operator => None,
        }
    }
}

impl fmt::Display for StopReason {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::TpdoMissing { node, missed } => write!(
                f,
                "drive node {node} sent no TPDO for {missed} cycle(s): check its wiring, its \
                 termination and the bus load"
            ),
            Self::HeartbeatLost { node, silent_ms } => write!(
                f,
                "drive node {node} sent no heartbeat for {silent_ms} ms: it is off the bus or \
                 powered down"
            ),
            Self::NmtState { node, state } => write!(
                f,
                "drive node {node} reported NMT state {state:?} instead of Operational"
            ),
            Self::Emergency(e) => write!(f, "{e}"),
            Self::DriveState {
                node,
                state,
                statusword,
            } => write!(
                f,
                "drive node {node} left Operation enabled by itself: {state} (statusword \
                 0x{statusword:04X})"
            ),
            Self::Operator => write!(f, "stopped by the operator"),
        }
    }
}

/// What the master knows of one drive.
#[derive(Debug, Clone, PartialEq)]
pub struct DriveStatus {
    /// Its node id.
    pub node: u8,
    /// 0x1018:1..4: vendor, product, revision, serial.
    pub identity: [u32; 4],
    /// 0x6076, mN·m.
    pub rated_torque_mnm: u32,
    /// Last NMT state heard.
    pub nmt: Option<NmtState>,
    /// Last statusword.
    pub statusword: u16,
    /// Its CiA 402 state.
    pub state: DriveState,
    /// Last position actual value, increments.
    pub position: i32,
    /// Last torque actual value, per mille.
    pub torque_actual: i16,
    /// Consecutive cycles without its TPDO.
    pub missed_tpdos: u32,
    /// Emergency messages it sent.
    pub emergencies: u32,
    last_heartbeat: Option<Instant>,
    /// A heartbeat came after the last NMT command broadcast.
    heard_since_nmt: bool,
    fresh: bool,
}

impl DriveStatus {
    /// What the drive was left in, as the report says it: its CiA 402
    /// state with the statusword it comes from, and its NMT state, heard
    /// in a heartbeat after `commanded` (the last NMT command broadcast),
    /// or else that command and the state last heard. E.g. `node 3: Switch
    /// on disabled (statusword 0x0240), NMT Stopped`.
    pub fn left_in(&self, commanded: Option<NmtCommand>) -> String {
        let cia402 = match self.state {
            DriveState::Unknown if self.statusword == 0 => "no statusword received".to_string(),
            s => format!("{s} (statusword 0x{:04X})", self.statusword),
        };
        let heard = self.nmt.map_or("nothing", nmt_state_name);
        let nmt = match commanded {
            Some(c) if !self.heard_since_nmt => format!(
                "NMT {} sent, not confirmed by a heartbeat (last heard: {heard})",
                nmt_command_name(c)
            ),
            _ => format!("NMT {heard}"),
        };
        format!("node {}: {cia402}, {nmt}", self.node)
    }

    fn new(node: u8) -> Self {
        DriveStatus {
            node,
            identity: [0; 4],
            rated_torque_mnm: 0,
            nmt: None,
            statusword: 0,
            state: DriveState::Unknown,
            position: 0,
            torque_actual: 0,
            missed_tpdos: 0,
            emergencies: 0,
            last_heartbeat: None,
            heard_since_nmt: false,
            fresh: false,
        }
    }
}

/// What one cycle reads, in the simulated plant's terms.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct JointReadings {
    /// θ₁₁, θ₁₂, θ₁₃, θ₂₁, θ₂₂ from the motor encoders, rad.
    pub angles: [f64; JOINTS],
    /// Their rates by difference over the cycle period, rad/s.
    pub rates: [f64; JOINTS],
    /// [`flags`] bits.
    pub flags: u32,
}

/// Why the master failed.
#[derive(Debug, thiserror::Error)]
pub enum CanopenError {
    /// The configuration is unusable.
    #[error("CANopen configuration: {0}")]
    Config(String),
    /// The tendon geometry is unusable.
    #[error(transparent)]
    Tendon(#[from] TendonError),
    /// The transport failed.
    #[error(transparent)]
    Transport(#[from] TransportError),
    /// A drive did not answer.
    #[error("drive node {node}: no answer to {what} within the timeout; check that the drive is powered, on the bus, and has this node id")]
    Timeout {
        /// The drive.
        node: u8,
        /// What was awaited.
        what: String,
    },
    /// A drive refused an SDO access.
    #[error("drive node {node}: SDO access to 0x{index:04X}:{sub} ({what}) aborted with {code}")]
    SdoAbort {
        /// The drive.
        node: u8,
        /// Object.
        index: u16,
        /// Sub-index.
        sub: u8,
        /// What the access was for.
        what: &'static str,
        /// The abort code.
        code: AbortCode,
    },
    /// A drive answered an SDO in a way this master does not handle.
    #[error("drive node {node}: SDO access to 0x{index:04X}:{sub}: {what}")]
    Sdo {
        /// The drive.
        node: u8,
        /// Object.
        index: u16,
        /// Sub-index.
        sub: u8,
        /// The problem.
        what: String,
    },
    /// A drive answered, but is not the expected product.
    #[error("drive node {node} answered, but is not the configured product: its {object} is 0x{found:08X}{}, expected 0x{expected:08X}{}; put the intended drive on node {node}, or, if this is the drive to run, configure the identity it reports", vendor_note(object, *found), vendor_note(object, *expected))]
    Identity {
        /// The drive.
        node: u8,
        /// Which object.
        object: &'static str,
        /// Expected value.
        expected: u32,
        /// Found value.
        found: u32,
    },
    /// A drive answered, but lacks cyclic synchronous torque mode.
    #[error("drive node {node} answered, but cannot run the torque loop: its 0x6502 (supported drive modes) is 0x{supported:08X} ({}), expected bit 9 set (cyclic synchronous torque, mode 10); use a drive, or a firmware version, that offers cyclic synchronous torque", supported_modes_text(*supported))]
    ModeUnsupported {
        /// The drive.
        node: u8,
        /// 0x6502 as read.
        supported: u32,
    },
    /// A written object read back differently.
    #[error("drive node {node}: object 0x{index:04X}:{sub} reads back 0x{read:08X} after writing 0x{wrote:08X}; the drive does not accept this PDO configuration")]
    Readback {
        /// The drive.
        node: u8,
        /// Object.
        index: u16,
        /// Sub-index.
        sub: u8,
        /// Written.
        wrote: u32,
        /// Read.
        read: u32,
    },
    /// A drive is in Fault at start-up.
    #[error("drive node {node} is in Fault (error code 0x603F = 0x{error_code:04X}: {}); find and remove the cause, then start with the operator's fault reset (clear_faults_at_start)", super::emcy::code_text(*error_code))]
    DriveFault {
        /// The drive.
        node: u8,
        /// 0x603F.
        error_code: u16,
    },
    /// A drive did not make a CiA 402 transition in time.
    #[error("drive node {node} stayed in {state} instead of reaching {want} within the state timeout; check its enable inputs (STO) and supply voltage")]
    Transition {
        /// The drive.
        node: u8,
        /// Its state.
        state: DriveState,
        /// The state it was told to reach.
        want: DriveState,
    },
    /// The drives were stopped during start-up.
    #[error("start-up stopped: {0}")]
    Stopped(StopReason),
}

/// An NMT state in words, as CiA 301 names it.
fn nmt_state_name(s: NmtState) -> &'static str {
    match s {
        NmtState::BootUp => "Boot-up",
        NmtState::Stopped => "Stopped",
        NmtState::Operational => "Operational",
        NmtState::PreOperational => "Pre-operational",
    }
}

/// An NMT command in words.
fn nmt_command_name(c: NmtCommand) -> &'static str {
    match c {
        NmtCommand::Start => "start",
        NmtCommand::Stop => "stop",
        NmtCommand::PreOperational => "enter pre-operational",
        NmtCommand::ResetNode => "reset node",
        NmtCommand::ResetCommunication => "reset communication",
    }
}

/// The maker behind a vendor id of 0x1018:1, where known, for the refusal
/// of a wrong identity (" (Maxon)"); empty for other objects and ids.
fn vendor_note(object: &str, id: u32) -> &'static str {
    if !object.starts_with("0x1018:1") {
        return "";
    }
    match id {
        EMULATOR_VENDOR_ID => " (the drive emulator)",
        0x0000_00FB => " (Maxon)",
        _ => "",
    }
}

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

    fn start(&mut self) -> Result<(), CanopenError> {
        // Forget whatever was waiting from before.
        for _ in 0..10_000 {
            if self.bus.try_recv()?.is_none() {
                break;
            }
        }
        if self.cfg.reset_nodes_at_start {
            for d in &mut self.drives {
                d.nmt = None;
            }
            self.send_nmt(NmtCommand::ResetNode)?;
            let deadline = Instant::now() + self.cfg.boot_timeout;
            while self.drives.iter().any(|d| d.nmt.is_none()) {
                if Instant::now() >= deadline {
                    let d = self
                        .drives
                        .iter()
                        .find(|d| d.nmt.is_none())
                        .expect("one is missing");
                    return Err(CanopenError::Timeout {
                        node: d.node,
                        what: "NMT reset node (no boot-up message 0x700 + node)".into(),
                    });
                }
                self.pump(Duration::from_millis(10))?;
            }
        } else {
            // Drives left NMT Stopped (by a previous run's shutdown) serve
            // no SDO (CiA 301): bring them to Pre-operational first. A
            // drive already there ignores it.
            self.send_nmt(NmtCommand::PreOperational)?;
        }
        for k in 0..MOTORS {
            self.configure(k)?;
        }
        self.nmt_started = true;
        self.send_nmt(NmtCommand::Start)?;
        let deadline = Instant::now() + self.cfg.boot_timeout;
        while let Some(d) = self
            .drives
            .iter()
            .find(|d| d.nmt != Some(NmtState::Operational))
        {
            if Instant::now() >= deadline {
                return Err(CanopenError::Timeout {
                    node: d.node,
                    what: "NMT start (no heartbeat saying Operational)".into(),
                });
            }
            self.pump(Duration::from_millis(10))?;
        }
        let hold = self.cfg.hold_torques;
        self.set_targets(&hold);
        self.enable_all()?;
        self.operating = true;
        Ok(())
    }

    /// The SDO configuration of drive `k`: identity and modes checked, the
    /// cycle period written, the PDOs mapped, heartbeats and the reaction
    /// to a lost master set, cyclic synchronous torque selected.
    fn configure(&mut self, k: usize) -> Result<(), CanopenError> {
        self.check_identity(k)?;
        let period_us = self.cfg.cycle_period.as_micros() as u32;
        self.write(
            k,
            obj::CYCLE_PERIOD,
            0,
            &period_us.to_le_bytes(),
            "communication cycle period",
        )?;
        self.map_pdos(k)?;
        self.write_error_control(k)?;
        self.select_cst(k)
    }

    /// 0x1018 (identity) against the configured one, 0x6502 (supported
    /// modes) for CST, 0x6076 (rated torque) set: a drive that is not the
    /// one configured, or cannot do the job, is refused before it moves.
    fn check_identity(&mut self, k: usize) -> Result<(), CanopenError> {
        let node = self.drives[k].node;
        let id = self.cfg.identity;
        let vendor = self.read_u32(k, obj::IDENTITY, 1, "identity: vendor id")?;
        if vendor != id.vendor_id {
            return Err(CanopenError::Identity {
                node,
                object: "0x1018:1 (vendor id)",
                expected: id.vendor_id,
                found: vendor,
            });
        }
        let product = self.read_u32(k, obj::IDENTITY, 2, "identity: product code")?;
        if product != id.product_code {
            return Err(CanopenError::Identity {
                node,
                object: "0x1018:2 (product code)",
                expected: id.product_code,
                found: product,
            });
        }
        let revision = self.read_u32(k, obj::IDENTITY, 3, "identity: revision")?;
        let serial = self.read_u32(k, obj::IDENTITY, 4, "identity: serial number")?;
        self.drives[k].identity = [vendor, product, revision, serial];
        let modes = self.read_u32(k, obj::SUPPORTED_MODES, 0, "supported drive modes")?;
        if modes & SUPPORTED_CST == 0 {
            return Err(CanopenError::ModeUnsupported {
                node,
                supported: modes,
            });
        }
        let rated = self.read_u32(k, obj::RATED_TORQUE, 0, "motor rated torque")?;
        if rated == 0 {
            return Err(CanopenError::Sdo {
                node,
                index: obj::RATED_TORQUE,
                sub: 0,
                what: "motor rated torque is 0 mN·m: set the motor data in the drive first".into(),
            });
        }
        self.drives[k].rated_torque_mnm = rated;
        Ok(())
    }

    /// RPDO1 and TPDO1 of drive `k`, by the CiA 301 procedure: invalidate
    /// the PDO, clear the mapping, write the entries, set their number,
    /// validate the PDO; then all of it read back, since a drive may
    /// accept a write and keep another value.
    fn map_pdos(&mut self, k: usize) -> Result<(), CanopenError> {
        let node = self.drives[k].node;
        let rx_cob = u32::from(cob::RPDO1 + u16::from(node));
        let tx_cob = u32::from(cob::TPDO1 + u16::from(node));
        for (comm, map, cob_id, entries) in [
            (
                obj::RPDO1_COMM,
                obj::RPDO1_MAP,
                rx_cob,
                &pdo::RPDO1_MAPPING[..],
            ),
            (
                obj::TPDO1_COMM,
                obj::TPDO1_MAP,
                tx_cob,
                &pdo::TPDO1_MAPPING[..],
            ),
        ] {
            self.write(
                k,
                comm,
                1,
                &(cob_id | pdo::COB_ID_INVALID).to_le_bytes(),
                "PDO COB-ID (disable)",
            )?;
            self.write(
                k,
                comm,
                2,
                &[pdo::SYNC_EVERY_CYCLE],
                "PDO transmission type",
            )?;
            self.write(k, map, 0, &[0], "PDO mapping count (clear)")?;
            for (s, e) in entries.iter().enumerate() {
                self.write(k, map, s as u8 + 1, &e.to_le_bytes(), "PDO mapping entry")?;
            }
            self.write(k, map, 0, &[entries.len() as u8], "PDO mapping count")?;
            self.write(k, comm, 1, &cob_id.to_le_bytes(), "PDO COB-ID (enable)")?;
            self.check_masked(k, comm, 1, cob_id, !pdo::COB_ID_NO_RTR)?;
            self.check(k, comm, 2, pdo::SYNC_EVERY_CYCLE.into())?;
            self.check(k, map, 0, entries.len() as u32)?;
            for (s, e) in entries.iter().enumerate() {
                self.check(k, map, s as u8 + 1, *e)?;
            }
        }
        Ok(())
    }

    /// The drive's heartbeat (0x1017), its watch of the master's (0x1016),
    /// and what it does by itself when the master falls silent (0x6007).
    fn write_error_control(&mut self, k: usize) -> Result<(), CanopenError> {
        let hb = self.cfg.drive_heartbeat.as_millis() as u16;
        self.write(
            k,
            obj::PRODUCER_HEARTBEAT,
            0,
            &hb.to_le_bytes(),
            "producer heartbeat time",
        )?;
        let consumer = u32::from(self.cfg.master_node_id) << 16
            | self.cfg.master_heartbeat_timeout.as_millis() as u32;
        self.write(
            k,
            obj::CONSUMER_HEARTBEAT,
            1,
            &consumer.to_le_bytes(),
            "consumer heartbeat time",
        )?;
        self.write(
            k,
            obj::ABORT_CONNECTION,
            0,
            &self.cfg.abort_connection_option.to_le_bytes(),
            "abort connection option code",
        )?;
        self.write(
            k,
            obj::QUICK_STOP_OPTION,
            0,
            &self.cfg.quick_stop_option.to_le_bytes(),
            "quick stop option code",
        )?;
        // The slope only matters to the slow-down ramp (1, 5): a drive
        // without 0x6087 can still quick-stop otherwise.
        if !matches!(self.cfg.quick_stop_option, 1 | 5) {
            return Ok(());
        }
        self.write(
            k,
            obj::TORQUE_SLOPE,
            0,
            &self.cfg.torque_slope_per_mille_per_s.to_le_bytes(),
            "torque slope",
        )
    }

    /// Mode 10 (cyclic synchronous torque) written to 0x6060 and waited
    /// for in 0x6061.
    fn select_cst(&mut self, k: usize) -> Result<(), CanopenError> {
        let node = self.drives[k].node;
        self.write(
            k,
            obj::MODES_OF_OPERATION,
            0,
            &[MODE_CST as u8],
            "modes of operation",
        )?;
        let deadline = Instant::now() + self.cfg.state_timeout;
        loop {
            let shown =
                self.read_u32(k, obj::MODES_DISPLAY, 0, "modes of operation display")? as u8 as i8;
            if shown == MODE_CST {
                return Ok(());
            }
            if Instant::now() >= deadline {
                return Err(CanopenError::Sdo {
                    node,
                    index: obj::MODES_DISPLAY,
                    sub: 0,
                    what: format!(
                        "modes of operation display is {shown}, not 10 (cyclic synchronous torque), after writing 0x6060 = 10"
                    ),
                });
            }
        }
    }

    fn check(&mut self, k: usize, index: u16, sub: u8, want: u32) -> Result<(), CanopenError> {
        self.check_masked(k, index, sub, want, u32::MAX)
    }

    /// [`check`](Self::check) comparing only the bits of `mask`.
    fn check_masked(
        &mut self,
        k: usize,
        index: u16,
        sub: u8,
        want: u32,
        mask: u32,
    ) -> Result<(), CanopenError> {
        let read = self.read_u32(k, index, sub, "read-back")?;
        if read & mask != want & mask {
            return Err(CanopenError::Readback {
                node: self.drives[k].node,
                index,
                sub,
                wrote: want,
                read,
            });
        }
        Ok(())
    }

    /// One SDO exchange: sends `request`, waits for the answer about
    /// index:sub, handling every other frame on the way.
    fn sdo(
        &mut self,
        k: usize,
        index: u16,
        sub: u8,
        request: CanFrame,
        what: &'static str,
    ) -> Result<Reply, CanopenError> {
        let node = self.drives[k].node;
        self.bus.send(&request)?;
        let deadline = Instant::now() + self.cfg.sdo_timeout;
        loop {
            let now = Instant::now();
            if now >= deadline {
                // Tell the server to forget the transfer.
                self.bus.send(&sdo::abort_frame(
                    node,
                    index,
                    sub,
                    sdo::ABORT_TIMEOUT,
                    true,
                ))?;
                return Err(CanopenError::Timeout {
                    node,
                    what: format!("SDO access to 0x{index:04X}:{sub} ({what})"),
                });
            }
            self.heartbeat_if_due()?;
            let wait = (deadline - now).min(self.cfg.master_heartbeat);
            let Some(f) = self.bus.recv_timeout(wait)? else {
                continue;
            };
            match sdo::parse_reply(node, index, sub, &f) {
                Some(Reply::Aborted(code)) => {
                    return Err(CanopenError::SdoAbort { node, index, sub, what, code })
                }
                Some(Reply::Segmented) => {
                    return Err(CanopenError::Sdo {
                        node,
                        index,
                        sub,
                        what: format!("{what}: the drive answered with a segmented transfer (object larger than 4 bytes), which this master does not read"),
                    })
                }
                Some(Reply::Unexpected(c)) => {
                    return Err(CanopenError::Sdo {
                        node,
                        index,
                        sub,
                        what: format!("{what}: unexpected command specifier 0x{c:02X}"),
                    })
                }
                Some(r) => return Ok(r),
                None => self.handle(&f, Instant::now()),
            }
        }
    }

    fn read_u32(
        &mut self,
        k: usize,
        index: u16,
        sub: u8,
        what: &'static str,
    ) -> Result<u32, CanopenError> {
        let node = self.drives[k].node;
        match self.sdo(k, index, sub, sdo::upload_request(node, index, sub), what)? {
            Reply::Uploaded { data, len } => {
                let mut d = [0u8; 4];
                d[..len as usize].copy_from_slice(&data[..len as usize]);
                Ok(u32::from_le_bytes(d))
            }
            r => Err(CanopenError::Sdo {
                node,
                index,
                sub,
                what: format!("{what}: answered a read with {r:?}"),
            }),
        }
    }

    fn write(
        &mut self,
        k: usize,
        index: u16,
        sub: u8,
        data: &[u8],
        what: &'static str,
    ) -> Result<(), CanopenError> {
        let node = self.drives[k].node;
        match self.sdo(
            k,
            index,
            sub,
            sdo::download_request(node, index, sub, data),
            what,
        )? {
            Reply::Downloaded => Ok(()),
            r => Err(CanopenError::Sdo {
                node,
                index,
                sub,
                what: format!("{what}: answered a write with {r:?}"),
            }),
        }
    }

    /// Broadcasts NMT command `cmd` to every node, remembered for the
    /// report of the states the drives were left in.
    fn send_nmt(&mut self, cmd: NmtCommand) -> Result<(), CanopenError> {
        self.bus.send(&nmt::command_frame(cmd, 0))?;
        self.nmt_sent = Some(cmd);
        for d in &mut self.drives {
            d.heard_since_nmt = false;
        }
        Ok(())
    }

    fn heartbeat_if_due(&mut self) -> Result<(), CanopenError> {
        let now = Instant::now();
        if now >= self.next_heartbeat {
            self.bus.send(&nmt::heartbeat_frame(
                self.cfg.master_node_id,
                NmtState::Operational,
            ))?;
            self.next_heartbeat += self.cfg.master_heartbeat;
            if self.next_heartbeat <= now {
                self.next_heartbeat = now + self.cfg.master_heartbeat;
            }
        }
        Ok(())
    }

    /// Waits up to `timeout` for one frame and handles it.
    fn pump(&mut self, timeout: Duration) -> Result<(), CanopenError> {
        self.heartbeat_if_due()?;
        if let Some(f) = self
            .bus
            .recv_timeout(timeout.min(self.cfg.master_heartbeat))?
        {
            self.handle(&f, Instant::now());
        }
        Ok(())
    }

    fn drive_index(&self, node: u8) -> Option<usize> {
        self.drives.iter().position(|d| d.node == node)
    }

    /// Handles a frame that is not an awaited SDO answer.
    fn handle(&mut self, f: &CanFrame, now: Instant) {
        if self.truth.take(f) {
            return;
        }
        if let Some((node, t)) = Tpdo1::parse(f) {
            if let Some(k) = self.drive_index(node) {
                let d = &mut self.drives[k];
                d.statusword = t.statusword;
                d.state = DriveState::from_statusword(t.statusword);
                d.position = t.position;
                d.torque_actual = t.torque;
                d.fresh = true;
            }
        } else if let Some((node, state)) = nmt::parse_heartbeat(f) {
            if let Some(k) = self.drive_index(node) {
                self.drives[k].nmt = Some(state);
                self.drives[k].heard_since_nmt = true;
                self.drives[k].last_heartbeat = Some(now);
                if self.operating && state != NmtState::Operational {
                    self.latch(StopReason::NmtState { node, state });
                }
            }
        } else if let Some(e) = Emergency::parse(f) {
            if let Some(k) = self.drive_index(e.node) {
                self.drives[k].emergencies += 1;
                // Keep the first ones (what went wrong first), bounded: a
                // drive repeating its EMCY must not grow memory in the
                // cycle. The per-drive counters keep counting.
                if self.emergencies.len() < MAX_KEPT_EMERGENCIES {
                    self.emergencies.push(e);
                }
                if self.operating && !e.is_reset() {
                    self.latch(StopReason::Emergency(e));
                }
            }
        }
    }

    fn latch(&mut self, reason: StopReason) {
        if self.stop.is_none() {
            self.stop = Some(reason);
        }
    }

    fn set_targets(&mut self, u: &[f64; JOINTS]) -> bool {
        let t = self.map.tensions(u);
        let tm = self.map.motor_torques(&t.tension);
        for k in 0..MOTORS {
            let rated = f64::from(self.drives[k].rated_torque_mnm.max(1));
            let pm = (tm[k] * 1e6 / rated).round();
            self.targets[k] = pm.clamp(f64::from(i16::MIN), f64::from(i16::MAX)) as i16;
        }
        t.saturated()
    }

    /// RPDOs, SYNC, and the TPDOs of that SYNC (or the timeout). Returns
    /// whether every TPDO came.
    fn sync_exchange(&mut self) -> Result<bool, CanopenError> {
        // The RPDOs, then the SYNC; built on the stack (this is the cycle).
        let frames: [CanFrame; MOTORS + 1] = std::array::from_fn(|k| match self.drives.get(k) {
            Some(d) => Rpdo1 {
                controlword: self.controlwords[k],
                target_torque: self.targets[k],
            }
            .frame(d.node),
            None => pdo::sync_frame(),
        });
        // A TPDO of the previous SYNC that came after that cycle's drain
        // must be taken now, as the previous reading: left in the queue it
        // would pass for this SYNC's and the readings would lag a cycle.
        self.drain_pending()?;
        for d in &mut self.drives {
            d.fresh = false;
        }
        self.bus.send_all(&frames)?;
        self.syncs += 1;
        let deadline = Instant::now() + self.cfg.tpdo_timeout;
        while !self.drives.iter().all(|d| d.fresh) {
            let now = Instant::now();
            if now >= deadline {
                break;
            }
            self.heartbeat_if_due()?;
            if let Some(f) = self
                .bus
                .recv_timeout((deadline - now).min(self.cfg.master_heartbeat))?
            {
                self.handle(&f, Instant::now());
            }
        }
        // Whatever else already arrived (an EMCY right behind a TPDO).
        self.drain_pending()?;
        self.heartbeat_if_due()?;
        let mut all = true;
        for d in &mut self.drives {
            if d.fresh {
                d.missed_tpdos = 0;
            } else {
                d.missed_tpdos += 1;
                all = false;
            }
        }
        Ok(all)
    }

    /// Handles every frame already received, without waiting (bounded, so
    /// a babbling bus cannot hold the cycle).
    fn drain_pending(&mut self) -> Result<(), CanopenError> {
        for _ in 0..256 {
            match self.bus.try_recv()? {
                Some(f) => self.handle(&f, Instant::now()),
                None => break,
            }
        }
        Ok(())
    }

    fn enable_all(&mut self) -> Result<(), CanopenError> {
        let mut since = [Instant::now(); MOTORS];
        let mut last = [DriveState::Unknown; MOTORS];
        let max_syncs = 10_000;
        for _ in 0..max_syncs {
            for k in 0..MOTORS {
                let s = self.drives[k].state;
                if s == DriveState::Fault
                    && self.cfg.clear_faults_at_start
                    && self.controlwords[k] != cw::FAULT_RESET
                {
                    // The operator's explicit fault reset (rising edge).
                    self.controlwords[k] = cw::FAULT_RESET;
                } else {
                    self.controlwords[k] = s.next_toward_enabled().unwrap_or(cw::DISABLE_VOLTAGE);
                }
            }
            self.sync_exchange()?;
            if let Some(r) = self.stop.take() {
                return Err(CanopenError::Stopped(r));
            }
            let now = Instant::now();
            for k in 0..MOTORS {
                let d = &self.drives[k];
                if d.state != last[k] {
                    last[k] = d.state;
                    since[k] = now;
                }
                if d.state == DriveState::Fault && !self.cfg.clear_faults_at_start {
                    let node = d.node;
                    let error_code = self
                        .read_u32(k, obj::ERROR_CODE, 0, "error code")
                        .unwrap_or(0) as u16;
                    return Err(CanopenError::DriveFault { node, error_code });
                }
                if d.state != DriveState::OperationEnabled
                    && now - since[k] > self.cfg.state_timeout
                {
                    let want = match d.state {
                        DriveState::SwitchOnDisabled => DriveState::ReadyToSwitchOn,
                        DriveState::ReadyToSwitchOn => DriveState::SwitchedOn,
                        DriveState::Fault => DriveState::SwitchOnDisabled,
                        _ => DriveState::OperationEnabled,
                    };
                    return Err(CanopenError::Transition {
                        node: d.node,
                        state: d.state,
                        want,
                    });
                }
            }
            if self
                .drives
                .iter()
                .all(|d| d.state == DriveState::OperationEnabled)
            {
                return Ok(());
            }
        }
        Err(CanopenError::Transition {
            node: self.drives[0].node,
            state: self.drives[0].state,
            want: DriveState::OperationEnabled,
        })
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

#[cfg(test)]
mod tests {
    use super::*;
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
}
