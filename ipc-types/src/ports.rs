//! The one place that opens iceoryx2 ports. Every topic is a publish-subscribe service plus an
//! event service of the same name; a sender notifies after each send, a receiver's listener
//! wakes its process (no busy polling). Sizing comes from `[fabric]` of the shared config, so
//! every process opens a service with the same settings.

use std::fmt::Debug;
use std::time::Duration;

use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::sample::Sample;
use iceoryx2::sample_mut::SampleMut;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory as PubSubFactory;

use crate::config::FabricConfig;
use crate::messages::{Frame, FrameError, FrameHeader, Health, Message};
use crate::names::{Topic, TopicId};

/// Maps an iceoryx2 port-creation error of service `name` into a [`PortError`].
fn port_err<E: Debug>(name: &str) -> impl Fn(E) -> PortError + '_ {
    move |e| PortError::Port {
        service: name.to_string(),
        detail: format!("{e:?}"),
    }
}

/// Event ids on a topic's event service.
pub mod event {
    /// A sender published a sample.
    pub const SENT: usize = 1;
    /// Reserved (frame acknowledgements travel as [`super::FrameAck`] messages).
    pub const CONSUMED: usize = 2;
    /// A participant of the service died; its stale resources can be cleaned up.
    pub const PEER_DIED: usize = 3;
    /// Largest id in use.
    pub const MAX: usize = 3;
}

pub type NodeHandle = Node<ipc::Service>;

#[derive(Debug, thiserror::Error)]
pub enum PortError {
    #[error("cannot create iceoryx2 node {name:?}: {detail}")]
    Node { name: String, detail: String },
    #[error("invalid service name {0:?}")]
    Name(String),
    #[error("cannot open service {service}: {detail}")]
    Service { service: String, detail: String },
    #[error("cannot create port on {service}: {detail}")]
    Port { service: String, detail: String },
    #[error("send on {service} failed: {detail}")]
    Send { service: String, detail: String },
    #[error("receive on {service} failed: {detail}")]
    Receive { service: String, detail: String },
}

/// How one class of topic is sized.
#[derive(Debug, Clone, Copy)]
struct Sizing {
    subscribers: usize,
    buffer: usize,
    /// Samples one subscriber may hold at once (two: the newest is received before the
    /// previous one is released).
    borrowed: usize,
    history: usize,
    publishers: usize,
    nodes: usize,
}

fn sizing(topic_kind: TopicKind, cfg: &FabricConfig) -> Sizing {
    match topic_kind {
        TopicKind::FrameAck => Sizing {
            subscribers: cfg.publishers,
            buffer: 4 * cfg.frame_subscribers,
            borrowed: BORROWED,
            history: 0,
            publishers: cfg.frame_subscribers + 1,
            nodes: cfg.nodes,
        },
        TopicKind::Frame => Sizing {
            subscribers: cfg.frame_subscribers,
            buffer: cfg.frame_buffer,
            borrowed: BORROWED,
            history: 0,
            publishers: cfg.publishers,
            nodes: cfg.nodes,
        },
        TopicKind::Message => Sizing {
            subscribers: cfg.message_subscribers,
            buffer: cfg.message_buffer,
            borrowed: BORROWED,
            history: 0,
            publishers: cfg.publishers,
            nodes: cfg.nodes,
        },
        // The latest value matters to a late joiner (an operator's selection, a heartbeat).
        TopicKind::Latest => Sizing {
            subscribers: cfg.message_subscribers,
            buffer: 2,
            borrowed: BORROWED,
            history: 1,
            publishers: cfg.publishers,
            nodes: cfg.nodes,
        },
    }
}

/// Samples a subscriber may borrow at once (see [`Sizing::borrowed`]); the shared-memory
/// budget in [`crate::config::FabricConfig::shm_estimate`] counts the same.
pub const BORROWED: usize = 2;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum TopicKind {
    Frame,
    Message,
    Latest,
    /// `{frame}/consumed`: every frame receiver publishes, the frame's publishers listen.
    FrameAck,
}

