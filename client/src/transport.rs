//! The iceoryx2 services of kinehand and their quality-of-service settings, shared by every
//! side: producers and consumers here, the service (`kinehand-service`) and tools.
//!
//! iceoryx2 reads the settings below as the service's properties when a side *creates* the
//! service and as *minimum requirements* when a side opens it, so every side must ask for the
//! same numbers; opening through these functions guarantees that, whoever comes first.
//!
//! Each pub-sub service has an event service of the same name (iceoryx2 keys services by name
//! and messaging pattern). A sender notifies it after every sample; receivers block on its
//! [`Listener`] (directly or attached to a [`WaitSet`]), so
//! receiving is event-driven, not polling.
//!
//! | service | payload | publishers | subscribers | subscriber buffer | borrowed | history | overflow |
//! |---|---|---|---|---|---|---|---|
//! | frames, per stream | `[u16]` + [`FrameHeader`] | 2 | 4 | 128 | 8 | 0 | safe |
//! | results, per stream | [`PoseResult`] | 1 | 16 | 256 | 4 | 0 | safe |
//! | stats | [`Stats`] | 2 | 16 | 4 | 2 | 0 | safe |
//!
//! Why these numbers:
//! - *Safe overflow everywhere*: a slow or stuck reader loses its oldest samples instead of
//!   blocking the writer. A camera cannot wait, and the service must not stall on one slow
//!   consumer. Lost frames show as gaps in the sequence numbers ([`Stats::frames_gap`]).
//! - *Frames*: 128 buffered frames are 43 ms at 3000 FPS before anything is overwritten, so a
//!   receiver kept off the CPU for several scheduler slices by busy workers loses nothing (40,
//!   13 ms, lost frames at 3000 FPS on 2 cores: docs/PERFORMANCE.md); a subscriber holds few
//!   (the service copies a frame out and releases it at once). Each producer's shared memory
//!   spans `4 × (128 + 8) + loans` frames (≈ 340 MB of address space at 640×480), but its
//!   pages are only backed once written, and the pool reuses the frames freed last: what is
//!   resident is what is buffered (6.4 MB of 121 MB with a 40-frame buffer at 1000 FPS). The
//!   subscriber count stays small all the same: the service, a watcher, a recorder, one spare.
//!   Two publishers allow a restarted producer while the dead one awaits clean-up.
//! - *Results*: small (1320 bytes), so a deep buffer is cheap: a consumer may look away for
//!   256 frames (≈ 0.3 s at 800 FPS) without losing one. Sixteen subscribers per stream:
//!   consumers, and one per producer, which watches for the answers to its own frames (see
//!   [`Producer`](crate::Producer), "Leaving without losing frames").
//! - *No history* anywhere: a late joiner wants live data, not stale frames. (iceoryx2
//!   delivers history only when the publisher next sends, so for the once-a-second stats it
//!   would not even arrive sooner than the next message.)
//!
//! The service type is [`Ipc`] = `ipc_threadsafe::Service`: the same shared-memory layout as
//! `ipc::Service`, but ports and samples are `Send`, so a received frame can move to a worker
//! thread and a [`Producer`](crate::Producer) to a camera thread.

use std::fmt::Debug;
use std::time::{Duration, Instant};

use iceoryx2::port::listener::{Listener, ListenerWaitError};
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::service::builder::publish_subscribe::Builder as PubSubBuilder;
use iceoryx2::service::port_factory::event::PortFactory as EventFactory;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory as PubSubFactory;
use kinehand_proto::{
    frames_service, results_service, stats_service, FrameHeader, PoseResult, Stats,
};
#[cfg(feature = "service-side")]
use {
    iceoryx2::node::NodeView, iceoryx2::port::notifier::Notifier,
    iceoryx2::port::publisher::Publisher, iceoryx2::sample::Sample, kinehand_proto::monotonic_ns,
};

use crate::consumer::Next;
use crate::error::{transport, CreateError, TransportError};

/// The iceoryx2 service type every kinehand port uses.
pub type Ipc = ipc_threadsafe::Service;
/// The frames service of one stream.
pub type FramesService = PubSubFactory<Ipc, [u16], FrameHeader>;
/// The results service of one stream.
pub type ResultsService = PubSubFactory<Ipc, PoseResult, ()>;
/// The stats service.
pub type StatsService = PubSubFactory<Ipc, Stats, ()>;
/// The event service paired with a pub-sub service.
pub type EventService = EventFactory<Ipc>;
/// A received frame, held zero-copy in shared memory until dropped.
#[cfg(feature = "service-side")]
pub type FrameSample = Sample<Ipc, [u16], FrameHeader>;

