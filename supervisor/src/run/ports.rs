//! The supervisor's own ports on the stack's bus: what it records, and its
//! acknowledgement of the rows written (lockstep's flow control).

use hand_bus::{
    monotonic_ns, Bus, BusError, CycleTelemetry, PlantRecord, PlantState, ProcessKind, Subscriber,
    TelemetryPublisher,
};
use hand_stack::config::{PlantBackend, StackConfig};

use super::recorder::Recorder;

/// The supervisor's subscriptions and its telemetry publisher.
pub(super) struct Ports {
    states: Subscriber<PlantState>,
    records: Subscriber<PlantRecord>,
    telemetry: [Subscriber<CycleTelemetry>; 3],
    acks: TelemetryPublisher,
}

impl Ports {
    /// Opens the ports of the stack `cfg` describes.
    pub(super) fn open(bus: &Bus, cfg: &StackConfig) -> Result<Self, BusError> {
        let n = bus.names();
        Ok(Self {
            // The drives' backend publishes the object's pose, which the
            // report needs, only on its ground-truth topic (hand_io::truth).
            states: bus.subscriber(&match cfg.plant.backend {
                PlantBackend::Sim => n.plant_state(),
                PlantBackend::Canopen => n.plant_ground_truth(),
            })?,
            records: bus.subscriber(&n.plant_record())?,
            telemetry: [
                bus.subscriber(&n.telemetry(ProcessKind::Plant))?,
                bus.subscriber(&n.telemetry(ProcessKind::Vision))?,
                bus.subscriber(&n.telemetry(ProcessKind::Controller))?,
            ],
            acks: TelemetryPublisher::open(bus, ProcessKind::Supervisor)?,
        })
    }

    /// Whether every subscription has a publisher.
    pub(super) fn all_connected(&self) -> bool {
        self.states.publisher_count() >= 1
            && self.records.publisher_count() >= 1
            && self.telemetry.iter().all(|t| t.publisher_count() >= 1)
    }

    /// Drains the telemetry into the recorder; says, by child index, whose
    /// arrived.
    pub(super) fn drain_telemetry(&self, rec: &mut Recorder) -> Result<[bool; 3], BusError> {
        let mut heard = [false; 3];
        for (i, t) in self.telemetry.iter().enumerate() {
            heard[i] = t.drain(|r| rec.take_telemetry(i, &r))? > 0;
        }
        Ok(heard)
    }

    /// Drains the states and the plant's records into the recorder.
    pub(super) fn drain_samples(&self, rec: &mut Recorder) -> Result<(), BusError> {
        self.states.drain(|s| rec.take_state(s))?;
        self.records.drain(|r| rec.take_record(r))?;
        Ok(())
    }

    /// Tells the plant that `rows` rows are written (lockstep: it never
    /// runs further ahead than its window).
    pub(super) fn acknowledge(&self, rows: u64) -> Result<(), BusError> {
        let mut ack = CycleTelemetry::new(ProcessKind::Supervisor, rows);
        ack.wake_ns = monotonic_ns();
        self.acks.publish(ack)
    }
}
