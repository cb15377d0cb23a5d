//! The publisher thread: every answer — from the receiver (bad frames, a full queue) and from
//! the workers — comes here; a reorder buffer per stream publishes them in arrival order,
//! stamping the published time. (One exception: a result so late that its turn was given up
//! after the stall limit is published when it comes, out of order and as `late` without its
//! pose, rather than dropped.) It keeps the latency histograms and status counts,
//! publishes [`Stats`] every interval and logs one line, and returns the [`Summary`] at exit.

use std::collections::VecDeque;
use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::{Duration, Instant};

use crossbeam_channel::{Receiver, RecvTimeoutError};
use kinehand_client::smoothing::{JointFilter, OneEuro};
use kinehand_client::transport::{ResultSender, StatsSender};
use kinehand_proto::{
    monotonic_ns, PoseResult, Reason, Stats, Status, StreamCounters, MAX_HANDS, STATS_STREAM_SLOTS,
};
use tracing::{error, info, warn};

use crate::stats::{Counts, Histograms, Summary};
use crate::Counters;

/// Most skipped arrival indices remembered per stream (the oldest is forgotten first: its
/// result, if it ever comes, is then dropped as a duplicate and logged).
const MAX_SKIPPED: usize = 1024;
/// Farthest an arrival index may lie ahead of the next one to publish: more than any number
/// of frames in flight (receiver, queue and batches), so only a bug gets here; such a result
/// is dropped and logged instead of growing the ring without bound.
pub(crate) const MAX_REORDER_AHEAD: u64 = 1 << 16;

/// Most answers filed before the ready results are published (under a flood of answers the
/// first ones must not wait for the last).
const MAX_FILED_PER_FLUSH: usize = 64;

/// One frame's answer on its way to the publisher.
pub(crate) struct Answer {
    /// Index of the stream in the configuration's list.
    pub stream_idx: usize,
    /// Arrival index within the stream (the receiver's count).
    pub arrival: u64,
    /// The result, all but the published time.
    pub result: PoseResult,
}

/// Restores arrival order: results wait in a ring indexed by `arrival − next` until all
/// earlier ones are there. The ring grows to the most results in flight and then stays, so
/// steady state allocates nothing.
#[derive(Default)]
pub(crate) struct Reorder {
    next: u64,
    ring: VecDeque<Option<PoseResult>>,
    /// Since when the head has been missing while later results wait.
    stalled_since: Option<Instant>,
    /// Arrival indices given up by [`Reorder::skip`] whose result has not come (rare: only a
    /// batch slower than the stall limit leaves one here).
    skipped: Vec<u64>,
}

/// What [`Reorder::insert`] did with a result.
// Matched at once where it is returned; boxing the result would allocate.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, PartialEq)]
pub(crate) enum Filed {
    /// Waits for its turn, or is next.
    InOrder,
    /// Its turn was skipped: publish it now, out of order, rather than lose it.
    Late(PoseResult),
    /// Its arrival index was already published or filed (a bug elsewhere): dropped.
    Duplicate,
    /// Its arrival index lies more than [`MAX_REORDER_AHEAD`] ahead (a bug elsewhere):
    /// dropped.
    TooFarAhead,
}

impl Reorder {
    /// Files a result.
    pub fn insert(&mut self, arrival: u64, result: PoseResult) -> Filed {
        let Some(offset) = arrival.checked_sub(self.next) else {
            return match self.skipped.iter().position(|&a| a == arrival) {
                Some(i) => {
                    self.skipped.swap_remove(i);
                    Filed::Late(result)
                }
                None => Filed::Duplicate,
            };
        };
        if offset > MAX_REORDER_AHEAD {
            return Filed::TooFarAhead;
        }
        let offset = offset as usize;
        if self.ring.len() <= offset {
            self.ring.resize(offset + 1, None);
        }
        if self.ring[offset].is_some() {
            return Filed::Duplicate;
        }
        self.ring[offset] = Some(result);
        Filed::InOrder
    }

