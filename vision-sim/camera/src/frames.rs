//! The camera: frame times, and for each frame its fate (lost or delivered
//! when) and its noisy orientation, from one seeded RNG.

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Exp1, StandardNormal};

use crate::{check_probability, CameraConfig, ConfigError, JitterDistribution};

/// One captured frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Frame {
    /// Frame number k, from 0.
    pub seq: u64,
    /// Nominal exposure time, epoch + k·frame_period_ns, ns.
    pub capture_ns: u64,
    /// When the estimate reaches the controller, ns; `None` if the frame
    /// is lost.
    pub delivery_ns: Option<u64>,
    /// The orientation estimate: ground truth plus noise, rad.
    pub theta_rad: f64,
}

/// The camera, without the link: captures frames at exactly
/// epoch + k·frame_period_ns and decides each frame's fate.
///
/// # Randomness
///
/// Everything comes from one ChaCha8 generator seeded with
/// `seed_from_u64(config.seed)`. Each frame draws, in this order and
/// whether or not it ends up lost:
///
/// 1. a uniform u ∈ [0, 1) for the i.i.d. drop (lost if u < drop_probability);
/// 2. a uniform for the burst start (a burst starts if it is
///    < burst_drop_probability and no burst is running);
/// 3. the unit jitter sample (uniform [0, 1), |N(0, 1)| or Exp(1)), scaled
///    by `jitter_ns`;
/// 4. a standard normal, scaled by `noise_std_rad`.
///
/// So the fate of frame k depends only on the seed, k and the jitter
/// distribution: not on how often the caller steps, and not on the scales
/// (latency, jitter_ns, probabilities, noise). Sweeps therefore compare
/// settings on common random numbers: with the same seed, a larger
/// drop_probability loses a superset of the frames, a larger jitter_ns
/// stretches the same jitter pattern.
#[derive(Debug, Clone)]
pub struct FrameSource {
    rng: ChaCha8Rng,
    seed: u64,
    epoch_ns: u64,
    frame_period_ns: u64,
    latency_ns: u64,
    jitter_ns: u64,
    drop_probability: f64,
    jitter_distribution: JitterDistribution,
    burst_drop_probability: f64,
    burst_length: u32,
    noise_std_rad: f64,
    /// Frames still to lose in the current burst, after the present one.
    burst_remaining: u32,
    next_seq: u64,
}

impl FrameSource {
    /// A camera whose frame 0 is exposed at time 0.
    ///
    /// # Panics
    /// If `config` fails [`CameraConfig::validate`].
    pub fn new(config: CameraConfig) -> Self {
        Self::starting_at(config, 0)
    }

    /// A camera whose frame 0 is exposed at `epoch_ns` on the caller's
    /// clock (for real time, where the clock does not start at 0).
    ///
    /// # Panics
    /// If `config` fails [`CameraConfig::validate`].
    pub fn starting_at(config: CameraConfig, epoch_ns: u64) -> Self {
        if let Err(e) = config.validate() {
            panic!("{e}");
        }
        Self {
            rng: ChaCha8Rng::seed_from_u64(config.seed),
            seed: config.seed,
            epoch_ns,
            frame_period_ns: config.frame_period_ns,
            latency_ns: config.latency_ns,
            jitter_ns: config.jitter_ns,
            drop_probability: config.drop_probability,
            jitter_distribution: config.jitter_distribution,
            burst_drop_probability: config.burst_drop_probability,
            burst_length: config.burst_length,
            noise_std_rad: config.noise_std_rad,
            burst_remaining: 0,
            next_seq: 0,
        }
    }

    /// The configuration now in force (with the timing of the last
    /// [`set_timing`](Self::set_timing)), for reports.
    pub fn config(&self) -> CameraConfig {
        CameraConfig {
            frame_period_ns: self.frame_period_ns,
            latency_ns: self.latency_ns,
            jitter_ns: self.jitter_ns,
            drop_probability: self.drop_probability,
            noise_std_rad: self.noise_std_rad,
            seed: self.seed,
            jitter_distribution: self.jitter_distribution,
            burst_drop_probability: self.burst_drop_probability,
            burst_length: self.burst_length,
        }
    }

