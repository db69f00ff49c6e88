//! The `[[faults]]` schedule of a real-time run, executed by the supervisor
//! on its children with signals: a stall is SIGSTOP at `at_s` and SIGCONT
//! `duration_ms` later, a kill is SIGKILL at `at_s` (the restart policy
//! then brings the process back, no earlier than `duration_ms` later). A
//! camera loss is the vision process's own to apply, in every mode.
//!
//! Times are ns since the run's start `t0`.

use hand_stack::faults::{Fault, FaultKind, FaultProcess};

/// What to do to a child.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FaultAction {
    /// SIGSTOP.
    Stop(FaultProcess),
    /// SIGCONT.
    Continue(FaultProcess),
    /// SIGKILL; a restart must wait until `not_before_ns`.
    Kill {
        /// The process.
        process: FaultProcess,
        /// The end of the scheduled downtime.
        not_before_ns: u64,
    },
}

/// The schedule as a list of timed actions, handed out as they fall due.
#[derive(Debug, Clone, Default)]
pub struct FaultDriver {
    actions: Vec<(u64, FaultAction)>,
    next: usize,
}

impl FaultDriver {
    /// The actions of `faults`, in time order (a stall's SIGCONT after its
    /// SIGSTOP even when both fall on the same instant).
    pub fn new(faults: &[Fault]) -> Self {
        let mut actions = Vec::new();
        for f in faults {
            match f.kind {
                FaultKind::Stall => {
                    actions.push((f.start_ns(), FaultAction::Stop(f.process)));
                    actions.push((f.end_ns(), FaultAction::Continue(f.process)));
                }
                FaultKind::Kill => actions.push((
                    f.start_ns(),
                    FaultAction::Kill {
                        process: f.process,
                        not_before_ns: f.end_ns(),
                    },
                )),
                FaultKind::CameraLoss => {}
            }
        }
        // Stable: entries at the same time keep the schedule's order.
        actions.sort_by_key(|(t, _)| *t);
        Self { actions, next: 0 }
    }

    /// The actions due at `now_ns`, once each.
    pub fn due(&mut self, now_ns: u64) -> &[(u64, FaultAction)] {
        let first = self.next;
        while self.next < self.actions.len() && self.actions[self.next].0 <= now_ns {
            self.next += 1;
        }
        &self.actions[first..self.next]
    }

    /// Whether every action has been handed out.
    pub fn finished(&self) -> bool {
        self.next == self.actions.len()
    }

    /// The processes stopped by a stall whose SIGCONT has not been handed
    /// out yet (to continue them when the run ends early).
    pub fn stopped(&self) -> Vec<FaultProcess> {
        let mut stopped = Vec::new();
        for (_, a) in &self.actions[..self.next] {
            match a {
                FaultAction::Stop(p) => stopped.push(*p),
                FaultAction::Continue(p) => stopped.retain(|q| q != p),
                FaultAction::Kill { .. } => {}
            }
        }
        stopped
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const S: u64 = 1_000_000_000;

    #[test]
    fn stalls_become_stop_then_continue_and_kills_carry_their_downtime() {
        let mut d = FaultDriver::new(&[
            Fault {
                at_s: 2.0,
                process: FaultProcess::Vision,
                kind: FaultKind::Kill,
                duration_ms: 100.0,
            },
            Fault {
                at_s: 1.0,
                process: FaultProcess::Controller,
                kind: FaultKind::Stall,
                duration_ms: 500.0,
            },
            Fault {
                at_s: 1.2,
                process: FaultProcess::Vision,
                kind: FaultKind::CameraLoss,
                duration_ms: 500.0,
            },
        ]);
        assert!(d.due(S - 1).is_empty());
        assert_eq!(d.due(S), [(S, FaultAction::Stop(FaultProcess::Controller))]);
        assert!(d.due(S).is_empty(), "each action once");
        assert_eq!(d.stopped(), vec![FaultProcess::Controller]);
        assert_eq!(
            d.due(3 * S),
            [
                (S + S / 2, FaultAction::Continue(FaultProcess::Controller)),
                (
                    2 * S,
                    FaultAction::Kill {
                        process: FaultProcess::Vision,
                        not_before_ns: 2 * S + S / 10
                    }
                )
            ]
        );
        assert!(d.stopped().is_empty());
        assert!(d.finished());
    }
}
