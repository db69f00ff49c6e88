//! `f64` fields in JSON, bit for bit.
//!
//! JSON has no NaN or infinity, and `serde_json` writes them as `null`,
//! which reads back as an error (or, worse, as a number elsewhere). The
//! bus's sample types carry NaN on purpose (for instance a command's
//! `estimate_theta_o` before the first estimate), and a replay compares
//! them bit for bit. So
//! a finite value is written as a JSON number (shortest round trip, read
//! back exactly with `serde_json`'s `float_roundtrip`), and any other as a
//! string: `"inf"`, `"-inf"`, `"NaN"` for Rust's `f64::NAN`, and
//! `"NaN:0x…"` with the 16 hex digits of its bits for any other NaN (the
//! sign and payload of a NaN computed as 0/0 differ from `f64::NAN`).
//! Readers that only plot (Foxglove's Plot panel) skip the strings.
//!
//! Use as `#[serde(with = "crate::json_f64")]` on an `f64` field and
//! `#[serde(with = "crate::json_f64::array")]` on an `[f64; N]` field.

use serde::de::{self, Deserializer, Visitor};
use serde::ser::{SerializeTuple, Serializer};

/// The text of a non-finite value; `None` for a finite one.
pub fn non_finite_text(v: f64) -> Option<String> {
    if v.is_finite() {
        None
    } else if v == f64::INFINITY {
        Some("inf".into())
    } else if v == f64::NEG_INFINITY {
        Some("-inf".into())
    } else if v.to_bits() == f64::NAN.to_bits() {
        Some("NaN".into())
    } else {
        Some(format!("NaN:0x{:016x}", v.to_bits()))
    }
}

/// The value of a text written by [`non_finite_text`]; `None` for any
/// other text.
pub fn parse_non_finite(text: &str) -> Option<f64> {
    match text {
        "inf" => Some(f64::INFINITY),
        "-inf" => Some(f64::NEG_INFINITY),
        "NaN" => Some(f64::NAN),
        _ => {
            let hex = text.strip_prefix("NaN:0x")?;
            let v = f64::from_bits(u64::from_str_radix(hex, 16).ok()?);
            v.is_nan().then_some(v)
        }
    }
}

/// Writes `v` as a number, or as the string of [`non_finite_text`].
pub fn serialize<S: Serializer>(v: &f64, s: S) -> Result<S::Ok, S::Error> {
    match non_finite_text(*v) {
        None => s.serialize_f64(*v),
        Some(text) => s.serialize_str(&text),
    }
}

/// Reads a number (integers included), or a string of [`non_finite_text`].
pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    d.deserialize_any(F64Visitor)
}

struct F64Visitor;

impl Visitor<'_> for F64Visitor {
    type Value = f64;

    fn expecting(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(r#"a number, or one of "inf", "-inf", "NaN", "NaN:0x<16 hex digits>""#)
    }

    fn visit_f64<E: de::Error>(self, v: f64) -> Result<f64, E> {
        Ok(v)
    }

    fn visit_u64<E: de::Error>(self, v: u64) -> Result<f64, E> {
        Ok(v as f64)
    }

    fn visit_i64<E: de::Error>(self, v: i64) -> Result<f64, E> {
        Ok(v as f64)
    }

    fn visit_str<E: de::Error>(self, v: &str) -> Result<f64, E> {
        parse_non_finite(v).ok_or_else(|| E::invalid_value(de::Unexpected::Str(v), &self))
    }
}

/// The same for `[f64; N]`, written as a JSON array.
pub mod array {
    use super::*;