    /// The next result in order, if it is there.
    pub fn pop(&mut self) -> Option<PoseResult> {
        match self.ring.front() {
            Some(Some(_)) => {
                self.next += 1;
                self.stalled_since = None;
                self.ring.pop_front().flatten()
            }
            _ => None,
        }
    }

    /// Results waiting behind a missing one.
    pub fn waiting(&self) -> usize {
        self.ring.iter().filter(|r| r.is_some()).count()
    }

    /// Gives up on the missing head (it will never come): the next result becomes the head.
    pub fn skip(&mut self) {
        if let Some(head) = self.ring.pop_front() {
            if head.is_none() {
                if self.skipped.len() >= MAX_SKIPPED {
                    self.skipped.remove(0);
                }
                self.skipped.push(self.next);
            }
            self.next += 1;
        }
        self.stalled_since = None;
    }

    /// Whether the head has been missing, with later results waiting, for longer than
    /// `limit` (measured from the first call that saw it so).
    pub fn stalled(&mut self, now: Instant, limit: Duration) -> bool {
        if self.ring.front().is_some_and(|r| r.is_none()) && self.waiting() > 0 {
            let since = *self.stalled_since.get_or_insert(now);
            now.duration_since(since) > limit
        } else {
            self.stalled_since = None;
            false
        }
    }
}

/// Everything the publisher thread needs.
pub(crate) struct PublisherThread {
    pub senders: Vec<ResultSender>,
    pub stats: StatsSender,
    pub answers: Receiver<Answer>,
    pub counters: Arc<Counters>,
    pub stream_ids: Vec<u32>,
    /// Per stream index: joints One Euro filtered before publishing.
    pub smooth: Vec<bool>,
    pub workers: u32,
    pub interval: Duration,
    /// A missing result that holds back later ones this long is given up (only a bug can
    /// cause it; without this a stream would stall for good).
    pub stall_limit: Duration,
    pub started_ns: u64,
    /// Injected faults (tests only).
    pub faults: crate::fault::Faults,
}

struct State {
    reorder: Vec<Reorder>,
    interval: Histograms,
    cumulative: Histograms,
    counts: Counts,
    publish_errors: u64,
    /// Per stream: results were filed since its last flush.
    filed: Vec<bool>,
    /// Per stream: results numbered so far (the next [`PoseResult::answer_index`]).
    published: Vec<u64>,
    /// Per stream: a One Euro filter per hand, with the id of the hand it follows, for the
    /// streams served smoothed.
    filters: Vec<Option<[(u32, JointFilter); MAX_HANDS]>>,
}

