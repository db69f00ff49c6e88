//! The periodic real-time cycle: absolute deadlines, wake-up latency,
//! overruns, skipping of missed cycles.
//!
//! Deadlines are absolute (`first + k·period`), never "now + period": a
//! relative sleep would add the work time and the wake-up latency of every
//! cycle to the period, and the loop would drift. The arithmetic is in
//! pure functions ([`advance_deadline`], [`is_overrun`],
//! [`wake_latency_ns`]) and in [`PeriodicCycle::start_at`] /
//! [`PeriodicCycle::end_at`], which take the times as arguments, so that it
//! is tested without sleeping; [`PeriodicCycle::wait`] and
//! [`PeriodicCycle::end`] only add the clock and the sleep.
//!
//! Nothing here allocates or does I/O: the cycle can run in a locked,
//! `SCHED_FIFO` loop.
//!
//! ```no_run
//! use hand_bus::{MissedCycles, PeriodicCycle};
//! let mut cycle = PeriodicCycle::new(1_000_000, MissedCycles::Skip); // 1 kHz
//! loop {
//!     let start = cycle.wait();
//!     // … the work of the cycle …
//!     let end = cycle.end();
//!     let _ = (start.wake_latency_ns(), end.overrun);
//! #   break;
//! }
//! ```

use crate::clock::{monotonic_ns, sleep_until_ns};

/// What to do with deadlines that passed while the work of a cycle ran late.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum MissedCycles {
    /// Drop the deadlines that have passed and resume at the first one still
    /// ahead: the period stays in phase and a late cycle is not followed by a
    /// burst of back-to-back cycles. The skipped deadlines are counted. This
    /// is what a controller of a physical plant wants: a late command is
    /// worth less than the next fresh one.
    #[default]
    Skip,
    /// Run every missed cycle, back to back, until the loop is in time
    /// again: keeps the number of cycles equal to elapsed time / period,
    /// e.g. for a simulation that must step a fixed number of times.
    CatchUp,
}

/// The deadline after `deadline_ns` and how many deadlines were skipped.
///
/// The next deadline is `deadline_ns + period_ns`. With
/// [`MissedCycles::Skip`], deadlines strictly earlier than `now_ns` are
/// skipped: the result is the first `deadline_ns + k·period_ns ≥ now_ns`,
/// and `k − 1` is the number skipped. With [`MissedCycles::CatchUp`]
/// nothing is skipped.
pub const fn advance_deadline(
    deadline_ns: u64,
    period_ns: u64,
    now_ns: u64,
    policy: MissedCycles,
) -> (u64, u64) {
    let next = deadline_ns.saturating_add(period_ns);
    match policy {
        MissedCycles::CatchUp => (next, 0),
        MissedCycles::Skip => {
            if next >= now_ns || period_ns == 0 {
                (next, 0)
            } else {
                let behind = now_ns - next;
                let skipped = behind.div_ceil(period_ns);
                (
                    next.saturating_add(skipped.saturating_mul(period_ns)),
                    skipped,
                )
            }
        }
    }
}

/// True when the work of a cycle ended after the next deadline, i.e. the
/// next cycle cannot start on time. Ending exactly at it is on time.
pub const fn is_overrun(work_end_ns: u64, next_deadline_ns: u64) -> bool {
    work_end_ns > next_deadline_ns
}

/// `wake_ns − deadline_ns`, or 0 if the wake was early (it cannot be with
/// `TIMER_ABSTIME`, but a caller passing times of its own might).
pub const fn wake_latency_ns(deadline_ns: u64, wake_ns: u64) -> u64 {
    wake_ns.saturating_sub(deadline_ns)
}

/// What is known when a cycle starts.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CycleStart {
    /// Index of the deadline: `deadline_ns = first + cycle·period`. Skipped
    /// deadlines leave gaps.
    pub cycle: u64,
    /// The deadline the cycle was scheduled for.
    pub deadline_ns: u64,
    /// When the process woke up.
    pub wake_ns: u64,
}

impl CycleStart {
    /// Wake-up latency of this cycle, `wake_ns − deadline_ns`.
    pub const fn wake_latency_ns(&self) -> u64 {
        wake_latency_ns(self.deadline_ns, self.wake_ns)
    }
}

/// What is known when the work of a cycle has ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CycleEnd {
    /// When the work ended.
    pub work_end_ns: u64,
    /// This cycle ended after the next deadline.
    pub overrun: bool,
    /// Deadlines skipped at the end of this cycle ([`MissedCycles::Skip`]).
    pub skipped_now: u64,
    /// Overruns since the cycle was created.
    pub overruns: u64,
    /// Deadlines skipped since the cycle was created.
    pub skipped_cycles: u64,
    /// The deadline the next [`PeriodicCycle::wait`] sleeps until.
    pub next_deadline_ns: u64,
}

