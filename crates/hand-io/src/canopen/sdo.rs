//! SDO transfers: the expedited client (up to 4 bytes) the master uses,
//! and a server ([`SdoServer`]) with expedited and segmented transfers.
//!
//! Requests go to 0x600 + node, responses come from 0x580 + node; the 8
//! data bytes are a command specifier, the index (u16 LE), the sub-index
//! and 4 data bytes. Initiate download (write): 0x23/0x27/0x2B/0x2F for
//! 4/3/2/1 bytes (ccs = 1, e = 1, s = 1, n = 4 − length); its response
//! 0x60. Initiate upload (read): 0x40; its expedited response 0x43/0x47/
//! 0x4B/0x4F. Abort: 0x80 with a u32 abort code. Every object the CST
//! master touches fits in 4 bytes, so its client does not do segmented
//! transfers; a server that answers with one is reported.
//!
//! Segmented (CiA 301 §7.2.4.3): an initiate without the e bit (0x21 with
//! the size in bytes 4..8, or 0x20 without) opens a download, answered
//! 0x60; then segments `0 0 0 t n n n c` carry 7 − n bytes in bytes 1..8,
//! each answered `0 0 1 t 0 0 0 0`, with the toggle bit t starting at 0
//! and alternating, c = 1 on the last. An upload of more than 4 bytes is
//! answered 0x41 with the size; the client then asks each segment with
//! `0 1 1 t 0 0 0 0` and gets `0 0 0 t n n n c`. A toggle bit that did not
//! alternate aborts with 0x05030000. Block transfers (ccs 5 and 6) are
//! refused with 0x05040001. A segmented transfer the client leaves
//! without a request for longer than the server's timeout
//! ([`DEFAULT_SERVER_TIMEOUT`]) is aborted with 0x05040000 ("SDO protocol
//! timed out", CiA 301 §7.2.4.3.17), so a client that died mid-transfer
//! does not hold the channel.

use super::cob;
use crate::can::CanFrame;
use std::fmt;
use std::time::{Duration, Instant};

/// An SDO abort code with its meaning.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct AbortCode(pub u32);

/// Toggle bit not alternated.
///
/// (The server's codes below are also what [`SdoServer`] answers.)
pub const ABORT_TOGGLE: u32 = 0x0503_0000;
/// SDO protocol timed out.
pub const ABORT_TIMEOUT: u32 = 0x0504_0000;
/// Client/server command specifier not valid or unknown.
pub const ABORT_COMMAND: u32 = 0x0504_0001;
/// Out of memory (a segmented download longer than the server keeps).
pub const ABORT_OUT_OF_MEMORY: u32 = 0x0504_0005;
/// Attempt to write a read-only object.
pub const ABORT_READ_ONLY: u32 = 0x0601_0002;
/// Object does not exist in the object dictionary.
pub const ABORT_NO_OBJECT: u32 = 0x0602_0000;
/// Object cannot be mapped to the PDO.
pub const ABORT_NOT_MAPPABLE: u32 = 0x0604_0041;
/// The number and length of the objects to be mapped would exceed the PDO length.
pub const ABORT_PDO_LENGTH: u32 = 0x0604_0042;
/// Data type does not match, length of service parameter does not match.
pub const ABORT_LENGTH: u32 = 0x0607_0010;
/// Sub-index does not exist.
pub const ABORT_NO_SUB: u32 = 0x0609_0011;
/// Invalid value for parameter (download only).
pub const ABORT_VALUE: u32 = 0x0609_0030;
/// Data cannot be transferred or stored because of the present device state.
pub const ABORT_DEVICE_STATE: u32 = 0x0800_0022;

