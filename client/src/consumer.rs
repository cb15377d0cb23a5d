use std::cell::{Cell, RefCell};
use std::time::Duration;

use iceoryx2::port::listener::Listener;
use iceoryx2::prelude::*;
use kinehand_proto::{PoseResult, Stats, WireJoints, MAX_HANDS, WIRE_VERSION};

use crate::error::{CreateError, ReceiveError, TransportError};
use crate::smoothing::{OneEuro, PosePredictor};
use crate::transport::{self as tp, EventService, Ipc, Receiver, ResultsService, StatsService};

/// What [`Consumer::next`] got.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Next<T = PoseResult> {
    /// A result (of this client's wire version).
    Result(T),
    /// Nothing came within the timeout.
    Timeout,
    /// A signal interrupted the wait (so an application's Ctrl-C handler gets control back
    /// at once, not after the whole timeout).
    Interrupted,
}

impl<T> Next<T> {
    /// The result, if one came (for callers to whom a timeout and an interrupt are alike).
    pub fn result(self) -> Option<T> {
        match self {
            Next::Result(r) => Some(r),
            Next::Timeout | Next::Interrupted => None,
        }
    }
}

/// Receives the pose results of one stream, in frame order.
///
/// Blocking is event-driven: [`Consumer::next`] sleeps on the results event service's
/// iceoryx2 [`Listener`] (`timed_wait`) and wakes when the service notifies after publishing,
/// so an idle consumer costs no CPU. To wait on several streams (or sockets) at once, attach
/// [`Consumer::listener`] to an iceoryx2 `WaitSet` — `Consumer` itself implements
/// [`SynchronousMultiplexing`] — and call [`Consumer::try_next`] / [`Consumer::latest`] when
/// it fires.
///
/// Results are copied out of shared memory (1320 bytes), so nothing is held between calls.
///
/// Losses are never silent (docs/RELIABILITY.md):
/// - a consumer that falls more than 256 results behind loses the oldest (safe overflow:
///   the service never waits for a consumer). The service numbers its results per stream
///   ([`PoseResult::answer_index`]), so the consumer counts what it missed:
///   [`Consumer::missed`];
/// - frames the service never received (overwritten while it was stalled, or lost by a
///   producer) are counted by the service in every result, [`PoseResult::frames_lost`];
///   [`Consumer::frames_lost`] is the latest count.
///
/// [`Consumer::latest`] skips results on purpose; those do not count as missed.
/// [`Consumer::pose_at`]'s poses: one predictor per hand id.
#[derive(Debug)]
struct HandPredictors {
    hands: [(u32, PosePredictor); MAX_HANDS],
    /// The first hand of the newest result with a pose.
    first: Option<u32>,
}

#[derive(Debug)]
pub struct Consumer {
    stream: u32,
    receiver: Receiver<PoseResult>,
    /// The answer index of the last result taken.
    last_index: Cell<Option<u64>>,
    missed: Cell<u64>,
    frames_lost: Cell<u64>,
    /// Poses for [`Consumer::pose_at`], when enabled.
    predictor: RefCell<Option<HandPredictors>>,
    _services: (ResultsService, EventService),
    _node: Node<Ipc>,
}

impl Consumer {
    /// Subscribes to the results of `stream` under `prefix`. Works before the service runs
    /// and across service restarts: iceoryx2 connects to whichever publisher appears.
    pub fn new(prefix: &str, stream: u32) -> Result<Self, CreateError> {
        let node = tp::node("kinehand-consumer")?;
        let (results, event) = tp::open_results(&node, prefix, stream)?;
        let receiver = Receiver::new(&results, &event)?;
        Ok(Self {
            stream,
            receiver,
            last_index: Cell::new(None),
            missed: Cell::new(0),
            frames_lost: Cell::new(0),
            predictor: RefCell::new(None),
            _services: (results, event),
            _node: node,
        })
    }

    /// The stream this consumer reads.
    pub fn stream(&self) -> u32 {
        self.stream
    }

    /// The next result, waiting up to `timeout`: [`Next::Result`], [`Next::Timeout`] when
    /// none came in time, or [`Next::Interrupted`] when a signal interrupted the wait. A
    /// result of another wire version is a [`ReceiveError::WireVersion`] (and counted as
    /// taken).
    pub fn next(&self, timeout: Duration) -> Result<Next, ReceiveError> {
        Ok(match self.receiver.next(timeout)? {
            Next::Result(r) => Next::Result(self.note(r)?),
            Next::Timeout => Next::Timeout,
            Next::Interrupted => Next::Interrupted,
        })
    }

    /// The next result if one is queued, without waiting.
    pub fn try_next(&self) -> Result<Option<PoseResult>, ReceiveError> {
        self.receiver.try_next()?.map(|r| self.note(r)).transpose()
    }

