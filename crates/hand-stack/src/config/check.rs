//! What every section's validation is made of: the one error type of a
//! refused configuration, and the range checks that write its messages, so
//! that every refusal reads the same whichever table it comes from.

use std::fmt::Display;
use std::path::PathBuf;

/// Why a configuration was refused. Every message names what to change.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file could not be read at all.
    #[error("cannot read configuration file {}: {source}; check the path given for the configuration file", path.display())]
    Read {
        /// The file that was asked for.
        path: PathBuf,
        /// What the operating system said.
        source: std::io::Error,
    },
    /// TOML syntax error, wrong type, or unknown field. `message` is the toml
    /// crate's own, which shows the line, the column and, for an unknown
    /// field, the list of accepted ones.
    #[error("invalid configuration file {}: {message}\nfix the place shown above (every field is optional: an omitted field takes the paper's value)", path.display())]
    Parse {
        /// The file (or `<string>` for in-memory text).
        path: PathBuf,
        /// The parser's message, with the location in the file.
        message: String,
    },
    /// A number outside the physically sensible range, or not finite.
    #[error("invalid configuration: {field} = {value} {problem}; accepted: {accepted}")]
    Invalid {
        /// The full TOML path of the field, e.g. `plant.object_width_mm`.
        field: String,
        /// The value as found in the configuration.
        value: String,
        /// What is wrong with it ("is out of range", "is not a finite number").
        problem: String,
        /// What would be accepted, with units.
        accepted: String,
    },
}

impl ConfigError {
    /// Process exit code for a refused configuration (command-line usage
    /// errors conventionally exit with 2, as clap does), so that scripts can
    /// tell "bad configuration, nothing started" from a failed run.
    pub const EXIT_CODE: i32 = 2;

    /// The full TOML path of the offending field, when there is one.
    pub fn field(&self) -> Option<&str> {
        match self {
            ConfigError::Invalid { field, .. } => Some(field),
            _ => None,
        }
    }

    /// The refusal of `field` (its full TOML path) holding `value`.
    pub(crate) fn invalid(
        field: impl Into<String>,
        value: impl ToString,
        problem: impl Into<String>,
        accepted: impl Into<String>,
    ) -> Self {
        ConfigError::Invalid {
            field: field.into(),
            value: value.to_string(),
            problem: problem.into(),
            accepted: accepted.into(),
        }
    }
}

/// How a range check says what it accepts: `lo to hi (unit)`, or `lo to hi`
/// for a number without a unit.
pub(crate) fn accepted_range(lo: impl Display, hi: impl Display, unit: &str) -> String {
    if unit.is_empty() {
        format!("{lo} to {hi}")
    } else {
        format!("{lo} to {hi} ({unit})")
    }
}

/// Whether `value` is finite and `lo ≤ value ≤ hi`.
pub(crate) fn in_range(value: f64, lo: f64, hi: f64) -> bool {
    value.is_finite() && (lo..=hi).contains(&value)
}

/// The refusal of a `value` of `field` that fails [`in_range`].
pub(crate) fn out_of_range(field: &str, value: f64, lo: f64, hi: f64, unit: &str) -> ConfigError {
    let problem = if value.is_finite() {
        "is out of range"
    } else {
        "is not a finite number"
    };
    ConfigError::invalid(field, value, problem, accepted_range(lo, hi, unit))
}

/// `lo ≤ value ≤ hi` and finite, or an error naming the field.
pub(crate) fn range(
    field: &str,
    value: f64,
    lo: f64,
    hi: f64,
    unit: &str,
) -> Result<(), ConfigError> {
    if in_range(value, lo, hi) {
        Ok(())
    } else {
        Err(out_of_range(field, value, lo, hi, unit))
    }
}

/// One row of a table of range checks: (field, value, lo, hi, unit).
pub(crate) type RangeRow<'a> = (&'a str, f64, f64, f64, &'a str);

/// [`range`] for each row in order: the first row out of range is reported.
pub(crate) fn ranges(rows: &[RangeRow<'_>]) -> Result<(), ConfigError> {
    rows.iter()
        .try_for_each(|&(field, value, lo, hi, unit)| range(field, value, lo, hi, unit))
}

/// [`range`] for each element, naming it `field[i]`.
pub(crate) fn range_each(
    field: &str,
    values: &[f64],
    lo: f64,
    hi: f64,
    unit: &str,
) -> Result<(), ConfigError> {
    values
        .iter()
        .enumerate()
        .try_for_each(|(i, &v)| range(&format!("{field}[{i}]"), v, lo, hi, unit))
}

/// `lo ≤ value ≤ hi` for an integer field; `what` is its unit or meaning.
pub(crate) fn int_range(
    field: &str,
    value: u64,
    lo: u64,
    hi: u64,
    what: &str,
) -> Result<(), ConfigError> {
    if (lo..=hi).contains(&value) {
        Ok(())
    } else {
        Err(ConfigError::invalid(
            field,
            value,
            "is out of range",
            accepted_range(lo, hi, what),
        ))
    }
}

/// `value` is −1 or +1.
pub(crate) fn sign(field: &str, value: f64) -> Result<(), ConfigError> {
    if value == 1.0 || value == -1.0 {
        Ok(())
    } else {
        Err(ConfigError::invalid(
            field,
            value,
            "is not a sign",
            "-1 or 1",
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ranges_reports_the_first_row_out_of_range_with_its_unit() {
        let rows = [
            ("a.x_mm", 5.0, 0.0, 10.0, "mm"),
            ("a.p", 1.5, 0.0, 1.0, ""),
            ("a.y_s", f64::NAN, 0.0, 1.0, "s"),
        ];
        assert_eq!(
            ranges(&rows).unwrap_err().to_string(),
            "invalid configuration: a.p = 1.5 is out of range; accepted: 0 to 1"
        );
        assert_eq!(
            ranges(&rows[2..]).unwrap_err().to_string(),
            "invalid configuration: a.y_s = NaN is not a finite number; accepted: 0 to 1 (s)"
        );
        // Both ends are accepted.
        ranges(&[("a.x", 0.0, 0.0, 1.0, ""), ("a.y", 1.0, 0.0, 1.0, "")]).unwrap();
        assert_eq!(
            range_each("a.v", &[1.0, -1.0], 0.0, 2.0, "")
                .unwrap_err()
                .field(),
            Some("a.v[1]")
        );
        assert_eq!(
            int_range("a.n", 0, 1, 99, "SCHED_FIFO priority")
                .unwrap_err()
                .to_string(),
            "invalid configuration: a.n = 0 is out of range; accepted: 1 to 99 (SCHED_FIFO priority)"
        );
    }
}
