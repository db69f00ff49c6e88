//! From the units people write in the file to the stack's own: the
//! conversions every section's translation into SI uses.

/// `x · 10^exp10`, computed on the decimal text of `x` so that a value a
/// person wrote in mm or g becomes the `f64` nearest to the same decimal in
/// m or kg (51.7 mm → exactly `51.7e-3`), not a product rounded twice.
pub fn decimal_shift(x: f64, exp10: i32) -> f64 {
    if !x.is_finite() {
        return x;
    }
    // `{}` of an f64 is the shortest text that round-trips, and never uses
    // an exponent, so appending one is always valid float syntax.
    format!("{x}e{exp10}")
        .parse()
        .unwrap_or(x * 10f64.powi(exp10))
}

/// Milliseconds to integer nanoseconds, rounded to the nearest (the clocks
/// of the stack count ns).
pub(crate) fn ms_to_ns(ms: f64) -> u64 {
    (ms * 1e6).round() as u64
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn decimal_shift_is_the_nearest_double() {
        assert_eq!(decimal_shift(51.7, -3), 51.7e-3);
        assert_eq!(decimal_shift(0.232, 6), 232_000.0);
        assert_eq!(decimal_shift(1e-300, -3), 1e-303);
        assert_eq!(decimal_shift(1e300, 3), 1e303);
        assert!(decimal_shift(f64::NAN, -3).is_nan());
    }

    #[test]
    fn ms_to_ns_rounds_to_the_nearest() {
        assert_eq!(ms_to_ns(12.5), 12_500_000);
        assert_eq!(ms_to_ns(1e-7), 0);
        assert_eq!(ms_to_ns(0.0000006), 1);
        assert_eq!(ms_to_ns(10_000.0), 10_000_000_000);
    }
}