    /// The exposure time of the next frame to capture, ns.
    pub fn next_capture_ns(&self) -> u64 {
        self.epoch_ns
            .saturating_add(self.next_seq.saturating_mul(self.frame_period_ns))
    }

    /// The number of the next frame to capture.
    pub fn next_seq(&self) -> u64 {
        self.next_seq
    }

    /// The latency that the next captured frame will get, ns.
    pub fn current_latency_ns(&self) -> u64 {
        self.latency_ns
    }

    /// Changes latency, jitter scale and drop probability from the next
    /// captured frame on; frames already captured keep their fate (a frame
    /// in flight does not speed up because the link got faster).
    pub fn set_timing(
        &mut self,
        latency_ns: u64,
        jitter_ns: u64,
        drop_probability: f64,
    ) -> Result<(), ConfigError> {
        check_probability("drop_probability", drop_probability)?;
        self.latency_ns = latency_ns;
        self.jitter_ns = jitter_ns;
        self.drop_probability = drop_probability;
        Ok(())
    }

    /// Captures the next frame, exposed at [`next_capture_ns`](Self::next_capture_ns),
    /// of an object at orientation `theta_truth_rad`, and draws its fate.
    pub fn capture(&mut self, theta_truth_rad: f64) -> Frame {
        let seq = self.next_seq;
        let capture_ns = self.next_capture_ns();
        self.next_seq += 1;

        // The fixed draw order of the type's documentation.
        let u_drop: f64 = self.rng.random();
        let u_burst: f64 = self.rng.random();
        let unit_jitter: f64 = match self.jitter_distribution {
            // The adversary draws nothing, but the draw keeps every other
            // number of the stream where the uniform camera has it.
            JitterDistribution::Uniform | JitterDistribution::Adversarial => self.rng.random(),
            JitterDistribution::Normal => {
                let z: f64 = StandardNormal.sample(&mut self.rng);
                z.abs()
            }
            JitterDistribution::Exponential => Exp1.sample(&mut self.rng),
        };
        let z_noise: f64 = StandardNormal.sample(&mut self.rng);

        let in_burst = if self.burst_remaining > 0 {
            self.burst_remaining -= 1;
            true
        } else if self.burst_length > 0 && u_burst < self.burst_drop_probability {
            self.burst_remaining = self.burst_length - 1;
            true
        } else {
            false
        };
        let lost = in_burst || u_drop < self.drop_probability;

        let jitter_ns = match self.jitter_distribution {
            // floor(u·(J + 1)) is uniform over the integers 0..=J; the min
            // guards the rounding of u·(J + 1) for J near 2^53.
            JitterDistribution::Uniform => {
                ((unit_jitter * (self.jitter_ns as f64 + 1.0)).floor() as u64).min(self.jitter_ns)
            }
            // `as` saturates, so even an absurd tail stays a valid u64.
            JitterDistribution::Normal | JitterDistribution::Exponential => {
                (unit_jitter * self.jitter_ns as f64).round() as u64
            }
            // Available from capture + latency on; the delay line's
            // adversary decides when (and whether) it is used.
            JitterDistribution::Adversarial => 0,
        };
        let delivery_ns = (!lost).then(|| {
            capture_ns
                .saturating_add(self.latency_ns)
                .saturating_add(jitter_ns)
        });
        Frame {
            seq,
            capture_ns,
            delivery_ns,
            theta_rad: theta_truth_rad + self.noise_std_rad * z_noise,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frames(config: CameraConfig, n: usize) -> Vec<Frame> {
        let mut src = FrameSource::new(config);
        (0..n).map(|_| src.capture(0.0)).collect()
    }

    fn lost(f: &[Frame]) -> Vec<bool> {
        f.iter().map(|f| f.delivery_ns.is_none()).collect()
    }

    #[test]
    fn ideal_camera_frame_times_and_values() {
        let mut src = FrameSource::new(CameraConfig::default());
        for k in 0..5u64 {
            assert_eq!(src.next_capture_ns(), k * 1_000_000);
            let f = src.capture(0.1 * k as f64);
            assert_eq!(
                f,
                Frame {
                    seq: k,
                    capture_ns: k * 1_000_000,
                    delivery_ns: Some(k * 1_000_000),
                    theta_rad: 0.1 * k as f64
                }
            );
        }
        let mut late = FrameSource::starting_at(CameraConfig::camera30(), 5_000_000_000);
        assert_eq!(late.capture(0.0).delivery_ns, Some(5_100_000_000));
        assert_eq!(late.capture(0.0).capture_ns, 5_033_333_333);
    }

    #[test]
    fn iid_drop_rate_matches_the_probability() {
        let n = 200_000;
        for p in [0.02, 0.1, 0.5] {
            let f = frames(
                CameraConfig {
                    drop_probability: p,
                    ..CameraConfig::default()
                },
                n,
            );
            let rate = lost(&f).iter().filter(|&&l| l).count() as f64 / n as f64;
            // 5 standard deviations of a binomial proportion.
            let tol = 5.0 * (p * (1.0 - p) / n as f64).sqrt();
            assert!((rate - p).abs() < tol, "p {p}: rate {rate}");
        }
        assert!(lost(&frames(
            CameraConfig {
                drop_probability: 1.0,
                ..CameraConfig::default()
            },
            1000
        ))
        .iter()
        .all(|&l| l));
    }

    #[test]
    fn bursts_come_in_whole_runs_at_the_expected_rate() {
        let (q, len, n) = (0.01, 10u32, 200_000);
        let f = frames(
            CameraConfig {
                burst_drop_probability: q,
                burst_length: len,
                ..CameraConfig::default()
            },
            n,
        );
        let l = lost(&f);
        // Only burst drops: every maximal run of lost frames is a whole
        // number of bursts (bursts may follow each other back to back),
        // except possibly the one cut by the end of the record.
        let mut run = 0u32;
        let mut runs = 0;
        for &x in &l {
            if x {
                run += 1;
            } else if run > 0 {
                assert_eq!(run % len, 0, "run of {run}");
                run = 0;
                runs += 1;
            }
        }
        assert!(runs > 1000, "{runs} runs");
        // A renewal cycle: a geometric wait with mean (1 − q)/q kept frames,
        // then `len` lost ones.
        let expected = f64::from(len) * q / (f64::from(len) * q + 1.0 - q);
        let rate = l.iter().filter(|&&x| x).count() as f64 / n as f64;
        assert!(
            (rate - expected).abs() < 0.01,
            "rate {rate}, expected {expected}"
        );
    }

    #[test]
    fn same_seed_same_frames_other_seed_other_frames() {
        let cfg = CameraConfig {
            jitter_ns: 5_000_000,
            drop_probability: 0.2,
            noise_std_rad: 1e-3,
            burst_drop_probability: 0.01,
            burst_length: 3,
            ..CameraConfig::camera30()
        };
        let a = frames(cfg, 500);
        assert_eq!(a, frames(cfg, 500));
        let b = frames(CameraConfig { seed: 2, ..cfg }, 500);
        assert_ne!(lost(&a), lost(&b));
        assert_ne!(
            a.iter().map(|f| f.theta_rad).collect::<Vec<_>>(),
            b.iter().map(|f| f.theta_rad).collect::<Vec<_>>()
        );
        let da: Vec<_> = a.iter().filter_map(|f| f.delivery_ns).take(50).collect();
        let db: Vec<_> = b.iter().filter_map(|f| f.delivery_ns).take(50).collect();
        assert_ne!(da, db);
    }

    #[test]
    fn common_random_numbers_across_scales() {
        let base = CameraConfig {
            jitter_ns: 1_000_000,
            noise_std_rad: 1e-3,
            ..CameraConfig::camera30()
        };
        let low = frames(
            CameraConfig {
                drop_probability: 0.1,
                ..base
            },
            2000,
        );
        let high = frames(
            CameraConfig {
                drop_probability: 0.3,
                jitter_ns: 2_000_000,
                ..base
            },
            2000,
        );
        for (a, b) in low.iter().zip(&high) {
            // A frame lost at p = 0.1 is lost at p = 0.3 too.
            assert!(
                a.delivery_ns.is_some() || b.delivery_ns.is_none(),
                "frame {}",
                a.seq
            );
            assert_eq!(a.theta_rad, b.theta_rad);
        }
        // Same jitter pattern, twice the scale (uniform: within the
        // integer flooring).
        for (a, b) in low.iter().zip(&high) {
            if let (Some(da), Some(db)) = (a.delivery_ns, b.delivery_ns) {
                let (ja, jb) = (
                    da - a.capture_ns - 100_000_000,
                    db - b.capture_ns - 100_000_000,
                );
                assert!(jb.abs_diff(2 * ja) <= 2, "{ja} {jb}");
            }
        }
    }

    fn jitters(dist: JitterDistribution, scale: u64, n: usize) -> Vec<f64> {
        let cfg = CameraConfig {
            latency_ns: 7,
            jitter_ns: scale,
            jitter_distribution: dist,
            ..CameraConfig::default()
        };
        frames(cfg, n)
            .iter()
            .map(|f| (f.delivery_ns.unwrap() - f.capture_ns - 7) as f64)
            .collect()
    }

    fn mean(x: &[f64]) -> f64 {
        x.iter().sum::<f64>() / x.len() as f64
    }

    #[test]
    fn jitter_distributions_have_their_means_and_supports() {
        let (n, j) = (100_000, 1_000_000u64);
        let jf = j as f64;
        let u = jitters(JitterDistribution::Uniform, j, n);
        assert!(u.iter().all(|&x| (0.0..=jf).contains(&x)));
        assert!((mean(&u) / jf - 0.5).abs() < 0.005);
        // Both ends of the integer range are reached with a small scale.
        let small = jitters(JitterDistribution::Uniform, 3, 1000);
        for v in 0..=3 {
            assert!(small.contains(&f64::from(v)), "never {v}");
        }
        let h = jitters(JitterDistribution::Normal, j, n);
        assert!(h.iter().all(|&x| x >= 0.0));
        let half_normal_mean = (2.0 / std::f64::consts::PI).sqrt();
        assert!(
            (mean(&h) / jf - half_normal_mean).abs() < 0.01,
            "{}",
            mean(&h) / jf
        );
        // Folded, not clipped: no point mass at zero.
        assert!(h.iter().filter(|&&x| x == 0.0).count() < 10);
        let e = jitters(JitterDistribution::Exponential, j, n);
        assert!(e.iter().all(|&x| x >= 0.0));
        assert!((mean(&e) / jf - 1.0).abs() < 0.02, "{}", mean(&e) / jf);
        assert!(e.iter().any(|&x| x > 5.0 * jf));
        assert!(jitters(JitterDistribution::Exponential, 0, 100)
            .iter()
            .all(|&x| x == 0.0));
    }

    #[test]
    fn noise_is_gaussian_with_the_configured_std() {
        let cfg = CameraConfig {
            noise_std_rad: 2e-3,
            ..CameraConfig::default()
        };
        let mut src = FrameSource::new(cfg);
        let e: Vec<f64> = (0..100_000)
            .map(|_| src.capture(0.3).theta_rad - 0.3)
            .collect();
        let m = mean(&e);
        let sd = (e.iter().map(|x| (x - m).powi(2)).sum::<f64>() / e.len() as f64).sqrt();
        assert!(m.abs() < 5.0 * 2e-3 / (e.len() as f64).sqrt(), "mean {m}");
        assert!((sd / 2e-3 - 1.0).abs() < 0.01, "sd {sd}");
        let within_1sd = e.iter().filter(|x| x.abs() < 2e-3).count() as f64 / e.len() as f64;
        assert!((within_1sd - 0.6827).abs() < 0.01, "{within_1sd}");
    }

    #[test]
    fn set_timing_applies_from_the_next_frame_and_refuses_bad_probabilities() {
        let mut src = FrameSource::new(CameraConfig::camera30());
        assert_eq!(src.capture(0.0).delivery_ns, Some(100_000_000));
        src.set_timing(10_000_000, 0, 0.0).unwrap();
        assert_eq!(src.current_latency_ns(), 10_000_000);
        assert_eq!(src.capture(0.0).delivery_ns, Some(33_333_333 + 10_000_000));
        let e = src.set_timing(0, 0, -0.1).unwrap_err();
        assert_eq!(e.field, "drop_probability");
        assert_eq!(
            src.current_latency_ns(),
            10_000_000,
            "a refused change changes nothing"
        );
    }

    #[test]
    #[should_panic(expected = "frame_period_ns")]
    fn new_refuses_an_invalid_config() {
        let _ = FrameSource::new(CameraConfig {
            frame_period_ns: 0,
            ..CameraConfig::default()
        });
    }
}
