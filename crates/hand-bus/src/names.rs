//! Service names `<instance>/<process>/<topic>` and the quality of service
//! of each topic.
//!
//! The instance name separates two stacks on one machine (`--instance`,
//! default [`DEFAULT_INSTANCE`]). A [`Topic`] binds a name to its sample
//! type and its QoS, so every process opens a topic with the same type and
//! the same settings: iceoryx2 treats the QoS given when opening an
//! existing service as minimum requirements, and two builds that disagreed
//! would refuse each other.

use core::marker::PhantomData;

use crate::error::BusError;
use crate::samples::{
    ControlReply, ControlRequest, CycleTelemetry, PlantRecord, PlantState, ProcessKind,
    TorqueCommand, VisionEstimate, VisionFrame,
};

/// Instance used when the operator gives none.
pub const DEFAULT_INSTANCE: &str = "hand";

/// Longest accepted instance name. iceoryx2 service names are limited to
/// 255 bytes; this leaves room for the longest `/<process>/<topic>`.
pub const MAX_INSTANCE_LEN: usize = 64;

/// Buffer and history settings of a topic.
///
/// Every topic uses iceoryx2's "safe overflow": when a subscriber's buffer
/// is full the oldest sample is replaced by the newest, so a slow or dead
/// reader never blocks a real-time writer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Qos {
    /// Samples a subscriber can hold before the oldest is overwritten.
    pub subscriber_buffer: usize,
    /// Samples the recorder's subscriber holds
    /// ([`Bus::recording_subscriber`](crate::Bus::recording_subscriber)):
    /// at least a second of the topic at its highest rate, so that a
    /// recorder late by that much loses nothing. The service's largest
    /// buffer; at least `subscriber_buffer`.
    pub recorder_buffer: usize,
    /// Samples a subscriber that connects late receives from the past.
    pub history: usize,
    /// Publishers that may exist at once (and notifiers of the event).
    pub max_publishers: usize,
    /// Subscribers that may exist at once (and listeners of the event).
    pub max_subscribers: usize,
    /// Nodes (processes, or threads with their own node) that may open it.
    pub max_nodes: usize,
}

impl Qos {
    /// State, estimate and command. In lockstep at most one sample is in
    /// flight per topic, so 64 never overflows; in real time the reader
    /// takes the newest ([`Subscriber::receive_latest`](crate::Subscriber))
    /// and the buffer only bounds how much it has to skip. History 1 lets a
    /// late reader get the current value at once. The recorder's buffer
    /// holds two seconds at 1 kHz.
    pub const STREAM: Qos = Qos {
        subscriber_buffer: 64,
        recorder_buffer: 2048,
        history: 1,
        max_publishers: 2,
        max_subscribers: 8,
        max_nodes: 16,
    };

    /// Per-cycle telemetry: the supervisor drains it a few times a second
    /// while processes publish at 1 kHz or, in lockstep, faster, so the
    /// buffer is large. A record lost anyway shows as a cycle-index gap.
    pub const TELEMETRY: Qos = Qos {
        subscriber_buffer: 4096,
        recorder_buffer: 4096,
        history: 0,
        max_publishers: 2,
        max_subscribers: 4,
        max_nodes: 16,
    };

    /// The plant's per-sample record, read by the recorder only: a buffer
    /// of four seconds at 1 kHz, so that a recorder that is late by up to
    /// that much loses nothing. Nobody reads it late: no history.
    pub const RECORD: Qos = Qos {
        subscriber_buffer: 4096,
        recorder_buffer: 4096,
        history: 0,
        max_publishers: 1,
        max_subscribers: 4,
        max_nodes: 16,
    };

    /// Control requests and replies: rare and small.
    pub const CONTROL: Qos = Qos {
        subscriber_buffer: 16,
        recorder_buffer: 16,
        history: 0,
        max_publishers: 2,
        max_subscribers: 4,
        max_nodes: 16,
    };

