//! How much time-varying delay the loop stands: linear theory for the
//! integrator loop dθ_o/dt = −K·e(t − τ(t)) that
//! [`prediction`](crate::prediction) derives (K from the model's static
//! gain), with a constant latency L and a varying part in [0, J].
//!
//! Three results, from the weakest assumption on τ to the strongest:
//!
//! - **Constant delay** τ ≡ L + J: stable iff K·(L + J) < π/2
//!   ([`constant_delay_margin_s`]). An upper bound on every margin below:
//!   a constant delay is one of the time-varying ones.
//! - **Small gain** (C.-Y. Kao and B. Lincoln, "Simple stability criteria
//!   for systems with time-varying delays", Automatica 40(8):1429–1434,
//!   2004; the "jitter margin" of A. Cervin, B. Lincoln, J. Eker,
//!   K.-E. Årzén and G. Buttazzo, RTCSA 2004): the loop with its nominal
//!   delay L, T_L(s) = K e^{−sL}/(s + K e^{−sL}), stays stable for every
//!   extra delay δ(t) ∈ [0, J] if |T_L(jω)| < 1/(J·ω) for all ω
//!   ([`small_gain_jitter_bound_s`]). For L = 0, T = K/(s + K) and the
//!   bound is 1/K. Sufficient only: the operator bound it rests on holds
//!   for any delay signal, not only the worst for this loop.
//! - **The 3/2 theorem** (A. D. Myshkis, "On solutions of linear
//!   homogeneous differential equations of the first order of stable type
//!   with a retarded argument", Mat. Sbornik 28(70):641–658, 1951; made
//!   uniform and extended to nonlinear right-hand sides by J. A. Yorke,
//!   "Asymptotic stability for one dimensional differential-delay
//!   equations", J. Differential Equations 7:189–202, 1970):
//!   dx/dt = −K x(t − τ(t)) with 0 ≤ τ(t) ≤ r is stable for every such τ
//!   iff K·r ≤ 3/2, and 3/2 is sharp: for K·r > 3/2 some delay makes the
//!   solutions grow. With r = L + J, the largest safe jitter is
//!   3/(2K) − L ([`worst_case_jitter_bound_s`]); it is exact for L = 0.
//!   For L > 0 the delay is also bounded below, which only takes freedom
//!   from the worst case, so the true margin is at or above it (and
//!   below the constant-delay one). The extremal delay holds the last
//!   extreme of the error for as long as its age allows, and uses ages
//!   near the top of the range only, so the bound stays sharp while L is
//!   below about 1/K ([`linear_worst_case_jitter_s`] shows it). Close
//!   to the constant margin it says nothing (3/(2K) < L), while the
//!   small-gain bound, which knows L, still grants a little: the true
//!   worst-case margin is at or above the larger of the two.
//!
//! The measured margins depart from these where the loop is not this
//! linear integrator: the hand's own lags and the static gain falling
//! with θ_o (the constant-delay boundary is measured 1–4 % above π/(2K)),
//! the 1 ms step (a delay counts in whole samples), and a camera's frame
//! period (the delay is quantised to frames and held between them).

use camera_model::{CameraConfig, DelayLine, JitterDistribution};

/// The 3/2 of the 3/2 theorem: K·(L + J) at the worst-case boundary.
pub const WORST_CASE_LOOP_DELAY_PRODUCT: f64 = 1.5;

/// π/(2K): the constant loop delay at which K/s with delay loses
/// stability, s.
pub fn constant_delay_margin_s(loop_gain_per_s: f64) -> f64 {
    std::f64::consts::FRAC_PI_2 / loop_gain_per_s
}

/// 3/(2K) − L (at least 0): the largest jitter J such that every delay in
/// [L, L + J] keeps K/s stable, by the 3/2 theorem (see the module doc), s.
pub fn worst_case_jitter_bound_s(loop_gain_per_s: f64, latency_s: f64) -> f64 {
    (WORST_CASE_LOOP_DELAY_PRODUCT / loop_gain_per_s - latency_s).max(0.0)
}

/// 1/(ω·|T_L(jω)|) for the loop K/s with delay L: the small-gain
/// criterion admits jitters below it at ω, s.
pub fn small_gain_bound_at(loop_gain_per_s: f64, latency_s: f64, omega: f64) -> f64 {
    let k = loop_gain_per_s;
    let phase = omega * latency_s;
    // |T_L| = K/|jω + K e^{−jωL}|.
    let re = k * phase.cos();
    let im = omega - k * phase.sin();
    re.hypot(im) / (k * omega)
}

