//! The inference workers: dynamic batching, the latency budget, localization with per-stream
//! tracking, pre-processing, the cascade, and the result.
//!
//! Each worker owns an [`Estimator`], a [`Localizer`], a [`Preprocessor`], one [`Crop`] and a
//! batch image buffer, all sized at start, so a frame costs no allocation of ours. A batch:
//! block for the first job, then take every job queued at that moment, up to `max-batch`,
//! and start (latency first: a lone frame never waits for company, and batches form only
//! while every worker is busy). With a batch window above 0 the worker also waits for more,
//! until `max-batch` or the window, measured from the first job's arrival, has passed. On a
//! stream served newest-first, a job taken together with a newer job of its stream is
//! answered `late` (superseded) at once. Per job, before any work: older than the latency
//! budget → `late`. Then the
//! hand centre: the frame's hint (COM in uvd, or a box), else the stream's last pose
//! (tracking, from a pose at most 250 ms older), else automatic; a tracked centre that finds
//! nothing, or lies more than 100 mm from the last centre, falls back to automatic; nothing
//! found → `no-hand` and the stream's track is dropped. The periodic search for another hand
//! beside the tracked ones runs after the batch is answered, on the searcher thread at idle
//! priority (`Worker::run_searches`), so it adds nothing to a frame's latency. The crops of a
//! batch go through the cascade at once; an error there answers those frames `model-error` and the
//! worker carries on. Nothing on a frame's path panics the worker: panics from libtorch or
//! the geometry are caught and answered too.

use std::fmt::Write;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::atomic::Ordering;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use crossbeam_channel::{Receiver, RecvTimeoutError, Sender};
use kinehand_depth::confidence::depth_agreement;
use kinehand_depth::localize::{
    LocalizeConfig, LocalizeError, Localizer, PixelBox, MAX_SEARCH_POINTS,
};
use kinehand_depth::preprocess::{
    Crop, CubeConfig, CubeFrame, PixelWindow, PreprocessError, Preprocessor,
};
use kinehand_depth::DepthFrame;
use kinehand_estimator::{Estimate, Estimator, EstimatorError, INPUT_LEN, INPUT_PX};
use kinehand_proto::{
    mean_joint_distance, monotonic_ns, GroundTruth, HandPose, Handedness, HandednessSource, Hint,
    PoseResult, Reason, Status, NUM_JOINTS,
};
use nalgebra::Vector3;
use tracing::{error, warn};

use crate::hands::{FoundHand, HandTrack, StreamHands, MAX_HANDS, SAME_HAND_MM};
use crate::publisher::Answer;
use crate::receiver::Job;
use crate::shape_lock::ShapeLocks;
use crate::{Counters, TextBuf};
use kinehand_hand::fkine::HandModel;
use kinehand_hand::ik::{Fitter, Workspace};
use std::cell::RefCell;

/// How a worker applies the shape lock-in (docs/DESIGN.md §5, "Shape lock-in").
pub(crate) struct LockIn {
    pub locks: ShapeLocks,
    /// Least confidence of a frame that counts toward a lock.
    pub min_confidence: f32,
    pub model: HandModel,
    /// With `lock-shape-refine = "ik"`: the fitters and this worker's scratch space.
    pub ik: Option<IkRefine>,
}

/// The IK re-posing of the lock-in: fitters made once for the service (they only borrow the
/// hand model and the 21-joint map) and this worker's scratch space.
pub(crate) struct IkRefine {
    /// A few steps from the stream's last fit.
    pub warm: &'static Fitter<'static>,
    /// A full fit from a rigid start, when there is no recent fit.
    pub cold: &'static Fitter<'static>,
    pub ws: RefCell<Box<Workspace>>,
}

/// A recycled frame buffer whose capacity exceeds this many times its last frame (or 64 Ki
/// pixels) is shrunk to that frame.
pub const RECYCLE_SHRINK_FACTOR: usize = 16;
/// A track older than this (capture to capture) no longer seeds the next frame.
pub const TRACK_MAX_AGE_NS: u64 = 250_000_000;
/// A tracked centre further than this from the last frame's centre means the track was lost
/// (e.g. the last pose's box now holds only the background): automatic localization instead.
pub const TRACK_MAX_JUMP_MM: f64 = 100.0;

/// The hands of all streams, shared by the workers.
pub(crate) type Tracks = Arc<Vec<Mutex<StreamHands>>>;

/// The search for another hand leaves out every pixel connected to a tracked hand through
/// neighbours at most this far apart in depth, mm (`Localizer::automatic_beside`).
const CONNECTED_STEP_MM: f64 = 15.0;
/// A hand found by the search for another may have at most this share of its region beyond
/// twice the hand radius (`Localizer::spread_beyond_hand`).
const MAX_EXTRA_SPREAD: f64 = 0.3;
/// Crops per frame at most: every hand, each run as it is and mirrored.
pub const ENTRIES_PER_FRAME: usize = 2 * MAX_HANDS;

/// How the centre was found.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Source {
    Hint,
    Tracking,
    Automatic,
}

/// One hand of a job in the batch.
#[derive(Debug, Clone, Copy)]
struct HandSlot {
    /// Batch entry of its crop, run as `ran_as` (mirrored for a left hand).
    entry: usize,
    /// While its handedness is estimated: the entry of the mirrored crop (`entry` then runs
    /// as a right hand).
    mirrored: Option<usize>,
    ran_as: Handedness,
    com: Vector3<f64>,
    seeded_by: Option<u32>,
    /// Found by the search for another hand beside tracked ones.
    extra: bool,
    given: Option<(Handedness, HandednessSource)>,
}

/// What a job got before inference.
struct Pending {
    stream_idx: usize,
    arrival: u64,
    result: PoseResult,
    /// The frame's ground truth (validated by the receiver), for the result's error.
    ground_truth: GroundTruth,
    hands: [Option<HandSlot>; MAX_HANDS],
    max_hands: usize,
}

/// Searches queued for the searcher thread at most; one more finds the queue full and is
/// dropped (the stream searches again an interval later). Each holds its frame's buffer.
pub(crate) const SEARCH_QUEUE: usize = 4;

/// The searcher's largest batch: a found hand's crop, run both ways while its side is
/// estimated.
pub(crate) const SEARCH_BATCH: usize = 2;

/// Nice value of the searcher thread where `SCHED_IDLE` is refused ([`lowest_priority`]).
const SEARCH_NICE: i32 = 19;

/// A frame whose search for another hand runs once the batch is answered: the tracked hands'
/// answer does not wait for it, and a hand it finds is tracked from the next frame on.
pub(crate) struct Deferred {
    job: Job,
    /// The tracks that seeded the frame's crops (their last poses are masked out).
    seeds: [Option<HandTrack>; MAX_HANDS],
    /// The hands the frame found (their centres, and the tracks that seeded them).
    hands: [Option<HandSlot>; MAX_HANDS],
    max_hands: usize,
    cfg_side: Option<Handedness>,
}

/// A hand the searcher found, on its way to a worker, which makes it a track
/// ([`Worker::track_found`]): the searcher, preempted at any moment, never holds a lock that
/// a worker waits on.
pub(crate) struct FoundBeside {
    stream_idx: usize,
    arrival: u64,
    capture_ns: u64,
    hand: FoundHand,
    max_hands: usize,
    /// The tracks that cannot take it: those the frame's own hands went to.
    claimed: [u32; MAX_HANDS],
}

