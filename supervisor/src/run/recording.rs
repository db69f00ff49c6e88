//! What the recorder hands to `run.mcap`: every sample the ports receive,
//! the supervisor's fault actions and restarts. Nothing here when the run
//! does not record (lockstep without `--record`).
//!
//! A [`RecordingSwitch`] lets another thread (the bench's slices) pause the
//! writing: while paused the samples are still drained and counted, only
//! not encoded nor written, and the summary lists the paused seconds.

use std::collections::BTreeSet;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;

use hand_bus::{CycleTelemetry, ProcessKind, VisionFrame};
use hand_stack::faults::FaultProcess;

use super::children::Restart;
use super::recorder::Recorder;
use crate::record::format::{self, Channel, FaultEvent, Recordable, RestartEvent};
use crate::record::RecordingWriter;

/// Pauses and resumes a run's recording from outside the run, and tells
/// when the run started (its slices are on the run's axis).
#[derive(Debug, Default)]
pub struct RecordingSwitch {
    paused: AtomicBool,
    /// The run's `t0` on the monotonic clock; 0 until it is set.
    t0_ns: AtomicU64,
}

impl RecordingSwitch {
    /// Pauses (`true`) or resumes the writing; it takes effect at the
    /// recorder's next pass (within a millisecond or so).
    pub fn set_paused(&self, paused: bool) {
        self.paused.store(paused, Ordering::Relaxed);
    }

    /// The run's start `t0` (`hand_bus::monotonic_ns`), once it is set.
    pub fn t0_ns(&self) -> Option<u64> {
        Some(self.t0_ns.load(Ordering::Relaxed)).filter(|&t| t != 0)
    }
}

/// The run's recording and the supervisor's own events in it.
pub(super) struct Recording {
    writer: RecordingWriter,
    switch: Option<Arc<RecordingSwitch>>,
    paused_seconds: BTreeSet<u64>,
    fault_events: u64,
    restart_events: u64,
    /// By restart index: whether its `died` event and its `started` event
    /// are written.
    restarts_written: Vec<(bool, bool)>,
}

impl Recording {
    pub(super) fn new(writer: RecordingWriter, switch: Option<Arc<RecordingSwitch>>) -> Self {
        Self {
            writer,
            switch,
            paused_seconds: BTreeSet::new(),
            fault_events: 0,
            restart_events: 0,
            restarts_written: Vec::new(),
        }
    }
}

impl Recorder {
    /// Records `sample` on `channel`, received at `now_ns`.
    pub(super) fn record<T: Recordable>(&mut self, channel: &Channel<T>, sample: &T, now_ns: u64) {
        if let Some(r) = &mut self.recording {
            r.writer.write(channel, sample, now_ns);
        }
    }

    /// Records child `process`'s telemetry record.
    pub(super) fn record_telemetry(&mut self, process: ProcessKind, r: &CycleTelemetry) {
        if let Some(rec) = &mut self.recording {
            rec.writer.write_telemetry(process, r);
        }
    }

    /// Records a camera frame, read where it lies, received at `now_ns`.
    pub(super) fn record_frame(&mut self, frame: &VisionFrame, now_ns: u64) {
        if let Some(r) = &mut self.recording {
            r.writer.write_frame(frame, now_ns);
        }
    }

    /// Puts what is recorded into the file, once a second; follows the
    /// switch, if the run has one.
    pub(super) fn flush_recording_if_due(&mut self, now_ns: u64) {
        let epoch_ns = self.epoch_ns;
        if let Some(r) = &mut self.recording {
            if let Some(switch) = &r.switch {
                if epoch_ns != 0 {
                    switch.t0_ns.store(epoch_ns, Ordering::Relaxed);
                }
                let paused = switch.paused.load(Ordering::Relaxed);
                r.writer.set_paused(paused);
                if paused && now_ns >= epoch_ns && epoch_ns != 0 {
                    r.paused_seconds.insert((now_ns - epoch_ns) / 1_000_000_000);
                }
            }
            r.writer.flush_if_due(now_ns);
        }
    }

    /// Records a fault action: `signal` sent to `process` at `at_s` of the
    /// run.
    pub(super) fn record_fault(
        &mut self,
        process: FaultProcess,
        signal: i32,
        at_s: f64,
        now_ns: u64,
    ) {
        let Some(r) = &mut self.recording else { return };
        let event = FaultEvent {
            seq: r.fault_events,
            sent_ns: now_ns,
            at_s,
            process: process.as_str().to_owned(),
            signal: match signal {
                libc::SIGSTOP => "SIGSTOP".to_owned(),
                libc::SIGCONT => "SIGCONT".to_owned(),
                libc::SIGKILL => "SIGKILL".to_owned(),
                other => format!("signal {other}"),
            },
        };
        r.fault_events += 1;
        r.writer.write(&format::SUPERVISOR_FAULT, &event, now_ns);
    }

    /// Records the restarts' steps not recorded yet: each death, each new
    /// start. A death also tells the loss count that the process's topics
    /// get a new publisher.
    pub(super) fn record_restarts(&mut self, restarts: &[Restart], now_ns: u64) {
        let Some(rec) = &mut self.recording else {
            return;
        };
        rec.restarts_written.resize(restarts.len(), (false, false));
        let mut due = Vec::new();
        for (r, written) in restarts.iter().zip(rec.restarts_written.iter_mut()) {
            if !written.0 {
                written.0 = true;
                due.push(restart_event(r, "died", now_ns));
                let process = match r.process.as_str() {
                    "vision" => ProcessKind::Vision,
                    _ => ProcessKind::Controller,
                };
                rec.writer.publisher_replaced(process);
            }
            if !written.1 && r.restarted_at_s.is_finite() {
                written.1 = true;
                due.push(restart_event(r, "started", now_ns));
            }
        }
        for mut event in due {
            event.seq = rec.restart_events;
            rec.restart_events += 1;
            rec.writer
                .write(&format::SUPERVISOR_RESTART, &event, now_ns);
        }
    }

    /// Closes the recording, if the run has one.
    pub(super) fn finish_recording(&mut self) -> Option<crate::record::RecordingSummary> {
        self.recording.take().map(|r| {
            let mut summary = r.writer.finish();
            summary.paused_seconds = r.paused_seconds.into_iter().collect();
            summary
        })
    }
}

fn restart_event(r: &Restart, step: &str, now_ns: u64) -> RestartEvent {
    RestartEvent {
        seq: 0,
        seen_ns: now_ns,
        process: r.process.clone(),
        step: step.to_owned(),
        restart: r.restart,
        how: r.how.clone(),
        died_at_s: r.died_at_s,
        died_at_run_s: r.died_at_run_s,
        restarted_at_s: if step == "died" {
            f64::NAN
        } else {
            r.restarted_at_s
        },
    }
}