impl PublisherThread {
    /// Runs until every sender of answers is gone (receiver and workers ended), publishes
    /// what is left, the last stats, and returns the summary.
    pub fn run(self) -> Summary {
        let mut st = State {
            reorder: (0..self.senders.len())
                .map(|_| Reorder::default())
                .collect(),
            interval: Histograms::default(),
            cumulative: Histograms::default(),
            counts: Counts::default(),
            publish_errors: 0,
            filed: vec![false; self.senders.len()],
            published: vec![0; self.senders.len()],
            filters: (0..self.senders.len())
                .map(|i| {
                    (self.smooth.get(i) == Some(&true))
                        .then(|| std::array::from_fn(|_| (0, JointFilter::new(OneEuro::default()))))
                })
                .collect(),
        };
        let mut last_stats = Instant::now();
        let mut last_counts = st.counts.clone();
        let mut last_in = 0u64;
        loop {
            let deadline = last_stats + self.interval;
            let timeout = deadline.saturating_duration_since(Instant::now());
            match self.answers.recv_timeout(timeout) {
                Ok(a) => {
                    self.file(&mut st, a);
                    // Take whatever else is queued before publishing (one wake-up of a
                    // stream's consumers for all of it) and looking at the clock again.
                    for _ in 0..MAX_FILED_PER_FLUSH {
                        let Ok(a) = self.answers.try_recv() else {
                            break;
                        };
                        self.file(&mut st, a);
                    }
                    for idx in 0..st.filed.len() {
                        if std::mem::take(&mut st.filed[idx]) {
                            self.flush(&mut st, idx);
                        }
                    }
                }
                Err(RecvTimeoutError::Timeout) => {}
                Err(RecvTimeoutError::Disconnected) => break,
            }
            let now = Instant::now();
            for idx in 0..st.reorder.len() {
                if st.reorder[idx].stalled(now, self.stall_limit) {
                    error!(
                        "stream {}: a result missing for {:?} holds back {} others; skipping it",
                        self.stream_ids[idx],
                        self.stall_limit,
                        st.reorder[idx].waiting()
                    );
                    st.reorder[idx].skip();
                    self.flush(&mut st, idx);
                }
            }
            if now >= deadline {
                let elapsed = now.duration_since(last_stats);
                self.publish_stats(&st, elapsed);
                self.log_line(&st, &last_counts, last_in, elapsed);
                last_counts = st.counts.clone();
                last_in = self.counters.frames_in.load(Ordering::Relaxed);
                st.interval.reset();
                last_stats = now;
            }
        }
        // Every sender is gone: nothing more can arrive. Publish what waits, in order,
        // past any hole.
        for idx in 0..st.reorder.len() {
            loop {
                self.flush(&mut st, idx);
                if st.reorder[idx].waiting() == 0 {
                    break;
                }
                error!(
                    "stream {}: a result never came; publishing the {} after it",
                    self.stream_ids[idx],
                    st.reorder[idx].waiting()
                );
                st.reorder[idx].skip();
            }
        }
        self.publish_stats(&st, last_stats.elapsed());
        Summary {
            seconds: (monotonic_ns().saturating_sub(self.started_ns)) as f64 * 1e-9,
            frames_in: self.counters.frames_in.load(Ordering::Relaxed),
            frames_gap: self.counters.frames_gap.load(Ordering::Relaxed),
            batches: self.counters.batches.load(Ordering::Relaxed),
            publish_errors: st.publish_errors,
            counts: st.counts,
            histograms: st.cumulative,
        }
    }

    fn file(&self, st: &mut State, a: Answer) {
        let Some(reorder) = st.reorder.get_mut(a.stream_idx) else {
            error!("an answer for unknown stream index {}", a.stream_idx);
            return;
        };
        match reorder.insert(a.arrival, a.result) {
            Filed::InOrder => st.filed[a.stream_idx] = true,
            Filed::Late(mut r) => {
                warn!(
                    "stream {}: the result of sequence {} came after it was skipped; \
                     publishing it out of order, as late",
                    self.stream_ids[a.stream_idx], r.sequence
                );
                // Out of order and seconds old: answered, but without a pose, so that a
                // consumer taking the newest result never jumps back to it.
                if r.status == Status::OK {
                    r.set_status(
                        Status::LATE,
                        Reason::OVER_BUDGET,
                        "answered after the stall limit, out of order",
                    );
                }
                self.publish(st, a.stream_idx, r);
                self.notify(st, a.stream_idx);
            }
            Filed::Duplicate => error!(
                "stream {}: a second answer for arrival {} (sequence {}) dropped",
                self.stream_ids[a.stream_idx], a.arrival, a.result.sequence
            ),
            Filed::TooFarAhead => error!(
                "stream {}: an answer for arrival {} (sequence {}) lies too far ahead; dropped",
                self.stream_ids[a.stream_idx], a.arrival, a.result.sequence
            ),
        }
    }

    /// Publishes the stream's results that are next in order, then wakes its consumers once.
    fn flush(&self, st: &mut State, idx: usize) {
        let mut any = false;
        while let Some(r) = st.reorder[idx].pop() {
            self.publish(st, idx, r);
            any = true;
        }
        if any {
            self.notify(st, idx);
        }
    }

