//! Ports over iceoryx2 0.10: one [`Bus`] (an iceoryx2 node) per process,
//! typed [`Publisher`]s and [`Subscriber`]s, each paired with an iceoryx2
//! event service of the same name so that a receiver can block instead of
//! polling.
//!
//! # Why this shape
//!
//! - **One node per process (per thread).** iceoryx2 tracks resources per
//!   node; when a process dies, another process finds its node dead and
//!   removes what it left ([`cleanup_stale_resources`]). The `ipc::Service`
//!   flavour used here is single-threaded, so a [`Bus`] and its ports are not
//!   `Send`: open them in the thread that uses them (a second thread opens
//!   a second `Bus`).
//! - **A wake-up word beside each topic.** A publish-subscribe service alone
//!   can only be polled. [`Publisher::publish`] sends the sample and then
//!   advances the topic's sequence word (a futex in a small shared segment,
//!   see the `wake` module); a blocking [`Subscriber::wait`] reads the
//!   word, checks the buffer, and sleeps only while the word still holds
//!   what it read, so a sample sent between the check and the sleep ends
//!   the sleep at once. A wake-up for a sample already read only causes one
//!   spurious re-check.
//! - **The iceoryx2 event stays.** Each topic keeps its iceoryx2 event
//!   service, notified when it has listeners, so iceoryx2's own tools and
//!   bindings can still block on it ([`Subscriber::wait_on_iceoryx2_event`]
//!   is that wait, kept for them and for the bench's comparison).
//! - **Fixed iceoryx2 configuration.** Every node is created with iceoryx2's
//!   built-in default configuration, not a config file found on the
//!   machine, so that every process of the stack agrees on directories and
//!   defaults whatever the working directory or user is.
//! - **No signal handlers.** Nodes are created with signal handling
//!   disabled: stopping on SIGINT/SIGTERM is the process's own business.
//!   A wait interrupted by a signal returns [`WaitOutcome::Interrupted`].
//! - **Wait functions always return by the timeout**, so a loop can check
//!   its shutdown flag.
//!
//! Publishing and receiving do not allocate (iceoryx2 pre-allocates the
//! shared memory); opening ports does.

use core::fmt::Debug;
use core::time::Duration;
use std::sync::OnceLock;

use iceoryx2::config::Config;
use iceoryx2::node::NodeState;
use iceoryx2::port::listener::{Listener, ListenerWaitError};
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher as IoxPublisher;
use iceoryx2::port::subscriber::Subscriber as IoxSubscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::{
    ipc, CallbackProgression, Node, NodeBuilder, NodeName, PortFactory as _, ServiceName,
    SignalHandlingMode, ZeroCopySend,
};
use iceoryx2::service::builder::event::{EventCreateError, EventOpenError, EventOpenOrCreateError};
use iceoryx2::service::builder::publish_subscribe::{
    PublishSubscribeCreateError, PublishSubscribeOpenError, PublishSubscribeOpenOrCreateError,
};
use iceoryx2::service::port_factory::publish_subscribe::PortFactory as PubSubFactory;

type EventFactory = iceoryx2::service::port_factory::event::PortFactory<ipc::Service>;

use crate::clock::monotonic_ns;
use crate::contention::ContentionBackoff;
use crate::error::BusError;
use crate::names::{Qos, ServiceNames, Topic};
use crate::samples::{FrameHeader, VisionFrame, FRAME_PAYLOAD_BYTES};
use crate::wake::{Wake, WakeWord};

/// A type that can travel on the bus: `#[repr(C)]`, `Copy`, derived
/// `ZeroCopySend`. Every type of [`samples`](crate::samples) is one.
pub trait BusSample: ZeroCopySend + Debug + Copy + 'static {}
impl<T: ZeroCopySend + Debug + Copy + 'static> BusSample for T {}

/// How a [`Subscriber`] waits for the next sample.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum WaitStrategy {
    /// Sleep on the topic's futex word until the publisher advances it.
    /// Costs no CPU while waiting; the wake-up goes through the scheduler
    /// (one system call on each side).
    #[default]
    Block,
    /// Poll the buffer in a busy loop with `spin_loop` hints. Lowest
    /// latency, but burns a whole CPU; only sensible with a core to spare.
    Spin,
    /// Spin for up to `spin_ns`, then block for the rest of the timeout:
    /// fast when the sample comes soon, cheap when it does not.
    SpinThenBlock {
        /// How long to spin before blocking, in ns.
        spin_ns: u64,
    },
    /// Poll the buffer for up to `yield_ns`, handing the core to any other
    /// runnable task (`sched_yield`) between polls, then block for the rest
    /// of the timeout. Lockstep's wait: its processes answer each other
    /// within a few µs, sooner than a futex sleep and wake-up across cores
    /// costs on a virtual machine, while a plain spinner would hold the
    /// core its peer needs to answer when the machine has fewer cores than
    /// busy processes. A yield that kept the caller off its core for
    /// longer than a peer's answer takes (other work holds the core) makes
    /// this subscriber block without polling for 1 ms, doubling up to
    /// 50 ms while the contention comes back as soon as polling resumes: a
    /// yield to a CPU-bound task costs a whole scheduler slice, a futex
    /// wake-up does not.
    YieldThenBlock {
        /// How long to poll (yielding) before blocking, in ns.
        yield_ns: u64,
    },
}

