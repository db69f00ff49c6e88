//! The camera and orientation estimator as a pure, seeded model.
//!
//! Times are integer nanoseconds on whatever clock the caller runs
//! (simulated time in lockstep, CLOCK_MONOTONIC in real time), so the same
//! delay line serves both and simulated runs are exact.
//!
//! - [`CameraConfig`] — what the camera does: frame rate, latency, jitter
//!   (and its distribution), i.i.d. and burst drops, noise, seed.
//! - [`FrameSource`] — the camera alone: it captures frame k at its nominal
//!   time and decides, from the seeded RNG, its delivery time (or its loss)
//!   and its noisy orientation estimate.
//! - [`DelayLine`] — the camera plus the link to the controller: frames in
//!   flight in a bounded ring, and the newest delivered [`Estimate`].
//!
//! - [`Renderer`] and [`estimate_orientation`] — the image path: a mono8
//!   frame of the object as a camera above the hand plane sees it
//!   (anti-aliased edges, sensor noise, blur), and θ_o recovered from the
//!   principal axis of its image moments.
//!
//! The delay line's own estimate is the ground truth plus Gaussian noise
//! (estimator mode `truth`): exact, for tests and delay studies whose
//! subject is the timing of the measurement. The image path replaces it
//! where the estimator's own error matters.
//!
//! Pure code: no clock, no I/O, no allocation after construction.

mod delay;
pub mod estimator;
mod frames;
pub mod image;

pub use delay::{adversary_choice, Counters, DelayLine, Estimate};
pub use estimator::{estimate_orientation, EstimatorConfig, OrientationEstimate};
pub use frames::{Frame, FrameSource};
pub use image::{CameraModel, ImageConfig, ImageError, Renderer};

use std::fmt;

/// How the jitter added to the latency is distributed. `jitter_ns` of
/// [`CameraConfig`] is the scale of each.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[cfg_attr(
    feature = "serde",
    derive(serde::Serialize, serde::Deserialize),
    serde(rename_all = "lowercase")
)]
pub enum JitterDistribution {
    /// Uniform over the integers [0, jitter_ns]: bounded, the simplest model
    /// of a frame grabber that waits for a free slot.
    #[default]
    Uniform,
    /// Half-normal: |N(0, jitter_ns²)|, mean ≈ 0.80·jitter_ns. Folded rather
    /// than clipped at zero: clipping would put half of all frames at
    /// exactly zero jitter, a point mass no real link shows.
    Normal,
    /// Exponential with mean jitter_ns: the long tail of a loaded
    /// processing pipeline or network.
    Exponential,
    /// No draw: an adversary picks, at every step, which frame the
    /// controller sees among those aged [latency, latency + jitter_ns],
    /// never one older than the frame in use (frames stay in exposure
    /// order), so as to push the error away from zero (see
    /// [`adversary_choice`]). The worst case of every delay bounded so,
    /// for the study of a loop's margin under time-varying delay.
    Adversarial,
}

/// What the camera does. The default is the paper's ideal sensing: a frame
/// every control sample (1 kHz), no latency, no jitter, no drops, no noise.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraConfig {
    /// Time between frame captures, ns.
    pub frame_period_ns: u64,
    /// Fixed capture-to-delivery latency, ns.
    pub latency_ns: u64,
    /// Scale of the jitter added to the latency, ns (see
    /// `jitter_distribution`; for the default, uniform in [0, jitter_ns]).
    pub jitter_ns: u64,
    /// Probability that a frame is lost, i.i.d. per frame, in [0, 1].
    pub drop_probability: f64,
    /// Standard deviation of the Gaussian noise on the estimated θ_o, rad.
    pub noise_std_rad: f64,
    /// Seed of the random number generator (jitter, drops, noise).
    pub seed: u64,
    /// Distribution of the jitter.
    pub jitter_distribution: JitterDistribution,
    /// Probability that a burst of lost frames starts at a frame (outside a
    /// burst), in [0, 1]. Bursts model an occlusion or a stalled link,
    /// which i.i.d. drops do not: what hurts an integrator is a long gap.
    pub burst_drop_probability: f64,
    /// Frames lost per burst, the starting frame included; 0 disables
    /// bursts.
    pub burst_length: u32,
}

