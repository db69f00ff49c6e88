//! The stack case's interleaved slices: one real-time run cut into
//! [`SLICE_S`]-second slices whose conditions follow a four-phase cycle —
//! recording off / on, each with no viewer, then the same two with two
//! viewers attached — so that both comparisons (recording on against off,
//! two viewers against none) are made within one run, each against
//! slices of the other factor's levels in equal numbers, on the same
//! machine load.
//!
//! - Recording: the supervisor's recorder keeps draining and counting
//!   every sample; in an "off" slice it skips encoding and writing
//!   ([`RecordingSwitch`]); `summary.json`'s `recording.paused_seconds`
//!   lists those seconds, so nobody mistakes them for loss.
//! - Viewers: two `supervisor top --headless` processes, the view's own
//!   loop (the same polls with `receive_latest`, the same frames drawn at
//!   ten a second, off-screen), started at the slice's start and ended
//!   with SIGTERM at its end.
//!
//! Per condition the run's per-second intervals of sensor-to-actuator
//! (`histograms/sensor_to_actuator.hlog`) are merged; the second at each
//! switch (the first of every slice, viewers starting or stopping in it)
//! is left out and reported as a row of its own, so the counts add up to
//! the run's.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::Duration;

use base64::Engine;
use hdrhistogram::serialization::interval_log::{IntervalLogIterator, LogEntry};
use hdrhistogram::serialization::Deserializer;
use hdrhistogram::Histogram;

use crate::bench::SliceMedians;
use crate::bench::{cycle, BenchError};
use crate::histogram::{new_latency_histogram, HistStats};
use crate::run::RecordingSwitch;

/// The length of one slice, s.
pub const SLICE_S: u64 = 2;
/// Viewers attached in a slice with viewers.
pub const VIEWERS: usize = 2;
/// Four-phase cycles of the quick bench's run (24 s): six slices per
/// level of each factor.
pub const MIN_CYCLES: u64 = 3;

/// What a slice runs under.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SliceCondition {
    /// Whether `run.mcap` is written.
    pub recording: bool,
    /// Live viewers attached.
    pub viewers: usize,
}

/// Slice `k`'s condition: recording alternates every slice, viewers every
/// two (off/none, on/none, off/2, on/2, ...).
pub fn condition_of_slice(k: u64) -> SliceCondition {
    SliceCondition {
        recording: !k.is_multiple_of(2),
        viewers: if !(k / 2).is_multiple_of(2) {
            VIEWERS
        } else {
            0
        },
    }
}

/// Slices of the run for a bench whose cycle cases last `duration_s`:
/// whole four-phase cycles, at least [`MIN_CYCLES`], one per `SLICE_S`
/// of `duration_s` (a 10 s bench gets 5 cycles, 40 s).
pub fn slices_for(duration_s: f64) -> u64 {
    let per_duration = (duration_s / SLICE_S as f64).ceil() as u64;
    4 * per_duration.max(MIN_CYCLES)
}

/// The slice a second of the run counts for; `None` for the switch
/// second (a slice's first) and for seconds after the last slice.
pub fn counted_slice(second: u64, slices: u64) -> Option<u64> {
    let k = second / SLICE_S;
    (!second.is_multiple_of(SLICE_S) && k < slices).then_some(k)
}

/// A merged histogram and its slices' own percentiles.
pub struct Merged {
    /// Every counted second of the condition, merged.
    pub hist: Histogram<u64>,
    /// Each slice's (p50, p99), ns, in slice order.
    pub slices: Vec<(u64, u64)>,
}

impl Merged {
    fn new() -> Self {
        Self {
            hist: new_latency_histogram(),
            slices: Vec::new(),
        }
    }

    /// The medians over the slices of their p50 and p99.
    pub fn medians(&self) -> SliceMedians {
        SliceMedians {
            slices: self.slices.len() as u64,
            p50_ns: cycle::median(self.slices.iter().map(|s| s.0)),
            p99_ns: cycle::median(self.slices.iter().map(|s| s.1)),
        }
    }
}