/// Everything one worker thread needs.
pub(crate) struct Worker {
    pub id: usize,
    pub estimator: Estimator,
    pub jobs: Receiver<Job>,
    /// Where this worker's deferred searches go: the searcher thread (`None`: run here, once
    /// the batch is answered; the searcher itself has none).
    pub searches: Option<Sender<Deferred>>,
    /// The searcher's hands for the workers to track (`Some` on the searcher only); every
    /// batch first takes what has come.
    pub found_tx: Option<Sender<FoundBeside>>,
    pub found_rx: Receiver<FoundBeside>,
    pub pool: Sender<DepthFrame>,
    pub answers: Sender<Answer>,
    pub tracks: Tracks,
    /// Per stream index: hands tracked at most.
    pub max_hands: Vec<usize>,
    /// Per stream index: the side the configuration declares.
    pub sides: Vec<Option<Handedness>>,
    /// How often a stream with room for another hand looks for one, ns.
    pub detect_interval_ns: u64,
    pub counters: Arc<Counters>,
    pub max_batch: usize,
    pub batch_window_ns: u64,
    /// Per stream index: served newest-first.
    pub newest_first: Vec<bool>,
    pub budget_ns: u64,
    pub budget_ms: f64,
    pub torch_threads: usize,
    /// Nice value of this thread (0: unchanged).
    pub nice: i32,
    /// Pin this thread to the `id`-th CPU the process may run on.
    pub pin: bool,
    /// Poll the queue this long before sleeping on it, ns.
    pub spin_ns: u64,
    /// A tracked frame is pre-processed within the last pose's box grown by this, mm (0: the
    /// whole image of the cube).
    pub track_margin_mm: f64,
    /// Shape lock-in, when configured.
    pub lock_in: Option<LockIn>,
    /// Injected faults (tests only; none by default).
    pub faults: crate::fault::Faults,
    /// Told once this worker has warmed up (the service is ready when every worker is).
    pub warmed: crossbeam_channel::Sender<()>,
}

/// The worker's buffers, sized once.
struct Buffers {
    localizer: Localizer,
    preprocessor: Preprocessor,
    crop: Crop,
    batch: Vec<Job>,
    images: Vec<f32>,
    frames: Vec<CubeFrame>,
    estimates: Vec<Estimate>,
    pending: Vec<Pending>,
    /// Pixels of other hands taken out of the frame while a hand's crop is made.
    hidden: Vec<(u32, u16)>,
    /// Per stream index: the newest arrival in the batch being prepared (newest-first
    /// streams).
    newest: Vec<Option<u64>>,
    /// Failed batches and panics so far (logged by [`crate::worth_logging`]).
    failures: u64,
    /// The entries the handedness classifier scores (the plain crops of hands whose side is
    /// estimated), and per batch entry its logit (NaN: not scored).
    side_entries: Vec<usize>,
    side_logits: Vec<f32>,
    /// Frames of this batch whose search for another hand runs after their answer.
    deferred: Vec<Deferred>,
}

impl Buffers {
    fn log_this_failure(&mut self) -> bool {
        self.failures += 1;
        crate::worth_logging(self.failures)
    }
}

impl Worker {
    /// Runs until the job queue is closed and empty.
    pub fn run(mut self) {
        // libtorch keeps the intra-op thread count per thread under OpenMP: set it here too.
        tch::set_num_threads(self.torch_threads as i32);
        self.place_thread();
        // Warmed up on this thread: its malloc arena is where its batches will live.
        if let Err(e) = crate::warm_up(&mut self.estimator, self.max_batch, true) {
            warn!("worker {}: warm-up failed: {e}", self.id);
        }
        crate::receiver::release_free_memory();
        let _ = self.warmed.send(());
        let mut b = self.buffers(self.max_batch);
        while self.collect(&mut b.batch) {
            self.process(&mut b);
        }
    }

    /// The searcher thread, at the lowest priority ([`lowest_priority`]): runs the deferred
    /// searches the workers hand over until every worker is gone.
    pub fn run_searches(mut self, searches: Receiver<Deferred>) {
        tch::set_num_threads(self.torch_threads as i32);
        lowest_priority();
        if let Err(e) = crate::warm_up(&mut self.estimator, SEARCH_BATCH, false) {
            warn!("searcher: warm-up failed: {e}");
        }
        let mut b = self.buffers(1);
        for d in searches.iter() {
            b.deferred.push(d);
            self.search_after(&mut b);
        }
    }

    /// The buffers for batches of up to `max_batch` frames.
    fn buffers(&self, max_batch: usize) -> Buffers {
        let cube = CubeConfig::default();
        Buffers {
            localizer: Localizer::new(LocalizeConfig::default()),
            preprocessor: Preprocessor::new(cube),
            crop: Crop::new(cube),
            batch: Vec::with_capacity(max_batch),
            images: vec![0.0; max_batch * ENTRIES_PER_FRAME * INPUT_LEN],
            frames: Vec::with_capacity(max_batch * ENTRIES_PER_FRAME),
            estimates: vec![Estimate::default(); max_batch * ENTRIES_PER_FRAME],
            pending: Vec::with_capacity(max_batch),
            hidden: Vec::new(),
            newest: vec![None; self.newest_first.len()],
            failures: 0,
            side_entries: Vec::with_capacity(max_batch * MAX_HANDS),
            side_logits: vec![f32::NAN; max_batch * ENTRIES_PER_FRAME],
            deferred: Vec::with_capacity(max_batch),
        }
    }

    /// The thread's nice value and CPU, as configured; failures are logged, not fatal.
    fn place_thread(&self) {
        let tid = rustix::thread::gettid();
        if self.nice != 0 {
            if let Err(e) = rustix::process::setpriority_process(Some(tid), self.nice) {
                warn!("worker {}: cannot set nice {}: {e}", self.id, self.nice);
            }
        }
        if self.pin {
            let pin = || -> rustix::io::Result<usize> {
                let allowed = rustix::thread::sched_getaffinity(None)?;
                let cpus: Vec<usize> = (0..rustix::thread::CpuSet::MAX_CPU)
                    .filter(|&c| allowed.is_set(c))
                    .collect();
                let cpu = cpus[self.id % cpus.len().max(1)];
                let mut set = rustix::thread::CpuSet::new();
                set.set(cpu);
                rustix::thread::sched_setaffinity(Some(tid), &set)?;
                Ok(cpu)
            };
            match pin() {
                Ok(cpu) => tracing::debug!("worker {} pinned to CPU {cpu}", self.id),
                Err(e) => warn!("worker {}: cannot pin to a CPU: {e}", self.id),
            }
        }
    }

    /// Blocks for the first job, then takes what else is queued now, up to `max-batch`; with
    /// a batch window, waits for more until the batch is full or the window since the first
    /// job's arrival has passed. `false` when the queue is closed and empty.
    fn collect(&self, batch: &mut Vec<Job>) -> bool {
        batch.clear();
        let Some(first) = self.first_job() else {
            return false;
        };
        let window_end = first.received_ns.saturating_add(self.batch_window_ns);
        // Waiting must not push the first job over its budget either.
        let budget_end = first.header.capture_ns.saturating_add(self.budget_ns);
        let end = window_end.min(budget_end);
        batch.push(first);
        while batch.len() < self.max_batch {
            if let Ok(job) = self.jobs.try_recv() {
                batch.push(job);
                continue;
            }
            if self.batch_window_ns == 0 {
                break;
            }
            let left = end.saturating_sub(monotonic_ns());
            if left == 0 {
                break;
            }
            match self.jobs.recv_timeout(Duration::from_nanos(left)) {
                Ok(job) => batch.push(job),
                Err(RecvTimeoutError::Timeout) | Err(RecvTimeoutError::Disconnected) => break,
            }
        }
        true
    }

