//! Faults injected on purpose: the `[[faults]]` schedule of the
//! configuration, and what it means for each process at each sample.
//!
//! ```toml
//! [[faults]]
//! at_s = 9.0
//! process = "controller"   # "plant", "vision" or "controller"
//! kind = "stall"           # "stall", "kill" or "camera_loss" (vision only)
//! duration_ms = 500
//! ```
//!
//! A fault covers the samples k whose time k·T lies in
//! [`at_s`, `at_s` + `duration_ms`) (its [window](Fault::window)):
//!
//! - **stall**: the process does nothing visible for the samples of the
//!   window. The controller sends no command and does not step its law;
//!   vision delivers no estimate (its camera's clock runs on); the plant's
//!   inputs are late (it applies its hold, and answers to the states of
//!   the window are discarded). In real time the supervisor stops the
//!   process with SIGSTOP at `at_s` and continues it with SIGCONT after
//!   `duration_ms`.
//! - **kill**: the process exits at the window's first sample and is
//!   restarted (by the supervisor's policy) to run again from its last
//!   sample + 1: `duration_ms` is the downtime. In real time the supervisor
//!   sends SIGKILL at `at_s` and restarts no earlier than `duration_ms`
//!   later. A killed plant ends the run, as a crashed one would.
//! - **camera_loss** (vision): frames exposed during the window are lost;
//!   vision applies it itself, on its own clock, in every mode.
//!
//! In lockstep and `simulate` every process reads the same schedule, so a
//! run with faults is as exactly reproducible as one without.

use std::ops::Range;

use serde::{Deserialize, Serialize};

/// The process a fault strikes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum FaultProcess {
    /// The plant (the simulated hand or the drives' I/O).
    Plant,
    /// The camera and estimator.
    Vision,
    /// The controller.
    Controller,
}

impl FaultProcess {
    /// The name in the file and in reports.
    pub fn as_str(self) -> &'static str {
        match self {
            FaultProcess::Plant => "plant",
            FaultProcess::Vision => "vision",
            FaultProcess::Controller => "controller",
        }
    }
}

/// What happens to it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FaultKind {
    /// Stopped for the window, then continues where it was.
    Stall,
    /// Exits, and is restarted after the window.
    Kill,
    /// Vision only: no frame exposed during the window is delivered.
    CameraLoss,
}

impl FaultKind {
    /// The name in the file and in reports.
    pub fn as_str(self) -> &'static str {
        match self {
            FaultKind::Stall => "stall",
            FaultKind::Kill => "kill",
            FaultKind::CameraLoss => "camera_loss",
        }
    }
}

/// One `[[faults]]` entry.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Fault {
    /// When it strikes, s since the start of the run.
    pub at_s: f64,
    /// Which process.
    pub process: FaultProcess,
    /// What happens.
    pub kind: FaultKind,
    /// How long: the stall, the downtime, the camera loss, ms.
    pub duration_ms: f64,
}

impl Fault {
    /// Start of the fault, ns since the start of the run.
    pub fn start_ns(&self) -> u64 {
        (self.at_s * 1e9).round() as u64
    }

    /// Its end (exclusive), ns since the start of the run.
    pub fn end_ns(&self) -> u64 {
        self.start_ns() + (self.duration_ms * 1e6).round() as u64
    }

    /// The samples k with k·`period_ns` in [start, end).
    pub fn window(&self, period_ns: u64) -> Range<u64> {
        let first = self.start_ns().div_ceil(period_ns);
        let end = self.end_ns().div_ceil(period_ns);
        first..end.max(first)
    }

    /// Whether time `t_ns` (since the start of the run) lies in the fault.
    pub fn covers_time(&self, t_ns: u64) -> bool {
        (self.start_ns()..self.end_ns()).contains(&t_ns)
    }
}

/// What a process is doing at a sample, by the schedule.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Activity {
    /// As usual.
    Running,
    /// Stalled: no output for this sample.
    Stalled,
    /// Killed: gone for this sample; back at the given sample.
    Down {
        /// The first sample it runs again.
        back_at: u64,
    },
}

/// The schedule of a run, resolved to samples.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct FaultPlan {
    faults: Vec<(Fault, Range<u64>)>,
}

impl FaultPlan {
    /// The schedule `faults` at the control period `period_ns`.
    pub fn new(faults: &[Fault], period_ns: u64) -> Self {
        Self {
            faults: faults.iter().map(|f| (*f, f.window(period_ns))).collect(),
        }
    }

    /// No fault at all.
    pub fn is_empty(&self) -> bool {
        self.faults.is_empty()
    }

    /// What `process` does at sample `k` (camera losses do not stop a
    /// process: see [`FaultPlan::camera_lost`]).
    pub fn activity(&self, process: FaultProcess, k: u64) -> Activity {
        for (f, w) in &self.faults {
            if f.process != process || !w.contains(&k) {
                continue;
            }
            match f.kind {
                FaultKind::Stall => return Activity::Stalled,
                FaultKind::Kill => return Activity::Down { back_at: w.end },
                FaultKind::CameraLoss => {}
            }
        }
        Activity::Running
    }

    /// Whether `process` produces its output for sample `k`.
    pub fn runs(&self, process: FaultProcess, k: u64) -> bool {
        self.activity(process, k) == Activity::Running
    }

