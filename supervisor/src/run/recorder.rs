//! The recorder: the plant's per-sample records into timeseries rows (one
//! per sample, whatever the controller or vision did), the telemetry into
//! histograms and counters, the plant's states into the watchdog record.

use std::collections::VecDeque;

use control_laws::Trajectory;
use hand_bus::{CycleTelemetry, PlantRecord, PlantState, AGGREGATE_HISTOGRAMS, NOT_MEASURED};
use hand_stack::config::{Mode, StackConfig};
use hand_stack::convert::sample_record_of;
use hdrhistogram::Histogram;
use serde::Serialize;

use super::children::{CONTROLLER, PLANT, VISION};
use super::csv_thread::TimeseriesOutput;
use super::recording::Recording;
use super::rows::RowDigest;
use crate::interval::WindowedRecorder;
use crate::report::{timeseries_row, SummaryBuilder};

/// Counts the plant's hold episodes from its states: each run of states
/// flagged [`PlantState::HOLDING`] is one.
#[derive(Debug, Default)]
pub(super) struct HoldCounter {
    holding: bool,
    episodes: u64,
}

impl HoldCounter {
    /// Takes the next state.
    pub(super) fn observe(&mut self, s: &PlantState) {
        let holding = s.has_flag(PlantState::HOLDING);
        if holding && !self.holding {
            self.episodes += 1;
        }
        self.holding = holding;
    }

    /// Episodes begun so far.
    pub(super) fn episodes(&self) -> u64 {
        self.episodes
    }
}

/// What a child's telemetry said about its cycles during the run.
#[derive(Default)]
pub(super) struct ProcessStats {
    last_cycle: Option<u64>,
    /// Cycles whose record never came.
    pub(super) sequence_gaps: u64,
    /// The largest overrun count it reported.
    pub(super) deadline_misses: u64,
    /// Records taken.
    pub(super) records: u64,
}

/// The latency histograms of the run, in ns.
pub(super) struct Histograms {
    wakeup: [WindowedRecorder; 3],
    compute: [WindowedRecorder; 3],
    sensor_to_actuator: WindowedRecorder,
    estimate_age: WindowedRecorder,
    /// Plant cycles whose command did not arrive before the next deadline.
    pub(super) commands_late: u64,
}

impl Histograms {
    fn new() -> Self {
        Self {
            wakeup: Default::default(),
            compute: Default::default(),
            sensor_to_actuator: WindowedRecorder::new(),
            estimate_age: WindowedRecorder::new(),
            commands_late: 0,
        }
    }

    /// Every histogram by the name of its `histograms/NAME.hgrm`, in the
    /// order of [`hand_bus::AGGREGATE_HISTOGRAMS`].
    pub(super) fn named(&self) -> Vec<(&'static str, &Histogram<u64>)> {
        AGGREGATE_HISTOGRAMS
            .into_iter()
            .zip(self.windowed())
            .map(|(name, r)| (name, r.histogram()))
            .collect()
    }