/// Quality-of-service numbers (see the [module docs](self) for why).
pub mod qos {
    /// Frames: publishers per stream.
    pub const FRAMES_MAX_PUBLISHERS: usize = 2;
    /// Frames: subscribers per stream.
    pub const FRAMES_MAX_SUBSCRIBERS: usize = 4;
    /// Frames: samples queued per subscriber before the oldest is overwritten.
    pub const FRAMES_SUBSCRIBER_BUFFER: usize = 128;
    /// Frames: samples a subscriber may hold at once.
    pub const FRAMES_SUBSCRIBER_BORROWED: usize = 8;
    /// Frames: loans a producer may hold at once (capture double/triple buffering).
    pub const FRAMES_PUBLISHER_LOANS: usize = 4;
    /// Results: publishers per stream. One: only the service answers a stream, a second
    /// publisher (another service, or an impostor of the same user) is refused. A service
    /// restarted after a crash first removes the dead one's port (dead-node clean-up).
    pub const RESULTS_MAX_PUBLISHERS: usize = 1;
    /// Results: subscribers per stream.
    pub const RESULTS_MAX_SUBSCRIBERS: usize = 16;
    /// Results: samples queued per subscriber.
    pub const RESULTS_SUBSCRIBER_BUFFER: usize = 256;
    /// Results: samples a subscriber may hold at once (the client copies results out).
    pub const RESULTS_SUBSCRIBER_BORROWED: usize = 4;
    /// Stats: publishers.
    pub const STATS_MAX_PUBLISHERS: usize = 2;
    /// Stats: subscribers.
    pub const STATS_MAX_SUBSCRIBERS: usize = 16;
    /// Stats: samples queued per subscriber.
    pub const STATS_SUBSCRIBER_BUFFER: usize = 4;
    /// Stats: samples a subscriber may hold at once.
    pub const STATS_SUBSCRIBER_BORROWED: usize = 2;
    /// Event services: notifiers (one per publisher).
    pub const EVENT_MAX_NOTIFIERS: usize = 4;
    /// Event services: listeners (one per subscriber).
    pub const EVENT_MAX_LISTENERS: usize = 16;

    /// The port and queue sizes of one pub-sub service.
    #[derive(Clone, Copy, Debug)]
    pub struct PubSub {
        pub max_publishers: usize,
        pub max_subscribers: usize,
        pub subscriber_buffer: usize,
        pub subscriber_borrowed: usize,
    }

    /// The frames services.
    pub const FRAMES: PubSub = PubSub {
        max_publishers: FRAMES_MAX_PUBLISHERS,
        max_subscribers: FRAMES_MAX_SUBSCRIBERS,
        subscriber_buffer: FRAMES_SUBSCRIBER_BUFFER,
        subscriber_borrowed: FRAMES_SUBSCRIBER_BORROWED,
    };
    /// The results services.
    pub const RESULTS: PubSub = PubSub {
        max_publishers: RESULTS_MAX_PUBLISHERS,
        max_subscribers: RESULTS_MAX_SUBSCRIBERS,
        subscriber_buffer: RESULTS_SUBSCRIBER_BUFFER,
        subscriber_borrowed: RESULTS_SUBSCRIBER_BORROWED,
    };
    /// The stats service.
    pub const STATS: PubSub = PubSub {
        max_publishers: STATS_MAX_PUBLISHERS,
        max_subscribers: STATS_MAX_SUBSCRIBERS,
        subscriber_buffer: STATS_SUBSCRIBER_BUFFER,
        subscriber_borrowed: STATS_SUBSCRIBER_BORROWED,
    };
}

#[cfg(feature = "service-side")]
pub use open::{cleanup_dead_nodes, dead_node_pids, node, open_frames, open_results, open_stats};
#[cfg(not(feature = "service-side"))]
pub(crate) use open::{node, open_frames, open_results, open_stats};

/// Nodes and services; public with the `service-side` feature (tools and the service open
/// ports of their own), crate-private otherwise.
mod open {
    use super::*;

