//! CAN frames and the transport trait both buses implement.
//!
//! The frame is classic CAN 2.0 (up to 8 data bytes), with standard
//! (11-bit) or extended (29-bit) identifiers; CANopen itself only uses
//! standard identifiers, but a gateway may forward anything. It implements
//! [`embedded_can::Frame`], so code written against that trait works with
//! it. The Linux `can_id` encoding (identifier plus the EFF/RTR/ERR flag
//! bits of `<linux/can.h>`) is here too because cannelloni and SocketCAN
//! both carry it.

use embedded_can::{ExtendedId, Id, StandardId};
use std::fmt;
use std::time::Duration;

/// `CAN_EFF_FLAG` of `<linux/can.h>`: extended frame format (29-bit id).
pub const CAN_EFF_FLAG: u32 = 0x8000_0000;
/// `CAN_RTR_FLAG`: remote transmission request.
pub const CAN_RTR_FLAG: u32 = 0x4000_0000;
/// `CAN_ERR_FLAG`: error message frame (SocketCAN error reporting).
pub const CAN_ERR_FLAG: u32 = 0x2000_0000;
/// `CAN_SFF_MASK`: the 11 bits of a standard identifier.
pub const CAN_SFF_MASK: u32 = 0x0000_07FF;
/// `CAN_EFF_MASK`: the 29 bits of an extended identifier.
pub const CAN_EFF_MASK: u32 = 0x1FFF_FFFF;

/// What a frame is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum FrameKind {
    /// A data frame.
    Data,
    /// A remote frame (RTR): a DLC and no data.
    Remote,
    /// An error frame as SocketCAN reports it (the id carries error class
    /// bits; see `<linux/can/error.h>`).
    Error,
}

/// A classic CAN frame.
#[derive(Clone, Copy, PartialEq, Eq, Hash)]
pub struct CanFrame {
    id: Id,
    kind: FrameKind,
    dlc: u8,
    data: [u8; 8],
}

impl CanFrame {
    /// A data frame with a standard identifier; `None` if the identifier is
    /// above 0x7FF or there are more than 8 bytes.
    pub fn data(id: u16, data: &[u8]) -> Option<Self> {
        Self::new_data(Id::Standard(StandardId::new(id)?), data)
    }

    /// A data frame with any identifier.
    pub fn new_data(id: Id, data: &[u8]) -> Option<Self> {
        if data.len() > 8 {
            return None;
        }
        let mut d = [0; 8];
        d[..data.len()].copy_from_slice(data);
        Some(CanFrame {
            id,
            kind: FrameKind::Data,
            dlc: data.len() as u8,
            data: d,
        })
    }

    /// A remote frame asking for `dlc` bytes.
    pub fn remote(id: Id, dlc: u8) -> Option<Self> {
        (dlc <= 8).then_some(CanFrame {
            id,
            kind: FrameKind::Remote,
            dlc,
            data: [0; 8],
        })
    }

    /// An error frame with the error class bits `class` (29 bits).
    pub fn error(class: u32, data: &[u8]) -> Option<Self> {
        let mut f = Self::new_data(Id::Extended(ExtendedId::new(class & CAN_EFF_MASK)?), data)?;
        f.kind = FrameKind::Error;
        Some(f)
    }

    /// The identifier.
    pub fn id(&self) -> Id {
        self.id
    }

    /// The raw identifier value (11 or 29 bits).
    pub fn raw_id(&self) -> u32 {
        match self.id {
            Id::Standard(s) => s.as_raw().into(),
            Id::Extended(e) => e.as_raw(),
        }
    }

    /// The 11-bit identifier of a standard data frame, the only kind
    /// CANopen uses; `None` for anything else.
    pub fn cob_id(&self) -> Option<u16> {
        match (self.id, self.kind) {
            (Id::Standard(s), FrameKind::Data) => Some(s.as_raw()),
            _ => None,
        }
    }

    /// Data, remote or error.
    pub fn kind(&self) -> FrameKind {
        self.kind
    }

    /// The data length code (for a remote frame: the length asked for).
    pub fn dlc(&self) -> u8 {
        self.dlc
    }

    /// The data bytes (empty for a remote frame).
    pub fn payload(&self) -> &[u8] {
        match self.kind {
            FrameKind::Remote => &[],
            _ => &self.data[..self.dlc as usize],
        }
    }

    /// The Linux `can_id`: identifier with the EFF, RTR and ERR flags.
    pub fn linux_can_id(&self) -> u32 {
        let mut v = self.raw_id();
        if matches!(self.id, Id::Extended(_)) && self.kind != FrameKind::Error {
            v |= CAN_EFF_FLAG;
        }
        match self.kind {
            FrameKind::Data => {}
            FrameKind::Remote => v |= CAN_RTR_FLAG,
            FrameKind::Error => v |= CAN_ERR_FLAG,
        }
        v
    }

    /// The frame of a Linux `can_id`, a length and the data (ignored for a
    /// remote frame). `None` if the length is above 8 or the data is short.
    pub fn from_linux(can_id: u32, len: u8, data: &[u8]) -> Option<Self> {
        if len > 8 {
            return None;
        }
        if can_id & CAN_ERR_FLAG != 0 {
            return Self::error(can_id & CAN_EFF_MASK, data.get(..len as usize)?);
        }
        let id = if can_id & CAN_EFF_FLAG != 0 {
            Id::Extended(ExtendedId::new(can_id & CAN_EFF_MASK)?)
        } else {
            Id::Standard(StandardId::new((can_id & CAN_SFF_MASK) as u16)?)
        };
        if can_id & CAN_RTR_FLAG != 0 {
            Self::remote(id, len)
        } else {
            Self::new_data(id, data.get(..len as usize)?)
        }
    }
}