/// A periodic loop on absolute deadlines of `CLOCK_MONOTONIC`.
///
/// Call [`wait`](Self::wait) and [`end`](Self::end) alternately, once per
/// cycle.
#[derive(Debug, Clone)]
pub struct PeriodicCycle {
    period_ns: u64,
    policy: MissedCycles,
    deadline_ns: u64,
    cycle: u64,
    overruns: u64,
    skipped: u64,
}

impl PeriodicCycle {
    /// A cycle of `period_ns` whose first deadline is one period from now.
    ///
    /// # Panics
    ///
    /// If `period_ns` is 0: the configuration must refuse it before.
    pub fn new(period_ns: u64, policy: MissedCycles) -> Self {
        Self::with_first_deadline(monotonic_ns().saturating_add(period_ns), period_ns, policy)
    }

    /// A cycle whose first deadline is `first_deadline_ns` (e.g. a common
    /// start time handed to every process, so that their phases are known).
    ///
    /// # Panics
    ///
    /// If `period_ns` is 0: the configuration must refuse it before.
    pub fn with_first_deadline(
        first_deadline_ns: u64,
        period_ns: u64,
        policy: MissedCycles,
    ) -> Self {
        assert!(period_ns > 0, "PeriodicCycle: the period must be > 0 ns");
        Self {
            period_ns,
            policy,
            deadline_ns: first_deadline_ns,
            cycle: 0,
            overruns: 0,
            skipped: 0,
        }
    }

    /// Sleeps until the current deadline, then starts the cycle.
    pub fn wait(&mut self) -> CycleStart {
        sleep_until_ns(self.deadline_ns);
        self.start_at(monotonic_ns())
    }

    /// Ends the work of the cycle now and schedules the next deadline.
    pub fn end(&mut self) -> CycleEnd {
        self.end_at(monotonic_ns())
    }

    /// Starts the current cycle as if woken at `wake_ns` (no clock, no sleep).
    pub fn start_at(&mut self, wake_ns: u64) -> CycleStart {
        CycleStart {
            cycle: self.cycle,
            deadline_ns: self.deadline_ns,
            wake_ns,
        }
    }

    /// Ends the current cycle as if the work ended at `work_end_ns`: counts
    /// an overrun, skips passed deadlines per the policy and advances to the
    /// next deadline (no clock).
    pub fn end_at(&mut self, work_end_ns: u64) -> CycleEnd {
        let on_time_next = self.deadline_ns.saturating_add(self.period_ns);
        let overrun = is_overrun(work_end_ns, on_time_next);
        let (next, skipped_now) =
            advance_deadline(self.deadline_ns, self.period_ns, work_end_ns, self.policy);
        self.overruns += overrun as u64;
        self.skipped += skipped_now;
        self.cycle += 1 + skipped_now;
        self.deadline_ns = next;
        CycleEnd {
            work_end_ns,
            overrun,
            skipped_now,
            overruns: self.overruns,
            skipped_cycles: self.skipped,
            next_deadline_ns: next,
        }
    }

    /// The period in ns.
    pub fn period_ns(&self) -> u64 {
        self.period_ns
    }

    /// The deadline the next [`wait`](Self::wait) sleeps until.
    pub fn next_deadline_ns(&self) -> u64 {
        self.deadline_ns
    }

    /// Overruns so far.
    pub fn overruns(&self) -> u64 {
        self.overruns
    }

