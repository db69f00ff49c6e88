//! The camera and orientation estimator as a pure, seeded model.
//!
//! Times are integer nanoseconds on whatever clock the caller runs
//! (simulated time in lockstep, CLOCK_MONOTONIC in real time), so the same
//! delay line serves both and simulated runs are exact.

/// What the camera does. The default is the paper's ideal sensing: a frame
/// every control sample (1 kHz), no latency, no jitter, no drops, no noise.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraConfig {
    /// Time between frame captures, ns.
    pub frame_period_ns: u64,
    /// Fixed capture-to-delivery latency, ns.
    pub latency_ns: u64,
    /// Jitter added to the latency: uniform in [0, jitter_ns], ns.
    pub jitter_ns: u64,
    /// Probability that a frame is lost, in [0, 1].
    pub drop_probability: f64,
    /// Standard deviation of the Gaussian noise on the estimated θ_o, rad.
    pub noise_std_rad: f64,
    /// Seed of the random number generator (jitter, drops, noise).
    pub seed: u64,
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
        }
    }
}

impl CameraConfig {
    /// A real camera: 30 Hz, 100 ms latency.
    pub fn camera30() -> Self {
        Self { frame_period_ns: 33_333_333, latency_ns: 100_000_000, ..Self::default() }
    }
}
