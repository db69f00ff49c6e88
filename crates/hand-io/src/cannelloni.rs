//! CAN over UDP in the cannelloni format, version 2, as real CAN-to-Ethernet
//! gateways and the `cannelloni` tunnel speak it.
//!
//! The layout, checked against the format's own description
//! (`doc/udp_format.md` of github.com/mguentner/cannelloni) and its codec
//! (`parser.cpp`, `cannelloni.h` there); everything is big-endian:
//!
//! ```text
//! packet header (5 bytes, CANNELLONI_DATA_PACKET_BASE_SIZE)
//!   u8  version   = 2            (CANNELLONI_FRAME_VERSION)
//!   u8  op_code   = 0            (DATA; 1 ACK and 2 NACK are not data)
//!   u8  seq_no                   (per packet, wrapping)
//!   u16 count                    (CAN frames that follow)
//! each frame (5 bytes + data, CANNELLONI_FRAME_BASE_SIZE = 5)
//!   u32 can_id                   (the Linux can_id: EFF 0x80000000,
//!                                 RTR 0x40000000, ERR 0x20000000 flags)
//!   u8  len                      (data length; bit 7 set = CAN FD, then
//!                                 a u8 flags byte follows)
//!   ..  data                     (len bytes; none for an RTR frame, whose
//!                                 len is its DLC)
//! ```
//!
//! An empty packet (count 0) is valid and carries nothing. CAN FD frames are
//! refused on decoding (this crate's frame is classic CAN).

use crate::can::{CanFrame, CanTransport, TransportError, CAN_RTR_FLAG};
use std::collections::VecDeque;
use std::net::{SocketAddr, UdpSocket};
use std::os::fd::AsRawFd;
use std::time::{Duration, Instant};

/// Protocol version this module speaks.
pub const VERSION: u8 = 2;
/// Op code of a data packet.
pub const OP_DATA: u8 = 0;
/// Size of the packet header.
pub const HEADER_LEN: usize = 5;
/// The CAN FD marker bit in `len`.
pub const CANFD_FRAME: u8 = 0x80;
/// At most this many frames go into one packet: 100 × 13 bytes stays below
/// the 1472-byte UDP payload of a 1500-byte Ethernet MTU.
pub const MAX_FRAMES_PER_PACKET: usize = 100;

/// Appends one data packet with `frames` to `out`.
///
/// # Panics
/// If there are more than [`MAX_FRAMES_PER_PACKET`] frames (a programming
/// error: [`CannelloniTransport::send_all`] splits larger batches).
pub fn encode(seq: u8, frames: &[CanFrame], out: &mut Vec<u8>) {
    assert!(
        frames.len() <= MAX_FRAMES_PER_PACKET,
        "too many frames for one packet"
    );
    out.extend_from_slice(&[VERSION, OP_DATA, seq]);
    out.extend_from_slice(&(frames.len() as u16).to_be_bytes());
    for f in frames {
        let can_id = f.linux_can_id();
        out.extend_from_slice(&can_id.to_be_bytes());
        out.push(f.dlc());
        if can_id & CAN_RTR_FLAG == 0 {
            out.extend_from_slice(f.payload());
        }
    }
}

/// A decoded data packet.
#[derive(Debug, Clone, PartialEq)]
pub struct Packet {
    /// Its sequence number.
    pub seq: u8,
    /// Its frames, in order.
    pub frames: Vec<CanFrame>,
}

