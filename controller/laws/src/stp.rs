//! The serial two-phased (STP) controller, Eqs. (8)–(10) as corrected in
//! `docs/model.md#stp-controller`.
//!
//! Stage one (Eq. 8) integrates the orientation error into the index MP
//! set-point θ₁₁^d; stage two (Eqs. 9–10) is a PD law per MP joint. The
//! thumb's set-point θ₂₁^d is fixed (it only squeezes), so the thumb never
//! sees θ_o.

use crate::StpGains;

/// The STP controller's state: the integrator of Eq. (8).
///
/// It holds θ₁₁^d itself rather than ∫e, because the integrator must
/// start at the equilibrium set-point θ₁₁^d(0) of the initial grasp
/// (found with the model, `docs/model.md#initial-grasp`); starting it at
/// zero, as Eq. (8) read literally does, would yank the index by ~40° at
/// t = 0 and lose the grasp.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StpState {
    /// θ₁₁^d, the index MP set-point, rad.
    pub theta11_desired: f64,
}

impl StpState {
    /// The state at the start of a run: the integrator holds the
    /// equilibrium set-point θ₁₁^d(0) supplied by the caller.
    pub fn new(theta11_desired_0: f64) -> Self {
        Self {
            theta11_desired: theta11_desired_0,
        }
    }
}

/// What the STP controller reads in one sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StpInput {
    /// θ_o^d, the desired object orientation at this sample, rad.
    pub theta_o_desired: f64,
    /// θ_o as estimated by vision, rad; `None` holds the integrator for
    /// this sample (see the crate docs for the policy).
    pub theta_o_measured: Option<f64>,
    /// θ₁₁, index MP joint angle, rad.
    pub theta11: f64,
    /// θ̇₁₁, rad/s.
    pub theta11_dot: f64,
    /// θ₂₁, thumb MP joint angle, rad.
    pub theta21: f64,
    /// θ̇₂₁, rad/s.
    pub theta21_dot: f64,
}

/// What the STP controller commands in one sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StpOutput {
    /// u₁₁, torque at the index MP joint, N·m.
    pub u11: f64,
    /// u₂₁, torque at the thumb MP joint, N·m.
    pub u21: f64,
    /// θ₁₁^d used for u₁₁ (after this sample's integrator update), rad.
    pub theta11_desired: f64,
    /// θ₂₁^d used for u₂₁, rad.
    pub theta21_desired: f64,
}