/// The Kao–Lincoln bound for the loop K/s at nominal delay L: the
/// infimum over ω of 1/(ω·|T_L(jω)|), s; 0 when L is at or beyond the
/// constant margin (the nominal loop is not stable).
///
/// Searched on a logarithmic grid of ω from 10⁻³K to 10⁶K (2000 points
/// per decade), the best point refined by golden section between its
/// neighbours. As ω → ∞ the bound tends to 1/K from above, which the
/// grid's end reaches to a relative 5·10⁻¹³.
pub fn small_gain_jitter_bound_s(loop_gain_per_s: f64, latency_s: f64) -> f64 {
    let k = loop_gain_per_s;
    if latency_s >= constant_delay_margin_s(k) {
        return 0.0;
    }
    let f = |w: f64| small_gain_bound_at(k, latency_s, w);
    let (lo_exp, hi_exp, per_decade) = (-3.0, 6.0, 2000.0);
    let n = ((hi_exp - lo_exp) * per_decade) as usize;
    let omega = |i: usize| k * 10f64.powf(lo_exp + i as f64 / per_decade);
    let best = (0..=n)
        .min_by(|&a, &b| f(omega(a)).total_cmp(&f(omega(b))))
        .expect("a non-empty grid");
    let (mut a, mut b) = (omega(best.saturating_sub(1)), omega((best + 1).min(n)));
    let ratio = (5f64.sqrt() - 1.0) / 2.0;
    for _ in 0..100 {
        let c = b - ratio * (b - a);
        let d = a + ratio * (b - a);
        if f(c) < f(d) {
            b = d;
        } else {
            a = c;
        }
    }
    f((a + b) / 2.0).min(f(omega(best)))
}

/// The linear loop dθ/dt = K·(θ^d − θ̂) run at `period_s` steps (forward
/// Euler) with the estimate θ̂ from the camera model's delay line
/// `camera` (its frame period, latency, jitter and distribution, the
/// adversary included), answering a step of `step_rad` at `step_at_s`:
/// the error θ − θ^d at every step, for `duration_s`.
pub fn linear_loop_errors(
    loop_gain_per_s: f64,
    camera: CameraConfig,
    period_s: f64,
    (step_at_s, step_rad): (f64, f64),
    duration_s: f64,
) -> Vec<f64> {
    let mut line = DelayLine::new(camera);
    let steps = (duration_s / period_s).round() as usize;
    let period_ns = (period_s * 1e9).round() as u64;
    let mut theta = 0.0;
    let mut errors = Vec::with_capacity(steps);
    for k in 0..steps {
        let t_ns = k as u64 * period_ns;
        let reference = if t_ns as f64 * 1e-9 >= step_at_s {
            step_rad
        } else {
            0.0
        };
        errors.push(theta - reference);
        let estimate = line
            .step_with_reference(t_ns, theta, reference)
            .map_or(0.0, |e| e.theta_rad);
        theta += period_s * loop_gain_per_s * (reference - estimate);
    }
    errors
}

/// Whether a linear run's error grows: its peak |e| over the last quarter
/// above that over the quarter before.
pub fn linear_errors_grow(errors: &[f64]) -> bool {
    let n = errors.len();
    let peak = |s: &[f64]| s.iter().fold(0.0f64, |m, e| m.max(e.abs()));
    peak(&errors[3 * n / 4..]) > peak(&errors[n / 2..3 * n / 4])
}