    /// Camera images (300 KB each). Every chunk of the publisher's pool
    /// costs a frame of shared memory, and the pool holds, per subscriber,
    /// its buffer plus one borrowed sample: a buffer of 2 and no history
    /// keep the pool near 4 MB. A viewer wants the newest frame, not a
    /// backlog.
    pub const FRAME: Qos = Qos {
        subscriber_buffer: 2,
        recorder_buffer: 2,
        history: 0,
        max_publishers: 1,
        max_subscribers: 4,
        max_nodes: 16,
    };
}

/// A service name bound to its sample type `T` and its [`Qos`]. Obtain one
/// from [`ServiceNames`].
pub struct Topic<T> {
    name: String,
    qos: Qos,
    _sample: PhantomData<fn() -> T>,
}

impl<T> Topic<T> {
    pub(crate) fn new(name: String, qos: Qos) -> Self {
        Self {
            name,
            qos,
            _sample: PhantomData,
        }
    }

    /// The full iceoryx2 service name, `<instance>/<process>/<topic>`.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// The QoS every process uses for this topic.
    pub fn qos(&self) -> Qos {
        self.qos
    }
}

impl<T> Clone for Topic<T> {
    fn clone(&self) -> Self {
        Self::new(self.name.clone(), self.qos)
    }
}

impl<T> core::fmt::Debug for Topic<T> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Topic")
            .field("name", &self.name)
            .field("qos", &self.qos)
            .finish()
    }
}

/// The topics of one stack instance.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ServiceNames {
    instance: String,
}

impl ServiceNames {
    /// Names for the stack `instance`. The instance must be 1 to
    /// [`MAX_INSTANCE_LEN`] characters of `[A-Za-z0-9_-]`: it becomes part
    /// of file names in iceoryx2's directory, and a `/` would make it look
    /// like a process level of the name.
    pub fn new(instance: &str) -> Result<Self, BusError> {
        validate_instance(instance)?;
        Ok(Self {
            instance: instance.to_owned(),
        })
    }

    /// The instance name.
    pub fn instance(&self) -> &str {
        &self.instance
    }

    fn name(&self, process: ProcessKind, topic: &str) -> String {
        format!("{}/{}/{}", self.instance, process.as_str(), topic)
    }

    /// `<instance>/plant/state`: the plant's [`PlantState`].
    pub fn plant_state(&self) -> Topic<PlantState> {
        Topic::new(self.name(ProcessKind::Plant, "state"), Qos::STREAM)
    }

    /// `<instance>/plant/ground_truth`: the plant's [`PlantState`] with the
    /// object's pose as the world has it, for the simulated camera and the
    /// report. Published by a hardware backend, whose `plant/state` carries
    /// only what the drives measure (the object's pose is NaN there); with
    /// the drive emulator the pose is the emulated hand's, with real drives
    /// it stays NaN.
    pub fn plant_ground_truth(&self) -> Topic<PlantState> {
        Topic::new(self.name(ProcessKind::Plant, "ground_truth"), Qos::STREAM)
    }

    /// `<instance>/plant/record`: the plant's [`PlantRecord`] of every
    /// sample, for the recorder.
    pub fn plant_record(&self) -> Topic<PlantRecord> {
        Topic::new(self.name(ProcessKind::Plant, "record"), Qos::RECORD)
    }

    /// `<instance>/vision/estimate`: vision's [`VisionEstimate`].
    pub fn vision_estimate(&self) -> Topic<VisionEstimate> {
        Topic::new(self.name(ProcessKind::Vision, "estimate"), Qos::STREAM)
    }

    /// `<instance>/vision/frame`: the camera's [`VisionFrame`]s (estimator
    /// mode `image`).
    pub fn vision_frame(&self) -> Topic<VisionFrame> {
        Topic::new(self.name(ProcessKind::Vision, "frame"), Qos::FRAME)
    }

    /// `<instance>/controller/command`: the controller's [`TorqueCommand`].
    pub fn controller_command(&self) -> Topic<TorqueCommand> {
        Topic::new(self.name(ProcessKind::Controller, "command"), Qos::STREAM)
    }

    /// `<instance>/<process>/telemetry`: the [`CycleTelemetry`] of `process`.
    pub fn telemetry(&self, process: ProcessKind) -> Topic<CycleTelemetry> {
        Topic::new(self.name(process, "telemetry"), Qos::TELEMETRY)
    }