/// Decodes one packet.
pub fn decode(buf: &[u8]) -> Result<Packet, TransportError> {
    let bad = |s: String| Err(TransportError::Malformed(s));
    if buf.len() < HEADER_LEN {
        return bad(format!(
            "{} bytes is shorter than the 5-byte header",
            buf.len()
        ));
    }
    if buf[0] != VERSION {
        return bad(format!(
            "cannelloni version {} (this end speaks version {VERSION}); update the gateway or tunnel",
            buf[0]
        ));
    }
    if buf[1] != OP_DATA {
        return bad(format!("op code {} is not DATA (0)", buf[1]));
    }
    let count = u16::from_be_bytes([buf[3], buf[4]]) as usize;
    let mut frames = Vec::with_capacity(count.min(MAX_FRAMES_PER_PACKET));
    let mut at = HEADER_LEN;
    for k in 0..count {
        let Some(head) = buf.get(at..at + 5) else {
            return bad(format!(
                "packet ends inside the header of frame {k} of {count}"
            ));
        };
        let can_id = u32::from_be_bytes([head[0], head[1], head[2], head[3]]);
        let len = head[4];
        at += 5;
        if len & CANFD_FRAME != 0 {
            return bad(format!(
                "frame {k} is CAN FD (len byte 0x{len:02X}); this end handles classic CAN only: \
                 configure the bus or gateway for CAN 2.0"
            ));
        }
        if len > 8 {
            return bad(format!("frame {k} has length {len} > 8"));
        }
        let data: &[u8] = if can_id & CAN_RTR_FLAG != 0 {
            &[]
        } else {
            let Some(d) = buf.get(at..at + len as usize) else {
                return bad(format!(
                    "packet ends inside the data of frame {k} of {count}"
                ));
            };
            at += len as usize;
            d
        };
        let frame = if can_id & CAN_RTR_FLAG != 0 {
            CanFrame::from_linux(can_id, len, &[0; 8])
        } else {
            CanFrame::from_linux(can_id, len, data)
        };
        match frame {
            Some(f) => frames.push(f),
            None => return bad(format!("frame {k} has an invalid can_id 0x{can_id:08X}")),
        }
    }
    if at != buf.len() {
        return bad(format!(
            "{} bytes left over after {count} frames",
            buf.len() - at
        ));
    }
    Ok(Packet {
        seq: buf[2],
        frames,
    })
}

/// Counters of a cannelloni endpoint.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct CannelloniStats {
    /// Packets sent.
    pub packets_sent: u64,
    /// Packets received and decoded.
    pub packets_received: u64,
    /// Frames received.
    pub frames_received: u64,
    /// Received sequence numbers that did not follow the previous one
    /// (lost or reordered packets).
    pub sequence_gaps: u64,
    /// Packets that could not be decoded, or came from another address
    /// than the peer's; they are dropped.
    pub dropped_packets: u64,
}

/// A cannelloni endpoint over UDP.
///
/// The socket is non-blocking and waits with `poll(2)`, so that
/// [`CanTransport::try_recv`] and [`CanTransport::recv_timeout`] cost one
/// system call each.
#[derive(Debug)]
pub struct CannelloniTransport {
    socket: UdpSocket,
    peer: Option<SocketAddr>,
    learn_peer: bool,
    seq: u8,
    last_rx_seq: Option<u8>,
    rx: VecDeque<CanFrame>,
    buf: Vec<u8>,
    stats: CannelloniStats,
}

impl CannelloniTransport {
    /// Binds `local` and talks to `peer`; with no peer, the first packet's
    /// source becomes the peer (how a gateway-side endpoint such as the
    /// drive emulator finds its master), and nothing can be sent before.
    pub fn bind(local: SocketAddr, peer: Option<SocketAddr>) -> Result<Self, TransportError> {
        let socket = UdpSocket::bind(local).map_err(|e| {
            TransportError::io(format!("binding the cannelloni UDP socket to {local}"), e)
        })?;
        socket
            .set_nonblocking(true)
            .map_err(|e| TransportError::io("making the UDP socket non-blocking", e))?;
        Ok(CannelloniTransport {
            socket,
            peer,
            learn_peer: peer.is_none(),
            seq: 0,
            last_rx_seq: None,
            rx: VecDeque::new(),
            buf: vec![0; 65536],
            stats: CannelloniStats::default(),
        })
    }

    /// The local address (with the port the system chose for port 0).
    pub fn local_addr(&self) -> Result<SocketAddr, TransportError> {
        self.socket
            .local_addr()
            .map_err(|e| TransportError::io("reading the UDP socket's address", e))
    }

    /// The peer, once known.
    pub fn peer(&self) -> Option<SocketAddr> {
        self.peer
    }

    /// The counters.
    pub fn stats(&self) -> CannelloniStats {
        self.stats
    }

