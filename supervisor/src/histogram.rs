//! HdrHistogram helpers: the one latency histogram shape the stack uses,
//! recording that never panics, summary statistics, and HdrHistogram's own
//! percentile-distribution text format (`.hgrm`).
//!
//! Latencies are recorded in integer nanoseconds. One shape for every
//! histogram (1 ns to 10 s, 3 significant digits) means any two can be
//! added, and 0.1 % resolution is finer than anything a scheduler's jitter
//! can tell apart.

use std::io::{self, Write};

use hdrhistogram::Histogram;
use serde::{Deserialize, Serialize};

/// Lowest discernible value, ns.
pub const LATENCY_LOW_NS: u64 = 1;
/// Highest trackable value, ns (10 s: a stall longer than that is a hang,
/// not a latency, and is recorded at this value).
pub const LATENCY_HIGH_NS: u64 = 10_000_000_000;
/// Significant decimal digits kept.
pub const LATENCY_SIGFIG: u8 = 3;

/// An empty latency histogram: 1 ns .. 10 s, 3 significant digits.
pub fn new_latency_histogram() -> Histogram<u64> {
    Histogram::new_with_bounds(LATENCY_LOW_NS, LATENCY_HIGH_NS, LATENCY_SIGFIG)
        .expect("constant bounds 1 ns .. 10 s with 3 digits are valid")
}

/// Records `value_ns`, clamped into the histogram's range. Returns whether
/// it had to be clamped, so the caller can count such samples (a latency
/// record should never be lost, and a cycle must never panic over one).
pub fn record_clamped(hist: &mut Histogram<u64>, value_ns: u64) -> bool {
    // Below `low` needs no clamping: HdrHistogram records 0 .. low in its
    // first bucket. `saturating_record` also saturates a full count rather
    // than panicking.
    let clamped = value_ns.min(hist.high());
    hist.saturating_record(clamped);
    clamped != value_ns
}

/// A latency histogram that counts what it had to clamp: values above its
/// range, and negative values (a wake-up before its deadline, a clock
/// difference across processes), which are recorded as 0.
#[derive(Debug, Clone)]
pub struct LatencyRecorder {
    hist: Histogram<u64>,
    above_range: u64,
    negative: u64,
}

impl Default for LatencyRecorder {
    fn default() -> Self {
        Self::new()
    }
}

impl LatencyRecorder {
    /// An empty recorder with the [`new_latency_histogram`] shape.
    pub fn new() -> Self {
        Self {
            hist: new_latency_histogram(),
            above_range: 0,
            negative: 0,
        }
    }

    /// Records a latency in ns.
    pub fn record(&mut self, value_ns: u64) {
        if record_clamped(&mut self.hist, value_ns) {
            self.above_range += 1;
        }
    }

    /// Records a signed difference of two time stamps, ns; negative values
    /// count as 0 and are counted.
    pub fn record_signed(&mut self, value_ns: i64) {
        match u64::try_from(value_ns) {
            Ok(v) => self.record(v),
            Err(_) => {
                self.negative += 1;
                record_clamped(&mut self.hist, 0);
            }
        }
    }

    /// The histogram.
    pub fn histogram(&self) -> &Histogram<u64> {
        &self.hist
    }

    /// Values recorded at the top of the range because they were above it.
    pub fn above_range(&self) -> u64 {
        self.above_range
    }

    /// Negative values recorded as 0.
    pub fn negative(&self) -> u64 {
        self.negative
    }
}

/// The numbers of a latency histogram that go into `summary.json` and
/// `bench.json`. Percentiles are HdrHistogram's (the highest value
/// equivalent to the quantile's bucket), in ns.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct HistStats {
    /// Samples recorded.
    pub count: u64,
    /// Median, ns.
    pub p50_ns: u64,
    /// 90th percentile, ns.
    pub p90_ns: u64,
    /// 99th percentile, ns.
    pub p99_ns: u64,
    /// 99.9th percentile, ns.
    pub p999_ns: u64,
    /// Largest value (to the histogram's precision), ns.
    pub max_ns: u64,
    /// Mean, ns.
    pub mean_ns: f64,
}

impl HistStats {
    /// The statistics of `hist` (all zero for an empty histogram).
    pub fn from_histogram(hist: &Histogram<u64>) -> HistStats {
        if hist.is_empty() {
            return HistStats {
                count: 0,
                p50_ns: 0,
                p90_ns: 0,
                p99_ns: 0,
                p999_ns: 0,
                max_ns: 0,
                mean_ns: 0.0,
            };
        }
        HistStats {
            count: hist.len(),
            p50_ns: hist.value_at_quantile(0.5),
            p90_ns: hist.value_at_quantile(0.9),
            p99_ns: hist.value_at_quantile(0.99),
            p999_ns: hist.value_at_quantile(0.999),
            max_ns: hist.max(),
            mean_ns: hist.mean(),
        }
    }
}

/// Ticks per half-distance to 100 % of the percentile rows, as the Java and
/// C implementations' default output uses.
pub const HGRM_TICKS_PER_HALF_DISTANCE: u32 = 5;

