//! Replay: the real-time decisions of a recorded run, made again by this
//! process's own code on the inputs `supervisor replay` presents.
//!
//! A real-time command depends on the state it answers (its joint reading,
//! its simulated time, and, for the first state a process answers, the
//! set-point and integral the plant holds), on the newest valid estimate
//! the process had received, and on one clock reading, `now`, against which
//! the estimate's age decides whether the integrator holds (see
//! [`crate::cycle::answer`]). The recording holds the states and the
//! estimates; the command names the estimate it used (`estimate_seq`) and
//! carries the clock reading (`t_computed_ns`). `supervisor replay` presents,
//! for every recorded command in order, on a private instance:
//!
//! - the state it answered, with `t_sample_ns` set to the command's
//!   `t_computed_ns`: the clock reading of the decision (the only field of a
//!   state the real-time decision does not read otherwise);
//! - the estimate it used, answering that state (`answers_state_seq`), or
//!   an invalid one (`valid = 0`) when it used none;
//!
//! and this loop answers each with [`crate::cycle::answer`], the function
//! the real-time loop calls, publishing the command. Nothing here waits on
//! a clock: the states come one at a time, each after the command
//! answering the one before. A restarted controller of the recorded run is
//! a new process here too (the supervisor starts one per lifetime), which
//! resumes from the first state it answers exactly as the real one did.

use core::time::Duration;

use hand_bus::{Subscriber, VisionEstimate, WaitStrategy};
use hand_stack::child::{stop_requested, ChildError, DoneReport};
use hand_stack::closed_loop::{CommandInfo, ControllerSim};
use hand_stack::config::StackConfig;

use crate::cycle::{answer, next_state, Ports};

/// The replay loop: see the module documentation. Ends on the
/// supervisor's `STOPPING` state or on stop.
pub(crate) fn replay(
    cfg: &StackConfig,
    ports: &Ports,
    controller: &mut ControllerSim,
    done: &mut DoneReport,
) -> Result<(), ChildError> {
    let default_delay_ms = CommandInfo::initial(cfg).vision_delay_ms;
    let mut seq = 0u64;
    while let Some(state) = next_state(&ports.states, WaitStrategy::Block)? {
        let Some(presented) = estimate_presented_for(&ports.estimates, state.seq)? else {
            break;
        };
        if seq == 0 {
            controller.resume(state.held_theta11_desired, state.held_integral);
        }
        let latest = Some(&presented).filter(|e| e.is_valid());
        let now_ns = state.t_sample_ns;
        let sample = answer(controller, seq, &state, latest, now_ns, default_delay_ms);
        ports.commands.publish(sample)?;
        seq += 1;
        done.cycles += 1;
    }
    Ok(())
}

/// The estimate presented with state `k` (older ones are skipped); `None`
/// on stop.
fn estimate_presented_for(
    estimates: &Subscriber<VisionEstimate>,
    k: u64,
) -> Result<Option<VisionEstimate>, ChildError> {
    loop {
        while let Some(e) = estimates.receive()? {
            if e.answers_state_seq == k {
                return Ok(Some(e));
            }
        }
        if stop_requested() {
            return Ok(None);
        }
        estimates.wait(WaitStrategy::Block, Duration::from_millis(100))?;
    }
}
