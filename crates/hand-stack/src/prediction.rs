//! The loop's linear theory: its gain K from the model's static gain at
//! the grasp and the controller's K_I, and the vision delay at which it is
//! predicted to lose stability, π/(2K). The sweep compares its measured
//! boundary with it; vision refuses live delays beyond it.

use hand_model::{integral_static_gain, stp_static_gain, GraspError, GraspSetpoints};
use serde::Serialize;

use crate::closed_loop::StartPoint;
use crate::config::{ControllerKind, JitterDistribution, StackConfig, MAX_LATENCY_MS};

/// Linear theory for one controller at the configured grasp.
///
/// Both controllers integrate the vision error: dX/dt = K_I (θ_o^d − θ_o),
/// where X is θ₁₁^d (STP) or the integral torque (Eq. 12), and the hand
/// answers X with θ_o = G·X at low frequency, G being the static gain of
/// the model at the grasp. With the estimate delayed by τ the loop is
/// dθ_o/dt = −K θ_o(t − τ) + …, K = K_I·|G|, whose characteristic equation
/// s + K e^{−sτ} = 0 has its roots cross the imaginary axis at s = ±jK
/// when Kτ = π/2: instability from τ = π/(2K), oscillating with the period
/// 2π/K = 4τ. The hand's own dynamics bend this a little: the static gain
/// falls with θ_o, and the sweep measures the boundary 1–4 % above.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LoopPrediction {
    /// `stp` or `integral`.
    pub controller: String,
    /// G: dθ_o/dθ₁₁^d (STP, rad/rad) or dθ_o/dX (integral, rad/(N·m)),
    /// from the plant model at the grasp.
    pub static_gain: f64,
    /// Its unit.
    pub static_gain_unit: String,
    /// K_I of the configuration.
    pub ki: f64,
    /// Its unit.
    pub ki_unit: String,
    /// K = K_I·|G|, s⁻¹.
    pub loop_gain_per_s: f64,
    /// π/(2K): the total loop delay at which linear theory puts the
    /// boundary, ms.
    pub critical_delay_ms: f64,
    /// What the camera adds on average to the configured latency, ms: half
    /// of (frame period − control period) for the sample-and-hold of a
    /// camera slower than the loop (0 with the default 1 kHz camera, which
    /// captures every control sample, so the delay is exactly the latency),
    /// plus the mean of the jitter.
    pub camera_extra_delay_ms: f64,
    /// The latency setting at which theory predicts the boundary:
    /// `critical_delay_ms − camera_extra_delay_ms`, ms. This is what the
    /// measured critical delay (a latency setting) is compared with.
    pub critical_latency_ms: f64,
    /// 2π/K, the period of the oscillation at the boundary, s.
    pub oscillation_period_s: f64,
}

/// [`LoopPrediction`] for `kind` on `cfg` (whose camera and gains count;
/// its controller kind is replaced by `kind`).
pub fn predict(cfg: &StackConfig, kind: ControllerKind) -> Result<LoopPrediction, GraspError> {
    let mut cfg = cfg.clone();
    cfg.controller.kind = kind;
    let start = StartPoint::new(&cfg)?;
    let (gain, gain_unit, ki, ki_unit) = match kind {
        ControllerKind::Stp => {
            let g = cfg.stp_gains();
            let sp = GraspSetpoints {
                kp_index: g.kp_index,
                kp_thumb: g.kp_thumb,
                thumb_squeeze: cfg.thumb_squeeze_rad(),
            };
            (
                stp_static_gain(&start.hand, &sp, &start.grasp)?,
                "rad/rad (dθ_o/dθ11^d)",
                g.ki,
                "1/s",
            )
        }
        ControllerKind::Integral => (
            integral_static_gain(&start.hand, &start.grasp)?,
            "rad/(N·m) (dθ_o/dX)",
            cfg.integral_gains().ki,
            "N·m/(rad·s)",
        ),
    };
    let k = ki.abs() * gain.abs();
    let critical_delay_ms = std::f64::consts::FRAC_PI_2 / k * 1e3;
    let extra = camera_extra_delay_ms(&cfg);
    Ok(LoopPrediction {
        controller: kind.as_str().to_string(),
        static_gain: gain,
        static_gain_unit: gain_unit.to_string(),
        ki,
        ki_unit: ki_unit.to_string(),
        loop_gain_per_s: k,
        critical_delay_ms,
        camera_extra_delay_ms: extra,
        critical_latency_ms: critical_delay_ms - extra,
        oscillation_period_s: std::f64::consts::TAU / k,
    })
}