/// What a polling wait does between two polls.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Pause {
    /// A few `spin_loop` hints: the core stays ours.
    Spin,
    /// `sched_yield`: the core goes to any other runnable task first.
    Yield,
}

/// How a wait ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WaitOutcome {
    /// A sample is in the buffer.
    Ready,
    /// The timeout passed without a sample.
    TimedOut,
    /// A signal interrupted the wait (check the shutdown flag).
    Interrupted,
}

/// The configuration every node of the stack uses, see the module docs.
fn iox_config() -> &'static Config {
    static CONFIG: OnceLock<Config> = OnceLock::new();
    CONFIG.get_or_init(Config::default)
}

/// The bus as one process (or thread) sees it: an iceoryx2 node and the
/// service names of its stack instance.
#[derive(Debug)]
pub struct Bus {
    node: Node<ipc::Service>,
    names: ServiceNames,
}

impl Bus {
    /// Joins stack `instance` as `node_name` (e.g. `"plant"`; shown by
    /// iceoryx2's tools, need not be unique).
    pub fn open(instance: &str, node_name: &str) -> Result<Self, BusError> {
        let names = ServiceNames::new(instance)?;
        let full_name = format!("{instance}/{node_name}");
        let node_err = |detail: String| BusError::Node {
            node: full_name.clone(),
            detail,
        };
        let name = NodeName::new(&full_name).map_err(|e| node_err(format!("{e:?}")))?;
        let node = NodeBuilder::new()
            .name(&name)
            .config(iox_config())
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<ipc::Service>()
            .map_err(|e| node_err(e.to_string()))?;
        Ok(Self { node, names })
    }

    /// The service names of this instance.
    pub fn names(&self) -> &ServiceNames {
        &self.names
    }

    /// A publisher on `topic`, creating the service if it does not exist.
    pub fn publisher<T: BusSample>(&self, topic: &Topic<T>) -> Result<Publisher<T>, BusError> {
        let (factory, event) = self.open_services(topic)?;
        let publisher = factory
            .publisher_builder()
            .max_loaned_samples(1)
            .create()
            .map_err(|e| capacity_or(topic, "creating a publisher", e.to_string()))?;
        let notifier = event
            .notifier_builder()
            .create()
            .map_err(|e| capacity_or(topic, "creating a notifier", e.to_string()))?;
        Ok(Publisher {
            service: topic.name().to_owned(),
            factory,
            event,
            publisher,
            notifier,
            wake: open_wake(topic.name())?,
        })
    }

    /// A subscriber on `topic`, creating the service if it does not exist.
    pub fn subscriber<T: BusSample>(&self, topic: &Topic<T>) -> Result<Subscriber<T>, BusError> {
        self.subscriber_with_buffer(topic, topic.qos().subscriber_buffer)
    }

    /// A subscriber on `topic` for the recorder: its buffer holds
    /// [`Qos::recorder_buffer`](crate::Qos) samples, a second or more of
    /// the topic, so that a recorder that drains it every few milliseconds
    /// (and is sometimes late) loses nothing.
    pub fn recording_subscriber<T: BusSample>(
        &self,
        topic: &Topic<T>,
    ) -> Result<Subscriber<T>, BusError> {
        self.subscriber_with_buffer(topic, topic.qos().recorder_buffer)
    }

    fn subscriber_with_buffer<T: BusSample>(
        &self,
        topic: &Topic<T>,
        buffer: usize,
    ) -> Result<Subscriber<T>, BusError> {
        let (factory, event) = self.open_services(topic)?;
        let subscriber = factory
            .subscriber_builder()
            .buffer_size(buffer)
            .create()
            .map_err(|e| capacity_or(topic, "creating a subscriber", e.to_string()))?;
        Ok(Subscriber {
            service: topic.name().to_owned(),
            factory,
            event,
            subscriber,
            listener: std::cell::OnceCell::new(),
            wake: open_wake(topic.name())?,
            contention: core::cell::Cell::new(ContentionBackoff::default()),
        })
    }

    fn open_services<T: BusSample>(
        &self,
        topic: &Topic<T>,
    ) -> Result<(PubSubFactory<ipc::Service, T, ()>, EventFactory), BusError> {
        let qos = topic.qos();
        let name = ServiceName::new(topic.name()).map_err(|e| BusError::Transport {
            action: "naming the service",
            service: topic.name().to_owned(),
            detail: e.to_string(),
        })?;

        let factory = retry_in_flux(|| {
            self.node
                .service_builder(&name)
                .publish_subscribe::<T>()
                .enable_safe_overflow(true)
                .history_size(qos.history)
                .subscriber_max_buffer_size(qos.recorder_buffer.max(qos.subscriber_buffer))
                .subscriber_max_borrowed_samples(qos.max_borrowed)
                .max_publishers(qos.max_publishers)
                .max_subscribers(qos.max_subscribers)
                .max_nodes(qos.max_nodes)
                .open_or_create()
        })
        .map_err(|e| pubsub_error(topic, e))?;

        let event = retry_in_flux(|| {
            self.node
                .service_builder(&name)
                .event()
                .max_notifiers(qos.max_publishers)
                .max_listeners(qos.max_subscribers)
                .max_nodes(qos.max_nodes)
                .open_or_create()
        })
        .map_err(|e| event_error(topic.name(), qos, e))?;
        Ok((factory, event))
    }
}

