use std::time::Duration;

use iceoryx2::port::listener::Listener;
use iceoryx2::prelude::*;
use kinehand_proto::{PoseResult, Stats};

use crate::error::Result;
use crate::transport::{self as tp, EventService, Ipc, Receiver, ResultsService, StatsService};

/// Receives the pose results of one stream, in frame order.
///
/// Blocking is event-driven: [`Consumer::next`] sleeps on the results event service's
/// iceoryx2 [`Listener`] (`timed_wait`) and wakes when the service notifies after publishing,
/// so an idle consumer costs no CPU. To wait on several streams (or sockets) at once, attach
/// [`Consumer::listener`] to an iceoryx2 `WaitSet` — `Consumer` itself implements
/// [`SynchronousMultiplexing`] — and call [`Consumer::try_next`] / [`Consumer::latest`] when
/// it fires.
///
/// Results are copied out of shared memory (704 bytes), so nothing is held between calls.
/// A consumer that falls more than 256 results behind loses the oldest (safe overflow: the
/// service never waits for a consumer); sequence numbers show the gap.
#[derive(Debug)]
pub struct Consumer {
    stream: u32,
    receiver: Receiver<PoseResult>,
    _services: (ResultsService, EventService),
    _node: Node<Ipc>,
}

impl Consumer {
    /// Subscribes to the results of `stream` under `prefix`. Works before the service runs
    /// and across service restarts: iceoryx2 connects to whichever publisher appears.
    pub fn new(prefix: &str, stream: u32) -> Result<Self> {
        let node = tp::node("kinehand-consumer")?;
        let (results, event) = tp::open_results(&node, prefix, stream)?;
        let receiver = Receiver::new(&results, &event)?;
        Ok(Self {
            stream,
            receiver,
            _services: (results, event),
            _node: node,
        })
    }

    /// The stream this consumer reads.
    pub fn stream(&self) -> u32 {
        self.stream
    }

    /// The next result, waiting up to `timeout`; `Ok(None)` when none came in time (or a
    /// signal interrupted the wait, so a Ctrl-C handler of the application gets control).
    pub fn next(&self, timeout: Duration) -> Result<Option<PoseResult>> {
        self.receiver.next(timeout)
    }

    /// The next result if one is queued, without waiting.
    pub fn try_next(&self) -> Result<Option<PoseResult>> {
        self.receiver.try_next()
    }

    /// Drains the queue and returns the newest result (for a renderer that only wants the
    /// current pose); `Ok(None)` when nothing was queued.
    pub fn latest(&self) -> Result<Option<PoseResult>> {
        self.receiver.latest()
    }

    /// The results event listener, for attaching to an iceoryx2 `WaitSet`.
    pub fn listener(&self) -> &Listener<Ipc> {
        self.receiver.listener()
    }
}

impl FileDescriptorBased for Consumer {
    fn file_descriptor(&self) -> &FileDescriptor {
        self.receiver.listener().file_descriptor()
    }
}

impl SynchronousMultiplexing for Consumer {}

/// Receives the service's [`Stats`] (published once a second; a new watcher gets the next
/// message, not an old one).
#[derive(Debug)]
pub struct StatsConsumer {
    receiver: Receiver<Stats>,
    _services: (StatsService, EventService),
    _node: Node<Ipc>,
}

impl StatsConsumer {
    /// Subscribes to the stats under `prefix`.
    pub fn new(prefix: &str) -> Result<Self> {
        let node = tp::node("kinehand-stats")?;
        let (stats, event) = tp::open_stats(&node, prefix)?;
        let receiver = Receiver::new(&stats, &event)?;
        Ok(Self {
            receiver,
            _services: (stats, event),
            _node: node,
        })
    }

    /// The next stats message, waiting up to `timeout`.
    pub fn next(&self, timeout: Duration) -> Result<Option<Stats>> {
        self.receiver.next(timeout)
    }

    /// The newest stats message queued, if any.
    pub fn latest(&self) -> Result<Option<Stats>> {
        self.receiver.latest()
    }
}
