//! CANopen (CiA 301) services and the CiA 402 drive profile, as far as a
//! master of servo drives in cyclic synchronous torque mode needs them.
//!
//! Every module below is a pure codec or state machine over [`CanFrame`]s;
//! only [`master`] talks to a [`crate::can::CanTransport`]. The protocol
//! details were checked against open implementations: the CiA 402
//! statusword masks, controlword commands and mode numbers against
//! `canopen/profiles/p402.py` of the python-canopen project
//! (christiansandberg/canopen), the SDO command specifiers and abort codes
//! against its `sdo/constants.py` and `sdo/exceptions.py`, NMT commands and
//! states against its `nmt.py`, the EMCY layout against its `emcy.py`, and
//! the emergency error codes (0x2310, 0x8130, …) and error-register bits
//! against CANopenNode's `CO_Emergency.h`. The abort connection option
//! codes of 0x6007 (0 no action, 1 fault, 2 disable voltage, 3 quick stop)
//! follow the CiA 402 object description as quoted in open drive firmware.
//!
//! [`CanFrame`]: crate::can::CanFrame

pub mod cia402;
pub mod emcy;
pub mod master;
pub mod nmt;
pub mod pdo;
pub mod sdo;

/// COB-IDs of the predefined connection set (CiA 301).
pub mod cob {
    /// NMT commands, master → all.
    pub const NMT: u16 = 0x000;
    /// SYNC.
    pub const SYNC: u16 = 0x080;
    /// EMCY of node n: 0x080 + n.
    pub const EMCY: u16 = 0x080;
    /// TPDO1 of node n: 0x180 + n.
    pub const TPDO1: u16 = 0x180;
    /// RPDO1 of node n: 0x200 + n.
    pub const RPDO1: u16 = 0x200;
    /// SDO server → client (response) of node n: 0x580 + n.
    pub const SDO_TX: u16 = 0x580;
    /// SDO client → server (request) of node n: 0x600 + n.
    pub const SDO_RX: u16 = 0x600;
    /// Heartbeat and boot-up of node n: 0x700 + n.
    pub const HEARTBEAT: u16 = 0x700;
}

/// Object dictionary indices used here.
pub mod obj {
    /// Device type (u32).
    pub const DEVICE_TYPE: u16 = 0x1000;
    /// Error register (u8).
    pub const ERROR_REGISTER: u16 = 0x1001;
    /// Communication cycle period, µs (u32).
    pub const CYCLE_PERIOD: u16 = 0x1006;
    /// Consumer heartbeat time: sub 1 = node << 16 | ms (u32).
    pub const CONSUMER_HEARTBEAT: u16 = 0x1016;
    /// Producer heartbeat time, ms (u16).
    pub const PRODUCER_HEARTBEAT: u16 = 0x1017;
    /// Identity: 1 vendor id, 2 product code, 3 revision, 4 serial (u32).
    pub const IDENTITY: u16 = 0x1018;
    /// RPDO1 communication: 1 COB-ID (bit 31 = not valid), 2 transmission type.
    pub const RPDO1_COMM: u16 = 0x1400;
    /// RPDO1 mapping: 0 count, 1.. entries (index << 16 | sub << 8 | bits).
    pub const RPDO1_MAP: u16 = 0x1600;
    /// TPDO1 communication.
    pub const TPDO1_COMM: u16 = 0x1800;
    /// TPDO1 mapping.
    pub const TPDO1_MAP: u16 = 0x1A00;
    /// Abort connection option code (i16).
    pub const ABORT_CONNECTION: u16 = 0x6007;
    /// Quick stop option code (i16).
    pub const QUICK_STOP_OPTION: u16 = 0x605A;
    /// Torque slope, ‰ of the rated torque per second (u32).
    pub const TORQUE_SLOPE: u16 = 0x6087;
    /// Error code (u16).
    pub const ERROR_CODE: u16 = 0x603F;
    /// Controlword (u16).
    pub const CONTROLWORD: u16 = 0x6040;
    /// Statusword (u16).
    pub const STATUSWORD: u16 = 0x6041;
    /// Modes of operation (i8).
    pub const MODES_OF_OPERATION: u16 = 0x6060;
    /// Modes of operation display (i8).
    pub const MODES_DISPLAY: u16 = 0x6061;
    /// Position actual value, increments (i32).
    pub const POSITION_ACTUAL: u16 = 0x6064;
    /// Target torque, per mille of rated torque (i16).
    pub const TARGET_TORQUE: u16 = 0x6071;
    /// Motor rated torque, mN·m (u32).
    pub const RATED_TORQUE: u16 = 0x6076;
    /// Torque actual value, per mille of rated torque (i16).
    pub const TORQUE_ACTUAL: u16 = 0x6077;
    /// Supported drive modes (u32): bit 9 = cyclic synchronous torque.
    pub const SUPPORTED_MODES: u16 = 0x6502;
}

/// Mode of operation 10: cyclic synchronous torque (CST).
pub const MODE_CST: i8 = 10;
/// Bit of CST in 0x6502.
pub const SUPPORTED_CST: u32 = 1 << 9;
