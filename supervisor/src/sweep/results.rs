//! The rows of the jitter and cost studies: computed by
//! [`super::jitter`] and [`super::cost`], drawn by [`super::plot`], which
//! so depends on them and not on the studies.

use serde::Serialize;

/// One latency's margins, measured and predicted: a row of `jitter.csv`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct JitterPoint {
    /// The constant latency L, ms.
    pub latency_ms: f64,
    /// The largest J found stable with i.i.d. uniform delays in [L, L + J]
    /// for every seed, ms ([`super::jitter::JITTER_CAP_MS`] if `iid_capped`).
    pub iid_uniform_jitter_ms: f64,
    /// Stable up to the cap for every seed.
    pub iid_capped: bool,
    /// The smallest J the adversary destabilised, ms; `None`: stable up to
    /// the cap.
    pub worst_case_jitter_ms: Option<f64>,
    /// Kao–Lincoln: every delay in [L, L + J] is stable below it, ms.
    pub small_gain_bound_ms: f64,
    /// The 3/2 theorem: 3/(2K) − L, ms.
    pub predicted_worst_case_jitter_ms: f64,
    /// π/(2K) − L: a constant delay of L + J is unstable beyond it, ms.
    pub constant_margin_jitter_ms: f64,
    /// The same adversary on the linear loop K/s (a frame every control
    /// period): the smallest J it destabilises, ms; `None`: none up to the
    /// cap.
    pub linear_adversary_jitter_ms: Option<f64>,
    /// Every i.i.d. search's bracket, per seed: [largest stable, smallest
    /// unstable], ms.
    pub iid_brackets_ms: Vec<[Option<f64>; 2]>,
    /// The adversary's bracket, ms.
    pub worst_case_bracket_ms: [Option<f64>; 2],
}

/// One controller's entry of `jitter.json`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct JitterController {
    /// `stp` or `integral`.
    pub controller: String,
    /// K, s⁻¹.
    pub loop_gain_per_s: f64,
    /// The smallest constant latency found unstable, ms.
    pub constant_critical_delay_ms: Option<f64>,
    /// π/(2K) less what the camera adds, ms.
    pub predicted_critical_delay_ms: f64,
    /// By latency.
    pub points: Vec<JitterPoint>,
}

/// One (controller, latency, jitter): a row of `cost.csv`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CostPoint {
    /// `stp` or `integral`.
    pub controller: String,
    /// The camera's frame rate, Hz.
    pub frame_rate_hz: f64,
    /// Latency, ms.
    pub latency_ms: f64,
    /// Jitter (the base configuration's distribution), ms.
    pub jitter_ms: f64,
    /// Mean of e² over the run's samples from the step on, deg².
    pub measured_mse_deg2: Option<f64>,
    /// The same of the linear loop with the same camera, deg².
    pub linear_mse_deg2: Option<f64>,
    /// linear / measured.
    pub linear_to_measured: Option<f64>,
    /// The run's stability verdict.
    pub stable: bool,
}
