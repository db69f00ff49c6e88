//! The plant's side of the command path, for both backends and for the
//! one-process simulation: which commands it accepts, what it holds, and
//! what it applies when no fresh command comes.
//!
//! - **Accept**: a command with a non-finite torque is refused (counted,
//!   flagged); one beyond [`TORQUE_LIMIT_NM`] is clamped to the limit
//!   (counted, flagged) and accepted. An accepted command becomes the held
//!   one.
//! - **Apply**: over each sample the plant applies the fresh command (the
//!   one answering the state it integrates from) as sent; otherwise its
//!   **hold**: the held command's joint law on the current joints
//!   ([`hold_torques`]). For the STP controller that is its own PD stage
//!   with the integrator frozen where it was, so a stalled, dead or slow
//!   controller (or a camera that stopped) costs no more than a pause of
//!   the outer loop; for the integral controller, which sends torques
//!   only, it is the last torques (the MP joint spring keeps that stable).
//!   Before the first command the plant holds the [initial
//!   command](initial_command): the grasp's set-points, from which the
//!   controller starts too.
//! - **Episodes**: every run of samples on the hold is an episode
//!   ([`HoldEpisode`]); one longer than the watchdog period (`plant.watchdog_ms`)
//!   is a watchdog trip.

use hand_model::JointTorques;

use crate::closed_loop::{Command, HoldGains, JointReading, StartPoint, TORQUE_LIMIT_NM};
use crate::config::{ControllerKind, StackConfig};
use crate::episodes::{Episode, EpisodeLog};

/// The hold law: the held command's torques, with the PD of its
/// [`HoldGains`] at θ₁₁ and θ₂₁ where the gain is positive. The arithmetic
/// is the STP controller's, so that holding a command at the state it was
/// computed from gives its torques bit for bit.
pub fn hold_torques(cmd: &Command, j: &JointReading) -> JointTorques {
    let mut t = cmd.torques;
    let g = &cmd.hold;
    if g.kp_index > 0.0 {
        t.index[0] = -g.kp_index * (j.theta11 - cmd.theta11_desired) - g.kd * j.theta11_dot;
    }
    if g.kp_thumb > 0.0 {
        t.thumb[0] = -g.kp_thumb * (j.theta21 - cmd.theta21_desired) - g.kd * j.theta21_dot;
    }
    t
}

/// The command every run starts from: the torques that hold the initial
/// grasp at the joints the configured controller drives (θ₁₁ and θ₂₁ for
/// STP, with its set-points and gains; θ₁₂ and θ₂₂ for the integral
/// controller, whose Eq. (12) adds them as its bias), integrator at its
/// start.
pub fn initial_command(cfg: &StackConfig, start: &StartPoint) -> Command {
    let g = &start.grasp;
    let [index, thumb] = g.holding_torque;
    let (torques, hold) = match cfg.controller_kind() {
        ControllerKind::Stp => {
            let gains = cfg.stp_gains();
            (
                JointTorques {
                    index: [index, 0.0, 0.0],
                    thumb: [thumb, 0.0],
                },
                HoldGains {
                    kp_index: gains.kp_index,
                    kp_thumb: gains.kp_thumb,
                    kd: gains.kd,
                },
            )
        }
        ControllerKind::Integral => (
            JointTorques {
                index: [0.0, index, 0.0],
                thumb: [0.0, thumb],
            },
            HoldGains::default(),
        ),
    };
    Command {
        torques,
        theta_o_desired: cfg.trajectory().desired(0.0),
        theta11_desired: g.theta11_desired,
        theta21_desired: g.theta21_desired,
        hold,
        integral: 0.0,
    }
}

/// What became of a received command.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Taken {
    /// Held as sent.
    Accepted,
    /// A torque beyond the limit was clamped to it; held.
    Clamped,
    /// A torque was not finite: refused, the previous command stays held.
    Refused,
}

/// Where the torques of a sample came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Source {
    /// The command answering the state the sample starts from.
    Fresh,
    /// The hold law on the held command.
    Held,
    /// The hold law on the initial command: no command accepted yet.
    Initial,
}

