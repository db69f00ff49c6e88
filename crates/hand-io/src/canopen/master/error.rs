//! Why the master failed, with the words for CANopen's states and
//! commands its messages use.

use super::*;
use crate::can::TransportError;
use crate::canopen::cia402::{supported_modes_text, DriveState};
use crate::canopen::nmt::{NmtCommand, NmtState};
use crate::canopen::sdo::AbortCode;
use crate::tendon::TendonError;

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
    #[error("drive node {node} is in Fault (error code 0x603F = 0x{error_code:04X}: {}); find and remove the cause, then start with the operator's fault reset (clear_faults_at_start)", crate::canopen::emcy::code_text(*error_code))]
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
pub(super) fn nmt_state_name(s: NmtState) -> &'static str {
    match s {
        NmtState::BootUp => "Boot-up",
        NmtState::Stopped => "Stopped",
        NmtState::Operational => "Operational",
        NmtState::PreOperational => "Pre-operational",
    }
}

/// An NMT command in words.
pub(super) fn nmt_command_name(c: NmtCommand) -> &'static str {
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
pub(super) fn vendor_note(object: &str, id: u32) -> &'static str {
    if !object.starts_with("0x1018:1") {
        return "";
    }
    match id {
        EMULATOR_VENDOR_ID => " (the drive emulator)",
        0x0000_00FB => " (Maxon)",
        _ => "",
    }
}