/// The smallest jitter at which the adversary
/// ([`JitterDistribution::Adversarial`]) makes the linear loop K/s grow at
/// latency L, by bisection on whole `period_s` steps up to `max_jitter_s`
/// (`None`: stable there), at a 1 kHz-like camera that exposes a frame
/// every step. Runs of 40 loop time constants 1/K: ≥ six oscillation
/// periods, enough for the growth test.
pub fn linear_worst_case_jitter_s(
    loop_gain_per_s: f64,
    latency_s: f64,
    period_s: f64,
    max_jitter_s: f64,
) -> Option<f64> {
    let duration_s = 40.0 / loop_gain_per_s;
    let grows = |jitter_steps: u64| {
        let period_ns = (period_s * 1e9).round() as u64;
        let camera = CameraConfig {
            frame_period_ns: period_ns,
            latency_ns: (latency_s / period_s).round() as u64 * period_ns,
            jitter_ns: jitter_steps * period_ns,
            jitter_distribution: JitterDistribution::Adversarial,
            ..CameraConfig::default()
        };
        linear_errors_grow(&linear_loop_errors(
            loop_gain_per_s,
            camera,
            period_s,
            (1.0 / loop_gain_per_s, 1.0),
            duration_s,
        ))
    };
    let (mut lo, mut hi) = (0u64, (max_jitter_s / period_s).round() as u64);
    if !grows(hi) {
        return None;
    }
    if grows(lo) {
        return Some(0.0);
    }
    while hi - lo > 1 {
        let mid = (lo + hi) / 2;
        if grows(mid) {
            hi = mid;
        } else {
            lo = mid;
        }
    }
    Some(hi as f64 * period_s)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_small_gain_bound_of_k_over_s_is_one_over_k() {
        for k in [0.5, 1.068, 10.0] {
            let b = small_gain_jitter_bound_s(k, 0.0);
            assert!((b - 1.0 / k).abs() < 1e-9 / k, "K = {k}: {b}");
        }
    }

    #[test]
    fn the_small_gain_bound_shrinks_with_latency_and_vanishes_at_the_constant_margin() {
        let k = 2.0;
        let margin = constant_delay_margin_s(k);
        assert!((margin - std::f64::consts::PI / 4.0).abs() < 1e-15);
        let mut last = small_gain_jitter_bound_s(k, 0.0);
        for l in [0.1, 0.3, 0.5, 0.7, 0.78] {
            let b = small_gain_jitter_bound_s(k, l);
            assert!(b < last, "L = {l}: {b} not below {last}");
            // Never beyond the constant delay L + J at the margin.
            assert!(b < margin - l, "L = {l}");
            // Inside the 3/2 theorem's bound while that is sharp (small
            // L); near the constant margin the theorem, blind to the lower
            // bound L, gives less than the small-gain bound does.
            if l <= 0.5 / k {
                assert!(b <= worst_case_jitter_bound_s(k, l), "L = {l}");
            }
            last = b;
        }
        assert!(last < 0.02, "{last}");
        assert!(last > worst_case_jitter_bound_s(k, 0.78), "{last}");
        assert_eq!(small_gain_jitter_bound_s(k, margin), 0.0);
    }

    #[test]
    fn the_worst_case_bound_is_three_halves_over_k_less_the_latency() {
        assert!((worst_case_jitter_bound_s(1.0, 0.0) - 1.5).abs() < 1e-15);
        assert!((worst_case_jitter_bound_s(2.0, 0.25) - 0.5).abs() < 1e-15);
        assert_eq!(worst_case_jitter_bound_s(1.0, 2.0), 0.0);
    }

    #[test]
    fn a_constant_delay_below_the_margin_decays_and_above_it_grows() {
        let k = 10.0;
        let at = |latency_ms: u64| {
            let camera = CameraConfig {
                latency_ns: latency_ms * 1_000_000,
                ..CameraConfig::default()
            };
            linear_errors_grow(&linear_loop_errors(k, camera, 1e-3, (0.1, 1.0), 4.0))
        };
        // π/(2K) = 157.08 ms; the 1 ms Euler step shifts it by ~dt/2.
        assert!(!at(154));
        assert!(at(160));
    }

    #[test]
    fn the_adversary_reaches_the_three_halves_bound_on_the_linear_loop() {
        let k = 10.0;
        // At L = 0 the theorem is sharp: 3/(2K) = 150 ms.
        let j0 = linear_worst_case_jitter_s(k, 0.0, 1e-3, 0.3).unwrap();
        assert!((j0 - 0.150).abs() <= 0.004, "L = 0: {j0}");
        // With L = 0.5/K the extremal delay still needs no age below L.
        let j50 = linear_worst_case_jitter_s(k, 0.05, 1e-3, 0.3).unwrap();
        assert!((j50 - 0.100).abs() <= 0.004, "L = 50 ms: {j50}");
        // Both below the constant margin less L, as they must be.
        assert!(j0 < constant_delay_margin_s(k));
        assert!(j50 < constant_delay_margin_s(k) - 0.05);
    }
}
