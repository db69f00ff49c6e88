//! The `delay_headroom` section of every run's `summary.json`: how old the
//! estimates the controller used were (p99.9 and max of the
//! `estimate_age_ms` column), against the delay the loop is predicted to
//! stand at the run's latency: a constant one, π/(2K), and any varying
//! one, the worst case of `hand_stack::delay_margins`.

use serde::Serialize;

use crate::report::TimeseriesRow;
use hand_stack::config::StackConfig;
use hand_stack::delay_margins::{
    constant_delay_margin_s, small_gain_jitter_bound_s, worst_case_jitter_bound_s,
};
use hand_stack::prediction::predict;

/// The section.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DelayHeadroom {
    /// Samples whose controller used a fresh estimate.
    pub samples_with_estimate: usize,
    /// The 99.9th percentile (nearest rank) of their estimates' age, ms.
    pub estimate_age_p999_ms: Option<f64>,
    /// The largest age, ms.
    pub estimate_age_max_ms: Option<f64>,
    /// The configured latency L, ms (the run's start; a delay schedule
    /// or an injection may change it later).
    pub latency_ms: f64,
    /// K, s⁻¹; `None` if the model gives no static gain.
    pub loop_gain_per_s: Option<f64>,
    /// π/(2K): a constant delay this long is unstable, ms.
    pub constant_margin_ms: Option<f64>,
    /// L + the largest jitter theory proves safe for every variation of the
    /// delay above L (the larger of the 3/2 theorem's 3/(2K) − L and the
    /// small-gain bound), ms: ages up to it cannot destabilise the linear
    /// loop however they vary. `None` at or beyond the constant margin.
    pub worst_case_margin_ms: Option<f64>,
    /// constant_margin − max age, ms (negative: beyond it).
    pub max_age_headroom_to_constant_ms: Option<f64>,
    /// worst_case_margin − max age, ms.
    pub max_age_headroom_to_worst_case_ms: Option<f64>,
    /// worst_case_margin − p99.9 age, ms.
    pub p999_age_headroom_to_worst_case_ms: Option<f64>,
}

/// The nearest-rank p99.9 and the max of `ages` (NaN ones left out).
pub fn age_p999_and_max(ages: impl IntoIterator<Item = f64>) -> Option<(f64, f64)> {
    let mut v: Vec<f64> = ages.into_iter().filter(|a| a.is_finite()).collect();
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    let rank = ((0.999 * v.len() as f64).ceil() as usize).clamp(1, v.len());
    Some((v[rank - 1], v[v.len() - 1]))
}

/// The section for a run of `cfg` from its rows.
pub fn delay_headroom(cfg: &StackConfig, rows: &[TimeseriesRow]) -> DelayHeadroom {
    let ages = age_p999_and_max(rows.iter().map(|r| r.estimate_age_ms));
    let with_estimate = rows
        .iter()
        .filter(|r| r.estimate_age_ms.is_finite())
        .count();
    delay_headroom_of(cfg, ages, with_estimate)
}

/// The section for a run of `cfg` whose `samples_with_estimate` estimate
/// ages have the p99.9 and max `ages` (of [`age_p999_and_max`]), for a
/// caller that does not keep its rows.
pub fn delay_headroom_of(
    cfg: &StackConfig,
    ages: Option<(f64, f64)>,
    samples_with_estimate: usize,
) -> DelayHeadroom {
    let latency_ms = cfg.vision.resolved().latency_ms;
    let k = predict(cfg, cfg.controller_kind())
        .ok()
        .map(|p| p.loop_gain_per_s);
    let constant = k.map(|k| constant_delay_margin_s(k) * 1e3);
    let worst = k.and_then(|k| {
        let l = latency_ms * 1e-3;
        (l < constant_delay_margin_s(k)).then(|| {
            let j = worst_case_jitter_bound_s(k, l).max(small_gain_jitter_bound_s(k, l));
            (l + j) * 1e3
        })
    });
    let minus = |m: Option<f64>, a: Option<f64>| m.zip(a).map(|(m, a)| m - a);
    let (p999, max) = (ages.map(|a| a.0), ages.map(|a| a.1));
    DelayHeadroom {
        samples_with_estimate,
        estimate_age_p999_ms: p999,
        estimate_age_max_ms: max,
        latency_ms,
        loop_gain_per_s: k,
        constant_margin_ms: constant,
        worst_case_margin_ms: worst,
        max_age_headroom_to_constant_ms: minus(constant, max),
        max_age_headroom_to_worst_case_ms: minus(worst, max),
        p999_age_headroom_to_worst_case_ms: minus(worst, p999),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nearest_rank_p999_and_max() {
        let ages: Vec<f64> = (1..=2000).map(f64::from).collect();
        assert_eq!(age_p999_and_max(ages), Some((1998.0, 2000.0)));
        assert_eq!(age_p999_and_max([f64::NAN, 3.0]), Some((3.0, 3.0)));
        assert_eq!(age_p999_and_max([f64::NAN]), None);
    }

    #[test]
    fn the_margins_at_the_papers_loop() {
        let mut cfg = StackConfig::default();
        cfg.vision.latency_ms = Some(500.0);
        let h = delay_headroom(&cfg, &[]);
        let k = h.loop_gain_per_s.unwrap();
        assert!((h.constant_margin_ms.unwrap() - 500.0 * std::f64::consts::PI / k).abs() < 1e-9);
        // At L = 500 ms the 3/2 theorem's bound is the larger: 3/(2K).
        assert!((h.worst_case_margin_ms.unwrap() - 1500.0 / k).abs() < 1e-9);
        assert_eq!(h.estimate_age_max_ms, None);
        cfg.vision.latency_ms = Some(2000.0);
        assert_eq!(delay_headroom(&cfg, &[]).worst_case_margin_ms, None);
    }
}
