//! The plant's command path over the bus, for both backends: every
//! received command goes into a [`CommandPath`] (refused if not finite,
//! clamped if over the limit, held), and every sample applies the fresh
//! command or the plant's hold (`hand_stack::hold`). This module adds the
//! bus: waiting for the answer to a state, the bookkeeping that goes into
//! the published state, and the per-sample [`PlantRecord`].

use core::time::Duration;

use hand_bus::{
    monotonic_ns, PlantRecord, PlantState, Subscriber, TorqueCommand, WaitOutcome, WaitStrategy,
    NOT_MEASURED,
};
use hand_stack::child::{stop_requested, ChildError, DoneReport, EpisodeReport};
use hand_stack::closed_loop::{CommandInfo, JointReading, StartPoint};
use hand_stack::config::StackConfig;
use hand_stack::convert::{command_of, command_sample};
use hand_stack::faults::{FaultPlan, FaultProcess};
use hand_stack::hold::{initial_command, Applied, CommandPath, Source, Taken};

/// The commands the plant receives and what it applies.
pub struct Commands {
    path: CommandPath<TorqueCommand>,
    /// Lockstep: answers to the states of a scheduled plant stall are
    /// discarded (the plant was not there to take them).
    discard: FaultPlan,
    watchdog_samples: u64,
    initial: hand_model::JointTorques,
    /// The newest state published.
    published: Option<u64>,
}

impl Commands {
    /// Holding the initial command of `cfg`; `plan` says which answers to
    /// discard (empty in real time).
    pub fn new(cfg: &StackConfig, start: &StartPoint, plan: FaultPlan) -> Self {
        let initial = initial_command(cfg, start);
        let mut sample = command_sample(&initial);
        sample.seq = NOT_MEASURED;
        sample.answers_state_seq = NOT_MEASURED;
        sample.vision_delay_ms = CommandInfo::initial(cfg).vision_delay_ms;
        let watchdog_samples = cfg.watchdog_ns() / cfg.control_period_ns();
        Self {
            // In real time the plant goes on holding while the others stop
            // after the run: that is not the run's.
            path: CommandPath::new(initial, sample, watchdog_samples)
                .counted_until(cfg.total_samples()),
            discard: plan,
            watchdog_samples,
            initial: initial.torques,
            published: None,
        }
    }

    /// The torques of the initial command (what holds the initial grasp).
    pub fn initial_torques(&self) -> hand_model::JointTorques {
        self.initial
    }

    /// Takes one received command. One that answers no state published
    /// yet is refused like a non-finite one: held, it would shadow every
    /// real answer after it.
    pub fn take(&mut self, c: &TorqueCommand) -> Option<Taken> {
        let k = c.answers_state_seq;
        if !self.discard.runs(FaultProcess::Plant, k) {
            return None;
        }
        if self.published.is_none_or(|p| k > p) {
            return Some(self.path.refuse(k));
        }
        Some(self.path.take(command_of(c), *c, k))
    }

    /// Takes every command waiting.
    pub fn drain(&mut self, commands: &Subscriber<TorqueCommand>) -> Result<(), ChildError> {
        while let Some(c) = commands.receive()? {
            self.take(&c);
        }
        Ok(())
    }

    /// Lockstep: waits for the command answering state `k`, taking every
    /// command on the way, and calling `idle` between waits. Returns when
    /// it was received (monotonic ns), or `None` when a stop was requested.
    pub fn wait_answer(
        &mut self,
        commands: &Subscriber<TorqueCommand>,
        k: u64,
        strategy: WaitStrategy,
        mut idle: impl FnMut() -> Result<(), ChildError>,
    ) -> Result<Option<u64>, ChildError> {
        loop {
            while let Some(c) = commands.receive()? {
                self.take(&c);
                if c.answers_state_seq == k {
                    return Ok(Some(monotonic_ns()));
                }
            }
            if stop_requested() {
                return Ok(None);
            }
            idle()?;
            commands.wait(strategy, Duration::from_millis(100))?;
        }
    }

