//! The critical delay: where a controller stops being stable, found by
//! bisection on the delay (linear theory's prediction of it is
//! `hand_stack::prediction`).

use serde::Serialize;

/// The bisection's state for one controller: every result so far, and
/// from them the bracket [largest stable delay, smallest unstable delay].
///
/// It is a state machine rather than a loop over a closure so that the
/// searches of several controllers can share one pool of workers: each
/// round, every unfinished search proposes its probes
/// ([`next_probes`](Self::next_probes)), they all run at once, and the
/// results come back through [`record`](Self::record).
#[derive(Debug, Clone)]
pub struct Bisection {
    /// Relative width at which the search stops: (hi − lo) ≤ tolerance·hi.
    pub tolerance: f64,
    /// Probes are whole multiples of this, ms. With a camera that captures
    /// every control sample a latency only counts in whole samples, so
    /// finer probes would only repeat runs.
    pub resolution_ms: f64,
    /// The first delay tried when nothing unstable is known yet, ms; the
    /// search then doubles the largest stable delay.
    pub start_ms: f64,
    /// The largest delay the configuration accepts, ms: stable there means
    /// no critical delay in range.
    pub max_ms: f64,
    /// Every result, seeded and run, sorted by delay.
    results: Vec<(f64, bool)>,
    /// Probes this search ran (seeded results are not counted).
    runs: usize,
}

/// What a finished (or abandoned) search found.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct BisectionOutcome {
    /// The smallest delay found not stable, ms (the upper end of the
    /// bracket): the measured critical delay. `None` if every delay up to
    /// `max_ms` was stable.
    pub critical_delay_ms: Option<f64>,
    /// [largest delay found stable below it, critical delay], ms; the true
    /// boundary of the classifier lies in (lo, hi].
    pub bracket_ms: [Option<f64>; 2],
    /// (hi − lo)/hi.
    pub relative_width: Option<f64>,
    /// Whether the bracket is within the tolerance.
    pub converged: bool,
    /// Runs the search made itself (points of the sweep it reused are not
    /// counted).
    pub runs: usize,
    /// Whether some delay above an unstable one was stable: the verdict is
    /// then not monotone in the delay and the bracket is only the lowest
    /// boundary found.
    pub non_monotone: bool,
    /// Every (delay ms, stable) the search knew, seeded and run, by delay.
    pub results: Vec<(f64, bool)>,
}

impl Bisection {
    /// A search to `tolerance` (relative) on probes spaced `resolution_ms`
    /// apart, up to `max_ms`.
    pub fn new(tolerance: f64, resolution_ms: f64, max_ms: f64) -> Self {
        Bisection {
            tolerance,
            resolution_ms,
            start_ms: 100.0,
            max_ms,
            results: Vec::new(),
            runs: 0,
        }
    }

    /// A result known beforehand (a point of the sweep): it narrows the
    /// bracket but is not counted as a run of the search.
    pub fn seed(&mut self, delay_ms: f64, stable: bool) {
        self.insert(delay_ms, stable);
    }

    /// The result of a probe this search proposed.
    pub fn record(&mut self, delay_ms: f64, stable: bool) {
        self.runs += 1;
        self.insert(delay_ms, stable);
    }

    fn insert(&mut self, delay_ms: f64, stable: bool) {
        match self.results.iter_mut().find(|(d, _)| *d == delay_ms) {
            Some(r) => r.1 = stable,
            None => {
                self.results.push((delay_ms, stable));
                self.results.sort_by(|a, b| a.0.total_cmp(&b.0));
            }
        }
    }

    /// The smallest unstable delay known.
    fn unstable(&self) -> Option<f64> {
        self.results.iter().find(|r| !r.1).map(|r| r.0)
    }

    /// The largest stable delay below the smallest unstable one.
    fn stable(&self) -> Option<f64> {
        let hi = self.unstable().unwrap_or(f64::INFINITY);
        self.results
            .iter()
            .filter(|r| r.1 && r.0 < hi)
            .map(|r| r.0)
            .next_back()
    }

    fn round(&self, d: f64) -> f64 {
        (d / self.resolution_ms).round() * self.resolution_ms
    }

    fn known(&self, d: f64) -> bool {
        self.results.iter().any(|r| r.0 == d)
    }

    /// Up to `n` delays to run next (all at once), ms; empty when the
    /// search is finished.
    pub fn next_probes(&self, n: usize) -> Vec<f64> {
        let n = n.max(1);
        let (lo, hi) = (self.stable(), self.unstable());
        match (lo, hi) {
            // Unstable at no delay at all: nothing below to bracket with.
            (_, Some(hi)) if hi <= 0.0 => Vec::new(),
            // A stable lower end first: zero delay.
            (None, _) => vec![0.0],
            // Doubling until something is unstable.
            (Some(lo), None) => {
                if lo >= self.max_ms {
                    return Vec::new();
                }
                let mut probes = Vec::new();
                let mut d = if lo > 0.0 { lo } else { self.start_ms / 2.0 };
                while probes.len() < n && d < self.max_ms {
                    d = self.round(2.0 * d).min(self.max_ms);
                    if !self.known(d) {
                        probes.push(d);
                    }
                }
                probes
            }
            (Some(lo), Some(hi)) => {
                if hi - lo <= self.tolerance * hi || hi - lo <= self.resolution_ms {
                    return Vec::new();
                }
                let mut probes: Vec<f64> = (1..=n)
                    .map(|i| self.round(lo + (hi - lo) * i as f64 / (n + 1) as f64))
                    .filter(|&d| d > lo && d < hi && !self.known(d))
                    .collect();
                probes.dedup();
                probes
            }
        }
    }

