//! Shared transport and timing layer of the hand stack.
//!
//! - [`samples`]: the `#[repr(C)]` samples exchanged by the processes
//!   ([`PlantState`], [`VisionEstimate`], [`TorqueCommand`],
//!   [`CycleTelemetry`], [`ControlRequest`], [`ControlReply`], and the
//!   camera image [`VisionFrame`]).
//! - [`ServiceNames`]: `<instance>/<process>/<topic>` names, each a typed
//!   [`Topic`] with its QoS.
//! - [`Bus`], [`Publisher`], [`Subscriber`]: iceoryx2 0.10 ports with an
//!   event beside each topic, so a receiver can block ([`WaitStrategy`]);
//!   [`cleanup_stale_resources`] removes what dead processes left.
//! - [`monotonic_ns`], [`PeriodicCycle`]: the clock and the absolute-deadline
//!   cycle with wake-up latency, overruns and skipping; [`cpu_time_ns`]: CPU
//!   time of the process, its children or a thread.
//! - [`apply_rt`]: `SCHED_FIFO`, `mlockall`, CPU affinity, a PM QoS
//!   request on `/dev/cpu_dma_latency`, best effort.
//! - [`TelemetryPublisher`]: one record per cycle for the supervisor.
//! - [`RoleLock`]: one process per role per instance.
//!
//! A process typically does:
//!
//! ```no_run
//! use core::time::Duration;
//! use hand_bus::*;
//! # fn main() -> Result<(), BusError> {
//! let bus = Bus::open(DEFAULT_INSTANCE, "controller")?;
//! let states = bus.subscriber(&bus.names().plant_state())?;
//! let commands = bus.publisher(&bus.names().controller_command())?;
//! let telemetry = TelemetryPublisher::open(&bus, ProcessKind::Controller)?;
//! let rt = apply_rt(&RtConfig { priority: Some(80), lock_memory: true, ..RtConfig::default() });
//! for w in &rt.warnings { eprintln!("warning: {w}"); }
//! loop {
//!     if let Some(state) = states.wait_receive(WaitStrategy::Block, Duration::from_millis(100))? {
//!         let mut cmd = TorqueCommand { answers_state_seq: state.seq, ..Default::default() };
//!         cmd.t_computed_ns = monotonic_ns();
//!         commands.publish(cmd)?;
//!         let mut rec = CycleTelemetry::new(ProcessKind::Controller, state.seq);
//!         rec.work_end_ns = monotonic_ns();
//!         telemetry.publish(rec)?;
//!     }
//! #   break;
//!     // … check the shutdown flag …
//! }
//! # Ok(()) }
//! ```

pub mod json_f64;
pub mod samples;

mod clock;
mod contention;
mod cycle;
mod error;
mod lock;
mod names;
mod rt;
mod telemetry;
mod transport;
mod wake;

#[cfg(test)]
mod shm_tests;

pub use clock::{cpu_time_ns, cpu_time_s, monotonic_ns, sleep_until_ns, CpuScope, NS_PER_SEC};
pub use cycle::{
    advance_deadline, is_overrun, wake_latency_ns, CycleEnd, CycleStart, MissedCycles,
    PeriodicCycle,
};
pub use error::BusError;
pub use lock::{lock_dir, RoleLock};
pub use names::{Qos, ServiceNames, Topic, DEFAULT_INSTANCE, MAX_INSTANCE_LEN};
pub use rt::{
    apply_rt, cpu_dma_latency_in_force, pin_thread_to_cpu, run_thread_on_idle_time, timer_slack_ns,
    RtConfig, RtReport,
};
pub use samples::{
    ControlReply, ControlRequest, CycleTelemetry, FrameHeader, HistogramAggregate, PlantRecord,
    PlantState, ProcessAggregate, ProcessKind, StackAggregates, TorqueCommand, VisionEstimate,
    VisionFrame, AGGREGATE_HISTOGRAMS, FRAME_PAYLOAD_BYTES, LAYOUT_VERSION, NOT_MEASURED,
};
pub use telemetry::TelemetryPublisher;
pub use transport::{
    cleanup_stale_resources, Bus, BusSample, CleanupReport, Publisher, Subscriber, WaitOutcome,
    WaitStrategy,
};
pub use wake::segment_path as wake_segment_path;