    /// Writes every element as [`serialize`](super::serialize) does.
    pub fn serialize<S: Serializer, const N: usize>(v: &[f64; N], s: S) -> Result<S::Ok, S::Error> {
        struct Element(f64);
        impl serde::Serialize for Element {
            fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
                super::serialize(&self.0, s)
            }
        }
        let mut t = s.serialize_tuple(N)?;
        for x in v {
            t.serialize_element(&Element(*x))?;
        }
        t.end()
    }

    /// Reads an array of exactly `N` elements, each as
    /// [`deserialize`](super::deserialize) does.
    pub fn deserialize<'de, D: Deserializer<'de>, const N: usize>(
        d: D,
    ) -> Result<[f64; N], D::Error> {
        d.deserialize_tuple(N, ArrayVisitor::<N>)
    }

    struct Element(f64);
    impl<'de> serde::Deserialize<'de> for Element {
        fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
            super::deserialize(d).map(Element)
        }
    }

    struct ArrayVisitor<const N: usize>;

    impl<'de, const N: usize> Visitor<'de> for ArrayVisitor<N> {
        type Value = [f64; N];

        fn expecting(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
            write!(f, "an array of {N} numbers")
        }

        fn visit_seq<A: de::SeqAccess<'de>>(self, mut seq: A) -> Result<[f64; N], A::Error> {
            let mut out = [0.0; N];
            for (i, slot) in out.iter_mut().enumerate() {
                *slot = seq
                    .next_element::<Element>()?
                    .ok_or_else(|| de::Error::invalid_length(i, &self))?
                    .0;
            }
            if seq.next_element::<de::IgnoredAny>()?.is_some() {
                return Err(de::Error::invalid_length(N + 1, &self));
            }
            Ok(out)
        }
    }
}

#[cfg(test)]
mod tests {
    #[derive(serde::Serialize, serde::Deserialize, Debug)]
    struct Probe {
        #[serde(with = "crate::json_f64")]
        x: f64,
        #[serde(with = "crate::json_f64::array")]
        v: [f64; 3],
    }

    fn round_trip(x: f64) -> f64 {
        let text = serde_json::to_string(&Probe { x, v: [x, 1.5, x] }).unwrap();
        let back: Probe = serde_json::from_str(&text).unwrap();
        assert_eq!(back.v[0].to_bits(), back.x.to_bits(), "{text}");
        assert_eq!(back.v[1], 1.5);
        back.x
    }

    #[test]
    fn every_value_comes_back_bit_for_bit() {
        let computed_nan = f64::from_bits(0xfff8_0000_0000_0000); // 0/0 on x86
        let payload_nan = f64::from_bits(0x7ff0_0000_0000_0001);
        for x in [
            0.0,
            -0.0,
            1.0,
            -3.25,
            0.1 + 0.2,
            f64::MIN_POSITIVE,
            5e-324,
            f64::MAX,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::NAN,
            computed_nan,
            payload_nan,
        ] {
            assert_eq!(round_trip(x).to_bits(), x.to_bits(), "{x:?}");
        }
    }

    #[test]
    fn non_finite_values_are_written_as_their_names() {
        let text = serde_json::to_string(&Probe {
            x: f64::NAN,
            v: [
                f64::INFINITY,
                f64::NEG_INFINITY,
                f64::from_bits(0xfff8_0000_0000_0000),
            ],
        })
        .unwrap();
        assert_eq!(
            text,
            r#"{"x":"NaN","v":["inf","-inf","NaN:0xfff8000000000000"]}"#
        );
    }

    #[test]
    fn integers_are_read_as_numbers_and_other_text_is_refused() {
        let p: Probe = serde_json::from_str(r#"{"x":3,"v":[-1,0,2]}"#).unwrap();
        assert_eq!((p.x, p.v), (3.0, [-1.0, 0.0, 2.0]));
        for bad in [
            r#"{"x":null,"v":[0,0,0]}"#,
            r#"{"x":"nan","v":[0,0,0]}"#,
            r#"{"x":"NaN:0x0000000000000001","v":[0,0,0]}"#,
            r#"{"x":1,"v":[0,0]}"#,
            r#"{"x":1,"v":[0,0,0,0]}"#,
        ] {
            assert!(serde_json::from_str::<Probe>(bad).is_err(), "{bad}");
        }
    }
}
