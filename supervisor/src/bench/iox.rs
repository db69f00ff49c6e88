//! The iceoryx2 ends of the round trips: the state sample's through
//! `hand_bus`, as the stack sends it, and the frame's, used directly
//! rather than through `hand_bus`.
//!
//! Why: `hand_bus::Publisher::publish` takes the sample by value and
//! copies it into the loan, and `hand_bus::Subscriber::receive` copies the
//! payload out. For the 248-byte state sample that *is* the stack's path
//! (and the state cases use `hand_bus`), but for a 300 KB frame the copies
//! would measure memory bandwidth and hide what zero-copy buys. Here the
//! producer writes into the loaned sample before the timer starts and the
//! consumer reads the header in place.
//!
//! Everything else mirrors `hand_bus` so the two payloads compare: the same
//! iceoryx2 configuration, an event service beside the topic, a listener
//! created on the first blocking wait, a notification after a send only
//! when the other side has a listener (so spinning costs no system call),
//! and the same spin / block / spin-then-block wait.

use core::mem::MaybeUninit;
use core::time::Duration;

use hand_bus::{monotonic_ns, PlantState, WaitStrategy};
use iceoryx2::config::Config;
use iceoryx2::port::listener::{Listener, ListenerWaitError};
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::{
    ipc, Node, NodeBuilder, NodeName, PortFactory as _, ServiceName, SignalHandlingMode,
};
use iceoryx2::sample::Sample;
use iceoryx2::sample_mut::SampleMut;
use iceoryx2::sample_mut_uninit::SampleMutUninit;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory as PubSubFactory;

use super::payload::BenchFrame;

/// `spin_loop` hints between two polls, as `hand_bus::Subscriber` spins.
const SPIN_PAUSES: u32 = 4;

/// A loaned, not yet written frame.
pub type FrameLoan = SampleMutUninit<ipc::Service, MaybeUninit<BenchFrame>, ()>;
/// A written frame, ready to send.
pub type FrameOut = SampleMut<ipc::Service, BenchFrame, ()>;
/// A received frame, read in place.
pub type FrameIn = Sample<ipc::Service, BenchFrame, ()>;

/// How a [`StateEnd`] waits for the next sample.
#[derive(Debug, Clone, Copy)]
enum StateWait {
    /// The stack's own wait (spin, block on the futex word, or both).
    Strategy(WaitStrategy),
    /// Blocking on the topic's iceoryx2 event, the stack's hand-off before
    /// the futex word (`Subscriber::wait_on_iceoryx2_event`).
    Iceoryx2Event,
}

/// One process's end of the state ping-pong, with the sample it sends
/// next and the one it received last.
pub struct StateEnd {
    tx: hand_bus::Publisher<PlantState>,
    rx: hand_bus::Subscriber<PlantState>,
    wait: StateWait,
    /// The sample to send next.
    pub out: PlantState,
    /// The sample received last.
    pub got: PlantState,
}

impl StateEnd {
    /// The end publishing on `tx` and receiving on `rx`, waiting with
    /// `strategy`.
    pub fn new(
        tx: hand_bus::Publisher<PlantState>,
        rx: hand_bus::Subscriber<PlantState>,
        strategy: WaitStrategy,
    ) -> Self {
        Self::waiting(tx, rx, StateWait::Strategy(strategy))
    }

    /// The end publishing on `tx` and receiving on `rx`, blocking on the
    /// iceoryx2 event of `rx`.
    pub fn on_iceoryx2_event(
        tx: hand_bus::Publisher<PlantState>,
        rx: hand_bus::Subscriber<PlantState>,
    ) -> Self {
        Self::waiting(tx, rx, StateWait::Iceoryx2Event)
    }

    fn waiting(
        tx: hand_bus::Publisher<PlantState>,
        rx: hand_bus::Subscriber<PlantState>,
        wait: StateWait,
    ) -> Self {
        Self {
            tx,
            rx,
            wait,
            out: PlantState::default(),
            got: PlantState::default(),
        }
    }

    /// Publishes `out`; how many subscribers it reached.
    #[inline]
    pub fn send(&self) -> Result<usize, String> {
        self.tx.publish(self.out).map_err(|e| e.to_string())
    }

    /// After a [`send`](Self::send) that reached no subscriber: waits up to
    /// `slices` ms for the echo, updating this end's connections every ms,
    /// as long as the peer's subscriber is registered with the service.
    /// Such a subscriber is one iceoryx2 had not connected to this
    /// publisher yet (a bench run failed at its first message so); the
    /// update connects it and hands it the topic's history, which holds the
    /// sample (the state topics keep one). `Err` once the peer has no
    /// subscriber left.
    pub fn wait_receive_connecting(&mut self, slices: u32) -> Result<bool, String> {
        for _ in 0..slices {
            if self.tx.subscriber_count() == 0 {
                return Err("the peer's subscriber is gone".into());
            }
            self.tx.update_connections().map_err(|e| e.to_string())?;
            if self.wait_receive(Duration::from_millis(1), 1)? {
                return Ok(true);
            }
        }
        Ok(false)
    }

