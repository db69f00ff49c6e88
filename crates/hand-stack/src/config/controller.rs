//! `[controller]`: which of the paper's controllers runs, its gains, and
//! the desired trajectory (`[controller.trajectory]`), with their
//! translation into the SI types of `control_laws`.

use std::fmt;

use control_laws::{IntegralGains, StpGains, Trajectory};
use serde::{Deserialize, Serialize};

use crate::config::check::{range, range_each, ranges, sign, ConfigError, RangeRow};

/// Which of the paper's controllers closes the loop.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ControllerKind {
    /// STP control, Eqs. (8)–(10): joint PD with an integrating set-point.
    #[default]
    Stp,
    /// Encoderless integral control, Eq. (12): vision only.
    Integral,
}

impl ControllerKind {
    /// The name used in the file and in reports.
    pub fn as_str(self) -> &'static str {
        match self {
            ControllerKind::Stp => "stp",
            ControllerKind::Integral => "integral",
        }
    }
}

impl fmt::Display for ControllerKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// `[controller]`: gains and the desired trajectory.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ControllerConfig {
    /// Which controller runs.
    pub kind: ControllerKind,
    /// K_P1, index MP stiffness, N·m/rad.
    pub kp_index_nm_per_rad: f64,
    /// K_P2, thumb MP stiffness, N·m/rad.
    pub kp_thumb_nm_per_rad: f64,
    /// K_D, joint damping, N·m·s/rad.
    pub kd_nms_per_rad: f64,
    /// K_I of Eq. (8), per second (Table II's 0.0002 is per 1 ms sample).
    pub ki_stp_per_s: f64,
    /// Sign of the STP integrator, −1 or +1 (−1 stabilises this hand; the
    /// paper prints +1).
    pub stp_integrator_sign: f64,
    /// K_I of Eq. (12), N·m/(rad·s). 0.6 gives the loop gain
    /// K_I·|dθ_o/dX| ≈ 1.1 s⁻¹ of the STP loop (0.2 s⁻¹ × 5.34), so that the
    /// two controllers are compared at the same bandwidth.
    pub ki_integral_nm_per_rad_s: f64,
    /// Overall sign of the integral term of Eq. (12), −1 or +1. As printed
    /// (+1) it diverges on this model with the MP spring: the static gain
    /// dθ_o/dX is −1.86 rad/(N·m), so −1 is the stabilising sign.
    pub integral_sign: f64,
    /// Thumb set-point above its Table II angle, θ₂₁^d = θ₂₁(0) + squeeze,
    /// degrees: this is what squeezes the object.
    pub thumb_squeeze_deg: f64,
    /// θ_o^d(t).
    pub trajectory: TrajectoryConfig,
    /// An estimate older than this holds the integrator (the PD stage runs
    /// on), ms. Absent: the camera's own bound, which follows its timing in
    /// force (latency, jitter, three frame periods and 10 ms: always above
    /// the latency).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub max_estimate_age_ms: Option<f64>,
}

impl Default for ControllerConfig {
    fn default() -> Self {
        let g = StpGains::default();
        Self {
            kind: ControllerKind::Stp,
            kp_index_nm_per_rad: g.kp_index,
            kp_thumb_nm_per_rad: g.kp_thumb,
            kd_nms_per_rad: g.kd,
            ki_stp_per_s: g.ki,
            stp_integrator_sign: g.integrator_sign,
            ki_integral_nm_per_rad_s: 0.6,
            integral_sign: -1.0,
            thumb_squeeze_deg: 2.0,
            trajectory: TrajectoryConfig::default(),
            max_estimate_age_ms: None,
        }
    }
}

/// `[controller.trajectory]`: the desired orientation, tagged by `kind`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase")]
pub enum TrajectoryConfig {
    /// Piecewise-constant levels (the paper's Fig. 3).
    Staircase(StaircaseConfig),
    /// A ramp from one angle to another at a constant rate.
    Ramp(RampConfig),
    /// A sinusoid about an offset.
    Sine(SineConfig),
}

impl Default for TrajectoryConfig {
    fn default() -> Self {
        TrajectoryConfig::Staircase(StaircaseConfig::default())
    }
}

