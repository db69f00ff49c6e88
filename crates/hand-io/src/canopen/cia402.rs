//! The CiA 402 drive state machine: states decoded from the statusword
//! 0x6041, commands encoded in the controlword 0x6040, and the drive-side
//! transitions (used by the emulator, and by the master's tests).

use std::fmt;

/// Controlword commands (bits 7 fault reset, 3 enable operation, 2 quick
/// stop — active low, 1 enable voltage, 0 switch on).
pub mod cw {
    /// Shutdown: → Ready to switch on.
    pub const SHUTDOWN: u16 = 0x0006;
    /// Switch on: → Switched on (also "disable operation" from Operation enabled).
    pub const SWITCH_ON: u16 = 0x0007;
    /// Enable operation: → Operation enabled.
    pub const ENABLE_OPERATION: u16 = 0x000F;
    /// Disable voltage: → Switch on disabled.
    pub const DISABLE_VOLTAGE: u16 = 0x0000;
    /// Quick stop: Operation enabled → Quick stop active.
    pub const QUICK_STOP: u16 = 0x0002;
    /// Fault reset, acted on at the rising edge of bit 7.
    pub const FAULT_RESET: u16 = 0x0080;
}

/// A state of the CiA 402 finite state automaton.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum DriveState {
    /// Not ready to switch on (initialising).
    NotReadyToSwitchOn,
    /// Switch on disabled: no power to the motor.
    SwitchOnDisabled,
    /// Ready to switch on.
    ReadyToSwitchOn,
    /// Switched on: power stage ready, no torque.
    SwitchedOn,
    /// Operation enabled: the drive follows its set-point.
    OperationEnabled,
    /// Quick stop active: the drive stops, and holds no torque in CST here.
    QuickStopActive,
    /// Fault reaction active.
    FaultReactionActive,
    /// Fault: power off until a fault reset.
    Fault,
    /// A statusword that matches no state.
    Unknown,
}

impl DriveState {
    /// The state a statusword shows (masks 0x4F / 0x6F of CiA 402).
    pub fn from_statusword(sw: u16) -> Self {
        match (sw & 0x4F, sw & 0x6F) {
            (0x00, _) => Self::NotReadyToSwitchOn,
            (0x40, _) => Self::SwitchOnDisabled,
            (_, 0x21) => Self::ReadyToSwitchOn,
            (_, 0x23) => Self::SwitchedOn,
            (_, 0x27) => Self::OperationEnabled,
            (_, 0x07) => Self::QuickStopActive,
            (0x0F, _) => Self::FaultReactionActive,
            (0x08, _) => Self::Fault,
            _ => Self::Unknown,
        }
    }

    /// The state bits of the statusword a drive in this state shows, with
    /// bit 4 (voltage enabled) where the power stage has voltage.
    pub fn statusword_bits(self) -> u16 {
        match self {
            Self::NotReadyToSwitchOn => 0x0000,
            Self::SwitchOnDisabled => 0x0040,
            Self::ReadyToSwitchOn => 0x0031,
            Self::SwitchedOn => 0x0033,
            Self::OperationEnabled => 0x0037,
            Self::QuickStopActive => 0x0017,
            Self::FaultReactionActive => 0x001F,
            Self::Fault => 0x0008,
            Self::Unknown => 0x0000,
        }
    }

    /// The controlword that moves a drive one step toward Operation
    /// enabled; `None` from Fault (only an operator's fault reset leaves
    /// it) and from states the drive leaves by itself.
    pub fn next_toward_enabled(self) -> Option<u16> {
        match self {
            Self::SwitchOnDisabled => Some(cw::SHUTDOWN),
            Self::ReadyToSwitchOn => Some(cw::SWITCH_ON),
            Self::SwitchedOn | Self::OperationEnabled => Some(cw::ENABLE_OPERATION),
            Self::QuickStopActive => Some(cw::DISABLE_VOLTAGE),
            _ => None,
        }
    }

    /// The drive side: the state after the drive receives controlword
    /// `cw` (with `prev_cw` the one before, for the fault-reset edge), per
    /// the transitions of CiA 402 (numbers in the comments).
    pub fn on_controlword(self, cw: u16, prev_cw: u16) -> Self {
        let shutdown = cw & 0x87 == 0x06;
        let switch_on = cw & 0x8F == 0x07;
        let enable = cw & 0x8F == 0x0F;
        let disable_voltage = cw & 0x82 == 0x00;
        let quick_stop = cw & 0x86 == 0x02;
        let fault_reset = cw & 0x80 != 0 && prev_cw & 0x80 == 0;
        match self {
            Self::SwitchOnDisabled if shutdown => Self::ReadyToSwitchOn, // 2
            Self::ReadyToSwitchOn if switch_on || enable => Self::SwitchedOn, // 3
            Self::ReadyToSwitchOn if disable_voltage || quick_stop => Self::SwitchOnDisabled, // 7
            Self::SwitchedOn if enable => Self::OperationEnabled,        // 4
            Self::SwitchedOn if shutdown => Self::ReadyToSwitchOn,       // 6
            Self::SwitchedOn if disable_voltage || quick_stop => Self::SwitchOnDisabled, // 10
            Self::OperationEnabled if switch_on => Self::SwitchedOn,     // 5
            Self::OperationEnabled if shutdown => Self::ReadyToSwitchOn, // 8
            Self::OperationEnabled if disable_voltage => Self::SwitchOnDisabled, // 9
            Self::OperationEnabled if quick_stop => Self::QuickStopActive, // 11
            Self::QuickStopActive if enable => Self::OperationEnabled,   // 16
            Self::QuickStopActive if disable_voltage => Self::SwitchOnDisabled, // 12
            Self::Fault if fault_reset => Self::SwitchOnDisabled,        // 15
            s => s,
        }
    }

