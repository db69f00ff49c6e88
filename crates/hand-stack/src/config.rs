//! The stack's one configuration file, `stack.toml`.
//!
//! The file is written by people, so its units are the ones people write:
//! millimetres, grams, degrees, milliseconds, each suffixed in the field name
//! (`object_width_mm`, `initial_theta11_deg`). Everything inside the stack is
//! SI; the conversions live here, in one place, and nowhere else
//! ([`StackConfig::hand_params`], [`StackConfig::stp_gains`], ...).
//!
//! Every field has a default, and the defaults are the paper's experiment
//! (Table II with the completions of `PHYSICS.md`), so running with no file,
//! or with an empty one, is the paper's run. Every table refuses unknown
//! fields: a misspelt field silently taking its default would run a different
//! experiment from the one the operator wrote down.
//!
//! Length and mass conversions go through the decimal text of the number
//! ([`decimal_shift`]) rather than a multiplication by 1e-3, so that
//! `object_width_mm = 51.7` gives exactly the `f64` nearest to 0.0517 m, the
//! same bits as `HandParams::default()`: the default file and the library
//! defaults describe bit-identical runs.

use std::fmt;
use std::path::{Path, PathBuf};

use camera_model::CameraConfig;
use control_laws::{IntegralGains, StpGains, Trajectory};
use hand_model::{HandParams, DEG};
use serde::{Deserialize, Serialize};

pub use crate::canopen::{CanTransportKind, CanopenTable, PlantBackend, TendonTable};

/// Why a configuration was refused. Every message names what to change.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file could not be read at all.
    #[error("cannot read configuration file {}: {source}; check the path given for the configuration file", path.display())]
    Read {
        /// The file that was asked for.
        path: PathBuf,
        /// What the operating system said.
        source: std::io::Error,
    },
    /// TOML syntax error, wrong type, or unknown field. `message` is the toml
    /// crate's own, which shows the line, the column and, for an unknown
    /// field, the list of accepted ones.
    #[error("invalid configuration file {}: {message}\nfix the place shown above (every field is optional: an omitted field takes the paper's value)", path.display())]
    Parse {
        /// The file (or `<string>` for in-memory text).
        path: PathBuf,
        /// The parser's message, with the location in the file.
        message: String,
    },
    /// A number outside the physically sensible range, or not finite.
    #[error("invalid configuration: {field} = {value} {problem}; accepted: {accepted}")]
    Invalid {
        /// The full TOML path of the field, e.g. `plant.object_width_mm`.
        field: String,
        /// The value as found in the configuration.
        value: String,
        /// What is wrong with it ("is out of range", "is not a finite number").
        problem: String,
        /// What would be accepted, with units.
        accepted: String,
    },
}

impl ConfigError {
    /// Process exit code for a refused configuration (command-line usage
    /// errors conventionally exit with 2, as clap does), so that scripts can
    /// tell "bad configuration, nothing started" from a failed run.
    pub const EXIT_CODE: i32 = 2;

    /// The full TOML path of the offending field, when there is one.
    pub fn field(&self) -> Option<&str> {
        match self {
            ConfigError::Invalid { field, .. } => Some(field),
            _ => None,
        }
    }
}

/// How the stack runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Mode {
    /// Every process on its own clock; the plant at the control rate,
    /// applying the newest command (zero-order hold).
    Realtime,
    /// The plant is the clock master and waits for the command of each
    /// sample: simulated time, as fast as the machine allows, bit-identical
    /// to `supervisor simulate`.
    Lockstep,
}

impl Mode {
    /// The name on the command line and in reports.
    pub fn as_str(self) -> &'static str {
        match self {
            Mode::Realtime => "realtime",
            Mode::Lockstep => "lockstep",
        }
    }
}

/// The whole `stack.toml`: one table per process, plus real-time settings.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct StackConfig {
    /// The hand model (or, later, the real hand's I/O).
    pub plant: PlantConfig,
    /// The simulated camera.
    pub vision: VisionConfig,
    /// The controller and the desired trajectory.
    pub controller: ControllerConfig,
    /// The supervisor: run length, liveness, instance name.
    pub supervisor: SupervisorConfig,
    /// Scheduling of the processes in real-time mode. Empty by default.
    pub realtime: RealtimeConfig,
}

/// `[plant]`: the hand of Table II.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PlantConfig {
    /// Gravitational acceleration g along −y, m/s².
    pub gravity_m_per_s2: f64,
    /// Object width W_o, the distance between the two grasped faces, mm.
    pub object_width_mm: f64,
    /// Object height H_o (only the object's inertia depends on it), mm.
    pub object_height_mm: f64,
    /// Object mass M_o, g.
    pub object_mass_g: f64,
    /// Distance between the two finger bases, 2W_B as Table II gives it, mm.
    pub base_distance_mm: f64,
    /// Fingertip radius a, mm.
    pub fingertip_radius_mm: f64,
    /// Young's modulus E of the soft fingertip, MPa.
    pub young_modulus_mpa: f64,
    /// Index link masses m₁₁..m₁₄, g.
    pub link_masses_index_g: [f64; 4],
    /// Thumb link masses m₂₁..m₂₃, g.
    pub link_masses_thumb_g: [f64; 3],
    /// Index full link lengths 2l₁₁..2l₁₄, mm.
    pub link_lengths_index_mm: [f64; 4],
    /// Thumb full link lengths 2l₂₁..2l₂₃, mm.
    pub link_lengths_thumb_mm: [f64; 3],
    /// Link width w of the link inertia I = m((2l)² + w²)/12, mm.
    pub link_width_mm: f64,
    /// Fingertip viscous resistance c_n, N·s/m.
    pub fingertip_damping_normal_ns_per_m: f64,
    /// Fingertip viscous resistance c_t, N·s/m.
    pub fingertip_damping_tangential_ns_per_m: f64,
    /// Viscous friction of the actuated joints when the STP controller runs,
    /// N·m·s/rad. 0: its K_D already damps the joints.
    pub joint_viscous_friction_nms_per_rad: f64,
    /// Viscous friction of the actuated joints when the integral controller
    /// runs, N·m·s/rad. Eq. (12) has no joint feedback at all, so without
    /// some motor friction nothing damps the fingers; 0.1 stands for the
    /// viscous friction of small geared motors and damps the slowest
    /// finger mode (about 25 rad/s with the default stiffness) to ζ ≈ 0.2.
    pub integral_joint_viscous_friction_nms_per_rad: f64,
    /// Passive stiffness at θ₁₁ and θ₂₁ when the STP controller runs,
    /// N·m/rad. 0: its K_P holds the joints.
    pub joint_stiffness_nm_per_rad: f64,
    /// Passive stiffness at θ₁₁ and θ₂₁ when the integral controller runs,
    /// N·m/rad: the antagonistic MP wires under bias co-contraction. With
    /// constant joint torques alone the grasp's rolling mode has a negative
    /// stiffness (−0.08 N·m/rad at the paper's grasp, mostly θ_o) that no
    /// integral action can stabilise, so Eq. (12) needs some. 5 N·m/rad, a
    /// tenth of K_P1, is the smallest round value that leaves the open loop
    /// a clear margin (2 N·m/rad is only just stable).
    pub integral_joint_stiffness_nm_per_rad: f64,
    /// Fixed last index joint θ₁₄, degrees.
    pub index_fixed_joint_deg: f64,
    /// Fixed last thumb joint θ₂₃, degrees.
    pub thumb_fixed_joint_deg: f64,
    /// Table II pose, θ₁₁, degrees.
    pub initial_theta11_deg: f64,
    /// Table II pose, θ₁₂, degrees (θ₁₂ − θ₁₁ is held by the coupling).
    pub initial_theta12_deg: f64,
    /// Table II pose, θ₁₃, degrees (θ₁₃ − θ₁₁ is held by the coupling).
    pub initial_theta13_deg: f64,
    /// Table II pose, θ₂₁, degrees.
    pub initial_theta21_deg: f64,
    /// Table II pose, θ₂₂, degrees (θ₂₂ − θ₂₁ is held by the coupling).
    pub initial_theta22_deg: f64,
    /// Initial object orientation θ_o, degrees.
    pub initial_theta_o_deg: f64,
    /// Physics steps per control sample: the integrator's step is
    /// h = control_period / substeps (10 → 0.1 ms, `PHYSICS.md`).
    pub substeps_per_sample: u32,
    /// Control sample period, ms (the zero-order hold of the torques).
    pub control_period_ms: f64,
    /// Time without a fresh command after which the plant applies its safe
    /// output, ms.
    pub watchdog_ms: f64,
    /// What stands behind `plant/state`: `sim` (the simulated hand) or
    /// `canopen` (motor drives, `[plant.canopen]`; real time only, and the
    /// control period must be the CAN cycle: see [`crate::canopen`]).
    pub backend: PlantBackend,
    /// `[plant.canopen]`: the drives, the bus and the tendons of the
    /// `canopen` backend.
    pub canopen: CanopenTable,
}

