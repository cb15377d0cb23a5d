//! The receiver thread: takes every frame from shared memory, stamps and checks it, and hands
//! it on — to the workers as a pooled copy, or straight to the publisher as an answer.
//!
//! Per frame sample, in order:
//! 1. stamp the received time (`CLOCK_MONOTONIC`) and the stream's next arrival index (the
//!    order the publisher restores);
//! 2. validate it ([`FrameHeader::validate_frame`], plus the stream id) → a malformed frame
//!    is answered `bad-frame` with the reason, here and now;
//!    and a capture time ahead of the receive time is answered `bad-frame` too;
//! 3. when the worker queue is full, answer `late` (queue full) instead of blocking, so the
//!    iceoryx2 subscriber buffer (40 frames) is always drained and no frame is lost there;
//! 4. when the frame would take the stream past its share of the frame memory budget, or
//!    all frame buffers past the whole budget, answer `late` (memory budget);
//! 5. otherwise copy header and pixels into a [`DepthFrame`] from the free list (buffers are
//!    recycled by the workers, so steady state allocates nothing), release the sample at
//!    once, and queue the job.
//!
//! The pool grows to the deepest backlog (up to every frame in flight) and shrinks back: once
//! a second, spare buffers beyond the most that were out at once in that second (plus a few)
//! are freed, and glibc is asked to return the freed pages (`malloc_trim`), so that a hiccup
//! does not keep its buffers for the rest of the run (docs/RELIABILITY.md, "Bounded memory").
//!
//! Frames that never arrive are counted per stream from the producers' sequence numbers:
//! a skipped number is a lost frame, a number that goes back a producer restart.
//!
//! Waiting is event-driven: an iceoryx2 `WaitSet` with every stream's frames listener
//! attached (wakes on the producers' notifications; a 50 ms timeout re-checks the stop
//! flag). With `spin`, the subscribers are polled in a loop instead.

use std::cell::{Cell, RefCell};
use std::fmt::Write;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use crossbeam_channel::{Receiver, Sender, TrySendError};
use iceoryx2::prelude::{CallbackProgression, SignalHandlingMode, WaitSetBuilder};
use kinehand_client::transport::{FrameReceiver, FrameSample, Ipc};
use kinehand_depth::camera::Intrinsics;
use kinehand_depth::DepthFrame;
use kinehand_proto::{monotonic_ns, FrameHeader, PoseResult, Reason, Status};
use tracing::{debug, error, warn};

use crate::publisher::Answer;
use crate::{Counters, ServiceError, TextBuf};

/// How long one wait lasts before the stop flag is checked again.
const WAIT_SLICE: Duration = Duration::from_millis(50);

/// How often the frame-buffer pool is trimmed to what the last period needed.
const POOL_TRIM_PERIOD: Duration = Duration::from_secs(1);

/// Spare buffers kept beyond the most that were out at once in a trim period, so that the
/// steady state's jitter does not free and allocate buffers every period.
const POOL_HEADROOM: usize = 4;

/// One frame on its way to a worker.
pub(crate) struct Job {
    /// Index of the stream in the configuration's list.
    pub stream_idx: usize,
    /// Arrival index within the stream.
    pub arrival: u64,
    /// The frame's header, copied out of shared memory.
    pub header: FrameHeader,
    /// When the receiver took the frame, ns.
    pub received_ns: u64,
    /// The pixels with the frame's intrinsics (a pooled buffer).
    pub frame: DepthFrame,
}

/// One served stream: its subscriber and the receiver's bookkeeping. The counters are
/// `Cell`s so that everything works through `&Stream` while the WaitSet borrows the
/// listeners.
pub(crate) struct Stream {
    idx: usize,
    id: u32,
    receiver: FrameReceiver,
    next_arrival: Cell<u64>,
    last_sequence: Cell<Option<u64>>,
}

impl Stream {
    /// Stream `id`, at index `idx` of the configuration's list.
    pub fn new(idx: usize, id: u32, receiver: FrameReceiver) -> Self {
        Stream {
            idx,
            id,
            receiver,
            next_arrival: Cell::new(0),
            last_sequence: Cell::new(None),
        }
    }
}

