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
//! found → `no-hand` and the stream's track is dropped. The crops of a batch go
//! through the cascade at once; an error there answers those frames `model-error` and the
//! worker carries on. Nothing on a frame's path panics the worker: panics from libtorch or
//! the geometry are caught and answered too.

use std::fmt::Write;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::atomic::Ordering;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use crossbeam_channel::{Receiver, RecvTimeoutError, Sender};
use kinehand_depth::confidence::depth_agreement;
use kinehand_depth::localize::{LocalizeConfig, LocalizeError, Localizer, PixelBox};
use kinehand_depth::preprocess::{
    Crop, CubeConfig, CubeFrame, PixelWindow, PreprocessError, Preprocessor,
};
use kinehand_depth::DepthFrame;
use kinehand_estimator::{Estimate, Estimator, EstimatorError, INPUT_LEN};
use kinehand_proto::{monotonic_ns, GroundTruth, Hint, PoseResult, Reason, Status, NUM_JOINTS};
use nalgebra::Vector3;
use tracing::{error, warn};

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

/// The last pose of a stream: it seeds the next frame's localization.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Track {
    /// Arrival index of the frame it came from (a newer frame's pose replaces it, an older
    /// one, finished later by another worker, does not).
    pub arrival: u64,
    /// That frame's capture time.
    pub capture_ns: u64,
    /// That frame's hand centre, camera mm.
    pub com: Vector3<f64>,
    /// Its joints, camera mm.
    pub joints: [Vector3<f64>; NUM_JOINTS],
}

/// The tracks of all streams, shared by the workers.
pub(crate) type Tracks = Arc<Vec<Mutex<Option<Track>>>>;

/// How the centre was found.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Source {
    Hint,
    Tracking,
    Automatic,
}

/// What a job got before inference.
struct Pending {
    stream_idx: usize,
    arrival: u64,
    result: PoseResult,
    /// The frame's ground truth (validated by the receiver), for the result's error.
    ground_truth: GroundTruth,
}

