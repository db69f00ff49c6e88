//! The paper's controllers as step functions over explicit state.
//!
//! Everything here is SI (rad, s, N·m) and pure: no clock, no I/O, no
//! allocation per step. The state of each controller is a plain value the
//! caller owns, so that the same code runs inside the single-process
//! `simulate` loop, in the lockstep controller process and in real time,
//! and so that a run can be checkpointed or replayed bit for bit.
//!
//! - [`Trajectory`] — the desired object orientation θ_o^d(t).
//! - [`stp_step`] — the STP controller, Eqs. (8)–(10) with the corrections
//!   of `docs/model.md#stp-controller` (integrator sign, K_I per second, start
//!   at θ₁₁^d(0)).
//! - [`integral_step`] — the encoderless integral controller, Eq. (12).
//!
//! # Missing measurements
//!
//! Both controllers take the measured orientation as `Option<f64>`. `None`
//! means "no estimate for this sample": the integrator then holds (the
//! error is taken as zero for this sample) while everything else, the PD
//! stage of the STP controller included, keeps running. What counts as
//! "no estimate" is the caller's policy, not the controller's: the
//! recommended one is to pass the newest estimate the camera has delivered,
//! however old, and `None` only until the first frame has arrived (or once
//! the newest is older than a staleness limit the caller chooses). Passing
//! `None` for every sample without a *fresh* frame instead would scale the
//! effective integral gain by (camera rate / control rate), e.g. by 1/33 for
//! a 30 Hz camera under a 1 kHz loop, which silently changes the tuning.
//!
//! # Update order
//!
//! The integrators are advanced by forward Euler, and the torque of the
//! same sample uses the value *after* the update, so that an error measured
//! in sample k acts in sample k rather than one sample later (the extra
//! sample would be one more millisecond of delay in a loop whose delay is
//! what the study varies).

mod integral;
mod stp;
mod trajectory;

pub use integral::{integral_step, IntegralOutput, IntegralState};
pub use stp::{stp_step, StpInput, StpOutput, StpState};

/// Gains of the STP controller, Eqs. (8)–(10) with the corrections of
/// `docs/model.md#stp-controller`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StpGains {
    /// K_P1, index MP joint stiffness, N·m/rad.
    pub kp_index: f64,
    /// K_P2, thumb MP joint stiffness, N·m/rad.
    pub kp_thumb: f64,
    /// K_D, joint damping, N·m·s/rad.
    pub kd: f64,
    /// K_I of Eq. (8) per second (Table II's 0.0002 is per 1 ms sample), 1/s.
    pub ki: f64,
    /// Sign of the integrator: θ₁₁^d = θ₁₁^d(0) + sign·K_I ∫(θ_o^d − θ_o) dt.
    /// The paper prints +1, which is positive feedback for this hand; the
    /// model's static gain dθ_o/dθ₁₁^d < 0 makes −1 the stabilising sign.
    pub integrator_sign: f64,
}

impl StpGains {
    /// Eq. (8) as printed: integrator sign +1. Positive feedback for this
    /// hand (it diverges); kept so the report can show why it was corrected.
    pub fn as_printed() -> Self {
        Self {
            integrator_sign: 1.0,
            ..Self::default()
        }
    }
}

impl Default for StpGains {
    fn default() -> Self {
        Self {
            kp_index: 50.0,
            kp_thumb: 12.0,
            kd: 1.0,
            ki: 0.2,
            integrator_sign: -1.0,
        }
    }
}

/// Gains of the encoderless integral controller, Eq. (12).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IntegralGains {
    /// K_I, N·m/(rad·s).
    pub ki: f64,
    /// Overall sign s of the integral term: u_i2 = s·(−(−1)^i) K_I ∫e + τ_i2.
    /// +1 is Eq. (12) as printed.
    pub sign: f64,
}
// No `Default` for `IntegralGains` on purpose: the paper gives Eq. (12) no
// K_I, and the value that converges depends on the model's static gain from
// the PIP/IP torques to θ_o, which is chosen and justified with the model
// (supervisor / plant), not here.

/// The desired object orientation θ_o^d(t).
#[derive(Debug, Clone, PartialEq)]
pub enum Trajectory {
    /// Holds `levels[0]` until `first_step_s`, then steps to each next level
    /// every `step_period_s`, holding the last one.
    Staircase {
        levels_rad: Vec<f64>,
        first_step_s: f64,
        step_period_s: f64,
    },
    /// `start_rad` until `start_s`, then a ramp at `rate_rad_per_s` until
    /// `end_rad` is reached, which it holds.
    Ramp {
        start_rad: f64,
        end_rad: f64,
        start_s: f64,
        rate_rad_per_s: f64,
    },
    /// `offset_rad + amplitude_rad·sin(2π f (t − start_s))` from `start_s` on,
    /// `offset_rad` before.
    Sine {
        offset_rad: f64,
        amplitude_rad: f64,
        frequency_hz: f64,
        start_s: f64,
    },
}

impl Default for Trajectory {
    /// The paper's Fig. 3: 0 → 3° → 6° → 2° → −3°, one step a second after
    /// the start and then every 5 s.
    fn default() -> Self {
        Trajectory::Staircase {
            levels_rad: vec![
                0.0,
                3.0_f64.to_radians(),
                6.0_f64.to_radians(),
                2.0_f64.to_radians(),
                -3.0_f64.to_radians(),
            ],
            first_step_s: 1.0,
            step_period_s: 5.0,
        }
    }
}