/// Everything the receiver thread needs.
pub(crate) struct ReceiverThread {
    pub streams: Vec<Stream>,
    pub jobs: Sender<Job>,
    pub pool: Receiver<DepthFrame>,
    pub answers: Sender<Answer>,
    pub counters: Arc<Counters>,
    pub stop: Arc<AtomicBool>,
    pub spin: bool,
    /// Wakes the cache warmer when a frame reaches an idle service (`warm-caches`).
    pub warm: Option<WarmTrigger>,
    /// The frame memory budget, bytes: all buffers, and one stream's frames in flight.
    pub budget_bytes: u64,
    pub stream_share_bytes: u64,
    /// Buffers back from the workers, kept here to choose from (capacity: every buffer).
    pub spare: RefCell<Vec<DepthFrame>>,
    /// The pool's size and use, for trimming it.
    pub pool_use: PoolUse,
}

/// When to wake the cache warmer: for a frame that finds no other frame queued, after a
/// pause of the stream long enough for the caches to have gone cold.
pub(crate) struct WarmTrigger {
    tx: Sender<()>,
    last_frame: Cell<Option<Instant>>,
}

impl WarmTrigger {
    /// Shorter pauses leave the weights in the caches (on the development machine they are
    /// evicted within 1–5 ms; docs/PERFORMANCE.md).
    const AFTER_PAUSE: Duration = Duration::from_millis(2);

    pub fn new(tx: Sender<()>) -> Self {
        WarmTrigger {
            tx,
            last_frame: Cell::new(None),
        }
    }

    /// A frame was queued; `queued` frames wait now (this one included).
    fn frame_queued(&self, queued: usize) {
        let now = Instant::now();
        let paused = self
            .last_frame
            .replace(Some(now))
            .is_none_or(|t| now.duration_since(t) >= Self::AFTER_PAUSE);
        if paused && queued <= 1 {
            // A warmer still busy with the last one is warm enough: nothing waits for it.
            let _ = self.tx.try_send(());
        }
    }
}

/// How many frame buffers exist and the most that were out (queued or with a worker) at once
/// since the last trim.
pub(crate) struct PoolUse {
    buffers: Cell<usize>,
    peak_out: Cell<usize>,
    last_trim: Cell<Instant>,
}

impl PoolUse {
    pub fn new() -> Self {
        PoolUse {
            buffers: Cell::new(0),
            peak_out: Cell::new(0),
            last_trim: Cell::new(Instant::now()),
        }
    }
}

/// Returns the free pages of every malloc arena to the system (glibc keeps freed memory of
/// its arenas mapped; the workers' arenas hold a backlog's batch tensors, the receiver's the
/// freed frame buffers, and each worker's the slack of its warm-up).
pub(crate) fn release_free_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: malloc_trim only walks glibc's own arenas under their locks.
    unsafe {
        libc::malloc_trim(0);
    }
}

/// A fresh (not yet pooled) frame buffer.
fn new_buffer() -> DepthFrame {
    DepthFrame {
        intrinsics: Intrinsics {
            fx: 1.0,
            fy: 1.0,
            cx: 0.0,
            cy: 0.0,
            width: 0,
            height: 0,
        },
        depth_unit_mm: 1.0,
        pixels: Vec::new(),
    }
}

impl ReceiverThread {
    /// Runs until the stop flag is set, then answers what is still queued in shared memory
    /// (`late`, shutting down) and returns; dropping `self` closes the job queue, which lets
    /// the workers drain and end.
    pub fn run(self) -> Result<(), ServiceError> {
        let result = if self.spin {
            self.spin_loop();
            Ok(())
        } else {
            self.event_loop()
        };
        // Frames that reached the subscriber buffers but were not taken yet still get their
        // one answer.
        let mut drained = 0u64;
        for s in &self.streams {
            while let Ok(Some(sample)) = s.receiver.try_receive() {
                let received_ns = monotonic_ns();
                let header = *sample.user_header();
                drop(sample);
                let arrival = self.arrive(s, &header);
                let mut r = PoseResult::for_frame(&header, received_ns);
                r.set_status(
                    Status::LATE,
                    Reason::SHUTTING_DOWN,
                    "the service is shutting down",
                );
                self.answer(s, arrival, r);
                drained += 1;
            }
        }
        if drained > 0 {
            debug!("answered {drained} frames still queued at shutdown as late");
        }
        result
    }