    /// Stamps, publishes and counts one result (its consumers are woken by [`Self::notify`]).
    /// A result that could not be published counts as a publish error, not as answered.
    fn publish(&self, st: &mut State, idx: usize, mut r: PoseResult) {
        // In frame order here, as the filter needs.
        // Each hand through the filter of its id; a hand new to the stream takes the filter of
        // a hand this result does not have, started again (ids start at 1, so 0 is free).
        if let (Some(fs), true) = (st.filters[idx].as_mut(), r.pose().is_some()) {
            let n = (r.hands as usize).clamp(1, MAX_HANDS);
            let ids = [r.hand_id, r.second.hand_id];
            let t = r.capture_ns;
            for (k, &id) in ids.iter().enumerate().take(n) {
                let slot = fs
                    .iter()
                    .position(|(i, _)| *i == id)
                    .or_else(|| fs.iter().position(|(i, _)| !ids[..n].contains(i)))
                    .unwrap_or(k);
                if fs[slot].0 != id {
                    fs[slot].0 = id;
                    fs[slot].1.reset();
                }
                let joints = if k == 0 {
                    &mut r.joints
                } else {
                    &mut r.second.joints
                };
                *joints = fs[slot].1.filter(t, joints);
            }
        }
        let now = monotonic_ns();
        r.published_ns = now;
        r.timings.total_ns = now.saturating_sub(r.received_ns);
        // Numbered whether or not it gets out: a result that fails to publish leaves a gap
        // its consumers count as missed.
        r.answer_index = st.published[idx];
        st.published[idx] += 1;
        r.frames_lost = self.counters.streams[idx]
            .frames_lost
            .load(Ordering::Relaxed);
        let sent = if self.faults.publish_fails(r.sequence) {
            Err(kinehand_client::TransportError {
                op: "send result",
                source: "injected fault".into(),
            })
        } else {
            self.senders[idx].publish(&r).map(drop)
        };
        if let Err(e) = sent {
            st.publish_errors += 1;
            if crate::worth_logging(st.publish_errors) {
                warn!(
                    "stream {}: publishing a result failed ({} times): {e}",
                    self.stream_ids[idx], st.publish_errors
                );
            }
            return;
        }
        st.interval.record(&r);
        st.cumulative.record(&r);
        st.counts.count(&r);
    }

    fn notify(&self, st: &mut State, idx: usize) {
        if let Err(e) = self.senders[idx].notify() {
            st.publish_errors += 1;
            if crate::worth_logging(st.publish_errors) {
                warn!(
                    "stream {}: waking the consumers failed ({} times): {e}",
                    self.stream_ids[idx], st.publish_errors
                );
            }
        }
    }

    fn publish_stats(&self, st: &State, elapsed: Duration) {
        let now = monotonic_ns();
        let mut per_stream = [StreamCounters::default(); STATS_STREAM_SLOTS];
        for (slot, (&id, c)) in per_stream
            .iter_mut()
            .zip(self.stream_ids.iter().zip(&self.counters.streams))
        {
            *slot = StreamCounters {
                stream: id,
                in_use: 1,
                frames_in: c.frames_in.load(Ordering::Relaxed),
                frames_lost: c.frames_lost.load(Ordering::Relaxed),
                producer_restarts: c.producer_restarts.load(Ordering::Relaxed),
            };
        }
        let stats = Stats {
            streams: self.senders.len() as u32,
            workers: self.workers,
            published_ns: now,
            uptime_ns: now.saturating_sub(self.started_ns),
            interval_ns: elapsed.as_nanos() as u64,
            frames_in: self.counters.frames_in.load(Ordering::Relaxed),
            frames_out: st.counts.by_status,
            frames_gap: self.counters.frames_gap.load(Ordering::Relaxed),
            batches: self.counters.batches.load(Ordering::Relaxed),
            publish_errors: st.publish_errors,
            memory_refused: self.counters.memory_refused.load(Ordering::Relaxed),
            interval: st.interval.latencies(),
            cumulative: st.cumulative.latencies(),
            per_stream,
            ..Stats::default()
        };
        if let Err(e) = self.stats.send(&stats) {
            warn!("publishing stats failed: {e}");
        }
    }