    /// Creates an iceoryx2 node named `name` (a label for `iox2 node list`; need not be unique).
    ///
    /// Signal handling is disabled: a library must not take SIGINT/SIGTERM away from the
    /// application. Creating a node also removes the resources of dead nodes (iceoryx2's
    /// `cleanup_dead_nodes_on_creation`), which is how a killed client or service is cleaned up
    /// without manual steps; [`cleanup_dead_nodes`] does it again on demand.
    pub fn node(name: &str) -> Result<Node<Ipc>, CreateError> {
        let mut builder = NodeBuilder::new().signal_handling_mode(SignalHandlingMode::Disabled);
        // A name iceoryx2 refuses (too long, odd bytes) only costs the label.
        if let Ok(node_name) = NodeName::new(name) {
            builder = builder.name(&node_name);
        }
        Ok(builder
            .create::<Ipc>()
            .map_err(transport("create iceoryx2 node"))?)
    }

    /// Removes what dead nodes (processes killed without clean-up) left behind: their ports are
    /// disconnected and their shared memory freed. Returns (cleaned, failed) node counts.
    #[cfg(feature = "service-side")]
    pub fn cleanup_dead_nodes(node: &Node<Ipc>) -> (u64, u64) {
        let state = node.try_cleanup_dead_nodes();
        (state.cleanups, state.failed_cleanups)
    }

    /// Process ids of nodes whose process died without cleaning up (all kinehand and other
    /// iceoryx2 nodes under the default config). For logging what a clean-up removed.
    #[cfg(feature = "service-side")]
    pub fn dead_node_pids() -> Result<Vec<i32>, TransportError> {
        let mut pids = Vec::new();
        Node::<Ipc>::list(Config::global_config(), |state| {
            if let NodeState::Dead(view) = state {
                if let Some(details) = view.details() {
                    pids.push(details.process_id().value());
                }
            }
            CallbackProgression::Continue
        })
        .map_err(transport("list nodes"))?;
        Ok(pids)
    }

    fn service_name(name: &str) -> Result<ServiceName, CreateError> {
        ServiceName::new(name).map_err(|_| CreateError::ServiceName(name.to_owned()))
    }

    /// The settings every kinehand pub-sub service shares (safe overflow, no history) and its own
    /// port and queue sizes.
    fn with_qos<P: Debug + IceoryxSend + ?Sized, H: Debug + ZeroCopySend>(
        builder: PubSubBuilder<P, H, Ipc>,
        q: qos::PubSub,
    ) -> PubSubBuilder<P, H, Ipc> {
        builder
            .enable_safe_overflow(true)
            .history_size(0)
            .max_publishers(q.max_publishers)
            .max_subscribers(q.max_subscribers)
            .subscriber_max_buffer_size(q.subscriber_buffer)
            .subscriber_max_borrowed_samples(q.subscriber_borrowed)
    }

    fn open_event(node: &Node<Ipc>, name: &ServiceName) -> Result<EventService, CreateError> {
        Ok(node
            .service_builder(name)
            .event()
            .max_notifiers(qos::EVENT_MAX_NOTIFIERS)
            .max_listeners(qos::EVENT_MAX_LISTENERS)
            .open_or_create()
            .map_err(transport("open event service"))?)
    }

    /// Opens (or creates) the frames service of `stream` and its event service.
    pub fn open_frames(
        node: &Node<Ipc>,
        prefix: &str,
        stream: u32,
    ) -> Result<(FramesService, EventService), CreateError> {
        let name = service_name(&frames_service(prefix, stream))?;
        let pubsub = node
            .service_builder(&name)
            .publish_subscribe::<[u16]>()
            .user_header::<FrameHeader>();
        let pubsub = with_qos(pubsub, qos::FRAMES)
            .open_or_create()
            .map_err(transport("open frames service"))?;
        Ok((pubsub, open_event(node, &name)?))
    }

    /// Opens (or creates) the results service of `stream` and its event service.
    pub fn open_results(
        node: &Node<Ipc>,
        prefix: &str,
        stream: u32,
    ) -> Result<(ResultsService, EventService), CreateError> {
        let name = service_name(&results_service(prefix, stream))?;
        let pubsub = node
            .service_builder(&name)
            .publish_subscribe::<PoseResult>();
        let pubsub = with_qos(pubsub, qos::RESULTS)
            .open_or_create()
            .map_err(transport("open results service"))?;
        Ok((pubsub, open_event(node, &name)?))
    }

    /// Opens (or creates) the stats service and its event service.
    pub fn open_stats(
        node: &Node<Ipc>,
        prefix: &str,
    ) -> Result<(StatsService, EventService), CreateError> {
        let name = service_name(&stats_service(prefix))?;
        let pubsub = node.service_builder(&name).publish_subscribe::<Stats>();
        let pubsub = with_qos(pubsub, qos::STATS)
            .open_or_create()
            .map_err(transport("open stats service"))?;
        Ok((pubsub, open_event(node, &name)?))
    }
}