/// Errors of `open_or_create` that mean "another process is creating or
/// removing this service right now"; worth a few retries at set-up.
trait InFlux {
    fn in_flux(&self) -> bool;
}

impl InFlux for PublishSubscribeOpenOrCreateError {
    fn in_flux(&self) -> bool {
        use PublishSubscribeOpenError as O;
        matches!(
            self,
            Self::SystemInFlux
                | Self::PublishSubscribeOpenError(O::IsMarkedForDestruction | O::DoesNotExist)
                | Self::PublishSubscribeCreateError(
                    PublishSubscribeCreateError::AlreadyExists
                        | PublishSubscribeCreateError::IsBeingCreatedByAnotherInstance
                )
        )
    }
}

impl InFlux for EventOpenOrCreateError {
    fn in_flux(&self) -> bool {
        matches!(
            self,
            Self::SystemInFlux
                | Self::EventOpenError(EventOpenError::DoesNotExist)
                | Self::EventCreateError(
                    EventCreateError::AlreadyExists
                        | EventCreateError::IsBeingCreatedByAnotherInstance
                )
        )
    }
}

fn retry_in_flux<R, E: InFlux>(mut f: impl FnMut() -> Result<R, E>) -> Result<R, E> {
    let mut attempt = 0;
    loop {
        match f() {
            Err(e) if e.in_flux() && attempt < 50 => {
                attempt += 1;
                std::thread::sleep(Duration::from_millis(2));
            }
            other => return other,
        }
    }
}

fn type_name_of<T: ZeroCopySend>() -> String {
    // SAFETY: `type_name` is unsafe only because a hand-written impl could
    // lie; ours are derived.
    unsafe { <T as ZeroCopySend>::type_name() }.to_owned()
}

fn pubsub_error<T: BusSample>(topic: &Topic<T>, e: PublishSubscribeOpenOrCreateError) -> BusError {
    use PublishSubscribeCreateError as C;
    use PublishSubscribeOpenError as O;
    use PublishSubscribeOpenOrCreateError as E;
    let service = topic.name().to_owned();
    let incompatible = |detail: &str| BusError::IncompatibleService {
        service: service.clone(),
        expected_type: type_name_of::<T>(),
        expected_size: core::mem::size_of::<T>(),
        detail: detail.to_owned(),
    };
    let q = topic.qos();
    match e {
        E::PublishSubscribeOpenError(o) => match o {
            O::IncompatibleTypes => incompatible("it carries another sample type or layout"),
            O::IncompatibleMessagingPattern => {
                incompatible("it exists with another messaging pattern")
            }
            O::IncompatibleAttributes => incompatible("it has other attributes"),
            O::IncompatibleOverflowBehavior => incompatible("it has another overflow behaviour"),
            O::DoesNotSupportRequestedMinBufferSize
            | O::DoesNotSupportRequestedMinHistorySize
            | O::DoesNotSupportRequestedMinSubscriberBorrowedSamples
            | O::DoesNotSupportRequestedAmountOfPublishers
            | O::DoesNotSupportRequestedAmountOfSubscribers
            | O::DoesNotSupportRequestedAmountOfNodes => incompatible(&format!(
                "its QoS is smaller than this build's {q:?} ({o:?})"
            )),
            O::VersionMismatch => incompatible("it was made by another iceoryx2 version"),
            O::InsufficientPermissions => BusError::Permission {
                service,
                detail: o.to_string(),
            },
            O::ExceedsMaxNumberOfNodes => BusError::Capacity {
                service,
                detail: o.to_string(),
            },
            O::ServiceInCorruptedState | O::HangsInCreation | O::IsMarkedForDestruction => {
                BusError::StaleService {
                    service,
                    detail: o.to_string(),
                }
            }
            other => BusError::Transport {
                action: "opening the publish-subscribe service",
                service,
                detail: other.to_string(),
            },
        },
        E::PublishSubscribeCreateError(c) => match c {
            C::InsufficientPermissions => BusError::Permission {
                service,
                detail: c.to_string(),
            },
            C::ServiceInCorruptedState | C::HangsInCreation => BusError::StaleService {
                service,
                detail: c.to_string(),
            },
            other => BusError::Transport {
                action: "creating the publish-subscribe service",
                service,
                detail: other.to_string(),
            },
        },
        other => BusError::Transport {
            action: "opening or creating the publish-subscribe service",
            service,
            detail: format!("{other} (another process kept creating and removing it)"),
        },
    }
}

