//! Per-cycle telemetry: each process publishes one [`CycleTelemetry`]
//! record per cycle on `<instance>/<process>/telemetry`; the supervisor
//! turns them into histograms.

use crate::cycle::{CycleEnd, CycleStart};
use crate::error::BusError;
use crate::samples::{CycleTelemetry, ProcessKind};
use crate::transport::{Bus, Publisher};

/// The telemetry output of one process.
#[derive(Debug)]
pub struct TelemetryPublisher {
    process: ProcessKind,
    publisher: Publisher<CycleTelemetry>,
}

impl TelemetryPublisher {
    /// Opens `<instance>/<process>/telemetry` for writing.
    pub fn open(bus: &Bus, process: ProcessKind) -> Result<Self, BusError> {
        let publisher = bus.publisher(&bus.names().telemetry(process))?;
        Ok(Self { process, publisher })
    }

    /// The process this publisher speaks for.
    pub fn process(&self) -> ProcessKind {
        self.process
    }

    /// Publishes the record of a real-time cycle; `fill` sets the
    /// process-specific fields (`latency_ns`, `estimate_age_ns`, a narrower
    /// `compute_ns`).
    pub fn publish_cycle(
        &self,
        start: &CycleStart,
        end: &CycleEnd,
        fill: impl FnOnce(&mut CycleTelemetry),
    ) -> Result<(), BusError> {
        let mut record = CycleTelemetry::from_cycle(self.process, start, end);
        fill(&mut record);
        self.publish(record)
    }

    /// Publishes `record` as it is (lockstep, or a record built by hand);
    /// its `process` field is set to this publisher's process.
    pub fn publish(&self, mut record: CycleTelemetry) -> Result<(), BusError> {
        record.process = self.process.as_u32();
        self.publisher.publish(record).map(|_| ())
    }
}
