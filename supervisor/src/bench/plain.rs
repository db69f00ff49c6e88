//! The floor of the spinning hand-off: iceoryx2's plain publish-subscribe
//! in the shape of its own example (a service opened with the defaults,
//! `loan_uninit` → `write_payload` → `send`, `receive` polled), with no
//! `hand_bus` layer, carrying the stack's state sample, so that the
//! `iceoryx2-spin-state` case's cost over it is `hand_bus`'s.
//!
//! Both ends run in this process, each in a thread of its own pinned to a
//! CPU of its own (CPU 0 measures, CPU 1 echoes) with a node of its own:
//! iceoryx2's shared memory is the same between two threads as between two
//! processes, and spinning pairs are only measured across cores (two
//! spinners at SCHED_FIFO on one core never yield).

use std::sync::{Arc, Barrier};

use hand_bus::{cpu_time_s, monotonic_ns, CpuScope, PlantState};
use hdrhistogram::Histogram;
use iceoryx2::prelude::{ipc, NodeBuilder, ServiceName, SignalHandlingMode};

use crate::histogram::{new_latency_histogram, record_clamped};

/// What the plain round trips measured.
pub(super) struct PlainResult {
    pub hist: Histogram<u64>,
    pub cpu_bench_s: f64,
    pub cpu_echo_s: f64,
    pub wall_s: f64,
}

/// Polls between two `receive` calls, as `hand_bus` spins.
const SPIN_PAUSES: u32 = 4;
/// A round trip not answered within this long has been lost, ns.
const LOST_AFTER_NS: u64 = 5_000_000_000;

fn pin_to(cpu: usize) {
    // A refusal leaves the thread unpinned; the detail of the case says
    // where they were meant to run.
    let _ = hand_bus::apply_rt(&hand_bus::RtConfig {
        cpu: Some(cpu),
        ..hand_bus::RtConfig::default()
    });
}

/// The two ends' ports on services `<tag>/ping` and `<tag>/pong`.
struct Ends {
    tx: iceoryx2::port::publisher::Publisher<ipc::Service, PlantState, ()>,
    rx: iceoryx2::port::subscriber::Subscriber<ipc::Service, PlantState, ()>,
    _node: iceoryx2::node::Node<ipc::Service>,
}

impl Ends {
    fn open(tx: &str, rx: &str) -> Result<Ends, String> {
        let node = NodeBuilder::new()
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<ipc::Service>()
            .map_err(|e| format!("creating an iceoryx2 node: {e}"))?;
        let service = |name: &str| {
            let n = ServiceName::new(name).map_err(|e| format!("service name {name:?}: {e:?}"))?;
            node.service_builder(&n)
                .publish_subscribe::<PlantState>()
                .open_or_create()
                .map_err(|e| format!("opening {name:?}: {e}"))
        };
        let tx = service(tx)?
            .publisher_builder()
            .create()
            .map_err(|e| format!("creating the publisher: {e}"))?;
        let rx = service(rx)?
            .subscriber_builder()
            .create()
            .map_err(|e| format!("creating the subscriber: {e}"))?;
        Ok(Ends {
            tx,
            rx,
            _node: node,
        })
    }

    fn send(&self, value: PlantState) -> Result<(), String> {
        let sample = self.tx.loan_uninit().map_err(|e| format!("loaning: {e}"))?;
        sample
            .write_payload(value)
            .send()
            .map(|_| ())
            .map_err(|e| format!("sending: {e}"))
    }

    /// Spins until a sample comes and returns (a copy of) it.
    fn spin_receive(&self) -> Result<PlantState, String> {
        let give_up = monotonic_ns() + LOST_AFTER_NS;
        loop {
            if let Some(s) = self.rx.receive().map_err(|e| format!("receiving: {e}"))? {
                return Ok(*s.payload());
            }
            if monotonic_ns() > give_up {
                return Err("no answer within 5 s: a sample was lost".into());
            }
            for _ in 0..SPIN_PAUSES {
                core::hint::spin_loop();
            }
        }
    }
}

/// The echo: answers `total` samples with the same sequence number.
fn echo(ends: &Ends, total: u64) -> Result<f64, String> {
    let cpu0 = cpu_time_s(CpuScope::Thread);
    for _ in 0..total {
        let s = ends.spin_receive()?;
        ends.send(s)?;
    }
    Ok(cpu_time_s(CpuScope::Thread) - cpu0)
}

/// `warmup + samples` spinning round trips of the state sample; the last
/// `samples` are recorded. Every answer must carry the sequence number
/// sent.
pub(super) fn run(tag: &str, samples: u64, warmup: u64) -> Result<PlainResult, String> {
    let (ping, pong) = (format!("{tag}/ping"), format!("{tag}/pong"));
    let total = warmup + samples;
    let ready = Arc::new(Barrier::new(2));
    let echo_ready = Arc::clone(&ready);
    let (echo_rx, echo_tx) = (ping.clone(), pong.clone());
    let echo_thread = std::thread::spawn(move || {
        pin_to(1);
        let ends = Ends::open(&echo_tx, &echo_rx);
        echo_ready.wait();
        echo(&ends?, total)
    });
    let measured = std::thread::spawn(move || {
        pin_to(0);
        let ends = Ends::open(&ping, &pong);
        ready.wait();
        measure(&ends?, samples, warmup)
    });
    let m = measured
        .join()
        .map_err(|_| "the measuring thread panicked")?;
    let e = echo_thread.join().map_err(|_| "the echo thread panicked")?;
    let (hist, cpu_bench_s, wall_s) = m?;
    Ok(PlainResult {
        hist,
        cpu_bench_s,
        cpu_echo_s: e?,
        wall_s,
    })
}

fn measure(ends: &Ends, samples: u64, warmup: u64) -> Result<(Histogram<u64>, f64, f64), String> {
    let mut hist = new_latency_histogram();
    let mut out = PlantState::default();
    let (mut cpu0, mut wall0) = (0.0, 0);
    for seq in 0..warmup + samples {
        if seq == warmup {
            cpu0 = cpu_time_s(CpuScope::Thread);
            wall0 = monotonic_ns();
        }
        out.seq = seq;
        let t0 = monotonic_ns();
        ends.send(out)?;
        let got = ends.spin_receive()?;
        let t1 = monotonic_ns();
        if got.seq != seq {
            return Err(format!(
                "sent sequence number {seq}, the echo carried {}",
                got.seq
            ));
        }
        if seq >= warmup {
            record_clamped(&mut hist, t1 - t0);
        }
    }
    let wall_s = (monotonic_ns() - wall0) as f64 * 1e-9;
    Ok((hist, cpu_time_s(CpuScope::Thread) - cpu0, wall_s))
}
