//! Latency histograms cut into one-second intervals, beside the run's
//! whole-run histogram: what the live view shows as "the last second", what
//! `histograms/NAME.hlog` holds (HdrHistogram's interval log, V2 compressed
//! encoding, readable by `HistogramLogProcessor` and Python's
//! `HistogramLogReader`), and the p50/p99/max per second that
//! `histograms/latency_per_second.svg` draws.
//!
//! A value is filed by the time of the sample it measures (its cycle's
//! deadline on the run's axis), not by when the supervisor read it: the
//! intervals are the run's seconds, whatever the recorder's delays. Each
//! histogram is fed by one process's telemetry, in cycle order, so its
//! seconds come in order; a value of an earlier second (a restarted
//! process's first late record) goes into the open interval.

use std::fs::File;
use std::io::{self, BufWriter, Write};
use std::path::{Path, PathBuf};
use std::time::{Duration, SystemTime};

use hdrhistogram::serialization::interval_log::IntervalLogWriterBuilder;
use hdrhistogram::serialization::V2DeflateSerializer;
use hdrhistogram::Histogram;

use crate::histogram::{new_latency_histogram, HistStats, LatencyRecorder};

/// The length of one interval, ns.
pub const INTERVAL_NS: u64 = 1_000_000_000;

/// A closed interval's figures, kept for the per-second plot (the interval
/// histogram itself is written out and dropped, so memory stays flat).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct IntervalStats {
    /// The interval's second of the run (0 for the first).
    pub second: u64,
    /// Values recorded in it.
    pub count: u64,
    /// Median, ns.
    pub p50_ns: u64,
    /// 99th percentile, ns.
    pub p99_ns: u64,
    /// Largest value, ns.
    pub max_ns: u64,
}

impl IntervalStats {
    fn of(second: u64, h: &Histogram<u64>) -> Self {
        let s = HistStats::from_histogram(h);
        Self {
            second,
            count: s.count,
            p50_ns: s.p50_ns,
            p99_ns: s.p99_ns,
            max_ns: s.max_ns,
        }
    }
}

/// The open interval of one histogram and what its closed ones left.
#[derive(Debug)]
pub struct Intervals {
    open: Histogram<u64>,
    open_second: Option<u64>,
    closed: Vec<IntervalStats>,
}

impl Default for Intervals {
    fn default() -> Self {
        Self::new()
    }
}

impl Intervals {
    /// No interval yet.
    pub fn new() -> Self {
        Self {
            open: new_latency_histogram(),
            open_second: None,
            closed: Vec::new(),
        }
    }

    /// Files `value_ns` (already clamped into range) under the sample time
    /// `t_ns` on the run's axis. When `t_ns` starts a later second, the
    /// open interval is closed first and handed to `on_close` with its
    /// second.
    pub fn record(
        &mut self,
        t_ns: u64,
        value_ns: u64,
        on_close: impl FnOnce(u64, &Histogram<u64>),
    ) {
        let second = t_ns / INTERVAL_NS;
        match self.open_second {
            Some(open) if second > open => {
                self.close(on_close);
                self.open_second = Some(second);
            }
            Some(_) => {}
            None => self.open_second = Some(second),
        }
        self.open.saturating_record(value_ns);
    }

    /// Closes the open interval, if it holds anything, handing it to
    /// `on_close`.
    pub fn close(&mut self, on_close: impl FnOnce(u64, &Histogram<u64>)) {
        let Some(second) = self.open_second.take() else {
            return;
        };
        if self.open.is_empty() {
            return;
        }
        on_close(second, &self.open);
        self.closed.push(IntervalStats::of(second, &self.open));
        self.open.reset();
    }

    /// The closed intervals, oldest first.
    pub fn closed(&self) -> &[IntervalStats] {
        &self.closed
    }

    /// The newest closed interval.
    pub fn last_closed(&self) -> Option<&IntervalStats> {
        self.closed.last()
    }
}

/// `NAME.hlog`, opened when its first interval closes (a histogram that
/// never gets a value, such as lockstep's wake-ups, leaves no file).
pub struct IntervalLogFile {
    path: PathBuf,
    name: &'static str,
    start: SystemTime,
    out: Option<BufWriter<File>>,
    failure: Option<String>,
    serializer: V2DeflateSerializer,
}