impl Default for PlantConfig {
    fn default() -> Self {
        Self {
            gravity_m_per_s2: 9.81,
            object_width_mm: 51.7,
            object_height_mm: 80.0,
            object_mass_g: 86.0,
            base_distance_mm: 130.0,
            fingertip_radius_mm: 10.0,
            young_modulus_mpa: 0.232,
            link_masses_index_g: [88.0, 88.0, 88.0, 60.0],
            link_masses_thumb_g: [88.0, 88.0, 60.0],
            link_lengths_index_mm: [50.0, 40.0, 40.0, 30.0],
            link_lengths_thumb_mm: [50.0, 50.0, 30.0],
            link_width_mm: 20.0,
            fingertip_damping_normal_ns_per_m: 10.0,
            fingertip_damping_tangential_ns_per_m: 10.0,
            joint_viscous_friction_nms_per_rad: 0.0,
            integral_joint_viscous_friction_nms_per_rad: 0.1,
            joint_stiffness_nm_per_rad: 0.0,
            integral_joint_stiffness_nm_per_rad: 5.0,
            index_fixed_joint_deg: 15.0,
            thumb_fixed_joint_deg: 10.0,
            initial_theta11_deg: -40.0,
            initial_theta12_deg: 40.0,
            initial_theta13_deg: 70.0,
            initial_theta21_deg: -40.0,
            initial_theta22_deg: 80.0,
            initial_theta_o_deg: 0.0,
            substeps_per_sample: 10,
            control_period_ms: 1.0,
            watchdog_ms: 20.0,
            backend: PlantBackend::Sim,
            canopen: CanopenTable::default(),
        }
    }
}

/// A named starting point for the camera; any field given explicitly in
/// `[vision]` overrides the preset's value.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum VisionPreset {
    /// The paper's sensing: a frame every control sample, no delay, no noise.
    #[default]
    Ideal,
    /// A real camera: 30 Hz, 100 ms latency.
    Camera30,
}

/// How the latency jitter is distributed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum JitterDistribution {
    /// Uniform in [0, jitter].
    #[default]
    Uniform,
    /// |N(0, jitter²)|: jitter is the standard deviation.
    Normal,
    /// Exponential with mean jitter.
    Exponential,
}

/// `[vision]`: the camera. The camera fields are optional so that a preset
/// can supply them; an explicit value always wins over the preset.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct VisionConfig {
    /// Starting point for the fields left out.
    pub preset: VisionPreset,
    /// Frames per second, Hz.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub frame_rate_hz: Option<f64>,
    /// Fixed exposure-to-delivery latency, ms.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub latency_ms: Option<f64>,
    /// Jitter added to the latency, ms (its meaning depends on
    /// `jitter_distribution`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub jitter_ms: Option<f64>,
    /// Shape of the jitter.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub jitter_distribution: Option<JitterDistribution>,
    /// Probability that a frame is lost, in [0, 1].
    #[serde(skip_serializing_if = "Option::is_none")]
    pub drop_probability: Option<f64>,
    /// Standard deviation of the noise on the estimated θ_o, degrees.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub noise_std_deg: Option<f64>,
    /// Probability that a burst of lost frames starts at a frame, in [0, 1]
    /// (an occlusion or a stalled link).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub burst_drop_probability: Option<f64>,
    /// Frames lost per burst; 0 disables bursts.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub burst_length: Option<u32>,
    /// Seed of the camera's random numbers (jitter, drops, noise).
    pub seed: u64,
    /// Where the camera's θ_o comes from: `truth` (the ground truth, plus
    /// `noise_std_deg`) or `image` (rendered and measured, see
    /// [`EstimatorKind`]).
    pub estimator: EstimatorKind,
    /// The rendered image of estimator `image`.
    pub image: ImageSettings,
    /// Changes of the camera timing at given times of the run, in order
    /// (`[[vision.delay_schedule]]`): the deterministic twin of `supervisor
    /// inject`, applied through the same path.
    pub delay_schedule: Vec<DelayChange>,
}

/// Accepted maximum of `vision.latency_ms`, of a scheduled `delay_ms` and of
/// `supervisor inject --delay-ms`, ms.
pub const MAX_LATENCY_MS: f64 = 10_000.0;
/// Accepted maximum of the jitter, configured, scheduled or injected, ms.
pub const MAX_JITTER_MS: f64 = 10_000.0;

/// What the camera measures θ_o from.
///
/// How the noise options combine: in both modes the delay line adds
/// Gaussian noise of `vision.noise_std_deg` to the value it is given. With
/// `truth` that value is the ground truth; with `image` it is the moment
/// estimate of a rendered frame, whose own error comes from the pixels
/// (edge quantisation, `vision.image.noise_std_grey`, blur). So with
/// `image`, leave `noise_std_deg` at 0 to see the image's error alone.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum EstimatorKind {
    /// The plant's ground truth θ_o (exact: the tests' and the paper's).
    #[default]
    Truth,
    /// Render every captured frame at the ground-truth pose, publish it on
    /// `<instance>/vision/frame` and estimate θ_o from its image moments.
    Image,
}

/// `[vision.image]`: the camera image of estimator `image`. The camera
/// looks at the object's nominal centre; the object's sides are the
/// plant's (`plant.object_width_mm`, `plant.object_height_mm`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ImageSettings {
    /// Columns, pixels. width × height must fit the frame sample (307,200
    /// bytes, 640 × 480).
    pub width_px: usize,
    /// Rows, pixels.
    pub height_px: usize,
    /// Side of a pixel on the hand plane, mm.
    pub pixel_size_mm: f64,
    /// Standard deviation of the Gaussian sensor noise, grey levels (0–255
    /// scale; background 40, object 200).
    pub noise_std_grey: f64,
    /// Box-blur radius, pixels (0: sharp).
    pub blur_radius_px: usize,
}

impl Default for ImageSettings {
    fn default() -> Self {
        Self {
            width_px: camera_model::image::DEFAULT_WIDTH,
            height_px: camera_model::image::DEFAULT_HEIGHT,
            pixel_size_mm: 0.25,
            noise_std_grey: 0.0,
            blur_radius_px: 0,
        }
    }
}

/// One `[[vision.delay_schedule]]` entry: from the first control sample at
/// or after `at_s`, frames get this timing. The entry sets the whole timing
/// (latency, jitter, drop probability; jitter and drops are 0 when left
/// out), as `supervisor inject` does, so that what runs after a change
/// never depends on what ran before it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DelayChange {
    /// Time of the change since the run's start, s.
    pub at_s: f64,
    /// New latency, ms.
    pub delay_ms: f64,
    /// New jitter, ms.
    #[serde(default)]
    pub jitter_ms: f64,
    /// New probability of dropping a frame, in [0, 1].
    #[serde(default)]
    pub drop_probability: f64,
}