fn kind_of(topic: TopicId) -> TopicKind {
    match topic {
        TopicId::Frame(_) => TopicKind::Frame,
        // A restarted reader wants the newest pose at once, not the next one.
        TopicId::Select(_) | TopicId::Pose(_) => TopicKind::Latest,
        _ => TopicKind::Message,
    }
}

/// A process's handle on the fabric: its iceoryx2 node and the sizing every port uses.
pub struct Fabric {
    node: NodeHandle,
    cfg: FabricConfig,
}

impl Fabric {
    /// Creates the node named `name` (the unit name, e.g. `tracker-2`) and first removes the
    /// stale resources of dead processes, so a service restarted after SIGKILL is not blocked
    /// by its former self.
    pub fn new(name: &str, cfg: &FabricConfig) -> Result<Self, PortError> {
        let node_name = NodeName::new(name).map_err(|e| PortError::Node {
            name: name.into(),
            detail: format!("{e:?}"),
        })?;
        let node = NodeBuilder::new()
            .name(&node_name)
            .config(&iceoryx_config())
            .create::<ipc::Service>()
            .map_err(|e| PortError::Node {
                name: name.into(),
                detail: format!("{e:?}"),
            })?;
        // iceoryx2 installs its SIGTERM/SIGINT handler on first use; do it now, so a signal
        // that arrives before the event loop starts ends the process cleanly too.
        let _ = node.wait(Duration::ZERO);
        let fabric = Self {
            node,
            cfg: cfg.clone(),
        };
        fabric.cleanup_dead_nodes();
        Ok(fabric)
    }

    pub fn node(&self) -> &NodeHandle {
        &self.node
    }

    pub fn config(&self) -> &FabricConfig {
        &self.cfg
    }

    /// Removes resources of processes that died without cleaning up; returns how many.
    pub fn cleanup_dead_nodes(&self) -> u64 {
        let state = self.node.try_cleanup_dead_nodes();
        if state.cleanups > 0 {
            tracing::info!(
                cleaned = state.cleanups,
                "removed stale resources of dead processes"
            );
        }
        state.cleanups
    }

    fn service_name(name: &str) -> Result<ServiceName, PortError> {
        ServiceName::new(name).map_err(|_| PortError::Name(name.into()))
    }

    fn event_service(
        &self,
        name: &str,
        s: Sizing,
    ) -> Result<iceoryx2::service::port_factory::event::PortFactory<ipc::Service>, PortError> {
        self.node
            .service_builder(&Self::service_name(name)?)
            .event()
            .max_listeners(s.subscribers + s.publishers + 2)
            .max_notifiers(s.publishers + s.subscribers + 2)
            .max_nodes(s.nodes)
            .event_id_max_value(event::MAX)
            .notifier_dead_event(EventId::new(event::PEER_DIED))
            .open_or_create()
            .map_err(|e| PortError::Service {
                service: name.into(),
                detail: format!("{e:?}"),
            })
    }

    fn typed_service<T: Message>(
        &self,
        name: &str,
        s: Sizing,
    ) -> Result<PubSubFactory<ipc::Service, T, ()>, PortError> {
        self.node
            .service_builder(&Self::service_name(name)?)
            .publish_subscribe::<T>()
            .max_publishers(s.publishers)
            .max_subscribers(s.subscribers)
            .subscriber_max_buffer_size(s.buffer)
            .subscriber_max_borrowed_samples(s.borrowed)
            .history_size(s.history)
            .max_nodes(s.nodes)
            .open_or_create()
            .map_err(|e| PortError::Service {
                service: name.into(),
                detail: format!("{e:?}"),
            })
    }

    /// A sender on `topic`, of the type the topic carries.
    pub fn sender<T: Message>(&self, topic: Topic<T>) -> Result<Sender<T>, PortError> {
        self.sender_named(&topic.to_string(), kind_of(topic.id()))
    }

    /// A receiver on `topic`, of the type the topic carries.
    pub fn receiver<T: Message>(&self, topic: Topic<T>) -> Result<Receiver<T>, PortError> {
        self.receiver_named(&topic.to_string(), kind_of(topic.id()))
    }

    /// The health sender of the unit `service` (see [`crate::names::health`]).
    pub fn health_sender(&self, service: &str) -> Result<Sender<Health>, PortError> {
        self.sender_named(&crate::names::health(service), TopicKind::Latest)
    }

