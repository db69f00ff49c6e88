//! The paper's controllers as step functions over explicit state.
//!
//! Everything here is SI (rad, s, N·m) and pure: no clock, no I/O.

/// Degrees to radians.
pub const DEG: f64 = std::f64::consts::PI / 180.0;

/// Gains of the STP controller, Eqs. (8)–(10) with the corrections of
/// `PHYSICS.md`.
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

impl Default for StpGains {
    fn default() -> Self {
        Self { kp_index: 50.0, kp_thumb: 12.0, kd: 1.0, ki: 0.2, integrator_sign: -1.0 }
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

/// The desired object orientation θ_o^d(t).
#[derive(Debug, Clone, PartialEq)]
pub enum Trajectory {
    /// Holds `levels[0]` until `first_step_s`, then steps to each next level
    /// every `step_period_s`, holding the last one.
    Staircase { levels_rad: Vec<f64>, first_step_s: f64, step_period_s: f64 },
    /// `start_rad` until `start_s`, then a ramp at `rate_rad_per_s` until
    /// `end_rad` is reached, which it holds.
    Ramp { start_rad: f64, end_rad: f64, start_s: f64, rate_rad_per_s: f64 },
    /// `offset_rad + amplitude_rad·sin(2π f (t − start_s))` from `start_s` on,
    /// `offset_rad` before.
    Sine { offset_rad: f64, amplitude_rad: f64, frequency_hz: f64, start_s: f64 },
}

impl Default for Trajectory {
    /// The paper's Fig. 3: 0 → 3° → 6° → 2° → −3°, one step a second after
    /// the start and then every 5 s.
    fn default() -> Self {
        Trajectory::Staircase {
            levels_rad: vec![0.0, 3.0 * DEG, 6.0 * DEG, 2.0 * DEG, -3.0 * DEG],
            first_step_s: 1.0,
            step_period_s: 5.0,
        }
    }
}
