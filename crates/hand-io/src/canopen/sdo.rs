//! Expedited SDO transfers (up to 4 bytes), client and server side.
//!
//! Requests go to 0x600 + node, responses come from 0x580 + node; the 8
//! data bytes are a command specifier, the index (u16 LE), the sub-index
//! and 4 data bytes. Initiate download (write): 0x23/0x27/0x2B/0x2F for
//! 4/3/2/1 bytes (ccs = 1, e = 1, s = 1, n = 4 − length); its response
//! 0x60. Initiate upload (read): 0x40; its expedited response 0x43/0x47/
//! 0x4B/0x4F. Abort: 0x80 with a u32 abort code. Every object the CST
//! master touches fits in 4 bytes, so segmented and block transfers are
//! not implemented; a server that answers with one is reported.

use super::cob;
use crate::can::CanFrame;
use std::fmt;

/// An SDO abort code with its meaning.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct AbortCode(pub u32);

/// Toggle bit not alternated.
pub const ABORT_TOGGLE: u32 = 0x0503_0000;
/// SDO protocol timed out.
pub const ABORT_TIMEOUT: u32 = 0x0504_0000;
/// Client/server command specifier not valid or unknown.
pub const ABORT_COMMAND: u32 = 0x0504_0001;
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
    /// Anything else (segmented or block transfers): answer with an abort.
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
}