    /// A receiver of the health messages of the unit `service`.
    pub fn health_receiver(&self, service: &str) -> Result<Receiver<Health>, PortError> {
        self.receiver_named(&crate::names::health(service), TopicKind::Latest)
    }

    fn sender_named<T: Message>(
        &self,
        name: &str,
        kind: TopicKind,
    ) -> Result<Sender<T>, PortError> {
        let s = sizing(kind, &self.cfg);
        let service = self.typed_service::<T>(name, s)?;
        let events = self.event_service(name, s)?;
        let publisher = service
            .publisher_builder()
            .max_loaned_samples(2)
            .create()
            .map_err(port_err(name))?;
        let notifier = events.notifier_builder().create().map_err(port_err(name))?;
        Ok(Sender {
            name: name.into(),
            publisher,
            notifier,
            _service: service,
        })
    }

    fn receiver_named<T: Message>(
        &self,
        name: &str,
        kind: TopicKind,
    ) -> Result<Receiver<T>, PortError> {
        let s = sizing(kind, &self.cfg);
        let service = self.typed_service::<T>(name, s)?;
        let events = self.event_service(name, s)?;
        let subscriber = service
            .subscriber_builder()
            .buffer_size(s.buffer)
            .create()
            .map_err(port_err(name))?;
        let listener = events.listener_builder().create().map_err(port_err(name))?;
        Ok(Receiver {
            name: name.into(),
            subscriber,
            listener,
            _service: service,
        })
    }

    fn frame_service(
        &self,
        topic: Topic<Frame>,
    ) -> Result<(String, FramePubSub, Sizing), PortError> {
        let name = topic.to_string();
        let s = sizing(TopicKind::Frame, &self.cfg);
        let service = self
            .node
            .service_builder(&Self::service_name(&name)?)
            .publish_subscribe::<[u8]>()
            .user_header::<FrameHeader>()
            .max_publishers(s.publishers)
            .max_subscribers(s.subscribers)
            .subscriber_max_buffer_size(s.buffer)
            .subscriber_max_borrowed_samples(s.borrowed)
            .history_size(0)
            .max_nodes(s.nodes)
            .open_or_create()
            .map_err(|e| PortError::Service {
                service: name.clone(),
                detail: format!("{e:?}"),
            })?;
        Ok((name, service, s))
    }

    /// The frame sender on `topic`, with room for frames of up to `max_frame_bytes`.
    pub fn frame_sender(
        &self,
        topic: Topic<Frame>,
        max_frame_bytes: usize,
    ) -> Result<FrameSender, PortError> {
        let (name, service, s) = self.frame_service(topic)?;
        let events = self.event_service(&name, s)?;
        let acks =
            self.receiver_named::<FrameAck>(&format!("{name}/consumed"), TopicKind::FrameAck)?;
        let publisher = service
            .publisher_builder()
            .initial_max_slice_len(max_frame_bytes)
            .allocation_strategy(AllocationStrategy::Static)
            .max_loaned_samples(1)
            .create()
            .map_err(port_err(&name))?;
        let notifier = events
            .notifier_builder()
            .create()
            .map_err(port_err(&name))?;
        Ok(FrameSender {
            name,
            max_frame_bytes,
            publisher,
            notifier,
            acks,
            last_seq: std::cell::Cell::new(None),
            service,
        })
    }

    /// The frame receiver of `drone`. Each frame it takes is acknowledged with a [`FrameAck`]
    /// on `{frame}/consumed`, for whoever paces by its consumers (ingest in consumer pacing).
    pub fn frame_receiver(&self, topic: Topic<Frame>) -> Result<FrameReceiver, PortError> {
        let drone = topic.drone().unwrap_or(0);
        let (name, service, s) = self.frame_service(topic)?;
        let events = self.event_service(&name, s)?;
        let acks =
            self.sender_named::<FrameAck>(&format!("{name}/consumed"), TopicKind::FrameAck)?;
        let subscriber = service
            .subscriber_builder()
            .buffer_size(s.buffer)
            .create()
            .map_err(port_err(&name))?;
        let listener = events
            .listener_builder()
            .create()
            .map_err(port_err(&name))?;
        Ok(FrameReceiver {
            name,
            drone,
            subscriber,
            listener,
            acks,
            last_seq: std::cell::Cell::new(None),
            _service: service,
        })
    }
}