/// The camera fields with the preset applied: what the run really uses.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ResolvedVision {
    /// Hz.
    pub frame_rate_hz: f64,
    /// ms.
    pub latency_ms: f64,
    /// ms.
    pub jitter_ms: f64,
    /// Shape of the jitter.
    pub jitter_distribution: JitterDistribution,
    /// In [0, 1].
    pub drop_probability: f64,
    /// Degrees.
    pub noise_std_deg: f64,
    /// In [0, 1].
    pub burst_drop_probability: f64,
    /// Frames.
    pub burst_length: u32,
}

impl VisionPreset {
    /// The camera fields this preset stands for.
    pub fn values(self) -> ResolvedVision {
        let ideal = ResolvedVision {
            frame_rate_hz: 1000.0,
            latency_ms: 0.0,
            jitter_ms: 0.0,
            jitter_distribution: JitterDistribution::Uniform,
            drop_probability: 0.0,
            noise_std_deg: 0.0,
            burst_drop_probability: 0.0,
            burst_length: 0,
        };
        match self {
            VisionPreset::Ideal => ideal,
            VisionPreset::Camera30 => ResolvedVision {
                frame_rate_hz: 30.0,
                latency_ms: 100.0,
                ..ideal
            },
        }
    }
}

impl VisionConfig {
    /// The preset with the explicit fields laid over it.
    pub fn resolved(&self) -> ResolvedVision {
        let p = self.preset.values();
        ResolvedVision {
            frame_rate_hz: self.frame_rate_hz.unwrap_or(p.frame_rate_hz),
            latency_ms: self.latency_ms.unwrap_or(p.latency_ms),
            jitter_ms: self.jitter_ms.unwrap_or(p.jitter_ms),
            jitter_distribution: self.jitter_distribution.unwrap_or(p.jitter_distribution),
            drop_probability: self.drop_probability.unwrap_or(p.drop_probability),
            noise_std_deg: self.noise_std_deg.unwrap_or(p.noise_std_deg),
            burst_drop_probability: self
                .burst_drop_probability
                .unwrap_or(p.burst_drop_probability),
            burst_length: self.burst_length.unwrap_or(p.burst_length),
        }
    }
}

impl Default for VisionConfig {
    fn default() -> Self {
        Self {
            preset: VisionPreset::Ideal,
            frame_rate_hz: None,
            latency_ms: None,
            jitter_ms: None,
            jitter_distribution: None,
            drop_probability: None,
            noise_std_deg: None,
            burst_drop_probability: None,
            burst_length: None,
            seed: 1,
            estimator: EstimatorKind::Truth,
            image: ImageSettings::default(),
            delay_schedule: Vec::new(),
        }
    }
}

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

/// `[supervisor]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SupervisorConfig {
    /// Simulated (lockstep) or wall-clock (real-time) length of a run, s.
    /// 21 s covers the paper's five levels.
    pub duration_s: f64,
    /// A child that publishes nothing for this long is considered hung, ms.
    pub heartbeat_timeout_ms: f64,
    /// Prefix of every service name, so two stacks on one machine never see
    /// each other.
    pub instance: String,
}

impl Default for SupervisorConfig {
    fn default() -> Self {
        Self {
            duration_s: 21.0,
            heartbeat_timeout_ms: 500.0,
            instance: "hand".to_string(),
        }
    }
}

/// How a process waits for its next sample (the file's side of
/// `hand_bus::WaitStrategy`, which carries `spin_ns` in its
/// `SpinThenBlock`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum WaitStrategy {
    /// Sleep in the kernel (clock_nanosleep, event wait): no CPU burnt.
    #[default]
    Block,
    /// Busy-poll: lowest wake-up latency, one core fully used.
    Spin,
    /// Busy-poll for up to `spin_ns`, then block for the rest: fast when
    /// the sample comes soon, cheap when it does not.
    SpinThenBlock,
}

/// `[realtime]`: scheduling in real-time mode. Empty means "ordinary
/// scheduling", which needs no privileges.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RealtimeConfig {
    /// SCHED_FIFO priority of the plant, 1..=99; none: ordinary scheduling.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub plant_priority: Option<u8>,
    /// SCHED_FIFO priority of the controller, 1..=99.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub controller_priority: Option<u8>,
    /// SCHED_FIFO priority of vision, 1..=99.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub vision_priority: Option<u8>,
    /// CPU the plant is pinned to; none: not pinned.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub plant_cpu: Option<u16>,
    /// CPU the controller is pinned to.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub controller_cpu: Option<u16>,
    /// CPU vision is pinned to.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub vision_cpu: Option<u16>,
    /// mlockall(MCL_CURRENT | MCL_FUTURE) so that no page fault lands in a
    /// cycle.
    pub lock_memory: bool,
    /// How the processes wait.
    pub wait_strategy: WaitStrategy,
    /// For `spin-then-block`: how long to spin before blocking, ns.
    pub spin_ns: u64,
}

impl Default for RealtimeConfig {
    fn default() -> Self {
        Self {
            plant_priority: None,
            controller_priority: None,
            vision_priority: None,
            plant_cpu: None,
            controller_cpu: None,
            vision_cpu: None,
            lock_memory: false,
            wait_strategy: WaitStrategy::Block,
            spin_ns: 50_000,
        }
    }
}

/// `x · 10^exp10`, computed on the decimal text of `x` so that a value a
/// person wrote in mm or g becomes the `f64` nearest to the same decimal in
/// m or kg (51.7 mm → exactly `51.7e-3`), not a product rounded twice.
pub fn decimal_shift(x: f64, exp10: i32) -> f64 {
    if !x.is_finite() {
        return x;
    }
    // `{}` of an f64 is the shortest text that round-trips, and never uses
    // an exponent, so appending one is always valid float syntax.
    format!("{x}e{exp10}")
        .parse()
        .unwrap_or(x * 10f64.powi(exp10))
}

/// Milliseconds to integer nanoseconds, rounded to the nearest.
fn ms_to_ns(ms: f64) -> u64 {
    (ms * 1e6).round() as u64
}

impl StackConfig {
    /// Reads and validates `stack.toml`; `None` gives the defaults, which
    /// are the paper's experiment.
    pub fn load(path: Option<&Path>) -> Result<StackConfig, ConfigError> {
        let Some(path) = path else {
            let config = StackConfig::default();
            config.validate()?;
            return Ok(config);
        };
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_toml_str(&text, path)
    }

    /// Parses and validates configuration text; `origin` names it in
    /// messages (a file name, or e.g. `<command line>`).
    pub fn from_toml_str(text: &str, origin: &Path) -> Result<StackConfig, ConfigError> {
        let config: StackConfig = toml::from_str(text).map_err(|e| ConfigError::Parse {
            path: origin.to_path_buf(),
            message: e.to_string(),
        })?;
        config.validate()?;
        Ok(config)
    }

    /// The effective configuration as TOML: every field, defaults and the
    /// preset's camera values written out, so that a run's report says
    /// exactly what ran and the text loads back to the same configuration.
    /// (TOML has no null: an unset optional field, such as a real-time
    /// priority, is left out, which is how it reads back unset.)
    pub fn to_toml_string(&self) -> String {
        let mut effective = self.clone();
        let r = self.vision.resolved();
        effective.vision.frame_rate_hz = Some(r.frame_rate_hz);
        effective.vision.latency_ms = Some(r.latency_ms);
        effective.vision.jitter_ms = Some(r.jitter_ms);
        effective.vision.jitter_distribution = Some(r.jitter_distribution);
        effective.vision.drop_probability = Some(r.drop_probability);
        effective.vision.noise_std_deg = Some(r.noise_std_deg);
        effective.vision.burst_drop_probability = Some(r.burst_drop_probability);
        effective.vision.burst_length = Some(r.burst_length);
        toml::to_string(&effective)
            .expect("StackConfig holds only numbers, strings, arrays and tables: always TOML")
    }

