//! Evaluation of the desired-orientation trajectories.

use crate::Trajectory;

impl Trajectory {
    /// The desired object orientation θ_o^d at `t_s` seconds after the start
    /// of the run, rad.
    ///
    /// Every shape is right-continuous: at the exact time of a staircase
    /// step the new level already applies, so a controller sampling at
    /// k·dt sees the step in the sample whose time equals the step time
    /// (no half-sample ambiguity between processes that compute the time
    /// slightly differently, as long as they agree with [`step_times_s`]).
    ///
    /// Pure and allocation-free; the configuration is assumed valid (the
    /// supervisor validates it). Degenerate values still give a defined
    /// result rather than a NaN: an empty staircase is 0, a non-positive
    /// step period puts every step at `first_step_s`, a zero ramp rate holds
    /// `start_rad`.
    ///
    /// [`step_times_s`]: Trajectory::step_times_s
    pub fn desired(&self, t_s: f64) -> f64 {
        match self {
            Trajectory::Staircase {
                levels_rad,
                first_step_s,
                step_period_s,
            } => match levels_rad.len() {
                0 => 0.0,
                n => levels_rad[steps_taken(t_s, *first_step_s, *step_period_s, n - 1)],
            },
            Trajectory::Ramp {
                start_rad,
                end_rad,
                start_s,
                rate_rad_per_s,
            } => {
                if t_s <= *start_s {
                    return *start_rad;
                }
                // The rate's magnitude is used towards `end_rad`, whatever
                // its sign: a ramp that runs away from its end would never
                // reach it, which is never what the configuration means.
                let travelled = rate_rad_per_s.abs() * (t_s - start_s);
                let span = end_rad - start_rad;
                if travelled >= span.abs() {
                    *end_rad
                } else {
                    start_rad + travelled.copysign(span)
                }
            }
            Trajectory::Sine {
                offset_rad,
                amplitude_rad,
                frequency_hz,
                start_s,
            } => {
                if t_s < *start_s {
                    *offset_rad
                } else {
                    let phase = std::f64::consts::TAU * frequency_hz * (t_s - start_s);
                    offset_rad + amplitude_rad * phase.sin()
                }
            }
        }
    }

    /// The times at which a staircase jumps, s, in increasing order (one per
    /// level after the first); empty for the continuous shapes.
    ///
    /// Used to align reports and step-response metrics with the
    /// trajectory; [`desired`](Trajectory::desired) uses exactly these
    /// values, so `desired(step_times_s()[k])` is level k + 1.
    pub fn step_times_s(&self) -> Vec<f64> {
        match self {
            Trajectory::Staircase {
                levels_rad,
                first_step_s,
                step_period_s,
            } => (0..levels_rad.len().saturating_sub(1))
                .map(|k| step_time(*first_step_s, *step_period_s, k))
                .collect(),
            Trajectory::Ramp { .. } | Trajectory::Sine { .. } => Vec::new(),
        }
    }
}

/// Time of step `k` (0-based): the single formula both the level lookup and
/// [`Trajectory::step_times_s`] use, so that they agree to the last bit.
fn step_time(first_s: f64, period_s: f64, k: usize) -> f64 {
    if period_s > 0.0 {
        first_s + k as f64 * period_s
    } else {
        first_s
    }
}