    /// Real time: waits for the command answering state `k` (stamped at
    /// `t_sample`) until `until_ns`, taking every command on the way.
    /// Returns the sensor-to-actuator latency, or [`NOT_MEASURED`] when the
    /// answer did not come in time or a stop was requested.
    pub fn wait_answer_until(
        &mut self,
        commands: &Subscriber<TorqueCommand>,
        k: u64,
        strategy: WaitStrategy,
        until_ns: u64,
        t_sample: u64,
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
                self.take(&c);
                if c.answers_state_seq == k {
                    return Ok(at - t_sample);
                }
            }
        }
    }

    /// The torques over sample `k`, which starts from state `k` with the
    /// joints `j`.
    pub fn apply(&mut self, k: u64, j: &JointReading) -> Applied<TorqueCommand> {
        self.path.apply(k, j)
    }

    /// The plant's bookkeeping in state `s`: the applied command, the
    /// counters, what it holds (for a restarted controller), and the flags
    /// of the step that led to it (`after`: that step's torques, if any).
    pub fn fill_state(&mut self, s: &mut PlantState, after: Option<&Applied<TorqueCommand>>) {
        self.published = Some(self.published.map_or(s.seq, |p| p.max(s.seq)));
        let held = self.path.held();
        s.held_theta11_desired = held.theta11_desired;
        s.held_theta21_desired = held.theta21_desired;
        s.held_integral = held.integral;
        s.watchdog_trips = self.path.watchdog_trips();
        s.refused_commands = self.path.refused();
        s.clamped_commands = self.path.clamped();
        let (refused, clamped) = self.path.take_flags();
        if refused {
            s.flags |= PlantState::COMMAND_REFUSED;
        }
        if clamped {
            s.flags |= PlantState::COMMAND_CLAMPED;
        }
        if let Some(a) = after {
            s.applied_command_seq = a.extra.seq;
            if a.source != Source::Fresh {
                s.flags |= PlantState::HOLDING;
            }
            if a.watchdog {
                s.flags |= PlantState::WATCHDOG_SAFE_OUTPUT;
            }
        }
    }

    /// The record of sample k: state k and what was applied over it.
    pub fn record(state: &PlantState, a: &Applied<TorqueCommand>) -> PlantRecord {
        let t = &a.torques;
        PlantRecord {
            state: *state,
            command: a.extra,
            torques: [t.index[0], t.index[1], t.index[2], t.thumb[0], t.thumb[1]],
            source: match a.source {
                Source::Fresh => PlantRecord::FRESH,
                Source::Held => PlantRecord::HELD,
                Source::Initial => PlantRecord::INITIAL,
            },
            reserved: 0,
        }
    }

    /// The message of a grasp lost in sample `k`: the model's `e` and what
    /// the plant saw before it.
    pub fn loss_message(&self, e: &hand_model::ModelError, k: u64, period_ns: u64) -> String {
        hand_stack::hold::loss_message(e, &self.path, k, period_ns)
    }

    /// The command path's counters and episodes into the `DONE` report.
    pub fn report(&self, done: &mut DoneReport) {
        let (episodes, total) = self.path.episodes();
        done.refused_commands = self.path.refused();
        done.clamped_commands = self.path.clamped();
        done.watchdog_trips = self.path.watchdog_trips();
        done.held_samples = self.path.held_samples();
        done.safe_output_cycles = episodes
            .iter()
            .map(|e| e.samples.saturating_sub(self.watchdog_samples))
            .sum();
        done.hold_episodes = episodes.iter().map(EpisodeReport::from).collect();
        done.hold_episodes_total = total;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use hand_stack::faults::{Fault, FaultKind};

    fn command(answers: u64, u: [f64; 5]) -> TorqueCommand {
        let mut c = TorqueCommand {
            seq: answers + 100,
            answers_state_seq: answers,
            ..Default::default()
        };
        c.set_torques(u);
        c
    }

    #[test]
    fn the_state_says_what_the_plant_holds_and_did() {
        let cfg = StackConfig::default();
        let start = StartPoint::new(&cfg).unwrap();
        let mut cmds = Commands::new(&cfg, &start, FaultPlan::default());
        let j = JointReading::of(&start.hand.observe(&start.grasp.state));
        let mut s = PlantState::default();
        cmds.fill_state(&mut s, None);
        assert_eq!(s.held_theta11_desired, start.grasp.theta11_desired);
        // An answer to a state not published yet is refused.
        assert_eq!(cmds.take(&command(1, [0.1; 5])), Some(Taken::Refused));
        assert_eq!(s.held_integral, 0.0);
        assert_eq!(
            cmds.take(&command(0, [0.1, 0.0, 0.0, 0.2, 0.0])),
            Some(Taken::Accepted)
        );
        let fresh = cmds.apply(0, &j);
        assert_eq!(fresh.source, Source::Fresh);
        let mut s = PlantState::default();
        cmds.fill_state(&mut s, Some(&fresh));
        assert_eq!(s.applied_command_seq, 100);
        assert!(!s.has_flag(PlantState::HOLDING));
        let held = cmds.apply(1, &j);
        let mut s = PlantState::default();
        cmds.fill_state(&mut s, Some(&held));
        assert!(s.has_flag(PlantState::HOLDING));
        let r = Commands::record(&s, &held);
        assert_eq!(r.source, PlantRecord::HELD);
        assert_eq!(r.command.seq, 100);
    }

    #[test]
    fn over_limit_is_clamped_and_non_finite_refused_with_their_flags() {
        let cfg = StackConfig::default();
        let start = StartPoint::new(&cfg).unwrap();
        let mut cmds = Commands::new(&cfg, &start, FaultPlan::default());
        cmds.fill_state(
            &mut PlantState {
                seq: 1,
                ..Default::default()
            },
            None,
        );
        assert_eq!(
            cmds.take(&command(0, [9.0, 0.0, 0.0, -9.0, 0.0])),
            Some(Taken::Clamped)
        );
        assert_eq!(cmds.take(&command(1, [f64::NAN; 5])), Some(Taken::Refused));
        let mut s = PlantState::default();
        cmds.fill_state(&mut s, None);
        assert!(s.has_flag(PlantState::COMMAND_CLAMPED | PlantState::COMMAND_REFUSED));
        assert_eq!((s.clamped_commands, s.refused_commands), (1, 1));
        let mut done = DoneReport::default();
        cmds.report(&mut done);
        assert_eq!((done.clamped_commands, done.refused_commands), (1, 1));
    }

    #[test]
    fn answers_to_the_states_of_a_plant_stall_are_discarded() {
        let cfg = StackConfig {
            faults: vec![Fault {
                at_s: 0.005,
                process: FaultProcess::Plant,
                kind: FaultKind::Stall,
                duration_ms: 3.0,
            }],
            ..Default::default()
        };
        let start = StartPoint::new(&cfg).unwrap();
        let mut cmds = Commands::new(&cfg, &start, cfg.fault_plan());
        cmds.fill_state(
            &mut PlantState {
                seq: 9,
                ..Default::default()
            },
            None,
        );
        assert_eq!(cmds.take(&command(4, [0.1; 5])), Some(Taken::Accepted));
        assert_eq!(cmds.take(&command(5, [0.2; 5])), None);
        assert_eq!(cmds.take(&command(7, [0.2; 5])), None);
        assert_eq!(cmds.take(&command(8, [0.3; 5])), Some(Taken::Accepted));
    }
}