/// `kind = "staircase"`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct StaircaseConfig {
    /// The levels in order; the first is held from the start, degrees.
    pub levels_deg: Vec<f64>,
    /// Time of the first step, s.
    pub first_step_s: f64,
    /// Time between steps, s.
    pub step_period_s: f64,
}

impl Default for StaircaseConfig {
    fn default() -> Self {
        Self {
            levels_deg: vec![0.0, 3.0, 6.0, 2.0, -3.0],
            first_step_s: 1.0,
            step_period_s: 5.0,
        }
    }
}

/// `kind = "ramp"`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RampConfig {
    /// Held until `start_s`, degrees.
    pub start_deg: f64,
    /// Reached and then held, degrees.
    pub end_deg: f64,
    /// When the ramp begins, s.
    pub start_s: f64,
    /// Speed towards `end_deg`, degrees per second (positive).
    pub rate_deg_per_s: f64,
}

impl Default for RampConfig {
    fn default() -> Self {
        Self {
            start_deg: 0.0,
            end_deg: 3.0,
            start_s: 1.0,
            rate_deg_per_s: 1.0,
        }
    }
}

/// `kind = "sine"`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SineConfig {
    /// Centre of the oscillation, and the value before `start_s`, degrees.
    pub offset_deg: f64,
    /// Amplitude, degrees.
    pub amplitude_deg: f64,
    /// Frequency, Hz.
    pub frequency_hz: f64,
    /// When the oscillation begins, s.
    pub start_s: f64,
}

impl Default for SineConfig {
    fn default() -> Self {
        Self {
            offset_deg: 0.0,
            amplitude_deg: 3.0,
            frequency_hz: 0.1,
            start_s: 1.0,
        }
    }
}

impl ControllerConfig {
    /// Checks the gains, then the trajectory, which is sampled every
    /// `control_period_ms` (the plant's).
    pub fn validate(&self, control_period_ms: f64) -> Result<(), ConfigError> {
        let c = self;
        #[rustfmt::skip]
        let gains: &[RangeRow] = &[
            ("controller.kp_index_nm_per_rad", c.kp_index_nm_per_rad, 0.0, 10_000.0, "N·m/rad"),
            ("controller.kp_thumb_nm_per_rad", c.kp_thumb_nm_per_rad, 0.0, 10_000.0, "N·m/rad"),
            ("controller.kd_nms_per_rad", c.kd_nms_per_rad, 0.0, 1000.0, "N·m·s/rad"),
            ("controller.ki_stp_per_s", c.ki_stp_per_s, 0.0, 1000.0, "1/s"),
        ];
        ranges(gains)?;
        sign("controller.stp_integrator_sign", c.stp_integrator_sign)?;
        range(
            "controller.ki_integral_nm_per_rad_s",
            c.ki_integral_nm_per_rad_s,
            0.0,
            1000.0,
            "N·m/(rad·s)",
        )?;
        sign("controller.integral_sign", c.integral_sign)?;
        range(
            "controller.thumb_squeeze_deg",
            c.thumb_squeeze_deg,
            0.0,
            20.0,
            "degrees",
        )?;
        if let Some(age) = c.max_estimate_age_ms {
            range(
                "controller.max_estimate_age_ms",
                age,
                control_period_ms,
                600_000.0,
                "ms, at least one control period",
            )?;
        }
        c.trajectory.validate(control_period_ms)
    }

    /// STP gains in SI.
    pub fn stp_gains(&self) -> StpGains {
        StpGains {
            kp_index: self.kp_index_nm_per_rad,
            kp_thumb: self.kp_thumb_nm_per_rad,
            kd: self.kd_nms_per_rad,
            ki: self.ki_stp_per_s,
            integrator_sign: self.stp_integrator_sign,
        }
    }

    /// Integral-controller gains in SI.
    pub fn integral_gains(&self) -> IntegralGains {
        IntegralGains {
            ki: self.ki_integral_nm_per_rad_s,
            sign: self.integral_sign,
        }
    }
}