fn event_error(service: &str, qos: Qos, e: EventOpenOrCreateError) -> BusError {
    let service = service.to_owned();
    match e {
        EventOpenOrCreateError::EventOpenError(o) => match o {
            EventOpenError::InsufficientPermissions => BusError::Permission {
                service,
                detail: o.to_string(),
            },
            EventOpenError::ExceedsMaxNumberOfNodes => BusError::Capacity {
                service,
                detail: o.to_string(),
            },
            EventOpenError::ServiceInCorruptedState | EventOpenError::HangsInCreation => {
                BusError::StaleService {
                    service,
                    detail: o.to_string(),
                }
            }
            other => BusError::IncompatibleService {
                service,
                expected_type: "an event service".to_owned(),
                expected_size: 0,
                detail: format!("its event service differs from this build's {qos:?} ({other})"),
            },
        },
        EventOpenOrCreateError::EventCreateError(c) => match c {
            EventCreateError::InsufficientPermissions => BusError::Permission {
                service,
                detail: c.to_string(),
            },
            EventCreateError::ServiceInCorruptedState => BusError::StaleService {
                service,
                detail: c.to_string(),
            },
            other => BusError::Transport {
                action: "creating the event service",
                service,
                detail: other.to_string(),
            },
        },
        other => BusError::Transport {
            action: "opening or creating the event service",
            service,
            detail: other.to_string(),
        },
    }
}

/// The wake-up word of `service`, with an error that says what to check.
fn open_wake(service: &str) -> Result<WakeWord, BusError> {
    WakeWord::open(service).map_err(|e| {
        let detail = format!(
            "{e} ({}/{}); check that {} is writable by this user",
            crate::wake::SEGMENT_DIR,
            crate::wake::segment_name(service),
            crate::wake::SEGMENT_DIR
        );
        if e.kind() == std::io::ErrorKind::PermissionDenied {
            BusError::Permission {
                service: service.to_owned(),
                detail,
            }
        } else {
            BusError::Transport {
                action: "opening the wake-up word",
                service: service.to_owned(),
                detail,
            }
        }
    })
}

fn capacity_or<T>(topic: &Topic<T>, action: &'static str, detail: String) -> BusError {
    if detail.contains("ExceedsMax") {
        BusError::Capacity {
            service: topic.name().to_owned(),
            detail,
        }
    } else {
        BusError::Transport {
            action,
            service: topic.name().to_owned(),
            detail,
        }
    }
}

/// Sends samples of type `T` on one topic and wakes its subscribers.
pub struct Publisher<T: BusSample> {
    service: String,
    factory: PubSubFactory<ipc::Service, T, ()>,
    event: EventFactory,
    publisher: IoxPublisher<ipc::Service, T, ()>,
    notifier: Notifier<ipc::Service>,
    wake: WakeWord,
}

impl<T: BusSample> Debug for Publisher<T> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Publisher")
            .field("service", &self.service)
            .finish_non_exhaustive()
    }
}

impl<T: BusSample> Publisher<T> {
    /// Writes `value` into a shared-memory sample, sends it to every
    /// subscriber and notifies their listeners, in that order (so that a
    /// woken subscriber always finds the sample). Returns the number of
    /// subscribers that received it.
    ///
    /// The wake-up is one `futex` system call when a subscriber sleeps on
    /// the topic and none otherwise, so a spinning peer costs no kernel
    /// entry. The iceoryx2 event is notified only when something listens
    /// on it (iceoryx2's tools; the stack's subscribers never do).
    pub fn publish(&self, value: T) -> Result<usize, BusError> {
        let err = |action, detail: String| BusError::Transport {
            action,
            service: self.service.clone(),
            detail,
        };
        let sample = self
            .publisher
            .loan_uninit()
            .map_err(|e| err("loaning a sample", e.to_string()))?;
        let delivered = sample
            .write_payload(value)
            .send()
            .map_err(|e| err("sending a sample", e.to_string()))?;
        self.wake_subscribers()?;
        Ok(delivered)
    }

    /// After a send: advances the wake-up word (waking the subscribers that
    /// sleep on it), and notifies the iceoryx2 event when something listens
    /// on it.
    fn wake_subscribers(&self) -> Result<(), BusError> {
        let err = |action, detail: String| BusError::Transport {
            action,
            service: self.service.clone(),
            detail,
        };
        self.wake
            .notify()
            .map_err(|e| err("waking the subscribers", e.to_string()))?;
        // Orders the send before the listener count, against the
        // subscriber's fence between creating its listener and checking its
        // buffer: at least one side sees the other (a store-load pair needs
        // a full fence on both sides, not just acquire/release).
        core::sync::atomic::fence(core::sync::atomic::Ordering::SeqCst);
        if self.event.dynamic_config().number_of_listeners() > 0 {
            self.notifier
                .notify()
                .map_err(|e| err("notifying the event", e.to_string()))?;
        }
        Ok(())
    }

    /// Subscribers currently connected to the service (of every process).
    ///
    /// A lockstep master waits with it for its peers before publishing the
    /// first state: a sample published before a subscriber exists reaches
    /// it only through the history, which is handed over at the next
    /// publish or [`update_connections`](Self::update_connections).
    pub fn subscriber_count(&self) -> usize {
        self.factory.dynamic_config().number_of_subscribers()
    }