    /// The next job: polled for up to `spin_ns`, then waited for. `None` once the queue is
    /// closed and empty.
    fn first_job(&self) -> Option<Job> {
        if self.spin_ns > 0 {
            let until = monotonic_ns().saturating_add(self.spin_ns);
            loop {
                match self.jobs.try_recv() {
                    Ok(job) => return Some(job),
                    Err(crossbeam_channel::TryRecvError::Disconnected) => return None,
                    Err(crossbeam_channel::TryRecvError::Empty) => {}
                }
                if monotonic_ns() >= until {
                    break;
                }
                std::hint::spin_loop();
            }
        }
        self.jobs.recv().ok()
    }

    fn answer(&self, stream_idx: usize, arrival: u64, result: PoseResult) {
        let _ = self.answers.send(Answer {
            stream_idx,
            arrival,
            result,
        });
    }

    /// Done with a frame: uncharges the stream's share of the frame memory budget and hands
    /// the buffer back (trimmed when far larger than its frame; dropped, and uncounted, when
    /// the pool is full).
    fn recycle(&self, stream_idx: usize, mut frame: DepthFrame) {
        let bytes = |px: usize| px as u64 * 2;
        if let Some(counts) = self.counters.streams.get(stream_idx) {
            counts
                .bytes_in_flight
                .fetch_sub(bytes(frame.pixels.len()), Ordering::Relaxed);
        }
        let before = frame.pixels.capacity();
        trim(&mut frame.pixels);
        let mut freed = before - frame.pixels.capacity();
        if let Err(e) = self.pool.try_send(frame) {
            freed += e.into_inner().pixels.capacity();
        }
        if freed > 0 {
            self.counters
                .buffer_bytes
                .fetch_sub(bytes(freed), Ordering::Relaxed);
        }
    }