/// One sample of the STP controller.
///
/// Eq. (8), corrected: θ₁₁^d ← θ₁₁^d + sign·K_I·(θ_o^d − θ_o)·dt, forward
/// Euler over the sample; then u₁₁ uses the *updated* θ₁₁^d, so an error
/// acts in the sample it is measured in. With `theta_o_measured == None`
/// the integrator holds and only the PD stage acts.
///
/// Eqs. (9)–(10): u₁₁ = −K_P1(θ₁₁ − θ₁₁^d) − K_D θ̇₁₁ and
/// u₂₁ = −K_P2(θ₂₁ − θ₂₁^d) − K_D θ̇₂₁.
///
/// `dt_s` is the sample period (1 ms in the paper's set-up); it is taken
/// per call so that a real-time caller can pass the period it really had.
/// A non-positive `dt_s` makes no sense and is the caller's to refuse.
pub fn stp_step(
    gains: &StpGains,
    state: &mut StpState,
    theta21_desired: f64,
    input: &StpInput,
    dt_s: f64,
) -> StpOutput {
    // A non-finite estimate is no estimate: integrated, it would poison
    // every later command.
    if let Some(theta_o) = input.theta_o_measured.filter(|t| t.is_finite()) {
        let error = input.theta_o_desired - theta_o;
        state.theta11_desired += gains.integrator_sign * gains.ki * error * dt_s;
    }
    let theta11_desired = state.theta11_desired;
    let u11 = -gains.kp_index * (input.theta11 - theta11_desired) - gains.kd * input.theta11_dot;
    let u21 = -gains.kp_thumb * (input.theta21 - theta21_desired) - gains.kd * input.theta21_dot;
    StpOutput {
        u11,
        u21,
        theta11_desired,
        theta21_desired,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const DT: f64 = 1e-3;

    fn input(theta_o_desired: f64, theta_o: Option<f64>) -> StpInput {
        StpInput {
            theta_o_desired,
            theta_o_measured: theta_o,
            theta11: 0.0,
            theta11_dot: 0.0,
            theta21: 0.0,
            theta21_dot: 0.0,
        }
    }

    #[test]
    fn one_step_increments_the_integrator_by_sign_ki_error_dt() {
        let g = StpGains::default();
        let mut st = StpState::new(-0.7);
        // Error +0.01 rad for one 1 ms sample: −1·0.2·0.01·0.001 = −2e-6 rad.
        let out = stp_step(&g, &mut st, 0.0, &input(0.03, Some(0.02)), DT);
        let expected = -0.7 - 0.2 * (0.03 - 0.02) * 1e-3;
        assert_eq!(st.theta11_desired, expected);
        assert_eq!(out.theta11_desired, expected);
        assert!((st.theta11_desired - (-0.7 - 2e-6)).abs() < 1e-15);

        // The printed sign moves it the other way by the same amount.
        let mut st_printed = StpState::new(-0.7);
        stp_step(
            &StpGains::as_printed(),
            &mut st_printed,
            0.0,
            &input(0.03, Some(0.02)),
            DT,
        );
        assert_eq!(st_printed.theta11_desired - (-0.7), -(expected - (-0.7)));
    }

    #[test]
    fn integrator_rate_over_many_samples_and_zero_error_holds() {
        let g = StpGains::default();
        let mut st = StpState::new(0.1);
        // Constant error 0.05 rad for 1 s = 1000 samples: Δθ₁₁^d = −0.2·0.05·1 = −0.01.
        for _ in 0..1000 {
            stp_step(&g, &mut st, 0.0, &input(0.05, Some(0.0)), DT);
        }
        assert!(
            (st.theta11_desired - (0.1 - 0.01)).abs() < 1e-12,
            "{}",
            st.theta11_desired
        );
        let before = st.theta11_desired;
        stp_step(&g, &mut st, 0.0, &input(0.05, Some(0.05)), DT);
        assert_eq!(st.theta11_desired, before);
    }

    #[test]
    fn missing_measurement_holds_the_integrator_but_pd_still_acts() {
        let g = StpGains::default();
        let mut st = StpState::new(-0.5);
        let mut inp = input(0.1, None);
        inp.theta11 = -0.4;
        inp.theta21_dot = 0.3;
        let out = stp_step(&g, &mut st, -0.6, &inp, DT);
        assert_eq!(st.theta11_desired, -0.5);
        assert_eq!(out.u11, -50.0 * (-0.4 - -0.5));
        assert_eq!(out.u21, -12.0 * (0.0 - -0.6) - 1.0 * 0.3);
    }

    #[test]
    fn torques_are_exactly_eqs_9_and_10_with_the_updated_setpoint() {
        let g = StpGains {
            kp_index: 50.0,
            kp_thumb: 12.0,
            kd: 1.0,
            ki: 0.2,
            integrator_sign: -1.0,
        };
        let mut st = StpState::new(-0.69);
        let inp = StpInput {
            theta_o_desired: 0.05,
            theta_o_measured: Some(0.01),
            theta11: -0.70,
            theta11_dot: 0.3,
            theta21: -0.68,
            theta21_dot: -0.2,
        };
        let theta21_d = -0.66;
        let out = stp_step(&g, &mut st, theta21_d, &inp, DT);
        let th11d = -0.69 + g.integrator_sign * 0.2 * (0.05 - 0.01) * DT;
        assert_eq!(out.theta11_desired, th11d);
        assert_eq!(out.theta21_desired, theta21_d);
        assert_eq!(out.u11, -50.0 * (-0.70 - th11d) - 1.0 * 0.3);
        assert_eq!(out.u21, -12.0 * (-0.68 - theta21_d) - 1.0 * -0.2);
        // Numerically: the index is 0.01 rad behind a set-point that moved
        // by −8e-6, and turning at 0.3 rad/s.
        assert!((out.u11 - (0.5 - 4e-4 - 0.3)).abs() < 1e-12);
        assert!((out.u21 - (0.24 + 0.2)).abs() < 1e-12);
    }

    #[test]
    fn thumb_never_sees_the_orientation() {
        let g = StpGains::default();
        let mut a = StpState::new(0.0);
        let mut b = StpState::new(0.0);
        let oa = stp_step(&g, &mut a, 0.2, &input(0.3, Some(-0.3)), DT);
        let ob = stp_step(&g, &mut b, 0.2, &input(-0.1, None), DT);
        assert_eq!(oa.u21, ob.u21);
        assert_ne!(oa.u11, ob.u11);
    }

    /// A pure-controller check of the sign correction against the smallest
    /// plant with the hand's property: θ_o follows θ₁₁^d through a static
    /// gain G < 0 and a first-order lag (the real, model-based check of
    /// G's sign lives with the plant).
    fn run_lag_plant(gains: &StpGains, seconds: f64) -> f64 {
        const G: f64 = -0.8; // dθ_o/dθ₁₁^d, rad/rad
        const TAU: f64 = 0.05; // s
        let theta11_d0 = -0.7;
        let mut st = StpState::new(theta11_d0);
        let target = 3.0_f64.to_radians();
        let mut theta_o = 0.0;
        let n = (seconds / DT).round() as usize;
        for _ in 0..n {
            let out = stp_step(gains, &mut st, 0.0, &input(target, Some(theta_o)), DT);
            // θ_o relative to the equilibrium at θ₁₁^d(0), where θ_o = 0.
            let static_theta_o = G * (out.theta11_desired - theta11_d0);
            theta_o += (static_theta_o - theta_o) * DT / TAU;
        }
        theta_o - target
    }

    #[test]
    fn corrected_sign_converges_printed_sign_diverges_on_a_negative_gain_plant() {
        // Closed-loop pole ≈ K_I·|G| = 0.16 s⁻¹ → time constant ≈ 6 s; after
        // 60 s the error is e^-10 of the step.
        let corrected = run_lag_plant(&StpGains::default(), 80.0);
        assert!(
            corrected.abs() < 1e-4 * 3.0_f64.to_radians(),
            "corrected error {corrected}"
        );
        let printed = run_lag_plant(&StpGains::as_printed(), 60.0);
        assert!(
            printed.abs() > 100.0 * 3.0_f64.to_radians(),
            "printed error {printed}"
        );
    }
}