/// Environment variable naming a fabric namespace: processes that share it see each other and
/// no one else (tests run fabrics side by side this way). Unset = the default fabric.
pub const NAMESPACE_ENV: &str = "SKYWEAVE_NAMESPACE";

/// Unit names that have a health topic in this fabric now (`skyweave status`, the gateway).
pub fn health_units() -> Result<Vec<String>, PortError> {
    let prefix = crate::names::health_prefix();
    let mut out = Vec::new();
    ipc::Service::list(&iceoryx_config(), |s| {
        let name = s.static_details.name().to_string();
        // The event service of the same name is listed too; dedup below.
        if let Some(unit) = name.strip_prefix(&prefix) {
            out.push(unit.to_string());
        }
        CallbackProgression::Continue
    })
    .map_err(|e| PortError::Service {
        service: format!("{prefix}*"),
        detail: format!("cannot list iceoryx2 services: {e:?}"),
    })?;
    out.sort();
    out.dedup();
    Ok(out)
}

/// The iceoryx2 config of this process's fabric: the default one, with the resource prefix
/// set from [`NAMESPACE_ENV`] when it is set.
pub fn iceoryx_config() -> Config {
    // Defaults, not a config file: every process of a fabric must agree on them.
    let mut cfg = Config::default();
    if let Ok(ns) = std::env::var(NAMESPACE_ENV) {
        let clean: String = ns
            .chars()
            .filter(|c| c.is_ascii_alphanumeric())
            .take(24)
            .collect();
        if !clean.is_empty() {
            match FileName::new(format!("sw{clean}_").as_bytes()) {
                Ok(prefix) => cfg.global.prefix = prefix,
                Err(e) => tracing::warn!(
                    "{NAMESPACE_ENV}={ns:?} unusable ({e:?}); using the default fabric"
                ),
            }
        }
    }
    cfg
}

/// A frame receiver's note that it took frame `seq` (`{frame}/consumed`).
#[derive(Debug, Clone, Copy, Default, bytemuck::Zeroable, ZeroCopySend)]
#[repr(C)]
pub struct FrameAck {
    pub seq: u64,
}

impl Message for FrameAck {}

type FramePubSub = PubSubFactory<ipc::Service, [u8], FrameHeader>;

/// Publishes `T` and wakes the receivers.
pub struct Sender<T: Message> {
    name: String,
    publisher: Publisher<ipc::Service, T, ()>,
    notifier: Notifier<ipc::Service>,
    _service: PubSubFactory<ipc::Service, T, ()>,
}

impl<T: Message> Sender<T> {
    /// Loans a sample zero-initialised in place (no message is built on the stack), lets
    /// `fill` write it, sends it and notifies. Returns the number of receivers reached.
    pub fn publish(&self, fill: impl FnOnce(&mut T)) -> Result<usize, PortError> {
        let mut sample = self.loan()?;
        fill(sample.payload_mut());
        self.send(sample)
    }

    /// A zeroed sample to write in place; send it with [`send`](Self::send).
    pub fn loan(&self) -> Result<SampleMut<ipc::Service, T, ()>, PortError> {
        let mut sample = self.publisher.loan_uninit().map_err(|e| PortError::Send {
            service: self.name.clone(),
            detail: format!("loan: {e:?}"),
        })?;
        // SAFETY: `T: Zeroable`, so the all-zero bit pattern is a valid `T`; zeroing in place
        // initialises the whole payload before `assume_init`.
        unsafe {
            std::ptr::write_bytes(sample.payload_mut().as_mut_ptr(), 0, 1);
            Ok(sample.assume_init())
        }
    }

    pub fn send(&self, sample: SampleMut<ipc::Service, T, ()>) -> Result<usize, PortError> {
        let n = sample.send().map_err(|e| PortError::Send {
            service: self.name.clone(),
            detail: format!("{e:?}"),
        })?;
        self.notify();
        Ok(n)
    }