impl AbortCode {
    /// The meaning of the code (CiA 301 table of SDO abort codes).
    pub fn text(self) -> &'static str {
        match self.0 {
            0x0503_0000 => "toggle bit not alternated",
            0x0504_0000 => "SDO protocol timed out",
            0x0504_0001 => "client/server command specifier not valid or unknown",
            0x0504_0002 => "invalid block size",
            0x0504_0003 => "invalid sequence number",
            0x0504_0004 => "CRC error",
            0x0504_0005 => "out of memory",
            0x0601_0000 => "unsupported access to an object",
            0x0601_0001 => "attempt to read a write-only object",
            0x0601_0002 => "attempt to write a read-only object",
            0x0602_0000 => "object does not exist in the object dictionary",
            0x0604_0041 => "object cannot be mapped to the PDO",
            0x0604_0042 => {
                "the number and length of the objects to be mapped would exceed the PDO length"
            }
            0x0604_0043 => "general parameter incompatibility",
            0x0604_0047 => "general internal incompatibility in the device",
            0x0606_0000 => "access failed due to a hardware error",
            0x0607_0010 => "data type does not match, length of service parameter does not match",
            0x0607_0012 => "data type does not match, length of service parameter too high",
            0x0607_0013 => "data type does not match, length of service parameter too low",
            0x0609_0011 => "sub-index does not exist",
            0x0609_0030 => "invalid value for parameter",
            0x0609_0031 => "value of parameter written too high",
            0x0609_0032 => "value of parameter written too low",
            0x0609_0036 => "maximum value is less than minimum value",
            0x060A_0023 => "resource not available: SDO connection",
            0x0800_0000 => "general error",
            0x0800_0020 => "data cannot be transferred or stored to the application",
            0x0800_0021 => "data cannot be transferred or stored because of local control",
            0x0800_0022 => {
                "data cannot be transferred or stored because of the present device state"
            }
            0x0800_0023 => {
                "object dictionary dynamic generation failed or no object dictionary present"
            }
            0x0800_0024 => "no data available",
            _ => "unknown abort code",
        }
    }
}

impl fmt::Display for AbortCode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "0x{:08X} ({})", self.0, self.text())
    }
}

fn frame(id: u16, cmd: u8, index: u16, sub: u8, data: [u8; 4]) -> CanFrame {
    let i = index.to_le_bytes();
    CanFrame::data(
        id,
        &[cmd, i[0], i[1], sub, data[0], data[1], data[2], data[3]],
    )
    .expect("valid SDO frame")
}

fn pad(data: &[u8]) -> [u8; 4] {
    let mut d = [0; 4];
    d[..data.len()].copy_from_slice(data);
    d
}

/// Client: write `data` (1 to 4 bytes, little-endian) to node's index:sub.
///
/// # Panics
/// If `data` is empty or longer than 4 bytes.
pub fn download_request(node: u8, index: u16, sub: u8, data: &[u8]) -> CanFrame {
    assert!(
        (1..=4).contains(&data.len()),
        "expedited SDO carries 1 to 4 bytes"
    );
    let cmd = 0x23 | ((4 - data.len() as u8) << 2);
    frame(cob::SDO_RX + u16::from(node), cmd, index, sub, pad(data))
}

/// Client: read node's index:sub.
pub fn upload_request(node: u8, index: u16, sub: u8) -> CanFrame {
    frame(cob::SDO_RX + u16::from(node), 0x40, index, sub, [0; 4])
}

/// Client or server: abort the transfer of index:sub. `to_server` picks
/// the direction (a client aborts on 0x600 + node).
pub fn abort_frame(node: u8, index: u16, sub: u8, code: u32, to_server: bool) -> CanFrame {
    let base = if to_server { cob::SDO_RX } else { cob::SDO_TX };
    frame(base + u16::from(node), 0x80, index, sub, code.to_le_bytes())
}

/// What a server answered.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Reply {
    /// The download (write) was accepted.
    Downloaded,
    /// The upload (read) returned `len` bytes.
    Uploaded {
        /// Data, little-endian, zero-padded.
        data: [u8; 4],
        /// Valid bytes (4 when the server did not indicate the size).
        len: u8,
    },
    /// The server aborted.
    Aborted(AbortCode),
    /// The server started a segmented upload: the object is larger than 4
    /// bytes, which this client does not read.
    Segmented,
    /// A command specifier this client does not know.
    Unexpected(u8),
}

/// Client: the server's answer about index:sub in frame `f` from `node`;
/// `None` if the frame is not an SDO response of that node about that
/// object (a late answer to an earlier request, or another node's).
pub fn parse_reply(node: u8, index: u16, sub: u8, f: &CanFrame) -> Option<Reply> {
    if f.cob_id()? != cob::SDO_TX + u16::from(node) {
        return None;
    }
    let d = f.payload();
    if d.len() != 8 || u16::from_le_bytes([d[1], d[2]]) != index || d[3] != sub {
        return None;
    }
    let cmd = d[0];
    let data = [d[4], d[5], d[6], d[7]];
    Some(match cmd >> 5 {
        3 => Reply::Downloaded,
        2 if cmd & 0x02 != 0 => Reply::Uploaded {
            data,
            len: if cmd & 0x01 != 0 {
                4 - ((cmd >> 2) & 0x03)
            } else {
                4
            },
        },
        2 => Reply::Segmented,
        4 => Reply::Aborted(AbortCode(u32::from_le_bytes(data))),
        _ => Reply::Unexpected(cmd),
    })
}

