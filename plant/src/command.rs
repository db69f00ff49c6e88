//! The plant's side of the command path, for both backends: which
//! commands it accepts, what it holds, and when it falls back to its safe
//! output.
//!
//! - **Watchdog** (`plant.watchdog_ms`, default 20 ms), on the plant's own
//!   sample clock (the deadlines, i.e. the hand's time): if no acceptable
//!   command arrived during the last `watchdog_ms`, the plant applies the
//!   [safe output](safe_torques) and flags its states
//!   `WATCHDOG_SAFE_OUTPUT`; each entry into the safe output counts one
//!   trip. The controller has one watchdog period from the start of the
//!   run to send its first command.
//! - **Refusal**: a command with a non-finite torque or one beyond
//!   [`TORQUE_LIMIT_NM`] is never applied; the previous command stays held,
//!   the next state is flagged `COMMAND_REFUSED`, and it is counted (in
//!   the states' `refused_commands` and the `DONE` report). A refused
//!   command does not feed the watchdog.

use core::time::Duration;

use hand_bus::{monotonic_ns, Subscriber, TorqueCommand, WaitOutcome, WaitStrategy, NOT_MEASURED};
use hand_model::JointTorques;
use hand_stack::child::{stop_requested, ChildError};
use hand_stack::closed_loop::{StartPoint, TORQUE_LIMIT_NM};
use hand_stack::config::{ControllerKind, StackConfig};
use hand_stack::convert::torques_of;

/// The safe output: the bias torques that hold the initial grasp, i.e. the
/// [`StartPoint`]'s holding torques, at the joints the configured
/// controller drives (θ₁₁ and θ₂₁ for STP, θ₁₂ and θ₂₂ for the integral
/// controller, whose Eq. (12) adds them as its τ_i2). This is what either
/// controller outputs at rest at the grasp, so switching to it is
/// bumpless there. It holds the object for a while, not for ever: without
/// the controller's feedback the grasp's rolling mode is not stabilised.
pub fn safe_torques(cfg: &StackConfig, start: &StartPoint) -> JointTorques {
    let [index, thumb] = start.grasp.holding_torque;
    match cfg.controller_kind() {
        ControllerKind::Stp => JointTorques {
            index: [index, 0.0, 0.0],
            thumb: [thumb, 0.0],
        },
        ControllerKind::Integral => JointTorques {
            index: [0.0, index, 0.0],
            thumb: [0.0, thumb],
        },
    }
}

/// Why a command was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Refusal {
    /// A torque is NaN or infinite.
    NonFinite,
    /// A torque's magnitude exceeds [`TORQUE_LIMIT_NM`].
    OutOfRange,
}

/// The torques of `c`, or why they must not be applied.
pub fn check_command(c: &TorqueCommand) -> Result<JointTorques, Refusal> {
    if !c.is_finite() {
        return Err(Refusal::NonFinite);
    }
    if c.torques().iter().any(|u| u.abs() > TORQUE_LIMIT_NM) {
        return Err(Refusal::OutOfRange);
    }
    Ok(torques_of(c))
}

/// The plant's watchdog on its sample clock (ns of the plant's deadlines).
#[derive(Debug, Clone, Copy)]
pub struct Watchdog {
    timeout_ns: u64,
    last_fresh_ns: u64,
    tripped: bool,
    trips: u64,
}

impl Watchdog {
    /// A watchdog fed at `now_ns` (the start of the run).
    pub fn new(timeout_ns: u64, now_ns: u64) -> Self {
        Self {
            timeout_ns,
            last_fresh_ns: now_ns,
            tripped: false,
            trips: 0,
        }
    }

    /// An acceptable command arrived at `now_ns`.
    pub fn feed(&mut self, now_ns: u64) {
        self.last_fresh_ns = self.last_fresh_ns.max(now_ns);
    }

    /// Whether the safe output applies at `now_ns`: more than the timeout
    /// since the last acceptable command. Counts a trip on each entry.
    pub fn check(&mut self, now_ns: u64) -> bool {
        let expired = now_ns.saturating_sub(self.last_fresh_ns) > self.timeout_ns;
        if expired && !self.tripped {
            self.trips += 1;
        }
        self.tripped = expired;
        expired
    }

    /// Entries into the safe output so far.
    pub fn trips(&self) -> u64 {
        self.trips
    }
}

/// The command the plant holds and the bookkeeping of what it receives.
#[derive(Debug, Clone, Copy)]
pub struct CommandHold {
    torques: JointTorques,
    seq: u64,
    refused: u64,
    refused_since_state: bool,
}

impl CommandHold {
    /// Holding the safe output, no command received yet.
    pub fn new(safe: JointTorques) -> Self {
        Self {
            torques: safe,
            seq: NOT_MEASURED,
            refused: 0,
            refused_since_state: false,
        }
    }

    /// Takes a received command: holds it if acceptable (and returns true),
    /// refuses and counts it otherwise.
    pub fn take(&mut self, c: &TorqueCommand) -> bool {
        match check_command(c) {
            Ok(t) => {
                self.torques = t;
                self.seq = c.seq;
                true
            }
            Err(_) => {
                self.refused += 1;
                self.refused_since_state = true;
                false
            }
        }
    }

    /// The held torques.
    pub fn torques(&self) -> &JointTorques {
        &self.torques
    }