    /// Receivers now connected.
    pub fn subscribers(&self) -> usize {
        self._service.dynamic_config().number_of_subscribers()
    }

    fn notify(&self) {
        // A failed wake-up is not fatal: the receiver still gets the sample on its next wake.
        if let Err(e) = self
            .notifier
            .notify_with_custom_event_id(EventId::new(event::SENT))
        {
            tracing::debug!(service = %self.name, "notify failed: {e:?}");
        }
    }

    pub fn name(&self) -> &str {
        &self.name
    }
}

/// Receives `T`; its listener is what a WaitSet waits on.
pub struct Receiver<T: Message> {
    name: String,
    subscriber: Subscriber<ipc::Service, T, ()>,
    listener: Listener<ipc::Service>,
    _service: PubSubFactory<ipc::Service, T, ()>,
}

impl<T: Message> Receiver<T> {
    /// The next queued sample, if any.
    pub fn receive(&self) -> Result<Option<Sample<ipc::Service, T, ()>>, PortError> {
        self.subscriber.receive().map_err(|e| PortError::Receive {
            service: self.name.clone(),
            detail: format!("{e:?}"),
        })
    }

    /// What a WaitSet waits on; the runtime consumes its events before the handler runs.
    pub fn listener(&self) -> &Listener<ipc::Service> {
        &self.listener
    }

    pub fn name(&self) -> &str {
        &self.name
    }

    /// Publishers now connected.
    pub fn publishers(&self) -> usize {
        self._service.dynamic_config().number_of_publishers()
    }
}

/// Publishes one drone's frames: loan a slice of shared memory, write the pixels in place,
/// send with its header.
pub struct FrameSender {
    name: String,
    max_frame_bytes: usize,
    publisher: Publisher<ipc::Service, [u8], FrameHeader>,
    notifier: Notifier<ipc::Service>,
    /// Acknowledgements of the frame receivers (consumer pacing).
    acks: Receiver<FrameAck>,
    /// Sequence number of the last frame sent.
    last_seq: std::cell::Cell<Option<u64>>,
    service: FramePubSub,
}

impl FrameSender {
    /// Loans `len` bytes, lets `fill` write header and pixels in place, sends and notifies.
    /// `fill` gets the header (with `payload_len` preset to `len`) and the loaned bytes
    /// zeroed (zeroing keeps this safe; it is a memset of one frame).
    pub fn publish(
        &self,
        len: usize,
        fill: impl FnOnce(&mut FrameHeader, &mut [u8]),
    ) -> Result<usize, PortError> {
        self.publish_if(len, |h, px| {
            fill(h, px);
            true
        })
        .map(|n| n.unwrap_or(0))
    }

    /// As [`publish`](Self::publish), but `fill` may decline (return `false`, e.g. an
    /// unreadable source image): the loan goes back unsent and `None` is returned.
    pub fn publish_if(
        &self,
        len: usize,
        fill: impl FnOnce(&mut FrameHeader, &mut [u8]) -> bool,
    ) -> Result<Option<usize>, PortError> {
        if len > self.max_frame_bytes {
            return Err(PortError::Send {
                service: self.name.clone(),
                detail: format!(
                    "frame of {len} bytes exceeds the configured {} bytes",
                    self.max_frame_bytes
                ),
            });
        }
        let sample = self
            .publisher
            .loan_slice_uninit(len)
            .map_err(|e| PortError::Send {
                service: self.name.clone(),
                detail: format!("loan: {e:?}"),
            })?;
        let mut sample = sample.write_from_fn(|_| 0u8);
        let mut header = FrameHeader {
            payload_len: len as u64,
            ..FrameHeader::default()
        };
        if !fill(&mut header, sample.payload_mut()) {
            return Ok(None);
        }
        *sample.user_header_mut() = header;
        self.last_seq.set(Some(header.origin.seq));
        let n = sample.send().map_err(|e| PortError::Send {
            service: self.name.clone(),
            detail: format!("{e:?}"),
        })?;
        if let Err(e) = self
            .notifier
            .notify_with_custom_event_id(EventId::new(event::SENT))
        {
            tracing::debug!(service = %self.name, "notify failed: {e:?}");
        }
        Ok(Some(n))
    }