    /// Checks every number is finite and physically sensible, and the
    /// fields agree with each other. The first problem found is reported,
    /// with the field's full TOML path, its value and the accepted range.
    pub fn validate(&self) -> Result<(), ConfigError> {
        self.validate_plant()?;
        crate::canopen::validate(self)?;
        self.validate_vision()?;
        self.validate_controller()?;
        self.validate_supervisor()?;
        self.validate_realtime()
    }

    /// Selects `backend`; for `canopen` the control period becomes the CAN
    /// cycle (see [`crate::canopen`]).
    pub fn select_backend(&mut self, backend: PlantBackend) {
        self.plant.backend = backend;
        if backend == PlantBackend::Canopen {
            self.plant.control_period_ms = self.plant.canopen.cycle_period_ms;
        }
    }

    /// Whether this configuration can run in `mode`: the `canopen`
    /// backend cannot run in lockstep (the drives and the hand keep their
    /// own time; only the simulated plant can wait for each command).
    pub fn check_mode(&self, mode: Mode) -> Result<(), ConfigError> {
        if mode == Mode::Lockstep && self.plant.backend == PlantBackend::Canopen {
            return Err(ConfigError::Invalid {
                field: "plant.backend".into(),
                value: "\"canopen\"".into(),
                problem: "cannot run in lockstep mode (the drives and the hand keep their own time; only the simulated plant can wait for each command)".into(),
                accepted: "--mode realtime with backend \"canopen\", or backend \"sim\" for lockstep".into(),
            });
        }
        Ok(())
    }

    fn validate_plant(&self) -> Result<(), ConfigError> {
        let p = &self.plant;
        range(
            "plant.gravity_m_per_s2",
            p.gravity_m_per_s2,
            0.0,
            100.0,
            "m/s²",
        )?;
        range("plant.object_width_mm", p.object_width_mm, 1.0, 500.0, "mm")?;
        range(
            "plant.object_height_mm",
            p.object_height_mm,
            1.0,
            1000.0,
            "mm",
        )?;
        range("plant.object_mass_g", p.object_mass_g, 0.1, 10_000.0, "g")?;
        range(
            "plant.base_distance_mm",
            p.base_distance_mm,
            1.0,
            1000.0,
            "mm",
        )?;
        range(
            "plant.fingertip_radius_mm",
            p.fingertip_radius_mm,
            0.1,
            100.0,
            "mm",
        )?;
        range(
            "plant.young_modulus_mpa",
            p.young_modulus_mpa,
            1e-4,
            1e4,
            "MPa",
        )?;
        range_each(
            "plant.link_masses_index_g",
            &p.link_masses_index_g,
            0.1,
            10_000.0,
            "g",
        )?;
        range_each(
            "plant.link_masses_thumb_g",
            &p.link_masses_thumb_g,
            0.1,
            10_000.0,
            "g",
        )?;
        range_each(
            "plant.link_lengths_index_mm",
            &p.link_lengths_index_mm,
            1.0,
            1000.0,
            "mm",
        )?;
        range_each(
            "plant.link_lengths_thumb_mm",
            &p.link_lengths_thumb_mm,
            1.0,
            1000.0,
            "mm",
        )?;
        range("plant.link_width_mm", p.link_width_mm, 0.0, 500.0, "mm")?;
        range(
            "plant.fingertip_damping_normal_ns_per_m",
            p.fingertip_damping_normal_ns_per_m,
            0.0,
            1e5,
            "N·s/m",
        )?;
        range(
            "plant.fingertip_damping_tangential_ns_per_m",
            p.fingertip_damping_tangential_ns_per_m,
            0.0,
            1e5,
            "N·s/m",
        )?;
        range(
            "plant.joint_viscous_friction_nms_per_rad",
            p.joint_viscous_friction_nms_per_rad,
            0.0,
            100.0,
            "N·m·s/rad",
        )?;
        range(
            "plant.integral_joint_viscous_friction_nms_per_rad",
            p.integral_joint_viscous_friction_nms_per_rad,
            0.0,
            100.0,
            "N·m·s/rad",
        )?;
        range(
            "plant.joint_stiffness_nm_per_rad",
            p.joint_stiffness_nm_per_rad,
            0.0,
            1000.0,
            "N·m/rad",
        )?;
        range(
            "plant.integral_joint_stiffness_nm_per_rad",
            p.integral_joint_stiffness_nm_per_rad,
            0.0,
            1000.0,
            "N·m/rad",
        )?;
        for (field, v) in [
            ("plant.index_fixed_joint_deg", p.index_fixed_joint_deg),
            ("plant.thumb_fixed_joint_deg", p.thumb_fixed_joint_deg),
            ("plant.initial_theta11_deg", p.initial_theta11_deg),
            ("plant.initial_theta12_deg", p.initial_theta12_deg),
            ("plant.initial_theta13_deg", p.initial_theta13_deg),
            ("plant.initial_theta21_deg", p.initial_theta21_deg),
            ("plant.initial_theta22_deg", p.initial_theta22_deg),
        ] {
            range(field, v, -180.0, 180.0, "degrees")?;
        }
        range(
            "plant.initial_theta_o_deg",
            p.initial_theta_o_deg,
            -90.0,
            90.0,
            "degrees",
        )?;
        int_range(
            "plant.substeps_per_sample",
            p.substeps_per_sample.into(),
            1,
            100_000,
            "",
        )?;
        range(
            "plant.control_period_ms",
            p.control_period_ms,
            0.01,
            1000.0,
            "ms",
        )?;
        range("plant.watchdog_ms", p.watchdog_ms, 0.01, 60_000.0, "ms")?;
        if p.watchdog_ms < p.control_period_ms {
            return Err(ConfigError::Invalid {
                field: "plant.watchdog_ms".into(),
                value: p.watchdog_ms.to_string(),
                problem: format!(
                    "is shorter than plant.control_period_ms = {} (the watchdog would trip between two commands)",
                    p.control_period_ms
                ),
                accepted: "at least plant.control_period_ms, up to 60000 (ms)".into(),
            });
        }
        Ok(())
    }

    fn validate_vision(&self) -> Result<(), ConfigError> {
        let r = self.vision.resolved();
        range(
            "vision.frame_rate_hz",
            r.frame_rate_hz,
            0.1,
            100_000.0,
            "Hz",
        )?;
        range("vision.latency_ms", r.latency_ms, 0.0, MAX_LATENCY_MS, "ms")?;
        range("vision.jitter_ms", r.jitter_ms, 0.0, MAX_JITTER_MS, "ms")?;
        range("vision.drop_probability", r.drop_probability, 0.0, 1.0, "")?;
        range(
            "vision.noise_std_deg",
            r.noise_std_deg,
            0.0,
            90.0,
            "degrees",
        )?;
        range(
            "vision.burst_drop_probability",
            r.burst_drop_probability,
            0.0,
            1.0,
            "",
        )?;
        int_range(
            "vision.burst_length",
            r.burst_length.into(),
            0,
            1_000_000,
            "frames",
        )?;
        self.validate_image()?;
        self.validate_delay_schedule()?;
        // Backstop: whatever the camera model itself refuses is refused here
        // too, before anything starts (its own ranges are looser than ours).
        self.camera().validate().map_err(|e| ConfigError::Invalid {
            field: format!("vision (camera model field {})", e.field),
            value: e.value.clone(),
            problem: "is refused by the camera model".into(),
            accepted: e.expected.to_string(),
        })
    }