/// Blocks on `listener` up to `timeout`, consuming the notifications. `Ok(false)` when a
/// signal interrupted the wait: the caller returns "nothing yet" so an application with its
/// own SIGINT handler gets control back promptly instead of after the whole timeout.
pub(crate) fn wait(
    listener: &Listener<Ipc>,
    timeout: Duration,
    op: &'static str,
) -> Result<bool, TransportError> {
    match listener.timed_wait(|_| {}, timeout) {
        Ok(_) => Ok(true),
        Err(ListenerWaitError::InterruptSignal) => Ok(false),
        Err(e) => Err(transport(op)(e)),
    }
}

/// Receives a fixed-size message type event-driven: `try_next` polls the subscriber once,
/// `next` blocks on the paired listener until a sample or the timeout.
#[derive(Debug)]
pub(crate) struct Receiver<T: Copy + std::fmt::Debug + ZeroCopySend + 'static> {
    subscriber: Subscriber<Ipc, T, ()>,
    listener: Listener<Ipc>,
}

impl<T: Copy + std::fmt::Debug + ZeroCopySend + 'static> Receiver<T> {
    pub(crate) fn new(
        pubsub: &PubSubFactory<Ipc, T, ()>,
        event: &EventService,
    ) -> Result<Self, CreateError> {
        let subscriber = pubsub
            .subscriber_builder()
            .create()
            .map_err(transport("create subscriber"))?;
        let listener = event
            .listener_builder()
            .create()
            .map_err(transport("create listener"))?;
        Ok(Self {
            subscriber,
            listener,
        })
    }

    pub(crate) fn try_next(&self) -> Result<Option<T>, TransportError> {
        let sample = self.subscriber.receive().map_err(transport("receive"))?;
        // Copy out and release the sample at once: the publisher gets its slot back and the
        // caller holds no shared memory.
        Ok(sample.map(|s| *s.payload()))
    }

    pub(crate) fn next(&self, timeout: Duration) -> Result<Next<T>, TransportError> {
        let deadline = Instant::now() + timeout;
        loop {
            // Check before waiting: notifications that arrived while nobody waited are
            // counted by the listener, but the samples may already be queued.
            if let Some(v) = self.try_next()? {
                return Ok(Next::Result(v));
            }
            let now = Instant::now();
            if now >= deadline {
                return Ok(Next::Timeout);
            }
            // Wakes on any notification, then drains them; a wake without a sample (e.g. a
            // notification for one already taken) just loops.
            if !wait(&self.listener, deadline - now, "wait for samples")? {
                return Ok(Next::Interrupted);
            }
        }
    }

    pub(crate) fn latest(&self) -> Result<Option<T>, TransportError> {
        let mut last = None;
        while let Some(v) = self.try_next()? {
            last = Some(v);
        }
        self.drain_notifications()?;
        Ok(last)
    }

    /// Clears pending notifications, so a following `next` does not wake for samples
    /// already drained.
    pub(crate) fn drain_notifications(&self) -> Result<(), TransportError> {
        self.listener
            .try_wait(|_| {})
            .map_err(transport("drain notifications"))?;
        Ok(())
    }

    pub(crate) fn listener(&self) -> &Listener<Ipc> {
        &self.listener
    }
}

#[cfg(feature = "service-side")]
/// Receives the frames of one stream, zero-copy: the service side (and the `kinehand-echo`
/// stand-in). Attach [`FrameReceiver::listener`] to a WaitSet to serve several streams from
/// one thread.
#[derive(Debug)]
pub struct FrameReceiver {
    subscriber: Subscriber<Ipc, [u16], FrameHeader>,
    listener: Listener<Ipc>,
    _services: (FramesService, EventService),
}

#[cfg(feature = "service-side")]
impl FrameReceiver {
    /// Subscribes to the frames of `stream`.
    pub fn new(node: &Node<Ipc>, prefix: &str, stream: u32) -> Result<Self, CreateError> {
        let (frames, event) = open_frames(node, prefix, stream)?;
        let subscriber = frames
            .subscriber_builder()
            .create()
            .map_err(transport("create frames subscriber"))?;
        let listener = event
            .listener_builder()
            .create()
            .map_err(transport("create frames listener"))?;
        Ok(Self {
            subscriber,
            listener,
            _services: (frames, event),
        })
    }

    /// The next queued frame, if any, held in shared memory until the sample is dropped.
    pub fn try_receive(&self) -> Result<Option<FrameSample>, TransportError> {
        self.subscriber
            .receive()
            .map_err(transport("receive frame"))
    }