    /// `seq` of the held command, [`NOT_MEASURED`] before the first.
    pub fn seq(&self) -> u64 {
        self.seq
    }

    /// Commands refused so far.
    pub fn refused(&self) -> u64 {
        self.refused
    }

    /// Whether a command was refused since the last call (for the
    /// `COMMAND_REFUSED` flag of the next state).
    pub fn take_refused_flag(&mut self) -> bool {
        std::mem::take(&mut self.refused_since_state)
    }
}

/// Real time: waits for the command answering state `k` (stamped at
/// `t_sample`) until `until_ns`, taking every command on the way (a fresh
/// one feeds the watchdog at `deadline`). Returns the sensor-to-actuator
/// latency, or [`NOT_MEASURED`] when the answer did not come in time (the
/// held command stays) or a stop was requested. Shared by the simulated
/// and the CANopen backends.
#[allow(clippy::too_many_arguments)]
pub fn wait_answer_until(
    commands: &Subscriber<TorqueCommand>,
    k: u64,
    strategy: WaitStrategy,
    until_ns: u64,
    t_sample: u64,
    hold: &mut CommandHold,
    watchdog: &mut Watchdog,
    deadline: u64,
) -> Result<u64, ChildError> {
    loop {
        let now = monotonic_ns();
        if now >= until_ns || stop_requested() {
            return Ok(NOT_MEASURED);
        }
        let outcome = commands.wait(strategy, Duration::from_nanos(until_ns - now))?;
        if outcome == WaitOutcome::TimedOut {
            return Ok(NOT_MEASURED);
        }
        while let Some(c) = commands.receive()? {
            let at = monotonic_ns();
            if hold.take(&c) {
                watchdog.feed(deadline);
            }
            if c.answers_state_seq == k {
                return Ok(at - t_sample);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn command(u: [f64; 5]) -> TorqueCommand {
        let mut c = TorqueCommand::default();
        c.set_torques(u);
        c
    }

    #[test]
    fn commands_beyond_the_limit_or_non_finite_are_refused() {
        assert!(check_command(&command([0.1, 0.0, 0.0, -0.2, 0.0])).is_ok());
        let edge = command([TORQUE_LIMIT_NM, 0.0, 0.0, -TORQUE_LIMIT_NM, 0.0]);
        assert!(check_command(&edge).is_ok());
        assert_eq!(
            check_command(&command([0.0, 0.0, f64::NAN, 0.0, 0.0])),
            Err(Refusal::NonFinite)
        );
        assert_eq!(
            check_command(&command([0.0, f64::NEG_INFINITY, 0.0, 0.0, 0.0])),
            Err(Refusal::NonFinite)
        );
        assert_eq!(
            check_command(&command([0.0, 0.0, 0.0, 0.0, TORQUE_LIMIT_NM * 1.001])),
            Err(Refusal::OutOfRange)
        );
    }

    #[test]
    fn a_refused_command_keeps_the_previous_one_held_and_is_counted() {
        let safe = JointTorques {
            index: [0.3, 0.0, 0.0],
            thumb: [-0.1, 0.0],
        };
        let mut hold = CommandHold::new(safe);
        assert_eq!((hold.seq(), *hold.torques()), (NOT_MEASURED, safe));
        let mut good = command([0.2, 0.0, 0.0, 0.1, 0.0]);
        good.seq = 7;
        assert!(hold.take(&good));
        let mut bad = command([f64::NAN; 5]);
        bad.seq = 8;
        assert!(!hold.take(&bad));
        assert_eq!(hold.seq(), 7);
        assert_eq!(hold.torques().index[0], 0.2);
        assert_eq!(hold.refused(), 1);
        assert!(hold.take_refused_flag());
        assert!(!hold.take_refused_flag(), "the flag is for one state");
    }

    #[test]
    fn watchdog_trips_after_the_timeout_and_counts_entries() {
        let mut w = Watchdog::new(20, 100);
        assert!(!w.check(110));
        assert!(!w.check(120), "exactly the timeout is still fresh");
        assert!(w.check(121));
        assert!(w.check(150));
        assert_eq!(w.trips(), 1, "one entry, however long it lasts");
        w.feed(150);
        assert!(!w.check(151));
        assert!(w.check(171));
        assert_eq!(w.trips(), 2);
        // Feeding with an older time never moves the watchdog back.
        w.feed(10);
        assert!(w.check(172));
    }

    #[test]
    fn safe_output_is_the_holding_torque_at_the_driven_joints() {
        let cfg = StackConfig::default();
        let start = StartPoint::new(&cfg).unwrap();
        let [hi, ht] = start.grasp.holding_torque;
        let t = safe_torques(&cfg, &start);
        assert_eq!((t.index, t.thumb), ([hi, 0.0, 0.0], [ht, 0.0]));
        let mut cfg = StackConfig::default();
        cfg.controller.kind = ControllerKind::Integral;
        let start = StartPoint::new(&cfg).unwrap();
        let [hi, ht] = start.grasp.holding_torque;
        let t = safe_torques(&cfg, &start);
        assert_eq!((t.index, t.thumb), ([0.0, hi, 0.0], [0.0, ht]));
        assert!(hi.abs() < TORQUE_LIMIT_NM && ht.abs() < TORQUE_LIMIT_NM);
    }
}