/// Number of sub-buckets of a histogram with `sigfig` significant digits,
/// HdrHistogram's formula (2^⌈log₂(2·10^sigfig)⌉); the Rust crate does not
/// expose it, and the `.hgrm` footer reports it.
fn sub_bucket_count(sigfig: u8) -> u64 {
    (2 * 10u64.pow(u32::from(sigfig))).next_power_of_two()
}

/// Writes `hist` in HdrHistogram's percentile-distribution text format, as
/// Java's `outputPercentileDistribution(out, 5, scale)` does, so the file
/// loads in HdrHistogram's online plotter and compares with other tools'
/// `.hgrm` files. Values are divided by `scale` (1000.0: ns → µs) and
/// written with as many decimals as the histogram has significant digits.
///
/// ```text
///        Value     Percentile TotalCount 1/(1-Percentile)
///
///       79.360 0.000000000000          1           1.00
///       ...
///       86.067 1.000000000000        100
/// #[Mean    =       80.964, StdDeviation   =        0.746]
/// #[Max     =       86.067, Total count    =          100]
/// #[Buckets =           26, SubBuckets     =         2048]
/// ```
pub fn write_hgrm<W: Write>(hist: &Histogram<u64>, mut out: W, scale: f64) -> io::Result<()> {
    let digits = usize::from(hist.sigfig());
    writeln!(
        out,
        "{:>12} {:>14} {:>10} {:>14}",
        "Value", "Percentile", "TotalCount", "1/(1-Percentile)"
    )?;
    writeln!(out)?;
    // Java's "TotalCount" is the count up to the row's value: the sum of
    // what each step of the iteration passed over.
    let mut total: u64 = 0;
    for v in hist.iter_quantiles(HGRM_TICKS_PER_HALF_DISTANCE) {
        total += v.count_since_last_iteration();
        let value = v.value_iterated_to() as f64 / scale;
        let q = v.quantile_iterated_to();
        if q < 1.0 {
            writeln!(
                out,
                "{value:12.digits$} {q:2.12} {total:10} {:14.2}",
                1.0 / (1.0 - q)
            )?;
        } else {
            // The last row has no finite 1/(1-p), and Java leaves it out.
            writeln!(out, "{value:12.digits$} {q:2.12} {total:10}")?;
        }
    }
    writeln!(
        out,
        "#[Mean    = {:12.digits$}, StdDeviation   = {:12.digits$}]",
        hist.mean() / scale,
        hist.stdev() / scale
    )?;
    let max = if hist.is_empty() { 0 } else { hist.max() };
    writeln!(
        out,
        "#[Max     = {:12.digits$}, Total count    = {:12}]",
        max as f64 / scale,
        hist.len()
    )?;
    writeln!(
        out,
        "#[Buckets = {:12}, SubBuckets     = {:12}]",
        hist.buckets(),
        sub_bucket_count(hist.sigfig())
    )?;
    Ok(())
}

/// [`write_hgrm`] into a `String`.
pub fn hgrm_string(hist: &Histogram<u64>, scale: f64) -> String {
    let mut buf = Vec::new();
    write_hgrm(hist, &mut buf, scale).expect("writing to a Vec cannot fail");
    String::from_utf8(buf).expect("the format is ASCII")
}

#[cfg(test)]
mod tests {
    use super::*;

    fn one_to_ten_thousand() -> Histogram<u64> {
        let mut h = new_latency_histogram();
        for v in 1..=10_000 {
            h.record(v).unwrap();
        }
        h
    }

    #[test]
    fn percentiles_of_a_known_data_set() {
        let h = one_to_ten_thousand();
        let s = HistStats::from_histogram(&h);
        assert_eq!(s.count, 10_000);
        // Within the histogram's 0.1 % precision (the value reported is the
        // top of the bucket, so never below the exact percentile).
        for (got, exact) in [
            (s.p50_ns, 5000),
            (s.p90_ns, 9000),
            (s.p99_ns, 9900),
            (s.p999_ns, 9990),
        ] {
            assert!(
                got >= exact && got as f64 <= exact as f64 * 1.001,
                "{got} vs {exact}"
            );
        }
        assert!(
            s.max_ns >= 10_000 && s.max_ns as f64 <= 10_000.0 * 1.001,
            "{}",
            s.max_ns
        );
        assert!((s.mean_ns - 5000.5).abs() < 5000.5 * 1e-3, "{}", s.mean_ns);
        assert!(
            s.p50_ns <= s.p90_ns
                && s.p90_ns <= s.p99_ns
                && s.p99_ns <= s.p999_ns
                && s.p999_ns <= s.max_ns
        );
        let empty = HistStats::from_histogram(&new_latency_histogram());
        assert_eq!((empty.count, empty.max_ns, empty.mean_ns), (0, 0, 0.0));
        let json = serde_json::to_string(&s).unwrap();
        assert!(json.contains("\"p999_ns\""), "{json}");
    }