    fn hands(&self, stream_idx: usize) -> Option<std::sync::MutexGuard<'_, StreamHands>> {
        let slot = self.tracks.get(stream_idx)?;
        Some(slot.lock().unwrap_or_else(|p| p.into_inner()))
    }

    fn process(&mut self, b: &mut Buffers) {
        while let Ok(f) = self.found_rx.try_recv() {
            self.track_found(f);
        }
        b.frames.clear();
        b.pending.clear();
        b.newest.fill(None);
        for job in &b.batch {
            if self.newest_first.get(job.stream_idx) == Some(&true) {
                let n = &mut b.newest[job.stream_idx];
                *n = Some(n.map_or(job.arrival, |a| a.max(job.arrival)));
            }
        }
        let mut jobs = std::mem::take(&mut b.batch);
        for job in jobs.drain(..) {
            self.prepare(b, job);
        }
        b.batch = jobs; // keep the capacity
        if b.pending.is_empty() {
            return;
        }
        let n = b.frames.len();
        let t0 = monotonic_ns();
        let run = catch_unwind(AssertUnwindSafe(|| {
            self.estimator
                .estimate(&b.images[..n * INPUT_LEN], &b.frames, &mut b.estimates[..n])
        }));
        let inference_ns = monotonic_ns().saturating_sub(t0);
        self.counters.batches.fetch_add(1, Ordering::Relaxed);
        let failure: Option<(Reason, TextBuf)> = match run {
            Ok(Ok(())) => None,
            Ok(Err(e)) => {
                let reason = match &e {
                    EstimatorError::NonFinite { .. } => Reason::NON_FINITE_OUTPUT,
                    _ => Reason::INFERENCE_FAILED,
                };
                let mut text = TextBuf::new();
                let _ = write!(text, "{e}");
                if b.log_this_failure() {
                    warn!(
                        "worker {}: a batch of {n} failed (failure {}): {}",
                        self.id,
                        b.failures,
                        crate::config::one_line(&e.to_string())
                    );
                }
                Some((reason, text))
            }
            Err(_) => {
                if b.log_this_failure() {
                    error!(
                        "worker {}: the cascade panicked on a batch of {n} (failure {})",
                        self.id, b.failures
                    );
                }
                let mut text = TextBuf::new();
                let _ = write!(text, "the cascade panicked");
                Some((Reason::INFERENCE_FAILED, text))
            }
        };
        // The classifier's time counts as inference (it runs on the cascade's estimates).
        let t_side = monotonic_ns();
        self.classify_sides(b, n, failure.is_none());
        let inference_ns = inference_ns + monotonic_ns().saturating_sub(t_side);
        let mut pending = std::mem::take(&mut b.pending);
        for p in pending.drain(..) {
            let t1 = monotonic_ns();
            let (stream_idx, arrival, sequence) = (p.stream_idx, p.arrival, p.result.sequence);
            let mut fallback = p.result;
            // Result assembly runs outside the cascade's guard: a panic here must still give
            // the frame its one answer.
            let batch = (
                &b.estimates[..n],
                &b.frames[..],
                &b.images[..n * INPUT_LEN],
                &b.side_logits[..n],
            );
            let assembled = catch_unwind(AssertUnwindSafe(|| {
                self.assemble(p, batch, n, inference_ns, failure.as_ref(), t1)
            }));
            match assembled {
                Ok(r) => self.answer(stream_idx, arrival, r),
                Err(_) => {
                    if b.log_this_failure() {
                        error!(
                            "worker {}: assembling the result of stream index {stream_idx} \
                             sequence {sequence} panicked (failure {})",
                            self.id, b.failures
                        );
                    }
                    fallback.batch_size = n as u32;
                    fallback.timings.inference_ns = inference_ns;
                    fallback.set_status(
                        Status::MODEL_ERROR,
                        Reason::INFERENCE_FAILED,
                        "result assembly panicked",
                    );
                    fallback.timings.postprocess_ns = monotonic_ns().saturating_sub(t1);
                    self.answer(stream_idx, arrival, fallback);
                }
            }
        }
        b.pending = pending;
        self.hand_over_searches(b);
    }

    /// This batch's deferred searches go to the searcher thread; one that finds its queue full
    /// is dropped (its frame recycled); without a searcher they run here.
    fn hand_over_searches(&mut self, b: &mut Buffers) {
        if let Some(searches) = &self.searches {
            let mut deferred = std::mem::take(&mut b.deferred);
            for d in deferred.drain(..) {
                match searches.try_send(d) {
                    Ok(()) => {}
                    Err(crossbeam_channel::TrySendError::Full(d)) => {
                        self.counters
                            .searches_skipped
                            .fetch_add(1, Ordering::Relaxed);
                        self.recycle(d.job.stream_idx, d.job.frame);
                    }
                    // The searcher ended (it panicked): the search runs here.
                    Err(crossbeam_channel::TrySendError::Disconnected(d)) => b.deferred.push(d),
                }
            }
            if b.deferred.is_empty() {
                b.deferred = deferred; // keep the capacity
            }
        }
        if !b.deferred.is_empty() {
            self.search_after(b);
        }
    }

    /// Scores the plain crop of every hand whose side is being estimated with the model's
    /// handedness classifier, into `b.side_logits` (NaN for the other entries, and for all of
    /// them when the batch failed (`ran` false), the model has no classifier or it fails: the
    /// depth agreement votes then).
    fn classify_sides(&mut self, b: &mut Buffers, n: usize, ran: bool) {
        b.side_logits[..n].fill(f32::NAN);
        if !ran || !self.estimator.has_handedness() {
            return;
        }
        b.side_entries.clear();
        for p in &b.pending {
            for slot in p.hands.iter().flatten() {
                if slot.mirrored.is_some() {
                    b.side_entries.push(slot.entry);
                }
            }
        }
        self.score_sides(b, n);
    }

    /// Scores `b.side_entries` with the handedness classifier into `b.side_logits` (left NaN,
    /// all `n`, when it fails: logged).
    fn score_sides(&mut self, b: &mut Buffers, n: usize) {
        if b.side_entries.is_empty() {
            return;
        }
        let (images, estimates) = (&b.images[..n * INPUT_LEN], &b.estimates[..n]);
        let run = catch_unwind(AssertUnwindSafe(|| {
            self.estimator
                .handedness(images, estimates, &b.side_entries)
                .map(|logits| {
                    for (&e, &z) in b.side_entries.iter().zip(logits) {
                        b.side_logits[e] = z;
                    }
                })
        }));
        let text = match run {
            Ok(Ok(())) => return,
            Ok(Err(e)) => e.to_string(),
            Err(_) => "panicked".to_string(),
        };
        b.side_logits[..n].fill(f32::NAN);
        if b.log_this_failure() {
            warn!(
                "worker {}: the handedness classifier failed (failure {}), the depth \
                 agreement votes instead: {}",
                self.id,
                b.failures,
                crate::config::one_line(&text)
            );
        }
    }

    /// The result of one frame of a batch that ran (or failed with `failure`): its hands
    /// matched to the stream's tracks (ids, handedness), each re-posed by the lock-in when it
    /// has one, mirrored back when left, in the order of their ids.
    #[allow(clippy::too_many_arguments)]
    fn assemble(
        &self,
        p: Pending,
        batch: BatchView,
        n: usize,
        inference_ns: u64,
        failure: Option<&(Reason, TextBuf)>,
        t1: u64,
    ) -> PoseResult {
        let mut r = p.result;
        r.batch_size = n as u32;
        r.timings.inference_ns = inference_ns;
        if let Some((reason, text)) = failure {
            r.set_status(Status::MODEL_ERROR, *reason, text.as_str());
            r.timings.postprocess_ns = monotonic_ns().saturating_sub(t1);
            return r;
        }
        self.faults.after_inference(r.sequence);
        let (estimates, frames, images, _) = batch;
        let image = |e: usize| &images[e * INPUT_LEN..(e + 1) * INPUT_LEN];
        // Per hand: the run kept (the better fit of the two while estimating the side).
        let mut found: [Option<FoundHand>; MAX_HANDS] = [None; MAX_HANDS];
        let mut entries = [0usize; MAX_HANDS];
        let mut non_finite = false;
        let mut count = 0;
        for slot in p.hands.iter().flatten() {
            let Some((entry, hand)) = found_hand(slot, batch) else {
                non_finite = true;
                continue;
            };
            found[count] = Some(hand);
            entries[count] = entry;
            count += 1;
        }
        if count == 0 {
            let (reason, text) = if non_finite {
                (Reason::NON_FINITE_OUTPUT, "non-finite joints")
            } else {
                (
                    Reason::INFERENCE_FAILED,
                    "no hand came back from the cascade",
                )
            };
            r.set_status(Status::MODEL_ERROR, reason, text);
            r.timings.postprocess_ns = monotonic_ns().saturating_sub(t1);
            return r;
        }
        let found_list: [FoundHand; MAX_HANDS] =
            std::array::from_fn(|k| found[k].unwrap_or(found[0].expect("count > 0")));
        let mut assigned = [None; MAX_HANDS];
        if let Some(mut hands) = self.hands(p.stream_idx) {
            hands.assign(
                p.arrival,
                r.capture_ns,
                &found_list[..count],
                p.max_hands,
                &mut assigned,
                &[],
            );
        }
        let mut poses = [HandPose::default(); MAX_HANDS];
        let mut kept = 0;
        for k in 0..count {
            let (Some(f), Some(a)) = (found[k], assigned[k]) else {
                continue;
            };
            let e = &estimates[entries[k]];
            let hp = &mut poses[kept];
            for (dst, src) in hp.joints.iter_mut().zip(&e.joints_camera_mm) {
                *dst = [src.x as f32, src.y as f32, src.z as f32];
            }
            if let Some(params) = &e.params_camera {
                for (dst, &src) in hp.params.iter_mut().zip(params.0.iter()) {
                    *dst = src as f32;
                }
                hp.has_params = 1;
            }
            hp.t = [e.t_mm.x as f32, e.t_mm.y as f32, e.t_mm.z as f32];
            hp.alpha_z = e.alpha_z_rad as f32;
            hp.scale = e.scale as f32;
            hp.com = [f.com.x as f32, f.com.y as f32, f.com.z as f32];
            hp.confidence = f.confidence;
            hp.has_pose = 1;
            if let (Some(lock), Some(params)) = (&self.lock_in, &e.params_camera) {
                let crop = (&frames[entries[k]], image(entries[k]));
                let key = p.stream_idx * MAX_HANDS + a.lock_slot;
                self.apply_lock_in(
                    lock,
                    key,
                    a.new_lock,
                    r.capture_ns,
                    params,
                    &e.joints_camera_mm,
                    crop,
                    hp,
                );
            }
            if f.ran_as == Handedness::LEFT {
                for j in hp.joints.iter_mut() {
                    j[0] = -j[0];
                }
                hp.t[0] = -hp.t[0];
                hp.alpha_z = -hp.alpha_z;
            }
            hp.hand_id = a.id;
            hp.handedness = a.side;
            hp.handedness_source = a.source;
            hp.handedness_confidence = a.side_confidence;
            kept += 1;
        }
        if kept == 0 {
            // Every hand was a duplicate or below the bar for a new hand: cannot happen for the
            // first hand of a frame, kept as a clear answer all the same.
            r.set_status(Status::NO_HAND, Reason::TOO_FEW_POINTS, "no hand kept");
            r.timings.postprocess_ns = monotonic_ns().saturating_sub(t1);
            return r;
        }
        let poses = &mut poses[..kept];
        poses.sort_by_key(|h| h.hand_id);
        if let Some(truth) = p.ground_truth.get() {
            let side = p.ground_truth.handedness;
            let error = |h: &HandPose| mean_joint_distance(&h.joints, truth);
            let target = poses
                .iter()
                .position(|h| side != Handedness::UNKNOWN && h.handedness == side)
                .unwrap_or_else(|| {
                    (0..poses.len())
                        .min_by(|&a, &b| error(&poses[a]).total_cmp(&error(&poses[b])))
                        .unwrap_or(0)
                });
            poses[target].gt_error_mm = error(&poses[target]);
            poses[target].has_gt_error = 1;
        }
        let first = poses[0];
        r.joints = first.joints;
        r.params = first.params;
        r.has_params = first.has_params;
        r.t = first.t;
        r.alpha_z = first.alpha_z;
        r.scale = first.scale;
        r.com = first.com;
        r.confidence = first.confidence;
        r.has_gt_error = first.has_gt_error;
        r.gt_error_mm = first.gt_error_mm;
        r.hand_id = first.hand_id;
        r.handedness = first.handedness;
        r.handedness_source = first.handedness_source;
        r.handedness_confidence = first.handedness_confidence;
        r.has_pose = 1;
        r.hands = kept as u32;
        if kept > 1 {
            r.second = poses[1];
        }
        r.set_status(Status::OK, Reason::NONE, "");
        r.timings.postprocess_ns = monotonic_ns().saturating_sub(t1);
        r
    }

    /// Re-poses the hand `hp` (the model's side: a left hand still mirrored) with the locked
    /// shape of lock slot `key`, if the hand has one (else counts the frame toward it; a
    /// `new_lock` starts the slot again for a new hand). `fkine`: the frame's regressed pose with the median of the regressed
    /// shapes. `ik`: the median of the shapes measured from the cascade's joints, and the pose
    /// fitted to those joints with it (warm-started from the stream's last fit, else from a
    /// rigid start). Joints, Λ and confidence follow; a fit that fails or gives non-finite
    /// joints leaves the cascade's result.
    #[allow(clippy::too_many_arguments)]
    fn apply_lock_in(
        &self,
        lock: &LockIn,
        key: usize,
        new_lock: bool,
        capture_ns: u64,
        params: &kinehand_hand::params::HandParams,
        cascade_joints: &kinehand_hand::fkine::Joints,
        crop: (&CubeFrame, &[f32]),
        r: &mut HandPose,
    ) {
        let Some(slot) = lock.locks.get(key) else {
            return;
        };
        if new_lock {
            slot.lock().unwrap_or_else(|e| e.into_inner()).restart();
        }
        let frame_shape = match &lock.ik {
            None => params.shape(),
            Some(_) => match kinehand_hand::shape::shape_from_joints(cascade_joints) {
                Ok(m) => m.shape,
                Err(_) => return,
            },
        };
        let (shape, warm) = {
            let mut s = slot.lock().unwrap_or_else(|e| e.into_inner());
            let shape = s.observe(
                capture_ns,
                &frame_shape,
                r.confidence >= lock.min_confidence,
            );
            (shape, s.warm_start(capture_ns))
        };
        let Some(shape) = shape else {
            return;
        };
        let q = match &lock.ik {
            None => {
                let mut q = *params;
                q.set_shape(&shape);
                q
            }
            Some(ik) => {
                let ws = &mut ik.ws.borrow_mut();
                let fitted = match warm {
                    Some(pose) => {
                        let mut q = kinehand_hand::params::HandParams::from_parts(&shape, &pose);
                        ik.warm.refine_pose(&mut q, cascade_joints, ws).map(|_| q)
                    }
                    None => ik.cold.fit_pose(&shape, cascade_joints, None, ws),
                };
                let Ok(q) = fitted else {
                    return;
                };
                slot.lock()
                    .unwrap_or_else(|e| e.into_inner())
                    .set_fit(capture_ns, q.pose());
                q
            }
        };
        let joints = lock.model.fkine(&q);
        if !joints.iter().all(|j| j.iter().all(|v| v.is_finite())) {
            return;
        }
        for (dst, src) in r.joints.iter_mut().zip(&joints) {
            *dst = [src.x as f32, src.y as f32, src.z as f32];
        }
        for (dst, &src) in r.params.iter_mut().zip(q.0.iter()) {
            *dst = src as f32;
        }
        r.confidence = depth_agreement(crop.0, crop.1, &joints);
    }

    /// Budget check, localization and pre-processing of one job: either a pending slot in
    /// the batch or an answer now. The frame buffer goes back to the pool either way.
    fn prepare(&mut self, b: &mut Buffers, mut job: Job) {
        let start = monotonic_ns();
        let mut r = PoseResult::for_frame(&job.header, job.received_ns);
        r.timings.queue_ns = start.saturating_sub(job.received_ns);
        if b.newest[job.stream_idx].is_some_and(|newest| newest > job.arrival) {
            r.set_status(
                Status::LATE,
                Reason::SUPERSEDED,
                "a newer frame of the stream came first",
            );
            self.answer(job.stream_idx, job.arrival, r);
            self.recycle(job.stream_idx, job.frame);
            return;
        }
        let age = start.saturating_sub(job.header.capture_ns);
        if age > self.budget_ns {
            let mut text = TextBuf::new();
            let _ = write!(
                text,
                "age {:.1} ms > budget {} ms",
                age as f64 * 1e-6,
                self.budget_ms
            );
            r.set_status(Status::LATE, Reason::OVER_BUDGET, text.as_str());
            self.answer(job.stream_idx, job.arrival, r);
            self.recycle(job.stream_idx, job.frame);
            return;
        }
        let si = job.stream_idx;
        let max_hands = self.max_hands.get(si).copied().unwrap_or(1);
        let cfg_side = self.sides.get(si).copied().flatten();
        let hinted = !matches!(job.header.hint.get(), Ok(None));
        // The stream's fresh tracks, copied out of the lock.
        let mut seeds: [Option<HandTrack>; MAX_HANDS] = [None; MAX_HANDS];
        let mut last_detect = 0;
        if !hinted {
            if let Some(h) = self.hands(si) {
                let fresh = h.fresh(job.header.capture_ns, TRACK_MAX_AGE_NS);
                for (dst, t) in seeds.iter_mut().zip(fresh.take(max_hands)) {
                    *dst = Some(*t);
                }
                last_detect = h.last_detect_ns;
            }
        }
        let search_due = self.detect_interval_ns == 0
            || job.header.capture_ns >= last_detect.saturating_add(self.detect_interval_ns)
            || job.header.capture_ns < last_detect;
        let first_entry = b.frames.len();
        let margin = self.track_margin_mm;
        let mut search_after = None;
        let outcome = catch_unwind(AssertUnwindSafe(|| {
            find_hands(b, &mut job, &seeds, max_hands, search_due, margin)
        }));
        match outcome {
            Ok(Ok(mut found)) => {
                let counter = match found.source {
                    Source::Hint => &self.counters.by_hint,
                    Source::Tracking => &self.counters.by_tracking,
                    Source::Automatic => &self.counters.by_automatic,
                };
                counter.fetch_add(1, Ordering::Relaxed);
                let count = found.hands.iter().flatten().count();
                let hint_side = (job.header.handedness != Handedness::UNKNOWN)
                    .then_some((job.header.handedness, HandednessSource::HINT));
                for h in found.hands.iter_mut().flatten() {
                    let seed = h
                        .seeded_by
                        .and_then(|id| seeds.iter().flatten().find(|t| t.id == id));
                    h.given = cfg_side
                        .map(|side| (side, HandednessSource::CONFIG))
                        .or(if count == 1 { hint_side } else { None });
                    let side = match (h.given, seed) {
                        (Some((side, _)), _) => Some(side),
                        (None, Some(t)) if !t.estimating() && t.side != Handedness::UNKNOWN => {
                            Some(t.side)
                        }
                        _ => None,
                    };
                    match side {
                        Some(Handedness::LEFT) => {
                            mirror_entry(b, h.entry);
                            h.ran_as = Handedness::LEFT;
                        }
                        Some(_) => h.ran_as = Handedness::RIGHT,
                        None => {
                            h.mirrored = Some(push_mirrored(b, h.entry));
                            h.ran_as = Handedness::RIGHT;
                        }
                    }
                }
                if let Some(h) = found.hands[0] {
                    r.com = [h.com.x as f32, h.com.y as f32, h.com.z as f32];
                }
                r.timings.preprocess_ns = monotonic_ns().saturating_sub(start);
                b.pending.push(Pending {
                    stream_idx: si,
                    arrival: job.arrival,
                    result: r,
                    ground_truth: job.header.ground_truth,
                    hands: found.hands,
                    max_hands,
                });
                if found.search_after {
                    search_after = Some(found.hands);
                }
            }
            Ok(Err((status, reason, text))) => {
                b.frames.truncate(first_entry);
                r.set_status(status, reason, text.as_str());
                r.timings.preprocess_ns = monotonic_ns().saturating_sub(start);
                if status == Status::NO_HAND {
                    if let Some(mut h) = self.hands(si) {
                        h.lost_all(job.arrival);
                    }
                }
                self.answer(si, job.arrival, r);
            }
            Err(_) => {
                b.frames.truncate(first_entry);
                // A bug in the geometry code; its buffers may be inconsistent now.
                if b.log_this_failure() {
                    error!(
                        "worker {}: pre-processing panicked on stream index {} sequence {} \
                         (failure {})",
                        self.id, si, job.header.sequence, b.failures
                    );
                }
                b.localizer = Localizer::new(LocalizeConfig::default());
                b.preprocessor = Preprocessor::new(CubeConfig::default());
                r.set_status(
                    Status::MODEL_ERROR,
                    Reason::INFERENCE_FAILED,
                    "pre-processing panicked",
                );
                self.answer(si, job.arrival, r);
            }
        }
        let Some(hands) = search_after else {
            self.recycle(job.stream_idx, job.frame);
            return;
        };
        // Marked now, so that no other frame of the stream searches meanwhile.
        if let Some(mut h) = self.hands(si) {
            h.detected(job.header.capture_ns);
        }
        b.deferred.push(Deferred {
            job,
            seeds,
            hands,
            max_hands,
            cfg_side,
        });
    }

    /// The deferred searches for another hand of this batch's frames, whose answers are out.
    /// A hand found runs through the cascade (both ways while its side is estimated) and,
    /// agreeing with the depth well enough, becomes a track of its own: the next frame crops
    /// it. A failure is logged and costs only the search.
    fn search_after(&mut self, b: &mut Buffers) {
        let mut deferred = std::mem::take(&mut b.deferred);
        for mut d in deferred.drain(..) {
            let searched = catch_unwind(AssertUnwindSafe(|| self.search_beside(b, &mut d)));
            if searched.is_err() {
                if b.log_this_failure() {
                    error!(
                        "worker {}: the search for another hand panicked on stream index {} \
                         sequence {} (failure {})",
                        self.id, d.job.stream_idx, d.job.header.sequence, b.failures
                    );
                }
                b.localizer = Localizer::new(LocalizeConfig::default());
                b.preprocessor = Preprocessor::new(CubeConfig::default());
            }
            self.recycle(d.job.stream_idx, d.job.frame);
        }
        b.deferred = deferred;
    }

    /// One frame's search for another hand (see [`Self::search_after`]).
    fn search_beside(&mut self, b: &mut Buffers, d: &mut Deferred) {
        self.counters.searches.fetch_add(1, Ordering::Relaxed);
        let mut tracked: [&[Vector3<f64>]; MAX_HANDS] = [&[]; MAX_HANDS];
        let mut n_tracked = 0;
        for t in d.seeds.iter().flatten() {
            tracked[n_tracked] = &t.joints[..];
            n_tracked += 1;
        }
        b.frames.clear();
        let Some(com) = search_extra(b, &mut d.job.frame, &tracked[..n_tracked], &d.hands) else {
            return;
        };
        let mut hand = slot(push_crop(b), com, None, true);
        hand.given = d.cfg_side.map(|side| (side, HandednessSource::CONFIG));
        match hand.given {
            Some((Handedness::LEFT, _)) => {
                mirror_entry(b, hand.entry);
                hand.ran_as = Handedness::LEFT;
            }
            Some(_) => {}
            None => hand.mirrored = Some(push_mirrored(b, hand.entry)),
        }
        let n = b.frames.len();
        let images = &b.images[..n * INPUT_LEN];
        if let Err(e) = self
            .estimator
            .estimate(images, &b.frames, &mut b.estimates[..n])
        {
            if b.log_this_failure() {
                warn!(
                    "worker {}: the cascade failed on a hand found beside the tracked ones \
                     (failure {}): {}",
                    self.id,
                    b.failures,
                    crate::config::one_line(&e.to_string())
                );
            }
            return;
        }
        b.side_logits[..n].fill(f32::NAN);
        b.side_entries.clear();
        if hand.mirrored.is_some() && self.estimator.has_handedness() {
            b.side_entries.push(hand.entry);
            self.score_sides(b, n);
        }
        let batch = (
            &b.estimates[..n],
            &b.frames[..],
            &b.images[..n * INPUT_LEN],
            &b.side_logits[..n],
        );
        let Some((_, found)) = found_hand(&hand, batch) else {
            return;
        };
        let f = FoundBeside {
            stream_idx: d.job.stream_idx,
            arrival: d.job.arrival,
            capture_ns: d.job.header.capture_ns,
            hand: found,
            max_hands: d.max_hands,
            // The tracks the frame's own hands went to (ids start at 1: 0 claims none).
            claimed: d.hands.map(|h| h.and_then(|h| h.seeded_by).unwrap_or(0)),
        };
        match &self.found_tx {
            // Full only while no frame comes to take them: the hand is found again later.
            Some(tx) => drop(tx.try_send(f)),
            None => self.track_found(f),
        }
    }

    /// A hand found beside the tracked ones becomes a track of its own (none of the tracks its
    /// frame's hands went to can take it), unless no room is left; its lock-in starts anew.
    fn track_found(&self, f: FoundBeside) {
        let mut out = [None; MAX_HANDS];
        if let Some(mut h) = self.hands(f.stream_idx) {
            h.assign(
                f.arrival,
                f.capture_ns,
                &[f.hand],
                f.max_hands,
                &mut out,
                &f.claimed,
            );
        }
        let Some(a) = out[0] else {
            return;
        };
        self.counters.searches_found.fetch_add(1, Ordering::Relaxed);
        // A new hand's lock-in starts from nothing (its frames come from the next one on).
        if let (true, Some(lock)) = (a.new_lock, &self.lock_in) {
            if let Some(slot) = lock.locks.get(f.stream_idx * MAX_HANDS + a.lock_slot) {
                slot.lock().unwrap_or_else(|e| e.into_inner()).restart();
            }
        }
    }
}

