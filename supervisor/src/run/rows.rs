//! What the report needs of a run's rows, kept as they are written, in
//! memory that does not grow with the run's length: the first and last
//! row, a decimated copy for the figure, the largest estimate ages (their
//! p99.9 and max, exactly), and each restart's return to the loop. The
//! rows themselves are in `timeseries.csv` (and `run.mcap`).

use std::cmp::Reverse;
use std::collections::{BinaryHeap, VecDeque};

use hand_stack::faults::FaultProcess;

use crate::report::TimeseriesRow;
use crate::restart::back_in_loop_at_s;

/// Rows the figure is drawn from, at most: past it, every other one is
/// dropped and the stride doubles (a 21 s run is drawn from every 4th).
pub const PLOT_ROWS: usize = 8192;

/// The newest rows kept, for a restart noticed after rows past its death
/// were written (a few samples at most): four seconds at 1 kHz.
const RECENT_ROWS: usize = 4096;

/// The digest of a run's rows.
pub(super) struct RowDigest {
    first: Option<TimeseriesRow>,
    recent: VecDeque<TimeseriesRow>,
    plot: Vec<TimeseriesRow>,
    plot_stride: u64,
    pushed: u64,
    ages: LargestAges,
    restarts: Vec<BackInLoop>,
}

/// A restart's return to the loop: the first row after its death that
/// [`back_in_loop_at_s`] accepts.
struct BackInLoop {
    process: FaultProcess,
    died_at_s: f64,
    at_s: Option<f64>,
}

impl RowDigest {
    /// A digest of at most `samples` rows.
    pub(super) fn new(samples: u64) -> Self {
        Self {
            first: None,
            recent: VecDeque::with_capacity(RECENT_ROWS),
            plot: Vec::with_capacity(PLOT_ROWS),
            plot_stride: 1,
            pushed: 0,
            ages: LargestAges::new(samples),
            restarts: Vec::new(),
        }
    }

    /// Takes the next row.
    pub(super) fn push(&mut self, row: TimeseriesRow) {
        self.first.get_or_insert(row);
        if self.recent.len() == RECENT_ROWS {
            self.recent.pop_front();
        }
        self.recent.push_back(row);
        if self.pushed % self.plot_stride == 0 {
            if self.plot.len() == PLOT_ROWS {
                let mut i = 0;
                self.plot.retain(|_| {
                    i += 1;
                    i % 2 == 1
                });
                self.plot_stride *= 2;
            }
            if self.pushed % self.plot_stride == 0 {
                self.plot.push(row);
            }
        }
        self.pushed += 1;
        self.ages.push(row.estimate_age_ms);
        for r in self.restarts.iter_mut().filter(|r| r.at_s.is_none()) {
            r.at_s = back_in_loop_at_s(r.process, r.died_at_s, std::slice::from_ref(&row));
        }
    }

    /// Watches for `process`'s return to the loop after its death at
    /// `died_at_s` (the plant's clock), from the rows already written on.
    pub(super) fn watch_restart(&mut self, process: FaultProcess, died_at_s: f64) {
        let (a, b) = self.recent.as_slices();
        let at_s = back_in_loop_at_s(process, died_at_s, a)
            .or_else(|| back_in_loop_at_s(process, died_at_s, b));
        self.restarts.push(BackInLoop {
            process,
            died_at_s,
            at_s,
        });
    }

    /// When `process`, dead at `died_at_s`, was back in the loop.
    pub(super) fn back_in_loop_at_s(&self, process: FaultProcess, died_at_s: f64) -> Option<f64> {
        self.restarts
            .iter()
            .find(|r| r.process == process && r.died_at_s == died_at_s)
            .and_then(|r| r.at_s)
    }

    /// The first row.
    pub(super) fn first(&self) -> Option<&TimeseriesRow> {
        self.first.as_ref()
    }

    /// The newest row.
    pub(super) fn last(&self) -> Option<&TimeseriesRow> {
        self.recent.back()
    }

    /// The rows the figure is drawn from, in order.
    pub(super) fn plotted(&self) -> &[TimeseriesRow] {
        &self.plot
    }

    /// The nearest-rank p99.9 and the max of the finite estimate ages, as
    /// [`age_p999_and_max`](crate::headroom::age_p999_and_max) gives them
    /// from every row; and how many rows had one.
    pub(super) fn estimate_ages(&self) -> (Option<(f64, f64)>, usize) {
        (self.ages.p999_and_max(), self.ages.count as usize)
    }
}

/// An age, ordered as `f64::total_cmp` orders it, its bits kept.
#[derive(Clone, Copy, PartialEq, Eq)]
struct Age(u64);

impl Age {
    fn key(self) -> i64 {
        let b = self.0 as i64;
        b ^ (((b >> 63) as u64) >> 1) as i64
    }
}

impl PartialOrd for Age {
    fn partial_cmp(&self, other: &Self) -> Option<core::cmp::Ordering> {
        Some(self.cmp(other))
    }
}

impl Ord for Age {
    fn cmp(&self, other: &Self) -> core::cmp::Ordering {
        self.key().cmp(&other.key())
    }
}