/// Everything one worker thread needs.
pub(crate) struct Worker {
    pub id: usize,
    pub estimator: Estimator,
    pub jobs: Receiver<Job>,
    pub pool: Sender<DepthFrame>,
    pub answers: Sender<Answer>,
    pub tracks: Tracks,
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
    /// Per stream index: the newest arrival in the batch being prepared (newest-first
    /// streams).
    newest: Vec<Option<u64>>,
    /// Failed batches and panics so far (logged by [`crate::worth_logging`]).
    failures: u64,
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
        let cube = CubeConfig::default();
        let mut b = Buffers {
            localizer: Localizer::new(LocalizeConfig::default()),
            preprocessor: Preprocessor::new(cube),
            crop: Crop::new(cube),
            batch: Vec::with_capacity(self.max_batch),
            images: vec![0.0; self.max_batch * INPUT_LEN],
            frames: Vec::with_capacity(self.max_batch),
            estimates: vec![Estimate::default(); self.max_batch],
            pending: Vec::with_capacity(self.max_batch),
            newest: vec![None; self.newest_first.len()],
            failures: 0,
        };
        while self.collect(&mut b.batch) {
            self.process(&mut b);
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

    fn track(&self, stream_idx: usize) -> Option<Track> {
        let slot = self.tracks.get(stream_idx)?;
        *slot.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Sets (or with `None` drops) the stream's track from the frame of `arrival`, unless
    /// the track already comes from a newer frame (another worker may finish an older frame
    /// later).
    fn set_track(&self, stream_idx: usize, arrival: u64, track: Option<Track>) {
        let Some(slot) = self.tracks.get(stream_idx) else {
            return;
        };
        let mut slot = slot.lock().unwrap_or_else(|p| p.into_inner());
        if slot.is_none_or(|old| old.arrival < arrival) {
            *slot = track;
        }
    }

    fn process(&mut self, b: &mut Buffers) {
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
        let n = b.pending.len();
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
        let mut pending = std::mem::take(&mut b.pending);
        for (i, p) in pending.drain(..).enumerate() {
            let t1 = monotonic_ns();
            let (stream_idx, arrival, sequence) = (p.stream_idx, p.arrival, p.result.sequence);
            let mut fallback = p.result;
            // Result assembly runs outside the cascade's guard: a panic here must still give
            // the frame its one answer.
            let crop = (&b.frames[i], &b.images[i * INPUT_LEN..(i + 1) * INPUT_LEN]);
            let assembled = catch_unwind(AssertUnwindSafe(|| {
                self.assemble(
                    p,
                    &b.estimates[i],
                    crop,
                    n,
                    inference_ns,
                    failure.as_ref(),
                    t1,
                )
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
    }

    /// The result of one frame of a batch that ran (or failed with `failure`) on `crop` (its
    /// geometry and image); sets the stream's track from a pose.
    #[allow(clippy::too_many_arguments)]
    fn assemble(
        &self,
        p: Pending,
        e: &Estimate,
        crop: (&CubeFrame, &[f32]),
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
        let mut finite = true;
        for (dst, src) in r.joints.iter_mut().zip(&e.joints_camera_mm) {
            for c in 0..3 {
                dst[c] = src[c] as f32;
                finite &= dst[c].is_finite();
            }
        }
        if !finite {
            r.set_status(
                Status::MODEL_ERROR,
                Reason::NON_FINITE_OUTPUT,
                "non-finite joints",
            );
            r.joints = [[0.0; 3]; NUM_JOINTS];
            r.timings.postprocess_ns = monotonic_ns().saturating_sub(t1);
            return r;
        }
        if let Some(params) = &e.params_camera {
            for (dst, &src) in r.params.iter_mut().zip(params.0.iter()) {
                *dst = src as f32;
            }
            r.has_params = 1;
        }
        r.t = [e.t_mm.x as f32, e.t_mm.y as f32, e.t_mm.z as f32];
        r.alpha_z = e.alpha_z_rad as f32;
        r.scale = e.scale as f32;
        r.has_pose = 1;
        r.confidence = depth_agreement(crop.0, crop.1, &e.joints_camera_mm);
        if let (Some(lock), Some(params)) = (&self.lock_in, &e.params_camera) {
            self.apply_lock_in(lock, &p, params, &e.joints_camera_mm, crop, &mut r);
        }
        if let Some(truth) = p.ground_truth.get() {
            r.set_gt_error(truth);
        }
        r.set_status(Status::OK, Reason::NONE, "");
        self.set_track(
            p.stream_idx,
            p.arrival,
            Some(Track {
                arrival: p.arrival,
                capture_ns: r.capture_ns,
                com: Vector3::new(
                    f64::from(r.com[0]),
                    f64::from(r.com[1]),
                    f64::from(r.com[2]),
                ),
                joints: e.joints_camera_mm,
            }),
        );
        r.timings.postprocess_ns = monotonic_ns().saturating_sub(t1);
        r
    }

    /// Re-poses `r` with its stream's locked shape, if the hand has one (else counts the frame
    /// toward it). `fkine`: the frame's regressed pose with the median of the regressed
    /// shapes. `ik`: the median of the shapes measured from the cascade's joints, and the pose
    /// fitted to those joints with it (warm-started from the stream's last fit, else from a
    /// rigid start). Joints, Λ and confidence follow; a fit that fails or gives non-finite
    /// joints leaves the cascade's result.
    fn apply_lock_in(
        &self,
        lock: &LockIn,
        p: &Pending,
        params: &kinehand_hand::params::HandParams,
        cascade_joints: &kinehand_hand::fkine::Joints,
        crop: (&CubeFrame, &[f32]),
        r: &mut PoseResult,
    ) {
        let Some(slot) = lock.locks.get(p.stream_idx) else {
            return;
        };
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
                r.capture_ns,
                &frame_shape,
                r.confidence >= lock.min_confidence,
            );
            (shape, s.warm_start(r.capture_ns))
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
                    .set_fit(r.capture_ns, q.pose());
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
    fn prepare(&mut self, b: &mut Buffers, job: Job) {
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
        let track = match job.header.hint.get() {
            Ok(None) => self
                .track(job.stream_idx)
                .filter(|t| job.header.capture_ns.saturating_sub(t.capture_ns) <= TRACK_MAX_AGE_NS),
            _ => None,
        };
        let slot = b.pending.len();
        let image = &mut b.images[slot * INPUT_LEN..(slot + 1) * INPUT_LEN];
        let outcome = catch_unwind(AssertUnwindSafe(|| {
            locate_and_crop(
                &mut b.localizer,
                &mut b.preprocessor,
                &mut b.crop,
                &job,
                track.as_ref(),
                self.track_margin_mm,
            )
        }));
        match outcome {
            Ok(Ok((com, source))) => {
                let counter = match source {
                    Source::Hint => &self.counters.by_hint,
                    Source::Tracking => &self.counters.by_tracking,
                    Source::Automatic => &self.counters.by_automatic,
                };
                counter.fetch_add(1, Ordering::Relaxed);
                image.copy_from_slice(&b.crop.image);
                b.frames.push(b.crop.geometry);
                r.com = [com.x as f32, com.y as f32, com.z as f32];
                r.timings.preprocess_ns = monotonic_ns().saturating_sub(start);
                b.pending.push(Pending {
                    stream_idx: job.stream_idx,
                    arrival: job.arrival,
                    result: r,
                    ground_truth: job.header.ground_truth,
                });
            }
            Ok(Err((status, reason, text))) => {
                r.set_status(status, reason, text.as_str());
                r.timings.preprocess_ns = monotonic_ns().saturating_sub(start);
                if status == Status::NO_HAND {
                    self.set_track(job.stream_idx, job.arrival, None);
                }
                self.answer(job.stream_idx, job.arrival, r);
            }
            Err(_) => {
                // A bug in the geometry code; its buffers may be inconsistent now.
                if b.log_this_failure() {
                    error!(
                        "worker {}: pre-processing panicked on stream index {} sequence {} \
                         (failure {})",
                        self.id, job.stream_idx, job.header.sequence, b.failures
                    );
                }
                b.localizer = Localizer::new(LocalizeConfig::default());
                b.preprocessor = Preprocessor::new(CubeConfig::default());
                r.set_status(
                    Status::MODEL_ERROR,
                    Reason::INFERENCE_FAILED,
                    "pre-processing panicked",
                );
                self.answer(job.stream_idx, job.arrival, r);
            }
        }
        self.recycle(job.stream_idx, job.frame);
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

/// The hand centre and the crop around it.
fn locate_and_crop(
    localizer: &mut Localizer,
    preprocessor: &mut Preprocessor,
    crop: &mut Crop,
    job: &Job,
    track: Option<&Track>,
    track_margin_mm: f64,
) -> Result<(Vector3<f64>, Source), Refusal> {
    let frame = &job.frame;
    // The hint was validated by the receiver; an unknown kind cannot reach here.
    let hinted = match job.header.hint.get() {
        Ok(Some(Hint::ComUvd { u, v, depth_mm })) => Some(Localizer::centre_from_uvd(
            frame,
            &Vector3::new(f64::from(u), f64::from(v), f64::from(depth_mm)),
        )),
        Ok(Some(Hint::Box { u0, v0, u1, v1 })) => Some(localizer.centre_from_box(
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
    if let Some(centre) = hinted {
        let com = centre.map_err(|e| localize_refusal(&e))?;
        preprocessor
            .run(frame, &com, crop)
            .map_err(|e| preprocess_refusal(&e))?;
        return Ok((com, Source::Hint));
    }
    if let Some(t) = track {
        if let Ok(com) = localizer.centre_from_joints(frame, &t.joints) {
            // Only the pixels around the last pose (grown by the margin): the scene and the
            // body around the hand cost nothing.
            let window = (track_margin_mm > 0.0)
                .then(|| PixelWindow::around(&t.joints, &frame.intrinsics, track_margin_mm))
                .flatten();
            if (com - t.com).norm() <= TRACK_MAX_JUMP_MM
                && preprocessor
                    .run_within(frame, &com, window.as_ref(), crop)
                    .is_ok()
            {
                return Ok((com, Source::Tracking));
            }
        }
        // Lost: the hand left the last pose's box, or the box now finds something else.
        // Look for it afresh.
    }
    let com = localizer
        .automatic(frame)
        .map_err(|e| localize_refusal(&e))?;
    preprocessor
        .run(frame, &com, crop)
        .map_err(|e| preprocess_refusal(&e))?;
    Ok((com, Source::Automatic))
}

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