/// The run's intervals sorted by condition.
pub struct SliceTally {
    /// Recording off, recording on.
    pub recording: [Merged; 2],
    /// No viewer, two viewers.
    pub viewers: [Merged; 2],
    /// The switch seconds and any after the last slice.
    pub left_out: Histogram<u64>,
    /// The seconds left out.
    pub left_out_seconds: Vec<u64>,
}

impl SliceTally {
    /// Sorts `intervals` (second, histogram; in second order) of a run of
    /// `slices` slices.
    pub fn of(intervals: &[(u64, Histogram<u64>)], slices: u64) -> Self {
        let mut t = Self {
            recording: [Merged::new(), Merged::new()],
            viewers: [Merged::new(), Merged::new()],
            left_out: new_latency_histogram(),
            left_out_seconds: Vec::new(),
        };
        let mut by_slice: Vec<Option<Histogram<u64>>> = vec![None; slices as usize];
        for (second, h) in intervals {
            match counted_slice(*second, slices) {
                Some(k) => by_slice[k as usize]
                    .get_or_insert_with(new_latency_histogram)
                    .add(h)
                    .expect("latency histograms share their range"),
                None => {
                    t.left_out.add(h).expect("same range");
                    t.left_out_seconds.push(*second);
                }
            }
        }
        for (k, h) in by_slice.iter().enumerate() {
            let Some(h) = h else { continue };
            let c = condition_of_slice(k as u64);
            let s = HistStats::from_histogram(h);
            for m in [
                &mut t.recording[usize::from(c.recording)],
                &mut t.viewers[usize::from(c.viewers > 0)],
            ] {
                m.hist.add(h).expect("same range");
                m.slices.push((s.p50_ns, s.p99_ns));
            }
        }
        t
    }
}

/// The intervals of an `.hlog` the run wrote: (second of the run,
/// histogram), in the file's order.
pub fn read_intervals(path: &Path) -> Result<Vec<(u64, Histogram<u64>)>, BenchError> {
    let fail = |detail: String| BenchError::Case {
        case: "stack".into(),
        detail,
    };
    let text =
        std::fs::read(path).map_err(|e| fail(format!("cannot read {}: {e}", path.display())))?;
    let mut de = Deserializer::new();
    let mut out = Vec::new();
    for entry in IntervalLogIterator::new(&text) {
        let entry =
            entry.map_err(|e| fail(format!("{} is not an interval log: {e:?}", path.display())))?;
        let LogEntry::Interval(iv) = entry else {
            continue;
        };
        let bytes = base64::engine::general_purpose::STANDARD
            .decode(iv.encoded_histogram())
            .map_err(|e| {
                fail(format!(
                    "{}: an interval is not base64: {e}",
                    path.display()
                ))
            })?;
        let h: Histogram<u64> = de.deserialize(&mut &bytes[..]).map_err(|e| {
            fail(format!(
                "{}: an interval does not decode: {e:?}",
                path.display()
            ))
        })?;
        out.push((iv.start_timestamp().as_secs(), h));
    }
    Ok(out)
}

/// The viewers attached now.
pub struct Viewers {
    supervisor: PathBuf,
    instance: String,
    running: Vec<Child>,
}

impl Viewers {
    /// Viewers of stack `instance`, run as `supervisor top --headless`.
    pub fn new(supervisor: PathBuf, instance: &str) -> Self {
        Self {
            supervisor,
            instance: instance.to_owned(),
            running: Vec::new(),
        }
    }

    /// Attaches or detaches viewers so that `n` run.
    pub fn set(&mut self, n: usize) -> Result<(), String> {
        if n == 0 {
            return self.stop();
        }
        while self.running.len() < n {
            let child = Command::new(&self.supervisor)
                .args(["top", "--headless", "--wait-s", "5", "--instance"])
                .arg(&self.instance)
                .stdin(Stdio::null())
                .stdout(Stdio::null())
                .stderr(Stdio::inherit())
                .spawn()
                .map_err(|e| {
                    format!(
                        "cannot start the viewer {} top --headless ({e}); build the supervisor",
                        self.supervisor.display()
                    )
                })?;
            self.running.push(child);
        }
        Ok(())
    }

