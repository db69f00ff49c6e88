//! What replay presents to the controller, built from a recording: for
//! every recorded command, in the recorded order, the state it answered
//! and the estimate it used, grouped by the controller process that sent
//! them (a restart begins a new lifetime, its commands numbered from 0
//! again). Pure: no bus, no file.

use std::collections::HashMap;

use hand_bus::{PlantState, TorqueCommand, VisionEstimate, NOT_MEASURED};

/// The topics replay reads from a recording, each in its recorded order.
#[derive(Debug, Clone, Default)]
pub struct Recording {
    /// The plant's states.
    pub states: Vec<PlantState>,
    /// Vision's estimates.
    pub estimates: Vec<VisionEstimate>,
    /// The controller's commands.
    pub commands: Vec<TorqueCommand>,
}

/// One decision to make again: what the controller is shown, and what it
/// commanded in the recorded run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Presentation {
    /// The state answered, with `t_sample_ns` set to the decision's clock
    /// reading (the recorded command's `t_computed_ns`).
    pub state: PlantState,
    /// The estimate used, answering that state; `valid = 0` for none.
    pub estimate: VisionEstimate,
    /// The recorded command.
    pub recorded: TorqueCommand,
}

/// The decisions of one controller process, in order.
pub type Lifetime = Vec<Presentation>;

/// Why a recording cannot be replayed.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum InputError {
    /// No command at all.
    #[error("the recording holds no controller command: there is nothing to replay")]
    NoCommands,
    /// A command's state is not in the recording.
    #[error(
        "command {index} answers plant state {state}, which the recording does not hold; \
         replay needs every state a command answered (was the recording cut or lossy?)"
    )]
    MissingState {
        /// The command's index in the recording.
        index: usize,
        /// The state's seq.
        state: u64,
    },
    /// A command's estimate is not in the recording.
    #[error(
        "command {index} used vision estimate {estimate}, which the recording does not hold; \
         replay needs every estimate a command used (was the recording cut or lossy?)"
    )]
    MissingEstimate {
        /// The command's index in the recording.
        index: usize,
        /// The estimate's seq.
        estimate: u64,
    },
    /// The commands of one process skip numbers.
    #[error(
        "command {index} is number {seq} of its controller process, after number {previous}: \
         the recording lost commands, and replay needs every one"
    )]
    LostCommands {
        /// The command's index in the recording.
        index: usize,
        /// Its seq.
        seq: u64,
        /// The seq of the command before it.
        previous: u64,
    },
}

/// The presentations of `rec`, one list per controller process.
pub fn presentations(rec: &Recording) -> Result<Vec<Lifetime>, InputError> {
    if rec.commands.is_empty() {
        return Err(InputError::NoCommands);
    }
    let states: HashMap<u64, &PlantState> = rec.states.iter().map(|s| (s.seq, s)).collect();
    let estimates: HashMap<u64, &VisionEstimate> =
        rec.estimates.iter().map(|e| (e.seq, e)).collect();
    let mut lifetimes: Vec<Lifetime> = Vec::new();
    for (index, c) in rec.commands.iter().enumerate() {
        let previous = lifetimes
            .last()
            .and_then(|l| l.last())
            .map(|p| p.recorded.seq);
        match previous {
            Some(p) if c.seq == p + 1 => {}
            Some(p) if c.seq != 0 => {
                return Err(InputError::LostCommands {
                    index,
                    seq: c.seq,
                    previous: p,
                })
            }
            _ => lifetimes.push(Vec::new()),
        }
        let presentation = presentation(index, c, &states, &estimates)?;
        lifetimes
            .last_mut()
            .expect("a lifetime was pushed")
            .push(presentation);
    }
    Ok(lifetimes)
}