    /// Connects subscribers that appeared since the last publish and hands
    /// them the history (the last sample). `publish` does this anyway; call
    /// it while waiting for a late peer without publishing.
    pub fn update_connections(&self) -> Result<(), BusError> {
        self.publisher
            .update_connections()
            .map_err(|e| BusError::Transport {
                action: "connecting to new subscribers",
                service: self.service.clone(),
                detail: format!("{e:?}"),
            })
    }

    /// The service name.
    pub fn service_name(&self) -> &str {
        &self.service
    }
}

impl Publisher<VisionFrame> {
    /// Publishes one camera image without copying it: loans a sample in
    /// shared memory, writes the header, hands the first width · height
    /// bytes of the payload to `fill` (which renders straight into them),
    /// sends the sample and notifies, as [`publish`](Self::publish) does.
    /// Returns the number of subscribers that received it.
    ///
    /// If `fill` fails, the loan is returned unsent and its error comes
    /// back. A frame larger than [`FRAME_PAYLOAD_BYTES`] is refused.
    ///
    /// Why not [`publish`](Self::publish): it takes the sample by value, so
    /// a 300 KB image would be built on the stack and copied into the loan,
    /// twice the memory traffic of the rendering itself.
    pub fn publish_frame<E: From<BusError>>(
        &self,
        header: FrameHeader,
        fill: impl FnOnce(&mut [u8]) -> Result<(), E>,
    ) -> Result<usize, E> {
        let (width, height) = (header.width, header.height);
        let err = |action, detail: String| BusError::Transport {
            action,
            service: self.service.clone(),
            detail,
        };
        let len = (width as usize)
            .checked_mul(height as usize)
            .filter(|&n| n <= FRAME_PAYLOAD_BYTES)
            .ok_or_else(|| {
                err(
                    "publishing a frame",
                    format!(
                        "a {width} x {height} image does not fit the {FRAME_PAYLOAD_BYTES}-byte \
                         payload; configure a smaller image"
                    ),
                )
            })?;
        let mut sample = self
            .publisher
            .loan_uninit()
            .map_err(|e| err("loaning a frame", e.to_string()))?;
        let frame: *mut VisionFrame = sample.payload_mut().as_mut_ptr();
        // SAFETY: `frame` points to one properly aligned VisionFrame in the
        // publisher's shared-memory data segment, exclusively ours until
        // sent. The header fields are written through raw pointers. The
        // payload is handed out as `&mut [u8]` before it is written: the
        // segment is a shared-memory object, zero-filled by the kernel when
        // it was created and since then only ever holding bytes written by
        // earlier frames, so every byte is an initialised u8 (and every bit
        // pattern is a valid u8). The same holds for the bytes beyond `len`
        // that `fill` does not see, which is why `assume_init` is sound.
        let delivered = unsafe {
            core::ptr::addr_of_mut!((*frame).seq).write(header.seq);
            core::ptr::addr_of_mut!((*frame).capture_time_ns).write(header.capture_time_ns);
            core::ptr::addr_of_mut!((*frame).frames_without_image)
                .write(header.frames_without_image);
            core::ptr::addr_of_mut!((*frame).width).write(width);
            core::ptr::addr_of_mut!((*frame).height).write(height);
            let pixels = core::slice::from_raw_parts_mut(
                core::ptr::addr_of_mut!((*frame).payload).cast::<u8>(),
                len,
            );
            fill(pixels)?;
            sample
                .assume_init()
                .send()
                .map_err(|e| err("sending a frame", e.to_string()))?
        };
        self.wake_subscribers()?;
        Ok(delivered)
    }
}

/// `spin_loop` hints between two polls of a spinning wait.
const SPIN_PAUSES: u32 = 4;

/// Receives samples of type `T` from one topic.
pub struct Subscriber<T: BusSample> {
    service: String,
    factory: PubSubFactory<ipc::Service, T, ()>,
    event: EventFactory,
    subscriber: IoxSubscriber<ipc::Service, T, ()>,
    /// Created on the first wait on the iceoryx2 event, so that the
    /// stack's subscribers cost their publishers no event notification.
    listener: std::cell::OnceCell<Listener<ipc::Service>>,
    wake: WakeWord,
    /// [`WaitStrategy::YieldThenBlock`]: when a yield found the core
    /// contended, no polling for a while.
    contention: core::cell::Cell<ContentionBackoff>,
}

impl<T: BusSample> Debug for Subscriber<T> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Subscriber")
            .field("service", &self.service)
            .finish_non_exhaustive()
    }
}

impl<T: BusSample> Subscriber<T> {
    fn err(&self, action: &'static str, detail: String) -> BusError {
        BusError::Transport {
            action,
            service: self.service.clone(),
            detail,
        }
    }

    /// The oldest sample not yet received, if any.
    pub fn receive(&self) -> Result<Option<T>, BusError> {
        match self.subscriber.receive() {
            Ok(Some(sample)) => Ok(Some(*sample.payload())),
            Ok(None) => Ok(None),
            Err(e) => Err(self.err("receiving a sample", e.to_string())),
        }
    }