/// Puts the calling thread under `SCHED_IDLE`, the lowest priority Linux has: a thread of normal
/// priority woken on its core preempts it at once, and a core that runs only it counts as idle
/// when a woken thread is placed (a high nice value does neither: the running thread keeps its
/// slice). Where that fails, nice 19. A thread may always lower its priority, never raise it
/// back unprivileged, hence a thread of its own.
fn lowest_priority() {
    let param = libc::sched_param { sched_priority: 0 };
    // SAFETY: pid 0 is the calling thread; `param` is a valid sched_param for SCHED_IDLE.
    let rc = unsafe { libc::sched_setscheduler(0, libc::SCHED_IDLE, &param) };
    if rc == 0 {
        return;
    }
    let e = std::io::Error::last_os_error();
    let tid = rustix::thread::gettid();
    match rustix::process::setpriority_process(Some(tid), SEARCH_NICE) {
        Ok(()) => warn!("searcher: cannot run as SCHED_IDLE ({e}): at nice {SEARCH_NICE}"),
        Err(n) => warn!("searcher: cannot run as SCHED_IDLE ({e}) nor at nice {SEARCH_NICE} ({n})"),
    }
}

/// Cuts a buffer far larger than the frame it carried (a burst of huge frames is over), so the
/// pool does not keep that memory for good. The factor leaves streams of different sizes that
/// share buffers alone.
fn trim(pixels: &mut Vec<u16>) {
    if pixels.capacity() > RECYCLE_SHRINK_FACTOR * pixels.len().max(1 << 16) {
        pixels.shrink_to(pixels.len());
    }
}