    fn validate_image(&self) -> Result<(), ConfigError> {
        let i = &self.vision.image;
        let max = hand_bus::FRAME_PAYLOAD_BYTES as u64;
        int_range("vision.image.width_px", i.width_px as u64, 1, max, "pixels")?;
        int_range(
            "vision.image.height_px",
            i.height_px as u64,
            1,
            max,
            "pixels",
        )?;
        if (i.width_px as u64) * (i.height_px as u64) > max {
            return Err(ConfigError::Invalid {
                field: "vision.image.height_px".into(),
                value: i.height_px.to_string(),
                problem: format!(
                    "gives a frame of {} x {} pixels, too large",
                    i.width_px, i.height_px
                ),
                accepted: format!(
                    "width_px * height_px <= {max} (the frame sample holds 640 x 480)"
                ),
            });
        }
        range(
            "vision.image.pixel_size_mm",
            i.pixel_size_mm,
            0.001,
            10.0,
            "mm",
        )?;
        range(
            "vision.image.noise_std_grey",
            i.noise_std_grey,
            0.0,
            100.0,
            "grey levels",
        )?;
        int_range(
            "vision.image.blur_radius_px",
            i.blur_radius_px as u64,
            0,
            64,
            "pixels",
        )?;
        // The estimator refuses an object cut by the frame's border; the
        // object turns, so its whole circumscribed circle must be in view
        // (only asked of a run that renders: truth runs ignore the image).
        let diagonal_px = self
            .plant
            .object_width_mm
            .hypot(self.plant.object_height_mm)
            / i.pixel_size_mm
            + 2.0 * i.blur_radius_px as f64
            + 8.0;
        let short_side = i.width_px.min(i.height_px) as f64;
        if self.vision.estimator == EstimatorKind::Image && diagonal_px > short_side {
            return Err(ConfigError::Invalid {
                field: "vision.image.pixel_size_mm".into(),
                value: i.pixel_size_mm.to_string(),
                problem: format!(
                    "makes the turning object ({diagonal_px:.0} px across, blur and margin included) larger than the frame's short side ({short_side} px)"
                ),
                accepted: "a larger pixel size or a larger frame".into(),
            });
        }
        self.image_config()
            .validate()
            .map_err(|e| ConfigError::Invalid {
                field: format!("vision.image (image model field {})", e.field),
                value: e.value.clone(),
                problem: "is refused by the image model".into(),
                accepted: e.expected.to_string(),
            })
    }

    fn validate_delay_schedule(&self) -> Result<(), ConfigError> {
        let mut last = 0.0;
        for (k, c) in self.vision.delay_schedule.iter().enumerate() {
            let f = |name: &str| format!("vision.delay_schedule[{k}].{name}");
            range(&f("at_s"), c.at_s, 0.0, 1e6, "s")?;
            if c.at_s < last {
                return Err(ConfigError::Invalid {
                    field: f("at_s"),
                    value: c.at_s.to_string(),
                    problem: format!("is before the previous entry's {last}"),
                    accepted: "entries in order of at_s".into(),
                });
            }
            last = c.at_s;
            range(&f("delay_ms"), c.delay_ms, 0.0, MAX_LATENCY_MS, "ms")?;
            range(&f("jitter_ms"), c.jitter_ms, 0.0, MAX_JITTER_MS, "ms")?;
            range(&f("drop_probability"), c.drop_probability, 0.0, 1.0, "")?;
        }
        Ok(())
    }

    fn validate_controller(&self) -> Result<(), ConfigError> {
        let c = &self.controller;
        range(
            "controller.kp_index_nm_per_rad",
            c.kp_index_nm_per_rad,
            0.0,
            10_000.0,
            "N·m/rad",
        )?;
        range(
            "controller.kp_thumb_nm_per_rad",
            c.kp_thumb_nm_per_rad,
            0.0,
            10_000.0,
            "N·m/rad",
        )?;
        range(
            "controller.kd_nms_per_rad",
            c.kd_nms_per_rad,
            0.0,
            1000.0,
            "N·m·s/rad",
        )?;
        range(
            "controller.ki_stp_per_s",
            c.ki_stp_per_s,
            0.0,
            1000.0,
            "1/s",
        )?;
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
        let t = "controller.trajectory";
        match &c.trajectory {
            TrajectoryConfig::Staircase(s) => {
                if s.levels_deg.is_empty() {
                    return Err(ConfigError::Invalid {
                        field: format!("{t}.levels_deg"),
                        value: "[]".into(),
                        problem: "is empty".into(),
                        accepted: "at least one level, each -90 to 90 (degrees)".into(),
                    });
                }
                range_each(
                    &format!("{t}.levels_deg"),
                    &s.levels_deg,
                    -90.0,
                    90.0,
                    "degrees",
                )?;
                range(&format!("{t}.first_step_s"), s.first_step_s, 0.0, 1e6, "s")?;
                range(
                    &format!("{t}.step_period_s"),
                    s.step_period_s,
                    1e-3,
                    1e6,
                    "s",
                )?;
            }
            TrajectoryConfig::Ramp(r) => {
                range(
                    &format!("{t}.start_deg"),
                    r.start_deg,
                    -90.0,
                    90.0,
                    "degrees",
                )?;
                range(&format!("{t}.end_deg"), r.end_deg, -90.0, 90.0, "degrees")?;
                range(&format!("{t}.start_s"), r.start_s, 0.0, 1e6, "s")?;
                range(
                    &format!("{t}.rate_deg_per_s"),
                    r.rate_deg_per_s,
                    1e-6,
                    1e4,
                    "degrees/s",
                )?;
            }
            TrajectoryConfig::Sine(s) => {
                range(
                    &format!("{t}.offset_deg"),
                    s.offset_deg,
                    -90.0,
                    90.0,
                    "degrees",
                )?;
                range(
                    &format!("{t}.amplitude_deg"),
                    s.amplitude_deg,
                    0.0,
                    90.0,
                    "degrees",
                )?;
                // Above the control sample rate's Nyquist limit the loop
                // would see an alias, not the sine that was asked for.
                let nyquist = 500.0 / self.plant.control_period_ms;
                range(
                    &format!("{t}.frequency_hz"),
                    s.frequency_hz,
                    0.0,
                    nyquist,
                    "Hz",
                )?;
                range(&format!("{t}.start_s"), s.start_s, 0.0, 1e6, "s")?;
            }
        }
        Ok(())
    }

    fn validate_supervisor(&self) -> Result<(), ConfigError> {
        let s = &self.supervisor;
        // A run keeps its rows for the plot (about 150 bytes a sample): a day at
        // 1 kHz is 13 GB, the most a single run may hold.
        range("supervisor.duration_s", s.duration_s, 1e-3, 86_400.0, "s")?;
        if s.duration_s < self.plant.control_period_ms * 1e-3 {
            return Err(ConfigError::Invalid {
                field: "supervisor.duration_s".into(),
                value: s.duration_s.to_string(),
                problem: "is shorter than one control period".into(),
                accepted: format!(
                    "at least plant.control_period_ms = {} ms",
                    self.plant.control_period_ms
                ),
            });
        }
        range(
            "supervisor.heartbeat_timeout_ms",
            s.heartbeat_timeout_ms,
            1.0,
            600_000.0,
            "ms",
        )?;
        let ok = !s.instance.is_empty()
            && s.instance.len() <= 64
            && s.instance
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_');
        if !ok {
            return Err(ConfigError::Invalid {
                field: "supervisor.instance".into(),
                value: format!("{:?}", s.instance),
                problem: "is not a usable service-name prefix".into(),
                accepted: "1 to 64 characters from A-Z, a-z, 0-9, '-' and '_'".into(),
            });
        }
        Ok(())
    }