    /// Hands the oldest sample not yet received to `f` where it lies in
    /// shared memory, without copying it out (for large samples such as a
    /// [`VisionFrame`]); `None` when the buffer is empty.
    pub fn receive_in_place<R>(&self, f: impl FnOnce(&T) -> R) -> Result<Option<R>, BusError> {
        match self.subscriber.receive() {
            Ok(Some(sample)) => Ok(Some(f(sample.payload()))),
            Ok(None) => Ok(None),
            Err(e) => Err(self.err("receiving a sample", e.to_string())),
        }
    }

    /// Drains the buffer and returns the newest sample, if any: what a
    /// real-time reader wants (zero-order hold on the freshest value).
    pub fn receive_latest(&self) -> Result<Option<T>, BusError> {
        let mut latest = None;
        self.drain(|s| latest = Some(s))?;
        Ok(latest)
    }

    /// Hands every buffered sample, oldest first, to `f`; returns how many.
    pub fn drain(&self, mut f: impl FnMut(T)) -> Result<usize, BusError> {
        let mut n = 0;
        while let Some(s) = self.receive()? {
            f(s);
            n += 1;
        }
        Ok(n)
    }

    /// Appends every buffered sample, oldest first, to `out`; returns how
    /// many. Reserve `out` beforehand to keep a real-time loop allocation-free.
    pub fn receive_all(&self, out: &mut Vec<T>) -> Result<usize, BusError> {
        self.drain(|s| out.push(s))
    }

    /// True when a sample is waiting in the buffer.
    pub fn has_samples(&self) -> Result<bool, BusError> {
        self.subscriber
            .has_samples()
            .map_err(|e| self.err("checking the buffer", format!("{e:?}")))
    }

    /// Waits until a sample is in the buffer or `timeout` has passed. Does
    /// not consume the sample: follow with [`receive`](Self::receive) or
    /// [`receive_latest`](Self::receive_latest).
    pub fn wait(&self, strategy: WaitStrategy, timeout: Duration) -> Result<WaitOutcome, BusError> {
        let timeout_ns = u64::try_from(timeout.as_nanos()).unwrap_or(u64::MAX);
        let deadline = monotonic_ns().saturating_add(timeout_ns);
        match strategy {
            WaitStrategy::Block => self.block_until(deadline),
            WaitStrategy::Spin => self.poll_until(deadline, Pause::Spin),
            WaitStrategy::SpinThenBlock { spin_ns } => {
                self.poll_then_block(spin_ns, Pause::Spin, deadline)
            }
            WaitStrategy::YieldThenBlock { yield_ns } => {
                if self.contention.get().may_poll(monotonic_ns()) {
                    self.poll_then_block(yield_ns, Pause::Yield, deadline)
                } else {
                    self.block_until(deadline)
                }
            }
        }
    }

    fn poll_then_block(
        &self,
        poll_ns: u64,
        pause: Pause,
        deadline_ns: u64,
    ) -> Result<WaitOutcome, BusError> {
        let poll_deadline = monotonic_ns().saturating_add(poll_ns).min(deadline_ns);
        match self.poll_until(poll_deadline, pause)? {
            WaitOutcome::TimedOut => self.block_until(deadline_ns),
            other => Ok(other),
        }
    }

    /// [`wait`](Self::wait), then [`receive`](Self::receive): the oldest
    /// sample, or `None` on timeout or interruption.
    pub fn wait_receive(
        &self,
        strategy: WaitStrategy,
        timeout: Duration,
    ) -> Result<Option<T>, BusError> {
        match self.wait(strategy, timeout)? {
            WaitOutcome::Ready => self.receive(),
            WaitOutcome::TimedOut | WaitOutcome::Interrupted => Ok(None),
        }
    }

    fn poll_until(&self, deadline_ns: u64, pause: Pause) -> Result<WaitOutcome, BusError> {
        loop {
            if self.has_samples()? {
                return Ok(WaitOutcome::Ready);
            }
            if monotonic_ns() >= deadline_ns {
                return Ok(WaitOutcome::TimedOut);
            }
            match pause {
                // A few pauses between polls, not more: on the bench
                // machine (AMD EPYC, 2 vCPUs) 64 pauses made each poll
                // ~2 µs apart and the spinning round trip 2 µs slower
                // (frame p50 3.9 → 1.9 µs with 4; 1 is no better).
                Pause::Spin => {
                    for _ in 0..SPIN_PAUSES {
                        core::hint::spin_loop();
                    }
                }
                Pause::Yield => {
                    let before = monotonic_ns();
                    std::thread::yield_now();
                    let after = monotonic_ns();
                    let mut contention = self.contention.get();
                    if contention.after_yield(after, after - before) {
                        self.contention.set(contention);
                        return Ok(WaitOutcome::TimedOut);
                    }
                }
            }
        }
    }