/// Why an episode on the hold began.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum HoldCause {
    /// No command had been accepted yet.
    NoCommandYet,
    /// The answer to the state did not come in time.
    Late,
    /// The answer came but was refused.
    Refused,
}

impl HoldCause {
    /// The name in reports.
    pub fn as_str(self) -> &'static str {
        match self {
            HoldCause::NoCommandYet => "no command yet",
            HoldCause::Late => "late",
            HoldCause::Refused => "refused",
        }
    }
}

/// The window a lost grasp is explained from: the last 200 ms of the run.
pub const LOSS_WINDOW_NS: u64 = 200_000_000;

/// The message of a grasp lost at sample `k`: the model's finding and what
/// the command path saw before it ([`CommandPath::cause_of_loss`]).
pub fn loss_message<T: Copy>(
    e: &impl std::fmt::Display,
    path: &CommandPath<T>,
    k: u64,
    period_ns: u64,
) -> String {
    let window = (LOSS_WINDOW_NS / period_ns.max(1)).max(1);
    format!("{e}; {}", path.cause_of_loss(k, window))
}

/// A run of consecutive samples on the hold.
pub type HoldEpisode = Episode<HoldCause>;

/// The plant's command path: see the module documentation. `T` is what
/// the caller keeps with each command (the plant: the bus sample's
/// bookkeeping), held and handed back with it.
#[derive(Debug, Clone)]
pub struct CommandPath<T: Copy> {
    held: Command,
    held_extra: T,
    /// The state the held command answers; `None`: the initial command.
    held_answers: Option<u64>,
    refused: u64,
    clamped: u64,
    refused_flag: bool,
    clamped_flag: bool,
    /// The answer to the next sample's state was refused.
    last_refused_state: Option<u64>,
    watchdog_samples: u64,
    watchdog_trips: u64,
    episodes: EpisodeLog<HoldCause>,
    /// Samples from here on are held as any other but not counted: the
    /// run is over (a real-time plant goes on while the others stop).
    counted_until: u64,
    /// The samples of the last refusals and clamps, newest last (a ring).
    recent_refusals: [u64; RECENT],
    recent_clamps: [u64; RECENT],
    /// The sample being taken for (the newest state applied from).
    current: u64,
}

/// How many refusals and clamps are remembered for [`CommandPath::cause_of_loss`].
const RECENT: usize = 16;

/// What the path applies over one sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Applied<T> {
    /// The torques.
    pub torques: JointTorques,
    /// Where they came from.
    pub source: Source,
    /// The command in force (fresh or held).
    pub command: Command,
    /// What the caller kept with it.
    pub extra: T,
    /// The current episode has lasted longer than the watchdog period.
    pub watchdog: bool,
}

impl<T: Copy> CommandPath<T> {
    /// Holding `initial` (with `extra`); an episode on the hold longer than
    /// `watchdog_samples` samples is a watchdog trip.
    pub fn new(initial: Command, extra: T, watchdog_samples: u64) -> Self {
        Self {
            held: initial,
            held_extra: extra,
            held_answers: None,
            refused: 0,
            clamped: 0,
            refused_flag: false,
            clamped_flag: false,
            last_refused_state: None,
            watchdog_samples,
            watchdog_trips: 0,
            episodes: EpisodeLog::default(),
            counted_until: u64::MAX,
            recent_refusals: [u64::MAX; RECENT],
            recent_clamps: [u64::MAX; RECENT],
            current: 0,
        }
    }

    /// Counts the episodes of the run's first `samples` samples only.
    pub fn counted_until(mut self, samples: u64) -> Self {
        self.counted_until = samples;
        self
    }

    /// Refuses a command that answers state `answers` without looking at
    /// it (its sender answers no state the plant published).
    pub fn refuse(&mut self, answers: u64) -> Taken {
        self.refused += 1;
        self.refused_flag = true;
        self.last_refused_state = Some(answers);
        remember(&mut self.recent_refusals, self.current);
        Taken::Refused
    }