    fn validate_realtime(&self) -> Result<(), ConfigError> {
        let r = &self.realtime;
        for (field, p) in [
            ("realtime.plant_priority", r.plant_priority),
            ("realtime.controller_priority", r.controller_priority),
            ("realtime.vision_priority", r.vision_priority),
        ] {
            if let Some(p) = p {
                int_range(field, p.into(), 1, 99, "SCHED_FIFO priority")?;
            }
        }
        for (field, c) in [
            ("realtime.plant_cpu", r.plant_cpu),
            ("realtime.controller_cpu", r.controller_cpu),
            ("realtime.vision_cpu", r.vision_cpu),
        ] {
            if let Some(c) = c {
                // CPU_SETSIZE; whether the CPU exists is checked when the
                // process pins itself, on the machine that runs it.
                int_range(field, c.into(), 0, 1023, "CPU index")?;
            }
        }
        int_range("realtime.spin_ns", r.spin_ns, 0, 1_000_000_000, "ns")?;
        Ok(())
    }

    /// The hand model's parameters in SI. The joint viscous friction and
    /// stiffness are those for the configured controller (the `integral_`
    /// fields for Eq. 12). The stiffness's rest angles are the Table II
    /// θ₁₁, θ₂₁; the closed loop moves them to the initial grasp's
    /// equilibrium once it has found it.
    pub fn hand_params(&self) -> HandParams {
        let p = &self.plant;
        let mm = |x: f64| decimal_shift(x, -3);
        let g = |x: f64| decimal_shift(x, -3);
        HandParams {
            gravity: p.gravity_m_per_s2,
            object_width: mm(p.object_width_mm),
            object_height: mm(p.object_height_mm),
            object_mass: g(p.object_mass_g),
            base_half_distance: mm(p.base_distance_mm) / 2.0,
            fingertip_radius: mm(p.fingertip_radius_mm),
            young_modulus: decimal_shift(p.young_modulus_mpa, 6),
            index_link_mass: p.link_masses_index_g.map(g),
            thumb_link_mass: p.link_masses_thumb_g.map(g),
            index_link_length: p.link_lengths_index_mm.map(mm),
            thumb_link_length: p.link_lengths_thumb_mm.map(mm),
            link_width: mm(p.link_width_mm),
            fingertip_damping_normal: p.fingertip_damping_normal_ns_per_m,
            fingertip_damping_tangential: p.fingertip_damping_tangential_ns_per_m,
            joint_viscous_friction: self.joint_viscous_friction(),
            joint_stiffness: self.joint_stiffness(),
            joint_rest: [p.initial_theta11_deg * DEG, p.initial_theta21_deg * DEG],
            index_fixed_joint: p.index_fixed_joint_deg * DEG,
            thumb_fixed_joint: p.thumb_fixed_joint_deg * DEG,
            initial_index_joints: [
                p.initial_theta11_deg * DEG,
                p.initial_theta12_deg * DEG,
                p.initial_theta13_deg * DEG,
            ],
            initial_thumb_joints: [p.initial_theta21_deg * DEG, p.initial_theta22_deg * DEG],
            initial_object_orientation: p.initial_theta_o_deg * DEG,
        }
    }

    /// The joint viscous friction that applies to the configured controller,
    /// N·m·s/rad.
    pub fn joint_viscous_friction(&self) -> f64 {
        match self.controller.kind {
            ControllerKind::Stp => self.plant.joint_viscous_friction_nms_per_rad,
            ControllerKind::Integral => self.plant.integral_joint_viscous_friction_nms_per_rad,
        }
    }

    /// The passive joint stiffness that applies to the configured
    /// controller, N·m/rad.
    pub fn joint_stiffness(&self) -> f64 {
        match self.controller.kind {
            ControllerKind::Stp => self.plant.joint_stiffness_nm_per_rad,
            ControllerKind::Integral => self.plant.integral_joint_stiffness_nm_per_rad,
        }
    }

    /// STP gains in SI.
    pub fn stp_gains(&self) -> StpGains {
        let c = &self.controller;
        StpGains {
            kp_index: c.kp_index_nm_per_rad,
            kp_thumb: c.kp_thumb_nm_per_rad,
            kd: c.kd_nms_per_rad,
            ki: c.ki_stp_per_s,
            integrator_sign: c.stp_integrator_sign,
        }
    }

    /// Integral-controller gains in SI.
    pub fn integral_gains(&self) -> IntegralGains {
        IntegralGains {
            ki: self.controller.ki_integral_nm_per_rad_s,
            sign: self.controller.integral_sign,
        }
    }

    /// θ_o^d(t) in radians.
    pub fn trajectory(&self) -> Trajectory {
        match &self.controller.trajectory {
            TrajectoryConfig::Staircase(s) => Trajectory::Staircase {
                levels_rad: s.levels_deg.iter().map(|l| l * DEG).collect(),
                first_step_s: s.first_step_s,
                step_period_s: s.step_period_s,
            },
            TrajectoryConfig::Ramp(r) => Trajectory::Ramp {
                start_rad: r.start_deg * DEG,
                end_rad: r.end_deg * DEG,
                start_s: r.start_s,
                rate_rad_per_s: r.rate_deg_per_s * DEG,
            },
            TrajectoryConfig::Sine(s) => Trajectory::Sine {
                offset_rad: s.offset_deg * DEG,
                amplitude_rad: s.amplitude_deg * DEG,
                frequency_hz: s.frequency_hz,
                start_s: s.start_s,
            },
        }
    }

    /// The camera, in integer nanoseconds (frame period = round(1e9 / rate)).
    pub fn camera(&self) -> CameraConfig {
        let r = self.vision.resolved();
        CameraConfig {
            frame_period_ns: (1e9 / r.frame_rate_hz).round() as u64,
            latency_ns: ms_to_ns(r.latency_ms),
            jitter_ns: ms_to_ns(r.jitter_ms),
            drop_probability: r.drop_probability,
            noise_std_rad: r.noise_std_deg * DEG,
            seed: self.vision.seed,
            jitter_distribution: match r.jitter_distribution {
                JitterDistribution::Uniform => camera_model::JitterDistribution::Uniform,
                JitterDistribution::Normal => camera_model::JitterDistribution::Normal,
                JitterDistribution::Exponential => camera_model::JitterDistribution::Exponential,
            },
            burst_drop_probability: r.burst_drop_probability,
            burst_length: r.burst_length,
        }
    }

    /// The rendered image of estimator `image`, in SI: `[vision.image]`,
    /// the plant's object, the camera's seed (which, with the frame number,
    /// seeds each frame's sensor noise).
    pub fn image_config(&self) -> camera_model::ImageConfig {
        let i = &self.vision.image;
        camera_model::ImageConfig {
            width: i.width_px,
            height: i.height_px,
            pixel_size_m: decimal_shift(i.pixel_size_mm, -3),
            object_width_m: decimal_shift(self.plant.object_width_mm, -3),
            object_height_m: decimal_shift(self.plant.object_height_mm, -3),
            noise_std: i.noise_std_grey,
            blur_radius: i.blur_radius_px,
            seed: self.vision.seed,
            ..camera_model::ImageConfig::default()
        }
    }

    /// The jitter's distribution, with the preset applied.
    pub fn jitter_distribution(&self) -> JitterDistribution {
        self.vision.resolved().jitter_distribution
    }

    /// Physics steps per control sample.
    pub fn substeps_per_sample(&self) -> u32 {
        self.plant.substeps_per_sample
    }

    /// Control sample period, s.
    pub fn control_period_s(&self) -> f64 {
        decimal_shift(self.plant.control_period_ms, -3)
    }