fn presentation(
    index: usize,
    c: &TorqueCommand,
    states: &HashMap<u64, &PlantState>,
    estimates: &HashMap<u64, &VisionEstimate>,
) -> Result<Presentation, InputError> {
    let k = c.answers_state_seq;
    let state = **states
        .get(&k)
        .ok_or(InputError::MissingState { index, state: k })?;
    let estimate = if c.estimate_seq == NOT_MEASURED {
        VisionEstimate {
            seq: NOT_MEASURED,
            frame_seq: NOT_MEASURED,
            capture_time_ns: NOT_MEASURED,
            delivery_time_ns: NOT_MEASURED,
            theta_o_measured: f64::NAN,
            delay_ms: f64::NAN,
            valid: 0,
            ..Default::default()
        }
    } else {
        **estimates
            .get(&c.estimate_seq)
            .ok_or(InputError::MissingEstimate {
                index,
                estimate: c.estimate_seq,
            })?
    };
    Ok(Presentation {
        state: PlantState {
            t_sample_ns: c.t_computed_ns,
            flags: state.flags & !PlantState::STOPPING,
            ..state
        },
        estimate: VisionEstimate {
            answers_state_seq: k,
            ..estimate
        },
        recorded: *c,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn state(seq: u64) -> PlantState {
        PlantState {
            seq,
            t_sample_ns: 5_000 + seq,
            theta11: seq as f64 * 0.1,
            ..Default::default()
        }
    }

    fn estimate(seq: u64, answers: u64) -> VisionEstimate {
        VisionEstimate {
            seq,
            answers_state_seq: answers,
            theta_o_measured: 0.01 * seq as f64,
            valid: 1,
            ..Default::default()
        }
    }

    fn command(seq: u64, answers: u64, estimate_seq: u64, t: u64) -> TorqueCommand {
        TorqueCommand {
            seq,
            answers_state_seq: answers,
            estimate_seq,
            t_computed_ns: t,
            ..Default::default()
        }
    }

    fn recording() -> Recording {
        Recording {
            states: (0..10).map(state).collect(),
            estimates: vec![estimate(0, 1), estimate(1, 3)],
            commands: vec![
                command(0, 0, NOT_MEASURED, 100),
                command(1, 2, 0, 200),
                command(2, 3, 1, 300),
                // a restarted controller
                command(0, 7, 1, 700),
                command(1, 8, 1, 800),
            ],
        }
    }

    #[test]
    fn each_command_gets_its_state_its_estimate_and_its_clock() {
        let lifetimes = presentations(&recording()).unwrap();
        assert_eq!(
            lifetimes.iter().map(Vec::len).collect::<Vec<_>>(),
            vec![3, 2]
        );
        let p = &lifetimes[0][1];
        assert_eq!(p.state.seq, 2);
        assert_eq!(p.state.theta11, 0.2);
        assert_eq!(p.state.t_sample_ns, 200);
        assert_eq!((p.estimate.seq, p.estimate.answers_state_seq), (0, 2));
        assert!(p.estimate.is_valid());
        let restarted = &lifetimes[1][0];
        assert_eq!(
            (
                restarted.state.seq,
                restarted.estimate.seq,
                restarted.recorded.seq
            ),
            (7, 1, 0)
        );
    }

    #[test]
    fn a_command_without_estimate_is_shown_an_invalid_one() {
        let lifetimes = presentations(&recording()).unwrap();
        let first = &lifetimes[0][0];
        assert!(!first.estimate.is_valid());
        assert_eq!(first.estimate.answers_state_seq, 0);
    }

    #[test]
    fn missing_inputs_and_lost_commands_are_refused_by_index() {
        let mut rec = recording();
        rec.states.retain(|s| s.seq != 3);
        assert_eq!(
            presentations(&rec),
            Err(InputError::MissingState { index: 2, state: 3 })
        );
        let mut rec = recording();
        rec.estimates.remove(1);
        assert_eq!(
            presentations(&rec),
            Err(InputError::MissingEstimate {
                index: 2,
                estimate: 1
            })
        );
        let mut rec = recording();
        rec.commands.remove(1);
        assert_eq!(
            presentations(&rec),
            Err(InputError::LostCommands {
                index: 1,
                seq: 2,
                previous: 0
            })
        );
        assert_eq!(
            presentations(&Recording::default()),
            Err(InputError::NoCommands)
        );
    }
}