    fn event_loop(&self) -> Result<(), ServiceError> {
        let waitset = WaitSetBuilder::new()
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<Ipc>()
            .map_err(|e| ServiceError::Transport(format!("create the WaitSet: {e:?}")))?;
        let mut guards = Vec::with_capacity(self.streams.len());
        for s in &self.streams {
            let guard = waitset
                .attach_notification(s.receiver.listener())
                .map_err(|e| ServiceError::Transport(format!("attach to the WaitSet: {e:?}")))?;
            guards.push(guard);
        }
        let mut errors = 0u64;
        while !self.stop.load(Ordering::Relaxed) {
            // Every stream is drained after every wake, whichever listener fired, so the
            // callback only ends the wait.
            if let Err(e) = waitset
                .wait_and_process_once_with_timeout(|_| CallbackProgression::Stop, WAIT_SLICE)
            {
                errors += 1;
                if crate::worth_logging(errors) {
                    warn!("WaitSet wait failed ({errors} times): {e:?}");
                }
                std::thread::sleep(Duration::from_millis(1));
            }
            for s in &self.streams {
                // Notifications first, then samples: a sample sent after the last receive
                // below notifies after this drain, so the next wait wakes for it.
                if let Err(e) = s.receiver.listener().try_wait(|_| {}) {
                    warn!("stream {}: draining notifications failed: {e:?}", s.id);
                }
                self.receive_all(s);
            }
            self.trim_pool();
        }
        drop(guards);
        Ok(())
    }

    fn spin_loop(&self) {
        let mut idle = 0u32;
        while !self.stop.load(Ordering::Relaxed) {
            let mut any = false;
            for s in &self.streams {
                any |= self.receive_all(s) > 0;
            }
            if any {
                idle = 0;
            } else {
                idle = idle.wrapping_add(1);
                if idle % 4096 == 0 {
                    // Keep the listeners' pending notifications from piling up.
                    for s in &self.streams {
                        let _ = s.receiver.listener().try_wait(|_| {});
                    }
                    self.trim_pool();
                }
                std::hint::spin_loop();
            }
        }
    }

    /// The frame's arrival index; counts it and any sequence gap before it.
    fn arrive(&self, s: &Stream, header: &FrameHeader) -> u64 {
        let arrival = s.next_arrival.get();
        s.next_arrival.set(arrival + 1);
        self.counters.frames_in.fetch_add(1, Ordering::Relaxed);
        let counts = &self.counters.streams[s.idx];
        counts.frames_in.fetch_add(1, Ordering::Relaxed);
        if let Some(last) = s.last_sequence.get() {
            if header.sequence > last.saturating_add(1) {
                let lost = header.sequence - last - 1;
                self.counters.frames_gap.fetch_add(lost, Ordering::Relaxed);
                counts.frames_lost.fetch_add(lost, Ordering::Relaxed);
            } else if header.sequence <= last {
                // A lower sequence is a restarted (or a second) producer, not a gap.
                counts.producer_restarts.fetch_add(1, Ordering::Relaxed);
            }
        }
        s.last_sequence.set(Some(header.sequence));
        arrival
    }

