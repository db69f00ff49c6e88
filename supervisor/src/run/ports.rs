//! The supervisor's own ports on the stack's bus: what it records, and its
//! acknowledgement of the rows written (lockstep's flow control).
//!
//! Every subscription is a recording one (`Bus::recording_subscriber`):
//! its buffer holds a second or more of its topic, so that a supervisor
//! late by that much loses nothing.

use hand_bus::{
    monotonic_ns, Bus, BusError, ControlReply, ControlRequest, CycleTelemetry, PlantRecord,
    PlantState, ProcessKind, Subscriber, TelemetryPublisher, TorqueCommand, VisionEstimate,
    VisionFrame,
};
use hand_stack::config::{PlantBackend, StackConfig};

use super::recorder::Recorder;
use crate::record::format::{self, Channel};

/// The topics only `run.mcap` needs (the report needs none of them).
struct RecordedOnly {
    /// Backend canopen: `plant/state` (the report reads the ground truth).
    plant_state: Option<Subscriber<PlantState>>,
    estimates: Subscriber<VisionEstimate>,
    commands: Subscriber<TorqueCommand>,
    control: Subscriber<ControlRequest>,
    replies: Subscriber<ControlReply>,
    /// `--record-frames`: the camera's frames.
    frames: Option<Subscriber<VisionFrame>>,
}

/// The supervisor's subscriptions and its telemetry publisher.
pub(super) struct Ports {
    states: Subscriber<PlantState>,
    /// Where `states` goes in the recording.
    states_channel: Channel<PlantState>,
    records: Subscriber<PlantRecord>,
    telemetry: [Subscriber<CycleTelemetry>; 3],
    recorded_only: Option<RecordedOnly>,
    acks: TelemetryPublisher,
}

/// The telemetry subscriptions' processes, by child index.
const TELEMETRY_OF: [ProcessKind; 3] = [
    ProcessKind::Plant,
    ProcessKind::Vision,
    ProcessKind::Controller,
];

impl Ports {
    /// Opens the ports of the stack `cfg` describes; with `recording`, also
    /// those of the topics only the recording needs, the camera frames'
    /// only with `frames` too.
    pub(super) fn open(
        bus: &Bus,
        cfg: &StackConfig,
        recording: bool,
        frames: bool,
    ) -> Result<Self, BusError> {
        let n = bus.names();
        let canopen = cfg.plant.backend == PlantBackend::Canopen;
        // The drives' backend publishes the object's pose, which the
        // report needs, only on its ground-truth topic (hand_io::truth).
        let (states, states_channel) = if canopen {
            (n.plant_ground_truth(), format::PLANT_GROUND_TRUTH)
        } else {
            (n.plant_state(), format::PLANT_STATE)
        };
        let recorded_only = recording
            .then(|| -> Result<_, BusError> {
                Ok(RecordedOnly {
                    plant_state: canopen
                        .then(|| bus.recording_subscriber(&n.plant_state()))
                        .transpose()?,
                    estimates: bus.recording_subscriber(&n.vision_estimate())?,
                    commands: bus.recording_subscriber(&n.controller_command())?,
                    control: bus.recording_subscriber(&n.supervisor_control())?,
                    replies: bus.recording_subscriber(&n.control_reply(ProcessKind::Vision))?,
                    frames: frames
                        .then(|| bus.recording_subscriber(&n.vision_frame()))
                        .transpose()?,
                })
            })
            .transpose()?;
        Ok(Self {
            states: bus.recording_subscriber(&states)?,
            states_channel,
            records: bus.recording_subscriber(&n.plant_record())?,
            telemetry: [
                bus.recording_subscriber(&n.telemetry(TELEMETRY_OF[0]))?,
                bus.recording_subscriber(&n.telemetry(TELEMETRY_OF[1]))?,
                bus.recording_subscriber(&n.telemetry(TELEMETRY_OF[2]))?,
            ],
            recorded_only,
            acks: TelemetryPublisher::open(bus, ProcessKind::Supervisor)?,
        })
    }

    /// Whether every subscription has a publisher.
    pub(super) fn all_connected(&self) -> bool {
        let recorded = self.recorded_only.as_ref().is_none_or(|r| {
            r.estimates.publisher_count() >= 1 && r.commands.publisher_count() >= 1
        });
        self.states.publisher_count() >= 1
            && self.records.publisher_count() >= 1
            && self.telemetry.iter().all(|t| t.publisher_count() >= 1)
            && recorded
    }

    /// Drains the telemetry into the recorder; says, by child index, whose
    /// arrived.
    pub(super) fn drain_telemetry(&self, rec: &mut Recorder) -> Result<[bool; 3], BusError> {
        let mut heard = [false; 3];
        for (i, t) in self.telemetry.iter().enumerate() {
            heard[i] = t.drain(|r| {
                rec.take_telemetry(i, &r);
                rec.record_telemetry(TELEMETRY_OF[i], &r);
            })? > 0;
        }
        Ok(heard)
    }

    /// Drains the states and the plant's records into the recorder, and
    /// every other topic into the recording. `true` when every frame
    /// published so far is taken (or none is recorded): then so is every
    /// frame of the samples whose records were drained, which vision
    /// published before the estimates those records' commands answer.
    pub(super) fn drain_samples(&self, rec: &mut Recorder) -> Result<bool, BusError> {
        let now = monotonic_ns();
        self.states.drain(|s| {
            rec.take_state(s);
            rec.record(&self.states_channel, &s, now);
        })?;
        self.records.drain(|r| {
            rec.record(&format::PLANT_RECORD, &r, now);
            rec.take_record(r);
        })?;
        let mut frames_taken = true;
        if let Some(r) = &self.recorded_only {
            if let Some(s) = &r.plant_state {
                s.drain(|s| rec.record(&format::PLANT_STATE, &s, now))?;
            }
            r.estimates
                .drain(|s| rec.record(&format::VISION_ESTIMATE, &s, now))?;
            r.commands
                .drain(|s| rec.record(&format::CONTROLLER_COMMAND, &s, now))?;
            r.control
                .drain(|s| rec.record(&format::SUPERVISOR_CONTROL, &s, now))?;
            r.replies
                .drain(|s| rec.record(&format::VISION_CONTROL_REPLY, &s, now))?;
            if let Some(frames) = &r.frames {
                // 300 KB each: read in place, never copied out. At most a
                // buffer's worth per call: a recorder slower than the
                // camera loses frames (counted) instead of starving every
                // other topic and the run's supervision (in lockstep the
                // plant waits for the rest: see `Ports::acknowledge`).
                frames_taken = false;
                for _ in 0..hand_bus::Qos::FRAME.recorder_buffer {
                    if frames
                        .receive_in_place(|f| rec.record_frame(f, now))?
                        .is_none()
                    {
                        frames_taken = true;
                        break;
                    }
                }
            }
        }
        rec.flush_recording_if_due(now);
        Ok(frames_taken)
    }

    /// Tells the plant that `rows` rows are written (lockstep: it never
    /// runs further ahead than its window). With the frames recorded, only
    /// after a [`Ports::drain_samples`] that took every frame, so that the
    /// frames of a window never outnumber their subscription's buffer.
    pub(super) fn acknowledge(&self, rows: u64) -> Result<(), BusError> {
        let mut ack = CycleTelemetry::new(ProcessKind::Supervisor, rows);
        ack.wake_ns = monotonic_ns();
        self.acks.publish(ack)
    }
}