    #[test]
    fn clamping_never_panics_and_is_counted() {
        let mut h = new_latency_histogram();
        assert!(!record_clamped(&mut h, 0));
        assert!(!record_clamped(&mut h, LATENCY_HIGH_NS));
        assert!(record_clamped(&mut h, u64::MAX));
        assert_eq!(h.len(), 3);
        assert!(h.max() >= LATENCY_HIGH_NS);
        let mut r = LatencyRecorder::new();
        r.record(1_000);
        r.record(60_000_000_000);
        r.record_signed(-5);
        r.record_signed(7);
        assert_eq!(
            (r.histogram().len(), r.above_range(), r.negative()),
            (4, 1, 1)
        );
        assert_eq!(r.histogram().min(), 0);
    }

    #[test]
    fn hgrm_has_the_java_layout() {
        let h = one_to_ten_thousand();
        let text = hgrm_string(&h, 1000.0);
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(
            lines[0],
            "       Value     Percentile TotalCount 1/(1-Percentile)"
        );
        assert_eq!(lines[1], "");
        // First row: the smallest value at percentile 0, count 1.
        assert_eq!(
            lines[2],
            "       0.001 0.000000000000          1           1.00"
        );
        // Footer, three lines, after the final row at percentile 1.0.
        let n = lines.len();
        let last_row = lines[n - 4];
        let cols: Vec<&str> = last_row.split_whitespace().collect();
        assert_eq!(cols.len(), 3, "{last_row}");
        assert_eq!(cols[1], "1.000000000000");
        assert_eq!(cols[2], "10000");
        assert_eq!(cols[0].parse::<f64>().unwrap(), h.max() as f64 / 1000.0);
        assert_eq!(
            lines[n - 3],
            format!(
                "#[Mean    = {:12.3}, StdDeviation   = {:12.3}]",
                h.mean() / 1000.0,
                h.stdev() / 1000.0
            )
        );
        // Mean 5000.5 ns and standard deviation 2886.75 ns, to the
        // histogram's precision (HdrHistogram uses each bucket's midpoint).
        let footer: Vec<f64> = lines[n - 3]
            .split(|c: char| !(c.is_ascii_digit() || c == '.'))
            .filter_map(|t| t.parse().ok())
            .collect();
        assert!(
            (footer[0] - 5.0005).abs() < 5.0005e-3 && (footer[1] - 2.88675).abs() < 2.88675e-3,
            "{footer:?}"
        );
        assert_eq!(
            lines[n - 2],
            format!(
                "#[Max     = {:12.3}, Total count    = {:12}]",
                h.max() as f64 / 1000.0,
                10_000
            )
        );
        assert_eq!(
            lines[n - 1],
            format!(
                "#[Buckets = {:12}, SubBuckets     = {:12}]",
                h.buckets(),
                2048
            )
        );
        assert_eq!(h.buckets(), 24);
        // Every row in between: four columns, percentiles and counts never
        // decreasing, the tick after 0.5 being 0.55 (5 ticks per half).
        let rows: Vec<Vec<f64>> = lines[2..n - 4]
            .iter()
            .map(|l| l.split_whitespace().map(|c| c.parse().unwrap()).collect())
            .collect();
        assert!(rows.iter().all(|r| r.len() == 4));
        assert!(rows
            .windows(2)
            .all(|w| w[0][0] <= w[1][0] && w[0][1] < w[1][1] && w[0][2] <= w[1][2]));
        let p: Vec<f64> = rows.iter().map(|r| r[1]).collect();
        assert_eq!(&p[..7], &[0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.55]);
        // The count column is the number of values at or below the value.
        for r in &rows {
            let value_ns = (r[0] * 1000.0).round() as u64;
            assert_eq!(r[2] as u64, value_ns.min(10_000), "{r:?}");
        }
    }

    #[test]
    fn hgrm_of_the_published_example_layout() {
        // Three values, as HdrHistogram's JavaScript port's test: 25, 50, 75
        // with values printed unscaled.
        let mut h = new_latency_histogram();
        for v in [25, 50, 75] {
            h.record(v).unwrap();
        }
        let text = hgrm_string(&h, 1.0);
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(
            lines[2],
            "      25.000 0.000000000000          1           1.00"
        );
        assert_eq!(
            lines[3],
            "      25.000 0.100000000000          1           1.11"
        );
        assert!(
            lines.contains(&"      50.000 0.400000000000          2           1.67"),
            "{text}"
        );
        assert!(
            lines.contains(&"      75.000 0.700000000000          3           3.33"),
            "{text}"
        );
        assert!(
            lines.contains(&"      75.000 1.000000000000          3"),
            "{text}"
        );
        assert!(
            lines.contains(&"#[Mean    =       50.000, StdDeviation   =       20.412]"),
            "{text}"
        );
        assert!(
            lines.contains(&"#[Max     =       75.000, Total count    =            3]"),
            "{text}"
        );
    }

    #[test]
    fn empty_histogram_still_writes_header_and_footer() {
        let text = hgrm_string(&new_latency_histogram(), 1000.0);
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines.len(), 5, "{text}");
        assert!(lines[3].starts_with("#[Max     =        0.000, Total count    =            0]"));
    }
}