impl IntervalLogFile {
    /// A log at `path` of the histogram `name`, whose second 0 began at
    /// `start` (wall clock).
    pub fn new(path: PathBuf, name: &'static str, start: SystemTime) -> Self {
        Self {
            path,
            name,
            start,
            out: None,
            failure: None,
            serializer: V2DeflateSerializer::new(),
        }
    }

    /// Appends the interval of `second`; the first failure is kept (see
    /// [`IntervalLogFile::finish`]) and nothing more is written.
    pub fn write(&mut self, second: u64, h: &Histogram<u64>) {
        if self.failure.is_some() {
            return;
        }
        if let Err(e) = self.try_write(second, h) {
            self.failure = Some(format!("writing {} failed: {e}", self.path.display()));
            self.out = None;
        }
    }

    fn try_write(&mut self, second: u64, h: &Histogram<u64>) -> io::Result<()> {
        if self.out.is_none() {
            self.out = Some(open_log(&self.path, self.name, self.start)?);
        }
        let out = self.out.as_mut().expect("opened above");
        let mut log = IntervalLogWriterBuilder::new()
            .begin_log_with(out, &mut self.serializer)
            .map_err(io::Error::other)?;
        log.write_histogram(
            h,
            Duration::from_secs(second),
            Duration::from_nanos(INTERVAL_NS),
            // No tag: one histogram per file, and Python's reader skips
            // tagged lines.
            None,
        )
        .map_err(|e| io::Error::other(e.to_string()))
    }

    /// Flushes the file; the first failure of the run, if one happened.
    pub fn finish(&mut self) -> Result<(), String> {
        if let Some(out) = self.out.as_mut() {
            if let Err(e) = out.flush() {
                self.failure
                    .get_or_insert(format!("writing {} failed: {e}", self.path.display()));
            }
        }
        self.failure.clone().map_or(Ok(()), Err)
    }
}

/// Creates the log with Java's header: the format version, StartTime and
/// BaseTime (interval timestamps are seconds since the run's start), and
/// the legend line.
fn open_log(path: &Path, name: &str, start: SystemTime) -> io::Result<BufWriter<File>> {
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir)?;
    }
    let mut out = BufWriter::new(crate::files::create_new(path)?);
    let mut serializer = V2DeflateSerializer::new();
    IntervalLogWriterBuilder::new()
        .add_comment(&format!(
            "hand stack: {name}, values in ns, one interval per second of the run"
        ))
        .add_comment("[Histogram log format version 1.3]")
        .with_start_time(start)
        .with_base_time(start)
        .begin_log_with(&mut out, &mut serializer)?;
    writeln!(
        out,
        "\"StartTimestamp\",\"Interval_Length\",\"Interval_Max\",\"Interval_Compressed_Histogram\""
    )?;
    Ok(out)
}

/// A latency histogram of the whole run with its one-second intervals and,
/// once the run's directory is known, their log.
pub struct WindowedRecorder {
    total: LatencyRecorder,
    intervals: Intervals,
    log: Option<IntervalLogFile>,
}

impl Default for WindowedRecorder {
    fn default() -> Self {
        Self::new()
    }
}

impl WindowedRecorder {
    /// Empty, with no log.
    pub fn new() -> Self {
        Self {
            total: LatencyRecorder::new(),
            intervals: Intervals::new(),
            log: None,
        }
    }

    /// Writes the closed intervals into `log` from now on.
    pub fn log_into(&mut self, log: IntervalLogFile) {
        self.log = Some(log);
    }

    /// Records `value_ns` of the sample at `t_ns` on the run's axis.
    pub fn record_at(&mut self, t_ns: u64, value_ns: u64) {
        self.total.record(value_ns);
        let clamped = value_ns.min(self.total.histogram().high());
        let log = &mut self.log;
        self.intervals.record(t_ns, clamped, |s, h| {
            if let Some(l) = log {
                l.write(s, h);
            }
        });
    }

    /// Records a signed difference (negative: recorded as 0 and counted).
    pub fn record_signed_at(&mut self, t_ns: u64, value_ns: i64) {
        self.total.record_signed(value_ns);
        let v = u64::try_from(value_ns).unwrap_or(0);
        let clamped = v.min(self.total.histogram().high());
        let log = &mut self.log;
        self.intervals.record(t_ns, clamped, |s, h| {
            if let Some(l) = log {
                l.write(s, h);
            }
        });
    }