    /// A buffer for `pixels` pixels within the frame memory budget, or `None` when even
    /// after freeing spare buffers it would not fit. The stream's share is checked (and
    /// charged) by the caller.
    fn buffer_for(&self, pixels: usize) -> Option<DepthFrame> {
        let mut spare = self.spare.borrow_mut();
        while let Ok(frame) = self.pool.try_recv() {
            spare.push(frame);
        }
        // The smallest buffer that holds the frame, else the largest (grown the least).
        let fits = spare
            .iter()
            .enumerate()
            .filter(|(_, f)| f.pixels.capacity() >= pixels)
            .min_by_key(|(_, f)| f.pixels.capacity())
            .map(|(i, _)| i);
        let pick = fits.or_else(|| {
            spare
                .iter()
                .enumerate()
                .max_by_key(|(_, f)| f.pixels.capacity())
                .map(|(i, _)| i)
        });
        let mut frame = match pick {
            Some(i) => spare.swap_remove(i),
            None => {
                self.pool_use.buffers.set(self.pool_use.buffers.get() + 1);
                new_buffer()
            }
        };
        let bytes = |px: usize| px as u64 * 2;
        let old = frame.pixels.capacity();
        let growth = bytes(pixels.saturating_sub(old));
        // Free spare buffers (largest first) until the growth fits the budget.
        while self.counters.buffer_bytes.load(Ordering::Relaxed) + growth > self.budget_bytes {
            let Some(i) = spare
                .iter()
                .enumerate()
                .max_by_key(|(_, f)| f.pixels.capacity())
                .map(|(i, _)| i)
            else {
                break;
            };
            let freed = spare.swap_remove(i);
            self.counters
                .buffer_bytes
                .fetch_sub(bytes(freed.pixels.capacity()), Ordering::Relaxed);
            self.pool_use.buffers.set(self.pool_use.buffers.get() - 1);
        }
        if self.counters.buffer_bytes.load(Ordering::Relaxed) + growth > self.budget_bytes {
            spare.push(frame);
            return None;
        }
        // Out now: every buffer but the spare ones, this one included.
        let out = self.pool_use.buffers.get().saturating_sub(spare.len());
        if out > self.pool_use.peak_out.get() {
            self.pool_use.peak_out.set(out);
        }
        frame.pixels.clear();
        frame.pixels.reserve_exact(pixels);
        let new = frame.pixels.capacity();
        self.counters
            .buffer_bytes
            .fetch_add(bytes(new.saturating_sub(old)), Ordering::Relaxed);
        Some(frame)
    }

    /// A buffer that did not become a job: uncharged and kept.
    fn keep(&self, s: &Stream, frame: DepthFrame) {
        self.counters.streams[s.idx]
            .bytes_in_flight
            .fetch_sub(frame.pixels.len() as u64 * 2, Ordering::Relaxed);
        self.spare.borrow_mut().push(frame);
    }

    /// Once a period: frees the spare buffers the last period did not need and hands their
    /// pages back to the system.
    fn trim_pool(&self) {
        let now = Instant::now();
        if now.duration_since(self.pool_use.last_trim.get()) < POOL_TRIM_PERIOD {
            return;
        }
        self.pool_use.last_trim.set(now);
        let mut spare = self.spare.borrow_mut();
        while let Ok(frame) = self.pool.try_recv() {
            spare.push(frame);
        }
        let out = self.pool_use.buffers.get().saturating_sub(spare.len());
        let keep = self.pool_use.peak_out.get().max(out) + POOL_HEADROOM;
        let mut freed_bytes = 0u64;
        while self.pool_use.buffers.get() > keep {
            // The smallest go first: the large ones are what the streams send now.
            let Some(i) = spare
                .iter()
                .enumerate()
                .min_by_key(|(_, f)| f.pixels.capacity())
                .map(|(i, _)| i)
            else {
                break;
            };
            let freed = spare.swap_remove(i);
            freed_bytes += freed.pixels.capacity() as u64 * 2;
            self.pool_use.buffers.set(self.pool_use.buffers.get() - 1);
        }
        self.pool_use.peak_out.set(out);
        if freed_bytes > 0 {
            self.counters
                .buffer_bytes
                .fetch_sub(freed_bytes, Ordering::Relaxed);
            drop(spare);
            release_free_memory();
            debug!(
                "frame-buffer pool trimmed by {} KiB to {} buffers",
                freed_bytes >> 10,
                self.pool_use.buffers.get()
            );
        }
    }

    fn answer(&self, s: &Stream, arrival: u64, result: PoseResult) {
        // Blocks only while the publisher is behind; fails only when it is gone.
        let _ = self.answers.send(Answer {
            stream_idx: s.idx,
            arrival,
            result,
        });
    }