    /// Takes a received command answering state `answers`, with `extra`.
    pub fn take(&mut self, mut cmd: Command, extra: T, answers: u64) -> Taken {
        let t = &mut cmd.torques;
        let all = t.index.iter().chain(t.thumb.iter());
        if all.clone().any(|u| !u.is_finite()) {
            return self.refuse(answers);
        }
        let over = all.into_iter().any(|u| u.abs() > TORQUE_LIMIT_NM);
        if over {
            for u in t.index.iter_mut().chain(t.thumb.iter_mut()) {
                *u = u.clamp(-TORQUE_LIMIT_NM, TORQUE_LIMIT_NM);
            }
            self.clamped += 1;
            self.clamped_flag = true;
            remember(&mut self.recent_clamps, self.current);
        }
        // An answer to an older state never replaces a newer one.
        if self.held_answers.is_none_or(|h| answers >= h) {
            self.held = cmd;
            self.held_extra = extra;
            self.held_answers = Some(answers);
        }
        if over {
            Taken::Clamped
        } else {
            Taken::Accepted
        }
    }

    /// The torques over sample `k`, which starts from state `k` with joints
    /// `j`: the fresh command if the held one answers `k`, the hold law
    /// otherwise.
    pub fn apply(&mut self, k: u64, j: &JointReading) -> Applied<T> {
        self.current = k;
        let source = match self.held_answers {
            Some(a) if a == k => Source::Fresh,
            Some(_) => Source::Held,
            None => Source::Initial,
        };
        let torques = match source {
            Source::Fresh => self.held.torques,
            Source::Held | Source::Initial => hold_torques(&self.held, j),
        };
        let watchdog = self.track(k, source);
        Applied {
            torques,
            source,
            command: self.held,
            extra: self.held_extra,
            watchdog,
        }
    }

    /// Episode bookkeeping; returns whether the current one has outlasted
    /// the watchdog.
    fn track(&mut self, k: u64, source: Source) -> bool {
        if k >= self.counted_until {
            return false;
        }
        let cause = match source {
            Source::Fresh => {
                self.episodes.outside();
                return false;
            }
            Source::Initial => HoldCause::NoCommandYet,
            Source::Held if self.last_refused_state == Some(k) => HoldCause::Refused,
            Source::Held => HoldCause::Late,
        };
        let length = self.episodes.during(k, cause);
        if length == self.watchdog_samples + 1 {
            self.watchdog_trips += 1;
        }
        length > self.watchdog_samples
    }

    /// The command held.
    pub fn held(&self) -> &Command {
        &self.held
    }

    /// What was kept with the command held.
    pub fn held_extra(&self) -> &T {
        &self.held_extra
    }

    /// Commands refused so far.
    pub fn refused(&self) -> u64 {
        self.refused
    }

    /// Commands clamped so far.
    pub fn clamped(&self) -> u64 {
        self.clamped
    }

    /// Episodes that outlasted the watchdog so far.
    pub fn watchdog_trips(&self) -> u64 {
        self.watchdog_trips
    }

    /// Samples on the hold so far.
    pub fn held_samples(&self) -> u64 {
        self.episodes.samples()
    }

    /// Whether a command was refused, and whether one was clamped, since
    /// the last call (for the flags of the next state).
    pub fn take_flags(&mut self) -> (bool, bool) {
        (
            std::mem::take(&mut self.refused_flag),
            std::mem::take(&mut self.clamped_flag),
        )
    }

    /// What the command path saw in the `window` samples up to sample `k`,
    /// for the message of a lost grasp: the samples on the hold (commands
    /// late or missing: a starved or stalled controller), the commands
    /// refused and clamped; or, if every command was fresh and as sent,
    /// that the control law itself lost the object.
    pub fn cause_of_loss(&self, k: u64, window: u64) -> String {
        let from = k.saturating_sub(window);
        let (episodes, _) = self.episodes.list();
        let held: u64 = episodes
            .iter()
            .map(|e| {
                let end = e.start_sample + e.samples;
                end.min(k + 1).saturating_sub(e.start_sample.max(from))
            })
            .sum();
        let count = |ring: &[u64; RECENT]| ring.iter().filter(|&&s| s >= from && s <= k).count();
        let (refused, clamped) = (count(&self.recent_refusals), count(&self.recent_clamps));
        if held == 0 && refused == 0 && clamped == 0 {
            return format!(
                "in its last {window} samples the plant applied every command fresh and as sent: \
                 the control law lost the object (its gains, the vision delay, the squeeze)"
            );
        }
        let mut parts = Vec::new();
        if held > 0 {
            parts.push(format!(
                "{held} samples on the plant's hold (no fresh command: the controller starved, stalled or gone)"
            ));
        }
        if refused > 0 {
            parts.push(format!("{refused} commands refused (not finite)"));
        }
        if clamped > 0 {
            parts.push(format!("{clamped} commands clamped to the torque limit"));
        }
        format!("in its last {window} samples: {}", parts.join(", "))
    }