    fn log_line(&self, st: &State, last: &Counts, last_in: u64, elapsed: Duration) {
        let secs = elapsed.as_secs_f64().max(1e-9);
        let frames_in = self.counters.frames_in.load(Ordering::Relaxed);
        let d = |s: Status| st.counts.of(s) - last.of(s);
        let out = st.counts.total() - last.total();
        if frames_in == last_in && out == 0 {
            return; // idle: nothing worth a line
        }
        let e2e = st.interval.latencies().end_to_end;
        info!(
            "in {:.0}/s out {:.0}/s: ok {} late {} no-hand {} bad-frame {} model-error {}; e2e ok p50 {:.2} ms p99 {:.2} ms max {:.2} ms",
            (frames_in - last_in) as f64 / secs,
            out as f64 / secs,
            d(Status::OK),
            d(Status::LATE),
            d(Status::NO_HAND),
            d(Status::BAD_FRAME),
            d(Status::MODEL_ERROR),
            e2e.p50_ns as f64 * 1e-6,
            e2e.p99_ns as f64 * 1e-6,
            e2e.max_ns as f64 * 1e-6,
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn result(seq: u64) -> PoseResult {
        PoseResult {
            sequence: seq,
            ..PoseResult::default()
        }
    }

    #[test]
    fn reorder_publishes_in_arrival_order() {
        let mut r = Reorder::default();
        assert_eq!(r.insert(2, result(2)), Filed::InOrder);
        assert_eq!(r.insert(1, result(1)), Filed::InOrder);
        assert_eq!(r.pop(), None, "0 is missing");
        assert_eq!(r.waiting(), 2);
        assert_eq!(r.insert(0, result(0)), Filed::InOrder);
        let order: Vec<u64> = std::iter::from_fn(|| r.pop()).map(|r| r.sequence).collect();
        assert_eq!(order, vec![0, 1, 2]);
        assert_eq!(
            r.insert(1, result(1)),
            Filed::Duplicate,
            "already published"
        );
        assert_eq!(r.insert(3, result(3)), Filed::InOrder);
        assert_eq!(r.insert(3, result(3)), Filed::Duplicate, "already filed");
        assert_eq!(r.pop().map(|r| r.sequence), Some(3));
    }

    #[test]
    fn a_missing_head_is_skipped_after_the_stall_limit() {
        let mut r = Reorder::default();
        assert_eq!(r.insert(1, result(1)), Filed::InOrder);
        let t0 = Instant::now();
        let limit = Duration::from_secs(1);
        assert!(!r.stalled(t0, limit));
        assert!(!r.stalled(t0 + Duration::from_millis(500), limit));
        assert!(r.stalled(t0 + Duration::from_secs(2), limit));
        r.skip();
        assert_eq!(r.pop().map(|r| r.sequence), Some(1));
        assert!(!r.stalled(t0 + Duration::from_secs(5), limit));
        // The skipped result still comes: it is published late, once, not dropped.
        assert_eq!(r.insert(0, result(0)), Filed::Late(result(0)));
        assert_eq!(r.insert(0, result(0)), Filed::Duplicate);
        assert_eq!(r.insert(1, result(1)), Filed::Duplicate);
    }

    #[test]
    fn the_ring_and_the_skip_list_stay_bounded() {
        let mut r = Reorder::default();
        assert_eq!(
            r.insert(MAX_REORDER_AHEAD + 1, result(9)),
            Filed::TooFarAhead
        );
        assert!(r.ring.is_empty(), "nothing grew");
        // Skip more heads than the list keeps: the oldest are forgotten.
        for _ in 0..MAX_SKIPPED + 10 {
            r.insert(r.next + 1, result(0));
            r.skip();
            r.pop();
        }
        assert_eq!(r.skipped.len(), MAX_SKIPPED);
        assert_eq!(r.insert(0, result(0)), Filed::Duplicate, "forgotten");
        let kept = r.skipped[0];
        assert!(matches!(r.insert(kept, result(0)), Filed::Late(_)));
    }
}