    /// Whether a frame exposed at `t_ns` (since the start of the run) is
    /// lost to a camera loss.
    pub fn camera_lost(&self, t_ns: u64) -> bool {
        self.faults
            .iter()
            .any(|(f, _)| f.kind == FaultKind::CameraLoss && f.covers_time(t_ns))
    }

    /// The windows of the kills of `process`, in order.
    pub fn kills(&self, process: FaultProcess) -> impl Iterator<Item = Range<u64>> + '_ {
        self.faults
            .iter()
            .filter(move |(f, _)| f.process == process && f.kind == FaultKind::Kill)
            .map(|(_, w)| w.clone())
    }

    /// For a process started `restart` times in the run: the window of the
    /// scheduled kill it exits at (its `restart`-th kill, counting from 0).
    pub fn exit_window(&self, process: FaultProcess, restart: u32) -> Option<Range<u64>> {
        self.kills(process).nth(restart as usize)
    }

    /// For a process started `restart` times: the window of the kill it
    /// comes back from (none for its first start).
    pub fn back_from(&self, process: FaultProcess, restart: u32) -> Option<Range<u64>> {
        restart
            .checked_sub(1)
            .and_then(|n| self.kills(process).nth(n as usize))
    }

    /// The faults with their windows.
    pub fn faults(&self) -> impl Iterator<Item = (&Fault, &Range<u64>)> {
        self.faults.iter().map(|(f, w)| (f, w))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    fn fault(at_s: f64, process: FaultProcess, kind: FaultKind, duration_ms: f64) -> Fault {
        Fault {
            at_s,
            process,
            kind,
            duration_ms,
        }
    }

    #[test]
    fn a_window_holds_the_samples_whose_time_is_in_the_fault() {
        let f = fault(9.0, FaultProcess::Controller, FaultKind::Stall, 500.0);
        assert_eq!(f.window(MS), 9000..9500);
        // Not on the sample grid: the first sample at or after the start,
        // up to the last one before the end.
        let f = fault(0.0105, FaultProcess::Vision, FaultKind::Stall, 2.0);
        assert_eq!(f.window(MS), 11..13);
        let f = fault(1.0, FaultProcess::Vision, FaultKind::Stall, 0.5);
        assert_eq!(f.window(4 * MS), 250..251);
        assert!(f.covers_time(1_000_000_000));
        assert!(!f.covers_time(1_000_500_000));
    }

    #[test]
    fn the_plan_says_what_each_process_does_at_each_sample() {
        let plan = FaultPlan::new(
            &[
                fault(1.0, FaultProcess::Controller, FaultKind::Stall, 10.0),
                fault(2.0, FaultProcess::Controller, FaultKind::Kill, 5.0),
                fault(3.0, FaultProcess::Vision, FaultKind::CameraLoss, 100.0),
            ],
            MS,
        );
        assert_eq!(
            plan.activity(FaultProcess::Controller, 999),
            Activity::Running
        );
        assert_eq!(
            plan.activity(FaultProcess::Controller, 1000),
            Activity::Stalled
        );
        assert_eq!(
            plan.activity(FaultProcess::Controller, 1009),
            Activity::Stalled
        );
        assert!(plan.runs(FaultProcess::Controller, 1010));
        assert_eq!(
            plan.activity(FaultProcess::Controller, 2004),
            Activity::Down { back_at: 2005 }
        );
        assert!(plan.runs(FaultProcess::Controller, 2005));
        assert!(plan.runs(FaultProcess::Plant, 1000));
        // A camera loss stops no process; it loses frames by exposure time.
        assert!(plan.runs(FaultProcess::Vision, 3050));
        assert!(plan.camera_lost(3_050 * MS));
        assert!(!plan.camera_lost(3_100 * MS));
        assert_eq!(
            plan.kills(FaultProcess::Controller).collect::<Vec<_>>(),
            vec![2000..2005]
        );
        assert_eq!(plan.kills(FaultProcess::Vision).count(), 0);
        assert_eq!(
            plan.exit_window(FaultProcess::Controller, 0),
            Some(2000..2005)
        );
        assert_eq!(plan.exit_window(FaultProcess::Controller, 1), None);
        assert_eq!(plan.back_from(FaultProcess::Controller, 0), None);
        assert_eq!(
            plan.back_from(FaultProcess::Controller, 1),
            Some(2000..2005)
        );
        assert!(FaultPlan::default().is_empty() && !plan.is_empty());
    }

    #[test]
    fn the_schedule_reads_from_toml() {
        #[derive(Deserialize)]
        struct File {
            faults: Vec<Fault>,
        }
        let f: File = toml::from_str(
            "[[faults]]\nat_s = 9\nprocess = \"vision\"\nkind = \"camera_loss\"\nduration_ms = 500\n",
        )
        .unwrap();
        assert_eq!(
            f.faults,
            vec![fault(
                9.0,
                FaultProcess::Vision,
                FaultKind::CameraLoss,
                500.0
            )]
        );
        assert!(toml::from_str::<File>(
            "[[faults]]\nat_s = 9\nprocess = \"vision\"\nkind = \"explode\"\nduration_ms = 5\n"
        )
        .is_err());
    }
}