    /// The episodes on the hold, the open one included, and how many
    /// there were in all.
    pub fn episodes(&self) -> (Vec<HoldEpisode>, u64) {
        self.episodes.list()
    }
}

/// Puts `sample` into the ring of recent ones (newest last).
fn remember(ring: &mut [u64; RECENT], sample: u64) {
    ring.rotate_left(1);
    ring[RECENT - 1] = sample;
}

#[cfg(test)]
mod tests {
    use super::*;

    fn stp_command(theta11_desired: f64, u11: f64) -> Command {
        Command {
            torques: JointTorques {
                index: [u11, 0.0, 0.0],
                thumb: [0.2, 0.0],
            },
            theta_o_desired: 0.0,
            theta11_desired,
            theta21_desired: -0.5,
            hold: HoldGains {
                kp_index: 50.0,
                kp_thumb: 12.0,
                kd: 1.0,
            },
            integral: 0.0,
        }
    }

    fn joints(theta11: f64, theta21: f64) -> JointReading {
        JointReading {
            theta11,
            theta11_dot: 0.1,
            theta21,
            theta21_dot: -0.2,
        }
    }

    #[test]
    fn the_hold_law_is_the_pd_on_the_held_set_points() {
        let c = stp_command(-0.6, 9.9);
        let t = hold_torques(&c, &joints(-0.7, -0.4));
        assert_eq!(t.index[0], -50.0 * (-0.7 - -0.6) - 1.0 * 0.1);
        assert_eq!(t.thumb[0], -12.0 * (-0.4 - -0.5) - 1.0 * -0.2);
        // A torques-only controller: its torques as sent.
        let mut integral = c;
        integral.hold = HoldGains::default();
        integral.torques.index[1] = 0.3;
        assert_eq!(
            hold_torques(&integral, &joints(-0.7, -0.4)),
            integral.torques
        );
    }

    #[test]
    fn the_initial_command_holds_the_grasp_like_the_controllers_start() {
        let cfg = StackConfig::default();
        let start = StartPoint::new(&cfg).unwrap();
        let c = initial_command(&cfg, &start);
        let g = &start.grasp;
        assert_eq!(c.theta11_desired, g.theta11_desired);
        assert_eq!(c.torques.index, [g.holding_torque[0], 0.0, 0.0]);
        assert_eq!(c.hold.kp_index, cfg.stp_gains().kp_index);
        // At rest at the grasp, the hold law gives the holding torques.
        let o = start.hand.observe(&g.state);
        let j = JointReading::of(&o);
        let t = hold_torques(&c, &j);
        assert!((t.index[0] - g.holding_torque[0]).abs() < 1e-9, "{t:?}");
        assert!((t.thumb[0] - g.holding_torque[1]).abs() < 1e-9, "{t:?}");
        let mut cfg = StackConfig::default();
        cfg.controller.kind = ControllerKind::Integral;
        let start = StartPoint::new(&cfg).unwrap();
        let c = initial_command(&cfg, &start);
        assert_eq!(c.hold, HoldGains::default());
        assert_eq!(c.torques.index[1], start.grasp.holding_torque[0]);
        assert_eq!(c.integral, 0.0);
    }

