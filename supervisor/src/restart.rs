//! The supervisor's restart policy for its children (`[supervisor]
//! on_child_failure`, `max_restarts`, `restart_window_s`): a controller or
//! vision process that exits (killed, crashed, non-zero exit) is started
//! again, at most `max_restarts` times within any `restart_window_s`; the
//! plant is never restarted (it holds the hand: its death ends the run
//! safely, as the drives quick-stop by themselves).

use hand_stack::config::OnChildFailure;
use hand_stack::faults::FaultProcess;

/// Whether and when a dead child is started again.
#[derive(Debug, Clone)]
pub struct RestartPolicy {
    on_failure: OnChildFailure,
    max_restarts: u32,
    window_ns: u64,
    /// Restart times, ns, per process (vision, controller).
    history: [Vec<u64>; 2],
}

impl RestartPolicy {
    /// The policy of the configuration.
    pub fn new(on_failure: OnChildFailure, max_restarts: u32, window_ns: u64) -> Self {
        Self {
            on_failure,
            max_restarts,
            window_ns,
            history: Default::default(),
        }
    }

    /// Whether `process`, dead at `now_ns`, is to be restarted; `Err` says
    /// why not (for the report). Counts the restart when it is allowed.
    pub fn allow(&mut self, process: FaultProcess, now_ns: u64) -> Result<(), String> {
        let slot = match process {
            FaultProcess::Plant => {
                return Err("the plant is never restarted: its death ends the run".into())
            }
            FaultProcess::Vision => 0,
            FaultProcess::Controller => 1,
        };
        if self.on_failure == OnChildFailure::Stop {
            return Err("supervisor.on_child_failure = \"stop\"".into());
        }
        let window = self.window_ns;
        let recent = &mut self.history[slot];
        recent.retain(|&t| now_ns.saturating_sub(t) < window);
        if recent.len() as u32 >= self.max_restarts {
            return Err(format!(
                "{} restarts within supervisor.restart_window_s = {} s already (supervisor.max_restarts)",
                recent.len(),
                window as f64 * 1e-9
            ));
        }
        recent.push(now_ns);
        Ok(())
    }
}

/// When a restarted `process` that died at `died_at_s` was back in the
/// loop, from the rows of the run: the first sample at or after its death
/// that applied a fresh command (the controller's answer) and, for vision,
/// one computed from a frame exposed after the death (a new frame). `None`
/// if it never came back within the rows. Its difference to `died_at_s`
/// is the restart's downtime, death to first accepted command.
pub fn back_in_loop_at_s(
    process: FaultProcess,
    died_at_s: f64,
    rows: &[crate::report::TimeseriesRow],
) -> Option<f64> {
    rows.iter()
        .filter(|r| r.t_s >= died_at_s && r.theta_o_measured.is_finite())
        .find(|r| match process {
            FaultProcess::Vision => r.t_s - r.estimate_age_ms * 1e-3 >= died_at_s,
            _ => true,
        })
        .map(|r| r.t_s)
}

#[cfg(test)]
mod tests {
    use super::*;

    const S: u64 = 1_000_000_000;

    #[test]
    fn restarts_are_limited_per_window_and_never_for_the_plant() {
        let mut p = RestartPolicy::new(OnChildFailure::Restart, 2, 10 * S);
        assert!(p.allow(FaultProcess::Controller, S).is_ok());
        assert!(p.allow(FaultProcess::Controller, 2 * S).is_ok());
        let e = p.allow(FaultProcess::Controller, 3 * S).unwrap_err();
        assert!(
            e.contains("2 restarts") && e.contains("max_restarts"),
            "{e}"
        );
        // Vision has its own count.
        assert!(p.allow(FaultProcess::Vision, 3 * S).is_ok());
        // Once the first restart is out of the window, one more is allowed.
        assert!(p.allow(FaultProcess::Controller, 11 * S + 1).is_ok());
        assert!(p.allow(FaultProcess::Plant, S).is_err());
    }

    #[test]
    fn the_stop_policy_restarts_nothing() {
        let mut p = RestartPolicy::new(OnChildFailure::Stop, 5, 60 * S);
        let e = p.allow(FaultProcess::Controller, S).unwrap_err();
        assert!(e.contains("on_child_failure"), "{e}");
    }

    #[test]
    fn back_in_the_loop_is_the_first_fresh_answer_after_the_death() {
        let row = |t_s: f64, fresh: bool, age_ms: f64| crate::report::TimeseriesRow {
            t_s,
            theta_o_measured: if fresh { 0.1 } else { f64::NAN },
            estimate_age_ms: age_ms,
            ..Default::default()
        };
        let rows = [
            row(1.000, true, 100.0),
            row(1.001, false, f64::NAN),
            row(1.002, true, 102.0), // an answer from the frame of 0.900 s
            row(1.003, true, 2.0),   // from a frame of 1.001 s
        ];
        let back = |p, died| back_in_loop_at_s(p, died, &rows);
        assert_eq!(back(FaultProcess::Controller, 1.0005), Some(1.002));
        assert_eq!(back(FaultProcess::Vision, 1.0005), Some(1.003));
        assert_eq!(back(FaultProcess::Controller, 2.0), None);
    }
}