    /// Blocks on the frames event until a frame arrives or `timeout` passes.
    pub fn receive(&self, timeout: Duration) -> Result<Option<FrameSample>, TransportError> {
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(s) = self.try_receive()? {
                return Ok(Some(s));
            }
            let now = Instant::now();
            if now >= deadline {
                return Ok(None);
            }
            if !wait(&self.listener, deadline - now, "wait for frames")? {
                return Ok(None);
            }
        }
    }

    /// The frames event listener, for a WaitSet (drain it with `try_wait` after waking).
    pub fn listener(&self) -> &Listener<Ipc> {
        &self.listener
    }
}

#[cfg(feature = "service-side")]
/// Publishes results of one stream and wakes its consumers: the service side (and the
/// `kinehand-echo` stand-in).
#[derive(Debug)]
pub struct ResultSender {
    publisher: Publisher<Ipc, PoseResult, ()>,
    notifier: Notifier<Ipc>,
    _services: (ResultsService, EventService),
}

#[cfg(feature = "service-side")]
impl ResultSender {
    /// Creates the results publisher of `stream`.
    pub fn new(node: &Node<Ipc>, prefix: &str, stream: u32) -> Result<Self, CreateError> {
        let (results, event) = open_results(node, prefix, stream)?;
        let publisher = results
            .publisher_builder()
            .create()
            .map_err(transport("create results publisher"))?;
        let notifier = event
            .notifier_builder()
            .create()
            .map_err(transport("create results notifier"))?;
        Ok(Self {
            publisher,
            notifier,
            _services: (results, event),
        })
    }

    /// Publishes `result`, stamping `published_ns` now when it is 0, and notifies consumers.
    /// Returns how many subscribers got it.
    pub fn send(&self, result: &PoseResult) -> Result<usize, TransportError> {
        let delivered = self.publish(result)?;
        self.notify()?;
        Ok(delivered)
    }

    /// Publishes `result` like [`ResultSender::send`] but without waking the consumers: a
    /// sender of several results at once publishes them all, then calls
    /// [`ResultSender::notify`] once (one wake-up instead of one per result).
    pub fn publish(&self, result: &PoseResult) -> Result<usize, TransportError> {
        let mut result = *result;
        if result.published_ns == 0 {
            result.published_ns = monotonic_ns();
        }
        let sample = self
            .publisher
            .loan_uninit()
            .map_err(transport("loan result"))?;
        sample
            .write_payload(result)
            .send()
            .map_err(transport("send result"))
    }

    /// Wakes the consumers for what was published.
    pub fn notify(&self) -> Result<(), TransportError> {
        self.notifier
            .notify()
            .map_err(transport("notify results"))?;
        Ok(())
    }
}

#[cfg(feature = "service-side")]
/// Publishes the service's stats once a second (the service side).
#[derive(Debug)]
pub struct StatsSender {
    publisher: Publisher<Ipc, Stats, ()>,
    notifier: Notifier<Ipc>,
    _services: (StatsService, EventService),
}

#[cfg(feature = "service-side")]
impl StatsSender {
    /// Creates the stats publisher.
    pub fn new(node: &Node<Ipc>, prefix: &str) -> Result<Self, CreateError> {
        let (stats, event) = open_stats(node, prefix)?;
        let publisher = stats
            .publisher_builder()
            .create()
            .map_err(transport("create stats publisher"))?;
        let notifier = event
            .notifier_builder()
            .create()
            .map_err(transport("create stats notifier"))?;
        Ok(Self {
            publisher,
            notifier,
            _services: (stats, event),
        })
    }

    /// Publishes `stats` and notifies the watchers.
    pub fn send(&self, stats: &Stats) -> Result<(), TransportError> {
        let sample = self
            .publisher
            .loan_uninit()
            .map_err(transport("loan stats"))?;
        sample
            .write_payload(*stats)
            .send()
            .map_err(transport("send stats"))?;
        self.notifier.notify().map_err(transport("notify stats"))?;
        Ok(())
    }
}

/// Polls `ready` (a look at a service's port counts in shared memory, cheap) every
/// millisecond until it holds or `timeout` passes; whether it held.
pub(crate) fn wait_until(timeout: Duration, mut ready: impl FnMut() -> bool) -> bool {
    let deadline = Instant::now() + timeout;
    loop {
        if ready() {
            return true;
        }
        if Instant::now() >= deadline {
            return false;
        }
        std::thread::sleep(Duration::from_millis(1));
    }
}
