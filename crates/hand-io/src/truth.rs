//! The drive emulator's ground truth: the pose of the object in the
//! simulated hand, which no real drive knows.
//!
//! Real hardware cannot see the object: on a real hand its orientation
//! comes from a camera. With the emulator, the hand is simulated and the
//! camera is simulated too, so the simulated camera needs the emulated
//! hand's object pose to look at. The emulator offers it on the same
//! cannelloni link as the drives, right behind the TPDOs of every SYNC, as
//! CAN frames with 29-bit (extended) identifiers `0x1EA7_0000 + i`:
//! CANopen uses 11-bit identifiers only, so no CANopen node can send or
//! mistake them, and a master on a real bus simply never receives any.
//! Each frame carries one `f64`, little-endian, in its 8 data bytes:
//! quantity `i` of [`Quantity`].
//!
//! The master ([`crate::CanopenPlant::ground_truth`]) keeps the newest
//! complete set; it never uses it for control.

use crate::can::CanFrame;
use embedded_can::{ExtendedId, Id};

/// First extended identifier of the ground-truth frames.
pub const BASE_ID: u32 = 0x1EA7_0000;

/// The quantities, in frame order (frame `BASE_ID + q as u32`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum Quantity {
    /// Simulated time of the hand, s (sent first: opens a set).
    Time = 0,
    /// Object position x_o, m.
    X = 1,
    /// Object position y_o, m.
    Y = 2,
    /// Object orientation θ_o, rad.
    Theta = 3,
    /// ẋ_o, m/s.
    Dx = 4,
    /// ẏ_o, m/s.
    Dy = 5,
    /// θ̇_o, rad/s.
    Dtheta = 6,
    /// Normal deformation of the index fingertip d_n1, m.
    Dn1 = 7,
    /// Normal deformation of the thumb fingertip d_n2, m.
    Dn2 = 8,
    /// Tangential deformation d_t1, m.
    Dt1 = 9,
    /// Tangential deformation d_t2, m.
    Dt2 = 10,
    /// 1 once the simulated grasp is lost (the model stopped), else 0
    /// (sent last: closes a set).
    Lost = 11,
}

/// Number of frames in one set.
pub const COUNT: usize = 12;

/// The object's state in the emulated hand.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct GroundTruth {
    /// Simulated time, s.
    pub time_s: f64,
    /// x_o, y_o, θ_o (m, m, rad).
    pub object: [f64; 3],
    /// Their rates.
    pub object_rate: [f64; 3],
    /// d_n1, d_n2, m.
    pub d_n: [f64; 2],
    /// d_t1, d_t2, m.
    pub d_t: [f64; 2],
    /// The simulated grasp is lost.
    pub lost: bool,
}

impl GroundTruth {
    fn values(&self) -> [f64; COUNT] {
        [
            self.time_s,
            self.object[0],
            self.object[1],
            self.object[2],
            self.object_rate[0],
            self.object_rate[1],
            self.object_rate[2],
            self.d_n[0],
            self.d_n[1],
            self.d_t[0],
            self.d_t[1],
            if self.lost { 1.0 } else { 0.0 },
        ]
    }

    /// The frames of one set, in [`Quantity`] order.
    pub fn frames(&self) -> [CanFrame; COUNT] {
        let v = self.values();
        std::array::from_fn(|i| {
            let id = ExtendedId::new(BASE_ID + i as u32).expect("29-bit id");
            CanFrame::new_data(Id::Extended(id), &v[i].to_le_bytes()).expect("8 bytes")
        })
    }
}

/// `Some((quantity index, value))` for a ground-truth frame.
pub fn parse(f: &CanFrame) -> Option<(usize, f64)> {
    let Id::Extended(id) = f.id() else {
        return None;
    };
    let i = id.as_raw().checked_sub(BASE_ID)? as usize;
    if i >= COUNT || f.kind() != crate::can::FrameKind::Data {
        return None;
    }
    let bytes: [u8; 8] = f.payload().try_into().ok()?;
    Some((i, f64::from_le_bytes(bytes)))
}

/// Assembles sets from frames as they arrive.
#[derive(Debug, Clone, Default)]
pub struct Assembler {
    partial: [f64; COUNT],
    seen: u16,
    complete: Option<GroundTruth>,
    sets: u64,
}

impl Assembler {
    /// Takes a frame; returns whether it was a ground-truth frame.
    pub fn take(&mut self, f: &CanFrame) -> bool {
        let Some((i, v)) = parse(f) else {
            return false;
        };
        if i == Quantity::Time as usize {
            self.seen = 0;
        }
        self.partial[i] = v;
        self.seen |= 1 << i;
        if i == Quantity::Lost as usize && self.seen == (1 << COUNT) - 1 {
            let p = self.partial;
            self.complete = Some(GroundTruth {
                time_s: p[0],
                object: [p[1], p[2], p[3]],
                object_rate: [p[4], p[5], p[6]],
                d_n: [p[7], p[8]],
                d_t: [p[9], p[10]],
                lost: p[11] != 0.0,
            });
            self.sets += 1;
        }
        true
    }

    /// The newest complete set.
    pub fn latest(&self) -> Option<&GroundTruth> {
        self.complete.as_ref()
    }

    /// Complete sets received.
    pub fn sets(&self) -> u64 {
        self.sets
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_set_round_trips_and_needs_every_frame() {
        let g = GroundTruth {
            time_s: 1.25,
            object: [1e-3, -0.07, 3f64.to_radians()],
            object_rate: [0.0, -0.0, 1e-300],
            d_n: [1.6e-3, 1.47e-3],
            d_t: [-2e-4, 3e-4],
            lost: false,
        };
        let frames = g.frames();
        // Extended ids, never a CANopen COB-ID.
        assert!(frames.iter().all(|f| f.cob_id().is_none()));
        assert_eq!(frames[3].raw_id(), 0x1EA7_0003);
        assert_eq!(frames[3].payload(), &g.object[2].to_le_bytes());
        let mut a = Assembler::default();
        for f in &frames[..COUNT - 1] {
            assert!(a.take(f));
        }
        assert_eq!(a.latest(), None, "incomplete");
        assert!(a.take(&frames[COUNT - 1]));
        assert_eq!(a.latest(), Some(&g));
        // A set that loses a frame is not taken.
        let g2 = GroundTruth { time_s: 2.0, ..g };
        for (i, f) in g2.frames().iter().enumerate() {
            if i != 5 {
                a.take(f);
            }
        }
        assert_eq!(a.latest(), Some(&g), "still the first");
        assert_eq!(a.sets(), 1);
        // CANopen frames are not ground truth.
        assert!(!a.take(&CanFrame::data(0x181, &[0; 8]).unwrap()));
    }
}