type Refusal = (Status, Reason, TextBuf);

fn localize_refusal(e: &LocalizeError) -> Refusal {
    let mut text = TextBuf::new();
    let _ = write!(text, "{e}");
    match e {
        LocalizeError::EmptyFrame | LocalizeError::BeyondRange { .. } => {
            (Status::NO_HAND, Reason::NOTHING_IN_RANGE, text)
        }
        // The receiver rejects empty frames first; kept for a caller that does not.
        LocalizeError::ZeroSize { .. } => (Status::BAD_FRAME, Reason::ZERO_SIZE, text),
        _ => (Status::NO_HAND, Reason::TOO_FEW_POINTS, text),
    }
}

fn preprocess_refusal(e: &PreprocessError) -> Refusal {
    let mut text = TextBuf::new();
    let _ = write!(text, "{e}");
    match e {
        PreprocessError::FrameSize { .. } => (Status::BAD_FRAME, Reason::LENGTH_MISMATCH, text),
        PreprocessError::ZeroSize { .. } => (Status::BAD_FRAME, Reason::ZERO_SIZE, text),
        _ => (Status::NO_HAND, Reason::TOO_FEW_POINTS, text),
    }
}

/// The hands a frame's crops were made for.
struct FoundCrops {
    hands: [Option<HandSlot>; MAX_HANDS],
    /// How the first hand's centre was found.
    source: Source,
    /// The frame is to look for another hand once it is answered.
    search_after: bool,
}