impl Default for CameraConfig {
    fn default() -> Self {
        Self {
            frame_period_ns: 1_000_000,
            latency_ns: 0,
            jitter_ns: 0,
            drop_probability: 0.0,
            noise_std_rad: 0.0,
            seed: 1,
            jitter_distribution: JitterDistribution::Uniform,
            burst_drop_probability: 0.0,
            burst_length: 0,
        }
    }
}

impl CameraConfig {
    /// A real camera: 30 Hz, 100 ms latency.
    pub fn camera30() -> Self {
        Self {
            frame_period_ns: 33_333_333,
            latency_ns: 100_000_000,
            ..Self::default()
        }
    }

    /// Checks every field, so that a bad configuration is refused before
    /// anything runs, with the field, its value and what is accepted.
    /// [`DelayLine::new`] and [`FrameSource::new`] panic on what this
    /// refuses.
    pub fn validate(&self) -> Result<(), ConfigError> {
        if self.frame_period_ns == 0 {
            return Err(ConfigError::new(
                "frame_period_ns",
                self.frame_period_ns,
                "an integer > 0",
            ));
        }
        check_probability("drop_probability", self.drop_probability)?;
        check_probability("burst_drop_probability", self.burst_drop_probability)?;
        if !(self.noise_std_rad.is_finite() && self.noise_std_rad >= 0.0) {
            return Err(ConfigError::new(
                "noise_std_rad",
                self.noise_std_rad,
                "a finite number >= 0",
            ));
        }
        Ok(())
    }
}

fn check_probability(field: &'static str, p: f64) -> Result<(), ConfigError> {
    if (0.0..=1.0).contains(&p) {
        Ok(())
    } else {
        Err(ConfigError::new(field, p, "a probability in [0, 1]"))
    }
}

/// A refused camera setting: which field, its value, and what would be
/// accepted.
#[derive(Debug, Clone, PartialEq)]
pub struct ConfigError {
    /// The field of [`CameraConfig`] (or the `set_timing` argument).
    pub field: &'static str,
    /// The refused value, as written by `Display`.
    pub value: String,
    /// What the field accepts.
    pub expected: &'static str,
}

impl ConfigError {
    fn new(field: &'static str, value: impl fmt::Display, expected: &'static str) -> Self {
        Self {
            field,
            value: value.to_string(),
            expected,
        }
    }
}

impl fmt::Display for ConfigError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "camera: {} = {} refused: expected {}",
            self.field, self.value, self.expected
        )
    }
}

impl std::error::Error for ConfigError {}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn validate_accepts_the_presets_and_names_the_bad_field() {
        assert_eq!(CameraConfig::default().validate(), Ok(()));
        assert_eq!(CameraConfig::camera30().validate(), Ok(()));
        let bad = CameraConfig {
            frame_period_ns: 0,
            ..CameraConfig::default()
        };
        assert_eq!(bad.validate().unwrap_err().field, "frame_period_ns");
        let bad = CameraConfig {
            drop_probability: 1.5,
            ..CameraConfig::default()
        };
        let e = bad.validate().unwrap_err();
        assert_eq!((e.field, e.value.as_str()), ("drop_probability", "1.5"));
        let bad = CameraConfig {
            burst_drop_probability: f64::NAN,
            ..CameraConfig::default()
        };
        assert_eq!(bad.validate().unwrap_err().field, "burst_drop_probability");
        let bad = CameraConfig {
            noise_std_rad: -1e-3,
            ..CameraConfig::default()
        };
        assert!(bad
            .validate()
            .unwrap_err()
            .to_string()
            .contains("noise_std_rad = -0.001"));
    }
}