    /// Waits up to `timeout` until a service publishes this stream's results; `true` when
    /// one does (at once if it already runs), `false` when the time ran out. A service
    /// restart in between is not noticed: receiving goes on with the new one by itself.
    pub fn wait_for_service(&self, timeout: Duration) -> bool {
        crate::transport::wait_until(timeout, || {
            self._services.0.dynamic_config().number_of_publishers() > 0
        })
    }

    /// Drains the queue and returns the newest result (for a renderer that only wants the
    /// current pose); `Ok(None)` when nothing was queued.
    pub fn latest(&self) -> Result<Option<PoseResult>, ReceiveError> {
        let mut last = None;
        while let Some(r) = self.receiver.try_next()? {
            last = Some(self.note(r)?);
        }
        self.receiver.drain_notifications()?;
        Ok(last)
    }

    /// Results of this stream published by the service that this consumer never got: its
    /// buffer overflowed while it was not reading. Counted from gaps in
    /// [`PoseResult::answer_index`] (a service restart, which numbers from 0 again, is not a
    /// gap).
    pub fn missed(&self) -> u64 {
        self.missed.get()
    }

    /// The service's count of this stream's frames it never received, as of the latest
    /// result taken ([`PoseResult::frames_lost`]).
    pub fn frames_lost(&self) -> u64 {
        self.frames_lost.get()
    }

    /// Keeps the poses of the results taken from now on for [`Consumer::pose_at`], raw
    /// (`None`) or smoothed with a One Euro filter (docs/SMOOTHING.md).
    pub fn enable_pose_at(&mut self, filter: Option<OneEuro>) {
        *self.predictor.get_mut() = Some(HandPredictors {
            hands: std::array::from_fn(|_| (0, PosePredictor::new(filter))),
            first: None,
        });
    }

    /// The hand's joints (camera mm) at `t_ns` (`CLOCK_MONOTONIC`, e.g. the time the frame
    /// being rendered will be displayed), from the results taken so far: interpolated between
    /// the last two poses by capture time, or extrapolated forward from the last at most 50 ms
    /// (OpenXR's locate-at-time). `None` before the first pose, and unless
    /// [`Consumer::enable_pose_at`] was called. A result without a pose leaves the last pose
    /// in place; a gap of over 0.5 s starts the poses again.
    ///
    /// With two hands: the first hand of the newest result with a pose (the lower id);
    /// [`Consumer::hand_pose_at`] picks a hand by id.
    pub fn pose_at(&self, t_ns: u64) -> Option<WireJoints> {
        let first = self.predictor.borrow().as_ref()?.first?;
        self.hand_pose_at(first, t_ns)
    }

    /// [`Consumer::pose_at`] of the hand with id `hand_id` (each hand has its own poses and
    /// filter); `None` for a hand not among the last results' hands.
    pub fn hand_pose_at(&self, hand_id: u32, t_ns: u64) -> Option<WireJoints> {
        let p = self.predictor.borrow();
        let (_, predictor) = p.as_ref()?.hands.iter().find(|(id, _)| *id == hand_id)?;
        predictor.pose_at(t_ns)
    }

    /// Counts `r` (missed results, frames lost) and checks its wire version.
    fn note(&self, r: PoseResult) -> Result<PoseResult, ReceiveError> {
        if let Some(last) = self.last_index.get() {
            if r.answer_index > last {
                self.missed
                    .set(self.missed.get() + (r.answer_index - last - 1));
            }
        }
        self.last_index.set(Some(r.answer_index));
        self.frames_lost.set(r.frames_lost);
        if r.wire_version != WIRE_VERSION {
            return Err(ReceiveError::WireVersion {
                found: r.wire_version,
                expected: WIRE_VERSION,
            });
        }
        if let (Some(p), true) = (self.predictor.borrow_mut().as_mut(), r.pose().is_some()) {
            p.first = Some(r.hand_id);
            let ids: Vec<u32> = r.hands().map(|h| h.hand_id).collect();
            for h in r.hands() {
                // The hand's own predictor, else one of a hand this result does not have,
                // started again (ids start at 1, so the unused slots' 0 is free).
                let slot = p
                    .hands
                    .iter()
                    .position(|(id, _)| *id == h.hand_id)
                    .or_else(|| p.hands.iter().position(|(id, _)| !ids.contains(id)));
                if let Some(k) = slot {
                    let (id, predictor) = &mut p.hands[k];
                    if *id != h.hand_id {
                        *id = h.hand_id;
                        predictor.reset();
                    }
                    predictor.push(r.capture_ns, h.joints);
                }
            }
        }
        Ok(r)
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
    pub fn new(prefix: &str) -> Result<Self, CreateError> {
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
    pub fn next(&self, timeout: Duration) -> Result<Next<Stats>, TransportError> {
        self.receiver.next(timeout)
    }

    /// The newest stats message queued, if any.
    pub fn latest(&self) -> Result<Option<Stats>, TransportError> {
        self.receiver.latest()
    }
}