/// A slot for the crop just pushed at `entry` (as a right hand until the sides are known).
fn slot(entry: usize, com: Vector3<f64>, seeded_by: Option<u32>, extra: bool) -> HandSlot {
    HandSlot {
        entry,
        mirrored: None,
        ran_as: Handedness::RIGHT,
        com,
        seeded_by,
        extra,
        given: None,
    }
}

/// The hands' centres and crops, each pushed as a batch entry: the hint's hand; else every
/// fresh track's hand (a crop around its last pose), and when `search_due` and there is room,
/// another hand found automatically with the tracked ones masked out; else one hand found
/// automatically.
fn find_hands(
    b: &mut Buffers,
    job: &mut Job,
    seeds: &[Option<HandTrack>; MAX_HANDS],
    max_hands: usize,
    search_due: bool,
    track_margin_mm: f64,
) -> Result<FoundCrops, Refusal> {
    let header = job.header;
    let frame = &mut job.frame;
    let mut hands = [None; MAX_HANDS];
    // The hint was validated by the receiver; an unknown kind cannot reach here.
    let hinted = match header.hint.get() {
        Ok(Some(Hint::ComUvd { u, v, depth_mm })) => Some(Localizer::centre_from_uvd(
            frame,
            &Vector3::new(f64::from(u), f64::from(v), f64::from(depth_mm)),
        )),
        Ok(Some(Hint::Box { u0, v0, u1, v1 })) => Some(b.localizer.centre_from_box(
            frame,
            &PixelBox {
                u0: f64::from(u0),
                v0: f64::from(v0),
                u1: f64::from(u1),
                v1: f64::from(v1),
            },
        )),
        _ => None,
    };
    // One hand at a centre found without a track: the hint's, or the automatic one.
    let single = |b: &mut Buffers,
                  frame: &DepthFrame,
                  centre: Result<Vector3<f64>, LocalizeError>,
                  source: Source|
     -> Result<FoundCrops, Refusal> {
        let com = centre.map_err(|e| localize_refusal(&e))?;
        b.preprocessor
            .run(frame, &com, &mut b.crop)
            .map_err(|e| preprocess_refusal(&e))?;
        let mut hands = [None; MAX_HANDS];
        hands[0] = Some(slot(push_crop(b), com, None, false));
        Ok(FoundCrops {
            hands,
            source,
            search_after: false,
        })
    };
    if let Some(centre) = hinted {
        return single(b, frame, centre, Source::Hint);
    }
    let mut n = 0;
    let n_seeds = seeds.iter().flatten().count();
    for (k, t) in seeds.iter().enumerate() {
        let Some(t) = t else {
            continue;
        };
        // With two hands, each crop is made without the other hand's pixels (its connected
        // region, unless the two touch): a hand in front of the other, bigger in the crop,
        // would otherwise draw the cascade and the track onto itself.
        let mut others: [&[Vector3<f64>]; MAX_HANDS] = [&[]; MAX_HANDS];
        let mut m = 0;
        for (j, o) in seeds.iter().enumerate() {
            if let (true, Some(o)) = (j != k, o) {
                others[m] = &o.joints[..];
                m += 1;
            }
        }
        // A frame larger than the search's grid is marked on every few pixels: its hands are
        // cropped as they are (and the mark is not made).
        let hide = n_seeds > 1
            && frame.pixels.len() <= MAX_SEARCH_POINTS
            && b.localizer
                .mark_connected(frame, &others[..m], CONNECTED_STEP_MM)
                .is_ok()
            && !b.localizer.marked_reaches(frame, &t.joints);
        if hide {
            hide_marked(frame, &b.localizer, &mut b.hidden);
        }
        let made = crop_tracked(b, frame, t, &hands[..n], track_margin_mm);
        if hide {
            restore_hidden(frame, &mut b.hidden);
        }
        if let Some(com) = made {
            hands[n] = Some(slot(push_crop(b), com, Some(t.id), false));
            n += 1;
        }
    }
    if n == 0 {
        let centre = b.localizer.automatic(frame);
        return single(b, frame, centre, Source::Automatic);
    }
    // Another hand is searched for on frames of at most the search's size (its crop hides
    // the tracked hands' pixels, a list that could grow as large as the frame), once the
    // frame is answered (`Worker::search_after`).
    let search_after = n < max_hands && search_due && frame.pixels.len() <= MAX_SEARCH_POINTS;
    Ok(FoundCrops {
        hands,
        source: Source::Tracking,
        search_after,
    })
}

/// The search for another hand beside the tracked ones (`tracked`: their last poses): a
/// centre at least [`SAME_HAND_MM`] from each of the frame's hands (`found`) whose region is
/// hand-sized, with its crop (made without the tracked hands' pixels) in the worker's crop.
fn search_extra(
    b: &mut Buffers,
    frame: &mut DepthFrame,
    tracked: &[&[Vector3<f64>]],
    found: &[Option<HandSlot>],
) -> Option<Vector3<f64>> {
    let com = b
        .localizer
        .automatic_beside(frame, tracked, CONNECTED_STEP_MM)
        .ok()?;
    let apart = found
        .iter()
        .flatten()
        .all(|h| (h.com - com).norm() >= SAME_HAND_MM);
    // A region that spreads far beyond a hand is a wall or a body, not another hand.
    if !apart || b.localizer.spread_beyond_hand(frame, &com) > MAX_EXTRA_SPREAD {
        return None;
    }
    // Its crop without the tracked hands: the region the search left out, marked again on
    // every pixel (the search marked every second one).
    b.localizer
        .mark_connected(frame, tracked, CONNECTED_STEP_MM)
        .ok()?;
    hide_marked(frame, &b.localizer, &mut b.hidden);
    let made = b.preprocessor.run(frame, &com, &mut b.crop).is_ok();
    restore_hidden(frame, &mut b.hidden);
    made.then_some(com)
}