    /// Control sample period, integer ns (the clocks of the stack count ns).
    pub fn control_period_ns(&self) -> u64 {
        ms_to_ns(self.plant.control_period_ms)
    }

    /// The integrator's step h = control period / substeps, s.
    pub fn physics_step_s(&self) -> f64 {
        self.control_period_s() / f64::from(self.plant.substeps_per_sample)
    }

    /// Plant watchdog, ns.
    pub fn watchdog_ns(&self) -> u64 {
        ms_to_ns(self.plant.watchdog_ms)
    }

    /// The thumb squeeze θ₂₁^d − θ₂₁(0), rad.
    pub fn thumb_squeeze_rad(&self) -> f64 {
        self.controller.thumb_squeeze_deg * DEG
    }

    /// Which controller runs.
    pub fn controller_kind(&self) -> ControllerKind {
        self.controller.kind
    }

    /// Length of the run, s.
    pub fn duration_s(&self) -> f64 {
        self.supervisor.duration_s
    }

    /// Number of control samples in the run, round(duration / period).
    pub fn total_samples(&self) -> u64 {
        (self.supervisor.duration_s * 1e9 / self.control_period_ns() as f64).round() as u64
    }

    /// How long a silent child may stay silent, ns.
    pub fn heartbeat_timeout_ns(&self) -> u64 {
        ms_to_ns(self.supervisor.heartbeat_timeout_ms)
    }

    /// The service-name prefix.
    pub fn instance(&self) -> &str {
        &self.supervisor.instance
    }
}

/// `lo ≤ value ≤ hi` and finite, or an error naming the field.
fn range(field: &str, value: f64, lo: f64, hi: f64, unit: &str) -> Result<(), ConfigError> {
    let accepted = if unit.is_empty() {
        format!("{lo} to {hi}")
    } else {
        format!("{lo} to {hi} ({unit})")
    };
    if !value.is_finite() {
        return Err(ConfigError::Invalid {
            field: field.to_string(),
            value: value.to_string(),
            problem: "is not a finite number".into(),
            accepted,
        });
    }
    if value < lo || value > hi {
        return Err(ConfigError::Invalid {
            field: field.to_string(),
            value: value.to_string(),
            problem: "is out of range".into(),
            accepted,
        });
    }
    Ok(())
}

/// [`range`] for each element, naming it `field[i]`.
fn range_each(
    field: &str,
    values: &[f64],
    lo: f64,
    hi: f64,
    unit: &str,
) -> Result<(), ConfigError> {
    values
        .iter()
        .enumerate()
        .try_for_each(|(i, &v)| range(&format!("{field}[{i}]"), v, lo, hi, unit))
}

fn int_range(field: &str, value: u64, lo: u64, hi: u64, what: &str) -> Result<(), ConfigError> {
    if value < lo || value > hi {
        let accepted = if what.is_empty() {
            format!("{lo} to {hi}")
        } else {
            format!("{lo} to {hi} ({what})")
        };
        return Err(ConfigError::Invalid {
            field: field.to_string(),
            value: value.to_string(),
            problem: "is out of range".into(),
            accepted,
        });
    }
    Ok(())
}

