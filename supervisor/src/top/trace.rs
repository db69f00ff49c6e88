//! The scrolling charts' points: θ_o, θ_o^d and the joint errors over the
//! last [`WINDOW_S`] of the run, from the plant's newest state and the
//! controller's newest command at each refresh.

use std::collections::VecDeque;

use hand_bus::{PlantState, TorqueCommand};

/// The charts' time window, s.
pub const WINDOW_S: f64 = 20.0;

/// One refresh's point, degrees against the run's time in s.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TracePoint {
    /// Time of the state, s since the first state seen.
    pub t_s: f64,
    /// θ_o.
    pub theta_o_deg: f64,
    /// θ_o^d.
    pub theta_o_desired_deg: f64,
    /// θ₁₁ − θ₁₁^d (NaN for a controller without set-points).
    pub e11_deg: f64,
    /// θ₂₁ − θ₂₁^d.
    pub e21_deg: f64,
}

/// The points of the window.
#[derive(Debug, Default)]
pub struct Trace {
    points: VecDeque<TracePoint>,
    last_seq: Option<u64>,
    first_sample_ns: Option<u64>,
    command: Option<TorqueCommand>,
}

impl Trace {
    /// Takes the newest command (its set-points) and state; a state already
    /// taken adds nothing.
    pub fn push(&mut self, state: Option<PlantState>, command: Option<TorqueCommand>) {
        if command.is_some() {
            self.command = command;
        }
        let (Some(s), Some(c)) = (state, self.command) else {
            return;
        };
        if self.last_seq == Some(s.seq) {
            return;
        }
        self.last_seq = Some(s.seq);
        let t0 = *self.first_sample_ns.get_or_insert(s.t_sample_ns);
        let t_s = s.t_sample_ns.saturating_sub(t0) as f64 * 1e-9;
        self.points.push_back(TracePoint {
            t_s,
            theta_o_deg: s.theta_o.to_degrees(),
            theta_o_desired_deg: c.theta_o_desired.to_degrees(),
            e11_deg: (s.theta11 - c.theta11_desired).to_degrees(),
            e21_deg: (s.theta21 - c.theta21_desired).to_degrees(),
        });
        while self.points.front().is_some_and(|p| p.t_s < t_s - WINDOW_S) {
            self.points.pop_front();
        }
    }

    /// The points, oldest first.
    pub fn points(&self) -> impl Iterator<Item = &TracePoint> {
        self.points.iter()
    }

    /// The newest point.
    pub fn last(&self) -> Option<&TracePoint> {
        self.points.back()
    }

    /// The window's time range, s.
    pub fn time_range(&self) -> (f64, f64) {
        let end = self.last().map_or(WINDOW_S, |p| p.t_s.max(WINDOW_S));
        (end - WINDOW_S, end)
    }

    /// The range of `f` over the window, padded, never empty.
    pub fn range(&self, f: impl Fn(&TracePoint) -> [f64; 2]) -> (f64, f64) {
        let (lo, hi) = self
            .points
            .iter()
            .flat_map(&f)
            .filter(|v| v.is_finite())
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
                (lo.min(v), hi.max(v))
            });
        if !lo.is_finite() {
            return (-1.0, 1.0);
        }
        let pad = ((hi - lo) * 0.1).max(0.05);
        (lo - pad, hi + pad)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_window_scrolls_and_repeats_are_left_out() {
        let mut t = Trace::default();
        let c = TorqueCommand {
            theta_o_desired: 3f64.to_radians(),
            theta11_desired: 0.1,
            ..Default::default()
        };
        t.push(
            Some(PlantState {
                seq: 1,
                ..Default::default()
            }),
            None,
        );
        assert_eq!(t.points().count(), 0, "no command yet");
        for k in 1..=300u64 {
            let s = PlantState {
                seq: k,
                t_sample_ns: k * 125_000_000,
                theta11: 0.1,
                ..Default::default()
            };
            t.push(Some(s), Some(c));
            t.push(Some(s), None);
        }
        // 0.125 s apart, 20 s kept: 161 points, the newest at 37.375 s.
        assert_eq!(t.points().count(), 161);
        let last = *t.last().unwrap();
        assert_eq!(last.t_s, 37.375);
        assert!((last.theta_o_desired_deg - 3.0).abs() < 1e-12);
        assert_eq!(last.e11_deg, 0.0);
        assert_eq!(t.time_range(), (last.t_s - WINDOW_S, last.t_s));
        let (lo, hi) = t.range(|p| [p.theta_o_deg, p.theta_o_desired_deg]);
        assert!(lo < 0.0 && hi > 3.0);
    }
}
