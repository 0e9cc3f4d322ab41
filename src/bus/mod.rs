//! The daemon's message bus: iceoryx2 publish–subscribe services in shared memory.
//!
//! Every service name is `{prefix}/{topic}`; the daemon uses the prefix `georef`, and
//! each test and replay its own, so runs never see each other's samples. Payloads are
//! `#[repr(C)]` plain data (zero-copy, readable by another process); times are in the
//! units their field names say.
//!
//! Two delivery policies, chosen per publisher:
//! - **live** ([`Delivery::Live`]): a full subscriber queue drops the new sample for
//!   that subscriber (the publisher never waits). Subscribers see the loss as a gap in
//!   `seq` and count it.
//! - **lossless** ([`Delivery::Lossless`], replay): the publisher waits until every
//!   subscriber has room, so a replay at full speed loses nothing and is
//!   deterministic.

pub mod payload;

pub use payload::*;

use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use std::time::Duration;

/// The service flavour: inter-process, ports usable from any thread.
pub type Ipc = ipc_threadsafe::Service;

/// Samples a subscriber can hold before the publisher drops (live) or waits
/// (lossless): 5 s of IMU at 400 Hz, so a stall of the output thread is absorbed.
pub const QUEUE_DEPTH: usize = 2048;
/// Queue depth of the camera and raw-byte services (large samples).
pub const FRAME_QUEUE_DEPTH: usize = 16;
pub const RAW_QUEUE_DEPTH: usize = 4096;
/// Largest raw chunk or frame the services carry at first [bytes]; larger ones grow
/// the publisher's pool (power-of-two), outside the fusion path.
pub const RAW_INITIAL_SLICE: usize = 4096;
pub const FRAME_INITIAL_SLICE: usize = 1300 * 1030 + 4096;

/// The default service prefix of the daemon.
pub const DEFAULT_PREFIX: &str = "georef";

/// Topics of the bus.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Topic {
    Imu,
    Gps,
    Dmi,
    Event,
    Frame,
    /// Relative poses from the VO worker.
    RelPose,
    Nav,
    Health,
    /// Raw device bytes, for the recorder.
    Raw,
    /// Wake-up events for the fusion loop (IMU or a measurement published).
    Wake,
    /// Wake-up events for the nav subscribers.
    NavWake,
}

impl Topic {
    pub fn as_str(self) -> &'static str {
        match self {
            Topic::Imu => "imu",
            Topic::Gps => "gps",
            Topic::Dmi => "dmi",
            Topic::Event => "event",
            Topic::Frame => "frame",
            Topic::RelPose => "relpose",
            Topic::Nav => "nav",
            Topic::Health => "health",
            Topic::Raw => "raw",
            Topic::Wake => "wake",
            Topic::NavWake => "nav-wake",
        }
    }
}

/// How a publisher treats a full subscriber queue.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Delivery {
    Live,
    Lossless,
}

impl Delivery {
    fn strategy(self) -> BackpressureStrategy {
        match self {
            Delivery::Live => BackpressureStrategy::DiscardData,
            Delivery::Lossless => BackpressureStrategy::RetryUntilDelivered,
        }
    }
}

#[derive(Debug, thiserror::Error)]
#[error("bus {what} `{service}`: {detail}")]
pub struct BusError {
    pub what: &'static str,
    pub service: String,
    pub detail: String,
}

fn err(what: &'static str, service: &str, e: impl std::fmt::Debug) -> BusError {
    BusError {
        what,
        service: service.to_owned(),
        detail: format!("{e:?}"),
    }
}

/// One participant of the bus (a thread or a process): an iceoryx2 node and the
/// service prefix.
#[derive(Debug)]
pub struct Bus {
    node: Node<Ipc>,
    prefix: String,
}