    fn send_packet(&mut self, frames: &[CanFrame]) -> Result<(), TransportError> {
        let Some(peer) = self.peer else {
            return Err(TransportError::Config(
                "no cannelloni peer yet: nothing has been received, and no peer address was given"
                    .into(),
            ));
        };
        let mut out = Vec::with_capacity(HEADER_LEN + 13 * frames.len());
        encode(self.seq, frames, &mut out);
        self.seq = self.seq.wrapping_add(1);
        match self.socket.send_to(&out, peer) {
            Ok(_) => {
                self.stats.packets_sent += 1;
                Ok(())
            }
            // Loopback with the peer not (yet) listening: ICMP port
            // unreachable surfaces on a later call; CAN has no delivery
            // guarantee either, so count it as a lost packet.
            Err(e) if e.kind() == std::io::ErrorKind::ConnectionRefused => Ok(()),
            Err(e) => Err(TransportError::io(
                format!("sending a cannelloni packet to {peer}"),
                e,
            )),
        }
    }

    /// Reads every datagram already waiting; true if any frame arrived.
    fn drain_socket(&mut self) -> Result<bool, TransportError> {
        let mut got = false;
        loop {
            match self.socket.recv_from(&mut self.buf) {
                Ok((n, src)) => {
                    if self.learn_peer && self.peer.is_none() {
                        self.peer = Some(src);
                    }
                    if Some(src) != self.peer {
                        self.stats.dropped_packets += 1;
                        continue;
                    }
                    match decode(&self.buf[..n]) {
                        Ok(p) => {
                            if let Some(last) = self.last_rx_seq {
                                if p.seq != last.wrapping_add(1) {
                                    self.stats.sequence_gaps += 1;
                                }
                            }
                            self.last_rx_seq = Some(p.seq);
                            self.stats.packets_received += 1;
                            self.stats.frames_received += p.frames.len() as u64;
                            got |= !p.frames.is_empty();
                            self.rx.extend(p.frames);
                        }
                        Err(_) => self.stats.dropped_packets += 1,
                    }
                }
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => return Ok(got),
                Err(e) if e.kind() == std::io::ErrorKind::ConnectionRefused => continue,
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
                Err(e) => {
                    return Err(TransportError::io(
                        "receiving from the cannelloni UDP socket",
                        e,
                    ))
                }
            }
        }
    }

    /// Waits until the socket is readable or `timeout` passes.
    fn wait_readable(&self, timeout: Duration) -> Result<(), TransportError> {
        let mut pfd = libc::pollfd {
            fd: self.socket.as_raw_fd(),
            events: libc::POLLIN,
            revents: 0,
        };
        // Round up so that a sub-millisecond wait still waits.
        let ms = timeout.as_micros().div_ceil(1000).min(i32::MAX as u128) as i32;
        // SAFETY: one valid pollfd for the duration of the call.
        let r = unsafe { libc::poll(&mut pfd, 1, ms) };
        if r < 0 {
            let e = std::io::Error::last_os_error();
            if e.kind() != std::io::ErrorKind::Interrupted {
                return Err(TransportError::io(
                    "waiting on the cannelloni UDP socket",
                    e,
                ));
            }
        }
        Ok(())
    }
}

impl CanTransport for CannelloniTransport {
    fn send(&mut self, frame: &CanFrame) -> Result<(), TransportError> {
        self.send_packet(std::slice::from_ref(frame))
    }

    fn send_all(&mut self, frames: &[CanFrame]) -> Result<(), TransportError> {
        frames
            .chunks(MAX_FRAMES_PER_PACKET)
            .try_for_each(|c| self.send_packet(c))
    }

    fn recv_timeout(&mut self, timeout: Duration) -> Result<Option<CanFrame>, TransportError> {
        if let Some(f) = self.rx.pop_front() {
            return Ok(Some(f));
        }
        let deadline = Instant::now() + timeout;
        loop {
            if self.drain_socket()? {
                return Ok(self.rx.pop_front());
            }
            let now = Instant::now();
            if now >= deadline {
                return Ok(None);
            }
            self.wait_readable(deadline - now)?;
        }
    }