    /// Every histogram with its intervals, by name, in the order of
    /// [`Histograms::named`].
    pub(super) fn windowed_mut(&mut self) -> [(&'static str, &mut WindowedRecorder); 8] {
        let [pw, vw, cw] = &mut self.wakeup;
        let [pc, vc, cc] = &mut self.compute;
        let recorders = [
            pw,
            vw,
            cw,
            pc,
            vc,
            cc,
            &mut self.sensor_to_actuator,
            &mut self.estimate_age,
        ];
        let mut names = AGGREGATE_HISTOGRAMS.into_iter();
        recorders.map(|r| (names.next().expect("one name per histogram"), r))
    }

    /// Every histogram with its intervals, in the order of [`Histograms::named`].
    pub(super) fn windowed(&self) -> [&WindowedRecorder; 8] {
        let [pw, vw, cw] = &self.wakeup;
        let [pc, vc, cc] = &self.compute;
        [
            pw,
            vw,
            cw,
            pc,
            vc,
            cc,
            &self.sensor_to_actuator,
            &self.estimate_age,
        ]
    }
}

/// What the plant's states said about its safety.
#[derive(Default, Serialize)]
pub(super) struct WatchdogRecord {
    /// Watchdog trips counted by the plant up to the run's last sample.
    trips_during_run: u64,
    /// Watchdog trips counted by the plant up to its last state.
    trips_total: u64,
    /// Commands refused, as the plant's states count them.
    refused_commands: u64,
    /// The state whose step used the last fresh command (the first state
    /// with the final `applied_command_seq`).
    last_command_applied_at_state: Option<u64>,
    /// The first state after it flagged `WATCHDOG_SAFE_OUTPUT`.
    safe_output_at_state: Option<u64>,
    /// The difference: cycles from the last command to the safe output.
    cycles_to_safe_output: Option<u64>,
    /// What the watchdog promises: watchdog_ms / control period + 1 cycles.
    cycles_to_safe_output_limit: u64,
    /// States flagged `WATCHDOG_SAFE_OUTPUT` during the run.
    safe_output_states_during_run: u64,
    /// States flagged `COMMAND_REFUSED`.
    refused_flag_states: u64,
}

impl WatchdogRecord {
    /// Fills in what follows from the whole run: the cycles from the last
    /// command to the safe output.
    pub(super) fn close(&mut self) {
        if let (Some(last), Some(safe)) = (
            self.last_command_applied_at_state,
            self.safe_output_at_state,
        ) {
            self.cycles_to_safe_output = Some(safe.saturating_sub(last));
        }
    }
}

/// Everything the run records, as the samples arrive.
pub(super) struct Recorder {
    pub(super) mode: Mode,
    pub(super) period_ns: u64,
    /// Samples of the whole run.
    pub(super) samples: u64,
    /// Real time: `t0`; lockstep: 0 (times are simulated).
    pub(super) epoch_ns: u64,
    trajectory: Trajectory,
    /// The sample of the next row to write: every row before it is written.
    pub(super) next_row: u64,
    /// Rows of samples the plant never recorded (it skipped their cycles).
    pub(super) rows_skipped: u64,
    records: VecDeque<PlantRecord>,
    /// Writes `timeseries.csv`.
    pub(super) csv: TimeseriesOutput,
    pub(super) summary: SummaryBuilder,
    /// What the report needs of the rows (they are in the files).
    pub(super) rows: RowDigest,
    pub(super) hist: Histograms,
    /// By child index.
    pub(super) procs: [ProcessStats; 3],
    pub(super) watchdog: WatchdogRecord,
    last_applied: u64,
    /// The first state flagged `GRASP_LOST`.
    pub(super) grasp_lost_seq: Option<u64>,
    /// Backend canopen: the first state saying every drive is in quick stop.
    pub(super) drives_stopped_seq: Option<u64>,
    last_state_seq: Option<u64>,
    /// Plant states that never arrived.
    pub(super) state_gaps: u64,
    /// The plant's hold episodes, as its states show them (for the live
    /// view; the report takes the plant's own count).
    pub(super) holds: HoldCounter,
    /// Why `timeseries.csv` could not be written, once it could not: the
    /// run then stops, and no row is tried again.
    pub(super) write_failure: Option<String>,
    /// `run.mcap`, when the run records one.
    pub(super) recording: Option<Recording>,
}

impl Recorder {
    /// A recorder for `cfg` in `mode`, writing its rows with `csv`.
    pub(super) fn new(cfg: &StackConfig, mode: Mode, csv: TimeseriesOutput) -> Self {
        let period_ns = cfg.control_period_ns();
        let samples = cfg.total_samples();
        Self {
            mode,
            period_ns,
            samples,
            epoch_ns: 0,
            trajectory: cfg.trajectory(),
            next_row: 0,
            rows_skipped: 0,
            records: VecDeque::new(),
            csv,
            summary: SummaryBuilder::new(
                cfg.controller_kind().as_str(),
                &cfg.trajectory(),
                cfg.duration_s(),
            ),
            rows: RowDigest::new(samples),
            hist: Histograms::new(),
            procs: Default::default(),
            watchdog: WatchdogRecord {
                cycles_to_safe_output_limit: cfg.watchdog_ns() / period_ns + 1,
                ..Default::default()
            },
            last_applied: NOT_MEASURED,
            grasp_lost_seq: None,
            drives_stopped_seq: None,
            last_state_seq: None,
            state_gaps: 0,
            holds: HoldCounter::default(),
            write_failure: None,
            recording: None,
        }
    }

    /// The time of sample `seq` since the run's start, s.
    pub(super) fn seconds_at(&self, seq: u64) -> f64 {
        seq as f64 * self.period_ns as f64 * 1e-9
    }

    /// The run's time by the plant: the time of the newest state taken, s
    /// (0 before the first). In real time within a sample of the wall
    /// clock; in lockstep the simulated time the stack has reached.
    pub(super) fn run_time_s(&self) -> f64 {
        self.last_state_seq.map_or(0.0, |k| self.seconds_at(k))
    }

    /// Whether the run is over by what the plant said: every row written,
    /// the grasp lost (and every row before it written), or every drive
    /// stopped (nothing more to control).
    pub(super) fn complete(&self) -> bool {
        self.next_row >= self.samples
            || self
                .grasp_lost_seq
                .is_some_and(|s| self.next_row >= s.min(self.samples))
            || self.drives_stopped_seq.is_some()
    }

    /// Watchdog trips the plant's states counted so far (the report's
    /// `watchdog.trips_total`).
    pub(super) fn watchdog_trips(&self) -> u64 {
        self.watchdog.trips_total
    }

    /// Whether the plant has reported its safe output after the last
    /// command it applied.
    pub(super) fn at_safe_output(&self) -> bool {
        self.watchdog.safe_output_at_state.is_some()
    }