/// What a client asked (server side).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Request {
    /// Expedited write of `len` bytes (4 when the size was not indicated).
    Download {
        /// Object index.
        index: u16,
        /// Sub-index.
        sub: u8,
        /// Data, little-endian, zero-padded.
        data: [u8; 4],
        /// Valid bytes.
        len: u8,
    },
    /// Read.
    Upload {
        /// Object index.
        index: u16,
        /// Sub-index.
        sub: u8,
    },
    /// The client aborted.
    Abort,
    /// Anything else (segmented or block transfers): [`SdoServer`] serves
    /// the segmented ones.
    Unsupported {
        /// Object index.
        index: u16,
        /// Sub-index.
        sub: u8,
    },
}

/// Server: the request in `f` if it is addressed to `node`.
pub fn parse_request(node: u8, f: &CanFrame) -> Option<Request> {
    if f.cob_id()? != cob::SDO_RX + u16::from(node) {
        return None;
    }
    let d = f.payload();
    if d.len() != 8 {
        return None;
    }
    let (cmd, index, sub) = (d[0], u16::from_le_bytes([d[1], d[2]]), d[3]);
    Some(match cmd >> 5 {
        1 if cmd & 0x02 != 0 => Request::Download {
            index,
            sub,
            data: [d[4], d[5], d[6], d[7]],
            len: if cmd & 0x01 != 0 {
                4 - ((cmd >> 2) & 0x03)
            } else {
                4
            },
        },
        2 => Request::Upload { index, sub },
        4 => Request::Abort,
        _ => Request::Unsupported { index, sub },
    })
}

/// Server: the download response.
pub fn download_reply(node: u8, index: u16, sub: u8) -> CanFrame {
    frame(cob::SDO_TX + u16::from(node), 0x60, index, sub, [0; 4])
}

/// Server: the expedited upload response with 1 to 4 bytes.
///
/// # Panics
/// If `data` is empty or longer than 4 bytes.
pub fn upload_reply(node: u8, index: u16, sub: u8, data: &[u8]) -> CanFrame {
    assert!(
        (1..=4).contains(&data.len()),
        "expedited SDO carries 1 to 4 bytes"
    );
    let cmd = 0x43 | ((4 - data.len() as u8) << 2);
    frame(cob::SDO_TX + u16::from(node), cmd, index, sub, pad(data))
}

/// The object dictionary behind an [`SdoServer`]: values as the
/// little-endian bytes of their data type.
pub trait ObjectDictionary {
    /// The value of index:sub, or an abort code.
    fn read(&mut self, index: u16, sub: u8) -> Result<Vec<u8>, u32>;
    /// Writes index:sub, or says why not with an abort code.
    fn write(&mut self, index: u16, sub: u8, data: &[u8]) -> Result<(), u32>;
}

/// The longest segmented download a server keeps: far above any object
/// here, and a bound on what a confused client can make it buffer.
pub const MAX_SEGMENTED_BYTES: usize = 4096;

#[derive(Debug, Clone, PartialEq, Eq)]
enum Transfer {
    Download {
        index: u16,
        sub: u8,
        size: Option<usize>,
        data: Vec<u8>,
        toggle: u8,
    },
    Upload {
        index: u16,
        sub: u8,
        data: Vec<u8>,
        sent: usize,
        toggle: u8,
    },
}

/// How long a server waits for the client's next request of a segmented
/// transfer before aborting it: CiA 301 leaves the value to the device;
/// one second is what common stacks use (CANopenNode's server default),
/// far beyond a segment's round trip on a healthy bus.
pub const DEFAULT_SERVER_TIMEOUT: Duration = Duration::from_secs(1);

/// The server side of one SDO channel: expedited and segmented download
/// and upload, block transfers refused. One transfer at a time; a new
/// initiate ends the one under way, as CiA 301 lets a client restart. A
/// segmented transfer left idle for the timeout is aborted by
/// [`SdoServer::poll`].
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SdoServer {
    transfer: Option<Transfer>,
    /// When the transfer under way last heard from its client.
    last_request: Option<Instant>,
    timeout: Duration,
}

impl Default for SdoServer {
    fn default() -> Self {
        Self::with_timeout(DEFAULT_SERVER_TIMEOUT)
    }
}

impl SdoServer {
    /// A server with no transfer under way and the default timeout.
    pub fn new() -> Self {
        Self::default()
    }

    /// A server that aborts a segmented transfer idle for `timeout`.
    pub fn with_timeout(timeout: Duration) -> Self {
        Self {
            transfer: None,
            last_request: None,
            timeout,
        }
    }

    /// How long a segmented transfer may wait for its client.
    pub fn timeout(&self) -> Duration {
        self.timeout
    }

    /// Whether a segmented transfer is under way.
    pub fn busy(&self) -> bool {
        self.transfer.is_some()
    }