/// A batch that ran: per entry its estimate, crop geometry and handedness logit (NaN: not
/// scored), and the crops' images.
type BatchView<'a> = (&'a [Estimate], &'a [CubeFrame], &'a [f32], &'a [f32]);

/// A hand's run kept, with its entry: while its side is estimated, the side the classifier's
/// logit votes for (else the depth agreement's margin); `None` when no run of it came back
/// with finite joints.
fn found_hand(
    slot: &HandSlot,
    (estimates, frames, images, side_logits): BatchView,
) -> Option<(usize, FoundHand)> {
    let image = |e: usize| &images[e * INPUT_LEN..(e + 1) * INPUT_LEN];
    let finite = |e: usize| {
        estimates[e]
            .joints_camera_mm
            .iter()
            .all(|j| j.iter().all(|v| (*v as f32).is_finite()))
    };
    let agreement =
        |e: usize| depth_agreement(&frames[e], image(e), &estimates[e].joints_camera_mm);
    let plain = finite(slot.entry).then(|| (slot.entry, agreement(slot.entry)));
    let mirrored = slot
        .mirrored
        .and_then(|m| finite(m).then(|| (m, agreement(m))));
    let (entry, confidence, ran_as, vote) = match (plain, mirrored) {
        (Some((e, c)), None) => (e, c, slot.ran_as, None),
        (None, Some((m, c))) => (m, c, Handedness::LEFT, Some(-c)),
        (Some((e, c)), Some((m, cm))) => {
            // The classifier's logit when the model has one, else the depth agreement's
            // margin (right about three frames in four, DESIGN.md §5).
            let logit = side_logits.get(e).copied().filter(|z| z.is_finite());
            let vote = logit.unwrap_or(c - cm);
            if vote < 0.0 {
                (m, cm, Handedness::LEFT, Some(vote))
            } else {
                (e, c, Handedness::RIGHT, Some(vote))
            }
        }
        (None, None) => return None,
    };
    let mut joints = estimates[entry].joints_camera_mm;
    if ran_as == Handedness::LEFT {
        mirror_x(&mut joints);
    }
    let hand = FoundHand {
        com: slot.com,
        joints,
        confidence,
        seeded_by: slot.seeded_by,
        extra: slot.extra,
        given: slot.given,
        vote,
        ran_as,
    };
    Some((entry, hand))
}

/// The centre and crop of a tracked hand around its last pose, into the worker's crop; `None`
/// when it is lost (the hand left the last pose's box, or the box now finds something else
/// more than [`TRACK_MAX_JUMP_MM`] away) or is a hand already found.
fn crop_tracked(
    b: &mut Buffers,
    frame: &DepthFrame,
    t: &HandTrack,
    found: &[Option<HandSlot>],
    track_margin_mm: f64,
) -> Option<Vector3<f64>> {
    let com = b.localizer.centre_from_joints(frame, &t.joints).ok()?;
    // Only the pixels around the last pose (grown by the margin): the scene and the body
    // around the hand cost nothing.
    let window = (track_margin_mm > 0.0)
        .then(|| PixelWindow::around(&t.joints, &frame.intrinsics, track_margin_mm))
        .flatten();
    let apart = found
        .iter()
        .flatten()
        .all(|h| (h.com - com).norm() >= SAME_HAND_MM);
    (apart
        && (com - t.com).norm() <= TRACK_MAX_JUMP_MM
        && b.preprocessor
            .run_within(frame, &com, window.as_ref(), &mut b.crop)
            .is_ok())
    .then_some(com)
}

/// Zeroes the frame's pixels the localizer's last mark covers, keeping them in `hidden`.
fn hide_marked(frame: &mut DepthFrame, localizer: &Localizer, hidden: &mut Vec<(u32, u16)>) {
    hidden.clear();
    localizer.marked_runs(|start, end| {
        let end = end.min(frame.pixels.len());
        for (i, p) in frame.pixels[start.min(end)..end].iter_mut().enumerate() {
            if *p != 0 {
                hidden.push(((start + i) as u32, *p));
                *p = 0;
            }
        }
    });
}

/// Puts back what [`hide_marked`] took.
fn restore_hidden(frame: &mut DepthFrame, hidden: &mut Vec<(u32, u16)>) {
    for &(i, p) in hidden.iter() {
        frame.pixels[i as usize] = p;
    }
    hidden.clear();
}

/// Appends the worker's crop as the batch's next entry; its index.
fn push_crop(b: &mut Buffers) -> usize {
    let e = b.frames.len();
    b.images[e * INPUT_LEN..(e + 1) * INPUT_LEN].copy_from_slice(&b.crop.image);
    b.frames.push(b.crop.geometry);
    e
}

/// Mirrors entry `e` through the camera's x in place: its columns reversed (the cube's x
/// negated, exactly: grid column i covers −x of column N−1−i) and its geometry that of the
/// mirrored centre, whose cube frame is the original's with x negated
/// (docs/DESIGN.md §5, "Two hands").
fn mirror_entry(b: &mut Buffers, e: usize) {
    for row in b.images[e * INPUT_LEN..(e + 1) * INPUT_LEN].chunks_exact_mut(INPUT_PX) {
        row.reverse();
    }
    let g = b.frames[e];
    let c = g.com_mm;
    if let Ok(m) = CubeFrame::new(Vector3::new(-c.x, c.y, c.z), g.cube) {
        b.frames[e] = m;
    }
}

/// Appends a mirrored copy of entry `e`; its index.
fn push_mirrored(b: &mut Buffers, e: usize) -> usize {
    let m = b.frames.len();
    b.images
        .copy_within(e * INPUT_LEN..(e + 1) * INPUT_LEN, m * INPUT_LEN);
    b.frames.push(b.frames[e]);
    mirror_entry(b, m);
    m
}

/// x → −x for every joint (camera frame): a left hand from its mirror image and back.
fn mirror_x(joints: &mut [Vector3<f64>; NUM_JOINTS]) {
    for j in joints.iter_mut() {
        j.x = -j.x;
    }
}

/// Mean distance of two joint sets, mm.
#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_buffer_left_from_huge_frames_is_trimmed_and_others_are_not() {
        let huge = 4096 * 4096;
        let mut after_burst = Vec::with_capacity(huge);
        after_burst.resize(640 * 480, 0u16);
        trim(&mut after_burst);
        assert!(
            after_burst.capacity() < huge / 4,
            "{}",
            after_burst.capacity()
        );
        assert_eq!(after_burst.len(), 640 * 480);

        // Two cameras sharing buffers: a 1280×720 buffer carrying a 320×240 frame stays.
        let mut shared = Vec::with_capacity(1280 * 720);
        shared.resize(320 * 240, 0u16);
        trim(&mut shared);
        assert!(shared.capacity() >= 1280 * 720);
    }
}