    /// Takes a plant state: its safety counters.
    pub(super) fn take_state(&mut self, s: PlantState) {
        if let Some(last) = self.last_state_seq {
            self.state_gaps += s.seq.saturating_sub(last + 1);
        }
        self.last_state_seq = Some(s.seq);
        self.holds.observe(&s);
        let w = &mut self.watchdog;
        w.trips_total = w.trips_total.max(s.watchdog_trips);
        w.refused_commands = w.refused_commands.max(s.refused_commands);
        if s.has_flag(PlantState::COMMAND_REFUSED) {
            w.refused_flag_states += 1;
        }
        if s.seq < self.samples {
            w.trips_during_run = w.trips_during_run.max(s.watchdog_trips);
            if s.has_flag(PlantState::WATCHDOG_SAFE_OUTPUT) {
                w.safe_output_states_during_run += 1;
            }
        }
        if s.applied_command_seq != NOT_MEASURED && s.applied_command_seq != self.last_applied {
            self.last_applied = s.applied_command_seq;
            w.last_command_applied_at_state = Some(s.seq);
            w.safe_output_at_state = None;
        }
        if s.has_flag(PlantState::WATCHDOG_SAFE_OUTPUT) && w.safe_output_at_state.is_none() {
            w.safe_output_at_state = Some(s.seq);
        }
        if s.has_flag(PlantState::GRASP_LOST) {
            self.grasp_lost_seq.get_or_insert(s.seq);
        }
        if s.flags & hand_io::flags::QUICK_STOP != 0 {
            self.drives_stopped_seq.get_or_insert(s.seq);
        }
    }

    /// Takes the plant's record of a sample; its row is written by
    /// [`Recorder::write_rows`].
    pub(super) fn take_record(&mut self, r: PlantRecord) {
        self.records.push_back(r);
    }

    /// Hands the rows of the records taken to `timeseries.csv`'s output
    /// (its thread, or the writer in place once taken back): they come in
    /// sample order from the one plant, each once. Returns how many; the
    /// first write failure is kept in [`Recorder::write_failure`] and no
    /// row is written after it.
    pub(super) fn write_rows(&mut self) -> Result<u64, String> {
        if let Some(why) = &self.write_failure {
            self.records.clear();
            return Err(why.clone());
        }
        if let Some(why) = self.csv.failure() {
            self.write_failure = Some(why.to_owned());
            self.records.clear();
            return Err(why.to_owned());
        }
        let mut batch = Vec::new();
        while let Some(r) = self.records.pop_front() {
            let k = r.state.seq;
            if k < self.next_row || k >= self.samples {
                continue; // a repeat, or after the run's end
            }
            self.rows_skipped += k - self.next_row;
            let record = sample_record_of(&r);
            let t_s = record.t_ns as f64 * 1e-9;
            let row = timeseries_row(&record, self.trajectory.desired(t_s));
            batch.push((k, row));
            self.summary.push(&row);
            self.rows.push(row);
            self.next_row = k + 1;
        }
        let written = batch.len() as u64;
        self.csv.send(batch);
        Ok(written)
    }

    /// Takes child `index`'s record of one cycle, if the cycle belongs to
    /// the run: its counters and latencies.
    pub(super) fn take_telemetry(&mut self, index: usize, r: &CycleTelemetry) {
        let in_run = match (self.mode, index) {
            (Mode::Realtime, VISION) => {
                r.deadline_ns < self.epoch_ns + self.samples * self.period_ns
            }
            _ => r.cycle < self.samples,
        };
        if !in_run {
            return;
        }
        let p = &mut self.procs[index];
        if let Some(last) = p.last_cycle {
            p.sequence_gaps += r.cycle.saturating_sub(last + 1);
        }
        p.last_cycle = Some(r.cycle);
        p.deadline_misses = p.deadline_misses.max(r.overruns);
        p.records += 1;
        // The cycle's time on the run's axis files it into its second.
        let t = match self.mode {
            Mode::Realtime => r.deadline_ns.saturating_sub(self.epoch_ns),
            Mode::Lockstep => r.cycle.saturating_mul(self.period_ns),
        };
        if self.mode == Mode::Realtime {
            self.hist.wakeup[index].record_signed_at(t, r.wake_ns as i64 - r.deadline_ns as i64);
        }
        self.hist.compute[index].record_at(t, r.compute_ns);
        if index == PLANT {
            if r.latency_ns == NOT_MEASURED {
                self.hist.commands_late += 1;
            } else {
                self.hist.sensor_to_actuator.record_at(t, r.latency_ns);
            }
        }
        if index == CONTROLLER && r.estimate_age_ns != NOT_MEASURED {
            self.hist.estimate_age.record_at(t, r.estimate_age_ns);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_run_of_holding_states_is_one_episode() {
        let mut h = HoldCounter::default();
        let flags = [0, 16, 16, 0, 16, 0, 0, 16];
        for f in flags {
            h.observe(&PlantState {
                flags: f,
                ..Default::default()
            });
        }
        assert_eq!(h.episodes(), 3);
    }
}
