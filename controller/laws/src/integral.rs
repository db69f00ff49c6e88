//! The encoderless integral controller, Eq. (12).
//!
//! u_i2 = s·(−(−1)^i)·K_I ∫(θ_o^d − θ_o) dt + τ_i2 at the index PIP (θ₁₂)
//! and thumb IP (θ₂₂) joints. The integral term pushes the two fingers in
//! opposite directions by the same amount, so it rolls the object without
//! changing the squeeze to first order; the bias torques τ_i2 hold the
//! grasp. It reads no joint angle at all: only the vision estimate of θ_o,
//! which is the point of the paper's experiment.

use crate::IntegralGains;

/// The integral controller's state.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct IntegralState {
    /// ∫(θ_o^d − θ_o) dt, rad·s. Starts at 0: at the start the bias torques
    /// alone hold the initial grasp, so the integral term must be zero.
    pub integral: f64,
}

/// What the integral controller commands in one sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IntegralOutput {
    /// u₁₂, torque at the index PIP joint, N·m.
    pub u12: f64,
    /// u₂₂, torque at the thumb IP joint, N·m.
    pub u22: f64,
}

/// One sample of the integral controller, Eq. (12).
///
/// The integral advances by forward Euler, ∫e ← ∫e + (θ_o^d − θ_o)·dt,
/// and the torques use the value after the update (as in the STP
/// controller). With `theta_o_measured == None` the integral holds and the
/// output is the previous one. Then u₁₂ = +s·K_I∫e + τ₁₂ and
/// u₂₂ = −s·K_I∫e + τ₂₂, with `bias = [τ₁₂, τ₂₂]`.
pub fn integral_step(
    gains: &IntegralGains,
    state: &mut IntegralState,
    bias: [f64; 2],
    theta_o_desired: f64,
    theta_o_measured: Option<f64>,
    dt_s: f64,
) -> IntegralOutput {
    // A non-finite estimate is no estimate: integrated, it would poison
    // every later command.
    if let Some(theta_o) = theta_o_measured.filter(|t| t.is_finite()) {
        state.integral += (theta_o_desired - theta_o) * dt_s;
    }
    let term = gains.sign * gains.ki * state.integral;
    IntegralOutput {
        u12: term + bias[0],
        u22: -term + bias[1],
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const DT: f64 = 1e-3;

    #[test]
    fn starts_at_the_bias_torques() {
        let g = IntegralGains { ki: 3.0, sign: 1.0 };
        let mut st = IntegralState::default();
        let out = integral_step(&g, &mut st, [0.12, -0.05], 0.0, Some(0.0), DT);
        assert_eq!(
            out,
            IntegralOutput {
                u12: 0.12,
                u22: -0.05
            }
        );
        assert_eq!(st.integral, 0.0);
    }

    #[test]
    fn exact_values_after_one_and_two_samples() {
        let g = IntegralGains { ki: 2.5, sign: 1.0 };
        let mut st = IntegralState::default();
        let bias = [0.1, 0.2];
        let o1 = integral_step(&g, &mut st, bias, 0.04, Some(0.01), DT);
        let i1 = 0.03 * DT;
        assert_eq!(st.integral, i1);
        assert_eq!(o1.u12, 2.5 * i1 + 0.1);
        assert_eq!(o1.u22, -(2.5 * i1) + 0.2);
        let o2 = integral_step(&g, &mut st, bias, 0.04, Some(0.05), DT);
        let i2 = i1 + -0.01 * DT;
        assert_eq!(st.integral, i2);
        assert_eq!(o2.u12, 2.5 * i2 + 0.1);
        assert_eq!(o2.u22, -(2.5 * i2) + 0.2);
        assert!((o2.u12 - (0.1 + 2.5 * 0.02e-3)).abs() < 1e-15);
    }

    #[test]
    fn fingers_move_in_opposite_directions_by_the_same_amount() {
        for sign in [1.0, -1.0] {
            let g = IntegralGains { ki: 4.0, sign };
            let bias = [0.3, 0.7];
            let mut st = IntegralState::default();
            let mut last = integral_step(&g, &mut st, bias, 0.0, Some(0.0), DT);
            for k in 0..200 {
                let err = 0.02 * (f64::from(k) * 0.1).sin();
                let out = integral_step(&g, &mut st, bias, err, Some(0.0), DT);
                let d12 = out.u12 - last.u12;
                let d22 = out.u22 - last.u22;
                assert!((d12 + d22).abs() < 1e-15, "sample {k}: {d12} vs {d22}");
                // The sum of the two torques never leaves the bias sum.
                assert!((out.u12 + out.u22 - 1.0).abs() < 1e-15);
                // Eq. (12)'s sign structure: with s = +1 a positive error
                // raises u12 and lowers u22.
                if err > 0.0 {
                    assert_eq!(d12 > 0.0, sign > 0.0);
                }
                last = out;
            }
        }
    }

    #[test]
    fn missing_measurement_holds() {
        let g = IntegralGains {
            ki: 1.0,
            sign: -1.0,
        };
        let mut st = IntegralState { integral: 0.5 };
        let out = integral_step(&g, &mut st, [0.0, 0.0], 1.0, None, DT);
        assert_eq!(st.integral, 0.5);
        assert_eq!(
            out,
            IntegralOutput {
                u12: -0.5,
                u22: 0.5
            }
        );
    }

    #[test]
    fn a_non_finite_estimate_holds_the_integral() {
        let g = IntegralGains { ki: 1.5, sign: 1.0 };
        let mut st = IntegralState::default();
        let before = integral_step(&g, &mut st, [0.1, 0.1], 0.01, Some(0.0), DT);
        let held = integral_step(&g, &mut st, [0.1, 0.1], 0.01, Some(f64::NAN), DT);
        assert_eq!(held, before);
        let after = integral_step(&g, &mut st, [0.1, 0.1], 0.01, Some(0.0), DT);
        assert!(after.u12.is_finite() && after.u12 > before.u12, "{after:?}");
    }
}