    /// `<instance>/supervisor/control`: the supervisor's [`ControlRequest`]s.
    pub fn supervisor_control(&self) -> Topic<ControlRequest> {
        Topic::new(self.name(ProcessKind::Supervisor, "control"), Qos::CONTROL)
    }

    /// `<instance>/<process>/control_reply`: the [`ControlReply`]s of the
    /// process that handles control requests (vision).
    pub fn control_reply(&self, process: ProcessKind) -> Topic<ControlReply> {
        Topic::new(self.name(process, "control_reply"), Qos::CONTROL)
    }
}

fn validate_instance(instance: &str) -> Result<(), BusError> {
    let reason = if instance.is_empty() {
        Some("it is empty".to_owned())
    } else if instance.len() > MAX_INSTANCE_LEN {
        Some(format!(
            "it has {} characters, at most {MAX_INSTANCE_LEN} are accepted",
            instance.len()
        ))
    } else {
        instance
            .chars()
            .find(|c| !(c.is_ascii_alphanumeric() || *c == '_' || *c == '-'))
            .map(|c| format!("it contains {c:?}"))
    };
    match reason {
        None => Ok(()),
        Some(reason) => Err(BusError::InvalidInstance {
            instance: instance.to_owned(),
            reason,
        }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_follow_instance_process_topic() {
        let n = ServiceNames::new("hand").unwrap();
        assert_eq!(n.instance(), "hand");
        assert_eq!(n.plant_state().name(), "hand/plant/state");
        assert_eq!(n.plant_record().name(), "hand/plant/record");
        assert_eq!(n.vision_estimate().name(), "hand/vision/estimate");
        assert_eq!(n.vision_frame().name(), "hand/vision/frame");
        assert_eq!(n.controller_command().name(), "hand/controller/command");
        assert_eq!(
            n.telemetry(ProcessKind::Vision).name(),
            "hand/vision/telemetry"
        );
        assert_eq!(n.supervisor_control().name(), "hand/supervisor/control");
        assert_eq!(
            n.control_reply(ProcessKind::Vision).name(),
            "hand/vision/control_reply"
        );
        assert_eq!(n.plant_state().qos(), Qos::STREAM);
        assert_eq!(n.telemetry(ProcessKind::Plant).qos(), Qos::TELEMETRY);
    }

    #[test]
    fn valid_instances_are_accepted() {
        for ok in ["hand", "a", "Run_2-b", "0", &"x".repeat(MAX_INSTANCE_LEN)] {
            assert!(ServiceNames::new(ok).is_ok(), "{ok:?} refused");
        }
    }

    #[test]
    fn invalid_instances_are_refused_with_the_reason() {
        let cases = [
            ("", "empty"),
            ("a/b", "'/'"),
            ("a b", "' '"),
            ("händ", "'ä'"),
            ("x.y", "'.'"),
        ];
        for (bad, why) in cases {
            let err = ServiceNames::new(bad).expect_err(bad);
            let msg = err.to_string();
            assert!(
                matches!(err, BusError::InvalidInstance { .. }),
                "{bad:?}: {err:?}"
            );
            assert!(msg.contains(why), "{bad:?}: {msg}");
            assert!(msg.contains("[A-Za-z0-9_-]"), "{msg}");
        }
        let long = "x".repeat(MAX_INSTANCE_LEN + 1);
        let msg = ServiceNames::new(&long).unwrap_err().to_string();
        assert!(msg.contains("at most 64"), "{msg}");
    }

    #[test]
    fn qos_keeps_history_within_buffer() {
        for q in [
            Qos::STREAM,
            Qos::RECORD,
            Qos::TELEMETRY,
            Qos::CONTROL,
            Qos::FRAME,
        ] {
            assert!(q.history <= q.subscriber_buffer);
            assert!(q.subscriber_buffer <= q.recorder_buffer);
            assert!(q.subscriber_buffer >= 1 && q.max_subscribers >= 1);
        }
    }
}
