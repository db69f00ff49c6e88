//! NMT (network management): the master's commands on COB-ID 0x000 and
//! the nodes' heartbeat / boot-up messages on 0x700 + node.

use super::cob;
use crate::can::CanFrame;

/// An NMT command (first byte of the 0x000 frame).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NmtCommand {
    /// Start remote node → Operational.
    Start = 0x01,
    /// Stop remote node → Stopped.
    Stop = 0x02,
    /// Enter Pre-operational.
    PreOperational = 0x80,
    /// Reset node (application and communication).
    ResetNode = 0x81,
    /// Reset communication.
    ResetCommunication = 0x82,
}

impl NmtCommand {
    /// The command of a command byte.
    pub fn from_byte(b: u8) -> Option<Self> {
        Some(match b {
            0x01 => Self::Start,
            0x02 => Self::Stop,
            0x80 => Self::PreOperational,
            0x81 => Self::ResetNode,
            0x82 => Self::ResetCommunication,
            _ => return None,
        })
    }
}

/// The NMT command frame for `node` (0 addresses every node).
pub fn command_frame(cmd: NmtCommand, node: u8) -> CanFrame {
    CanFrame::data(cob::NMT, &[cmd as u8, node]).expect("valid NMT frame")
}

/// An NMT command frame: the command and the addressed node (0 = all).
pub fn parse_command(f: &CanFrame) -> Option<(NmtCommand, u8)> {
    match (f.cob_id()?, f.payload()) {
        (cob::NMT, [c, n]) => Some((NmtCommand::from_byte(*c)?, *n)),
        _ => None,
    }
}

/// The NMT state a heartbeat reports.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NmtState {
    /// 0x00: the boot-up message (the node just entered Pre-operational).
    BootUp,
    /// 0x04.
    Stopped,
    /// 0x05.
    Operational,
    /// 0x7F.
    PreOperational,
}

impl NmtState {
    /// The heartbeat byte.
    pub fn byte(self) -> u8 {
        match self {
            Self::BootUp => 0x00,
            Self::Stopped => 0x04,
            Self::Operational => 0x05,
            Self::PreOperational => 0x7F,
        }
    }

    /// The state of a heartbeat byte (bit 7, the node-guarding toggle, is
    /// ignored).
    pub fn from_byte(b: u8) -> Option<Self> {
        Some(match b & 0x7F {
            0x00 => Self::BootUp,
            0x04 => Self::Stopped,
            0x05 => Self::Operational,
            0x7F => Self::PreOperational,
            _ => return None,
        })
    }
}

/// The heartbeat (or, with [`NmtState::BootUp`], boot-up) frame of `node`.
pub fn heartbeat_frame(node: u8, state: NmtState) -> CanFrame {
    CanFrame::data(cob::HEARTBEAT + u16::from(node), &[state.byte()]).expect("valid heartbeat")
}

/// A heartbeat or boot-up frame: the node and its state.
pub fn parse_heartbeat(f: &CanFrame) -> Option<(u8, NmtState)> {
    let id = f.cob_id()?;
    if !(cob::HEARTBEAT + 1..=cob::HEARTBEAT + 0x7F).contains(&id) {
        return None;
    }
    match f.payload() {
        [b] => Some(((id - cob::HEARTBEAT) as u8, NmtState::from_byte(*b)?)),
        _ => None,
    }
}

/// Node guarding: whether `f` is the master's guarding request to `node`
/// (a remote frame on 0x700 + node).
pub fn is_guard_request(f: &CanFrame, node: u8) -> bool {
    f.kind() == crate::can::FrameKind::Remote
        && matches!(f.id(), embedded_can::Id::Standard(_))
        && f.raw_id() == u32::from(cob::HEARTBEAT + u16::from(node))
}

/// Node guarding: `node`'s answer, its NMT state with the toggle bit 7
/// (0 in the first answer after a reset, then alternating, CiA 301).
pub fn guard_reply(node: u8, state: NmtState, toggle: bool) -> CanFrame {
    let b = state.byte() | if toggle { 0x80 } else { 0 };
    CanFrame::data(cob::HEARTBEAT + u16::from(node), &[b]).expect("valid guard reply")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frames() {
        let f = command_frame(NmtCommand::Start, 0);
        assert_eq!((f.cob_id(), f.payload()), (Some(0), &[0x01, 0x00][..]));
        assert_eq!(parse_command(&f), Some((NmtCommand::Start, 0)));
        let f = command_frame(NmtCommand::ResetNode, 5);
        assert_eq!(f.payload(), &[0x81, 0x05]);
        let b = heartbeat_frame(3, NmtState::BootUp);
        assert_eq!((b.cob_id(), b.payload()), (Some(0x703), &[0x00][..]));
        assert_eq!(parse_heartbeat(&b), Some((3, NmtState::BootUp)));
        let h = CanFrame::data(0x77F, &[0x7F]).unwrap();
        assert_eq!(parse_heartbeat(&h), Some((0x7F, NmtState::PreOperational)));
        assert_eq!(
            parse_heartbeat(&CanFrame::data(0x705, &[0x85]).unwrap()),
            Some((5, NmtState::Operational))
        );
        assert_eq!(
            parse_heartbeat(&CanFrame::data(0x705, &[0x01]).unwrap()),
            None
        );
        assert_eq!(
            parse_heartbeat(&CanFrame::data(0x700, &[0x05]).unwrap()),
            None
        );
        let rtr = CanFrame::remote(
            embedded_can::Id::Standard(embedded_can::StandardId::new(0x705).unwrap()),
            1,
        )
        .unwrap();
        assert!(is_guard_request(&rtr, 5));
        assert!(!is_guard_request(&rtr, 4));
        assert!(!is_guard_request(
            &heartbeat_frame(5, NmtState::Operational),
            5
        ));
        assert_eq!(parse_heartbeat(&rtr), None, "a request is no heartbeat");
        let g = guard_reply(5, NmtState::Operational, true);
        assert_eq!((g.cob_id(), g.payload()), (Some(0x705), &[0x85][..]));
        assert_eq!(
            guard_reply(5, NmtState::PreOperational, false).payload(),
            &[0x7F]
        );
    }
}