    /// Forgets the transfer under way (NMT reset of the node).
    pub fn reset(&mut self) {
        self.transfer = None;
        self.last_request = None;
    }

    /// When [`SdoServer::poll`] will abort the transfer under way if no
    /// request comes first; `None` without one.
    pub fn deadline(&self) -> Option<Instant> {
        self.transfer.as_ref()?;
        Some(self.last_request? + self.timeout)
    }

    /// At `now`: the abort (0x05040000, with the transfer's index and
    /// sub-index) of a segmented transfer whose client has been silent for
    /// the timeout, which ends it; `None` otherwise.
    pub fn poll(&mut self, node: u8, now: Instant) -> Option<CanFrame> {
        if now < self.deadline()? {
            return None;
        }
        let (index, sub) = match self.transfer.take()? {
            Transfer::Download { index, sub, .. } | Transfer::Upload { index, sub, .. } => {
                (index, sub)
            }
        };
        self.last_request = None;
        Some(abort(
            cob::SDO_TX + u16::from(node),
            index,
            sub,
            ABORT_TIMEOUT,
        ))
    }

    /// Serves frame `f`, received at `now`, if it is an SDO request to
    /// `node`; the response (or abort) to send, if any. `None` for frames
    /// not addressed to this server and for the client's abort, which has
    /// no answer.
    pub fn handle(
        &mut self,
        node: u8,
        f: &CanFrame,
        od: &mut impl ObjectDictionary,
        now: Instant,
    ) -> Option<CanFrame> {
        if f.cob_id()? != cob::SDO_RX + u16::from(node) {
            return None;
        }
        let d: &[u8; 8] = f.payload().try_into().ok()?;
        let tx = cob::SDO_TX + u16::from(node);
        let reply = match d[0] >> 5 {
            1 => Some(self.initiate_download(tx, d, od)),
            0 => Some(self.download_segment(tx, d, od)),
            2 => Some(self.initiate_upload(tx, d, od)),
            3 => Some(self.upload_segment(tx, d)),
            // The client's abort: no answer.
            4 => {
                self.transfer = None;
                None
            }
            // Block upload (5), block download (6), and 7: not served.
            _ => {
                self.transfer = None;
                let (index, sub) = (u16::from_le_bytes([d[1], d[2]]), d[3]);
                Some(abort(tx, index, sub, ABORT_COMMAND))
            }
        };
        self.last_request = self.transfer.is_some().then_some(now);
        reply
    }

    fn initiate_download(
        &mut self,
        tx: u16,
        d: &[u8; 8],
        od: &mut impl ObjectDictionary,
    ) -> CanFrame {
        let (cmd, index, sub) = (d[0], u16::from_le_bytes([d[1], d[2]]), d[3]);
        self.transfer = None;
        if cmd & 0x02 != 0 {
            let len = if cmd & 0x01 != 0 {
                4 - usize::from((cmd >> 2) & 0x03)
            } else {
                4
            };
            return match od.write(index, sub, &d[4..4 + len]) {
                Ok(()) => frame(tx, 0x60, index, sub, [0; 4]),
                Err(code) => abort(tx, index, sub, code),
            };
        }
        let size = (cmd & 0x01 != 0).then(|| u32::from_le_bytes([d[4], d[5], d[6], d[7]]) as usize);
        if size.is_some_and(|n| n > MAX_SEGMENTED_BYTES) {
            return abort(tx, index, sub, ABORT_OUT_OF_MEMORY);
        }
        self.transfer = Some(Transfer::Download {
            index,
            sub,
            size,
            data: Vec::new(),
            toggle: 0,
        });
        frame(tx, 0x60, index, sub, [0; 4])
    }

    fn download_segment(
        &mut self,
        tx: u16,
        d: &[u8; 8],
        od: &mut impl ObjectDictionary,
    ) -> CanFrame {
        let cmd = d[0];
        let Some(Transfer::Download {
            index,
            sub,
            size,
            data,
            toggle,
        }) = self.transfer.as_mut()
        else {
            self.transfer = None;
            return abort(tx, 0, 0, ABORT_COMMAND);
        };
        let (index, sub) = (*index, *sub);
        let t = cmd & 0x10;
        if t != *toggle {
            self.transfer = None;
            return abort(tx, index, sub, ABORT_TOGGLE);
        }
        *toggle ^= 0x10;
        let n = usize::from((cmd >> 1) & 0x07);
        data.extend_from_slice(&d[1..8 - n]);
        if data.len() > size.unwrap_or(MAX_SEGMENTED_BYTES) {
            self.transfer = None;
            return abort(tx, index, sub, ABORT_LENGTH);
        }
        let ack = CanFrame::data(tx, &[0x20 | t, 0, 0, 0, 0, 0, 0, 0]).expect("valid");
        if cmd & 0x01 == 0 {
            return ack;
        }
        let (size, data) = (*size, std::mem::take(data));
        self.transfer = None;
        if size.is_some_and(|n| n != data.len()) {
            return abort(tx, index, sub, ABORT_LENGTH);
        }
        match od.write(index, sub, &data) {
            Ok(()) => ack,
            Err(code) => abort(tx, index, sub, code),
        }
    }