    fn try_recv(&mut self) -> Result<Option<CanFrame>, TransportError> {
        if self.rx.is_empty() {
            self.drain_socket()?;
        }
        Ok(self.rx.pop_front())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use embedded_can::{ExtendedId, Id, StandardId};

    #[test]
    fn encodes_the_specified_bytes() {
        // Written from the format description: header 02 00 seq count(BE),
        // then can_id (BE) len data.
        let frames = [
            CanFrame::data(0x080, &[]).unwrap(),
            CanFrame::data(0x601, &[0x40, 0x18, 0x10, 0x01, 0, 0, 0, 0]).unwrap(),
            CanFrame::new_data(
                Id::Extended(ExtendedId::new(0x18DA_F110).unwrap()),
                &[0xAB, 0xCD],
            )
            .unwrap(),
            CanFrame::remote(Id::Standard(StandardId::new(0x701).unwrap()), 1).unwrap(),
        ];
        let mut out = Vec::new();
        encode(0x2A, &frames, &mut out);
        let want: Vec<u8> = vec![
            0x02, 0x00, 0x2A, 0x00, 0x04, // header
            0x00, 0x00, 0x00, 0x80, 0x00, // SYNC, no data
            0x00, 0x00, 0x06, 0x01, 0x08, 0x40, 0x18, 0x10, 0x01, 0x00, 0x00, 0x00, 0x00, 0x98,
            0xDA, 0xF1, 0x10, 0x02, 0xAB, 0xCD, // EFF flag set
            0x40, 0x00, 0x07, 0x01, 0x01, // RTR: DLC 1, no data bytes
        ];
        assert_eq!(out, want);
        let p = decode(&want).unwrap();
        assert_eq!(p.seq, 0x2A);
        assert_eq!(p.frames, frames);
    }

    #[test]
    fn decodes_empty_and_error_frames() {
        assert_eq!(decode(&[2, 0, 7, 0, 0]).unwrap().frames, vec![]);
        let p = decode(&[2, 0, 0, 0, 1, 0x20, 0, 0, 0x04, 8, 0, 4, 0, 0, 0, 0, 0, 0]).unwrap();
        assert_eq!(p.frames[0].kind(), crate::can::FrameKind::Error);
        assert_eq!(p.frames[0].raw_id(), 4);
    }

    #[test]
    fn refuses_malformed_packets() {
        let e = |b: &[u8]| decode(b).unwrap_err().to_string();
        assert!(e(&[2, 0, 0]).contains("shorter"));
        assert!(e(&[1, 0, 0, 0, 0]).contains("version 1"));
        assert!(e(&[2, 1, 0, 0, 0]).contains("op code 1"));
        assert!(e(&[2, 0, 0, 0, 1, 0, 0, 1, 0x23]).contains("inside the header"));
        assert!(e(&[2, 0, 0, 0, 1, 0, 0, 1, 0x23, 3, 1, 2]).contains("inside the data"));
        assert!(e(&[2, 0, 0, 0, 1, 0, 0, 1, 0x23, 0x88, 0, 1, 2]).contains("CAN FD"));
        assert!(e(&[2, 0, 0, 0, 1, 0, 0, 1, 0x23, 9]).contains("length 9"));
        assert!(e(&[2, 0, 0, 0, 0, 0xFF]).contains("left over"));
    }

    #[test]
    fn loopback_round_trip_learns_the_peer() {
        let lo: SocketAddr = "127.0.0.1:0".parse().unwrap();
        let mut a = CannelloniTransport::bind(lo, None).unwrap();
        let mut b = CannelloniTransport::bind(lo, Some(a.local_addr().unwrap())).unwrap();
        assert!(
            a.send(&CanFrame::data(0x80, &[]).unwrap()).is_err(),
            "no peer yet"
        );
        let frames: Vec<_> = (0..250u16)
            .map(|k| CanFrame::data(0x180 + (k % 8), &k.to_le_bytes()).unwrap())
            .collect();
        b.send_all(&frames).unwrap();
        let mut got = Vec::new();
        while let Some(f) = a.recv_timeout(Duration::from_secs(5)).unwrap() {
            got.push(f);
            if got.len() == frames.len() {
                break;
            }
        }
        assert_eq!(got, frames);
        assert_eq!(
            a.stats().packets_received,
            3,
            "250 frames in packets of 100"
        );
        assert_eq!(a.peer(), Some(b.local_addr().unwrap()));
        a.send(&CanFrame::data(0x701, &[0x05]).unwrap()).unwrap();
        let f = b.recv_timeout(Duration::from_secs(5)).unwrap().unwrap();
        assert_eq!(f.payload(), &[0x05]);
        assert_eq!(b.try_recv().unwrap(), None);
        assert_eq!(b.recv_timeout(Duration::from_millis(1)).unwrap(), None);
    }
}