    /// Takes every queued frame of one stream; returns how many.
    fn receive_all(&self, s: &Stream) -> usize {
        let mut n = 0;
        loop {
            match s.receiver.try_receive() {
                Ok(Some(sample)) => {
                    self.handle(s, sample);
                    n += 1;
                }
                Ok(None) => return n,
                Err(e) => {
                    let errors = self.counters.receive_errors.fetch_add(1, Ordering::Relaxed) + 1;
                    if crate::worth_logging(errors) {
                        error!("stream {}: receive failed ({errors} times): {e}", s.id);
                    }
                    return n;
                }
            }
        }
    }

    fn handle(&self, s: &Stream, sample: FrameSample) {
        let received_ns = monotonic_ns();
        let header = *sample.user_header();
        let arrival = self.arrive(s, &header);
        let mut text = TextBuf::new();
        let rejected = if header.stream != s.id {
            let _ = write!(
                text,
                "stream {} on the service of stream {}",
                header.stream, s.id
            );
            Some((Status::BAD_FRAME, Reason::STREAM_MISMATCH))
        } else if let Err(why) = header
            .validate_frame(sample.payload())
            .and_then(|()| header.check_capture_time(received_ns))
        {
            let _ = write!(text, "{why}");
            Some((Status::BAD_FRAME, why.reason()))
        } else if self.jobs.is_full() {
            // Only this thread queues jobs, so a queue that is not full now takes the job.
            let _ = write!(
                text,
                "worker queue full ({} frames)",
                self.jobs.capacity().unwrap_or(0)
            );
            Some((Status::LATE, Reason::QUEUE_FULL))
        } else {
            None
        };
        if let Some((status, reason)) = rejected {
            drop(sample);
            let mut r = PoseResult::for_frame(&header, received_ns);
            r.set_status(status, reason, text.as_str());
            self.answer(s, arrival, r);
            return;
        }
        let pixels = sample.payload().len();
        let counts = &self.counters.streams[s.idx];
        let charge = pixels as u64 * 2;
        let in_flight = counts.bytes_in_flight.load(Ordering::Relaxed);
        let frame = if in_flight + charge > self.stream_share_bytes {
            None
        } else {
            self.buffer_for(pixels)
        };
        let Some(mut frame) = frame else {
            drop(sample);
            let n = self.counters.memory_refused.fetch_add(1, Ordering::Relaxed) + 1;
            if crate::worth_logging(n) {
                warn!(
                    "stream {}: a {}x{} frame exceeds the frame memory budget ({n} so far)",
                    s.id, header.width, header.height
                );
            }
            let _ = write!(
                text,
                "frame memory budget: {} MiB in flight on this stream",
                in_flight >> 20
            );
            let mut r = PoseResult::for_frame(&header, received_ns);
            r.set_status(Status::LATE, Reason::MEMORY_BUDGET, text.as_str());
            self.answer(s, arrival, r);
            return;
        };
        counts.bytes_in_flight.fetch_add(charge, Ordering::Relaxed);
        frame.intrinsics = Intrinsics {
            fx: header.fx,
            fy: header.fy,
            cx: header.cx,
            cy: header.cy,
            width: header.width,
            height: header.height,
        };
        frame.depth_unit_mm = f64::from(header.depth_unit_mm);
        frame.pixels.extend_from_slice(sample.payload());
        // Release the shared memory before anything else happens to the frame.
        drop(sample);
        let job = Job {
            stream_idx: s.idx,
            arrival,
            header,
            received_ns,
            frame,
        };
        let sent = self.jobs.try_send(job);
        if let (Ok(()), Some(w)) = (&sent, &self.warm) {
            w.frame_queued(self.jobs.len());
        }
        if let Err(e) = sent {
            let (job, text) = match e {
                TrySendError::Full(job) => (job, "worker queue full"),
                TrySendError::Disconnected(job) => (job, "the workers are gone"),
            };
            let mut r = PoseResult::for_frame(&job.header, job.received_ns);
            r.set_status(Status::LATE, Reason::QUEUE_FULL, text);
            self.keep(s, job.frame);
            self.answer(s, arrival, r);
        }
    }
}