    /// Waits up to `slices` times `slice` for a sample and keeps it in
    /// `got` (true), or none came (false).
    #[inline]
    pub fn wait_receive(&mut self, slice: Duration, slices: u32) -> Result<bool, String> {
        for _ in 0..slices {
            let got = match self.wait {
                StateWait::Strategy(strategy) => self.rx.wait_receive(strategy, slice),
                StateWait::Iceoryx2Event => match self.rx.wait_on_iceoryx2_event(slice) {
                    Ok(hand_bus::WaitOutcome::Ready) => self.rx.receive(),
                    Ok(_) => Ok(None),
                    Err(e) => Err(e),
                },
            }
            .map_err(|e| e.to_string())?;
            if let Some(s) = got {
                self.got = s;
                return Ok(true);
            }
        }
        Ok(false)
    }
}

/// One process's end of the frame ping-pong: a publisher (and notifier) on
/// `tx`, a subscriber (and listener) on `rx`.
pub struct FramePorts {
    tx_factory: PubSubFactory<ipc::Service, BenchFrame, ()>,
    rx_factory: PubSubFactory<ipc::Service, BenchFrame, ()>,
    publisher: Publisher<ipc::Service, BenchFrame, ()>,
    notifier: Notifier<ipc::Service>,
    tx_event: iceoryx2::service::port_factory::event::PortFactory<ipc::Service>,
    subscriber: Subscriber<ipc::Service, BenchFrame, ()>,
    rx_event: iceoryx2::service::port_factory::event::PortFactory<ipc::Service>,
    /// Created on the first blocking wait, as in `hand_bus`.
    listener: std::cell::OnceCell<Listener<ipc::Service>>,
    // Declared last: dropped after the ports that belong to it.
    _node: Node<ipc::Service>,
}

fn pubsub(
    node: &Node<ipc::Service>,
    service: &str,
) -> Result<PubSubFactory<ipc::Service, BenchFrame, ()>, String> {
    let name = ServiceName::new(service).map_err(|e| format!("service name {service:?}: {e:?}"))?;
    // One message in flight: a buffer of 2 is never full, and each chunk
    // of the publisher's pool costs 300 KB of shared memory.
    node.service_builder(&name)
        .publish_subscribe::<BenchFrame>()
        .enable_safe_overflow(true)
        .history_size(0)
        .subscriber_max_buffer_size(2)
        .subscriber_max_borrowed_samples(1)
        .max_publishers(1)
        .max_subscribers(1)
        .max_nodes(4)
        .open_or_create()
        .map_err(|e| format!("opening the frame service {service:?}: {e}"))
}

fn event(
    node: &Node<ipc::Service>,
    service: &str,
) -> Result<iceoryx2::service::port_factory::event::PortFactory<ipc::Service>, String> {
    let name = ServiceName::new(service).map_err(|e| format!("service name {service:?}: {e:?}"))?;
    node.service_builder(&name)
        .event()
        .max_notifiers(1)
        .max_listeners(1)
        .max_nodes(4)
        .open_or_create()
        .map_err(|e| format!("opening the event service {service:?}: {e}"))
}

impl FramePorts {
    /// Opens (creating if needed) the services `tx` and `rx` and this
    /// process's ports on them, as node `node_name`.
    pub fn open(node_name: &str, tx: &str, rx: &str) -> Result<Self, String> {
        let name =
            NodeName::new(node_name).map_err(|e| format!("node name {node_name:?}: {e:?}"))?;
        let config = Config::default();
        let node = NodeBuilder::new()
            .name(&name)
            .config(&config)
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<ipc::Service>()
            .map_err(|e| {
                format!("creating the iceoryx2 node {node_name:?}: {e}; check that /tmp/iceoryx2 is writable")
            })?;
        let tx_factory = pubsub(&node, tx)?;
        let rx_factory = pubsub(&node, rx)?;
        let publisher = tx_factory
            .publisher_builder()
            .max_loaned_samples(1)
            .create()
            .map_err(|e| format!("creating the frame publisher on {tx:?}: {e}"))?;
        let tx_event = event(&node, tx)?;
        let notifier = tx_event
            .notifier_builder()
            .create()
            .map_err(|e| format!("creating the notifier on {tx:?}: {e}"))?;
        let subscriber = rx_factory
            .subscriber_builder()
            .buffer_size(2)
            .create()
            .map_err(|e| format!("creating the frame subscriber on {rx:?}: {e}"))?;
        let rx_event = event(&node, rx)?;
        Ok(Self {
            tx_factory,
            rx_factory,
            publisher,
            notifier,
            tx_event,
            subscriber,
            rx_event,
            listener: std::cell::OnceCell::new(),
            _node: node,
        })
    }