/// How many of the `max_steps` steps have happened by `t_s` (steps at
/// `step_time(.., k)`, inclusive).
fn steps_taken(t_s: f64, first_s: f64, period_s: f64, max_steps: usize) -> usize {
    // A first guess by division, then corrected against the exact step
    // times: the division alone can land one below an integer that the
    // product `first + k·period` reaches exactly (e.g. first 0.1, period
    // 0.1), which would make a sample at a step time see the old level.
    let mut n = if period_s > 0.0 && t_s >= first_s {
        let guess = ((t_s - first_s) / period_s).floor() + 1.0;
        if guess.is_finite() {
            (guess as usize).min(max_steps)
        } else {
            max_steps
        }
    } else {
        0
    };
    while n < max_steps && step_time(first_s, period_s, n) <= t_s {
        n += 1;
    }
    while n > 0 && step_time(first_s, period_s, n - 1) > t_s {
        n -= 1;
    }
    n
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_staircase_levels_around_every_edge() {
        let tr = Trajectory::default();
        assert_eq!(tr.step_times_s(), vec![1.0, 6.0, 11.0, 16.0]);
        let levels = [
            0.0,
            3.0_f64.to_radians(),
            6.0_f64.to_radians(),
            2.0_f64.to_radians(),
            -3.0_f64.to_radians(),
        ];
        assert_eq!(tr.desired(-1.0), 0.0);
        assert_eq!(tr.desired(0.0), 0.0);
        for (k, &t) in tr.step_times_s().iter().enumerate() {
            // Just before: the old level; at the edge and after: the new one.
            assert_eq!(tr.desired(t - 1e-9), levels[k], "before step {k}");
            assert_eq!(tr.desired(t), levels[k + 1], "at step {k}");
            assert_eq!(tr.desired(t + 1e-9), levels[k + 1], "after step {k}");
            assert_eq!(tr.desired(t + 2.5), levels[k + 1], "mid-level {k}");
        }
        // The last level is held for ever.
        assert_eq!(tr.desired(1e6), -3.0_f64.to_radians());
    }

    #[test]
    fn staircase_edges_on_a_sample_grid() {
        // The controller computes t = k·1 ms; the step at 6 s must show in
        // sample 6000 exactly, not 5999 or 6001.
        let tr = Trajectory::default();
        let at = |k: u32| tr.desired(f64::from(k) * 1e-3);
        assert_eq!(at(5999), 3.0_f64.to_radians());
        assert_eq!(at(6000), 6.0_f64.to_radians());
        assert_eq!(at(999), 0.0);
        assert_eq!(at(1000), 3.0_f64.to_radians());
    }

    #[test]
    fn staircase_agrees_with_its_step_times_when_division_rounds_down() {
        // 0.1 + k·0.1 and (t − 0.1)/0.1 disagree by one ulp for some k.
        let tr = Trajectory::Staircase {
            levels_rad: (0..40).map(f64::from).collect(),
            first_step_s: 0.1,
            step_period_s: 0.1,
        };
        for (k, &t) in tr.step_times_s().iter().enumerate() {
            assert_eq!(tr.desired(t), (k + 1) as f64, "at step {k}, t = {t}");
            let before = f64::from_bits(t.to_bits() - 1);
            assert_eq!(tr.desired(before), k as f64, "just before step {k}");
        }
    }

    #[test]
    fn degenerate_staircases() {
        let empty = Trajectory::Staircase {
            levels_rad: vec![],
            first_step_s: 1.0,
            step_period_s: 5.0,
        };
        assert_eq!(empty.desired(3.0), 0.0);
        assert!(empty.step_times_s().is_empty());
        let one = Trajectory::Staircase {
            levels_rad: vec![0.5],
            first_step_s: 1.0,
            step_period_s: 5.0,
        };
        assert_eq!(one.desired(100.0), 0.5);
        assert!(one.step_times_s().is_empty());
        let zero_period = Trajectory::Staircase {
            levels_rad: vec![0.0, 1.0, 2.0],
            first_step_s: 1.0,
            step_period_s: 0.0,
        };
        assert_eq!(zero_period.desired(0.5), 0.0);
        assert_eq!(zero_period.desired(1.0), 2.0);
        assert_eq!(zero_period.step_times_s(), vec![1.0, 1.0]);
    }

    #[test]
    fn ramp_holds_rises_and_saturates() {
        let up = Trajectory::Ramp {
            start_rad: 0.01,
            end_rad: 0.05,
            start_s: 2.0,
            rate_rad_per_s: 0.02,
        };
        assert_eq!(up.desired(0.0), 0.01);
        assert_eq!(up.desired(2.0), 0.01);
        assert!((up.desired(3.0) - 0.03).abs() < 1e-15);
        assert!((up.desired(3.5) - 0.04).abs() < 1e-15);
        assert_eq!(up.desired(4.0), 0.05);
        assert_eq!(up.desired(4.0001), 0.05);
        assert_eq!(up.desired(1e9), 0.05);
        assert!(up.step_times_s().is_empty());

        // Downwards, with the rate given either positive or negative.
        for rate in [0.1, -0.1] {
            let down = Trajectory::Ramp {
                start_rad: 0.0,
                end_rad: -0.05,
                start_s: 0.0,
                rate_rad_per_s: rate,
            };
            assert!((down.desired(0.2) + 0.02).abs() < 1e-15, "rate {rate}");
            assert_eq!(down.desired(0.5), -0.05);
            assert_eq!(down.desired(10.0), -0.05);
        }
        let still = Trajectory::Ramp {
            start_rad: 0.2,
            end_rad: 0.3,
            start_s: 0.0,
            rate_rad_per_s: 0.0,
        };
        assert_eq!(still.desired(100.0), 0.2);
    }

    #[test]
    fn sine_offset_amplitude_frequency_and_start() {
        let s = Trajectory::Sine {
            offset_rad: 0.01,
            amplitude_rad: 0.02,
            frequency_hz: 0.5,
            start_s: 1.0,
        };
        assert_eq!(s.desired(0.0), 0.01);
        assert_eq!(s.desired(1.0), 0.01);
        // Quarter period (0.5 s) after the start: the crest.
        assert!((s.desired(1.5) - 0.03).abs() < 1e-15);
        assert!((s.desired(2.0) - 0.01).abs() < 1e-15);
        assert!((s.desired(2.5) + 0.01).abs() < 1e-15);
        assert!((s.desired(3.0) - 0.01).abs() < 1e-15);
        assert!((s.desired(1.25) - (0.01 + 0.02 * std::f64::consts::FRAC_1_SQRT_2)).abs() < 1e-15);
        assert!(s.step_times_s().is_empty());
    }
}
