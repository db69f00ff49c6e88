//! The SocketCAN transport for real buses (`can0`, or `vcan0` for tests),
//! through the `socketcan` crate. Behind the cargo feature `socketcan`.
//!
//! Frames are converted through the kernel's `struct can_frame`: the Linux
//! `can_id` with its EFF/RTR/ERR flags, the length and the data, the same
//! encoding cannelloni carries, so both transports hand the master
//! identical frames.

use crate::can::{CanFrame, CanTransport, TransportError};
use ::socketcan::{CanSocket, EmbeddedFrame, Frame as _, Socket};
use std::time::Duration;

/// Our frame as a `socketcan` frame.
pub fn to_socketcan(f: &CanFrame) -> ::socketcan::CanFrame {
    let mut raw = ::socketcan::frame::can_frame_default();
    raw.can_id = f.linux_can_id();
    raw.can_dlc = f.dlc();
    raw.data[..f.payload().len()].copy_from_slice(f.payload());
    ::socketcan::CanFrame::from(raw)
}

/// A `socketcan` frame as ours; `None` only for a frame the kernel would
/// never deliver (length above 8).
pub fn from_socketcan(f: &::socketcan::CanFrame) -> Option<CanFrame> {
    let data = EmbeddedFrame::data(f);
    CanFrame::from_linux(f.id_word(), EmbeddedFrame::dlc(f) as u8, data)
}

/// A raw CAN socket bound to one interface.
#[derive(Debug)]
pub struct SocketCanTransport {
    socket: CanSocket,
    interface: String,
}

impl SocketCanTransport {
    /// Opens `interface` (e.g. `can0`). The interface must be up, with its
    /// bit rate set (`ip link set can0 up type can bitrate 1000000`).
    pub fn open(interface: &str) -> Result<Self, TransportError> {
        let socket = CanSocket::open(interface).map_err(|e| {
            TransportError::io(
                format!(
                    "opening SocketCAN interface {interface} (is it up? `ip link show {interface}`; \
                     a kernel without AF_CAN needs the can and can_raw modules)"
                ),
                e,
            )
        })?;
        socket
            .set_nonblocking(false)
            .map_err(|e| TransportError::io("configuring the CAN socket", e))?;
        Ok(SocketCanTransport {
            socket,
            interface: interface.into(),
        })
    }
}

impl CanTransport for SocketCanTransport {
    fn send(&mut self, frame: &CanFrame) -> Result<(), TransportError> {
        self.socket
            .write_frame(&to_socketcan(frame))
            .map_err(|e| TransportError::io(format!("writing to {}", self.interface), e))
    }

    fn recv_timeout(&mut self, timeout: Duration) -> Result<Option<CanFrame>, TransportError> {
        match self.socket.read_frame_timeout(timeout) {
            Ok(f) => Ok(from_socketcan(&f)),
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::TimedOut | std::io::ErrorKind::WouldBlock
                ) =>
            {
                Ok(None)
            }
            Err(e) => Err(TransportError::io(
                format!("reading from {}", self.interface),
                e,
            )),
        }
    }

    fn try_recv(&mut self) -> Result<Option<CanFrame>, TransportError> {
        self.recv_timeout(Duration::ZERO)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use embedded_can::{ExtendedId, Id, StandardId};

    #[test]
    fn frame_conversion_keeps_id_flags_and_data() {
        let frames = [
            CanFrame::data(0x601, &[0x2B, 0x17, 0x10, 0x00, 0x32, 0x00]).unwrap(),
            CanFrame::data(0x080, &[]).unwrap(),
            CanFrame::new_data(
                Id::Extended(ExtendedId::new(0x1ABC_DEF0).unwrap()),
                &[1, 2, 3],
            )
            .unwrap(),
            CanFrame::remote(Id::Standard(StandardId::new(0x705).unwrap()), 1).unwrap(),
        ];
        for f in frames {
            let s = to_socketcan(&f);
            assert_eq!(s.id_word(), f.linux_can_id());
            assert_eq!(
                EmbeddedFrame::is_remote_frame(&s),
                f.kind() == crate::can::FrameKind::Remote
            );
            assert_eq!(from_socketcan(&s), Some(f));
        }
    }

    /// Needs a `vcan0` interface (`ip link add vcan0 type vcan && ip link
    /// set vcan0 up`); skips, saying why, where the kernel has no AF_CAN or
    /// no such interface.
    #[test]
    fn vcan_round_trip_or_skip() {
        // SAFETY: plain socket(2) call; the descriptor is closed below.
        let fd = unsafe { libc::socket(libc::AF_CAN, libc::SOCK_RAW, libc::CAN_RAW) };
        if fd < 0 {
            eprintln!(
                "skipped: this kernel has no AF_CAN socket family ({})",
                std::io::Error::last_os_error()
            );
            return;
        }
        // SAFETY: fd is a descriptor we own.
        unsafe { libc::close(fd) };
        let (mut a, mut b) = match (
            SocketCanTransport::open("vcan0"),
            SocketCanTransport::open("vcan0"),
        ) {
            (Ok(a), Ok(b)) => (a, b),
            (Err(e), _) | (_, Err(e)) => {
                eprintln!("skipped: no vcan0 interface: {e}");
                return;
            }
        };
        let f = CanFrame::data(0x181, &[0x27, 0x02, 1, 2, 3, 4, 5, 6]).unwrap();
        a.send(&f).unwrap();
        assert_eq!(b.recv_timeout(Duration::from_secs(1)).unwrap(), Some(f));
    }
}
