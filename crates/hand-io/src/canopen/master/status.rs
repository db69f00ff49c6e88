//! What the master knows of the drives: why they were stopped, each
//! drive's status, a cycle's readings.

use super::error::{nmt_command_name, nmt_state_name};
use crate::canopen::cia402::DriveState;
use crate::canopen::emcy::Emergency;
use crate::canopen::nmt::{NmtCommand, NmtState};
use crate::tendon::JOINTS;
use std::fmt;
use std::time::Instant;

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
    pub(super) last_heartbeat: Option<Instant>,
    /// A heartbeat came after the last NMT command broadcast.
    pub(super) heard_since_nmt: bool,
    pub(super) fresh: bool,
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

    pub(super) fn new(node: u8) -> Self {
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
