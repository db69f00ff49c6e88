//! Commands compared field by field, bit for bit: an `f64` equals another
//! only when their bits do (`to_bits`), so −0 differs from +0 and a NaN
//! equals only a NaN of the same payload. (Every NaN a command carries is
//! the one constant `f64::NAN`, so no NaN needs excusing.) Pure.

use hand_bus::TorqueCommand;
use serde::Serialize;

/// One field's value, as the sample holds it.
#[derive(Debug, Clone, Copy)]
pub enum FieldValue {
    /// An integer field.
    U64(u64),
    /// A floating-point field.
    F64(f64),
}

impl FieldValue {
    /// The value's bits: what equality means here.
    pub fn bits(self) -> u64 {
        match self {
            FieldValue::U64(v) => v,
            FieldValue::F64(v) => v.to_bits(),
        }
    }

    /// The value as text (a float shortest-round-trip, NaN as `NaN`).
    pub fn text(self) -> String {
        match self {
            FieldValue::U64(v) => v.to_string(),
            FieldValue::F64(v) => format!("{v:?}"),
        }
    }
}

/// Every field of a command, in the sample's order.
pub fn fields(c: &TorqueCommand) -> [(&'static str, FieldValue); 19] {
    use FieldValue::{F64, U64};
    [
        ("seq", U64(c.seq)),
        ("answers_state_seq", U64(c.answers_state_seq)),
        ("estimate_seq", U64(c.estimate_seq)),
        ("t_computed_ns", U64(c.t_computed_ns)),
        ("estimate_age_ns", U64(c.estimate_age_ns)),
        ("u11", F64(c.u11)),
        ("u12", F64(c.u12)),
        ("u13", F64(c.u13)),
        ("u21", F64(c.u21)),
        ("u22", F64(c.u22)),
        ("theta11_desired", F64(c.theta11_desired)),
        ("theta21_desired", F64(c.theta21_desired)),
        ("theta_o_desired", F64(c.theta_o_desired)),
        ("kp_index", F64(c.kp_index)),
        ("kp_thumb", F64(c.kp_thumb)),
        ("kd", F64(c.kd)),
        ("integral", F64(c.integral)),
        ("estimate_theta_o", F64(c.estimate_theta_o)),
        ("vision_delay_ms", F64(c.vision_delay_ms)),
    ]
}

/// The first field in which two commands differ, if any.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct FieldDifference {
    /// The field's name.
    pub field: &'static str,
    /// The recorded value, as text.
    pub recorded: String,
    /// The replayed value, as text.
    pub replayed: String,
    /// The recorded value's bits, hexadecimal.
    pub recorded_bits: String,
    /// The replayed value's bits, hexadecimal.
    pub replayed_bits: String,
}

/// The first field, in the sample's order, whose bits differ.
pub fn first_difference(
    recorded: &TorqueCommand,
    replayed: &TorqueCommand,
) -> Option<FieldDifference> {
    fields(recorded)
        .into_iter()
        .zip(fields(replayed))
        .find(|((_, a), (_, b))| a.bits() != b.bits())
        .map(|((field, a), (_, b))| FieldDifference {
            field,
            recorded: a.text(),
            replayed: b.text(),
            recorded_bits: format!("{:#018x}", a.bits()),
            replayed_bits: format!("{:#018x}", b.bits()),
        })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn command() -> TorqueCommand {
        TorqueCommand {
            seq: 4,
            u11: 0.1 / 3.0,
            estimate_theta_o: f64::NAN,
            ..Default::default()
        }
    }

    #[test]
    fn equal_bits_are_equal_nan_included() {
        assert_eq!(first_difference(&command(), &command()), None);
    }

    #[test]
    fn the_first_differing_field_is_named_with_both_values() {
        let mut other = command();
        other.u11 = f64::from_bits(other.u11.to_bits() + 1);
        other.kd = 1.0;
        let d = first_difference(&command(), &other).unwrap();
        assert_eq!(d.field, "u11");
        assert_eq!(d.recorded, format!("{:?}", 0.1 / 3.0));
        assert_ne!(d.recorded_bits, d.replayed_bits);
    }

    #[test]
    fn signed_zeros_and_nan_payloads_differ() {
        let mut other = command();
        other.u12 = -0.0;
        assert_eq!(first_difference(&command(), &other).unwrap().field, "u12");
        let mut other = command();
        other.estimate_theta_o = f64::from_bits(f64::NAN.to_bits() | 1);
        assert_eq!(
            first_difference(&command(), &other).unwrap().field,
            "estimate_theta_o"
        );
    }
}