    #[test]
    fn fresh_commands_apply_as_sent_and_late_ones_fall_back_to_the_hold() {
        let mut p = CommandPath::new(stp_command(-0.6, 0.0), (), 20);
        let j = joints(-0.7, -0.4);
        let a = p.apply(0, &j);
        assert_eq!(a.source, Source::Initial);
        assert_eq!(p.take(stp_command(-0.61, 0.33), (), 1), Taken::Accepted);
        let a = p.apply(1, &j);
        assert_eq!((a.source, a.torques.index[0]), (Source::Fresh, 0.33));
        // No answer to state 2: the hold law on the held set-point.
        let a = p.apply(2, &j);
        assert_eq!(a.source, Source::Held);
        assert_eq!(a.torques.index[0], -50.0 * (-0.7 - -0.61) - 0.1);
        assert_eq!(a.command.theta11_desired, -0.61);
        assert_eq!(p.held_samples(), 2);
        let (episodes, total) = p.episodes();
        assert_eq!(total, 2);
        assert_eq!(episodes[0].cause, HoldCause::NoCommandYet);
        assert_eq!(
            episodes[1],
            HoldEpisode {
                start_sample: 2,
                samples: 1,
                cause: HoldCause::Late
            }
        );
    }

    #[test]
    fn non_finite_commands_are_refused_and_over_limit_ones_clamped() {
        let mut p = CommandPath::new(stp_command(-0.6, 0.0), (), 20);
        assert_eq!(p.take(stp_command(f64::NAN, 0.1), (), 0), Taken::Accepted);
        // (a NaN set-point is the controller's business; the torques are finite)
        assert_eq!(
            p.take(stp_command(-0.6, f64::INFINITY), (), 1),
            Taken::Refused
        );
        assert_eq!(p.take(stp_command(-0.6, -7.5), (), 2), Taken::Clamped);
        assert_eq!(p.held().torques.index[0], -TORQUE_LIMIT_NM);
        assert_eq!((p.refused(), p.clamped()), (1, 1));
        assert_eq!(p.take_flags(), (true, true));
        assert_eq!(p.take_flags(), (false, false));
        // The refused answer to state 1 makes sample 1 a held one, caused
        // by the refusal.
        let mut p = CommandPath::new(stp_command(-0.6, 0.0), (), 20);
        p.take(stp_command(-0.6, 0.1), (), 0);
        p.take(stp_command(-0.6, f64::NAN), (), 1);
        let a = p.apply(1, &joints(-0.6, -0.5));
        assert_eq!(a.source, Source::Held);
        assert_eq!(p.episodes().0[0].cause, HoldCause::Refused);
    }

    #[test]
    fn a_lost_grasp_is_told_by_what_the_plant_saw_before_it() {
        let mut p = CommandPath::new(stp_command(-0.6, 0.0), (), 20);
        let j = joints(-0.6, -0.5);
        for k in 0..100 {
            p.take(stp_command(-0.6, 0.1), (), k);
            p.apply(k, &j);
        }
        let m = p.cause_of_loss(99, 50);
        assert!(
            m.contains("fresh and as sent") && m.contains("control law"),
            "{m}"
        );
        for k in 100..130 {
            p.apply(k, &j);
        }
        p.take(stp_command(-0.6, 9.0), (), 130);
        p.apply(130, &j);
        let m = p.cause_of_loss(130, 50);
        assert!(m.contains("30 samples on the plant's hold"), "{m}");
        assert!(m.contains("1 commands clamped"), "{m}");
        assert!(!m.contains("refused"), "{m}");
    }

    #[test]
    fn an_older_answer_never_replaces_a_newer_one() {
        let mut p = CommandPath::new(stp_command(-0.6, 0.0), (), 20);
        p.take(stp_command(-0.62, 0.2), (), 5);
        p.take(stp_command(-0.61, 0.1), (), 4);
        assert_eq!(p.held().theta11_desired, -0.62);
    }

    #[test]
    fn an_episode_longer_than_the_watchdog_is_one_trip() {
        let mut p = CommandPath::new(stp_command(-0.6, 0.0), (), 3);
        p.take(stp_command(-0.6, 0.1), (), 0);
        let j = joints(-0.6, -0.5);
        assert!(!p.apply(0, &j).watchdog);
        let flags: Vec<bool> = (1..8).map(|k| p.apply(k, &j).watchdog).collect();
        assert_eq!(flags, [false, false, false, true, true, true, true]);
        assert_eq!(p.watchdog_trips(), 1);
        p.take(stp_command(-0.6, 0.1), (), 8);
        assert!(!p.apply(8, &j).watchdog);
        assert_eq!(p.episodes().0[0].samples, 7);
        assert_eq!(p.watchdog_trips(), 1);
    }
}