    /// Closes the open interval and flushes the log: the run is over.
    pub fn finish(&mut self) -> Result<(), String> {
        let log = &mut self.log;
        self.intervals.close(|s, h| {
            if let Some(l) = log {
                l.write(s, h);
            }
        });
        self.log.as_mut().map_or(Ok(()), IntervalLogFile::finish)
    }

    /// The whole run's histogram.
    pub fn histogram(&self) -> &Histogram<u64> {
        self.total.histogram()
    }

    /// The intervals.
    pub fn intervals(&self) -> &Intervals {
        &self.intervals
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use hdrhistogram::serialization::interval_log::{IntervalLogIterator, LogEntry};
    use hdrhistogram::serialization::Deserializer;

    #[test]
    fn values_are_filed_by_their_second_and_every_one_is_counted() {
        let mut iv = Intervals::new();
        let mut closed = Vec::new();
        // 2.5 s of 1 ms samples whose value is their millisecond.
        for k in 0..2500u64 {
            iv.record(k * 1_000_000, k + 1, |s, h| {
                closed.push((s, h.len(), h.max()))
            });
        }
        iv.close(|s, h| closed.push((s, h.len(), h.max())));
        assert_eq!(closed.len(), 3);
        assert_eq!((closed[0].0, closed[0].1), (0, 1000));
        assert_eq!((closed[1].0, closed[1].1), (1, 1000));
        assert_eq!((closed[2].0, closed[2].1), (2, 500));
        assert!(
            closed[1].2 >= 2000 && closed[1].2 <= 2002,
            "{:?}",
            closed[1]
        );
        let stats = iv.closed();
        assert_eq!(stats.iter().map(|s| s.count).sum::<u64>(), 2500);
        assert!(stats[0].p50_ns >= 500 && stats[0].p50_ns <= 501);
        // A value of an earlier second goes into the open one; a second
        // with no value is no interval.
        let mut iv = Intervals::new();
        let mut seconds = Vec::new();
        for t in [0, 3 * INTERVAL_NS, INTERVAL_NS, 5 * INTERVAL_NS] {
            iv.record(t, 7, |s, _| seconds.push(s));
        }
        iv.close(|s, _| seconds.push(s));
        assert_eq!(seconds, [0, 3, 5]);
        assert_eq!(iv.closed()[1].count, 2);
    }

    #[test]
    fn the_log_reads_back_interval_by_interval() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("histograms/x.hlog");
        let mut rec = WindowedRecorder::new();
        rec.log_into(IntervalLogFile::new(path.clone(), "x", SystemTime::now()));
        for k in 0..3_200u64 {
            rec.record_at(k * 1_000_000, 1_000 + k % 100);
        }
        rec.record_signed_at(3_300_000_000, -4);
        rec.finish().unwrap();
        let text = std::fs::read(&path).unwrap();
        let mut counts = Vec::new();
        let mut starts = Vec::new();
        let mut de = Deserializer::new();
        for entry in IntervalLogIterator::new(&text) {
            if let LogEntry::Interval(h) = entry.unwrap() {
                let bytes = base64_decode(h.encoded_histogram());
                let hist: Histogram<u64> = de.deserialize(&mut &bytes[..]).unwrap();
                counts.push(hist.len());
                starts.push(h.start_timestamp().as_secs());
                assert!(h.tag().is_none());
            }
        }
        assert_eq!(counts, [1000, 1000, 1000, 201]);
        assert_eq!(starts, [0, 1, 2, 3]);
        assert_eq!(rec.histogram().len(), 3_201);
    }

    fn base64_decode(s: &str) -> Vec<u8> {
        // The standard alphabet with padding, as the writer encodes.
        const ALPHABET: &[u8] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
        let mut out = Vec::new();
        let (mut acc, mut bits) = (0u32, 0);
        for c in s.bytes().filter(|&c| c != b'=') {
            let v = ALPHABET.iter().position(|&a| a == c).unwrap() as u32;
            acc = (acc << 6) | v;
            bits += 6;
            if bits >= 8 {
                bits -= 8;
                out.push((acc >> bits) as u8);
                acc &= (1 << bits) - 1;
            }
        }
        out
    }
}
