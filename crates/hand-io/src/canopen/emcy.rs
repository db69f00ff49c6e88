//! Emergency messages (EMCY, COB-ID 0x080 + node): an error code, the
//! error register 0x1001 and five manufacturer-specific bytes, all
//! little-endian.

use super::cob;
use crate::can::CanFrame;
use std::fmt;

/// Error reset or no error: a node's error is gone (sent after it clears).
pub const NO_ERROR: u16 = 0x0000;
/// Continuous overcurrent at the device output side (the motor).
pub const OVERCURRENT: u16 = 0x2310;
/// Life guard or heartbeat error: a monitored node went silent.
pub const HEARTBEAT_ERROR: u16 = 0x8130;
/// PDO not processed due to a length error.
pub const PDO_LENGTH: u16 = 0x8210;

/// One emergency message.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Emergency {
    /// The node that sent it.
    pub node: u8,
    /// Error code (CiA 301 / CiA 402 tables).
    pub code: u16,
    /// Error register 0x1001 at the time.
    pub register: u8,
    /// Manufacturer-specific bytes.
    pub vendor: [u8; 5],
}

impl Emergency {
    /// A code of 0x00xx resets the error (the node is fine again).
    pub fn is_reset(&self) -> bool {
        self.code & 0xFF00 == 0
    }

    /// The frame.
    pub fn frame(&self) -> CanFrame {
        let mut d = [0u8; 8];
        d[..2].copy_from_slice(&self.code.to_le_bytes());
        d[2] = self.register;
        d[3..].copy_from_slice(&self.vendor);
        CanFrame::data(cob::EMCY + u16::from(self.node), &d).expect("valid EMCY")
    }

    /// The emergency in a frame, if it is one (0x081..=0x0FF, 8 bytes).
    pub fn parse(f: &CanFrame) -> Option<Self> {
        let id = f.cob_id()?;
        if !(cob::EMCY + 1..=cob::EMCY + 0x7F).contains(&id) {
            return None;
        }
        let d = f.payload();
        if d.len() != 8 {
            return None;
        }
        Some(Emergency {
            node: (id - cob::EMCY) as u8,
            code: u16::from_le_bytes([d[0], d[1]]),
            register: d[2],
            vendor: [d[3], d[4], d[5], d[6], d[7]],
        })
    }
}

impl fmt::Display for Emergency {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "EMCY from node {}: 0x{:04X} {} (error register 0x{:02X}: {})",
            self.node,
            self.code,
            code_text(self.code),
            self.register,
            register_text(self.register)
        )
    }
}

/// What an error code means: the exact code where known, else its class.
pub fn code_text(code: u16) -> &'static str {
    match code {
        0x0000 => "error reset or no error",
        0x1000 => "generic error",
        0x2310 => "continuous overcurrent (device output side)",
        0x2320 => "short circuit at the outputs",
        0x3210 => "DC link overvoltage",
        0x3220 => "DC link undervoltage",
        0x4210 => "excess temperature of the device",
        0x5000 => "device hardware",
        0x6100 => "internal software",
        0x7300 => "sensor (encoder)",
        0x8110 => "CAN overrun (objects lost)",
        0x8120 => "CAN in error passive mode",
        0x8130 => "life guard error or heartbeat error",
        0x8140 => "recovered from bus off",
        0x8150 => "CAN-ID collision",
        0x8210 => "PDO not processed due to a length error",
        0x8220 => "PDO length exceeded",
        0x8250 => "RPDO timeout",
        0x8611 => "following error",
        _ => match code & 0xFF00 {
            0x0000 => "error reset or no error",
            0x1000 => "generic error",
            0x2100 => "current, device input side",
            0x2200 => "current inside the device",
            0x2300 => "current, device output side",
            0x3100 => "mains voltage",
            0x3200 => "voltage inside the device",
            0x3300 => "output voltage",
            0x4100 => "ambient temperature",
            0x4200 => "device temperature",
            0x5000 => "device hardware",
            0x6000..=0x6300 => "device software",
            0x7000..=0x7F00 => "additional modules",
            0x8100 => "communication",
            0x8200 => "protocol error",
            0x8000..=0x8F00 => "monitoring",
            0x9000 => "external error",
            0xF000 => "additional functions",
            0xFF00 => "device specific",
            _ => "unknown error code",
        },
    }
}

/// The bits of the error register, in words.
pub fn register_text(reg: u8) -> String {
    const BITS: [&str; 8] = [
        "generic",
        "current",
        "voltage",
        "temperature",
        "communication",
        "device profile",
        "reserved",
        "manufacturer",
    ];
    let v: Vec<&str> = (0..8)
        .filter(|b| reg & (1 << b) != 0)
        .map(|b| BITS[b])
        .collect();
    if v.is_empty() {
        "none".into()
    } else {
        v.join(", ")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn decode_overcurrent_and_heartbeat() {
        let f = CanFrame::data(0x083, &[0x10, 0x23, 0x03, 0, 0, 0, 0, 0]).unwrap();
        let e = Emergency::parse(&f).unwrap();
        assert_eq!((e.node, e.code, e.register), (3, OVERCURRENT, 0x03));
        assert!(e.to_string().contains("overcurrent"), "{e}");
        assert!(e.to_string().contains("generic, current"), "{e}");
        assert_eq!(e.frame(), f);
        let h = Emergency {
            node: 7,
            code: HEARTBEAT_ERROR,
            register: 0x11,
            vendor: [0; 5],
        };
        assert_eq!(h.frame().payload(), &[0x30, 0x81, 0x11, 0, 0, 0, 0, 0]);
        assert!(h.to_string().contains("heartbeat"));
        assert!(!h.is_reset());
        assert_eq!(code_text(0x2311), "current, device output side");
        // SYNC (0x080) is not an emergency.
        assert!(Emergency::parse(&CanFrame::data(0x080, &[]).unwrap()).is_none());
    }
}