impl fmt::Debug for CanFrame {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.id {
            Id::Standard(_) => write!(f, "{:03X}", self.raw_id())?,
            Id::Extended(_) => write!(f, "{:08X}", self.raw_id())?,
        }
        match self.kind {
            FrameKind::Remote => write!(f, " R [{}]", self.dlc),
            kind => {
                if kind == FrameKind::Error {
                    write!(f, " ERR")?;
                }
                write!(f, " [{}]", self.dlc)?;
                for b in self.payload() {
                    write!(f, " {b:02X}")?;
                }
                Ok(())
            }
        }
    }
}

impl embedded_can::Frame for CanFrame {
    fn new(id: impl Into<Id>, data: &[u8]) -> Option<Self> {
        Self::new_data(id.into(), data)
    }

    fn new_remote(id: impl Into<Id>, dlc: usize) -> Option<Self> {
        Self::remote(id.into(), u8::try_from(dlc).ok()?)
    }

    fn is_extended(&self) -> bool {
        matches!(self.id, Id::Extended(_))
    }

    fn is_remote_frame(&self) -> bool {
        self.kind == FrameKind::Remote
    }

    fn id(&self) -> Id {
        self.id
    }

    fn dlc(&self) -> usize {
        self.dlc.into()
    }

    fn data(&self) -> &[u8] {
        self.payload()
    }
}

/// Why a transport failed.
#[derive(Debug, thiserror::Error)]
pub enum TransportError {
    /// The operating system refused (socket, interface, permissions).
    #[error("{context}: {source}")]
    Io {
        /// What was being done.
        context: String,
        /// The error.
        #[source]
        source: std::io::Error,
    },
    /// The peer sent bytes that are not a valid packet.
    #[error("malformed packet from the bus: {0}")]
    Malformed(String),
    /// The transport cannot be used as configured.
    #[error("{0}")]
    Config(String),
}

impl TransportError {
    /// An I/O error with what was being done.
    pub fn io(context: impl Into<String>, source: std::io::Error) -> Self {
        TransportError::Io {
            context: context.into(),
            source,
        }
    }
}

/// A CAN bus, or a tunnel to one. Both calls to receive hand out frames
/// one at a time even where the transport delivers them in batches.
pub trait CanTransport: Send {
    /// Sends one frame.
    fn send(&mut self, frame: &CanFrame) -> Result<(), TransportError>;

    /// Sends several frames; a transport that can batch (cannelloni) puts
    /// them into as few packets as possible.
    fn send_all(&mut self, frames: &[CanFrame]) -> Result<(), TransportError> {
        frames.iter().try_for_each(|f| self.send(f))
    }

    /// The next frame, waiting up to `timeout`; `None` when none came.
    fn recv_timeout(&mut self, timeout: Duration) -> Result<Option<CanFrame>, TransportError>;

    /// The next frame if one is already there, without waiting.
    fn try_recv(&mut self) -> Result<Option<CanFrame>, TransportError>;
}

impl<T: CanTransport + ?Sized> CanTransport for Box<T> {
    fn send(&mut self, frame: &CanFrame) -> Result<(), TransportError> {
        (**self).send(frame)
    }
    fn send_all(&mut self, frames: &[CanFrame]) -> Result<(), TransportError> {
        (**self).send_all(frames)
    }
    fn recv_timeout(&mut self, timeout: Duration) -> Result<Option<CanFrame>, TransportError> {
        (**self).recv_timeout(timeout)
    }
    fn try_recv(&mut self) -> Result<Option<CanFrame>, TransportError> {
        (**self).try_recv()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use embedded_can::Frame;

    #[test]
    fn linux_can_id_flags() {
        let f = CanFrame::data(0x605, &[0x40, 0x18, 0x10, 0x01]).unwrap();
        assert_eq!(f.linux_can_id(), 0x605);
        assert_eq!(f.cob_id(), Some(0x605));
        let e =
            CanFrame::new_data(Id::Extended(ExtendedId::new(0x1234_5678).unwrap()), &[1]).unwrap();
        assert_eq!(e.linux_can_id(), 0x9234_5678);
        assert_eq!(e.cob_id(), None);
        let r = CanFrame::remote(Id::Standard(StandardId::new(0x701).unwrap()), 1).unwrap();
        assert_eq!(r.linux_can_id(), 0x4000_0701);
        assert!(r.payload().is_empty() && r.dlc() == 1 && r.is_remote_frame());
        let err = CanFrame::error(0x004, &[0, 4, 0, 0, 0, 0, 0, 0]).unwrap();
        assert_eq!(err.linux_can_id(), 0x2000_0004);
        for f in [f, e, r, err] {
            assert_eq!(
                CanFrame::from_linux(f.linux_can_id(), f.dlc(), &f.data).unwrap(),
                f
            );
        }
    }

    #[test]
    fn limits() {
        assert!(CanFrame::data(0x800, &[]).is_none());
        assert!(CanFrame::data(0x7FF, &[0; 9]).is_none());
        assert!(CanFrame::from_linux(0x123, 9, &[0; 9]).is_none());
        assert!(CanFrame::from_linux(0x123, 4, &[0; 3]).is_none());
        assert_eq!(
            format!("{:?}", CanFrame::data(0x80, &[]).unwrap()),
            "080 [0]"
        );
    }
}
