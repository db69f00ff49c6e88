//! What every loop of the controller process shares: its ports, the
//! next state, and the real-time decision, which `supervisor replay`
//! presents recorded inputs to again.

use core::time::Duration;

use hand_bus::{
    PlantState, Publisher, Subscriber, TelemetryPublisher, TorqueCommand, VisionEstimate,
};
use hand_stack::child::{stop_requested, ChildError};
use hand_stack::closed_loop::ControllerSim;
use hand_stack::convert::{command_sample, estimate_at_use, joint_reading};

/// The process's ports on its instance.
pub(crate) struct Ports {
    pub(crate) states: Subscriber<PlantState>,
    pub(crate) estimates: Subscriber<VisionEstimate>,
    pub(crate) commands: Publisher<TorqueCommand>,
    pub(crate) telemetry: TelemetryPublisher,
}

/// Waits for the next state (oldest first). `None` on stop or on the
/// plant's `STOPPING` state.
pub(crate) fn next_state(
    states: &Subscriber<PlantState>,
    strategy: hand_bus::WaitStrategy,
) -> Result<Option<PlantState>, ChildError> {
    loop {
        if let Some(s) = states.receive()? {
            return Ok((!s.has_flag(PlantState::STOPPING)).then_some(s));
        }
        if stop_requested() {
            return Ok(None);
        }
        states.wait(strategy, Duration::from_millis(100))?;
    }
}

/// The real-time decision for `state`: the law stepped with the newest
/// valid estimate `latest` as it is at `now_ns`, the one clock reading the
/// decision uses. The command carries that reading as `t_computed_ns` and
/// the estimate's age at it as `estimate_age_ns`, so that a recorded
/// command holds every input of its decision besides the state and the
/// estimate it names: `supervisor replay` presents them to this function
/// again (the process's replay loop).
pub(crate) fn answer(
    controller: &mut ControllerSim,
    seq: u64,
    state: &PlantState,
    latest: Option<&VisionEstimate>,
    now_ns: u64,
    default_delay_ms: f64,
) -> TorqueCommand {
    let used = latest.and_then(|e| estimate_at_use(e, now_ns));
    let cmd = controller.step(state.seq, state.sim_time_ns, used, &joint_reading(state));
    command_for(&cmd, seq, state, latest, now_ns, default_delay_ms)
}

/// The command sample answering `state`, from `cmd`, with the estimate
/// it used (none yet: the configured latency, `default_delay_ms`).
pub(crate) fn command_for(
    cmd: &hand_stack::closed_loop::Command,
    seq: u64,
    state: &PlantState,
    estimate: Option<&VisionEstimate>,
    now_ns: u64,
    default_delay_ms: f64,
) -> TorqueCommand {
    let mut sample = command_sample(cmd);
    sample.vision_delay_ms = default_delay_ms;
    sample.seq = seq;
    sample.answers_state_seq = state.seq;
    sample.t_computed_ns = now_ns;
    if let Some(e) = estimate.filter(|e| e.is_valid()) {
        sample.estimate_seq = e.seq;
        sample.estimate_age_ns = now_ns.saturating_sub(e.capture_time_ns);
        sample.estimate_theta_o = e.theta_o_measured;
        sample.vision_delay_ms = e.delay_ms;
    } else if let Some(e) = estimate {
        sample.vision_delay_ms = e.delay_ms;
    }
    sample
}