    fn listener(&self) -> Result<&Listener<ipc::Service>, BusError> {
        if let Some(l) = self.listener.get() {
            return Ok(l);
        }
        let l = self.event.listener_builder().create().map_err(|e| {
            let detail = e.to_string();
            if detail.contains("ExceedsMax") {
                BusError::Capacity {
                    service: self.service.clone(),
                    detail,
                }
            } else {
                self.err("creating a listener", detail)
            }
        })?;
        Ok(self.listener.get_or_init(|| l))
    }

    /// The stack's blocking wait, on the topic's futex word: read the word,
    /// check the buffer, sleep only while the word is unchanged (the `wake`
    /// module says why no wake-up can fall between check and sleep).
    fn block_until(&self, deadline_ns: u64) -> Result<WaitOutcome, BusError> {
        loop {
            let seen = self.wake.sequence();
            if self.has_samples()? {
                return Ok(WaitOutcome::Ready);
            }
            if monotonic_ns() >= deadline_ns {
                return Ok(WaitOutcome::TimedOut);
            }
            match self.wake.wait(seen, deadline_ns) {
                Ok(Wake::Changed | Wake::TimedOut) => {}
                Ok(Wake::Interrupted) => return Ok(WaitOutcome::Interrupted),
                Err(e) => return Err(self.err("waiting on the wake-up word", e.to_string())),
            }
        }
    }

    /// Waits like [`wait`](Self::wait) with [`WaitStrategy::Block`], but on
    /// the topic's iceoryx2 event instead of its futex word: the wait the
    /// stack used before, which a process using iceoryx2's own listener
    /// sees. Kept for the bench, which measures both side by side; the
    /// first call creates the listener, after which every publish also
    /// notifies the event.
    pub fn wait_on_iceoryx2_event(&self, timeout: Duration) -> Result<WaitOutcome, BusError> {
        let timeout_ns = u64::try_from(timeout.as_nanos()).unwrap_or(u64::MAX);
        let deadline_ns = monotonic_ns().saturating_add(timeout_ns);
        // Create the listener before the first check of the buffer: a
        // sample sent before it existed is then found by that check, and
        // one sent after notifies it.
        let listener = self.listener()?;
        // Pairs with the publisher's fence between sending and counting
        // listeners.
        core::sync::atomic::fence(core::sync::atomic::Ordering::SeqCst);
        loop {
            if self.has_samples()? {
                return Ok(WaitOutcome::Ready);
            }
            let now = monotonic_ns();
            if now >= deadline_ns {
                return Ok(WaitOutcome::TimedOut);
            }
            match wait_readable(listener, deadline_ns - now) {
                Ok(false) => {}
                // Notified: take the notifications (without blocking), so
                // the next wait sleeps until the next one.
                Ok(true) => match listener.try_wait(|_| {}) {
                    Ok(_) => {}
                    Err(ListenerWaitError::InterruptSignal) => return Ok(WaitOutcome::Interrupted),
                    Err(e) => return Err(self.err("taking the notifications", e.to_string())),
                },
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {
                    return Ok(WaitOutcome::Interrupted)
                }
                Err(e) => return Err(self.err("waiting on the event", e.to_string())),
            }
        }
    }

    /// Publishers currently connected to the service (of every process).
    pub fn publisher_count(&self) -> usize {
        self.factory.dynamic_config().number_of_publishers()
    }

    /// The service name.
    pub fn service_name(&self) -> &str {
        &self.service
    }
}

/// Waits until `listener` has a notification or `timeout_ns` has passed;
/// `Ok(true)` when notified. `ppoll` on the listener's descriptor, not the
/// listener's own `timed_wait`: that one times out through the socket's
/// `SO_RCVTIMEO`, which the kernel counts in scheduler ticks (4 ms at
/// HZ = 250), so a wait of 0.3 ms for a late command lasted up to 4 ms and
/// the plant missed its deadlines; and a time out under 1 µs, truncated to
/// zero, meant *none*: the plant, waiting out the last 0.4 µs of a cycle
/// while the controller was stopped, froze for the whole 470 ms of the
/// stop. `ppoll` sleeps on a high-resolution timer, to the nanosecond.
fn wait_readable(listener: &Listener<ipc::Service>, timeout_ns: u64) -> std::io::Result<bool> {
    use iceoryx2_bb_posix::file_descriptor::FileDescriptorBased;
    // SAFETY: the descriptor belongs to `listener`, which outlives this
    // call; it is only polled, never closed or read here.
    let fd = unsafe { listener.file_descriptor().native_handle() };
    let mut poll = libc::pollfd {
        fd,
        events: libc::POLLIN,
        revents: 0,
    };
    let timeout = libc::timespec {
        tv_sec: (timeout_ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (timeout_ns % 1_000_000_000) as libc::c_long,
    };
    // SAFETY: one valid pollfd, a valid timespec, no signal mask.
    let ready = unsafe { libc::ppoll(&mut poll, 1, &timeout, core::ptr::null()) };
    match ready {
        -1 => Err(std::io::Error::last_os_error()),
        0 => Ok(false),
        _ => Ok(true),
    }
}

/// What [`cleanup_stale_resources`] found and did.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct CleanupReport {
    /// Nodes of live processes (left alone).
    pub alive_nodes: usize,
    /// Dead nodes whose resources were removed.
    pub removed_dead_nodes: usize,
    /// Dead nodes that another process (another stack starting, a test)
    /// was removing at the same moment; this call waited until they were
    /// gone, or warned.
    pub removed_by_another_process: usize,
    /// Dead nodes that could not be removed (see `warnings`).
    pub failed_dead_nodes: usize,
    /// Nodes whose state could not be read (another user, or damaged).
    pub inaccessible_nodes: usize,
    /// Wake-up segments (in `/dev/shm`) that no live process held, removed.
    pub removed_wake_segments: usize,
    /// One line per problem, saying what to do.
    pub warnings: Vec<String>,
}