    /// Whether the search is over.
    pub fn is_done(&self) -> bool {
        self.next_probes(1).is_empty()
    }

    /// What the search has found so far.
    pub fn outcome(&self) -> BisectionOutcome {
        let (lo, hi) = (self.stable(), self.unstable());
        let relative_width = match (lo, hi) {
            (Some(lo), Some(hi)) if hi > 0.0 => Some((hi - lo) / hi),
            _ => None,
        };
        let hi_or_inf = hi.unwrap_or(f64::INFINITY);
        BisectionOutcome {
            critical_delay_ms: hi,
            bracket_ms: [lo, hi],
            relative_width,
            converged: relative_width.is_some_and(|w| w <= self.tolerance)
                || hi == Some(0.0)
                || matches!((lo, hi), (Some(lo), Some(hi)) if hi - lo <= self.resolution_ms),
            runs: self.runs,
            non_monotone: self.results.iter().any(|r| r.1 && r.0 > hi_or_inf),
            results: self.results.clone(),
        }
    }
}

/// Runs a search to the end against a predicate, `per_round` probes at a
/// time (for tests, and for callers without a pool).
pub fn bisect_with<E>(
    mut search: Bisection,
    per_round: usize,
    mut stable: impl FnMut(f64) -> Result<bool, E>,
) -> Result<BisectionOutcome, E> {
    loop {
        let probes = search.next_probes(per_round);
        if probes.is_empty() {
            return Ok(search.outcome());
        }
        for d in probes {
            let s = stable(d)?;
            search.record(d, s);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn doubling_then_bisection_from_nothing() {
        let out = bisect_with(Bisection::new(0.02, 1.0, 10_000.0), 1, |d| {
            Ok::<_, ()>(d < 777.0)
        })
        .unwrap();
        let c = out.critical_delay_ms.unwrap();
        assert!((777.0..=777.0 * 1.02).contains(&c), "{out:?}");
        assert!(out.converged && !out.non_monotone);
        assert_eq!(out.results[0], (0.0, true));
    }

    #[test]
    fn stable_everywhere_gives_no_critical_delay() {
        let out = bisect_with(Bisection::new(0.02, 1.0, 3000.0), 2, |_| Ok::<_, ()>(true)).unwrap();
        assert_eq!(out.critical_delay_ms, None);
        assert_eq!(out.bracket_ms[0], Some(3000.0));
    }

    #[test]
    fn unstable_at_zero_stops_at_once() {
        let out =
            bisect_with(Bisection::new(0.02, 1.0, 3000.0), 1, |_| Ok::<_, ()>(false)).unwrap();
        assert_eq!(out.critical_delay_ms, Some(0.0));
        assert_eq!(out.runs, 1);
    }

    #[test]
    fn bisection_finds_a_threshold_within_two_percent() {
        for threshold in [37.3, 812.0, 1234.5, 6543.2] {
            for per_round in [1, 3] {
                let mut calls = 0;
                let out = bisect_with(Bisection::new(0.02, 1.0, 10_000.0), per_round, |d| {
                    calls += 1;
                    Ok::<_, ()>(d < threshold)
                })
                .unwrap();
                let c = out.critical_delay_ms.unwrap();
                let [lo, hi] = out.bracket_ms.map(Option::unwrap);
                assert!(lo < threshold && threshold <= hi, "{threshold}: {out:?}");
                assert!(
                    c >= threshold && c <= threshold * 1.02 + 1.0,
                    "{threshold}: {out:?}"
                );
                assert!(out.converged && !out.non_monotone, "{out:?}");
                assert_eq!(out.runs, calls);
                assert!(calls <= 20, "{threshold}/{per_round}: {calls} runs");
            }
        }
    }

    #[test]
    fn bisection_starts_from_known_points_and_reports_non_monotone_ones() {
        let mut b = Bisection::new(0.02, 1.0, 10_000.0);
        b.seed(0.0, true);
        b.seed(1000.0, true);
        b.seed(2000.0, false);
        let out = bisect_with(b, 1, |d| Ok::<_, ()>(d < 1500.0)).unwrap();
        assert!(out.runs <= 6, "{out:?}");
        assert!(
            (1500.0..=1530.0).contains(&out.critical_delay_ms.unwrap()),
            "{out:?}"
        );

        let mut b = Bisection::new(0.02, 1.0, 10_000.0);
        b.seed(0.0, true);
        b.seed(500.0, false);
        b.seed(900.0, true);
        assert!(b.outcome().non_monotone);
    }
}