    fn initiate_upload(
        &mut self,
        tx: u16,
        d: &[u8; 8],
        od: &mut impl ObjectDictionary,
    ) -> CanFrame {
        let (index, sub) = (u16::from_le_bytes([d[1], d[2]]), d[3]);
        self.transfer = None;
        let data = match od.read(index, sub) {
            Ok(v) => v,
            Err(code) => return abort(tx, index, sub, code),
        };
        if (1..=4).contains(&data.len()) {
            let cmd = 0x43 | ((4 - data.len() as u8) << 2);
            return frame(tx, cmd, index, sub, pad(&data));
        }
        let size = (data.len() as u32).to_le_bytes();
        self.transfer = Some(Transfer::Upload {
            index,
            sub,
            data,
            sent: 0,
            toggle: 0,
        });
        frame(tx, 0x41, index, sub, size)
    }

    fn upload_segment(&mut self, tx: u16, d: &[u8; 8]) -> CanFrame {
        let Some(Transfer::Upload {
            index,
            sub,
            data,
            sent,
            toggle,
        }) = self.transfer.as_mut()
        else {
            self.transfer = None;
            return abort(tx, 0, 0, ABORT_COMMAND);
        };
        let t = d[0] & 0x10;
        if t != *toggle {
            let (index, sub) = (*index, *sub);
            self.transfer = None;
            return abort(tx, index, sub, ABORT_TOGGLE);
        }
        *toggle ^= 0x10;
        let chunk = &data[*sent..data.len().min(*sent + 7)];
        *sent += chunk.len();
        let last = *sent == data.len();
        let mut b = [0u8; 8];
        b[0] = t | (7 - chunk.len() as u8) << 1 | u8::from(last);
        b[1..1 + chunk.len()].copy_from_slice(chunk);
        if last {
            self.transfer = None;
        }
        CanFrame::data(tx, &b).expect("valid")
    }
}