    /// True once the other process's subscriber and publisher exist.
    pub fn connected(&self) -> bool {
        self.tx_factory.dynamic_config().number_of_subscribers() >= 1
            && self.rx_factory.dynamic_config().number_of_publishers() >= 1
    }

    /// A loaned, uninitialised frame in shared memory.
    pub fn loan(&self) -> Result<FrameLoan, String> {
        self.publisher
            .loan_uninit()
            .map_err(|e| format!("loaning a frame: {e}"))
    }

    /// Sends `sample` and notifies the listener, as `hand_bus` does.
    pub fn send(&self, sample: FrameOut) -> Result<(), String> {
        sample.send().map_err(|e| format!("sending a frame: {e}"))?;
        if self.tx_event.dynamic_config().number_of_listeners() > 0 {
            self.notifier
                .notify()
                .map_err(|e| format!("notifying the frame event: {e}"))?;
        }
        Ok(())
    }

    /// The oldest received frame, if any.
    pub fn receive(&self) -> Result<Option<FrameIn>, String> {
        self.subscriber
            .receive()
            .map_err(|e| format!("receiving a frame: {e}"))
    }

    /// Waits up to `slices` times `slice` for a frame and takes it; `None`
    /// if none came.
    #[inline]
    pub fn wait_receive(
        &self,
        strategy: WaitStrategy,
        slice: Duration,
        slices: u32,
    ) -> Result<Option<FrameIn>, String> {
        for _ in 0..slices {
            if self.wait(strategy, slice.as_nanos() as u64)? {
                if let Some(s) = self.receive()? {
                    return Ok(Some(s));
                }
            }
        }
        Ok(None)
    }

    /// Waits until a frame is buffered (true) or `timeout_ns` passed
    /// (false), with `hand_bus::Subscriber::wait`'s strategies.
    pub fn wait(&self, strategy: WaitStrategy, timeout_ns: u64) -> Result<bool, String> {
        let deadline = monotonic_ns().saturating_add(timeout_ns);
        match strategy {
            WaitStrategy::Block => self.block_until(deadline),
            WaitStrategy::Spin => self.spin_until(deadline, false),
            WaitStrategy::SpinThenBlock { spin_ns: poll_ns }
            | WaitStrategy::YieldThenBlock { yield_ns: poll_ns } => {
                let yielding = matches!(strategy, WaitStrategy::YieldThenBlock { .. });
                let poll_deadline = monotonic_ns().saturating_add(poll_ns).min(deadline);
                if self.spin_until(poll_deadline, yielding)? {
                    Ok(true)
                } else {
                    self.block_until(deadline)
                }
            }
        }
    }

    fn has_samples(&self) -> Result<bool, String> {
        self.subscriber
            .has_samples()
            .map_err(|e| format!("checking the frame buffer: {e:?}"))
    }

    /// Polls until a frame is buffered (true) or `deadline_ns` (false),
    /// yielding the core between polls when `yielding`.
    fn spin_until(&self, deadline_ns: u64, yielding: bool) -> Result<bool, String> {
        loop {
            if self.has_samples()? {
                return Ok(true);
            }
            if monotonic_ns() >= deadline_ns {
                return Ok(false);
            }
            if yielding {
                std::thread::yield_now();
            } else {
                for _ in 0..SPIN_PAUSES {
                    core::hint::spin_loop();
                }
            }
        }
    }

    fn block_until(&self, deadline_ns: u64) -> Result<bool, String> {
        // The listener first, then the check of the buffer: a frame sent
        // before it existed is found by the check, one sent after notifies.
        let listener = match self.listener.get() {
            Some(l) => l,
            None => {
                let l = self
                    .rx_event
                    .listener_builder()
                    .create()
                    .map_err(|e| format!("creating the frame listener: {e}"))?;
                self.listener.get_or_init(|| l)
            }
        };
        loop {
            if self.has_samples()? {
                return Ok(true);
            }
            let now = monotonic_ns();
            if now >= deadline_ns {
                return Ok(false);
            }
            match listener.timed_wait(|_| {}, Duration::from_nanos(deadline_ns - now)) {
                Ok(_) | Err(ListenerWaitError::InterruptSignal) => {}
                Err(e) => return Err(format!("waiting on the frame event: {e}")),
            }
        }
    }
}