    /// Frame receivers now connected.
    pub fn subscribers(&self) -> usize {
        self.service.dynamic_config().number_of_subscribers()
    }

    /// Waits up to `timeout` until `n` receivers acknowledged the last frame sent; returns
    /// how many did. Acknowledgements are messages, one per receiver, so none coalesce.
    /// The wait also ends early when fewer than `n` receivers remain connected (one went
    /// away: its acknowledgement will never come).
    pub fn wait_consumed(&self, n: usize, timeout: Duration) -> usize {
        let Some(seq) = self.last_seq.get() else {
            return 0;
        };
        let deadline = std::time::Instant::now() + timeout;
        // Re-checks the receivers now and then: a dead one sends no event.
        let recheck = Duration::from_millis(200);
        let mut got = 0;
        loop {
            while let Ok(Some(ack)) = self.acks.receive() {
                if ack.payload().seq == seq {
                    got += 1;
                }
            }
            let left = deadline.saturating_duration_since(std::time::Instant::now());
            if got >= n || left.is_zero() || self.subscribers() < n {
                return got;
            }
            let _ = self.acks.listener().timed_wait(|_| {}, left.min(recheck));
        }
    }

    pub fn name(&self) -> &str {
        &self.name
    }
}

/// A received frame: header and pixels, still in shared memory.
pub type FrameSample = Sample<ipc::Service, [u8], FrameHeader>;

/// Receives one drone's frames and accounts for every frame it did not get.
pub struct FrameReceiver {
    name: String,
    drone: u32,
    subscriber: Subscriber<ipc::Service, [u8], FrameHeader>,
    listener: Listener<ipc::Service>,
    acks: Sender<FrameAck>,
    last_seq: std::cell::Cell<Option<u64>>,
    _service: FramePubSub,
}

/// What [`FrameReceiver::latest`] found.
pub struct LatestFrame {
    /// The newest valid frame, if any.
    pub frame: Option<FrameSample>,
    /// Older queued frames skipped in favour of the newest (stale).
    pub skipped_stale: u64,
    /// Frames lost before they reached us (gaps in the sequence numbers: overwritten in a
    /// full buffer or never delivered).
    pub missed: u64,
    /// Frames refused because their header disagrees with their payload.
    pub invalid: Vec<FrameError>,
}

impl FrameReceiver {
    /// The next queued frame, unchecked.
    pub fn receive(&self) -> Result<Option<FrameSample>, PortError> {
        let s = self.subscriber.receive().map_err(|e| PortError::Receive {
            service: self.name.clone(),
            detail: format!("{e:?}"),
        })?;
        if let Some(sample) = &s {
            let seq = sample.user_header().origin.seq;
            let _ = self.acks.publish(|a| a.seq = seq);
        }
        Ok(s)
    }

    /// Drains the queue: keeps the newest valid frame, counts stale, missed and invalid ones.
    pub fn latest(&self) -> Result<LatestFrame, PortError> {
        let mut out = LatestFrame {
            frame: None,
            skipped_stale: 0,
            missed: 0,
            invalid: Vec::new(),
        };
        while let Some(sample) = self.receive()? {
            let header = *sample.user_header();
            if let Err(e) = header.validate(sample.payload().len()) {
                out.invalid.push(e);
                continue;
            }
            let seq = header.origin.seq;
            if let Some(last) = self.last_seq.get() {
                if seq > last + 1 {
                    out.missed += seq - last - 1;
                } else if seq <= last {
                    // A restarted publisher begins again: a new stream, not a loss.
                    tracing::info!(drone = self.drone, seq, last, "frame stream restarted");
                }
            }
            self.last_seq.set(Some(seq));
            if out.frame.replace(sample).is_some() {
                out.skipped_stale += 1;
            }
        }
        Ok(out)
    }

    /// What a WaitSet waits on; the runtime consumes its events before the handler runs.
    pub fn listener(&self) -> &Listener<ipc::Service> {
        &self.listener
    }

    pub fn drone(&self) -> u32 {
        self.drone
    }

    pub fn name(&self) -> &str {
        &self.name
    }
}