    /// Deadlines skipped so far.
    pub fn skipped_cycles(&self) -> u64 {
        self.skipped
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const P: u64 = 100;

    #[test]
    fn advance_on_time_keeps_the_phase() {
        assert_eq!(
            advance_deadline(1000, P, 1050, MissedCycles::Skip),
            (1100, 0)
        );
        assert_eq!(
            advance_deadline(1000, P, 1050, MissedCycles::CatchUp),
            (1100, 0)
        );
        // Ending exactly at the next deadline is on time.
        assert_eq!(
            advance_deadline(1000, P, 1100, MissedCycles::Skip),
            (1100, 0)
        );
    }

    #[test]
    fn advance_skips_only_passed_deadlines() {
        // 1100 passed by 1 ns → skipped; 1200 is ahead.
        assert_eq!(
            advance_deadline(1000, P, 1101, MissedCycles::Skip),
            (1200, 1)
        );
        // 1100, 1200, 1300 passed.
        assert_eq!(
            advance_deadline(1000, P, 1350, MissedCycles::Skip),
            (1400, 3)
        );
        // 1100 and 1200 passed, 1300 is now: not skipped.
        assert_eq!(
            advance_deadline(1000, P, 1300, MissedCycles::Skip),
            (1300, 2)
        );
        // Catching up never skips.
        assert_eq!(
            advance_deadline(1000, P, 1350, MissedCycles::CatchUp),
            (1100, 0)
        );
    }

    #[test]
    fn advance_does_not_overflow() {
        let (next, _) = advance_deadline(u64::MAX - 10, P, u64::MAX, MissedCycles::Skip);
        assert_eq!(next, u64::MAX);
    }

    #[test]
    fn overrun_and_latency_edges() {
        assert!(!is_overrun(1100, 1100));
        assert!(is_overrun(1101, 1100));
        assert_eq!(wake_latency_ns(1000, 1042), 42);
        assert_eq!(wake_latency_ns(1000, 990), 0);
    }

    #[test]
    fn cycle_counts_overruns_and_skips_with_skip_policy() {
        let mut c = PeriodicCycle::with_first_deadline(1000, P, MissedCycles::Skip);

        let s = c.start_at(1003);
        assert_eq!((s.cycle, s.deadline_ns, s.wake_latency_ns()), (0, 1000, 3));
        let e = c.end_at(1040);
        assert!(!e.overrun);
        assert_eq!(
            (e.overruns, e.skipped_cycles, e.next_deadline_ns),
            (0, 0, 1100)
        );

        // Cycle 1 runs until 1320: 1200 and 1300 pass, next is 1400 (index 4).
        let s = c.start_at(1101);
        assert_eq!(s.cycle, 1);
        let e = c.end_at(1320);
        assert!(e.overrun);
        assert_eq!((e.skipped_now, e.skipped_cycles, e.overruns), (2, 2, 1));
        assert_eq!(e.next_deadline_ns, 1400);

        let s = c.start_at(1400);
        assert_eq!((s.cycle, s.deadline_ns, s.wake_latency_ns()), (4, 1400, 0));
        let e = c.end_at(1450);
        assert!(!e.overrun);
        assert_eq!((e.overruns, e.skipped_cycles), (1, 2));
        assert_eq!(
            (c.overruns(), c.skipped_cycles(), c.next_deadline_ns()),
            (1, 2, 1500)
        );
    }

    #[test]
    fn cycle_catches_up_back_to_back() {
        let mut c = PeriodicCycle::with_first_deadline(1000, P, MissedCycles::CatchUp);
        c.start_at(1000);
        let e = c.end_at(1250); // overran 1100 and 1200
        assert!(e.overrun);
        assert_eq!((e.next_deadline_ns, e.skipped_now), (1100, 0));
        // The next two cycles start late (latency 150, then ~60) and catch up.
        let s = c.start_at(1250);
        assert_eq!((s.cycle, s.wake_latency_ns()), (1, 150));
        let e = c.end_at(1260);
        assert!(e.overrun, "ended after 1200");
        let s = c.start_at(1260);
        assert_eq!((s.cycle, s.deadline_ns), (2, 1200));
        let e = c.end_at(1270);
        assert!(!e.overrun);
        assert_eq!(e.next_deadline_ns, 1300);
        assert_eq!((c.overruns(), c.skipped_cycles()), (2, 0));
    }

    #[test]
    fn telemetry_from_cycle_copies_the_times() {
        use crate::samples::{CycleTelemetry, ProcessKind, NOT_MEASURED};
        let mut c = PeriodicCycle::with_first_deadline(1000, P, MissedCycles::Skip);
        let s = c.start_at(1010);
        let e = c.end_at(1060);
        let t = CycleTelemetry::from_cycle(ProcessKind::Controller, &s, &e);
        assert_eq!(t.process_kind(), Some(ProcessKind::Controller));
        assert_eq!(
            (t.cycle, t.deadline_ns, t.wake_ns, t.work_end_ns),
            (0, 1000, 1010, 1060)
        );
        assert_eq!((t.compute_ns, t.wake_latency_ns()), (50, 10));
        assert_eq!(
            (t.latency_ns, t.estimate_age_ns),
            (NOT_MEASURED, NOT_MEASURED)
        );
    }

    #[test]
    fn real_cycle_runs_a_few_periods() {
        // Real sleeping, but no assertion on durations: only that deadlines
        // are respected as lower bounds and the bookkeeping is consistent.
        let mut c = PeriodicCycle::new(200_000, MissedCycles::Skip);
        let mut last = 0;
        for _ in 0..5 {
            let s = c.wait();
            assert!(s.wake_ns >= s.deadline_ns);
            assert!(s.cycle >= last);
            last = s.cycle;
            let e = c.end();
            assert!(e.next_deadline_ns > s.deadline_ns);
            assert_eq!((e.next_deadline_ns - s.deadline_ns) % 200_000, 0);
        }
    }
}