impl TrajectoryConfig {
    /// Checks the fields of the trajectory's kind; a sine must stay below
    /// the Nyquist limit of a `control_period_ms` sample.
    pub fn validate(&self, control_period_ms: f64) -> Result<(), ConfigError> {
        match self {
            TrajectoryConfig::Staircase(s) => {
                if s.levels_deg.is_empty() {
                    return Err(ConfigError::invalid(
                        "controller.trajectory.levels_deg",
                        "[]",
                        "is empty",
                        "at least one level, each -90 to 90 (degrees)",
                    ));
                }
                range_each(
                    "controller.trajectory.levels_deg",
                    &s.levels_deg,
                    -90.0,
                    90.0,
                    "degrees",
                )?;
                #[rustfmt::skip]
                let times: &[RangeRow] = &[
                    ("controller.trajectory.first_step_s", s.first_step_s, 0.0, 1e6, "s"),
                    ("controller.trajectory.step_period_s", s.step_period_s, 1e-3, 1e6, "s"),
                ];
                ranges(times)
            }
            TrajectoryConfig::Ramp(r) => {
                #[rustfmt::skip]
                let ramp: &[RangeRow] = &[
                    ("controller.trajectory.start_deg", r.start_deg, -90.0, 90.0, "degrees"),
                    ("controller.trajectory.end_deg", r.end_deg, -90.0, 90.0, "degrees"),
                    ("controller.trajectory.start_s", r.start_s, 0.0, 1e6, "s"),
                    ("controller.trajectory.rate_deg_per_s", r.rate_deg_per_s, 1e-6, 1e4, "degrees/s"),
                ];
                ranges(ramp)
            }
            TrajectoryConfig::Sine(s) => {
                // Above the control sample rate's Nyquist limit the loop
                // would see an alias, not the sine that was asked for.
                let nyquist = 500.0 / control_period_ms;
                #[rustfmt::skip]
                let sine: &[RangeRow] = &[
                    ("controller.trajectory.offset_deg", s.offset_deg, -90.0, 90.0, "degrees"),
                    ("controller.trajectory.amplitude_deg", s.amplitude_deg, 0.0, 90.0, "degrees"),
                    ("controller.trajectory.frequency_hz", s.frequency_hz, 0.0, nyquist, "Hz"),
                    ("controller.trajectory.start_s", s.start_s, 0.0, 1e6, "s"),
                ];
                ranges(sine)
            }
        }
    }

    /// θ_o^d(t) in radians.
    pub fn to_trajectory(&self) -> Trajectory {
        match self {
            TrajectoryConfig::Staircase(s) => Trajectory::Staircase {
                levels_rad: s.levels_deg.iter().map(|l| l.to_radians()).collect(),
                first_step_s: s.first_step_s,
                step_period_s: s.step_period_s,
            },
            TrajectoryConfig::Ramp(r) => Trajectory::Ramp {
                start_rad: r.start_deg.to_radians(),
                end_rad: r.end_deg.to_radians(),
                start_s: r.start_s,
                rate_rad_per_s: r.rate_deg_per_s.to_radians(),
            },
            TrajectoryConfig::Sine(s) => Trajectory::Sine {
                offset_rad: s.offset_deg.to_radians(),
                amplitude_rad: s.amplitude_deg.to_radians(),
                frequency_hz: s.frequency_hz,
                start_s: s.start_s,
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_sine_above_the_nyquist_limit_of_the_period_is_refused() {
        let sine = TrajectoryConfig::Sine(SineConfig {
            frequency_hz: 300.0,
            ..SineConfig::default()
        });
        sine.validate(1.0).unwrap();
        assert_eq!(
            sine.validate(2.0).unwrap_err().to_string(),
            "invalid configuration: controller.trajectory.frequency_hz = 300 is out of range; accepted: 0 to 250 (Hz)"
        );
        let c = ControllerConfig {
            kd_nms_per_rad: -1.0,
            trajectory: sine,
            ..ControllerConfig::default()
        };
        assert_eq!(
            c.validate(2.0).unwrap_err().field(),
            Some("controller.kd_nms_per_rad")
        );
    }
}