    /// Whether the motor may carry torque in this state.
    pub fn torque_enabled(self) -> bool {
        self == Self::OperationEnabled
    }
}

/// The operation modes of the bits of 0x6502 (supported drive modes), as
/// CiA 402 numbers them (bit 4 is reserved; bits 16..31 are the
/// manufacturer's).
const SUPPORTED_MODE_BITS: [(u32, &str); 9] = [
    (0, "profile position"),
    (1, "velocity"),
    (2, "profile velocity"),
    (3, "profile torque"),
    (5, "homing"),
    (6, "interpolated position"),
    (7, "cyclic synchronous position"),
    (8, "cyclic synchronous velocity"),
    (9, "cyclic synchronous torque"),
];

/// The modes a 0x6502 value offers, in words ("none" when it offers no
/// standard mode), so that a refusal says what the drive can do.
pub fn supported_modes_text(bits: u32) -> String {
    let names: Vec<&str> = SUPPORTED_MODE_BITS
        .iter()
        .filter(|(b, _)| bits & (1 << b) != 0)
        .map(|(_, n)| *n)
        .collect();
    if names.is_empty() {
        "none of the standard modes".into()
    } else {
        names.join(", ")
    }
}

impl fmt::Display for DriveState {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Self::NotReadyToSwitchOn => "Not ready to switch on",
            Self::SwitchOnDisabled => "Switch on disabled",
            Self::ReadyToSwitchOn => "Ready to switch on",
            Self::SwitchedOn => "Switched on",
            Self::OperationEnabled => "Operation enabled",
            Self::QuickStopActive => "Quick stop active",
            Self::FaultReactionActive => "Fault reaction active",
            Self::Fault => "Fault",
            Self::Unknown => "unknown state",
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use DriveState::*;

    #[test]
    fn statusword_decoding() {
        // Values as drives send them, with bits 9 (remote) and 7 (warning).
        assert_eq!(DriveState::from_statusword(0x0250), SwitchOnDisabled);
        assert_eq!(DriveState::from_statusword(0x0231), ReadyToSwitchOn);
        assert_eq!(DriveState::from_statusword(0x0233), SwitchedOn);
        assert_eq!(DriveState::from_statusword(0x1237), OperationEnabled);
        assert_eq!(DriveState::from_statusword(0x0217), QuickStopActive);
        assert_eq!(DriveState::from_statusword(0x021F), FaultReactionActive);
        assert_eq!(DriveState::from_statusword(0x0288), Fault);
        assert_eq!(DriveState::from_statusword(0x0000), NotReadyToSwitchOn);
        for s in [
            NotReadyToSwitchOn,
            SwitchOnDisabled,
            ReadyToSwitchOn,
            SwitchedOn,
            OperationEnabled,
            QuickStopActive,
            FaultReactionActive,
            Fault,
        ] {
            assert_eq!(DriveState::from_statusword(s.statusword_bits() | 0x0200), s);
        }
    }

    #[test]
    fn supported_modes_are_named_by_their_0x6502_bits() {
        assert_eq!(supported_modes_text(0x0080), "cyclic synchronous position");
        assert_eq!(
            supported_modes_text(0x0385),
            "profile position, profile velocity, cyclic synchronous position, cyclic synchronous velocity, cyclic synchronous torque"
        );
        // Bit 4 is reserved and bits 16.. are the manufacturer's.
        assert_eq!(
            supported_modes_text(0x0001_0010),
            "none of the standard modes"
        );
    }

    #[test]
    fn enabling_walks_the_state_machine() {
        let mut s = SwitchOnDisabled;
        let mut prev = 0;
        let mut steps = Vec::new();
        while s != OperationEnabled {
            let c = s.next_toward_enabled().unwrap();
            steps.push(c);
            s = s.on_controlword(c, prev);
            prev = c;
        }
        assert_eq!(steps, [cw::SHUTDOWN, cw::SWITCH_ON, cw::ENABLE_OPERATION]);
        assert_eq!(s.on_controlword(cw::QUICK_STOP, prev), QuickStopActive);
        assert_eq!(
            QuickStopActive.on_controlword(cw::QUICK_STOP, cw::QUICK_STOP),
            QuickStopActive
        );
        assert_eq!(
            QuickStopActive.on_controlword(cw::DISABLE_VOLTAGE, 2),
            SwitchOnDisabled
        );
        assert_eq!(
            OperationEnabled.on_controlword(cw::SHUTDOWN, 0xF),
            ReadyToSwitchOn
        );
        assert_eq!(
            ReadyToSwitchOn.on_controlword(cw::DISABLE_VOLTAGE, 6),
            SwitchOnDisabled
        );
        // Fault: only the rising edge of bit 7 leaves it.
        assert_eq!(Fault.next_toward_enabled(), None);
        assert_eq!(Fault.on_controlword(cw::ENABLE_OPERATION, 0), Fault);
        assert_eq!(
            Fault.on_controlword(cw::FAULT_RESET, cw::FAULT_RESET),
            Fault
        );
        assert_eq!(Fault.on_controlword(cw::FAULT_RESET, 0), SwitchOnDisabled);
    }
}