fn sign(field: &str, value: f64) -> Result<(), ConfigError> {
    if value == 1.0 || value == -1.0 {
        Ok(())
    } else {
        Err(ConfigError::Invalid {
            field: field.to_string(),
            value: value.to_string(),
            problem: "is not a sign".into(),
            accepted: "-1 or 1".into(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<StackConfig, ConfigError> {
        StackConfig::from_toml_str(text, Path::new("stack.toml"))
    }

    fn invalid_message(text: &str) -> String {
        match parse(text) {
            Err(e) => e.to_string(),
            Ok(c) => panic!("accepted {text:?} as {c:?}"),
        }
    }

    #[test]
    fn defaults_are_the_papers_run() {
        let c = StackConfig::load(None).unwrap();
        let h = c.hand_params();
        // Exact: the same bits as the library defaults.
        assert_eq!(h.object_width, 0.0517);
        assert_eq!(h.young_modulus, 0.232e6);
        assert_eq!(
            h.initial_index_joints[0],
            -40.0 * std::f64::consts::PI / 180.0
        );
        assert_eq!(h.base_half_distance, 0.065);
        assert_eq!(h.index_link_mass, [0.088, 0.088, 0.088, 0.060]);
        assert_eq!(h.joint_viscous_friction, 0.0);
        assert_eq!(h, HandParams::default());
        let g = c.stp_gains();
        assert_eq!(g.ki, 0.2);
        assert_eq!(
            (g.kp_index, g.kp_thumb, g.kd, g.integrator_sign),
            (50.0, 12.0, 1.0, -1.0)
        );
        assert_eq!(g, StpGains::default());
        assert_eq!(c.trajectory(), Trajectory::default());
        assert_eq!(c.camera(), CameraConfig::default());
        assert_eq!(
            c.integral_gains(),
            IntegralGains {
                ki: 0.6,
                sign: -1.0
            }
        );
        assert_eq!(c.substeps_per_sample(), 10);
        assert_eq!(c.control_period_s(), 0.001);
        assert_eq!(c.control_period_ns(), 1_000_000);
        assert_eq!(c.physics_step_s(), 0.001 / 10.0);
        assert_eq!(c.thumb_squeeze_rad(), 2.0 * DEG);
        assert_eq!(c.controller_kind(), ControllerKind::Stp);
        assert_eq!(c.duration_s(), 21.0);
        assert_eq!(c.total_samples(), 21_000);
        assert_eq!(c.watchdog_ns(), 20_000_000);
        assert_eq!(c.instance(), "hand");
        // An empty file is the same as no file.
        assert_eq!(parse("").unwrap(), c);
    }

    #[test]
    fn integral_controller_gets_the_motor_friction() {
        let c = parse("[controller]\nkind = \"integral\"\n").unwrap();
        assert_eq!(c.controller_kind(), ControllerKind::Integral);
        assert_eq!(c.hand_params().joint_viscous_friction, 0.1);
        assert_eq!(c.hand_params().joint_stiffness, 5.0);
        assert_eq!(StackConfig::default().hand_params().joint_stiffness, 0.0);
    }

    #[test]
    fn human_units_convert_to_si() {
        let c = parse(
            r#"
            [plant]
            object_width_mm = 60
            link_masses_index_g = [88, 88, 88, 61]
            young_modulus_mpa = 1.5
            initial_theta11_deg = -35.5
            [controller]
            kp_index_nm_per_rad = 40
            ki_stp_per_s = 0.3
            [vision]
            latency_ms = 12.5
            frame_rate_hz = 60
            noise_std_deg = 0.1
            "#,
        )
        .unwrap();
        let h = c.hand_params();
        assert_eq!(h.object_width, 0.060);
        assert_eq!(h.index_link_mass[3], 0.061);
        assert_eq!(h.young_modulus, 1.5e6);
        assert_eq!(h.initial_index_joints[0], -35.5 * DEG);
        assert_eq!(c.stp_gains().kp_index, 40.0);
        assert_eq!(c.stp_gains().ki, 0.3);
        let cam = c.camera();
        assert_eq!(cam.latency_ns, 12_500_000);
        assert_eq!(cam.frame_period_ns, 16_666_667);
        assert_eq!(cam.noise_std_rad, 0.1 * DEG);
        let c = parse(
            "[vision]\njitter_ms = 2\njitter_distribution = \"exponential\"\nburst_drop_probability = 0.01\nburst_length = 30\n",
        )
        .unwrap();
        let cam = c.camera();
        assert_eq!(cam.jitter_ns, 2_000_000);
        assert_eq!(
            cam.jitter_distribution,
            camera_model::JitterDistribution::Exponential
        );
        assert_eq!((cam.burst_drop_probability, cam.burst_length), (0.01, 30));
    }

    #[test]
    fn unknown_field_is_refused_by_name() {
        let m = invalid_message("[plant]\nobject_widht_mm = 50\n");
        assert!(m.contains("object_widht_mm"), "{m}");
        assert!(m.contains("stack.toml"), "{m}");
        // serde lists what would have been accepted.
        assert!(m.contains("object_width_mm"), "{m}");
        let m = invalid_message("[camera]\nlatency_ms = 3\n");
        assert!(m.contains("camera") && m.contains("vision"), "{m}");
        let m = invalid_message("[controller.trajectory]\nkind = \"staircase\"\nlevel_deg = [1]\n");
        assert!(m.contains("level_deg"), "{m}");
        let m = invalid_message("[controller.trajectory]\nkind = \"zigzag\"\n");
        assert!(m.contains("zigzag"), "{m}");
    }

    #[test]
    fn syntax_error_names_the_file_and_line() {
        let m = invalid_message("[plant]\nobject_width_mm = = 3\n");
        assert!(m.contains("stack.toml") && m.contains("line 2"), "{m}");
    }

    #[test]
    fn out_of_range_is_refused_with_field_value_and_range() {
        let m = invalid_message("[plant]\nobject_width_mm = -3\n");
        assert_eq!(
            m,
            "invalid configuration: plant.object_width_mm = -3 is out of range; accepted: 1 to 500 (mm)"
        );
        let e = parse("[plant]\nobject_width_mm = -3\n").unwrap_err();
        assert_eq!(e.field(), Some("plant.object_width_mm"));
        let m = invalid_message("[plant]\nlink_masses_thumb_g = [88, 0, 60]\n");
        assert!(
            m.contains("plant.link_masses_thumb_g[1] = 0 is out of range"),
            "{m}"
        );
        let m = invalid_message("[vision]\ndrop_probability = 1.5\n");
        assert!(
            m.contains("vision.drop_probability = 1.5") && m.contains("0 to 1"),
            "{m}"
        );
        let m = invalid_message("[vision]\nlatency_ms = -1\n");
        assert!(m.contains("vision.latency_ms = -1"), "{m}");
        let m = invalid_message("[plant]\nsubsteps_per_sample = 0\n");
        assert!(
            m.contains("plant.substeps_per_sample = 0") && m.contains("1 to"),
            "{m}"
        );
        let m = invalid_message("[controller.trajectory]\nkind = \"staircase\"\nlevels_deg = []\n");
        assert!(
            m.contains("controller.trajectory.levels_deg = [] is empty"),
            "{m}"
        );
        let m = invalid_message("[controller]\nstp_integrator_sign = 0.5\n");
        assert!(
            m.contains("controller.stp_integrator_sign = 0.5") && m.contains("-1 or 1"),
            "{m}"
        );
        let m = invalid_message("[realtime]\nplant_priority = 0\n");
        assert!(
            m.contains("realtime.plant_priority = 0") && m.contains("1 to 99"),
            "{m}"
        );
        let m = invalid_message("[plant]\nwatchdog_ms = 0.5\n");
        assert!(
            m.contains("plant.watchdog_ms = 0.5") && m.contains("control_period_ms"),
            "{m}"
        );
        let m = invalid_message("[supervisor]\ninstance = \"a/b\"\n");
        assert!(m.contains("supervisor.instance = \"a/b\""), "{m}");
        let m = invalid_message("[vision]\nburst_drop_probability = -0.1\n");
        assert!(m.contains("vision.burst_drop_probability = -0.1"), "{m}");
        // Range ends are accepted.
        parse("[plant]\nobject_width_mm = 500\n[vision]\ndrop_probability = 1\n").unwrap();
    }

    #[test]
    fn non_finite_values_are_refused() {
        let m = invalid_message("[plant]\nobject_width_mm = nan\n");
        assert_eq!(
            m,
            "invalid configuration: plant.object_width_mm = NaN is not a finite number; accepted: 1 to 500 (mm)"
        );
        let m = invalid_message("[controller]\nkd_nms_per_rad = inf\n");
        assert!(
            m.contains("controller.kd_nms_per_rad = inf is not a finite number"),
            "{m}"
        );
        let m = invalid_message("[vision]\nlatency_ms = -inf\n");
        assert!(m.contains("vision.latency_ms = -inf"), "{m}");
        let m = invalid_message("[controller.trajectory]\nkind = \"ramp\"\nrate_deg_per_s = nan\n");
        assert!(
            m.contains("controller.trajectory.rate_deg_per_s = NaN"),
            "{m}"
        );
    }

    #[test]
    fn effective_config_round_trips() {
        for text in [
            "",
            "[vision]\npreset = \"camera30\"\nseed = 7\n",
            "[vision]\njitter_ms = 1.5\njitter_distribution = \"normal\"\nburst_length = 3\n",
            "[controller]\nkind = \"integral\"\n[controller.trajectory]\nkind = \"sine\"\namplitude_deg = 2\n",
            "[controller.trajectory]\nkind = \"ramp\"\nend_deg = -4\n[realtime]\nplant_priority = 80\nwait_strategy = \"spin-then-block\"\n",
        ] {
            let c = parse(text).unwrap();
            let written = c.to_toml_string();
            let back = parse(&written).unwrap_or_else(|e| panic!("{e}\n{written}"));
            // The same run: every conversion agrees ...
            assert_eq!(back.hand_params(), c.hand_params());
            assert_eq!(back.camera(), c.camera());
            assert_eq!(back.trajectory(), c.trajectory());
            assert_eq!(back.realtime, c.realtime);
            // ... and the text is a fixed point.
            assert_eq!(back.to_toml_string(), written);
        }
        // Every field is written, defaults included.
        let written = StackConfig::default().to_toml_string();
        for field in [
            "object_width_mm = 51.7",
            "young_modulus_mpa = 0.232",
            "initial_theta11_deg = -40.0",
            "ki_stp_per_s = 0.2",
            "frame_rate_hz = 1000.0",
            "latency_ms = 0.0",
            "kind = \"staircase\"",
            "levels_deg = [",
            "duration_s = 21.0",
            "wait_strategy = \"block\"",
            "[realtime]",
        ] {
            assert!(written.contains(field), "{field} missing from\n{written}");
        }
    }

    #[test]
    fn presets_and_overrides() {
        let c = parse("[vision]\npreset = \"camera30\"\n").unwrap();
        assert_eq!(c.camera().frame_period_ns, 33_333_333);
        assert_eq!(c.camera().latency_ns, 100_000_000);
        assert_eq!(c.camera(), CameraConfig::camera30());
        // An explicit field wins over the preset.
        let c = parse("[vision]\npreset = \"camera30\"\nlatency_ms = 50\n").unwrap();
        assert_eq!(c.camera().latency_ns, 50_000_000);
        assert_eq!(c.camera().frame_period_ns, 33_333_333);
        let c = parse("[vision]\npreset = \"ideal\"\n").unwrap();
        assert_eq!(c.camera(), CameraConfig::default());
    }

    #[test]
    fn read_error_names_the_path() {
        let e = StackConfig::load(Some(Path::new("/nonexistent/stack.toml"))).unwrap_err();
        assert!(matches!(e, ConfigError::Read { .. }));
        assert!(e.to_string().contains("/nonexistent/stack.toml"), "{e}");
        assert_eq!(ConfigError::EXIT_CODE, 2);
    }

    #[test]
    fn decimal_shift_is_the_nearest_double() {
        assert_eq!(decimal_shift(51.7, -3), 51.7e-3);
        assert_eq!(decimal_shift(0.232, 6), 232_000.0);
        assert_eq!(decimal_shift(1e-300, -3), 1e-303);
        assert_eq!(decimal_shift(1e300, 3), 1e303);
        assert!(decimal_shift(f64::NAN, -3).is_nan());
    }
}
