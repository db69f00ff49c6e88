//! The process data objects of the CST loop, SYNC, and the PDO mapping
//! they need.
//!
//! RPDO1 (master → drive, 4 bytes): controlword 0x6040 (u16), target
//! torque 0x6071 (i16, per mille of the rated torque 0x6076).
//! TPDO1 (drive → master, 8 bytes): statusword 0x6041 (u16), position
//! actual 0x6064 (i32, increments), torque actual 0x6077 (i16, per mille);
//! 2 + 4 + 2 = 8 bytes, exactly one classic CAN frame. All little-endian.
//! Both are synchronous (transmission type 1): the drive acts on the RPDO
//! at the next SYNC and samples the TPDO at every SYNC.

use super::{cob, obj};
use crate::can::CanFrame;

/// A mapping entry: index << 16 | sub << 8 | length in bits.
pub const fn mapping_entry(index: u16, sub: u8, bits: u8) -> u32 {
    (index as u32) << 16 | (sub as u32) << 8 | bits as u32
}

/// RPDO1's mapping.
pub const RPDO1_MAPPING: [u32; 2] = [
    mapping_entry(obj::CONTROLWORD, 0, 16),
    mapping_entry(obj::TARGET_TORQUE, 0, 16),
];

/// TPDO1's mapping.
pub const TPDO1_MAPPING: [u32; 3] = [
    mapping_entry(obj::STATUSWORD, 0, 16),
    mapping_entry(obj::POSITION_ACTUAL, 0, 32),
    mapping_entry(obj::TORQUE_ACTUAL, 0, 16),
];

/// Transmission type: synchronous, every SYNC.
pub const SYNC_EVERY_CYCLE: u8 = 1;
/// COB-ID bit 31: the PDO is not valid (disabled).
pub const COB_ID_INVALID: u32 = 0x8000_0000;
/// Bit 30 of a PDO COB-ID: no RTR allowed on this PDO. Many drives keep it
/// set on their TPDOs whatever is written, so a read-back ignores it.
pub const COB_ID_NO_RTR: u32 = 0x4000_0000;

/// The SYNC frame (no counter).
pub fn sync_frame() -> CanFrame {
    CanFrame::data(cob::SYNC, &[]).expect("valid SYNC")
}

/// What the master sends each drive each cycle.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Rpdo1 {
    /// Controlword.
    pub controlword: u16,
    /// Target torque, per mille of rated torque.
    pub target_torque: i16,
}

impl Rpdo1 {
    /// The frame for `node`.
    pub fn frame(&self, node: u8) -> CanFrame {
        let mut d = [0u8; 4];
        d[..2].copy_from_slice(&self.controlword.to_le_bytes());
        d[2..].copy_from_slice(&self.target_torque.to_le_bytes());
        CanFrame::data(cob::RPDO1 + u16::from(node), &d).expect("valid RPDO")
    }

    /// Decodes the data of an RPDO1.
    pub fn parse(data: &[u8]) -> Option<Self> {
        match data {
            [a, b, c, d, ..] => Some(Rpdo1 {
                controlword: u16::from_le_bytes([*a, *b]),
                target_torque: i16::from_le_bytes([*c, *d]),
            }),
            _ => None,
        }
    }
}

/// What each drive reports at each SYNC.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Tpdo1 {
    /// Statusword.
    pub statusword: u16,
    /// Position actual value, increments.
    pub position: i32,
    /// Torque actual value, per mille of rated torque.
    pub torque: i16,
}

impl Tpdo1 {
    /// The frame from `node`.
    pub fn frame(&self, node: u8) -> CanFrame {
        let mut d = [0u8; 8];
        d[..2].copy_from_slice(&self.statusword.to_le_bytes());
        d[2..6].copy_from_slice(&self.position.to_le_bytes());
        d[6..].copy_from_slice(&self.torque.to_le_bytes());
        CanFrame::data(cob::TPDO1 + u16::from(node), &d).expect("valid TPDO")
    }

    /// The node and contents of a TPDO1 frame.
    pub fn parse(f: &CanFrame) -> Option<(u8, Self)> {
        let id = f.cob_id()?;
        if !(cob::TPDO1 + 1..=cob::TPDO1 + 0x7F).contains(&id) {
            return None;
        }
        match f.payload() {
            [a, b, c, d, e, g, h, i] => Some((
                (id - cob::TPDO1) as u8,
                Tpdo1 {
                    statusword: u16::from_le_bytes([*a, *b]),
                    position: i32::from_le_bytes([*c, *d, *e, *g]),
                    torque: i16::from_le_bytes([*h, *i]),
                },
            )),
            _ => None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn layouts() {
        assert_eq!(RPDO1_MAPPING, [0x6040_0010, 0x6071_0010]);
        assert_eq!(TPDO1_MAPPING, [0x6041_0010, 0x6064_0020, 0x6077_0010]);
        let r = Rpdo1 {
            controlword: 0x000F,
            target_torque: -250,
        };
        let f = r.frame(4);
        assert_eq!(
            (f.cob_id(), f.payload()),
            (Some(0x204), &[0x0F, 0x00, 0x06, 0xFF][..])
        );
        assert_eq!(Rpdo1::parse(f.payload()), Some(r));
        let t = Tpdo1 {
            statusword: 0x0237,
            position: -2,
            torque: 120,
        };
        let f = t.frame(8);
        assert_eq!(f.cob_id(), Some(0x188));
        assert_eq!(
            f.payload(),
            &[0x37, 0x02, 0xFE, 0xFF, 0xFF, 0xFF, 0x78, 0x00]
        );
        assert_eq!(Tpdo1::parse(&f), Some((8, t)));
        assert_eq!(Tpdo1::parse(&CanFrame::data(0x188, &[0; 7]).unwrap()), None);
    }
}