impl Bus {
    /// Joins the bus under `prefix` (`georef` for the daemon). Signals are left to the
    /// application.
    pub fn new(prefix: &str) -> Result<Self, BusError> {
        let node = NodeBuilder::new()
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<Ipc>()
            .map_err(|e| err("node", prefix, e))?;
        // Resources of crashed participants (a killed daemon) would otherwise block
        // a new publisher from opening the service.
        let _ = node.try_cleanup_dead_nodes();
        Ok(Self {
            node,
            prefix: prefix.to_owned(),
        })
    }

    pub fn prefix(&self) -> &str {
        &self.prefix
    }

    pub fn service_name(&self, topic: Topic) -> String {
        format!("{}/{}", self.prefix, topic.as_str())
    }

    fn name(&self, topic: Topic) -> Result<ServiceName, BusError> {
        let s = self.service_name(topic);
        ServiceName::new(&s).map_err(|e| err("name", &s, e))
    }

    fn depth(topic: Topic) -> usize {
        match topic {
            Topic::Frame => FRAME_QUEUE_DEPTH,
            Topic::Raw => RAW_QUEUE_DEPTH,
            _ => QUEUE_DEPTH,
        }
    }

    /// The service of fixed-size messages on `topic`; publishers and subscribers
    /// open it with the same settings (iceoryx2 refuses mismatched ones).
    fn service<T: BusMessage>(
        &self,
        topic: Topic,
    ) -> Result<iceoryx2::service::port_factory::publish_subscribe::PortFactory<Ipc, T, ()>, BusError>
    {
        let name = self.name(topic)?;
        self.node
            .service_builder(&name)
            .publish_subscribe::<T>()
            .enable_safe_overflow(false)
            .subscriber_max_buffer_size(Self::depth(topic))
            .max_publishers(4)
            .max_subscribers(16)
            .history_size(0)
            .open_or_create()
            .map_err(|e| err("service", &self.service_name(topic), e))
    }

    /// A publisher of fixed-size messages on `topic`.
    pub fn publisher<T: BusMessage>(
        &self,
        topic: Topic,
        delivery: Delivery,
    ) -> Result<Publisher<Ipc, T, ()>, BusError> {
        let svc = self.service::<T>(topic)?;
        svc.publisher_builder()
            .backpressure_strategy(delivery.strategy())
            .create()
            .map_err(|e| err("publisher", &self.service_name(topic), e))
    }

    /// A subscriber of fixed-size messages on `topic`.
    pub fn subscriber<T: BusMessage>(
        &self,
        topic: Topic,
    ) -> Result<Subscriber<Ipc, T, ()>, BusError> {
        let svc = self.service::<T>(topic)?;
        svc.subscriber_builder()
            .buffer_size(Self::depth(topic))
            .create()
            .map_err(|e| err("subscriber", &self.service_name(topic), e))
    }

    fn slice_service(
        &self,
        topic: Topic,
    ) -> Result<
        iceoryx2::service::port_factory::publish_subscribe::PortFactory<Ipc, [u8], SliceHeader>,
        BusError,
    > {
        let name = self.name(topic)?;
        self.node
            .service_builder(&name)
            .publish_subscribe::<[u8]>()
            .user_header::<SliceHeader>()
            .enable_safe_overflow(false)
            .subscriber_max_buffer_size(Self::depth(topic))
            .max_publishers(8)
            .max_subscribers(8)
            .history_size(0)
            .open_or_create()
            .map_err(|e| err("service", &self.service_name(topic), e))
    }

    /// A publisher of byte slices with a [`SliceHeader`] (`raw`, `frame`).
    pub fn slice_publisher(
        &self,
        topic: Topic,
        delivery: Delivery,
    ) -> Result<Publisher<Ipc, [u8], SliceHeader>, BusError> {
        let initial = if topic == Topic::Frame {
            FRAME_INITIAL_SLICE
        } else {
            RAW_INITIAL_SLICE
        };
        self.slice_service(topic)?
            .publisher_builder()
            .initial_max_slice_len(initial)
            .allocation_strategy(AllocationStrategy::PowerOfTwo)
            .backpressure_strategy(delivery.strategy())
            .create()
            .map_err(|e| err("publisher", &self.service_name(topic), e))
    }