/// The camera's mean delay beyond its latency setting, ms (see
/// [`LoopPrediction::camera_extra_delay_ms`]).
pub fn camera_extra_delay_ms(cfg: &StackConfig) -> f64 {
    let v = cfg.vision.resolved();
    let frame_ms = 1e3 / v.frame_rate_hz;
    let control_ms = cfg.plant.control_period_ms;
    let hold = ((frame_ms - control_ms) / 2.0).max(0.0);
    let jitter_mean = match v.jitter_distribution {
        // The adversary's delays lie anywhere in [latency, latency +
        // jitter]; the middle, as for the uniform camera.
        JitterDistribution::Uniform | JitterDistribution::Adversarial => v.jitter_ms / 2.0,
        JitterDistribution::Normal => v.jitter_ms * (2.0 / std::f64::consts::PI).sqrt(),
        JitterDistribution::Exponential => v.jitter_ms,
    };
    hold + jitter_mean
}

/// What a live delay change may ask for: (the largest latency accepted,
/// ms; the latency at which the loop is predicted to lose stability, ms).
/// The limit is `[vision] max_inject_delay_ms`, by default the prediction
/// (the whole accepted range if the model gives none).
pub fn live_latency_limit(cfg: &StackConfig) -> (f64, f64) {
    let predicted = predict(cfg, cfg.controller_kind()).map_or(f64::NAN, |p| p.critical_latency_ms);
    let limit = cfg
        .vision
        .max_inject_delay_ms
        .unwrap_or(if predicted.is_finite() {
            predicted
        } else {
            MAX_LATENCY_MS
        });
    (limit, predicted)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_papers_loops_are_predicted_to_stand_about_1_5_s() {
        let cfg = StackConfig::default();
        let stp = predict(&cfg, ControllerKind::Stp).unwrap();
        assert!((stp.static_gain - -5.339).abs() < 1e-3, "{stp:?}");
        assert!((stp.critical_delay_ms - 1471.0).abs() < 1.0, "{stp:?}");
        assert_eq!(stp.camera_extra_delay_ms, 0.0);
        let integral = predict(&cfg, ControllerKind::Integral).unwrap();
        assert!(
            (integral.critical_delay_ms - 1406.0).abs() < 1.0,
            "{integral:?}"
        );
        assert!((stp.oscillation_period_s - 4.0 * stp.critical_delay_ms * 1e-3).abs() < 1e-9);
    }

    #[test]
    fn the_live_limit_is_the_prediction_unless_configured() {
        let mut cfg = StackConfig::default();
        let (limit, predicted) = live_latency_limit(&cfg);
        assert_eq!(limit, predicted);
        assert!((predicted - 1471.0).abs() < 1.0, "{predicted}");
        cfg.vision.max_inject_delay_ms = Some(300.0);
        assert_eq!(live_latency_limit(&cfg), (300.0, predicted));
    }

    #[test]
    fn a_slow_camera_adds_half_its_frame_and_its_mean_jitter() {
        let mut cfg = StackConfig::default();
        cfg.vision.frame_rate_hz = Some(30.0);
        cfg.vision.jitter_ms = Some(4.0);
        let extra = camera_extra_delay_ms(&cfg);
        assert!(
            (extra - ((1000.0 / 30.0 - 1.0) / 2.0 + 2.0)).abs() < 1e-12,
            "{extra}"
        );
    }
}