/// Removes the iceoryx2 resources (shared memory, service entries, ports)
/// left by processes that died without cleaning up, e.g. after a crash or
/// `SIGKILL`. Nodes of live processes are not touched, so this is safe to
/// call while another stack runs. The supervisor calls it at start.
///
/// iceoryx2 also removes dead nodes when a node is created; calling this
/// explicitly makes it happen before anything is opened, and reports it.
pub fn cleanup_stale_resources() -> Result<CleanupReport, BusError> {
    let mut report = CleanupReport::default();
    let mut dead = Vec::new();
    Node::<ipc::Service>::list(iox_config(), |state| {
        match state {
            NodeState::Alive(_) => report.alive_nodes += 1,
            NodeState::Dead(view) => dead.push(view),
            NodeState::Inaccessible(id) | NodeState::Undefined(id) => {
                report.inaccessible_nodes += 1;
                report.warnings.push(format!(
                    "node {id:?} cannot be inspected (it belongs to another user or is damaged); \
                     if it is yours and no stack runs, remove /tmp/iceoryx2 by hand"
                ));
            }
        }
        CallbackProgression::Continue
    })
    .map_err(|e| BusError::Transport {
        action: "listing iceoryx2 nodes",
        service: String::from("(all)"),
        detail: format!("{e}; check that /tmp/iceoryx2 is readable by this user"),
    })?;

    let mut being_removed = Vec::new();
    for view in dead {
        let id = format!("{:?}", iceoryx2::node::NodeView::id(&view));
        match view.try_remove_stale_resources() {
            Ok(()) => report.removed_dead_nodes += 1,
            Err(iceoryx2::node::NodeCleanupFailure::ResourcesAlreadyCleanedUp) => {
                report.removed_dead_nodes += 1
            }
            Err(iceoryx2::node::NodeCleanupFailure::AnotherInstanceIsCleaningUpTheNode) => {
                report.removed_by_another_process += 1;
                being_removed.push(id);
            }
            Err(e) => {
                report.failed_dead_nodes += 1;
                report.warnings.push(format!(
                    "stale resources of dead node {id} not removed ({e}); \
                     run the cleanup again as the user that ran the stack"
                ));
            }
        }
    }
    if !being_removed.is_empty() {
        await_removal_by_another(&being_removed, &mut report);
    }
    remove_stale_wake_segments(&mut report);
    Ok(report)
}

/// Removes the wake-up segments no live process holds (their users' locks
/// died with them); a segment in use is left alone.
fn remove_stale_wake_segments(report: &mut CleanupReport) {
    let dir = std::path::Path::new(crate::wake::SEGMENT_DIR);
    match crate::wake::remove_stale_segments(dir) {
        Ok(sweep) => report.removed_wake_segments += sweep.removed,
        Err(e) => report.warnings.push(format!(
            "cannot list {} for stale wake-up segments ({e}); remove its {}* files \
             by hand when no stack runs",
            dir.display(),
            crate::wake::SEGMENT_PREFIX
        )),
    }
}

/// How long [`cleanup_stale_resources`] waits for another process to finish
/// removing a dead node it had taken: far longer than a removal takes.
const REMOVAL_BY_ANOTHER_PATIENCE: std::time::Duration = std::time::Duration::from_secs(2);

/// Waits until none of the dead nodes `ids` (another process is removing
/// them) is listed any more, so that what follows the cleanup finds their
/// names free; warns for those still there after the patience.
fn await_removal_by_another(ids: &[String], report: &mut CleanupReport) {
    let deadline = std::time::Instant::now() + REMOVAL_BY_ANOTHER_PATIENCE;
    loop {
        let mut remaining = Vec::new();
        let listed = Node::<ipc::Service>::list(iox_config(), |state| {
            if let NodeState::Dead(view) = state {
                let id = format!("{:?}", iceoryx2::node::NodeView::id(&view));
                if ids.contains(&id) {
                    remaining.push(id);
                }
            }
            CallbackProgression::Continue
        });
        if listed.is_err() || remaining.is_empty() {
            return;
        }
        if std::time::Instant::now() >= deadline {
            for id in remaining {
                report.warnings.push(format!(
                    "dead node {id} is still being removed by another process; \
                     if no other stack is starting, run the cleanup again"
                ));
            }
            return;
        }
        std::thread::sleep(std::time::Duration::from_millis(1));
    }
}