    pub fn slice_subscriber(
        &self,
        topic: Topic,
    ) -> Result<Subscriber<Ipc, [u8], SliceHeader>, BusError> {
        self.slice_service(topic)?
            .subscriber_builder()
            .buffer_size(Self::depth(topic))
            .create()
            .map_err(|e| err("subscriber", &self.service_name(topic), e))
    }

    fn event_service(
        &self,
        topic: Topic,
    ) -> Result<iceoryx2::service::port_factory::event::PortFactory<Ipc>, BusError> {
        let name = self.name(topic)?;
        self.node
            .service_builder(&name)
            .event()
            .max_notifiers(16)
            .max_listeners(16)
            .open_or_create()
            .map_err(|e| err("event service", &self.service_name(topic), e))
    }

    /// Wakes the listeners of `topic` (`Wake`, `NavWake`) after a publish.
    pub fn notifier(&self, topic: Topic) -> Result<Notifier<Ipc>, BusError> {
        self.event_service(topic)?
            .notifier_builder()
            .create()
            .map_err(|e| err("notifier", &self.service_name(topic), e))
    }

    pub fn listener(&self, topic: Topic) -> Result<Listener<Ipc>, BusError> {
        self.event_service(topic)?
            .listener_builder()
            .create()
            .map_err(|e| err("listener", &self.service_name(topic), e))
    }
}

/// Waits up to `timeout` for a wake-up on `listener` and drains the pending ones. A
/// zero timeout only drains: iceoryx2's socket-based wait would take zero as "no
/// timeout" and block until the next wake-up, which may never come.
pub fn wait(listener: &Listener<Ipc>, timeout: Duration) {
    if timeout.is_zero() {
        let _ = listener.try_wait(|_| {});
    } else {
        let _ = listener.timed_wait(|_| {}, timeout);
    }
}

/// A subscriber connects its end of a connection only when it next polls
/// (`receive`), so a publisher that floods right after its creation can fill the
/// queue before the subscriber knows it, and even lossless delivery drops then. The
/// producer asks the subscriber's thread for one poll after its publishers exist and
/// waits for the answer.
#[derive(Debug, Default)]
pub struct Handshake {
    requested: std::sync::atomic::AtomicU64,
    answered: std::sync::atomic::AtomicU64,
}

impl Handshake {
    /// Subscriber side, before its polls: the request being served.
    pub fn begin(&self) -> u64 {
        self.requested.load(std::sync::atomic::Ordering::Acquire)
    }

    /// Subscriber side, after its polls.
    pub fn end(&self, served: u64) {
        self.answered
            .fetch_max(served, std::sync::atomic::Ordering::Release);
    }

    /// Producer side: requests a poll and waits up to `timeout` for it (calling
    /// `wake` meanwhile). False on timeout.
    pub fn request(&self, wake: impl Fn(), timeout: Duration) -> bool {
        use std::sync::atomic::Ordering;
        let want = self.requested.fetch_add(1, Ordering::AcqRel) + 1;
        let t0 = std::time::Instant::now();
        while self.answered.load(Ordering::Acquire) < want {
            if t0.elapsed() > timeout {
                return false;
            }
            wake();
            std::thread::sleep(Duration::from_micros(200));
        }
        true
    }
}

/// Marker for the fixed-size payloads of the bus.
pub trait BusMessage: std::fmt::Debug + Copy + ZeroCopySend + 'static {}

impl<T: std::fmt::Debug + Copy + ZeroCopySend + 'static> BusMessage for T {}

/// A per-process unique prefix for tests and replays: `{base}-{pid}-{n}`.
pub fn unique_prefix(base: &str) -> String {
    use std::sync::atomic::{AtomicU32, Ordering};
    static N: AtomicU32 = AtomicU32::new(0);
    format!(
        "{base}-{}-{}",
        std::process::id(),
        N.fetch_add(1, Ordering::Relaxed)
    )
}

#[cfg(test)]
mod tests;