    /// Ends every viewer with SIGTERM; `Err` if one had ended by itself
    /// (it was not attached the whole slice) or failed.
    pub fn stop(&mut self) -> Result<(), String> {
        let mut first_error = None;
        for mut c in self.running.drain(..) {
            if let Ok(Some(status)) = c.try_wait() {
                first_error.get_or_insert(format!(
                    "a viewer (supervisor top --headless) ended by itself before its slice's end ({status})"
                ));
                continue;
            }
            // SAFETY: kill(2) on the pid of our own child, not yet reaped.
            unsafe { libc::kill(c.id() as libc::pid_t, libc::SIGTERM) };
            match c.wait() {
                Ok(s) if s.success() => {}
                Ok(s) => {
                    first_error.get_or_insert(format!("a viewer failed ({s})"));
                }
                Err(e) => {
                    first_error.get_or_insert(format!("waiting for a viewer: {e}"));
                }
            }
        }
        first_error.map_or(Ok(()), Err)
    }
}

impl Drop for Viewers {
    fn drop(&mut self) {
        let _ = self.stop();
    }
}

/// Drives the slices of a run started on another thread: waits for its
/// `t0` (as long as `running` says the run goes on), then sets each
/// slice's condition at its start. Returns what went wrong with the
/// viewers, if anything did.
pub fn drive(
    switch: &RecordingSwitch,
    viewers: &mut Viewers,
    slices: u64,
    running: impl Fn() -> bool,
) -> Result<(), String> {
    switch.set_paused(!condition_of_slice(0).recording);
    let t0 = loop {
        if let Some(t0) = switch.t0_ns() {
            break t0;
        }
        if !running() {
            return Ok(());
        }
        std::thread::sleep(Duration::from_millis(5));
    };
    for k in 0..slices {
        let at = t0 + k * SLICE_S * 1_000_000_000;
        while hand_bus::monotonic_ns() < at {
            if !running() {
                return viewers.stop();
            }
            std::thread::sleep(Duration::from_millis(2));
        }
        let c = condition_of_slice(k);
        switch.set_paused(!c.recording);
        viewers.set(c.viewers)?;
    }
    while running() {
        std::thread::sleep(Duration::from_millis(20));
    }
    viewers.stop()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_cycle_balances_both_factors() {
        let c: Vec<SliceCondition> = (0..8).map(condition_of_slice).collect();
        assert_eq!(c.iter().filter(|c| c.recording).count(), 4);
        assert_eq!(c.iter().filter(|c| c.viewers == VIEWERS).count(), 4);
        // Each combination once per cycle.
        for (rec, v) in [(false, 0), (true, 0), (false, VIEWERS), (true, VIEWERS)] {
            assert_eq!(
                c[..4]
                    .iter()
                    .filter(|c| c.recording == rec && c.viewers == v)
                    .count(),
                1
            );
        }
        assert_eq!(slices_for(2.0), 12);
        assert_eq!(slices_for(10.0), 20);
    }

    #[test]
    fn every_interval_is_counted_once() {
        let slices = 8;
        // 17 seconds: one past the last slice; second s holds s + 1 values.
        let intervals: Vec<(u64, Histogram<u64>)> = (0..17u64)
            .map(|s| {
                let mut h = new_latency_histogram();
                for v in 0..=s {
                    h.record(1000 + v).unwrap();
                }
                (s, h)
            })
            .collect();
        let t = SliceTally::of(&intervals, slices);
        let total: u64 = intervals.iter().map(|(_, h)| h.len()).sum();
        let rec: u64 = t.recording.iter().map(|m| m.hist.len()).sum();
        let view: u64 = t.viewers.iter().map(|m| m.hist.len()).sum();
        assert_eq!(rec + t.left_out.len(), total);
        assert_eq!(view + t.left_out.len(), total);
        assert_eq!(t.left_out_seconds, [0, 2, 4, 6, 8, 10, 12, 14, 16]);
        // Recording on: slices 1, 3, 5, 7 = seconds 3, 7, 11, 15.
        assert_eq!(t.recording[1].hist.len(), 4 + 8 + 12 + 16);
        // Two viewers: slices 2, 3, 6, 7 = seconds 5, 7, 13, 15.
        assert_eq!(t.viewers[1].hist.len(), 6 + 8 + 14 + 16);
        assert_eq!(t.viewers[1].medians().slices, 4);
    }
}