/// The largest finite ages, as many as a p99.9 by nearest rank of at most
/// `samples` values needs: a thousandth of them.
struct LargestAges {
    keep: usize,
    count: u64,
    heap: BinaryHeap<Reverse<Age>>,
}

impl LargestAges {
    fn new(samples: u64) -> Self {
        let keep = (samples as f64 * 0.001).ceil() as usize + 2;
        Self {
            keep,
            count: 0,
            heap: BinaryHeap::with_capacity(keep + 1),
        }
    }

    fn push(&mut self, age_ms: f64) {
        if !age_ms.is_finite() {
            return;
        }
        self.count += 1;
        self.heap.push(Reverse(Age(age_ms.to_bits())));
        if self.heap.len() > self.keep {
            self.heap.pop();
        }
    }

    fn p999_and_max(&self) -> Option<(f64, f64)> {
        let n = self.count as usize;
        if n == 0 {
            return None;
        }
        let rank = ((0.999 * n as f64).ceil() as usize).clamp(1, n);
        // The rank-th smallest is the (n − rank + 1)-th largest.
        let from_top = n - rank + 1;
        let mut largest: Vec<Age> = self.heap.iter().map(|r| r.0).collect();
        largest.sort_unstable_by(|a, b| b.cmp(a));
        let p999 = largest.get(from_top - 1)?;
        Some((f64::from_bits(p999.0), f64::from_bits(largest[0].0)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::headroom::age_p999_and_max;

    fn row(k: u64, age_ms: f64, measured: f64) -> TimeseriesRow {
        TimeseriesRow {
            t_s: k as f64 * 1e-3,
            estimate_age_ms: age_ms,
            theta_o_measured: measured,
            ..Default::default()
        }
    }

    /// Ages of a noisy camera: a pseudo-random walk with NaN gaps.
    fn ages(n: u64) -> Vec<f64> {
        let mut x: u64 = 12345;
        (0..n)
            .map(|k| {
                x = x
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                if k % 97 == 0 {
                    f64::NAN
                } else {
                    ((x >> 33) % 50_000) as f64 * 1e-3
                }
            })
            .collect()
    }

    #[test]
    fn the_ages_p999_and_max_are_those_of_every_row() {
        for n in [0, 1, 5, 999, 1000, 1001, 21_000, 123_457] {
            let a = ages(n);
            let mut d = RowDigest::new(n);
            for (k, &age) in a.iter().enumerate() {
                d.push(row(k as u64, age, 0.0));
            }
            let (stats, count) = d.estimate_ages();
            assert_eq!(stats, age_p999_and_max(a.iter().copied()), "n = {n}");
            assert_eq!(count, a.iter().filter(|x| x.is_finite()).count());
        }
    }

    #[test]
    fn the_plot_copy_stays_bounded_and_spans_the_run() {
        let n = 100_000;
        let mut d = RowDigest::new(n);
        for k in 0..n {
            d.push(row(k, 1.0, 0.0));
        }
        let p = d.plotted();
        assert!(
            p.len() <= PLOT_ROWS && p.len() > PLOT_ROWS / 2,
            "{}",
            p.len()
        );
        assert_eq!(p[0].t_s, 0.0);
        let stride = (p[1].t_s - p[0].t_s) * 1e3;
        assert!(p
            .windows(2)
            .all(|w| ((w[1].t_s - w[0].t_s) * 1e3 - stride).abs() < 1e-6));
        assert!(p.last().unwrap().t_s > (n as f64 * 1e-3) - stride * 1e-3 - 1e-9);
        assert_eq!(d.first().unwrap().t_s, 0.0);
        assert_eq!(d.last().unwrap().t_s, (n - 1) as f64 * 1e-3);
        // A short run keeps every row.
        let mut short = RowDigest::new(PLOT_ROWS as u64);
        for k in 0..PLOT_ROWS as u64 {
            short.push(row(k, 1.0, 0.0));
        }
        assert_eq!(short.plotted().len(), PLOT_ROWS);
    }

    #[test]
    fn a_restart_is_back_in_the_loop_at_the_rows_first_estimate() {
        let all: Vec<TimeseriesRow> = (0..3000)
            .map(|k| {
                let estimated = !(1000..1400).contains(&k);
                row(k, 5.0, if estimated { 0.1 } else { f64::NAN })
            })
            .collect();
        let mut d = RowDigest::new(3000);
        for r in &all[..1005] {
            d.push(*r);
        }
        // Noticed after rows past the death were written.
        d.watch_restart(FaultProcess::Controller, 1.001);
        d.watch_restart(FaultProcess::Vision, 0.5);
        for r in &all[1005..] {
            d.push(*r);
        }
        for (p, died) in [
            (FaultProcess::Controller, 1.001),
            (FaultProcess::Vision, 0.5),
        ] {
            assert_eq!(
                d.back_in_loop_at_s(p, died),
                back_in_loop_at_s(p, died, &all),
                "{p:?}"
            );
        }
        assert_eq!(
            d.back_in_loop_at_s(FaultProcess::Controller, 1.001),
            Some(1400.0 * 1e-3)
        );
        assert_eq!(d.back_in_loop_at_s(FaultProcess::Controller, 9.0), None);
    }
}