/// A server's abort on COB-ID `tx`.
fn abort(tx: u16, index: u16, sub: u8, code: u32) -> CanFrame {
    frame(tx, 0x80, index, sub, code.to_le_bytes())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn request_bytes() {
        // Write 0x1017 = 50 ms (u16) to node 2: 2B 17 10 00 32 00 00 00.
        let f = download_request(2, 0x1017, 0, &50u16.to_le_bytes());
        assert_eq!(f.cob_id(), Some(0x602));
        assert_eq!(
            f.payload(),
            &[0x2B, 0x17, 0x10, 0x00, 0x32, 0x00, 0x00, 0x00]
        );
        assert_eq!(download_request(1, 0x6060, 0, &[10]).payload()[0], 0x2F);
        assert_eq!(download_request(1, 0x1016, 1, &[0; 3]).payload()[0], 0x27);
        assert_eq!(download_request(1, 0x1016, 1, &[0; 4]).payload()[0], 0x23);
        // Read 0x1018:1 from node 5: 40 18 10 01 00 00 00 00.
        let f = upload_request(5, 0x1018, 1);
        assert_eq!(f.cob_id(), Some(0x605));
        assert_eq!(f.payload(), &[0x40, 0x18, 0x10, 0x01, 0, 0, 0, 0]);
        assert_eq!(
            parse_request(5, &f),
            Some(Request::Upload {
                index: 0x1018,
                sub: 1
            })
        );
        assert_eq!(
            parse_request(2, &download_request(2, 0x6007, 0, &3i16.to_le_bytes())),
            Some(Request::Download {
                index: 0x6007,
                sub: 0,
                data: [3, 0, 0, 0],
                len: 2
            })
        );
        assert_eq!(parse_request(3, &f), None, "another node's request");
    }

    #[test]
    fn reply_bytes() {
        let up = upload_reply(5, 0x1018, 1, &0x0000_00FBu32.to_le_bytes());
        assert_eq!(up.cob_id(), Some(0x585));
        assert_eq!(up.payload(), &[0x43, 0x18, 0x10, 0x01, 0xFB, 0, 0, 0]);
        assert_eq!(
            parse_reply(5, 0x1018, 1, &up),
            Some(Reply::Uploaded {
                data: [0xFB, 0, 0, 0],
                len: 4
            })
        );
        let up1 = upload_reply(5, 0x6061, 0, &[10]);
        assert_eq!(up1.payload()[0], 0x4F);
        assert_eq!(
            parse_reply(5, 0x6061, 0, &up1),
            Some(Reply::Uploaded {
                data: [10, 0, 0, 0],
                len: 1
            })
        );
        assert_eq!(parse_reply(5, 0x6061, 1, &up1), None, "another sub-index");
        let dn = download_reply(5, 0x1017, 0);
        assert_eq!(dn.payload(), &[0x60, 0x17, 0x10, 0, 0, 0, 0, 0]);
        assert_eq!(parse_reply(5, 0x1017, 0, &dn), Some(Reply::Downloaded));
        let ab = abort_frame(5, 0x6060, 0, ABORT_VALUE, false);
        assert_eq!(
            ab.payload(),
            &[0x80, 0x60, 0x60, 0x00, 0x30, 0x00, 0x09, 0x06]
        );
        match parse_reply(5, 0x6060, 0, &ab) {
            Some(Reply::Aborted(c)) => {
                assert_eq!(c.0, 0x0609_0030);
                assert_eq!(c.to_string(), "0x06090030 (invalid value for parameter)");
            }
            r => panic!("{r:?}"),
        }
        let seg = CanFrame::data(0x585, &[0x41, 0x08, 0x10, 0, 20, 0, 0, 0]).unwrap();
        assert_eq!(parse_reply(5, 0x1008, 0, &seg), Some(Reply::Segmented));
        assert_eq!(
            AbortCode(0x0602_0000).text(),
            "object does not exist in the object dictionary"
        );
    }

    /// A dictionary of byte strings: 0x1008 read-only, 0x2000 writable of
    /// any length, 0x2001 writable of 2 bytes.
    struct Od(std::collections::BTreeMap<(u16, u8), Vec<u8>>);

    impl ObjectDictionary for Od {
        fn read(&mut self, index: u16, sub: u8) -> Result<Vec<u8>, u32> {
            self.0.get(&(index, sub)).cloned().ok_or(ABORT_NO_OBJECT)
        }
        fn write(&mut self, index: u16, sub: u8, data: &[u8]) -> Result<(), u32> {
            match (index, sub) {
                (0x1008, 0) => Err(ABORT_READ_ONLY),
                (0x2001, 0) if data.len() != 2 => Err(ABORT_LENGTH),
                (0x2000 | 0x2001, 0) => {
                    self.0.insert((index, sub), data.to_vec());
                    Ok(())
                }
                _ => Err(ABORT_NO_OBJECT),
            }
        }
    }

    fn od() -> Od {
        let mut m = std::collections::BTreeMap::new();
        m.insert((0x1008, 0), b"hand drive-emu".to_vec());
        m.insert((0x2001, 0), vec![1, 2]);
        Od(m)
    }

    fn req(bytes: [u8; 8]) -> CanFrame {
        CanFrame::data(0x603, &bytes).unwrap()
    }

    /// The time the tests' requests arrive at, unless one says otherwise.
    fn t0() -> Instant {
        static T0: std::sync::OnceLock<Instant> = std::sync::OnceLock::new();
        *T0.get_or_init(Instant::now)
    }

    fn answer(s: &mut SdoServer, od: &mut Od, bytes: [u8; 8]) -> [u8; 8] {
        answer_at(s, od, bytes, t0())
    }

    fn answer_at(s: &mut SdoServer, od: &mut Od, bytes: [u8; 8], now: Instant) -> [u8; 8] {
        let f = s.handle(3, &req(bytes), od, now).expect("an answer");
        assert_eq!(f.cob_id(), Some(0x583));
        f.payload().try_into().unwrap()
    }

    fn abort_code(b: [u8; 8]) -> u32 {
        assert_eq!(b[0], 0x80, "{b:02X?}");
        u32::from_le_bytes([b[4], b[5], b[6], b[7]])
    }

    #[test]
    fn segmented_upload() {
        let (mut s, mut od) = (SdoServer::new(), od());
        // 14 bytes: initiate answered 0x41 with the size.
        assert_eq!(
            answer(&mut s, &mut od, [0x40, 0x08, 0x10, 0, 0, 0, 0, 0]),
            [0x41, 0x08, 0x10, 0, 14, 0, 0, 0]
        );
        assert!(s.busy());
        // Segment 1: toggle 0, 7 bytes, not last.
        let a = answer(&mut s, &mut od, [0x60, 0, 0, 0, 0, 0, 0, 0]);
        assert_eq!(a[0], 0x00);
        assert_eq!(&a[1..], b"hand dr");
        // Segment 2: toggle 1, 7 bytes, last (n = 0, c = 1).
        let a = answer(&mut s, &mut od, [0x70, 0, 0, 0, 0, 0, 0, 0]);
        assert_eq!(a[0], 0x11);
        assert_eq!(&a[1..], b"ive-emu");
        assert!(!s.busy());
        // A 2-byte object still goes expedited.
        assert_eq!(
            answer(&mut s, &mut od, [0x40, 0x01, 0x20, 0, 0, 0, 0, 0]),
            [0x4B, 0x01, 0x20, 0, 1, 2, 0, 0]
        );
    }

    #[test]
    fn upload_toggle_error_aborts() {
        let (mut s, mut od) = (SdoServer::new(), od());
        answer(&mut s, &mut od, [0x40, 0x08, 0x10, 0, 0, 0, 0, 0]);
        // The first segment must have toggle 0.
        let a = answer(&mut s, &mut od, [0x70, 0, 0, 0, 0, 0, 0, 0]);
        assert_eq!(abort_code(a), ABORT_TOGGLE);
        assert_eq!(&a[1..4], &[0x08, 0x10, 0], "the aborted object");
        assert!(!s.busy());
        // A segment with nothing under way: unknown command.
        let a = answer(&mut s, &mut od, [0x60, 0, 0, 0, 0, 0, 0, 0]);
        assert_eq!(abort_code(a), ABORT_COMMAND);
    }

    #[test]
    fn segmented_download() {
        let (mut s, mut od) = (SdoServer::new(), od());
        // Size indicated: 9 bytes.
        assert_eq!(
            answer(&mut s, &mut od, [0x21, 0x00, 0x20, 0, 9, 0, 0, 0]),
            [0x60, 0x00, 0x20, 0, 0, 0, 0, 0]
        );
        assert_eq!(
            answer(&mut s, &mut od, [0x00, 1, 2, 3, 4, 5, 6, 7]),
            [0x20, 0, 0, 0, 0, 0, 0, 0]
        );
        // Last: toggle 1, n = 5 (2 bytes), c = 1 → 0x1B.
        assert_eq!(
            answer(&mut s, &mut od, [0x1B, 8, 9, 0xEE, 0xEE, 0xEE, 0xEE, 0xEE]),
            [0x30, 0, 0, 0, 0, 0, 0, 0]
        );
        assert_eq!(od.0[&(0x2000, 0)], [1, 2, 3, 4, 5, 6, 7, 8, 9]);
        // A 2-byte object written segmented, size not indicated.
        answer(&mut s, &mut od, [0x20, 0x01, 0x20, 0, 0, 0, 0, 0]);
        assert_eq!(
            answer(&mut s, &mut od, [0x0B, 0x34, 0x12, 0, 0, 0, 0, 0]),
            [0x20, 0, 0, 0, 0, 0, 0, 0]
        );
        assert_eq!(od.0[&(0x2001, 0)], [0x34, 0x12]);
    }

    #[test]
    fn download_errors_abort() {
        let (mut s, mut od) = (SdoServer::new(), od());
        // Toggle bit not alternated on the second segment.
        answer(&mut s, &mut od, [0x21, 0x00, 0x20, 0, 14, 0, 0, 0]);
        answer(&mut s, &mut od, [0x00, 1, 2, 3, 4, 5, 6, 7]);
        let a = answer(&mut s, &mut od, [0x01, 1, 2, 3, 4, 5, 6, 7]);
        assert_eq!(abort_code(a), ABORT_TOGGLE);
        assert_eq!(&a[1..4], &[0x00, 0x20, 0]);
        assert!(!od.0.contains_key(&(0x2000, 0)), "nothing written");
        // Fewer bytes than indicated.
        answer(&mut s, &mut od, [0x21, 0x00, 0x20, 0, 9, 0, 0, 0]);
        let a = answer(&mut s, &mut od, [0x01, 1, 2, 3, 4, 5, 6, 7]);
        assert_eq!(abort_code(a), ABORT_LENGTH);
        // The dictionary's own refusal comes back on the last segment.
        answer(&mut s, &mut od, [0x21, 0x08, 0x10, 0, 3, 0, 0, 0]);
        let a = answer(&mut s, &mut od, [0x09, b'a', b'b', b'c', 0, 0, 0, 0]);
        assert_eq!(abort_code(a), ABORT_READ_ONLY);
        // A wrong length for a fixed-size object.
        answer(&mut s, &mut od, [0x21, 0x01, 0x20, 0, 3, 0, 0, 0]);
        let a = answer(&mut s, &mut od, [0x09, 1, 2, 3, 0, 0, 0, 0]);
        assert_eq!(abort_code(a), ABORT_LENGTH);
        // Too long to keep.
        let a = answer(&mut s, &mut od, [0x21, 0x00, 0x20, 0, 1, 0x10, 0, 0]);
        assert_eq!(abort_code(a), ABORT_OUT_OF_MEMORY);
        // Block download and block upload: refused.
        for cmd in [0xC6, 0xA4] {
            let a = answer(&mut s, &mut od, [cmd, 0x00, 0x20, 0, 9, 0, 0, 0]);
            assert_eq!(abort_code(a), ABORT_COMMAND);
        }
        // The client's abort ends a transfer without an answer.
        answer(&mut s, &mut od, [0x21, 0x00, 0x20, 0, 9, 0, 0, 0]);
        assert!(s.busy());
        let ab = abort_frame(3, 0x2000, 0, ABORT_TIMEOUT, true);
        assert_eq!(s.handle(3, &ab, &mut od, t0()), None);
        assert!(!s.busy());
        // Expedited write through the same server, and another node's request.
        assert_eq!(
            answer(&mut s, &mut od, [0x2B, 0x01, 0x20, 0, 7, 8, 0, 0]),
            [0x60, 0x01, 0x20, 0, 0, 0, 0, 0]
        );
        assert_eq!(od.0[&(0x2001, 0)], [7, 8]);
        assert_eq!(
            s.handle(4, &req([0x40, 0, 0x20, 0, 0, 0, 0, 0]), &mut od, t0()),
            None
        );
    }

    #[test]
    fn a_transfer_left_idle_for_the_timeout_is_aborted() {
        let ms = Duration::from_millis;
        let (mut s, mut od) = (SdoServer::with_timeout(ms(500)), od());
        let t0 = t0();
        // Nothing under way: nothing to abort, ever.
        assert_eq!(s.deadline(), None);
        assert_eq!(s.poll(3, t0 + ms(3_600_000)), None);
        // A segmented upload of 0x1008 (14 bytes); every request re-arms.
        assert_eq!(
            answer_at(&mut s, &mut od, [0x40, 0x08, 0x10, 0, 0, 0, 0, 0], t0)[0],
            0x41
        );
        assert_eq!(s.deadline(), Some(t0 + ms(500)));
        answer_at(&mut s, &mut od, [0x60, 0, 0, 0, 0, 0, 0, 0], t0 + ms(400));
        assert_eq!(s.deadline(), Some(t0 + ms(900)));
        assert_eq!(s.poll(3, t0 + ms(899)), None);
        assert!(s.busy());
        // The client went silent: 0x05040000 with the transfer's object.
        let a = s.poll(3, t0 + ms(900)).expect("the timeout's abort");
        assert_eq!(a.cob_id(), Some(0x583));
        let b: [u8; 8] = a.payload().try_into().unwrap();
        assert_eq!(abort_code(b), ABORT_TIMEOUT);
        assert_eq!(&b[1..4], &[0x08, 0x10, 0]);
        assert!(!s.busy());
        assert_eq!((s.deadline(), s.poll(3, t0 + ms(5000))), (None, None));
        // A late segment request finds no transfer.
        let late = answer_at(&mut s, &mut od, [0x70, 0, 0, 0, 0, 0, 0, 0], t0 + ms(950));
        assert_eq!(abort_code(late), ABORT_COMMAND);
        // The channel serves the next transfer from its start.
        answer_at(
            &mut s,
            &mut od,
            [0x40, 0x08, 0x10, 0, 0, 0, 0, 0],
            t0 + ms(1000),
        );
        let first = answer_at(&mut s, &mut od, [0x60, 0, 0, 0, 0, 0, 0, 0], t0 + ms(1001));
        assert_eq!(&first[1..8], b"hand dr");
        // A segmented download that ends, and an expedited one, arm nothing.
        answer_at(
            &mut s,
            &mut od,
            [0x21, 0x01, 0x20, 0, 2, 0, 0, 0],
            t0 + ms(1100),
        );
        assert_eq!(s.deadline(), Some(t0 + ms(1600)));
        answer_at(&mut s, &mut od, [0x0B, 5, 6, 0, 0, 0, 0, 0], t0 + ms(1200));
        answer_at(
            &mut s,
            &mut od,
            [0x2B, 0x01, 0x20, 0, 7, 8, 0, 0],
            t0 + ms(1300),
        );
        assert_eq!((s.deadline(), s.poll(3, t0 + ms(9000))), (None, None));
        assert_eq!(od.0[&(0x2001, 0)], [7, 8]);
    }
}
