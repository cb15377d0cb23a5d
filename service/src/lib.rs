//! `kinehand-service`: the realtime hand-tracking service (DESIGN.md §5).
//!
//! Depth frames come in over iceoryx2 shared memory (one frames service per stream), hand
//! poses go out (one results service per stream, one stats service), every frame answered
//! exactly once and in frame order per stream.
//!
//! ```text
//!              ┌──────────┐  jobs (bounded, pooled frame buffers)  ┌───────────┐
//!  frames ───▶ │ receiver │ ─────────────────────────────────────▶ │ worker ×N │
//!  (WaitSet)   └──────────┘                                        └───────────┘
//!                   │ bad-frame / late (queue full)                      │ ok / late (budget) /
//!                   ▼                                                    ▼ no-hand / model-error
//!              ┌────────────────────────────────────────────────────────────┐
//!              │ publisher: reorder per stream → results; histograms → stats │
//!              └────────────────────────────────────────────────────────────┘
//! ```
//!
//! - the receiver thread (`receiver.rs`): waits on every stream's frames event (iceoryx2 `WaitSet`,
//!   or busy-polls with `spin`), stamps the received time, validates, copies the pixels into
//!   a pooled buffer and releases the sample at once; a malformed frame is answered
//!   `bad-frame`, a frame that finds the worker queue full `late`, so nothing ever waits in
//!   shared memory long enough to be overwritten.
//! - the workers (`worker.rs`): dynamic batching within a window, the latency budget (a frame
//!   older than the budget when a worker would start on it is answered `late` without
//!   inference), localization from the hint / the stream's last pose / automatically,
//!   pre-processing, the cascade ([`kinehand_estimator`]), the result.
//! - the publisher thread (`publisher.rs`): a reorder buffer per stream, the published time, the
//!   hdrhistogram latencies per stage and end to end, [`kinehand_proto::Stats`] every
//!   interval, the [`Summary`] at exit.
//!
//! [`Service::start`] loads the models (a missing, corrupt or mismatched one fails here, before
//! any port exists) and starts the threads; [`run`] is the whole program: start, print
//! `ready`, serve until SIGINT/SIGTERM or `run-seconds`, drain, return the summary.
//!
//! Allocation: the frame path allocates nothing of its own in steady state (frame buffers
//! come from a free list, results are fixed-size values in bounded channels, reorder rings
//! and histograms keep their memory). What still allocates per batch is inside the estimator
//! and libtorch (the input tensor, the module's intermediate tensors, the output copies) and
//! one `Vec` per wake inside iceoryx2's `WaitSet`.

pub mod config;
mod fault;
mod hands;
mod publisher;
mod receiver;
pub mod shape_lock;
pub mod stats;
mod worker;

use std::fmt;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use iceoryx2::prelude::Node;
use kinehand_client::transport::{self, FrameReceiver, Ipc, ResultSender, StatsSender};
use kinehand_depth::preprocess::{CubeConfig, CubeFrame};
use kinehand_estimator::{Estimate, Estimator, EstimatorOptions, INPUT_LEN};
use kinehand_proto::{monotonic_ns, REASON_TEXT_LEN};

// The wire types (proto) mirror the hand model without depending on it, so that applications
// link only iceoryx2 and proto; the service writes one into the other, so it ties them here.
const _: () = {
    assert!(kinehand_proto::NUM_PARAMS == kinehand_hand::params::N_PARAMS);
    assert!(kinehand_proto::NUM_JOINTS == kinehand_hand::joints::N_JOINTS);
    assert!(same_names(
        &kinehand_proto::JOINT_NAMES,
        &kinehand_hand::joints::Joint::NAMES
    ));
};

/// Whether two joint-name tables are equal (usable in a `const` assert).
const fn same_names(a: &[&str], b: &[&str]) -> bool {
    if a.len() != b.len() {
        return false;
    }
    let mut i = 0;
    while i < a.len() {
        let (x, y) = (a[i].as_bytes(), b[i].as_bytes());
        if x.len() != y.len() {
            return false;
        }
        let mut k = 0;
        while k < x.len() {
            if x[k] != y[k] {
                return false;
            }
            k += 1;
        }
        i += 1;
    }
    true
}
use tracing::{info, warn};

pub use config::{Cli, Config, ConfigError, Device, Overrides, Tuning};
pub use stats::Summary;

/// What can stop the service from starting or running.
#[derive(Debug, thiserror::Error)]
pub enum ServiceError {
    /// The configuration is invalid.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// The model could not be loaded (missing, corrupt, mismatched, or its warm-up failed).
    #[error("cannot load the model from {dir}: {message}")]
    Model {
        /// The configured model folder.
        dir: PathBuf,
        /// The estimator's error, on one line.
        message: String,
    },
    /// The configured device is not there.
    #[error("device {device}: {message}")]
    Device {
        /// The device asked for.
        device: Device,
        /// What is wrong.
        message: String,
    },
    /// iceoryx2 failed (node, services, ports, WaitSet).
    #[error("transport: {0}")]
    Transport(String),
    /// A thread could not be started or ended abnormally.
    #[error("{0}")]
    Thread(String),
}

impl ServiceError {
    /// The process exit code: 2 for what the user must fix before a start can succeed
    /// (configuration, model, device), 1 for failures while running.
    pub fn exit_code(&self) -> u8 {
        match self {
            ServiceError::Config(_) | ServiceError::Model { .. } | ServiceError::Device { .. } => 2,
            ServiceError::Transport(_) | ServiceError::Thread(_) => 1,
        }
    }
}

/// Counters shared by the threads.
#[derive(Debug, Default)]
pub(crate) struct Counters {
    pub frames_in: AtomicU64,
    pub frames_gap: AtomicU64,
    pub batches: AtomicU64,
    pub receive_errors: AtomicU64,
    pub by_hint: AtomicU64,
    pub by_tracking: AtomicU64,
    pub by_automatic: AtomicU64,
    /// Searches for another hand beside tracked ones, the hands they found, and the searches
    /// dropped because the searcher thread still had its queue full.
    pub searches: AtomicU64,
    pub searches_found: AtomicU64,
    pub searches_skipped: AtomicU64,
    /// Frames answered `late` (memory budget), all streams.
    pub memory_refused: AtomicU64,
    /// Bytes of every frame buffer that exists (pooled or in flight): what the budget bounds.
    pub buffer_bytes: AtomicU64,
    /// Per stream index.
    pub streams: Vec<StreamCounts>,
}

/// One stream's counters (see [`kinehand_proto::StreamCounters`]).
#[derive(Debug, Default)]
pub(crate) struct StreamCounts {
    pub frames_in: AtomicU64,
    pub frames_lost: AtomicU64,
    pub producer_restarts: AtomicU64,
    /// Pixel bytes of this stream's frames taken and not yet done with (its budget share).
    pub bytes_in_flight: AtomicU64,
}

impl Counters {
    fn new(streams: usize) -> Self {
        Counters {
            streams: (0..streams).map(|_| StreamCounts::default()).collect(),
            ..Counters::default()
        }
    }
}

/// Whether the `n`-th occurrence of a repeated error is logged: the first ten, then at
/// powers of two, so an error that keeps coming does not flood the log.
pub(crate) fn worth_logging(n: u64) -> bool {
    n < 10 || n.is_power_of_two()
}

/// A reason text built without allocating: at most 63 bytes (the wire limit), cut at a
/// character boundary, control characters (newlines of libtorch messages) as spaces.
pub(crate) struct TextBuf {
    buf: [u8; REASON_TEXT_LEN - 1],
    len: usize,
}

impl TextBuf {
    pub fn new() -> Self {
        TextBuf {
            buf: [0; REASON_TEXT_LEN - 1],
            len: 0,
        }
    }

    pub fn as_str(&self) -> &str {
        std::str::from_utf8(&self.buf[..self.len]).unwrap_or("")
    }
}

impl fmt::Write for TextBuf {
    fn write_str(&mut self, s: &str) -> fmt::Result {
        for c in s.chars() {
            let c = if c.is_control() { ' ' } else { c };
            let mut tmp = [0u8; 4];
            let bytes = c.encode_utf8(&mut tmp).as_bytes();
            if self.len + bytes.len() > self.buf.len() {
                // Full: the rest is cut, which is not an error for a reason text.
                return Ok(());
            }
            self.buf[self.len..self.len + bytes.len()].copy_from_slice(bytes);
            self.len += bytes.len();
        }
        Ok(())
    }
}

/// The first line of an error message (libtorch appends its C++ stack to the first line).
fn first_line(text: &str) -> &str {
    text.lines().next().unwrap_or("").trim_end()
}

/// The service; see [`Service::start`].
pub struct Service;

/// A running service: its threads and the flag that stops them.
pub struct ServiceHandle {
    stop: Arc<AtomicBool>,
    counters: Arc<Counters>,
    receiver: Option<JoinHandle<Result<(), ServiceError>>>,
    workers: Vec<JoinHandle<()>>,
    /// The searcher for another hand: not needed to serve (without it a worker searches
    /// itself), so its end neither stops the service nor fails the join.
    searcher: Option<JoinHandle<()>>,
    warmer: Option<JoinHandle<()>>,
    publisher: Option<JoinHandle<Summary>>,
    // Dropped after the threads are joined (their ports belong to it).
    _node: Option<Node<Ipc>>,
}

fn spawn<T: Send + 'static>(
    name: String,
    f: impl FnOnce() -> T + Send + 'static,
) -> Result<JoinHandle<T>, ServiceError> {
    std::thread::Builder::new()
        .name(name.clone())
        .spawn(f)
        .map_err(|e| ServiceError::Thread(format!("cannot start thread {name}: {e}")))
}

fn transport_error(what: &str) -> impl FnOnce(kinehand_client::CreateError) -> ServiceError + '_ {
    move |e| ServiceError::Transport(format!("{what}: {e}"))
}

/// Runs the estimator on dummy batches, so the first frames do not pay for libtorch's
/// first-run work at the sizes batching will use: the sizes 1, 2, half and full (at load, to
/// fail early), or with `every_size` every size up to `max_batch` (each worker on its own
/// thread at start).
pub(crate) fn warm_up(
    estimator: &mut Estimator,
    max_batch: usize,
    every_size: bool,
) -> kinehand_estimator::Result<()> {
    let frame = CubeFrame::new(
        nalgebra::Vector3::new(0.0, 0.0, 500.0),
        CubeConfig::default(),
    )
    .expect("a valid centre");
    let images = vec![1.0f32; max_batch * INPUT_LEN];
    let frames = vec![frame; max_batch];
    let mut out = vec![Estimate::default(); max_batch];
    let mut sizes = vec![1, 2, max_batch / 2, max_batch];
    if every_size {
        // Every batch size (libtorch and oneDNN set up per input shape and keep it, and the
        // calling thread's malloc arena grows to the largest batch), so that the first backlog
        // neither pays for that nor grows the process afterwards.
        sizes = (1..=max_batch).chain([1, max_batch]).collect();
    }
    sizes.retain(|&n| n >= 1 && n <= max_batch);
    sizes.dedup();
    let which: Vec<usize> = (0..max_batch).collect();
    for _ in 0..2 {
        for &n in &sizes {
            estimator.estimate(&images[..n * INPUT_LEN], &frames[..n], &mut out[..n])?;
            if estimator.has_handedness() {
                estimator.handedness(&images[..n * INPUT_LEN], &out[..n], &which[..n])?;
            }
        }
    }
    Ok(())
}

impl Service {
    /// Validates `config`, loads one estimator per worker, opens the iceoryx2 services
    /// (after cleaning up dead nodes) and starts the receiver, worker and publisher threads.
    /// A model that cannot be loaded fails here, before any port exists.
    pub fn start(config: Config) -> Result<ServiceHandle, ServiceError> {
        config.validate()?;
        let faults = fault::Faults::from_env().map_err(|reason| {
            ServiceError::Config(ConfigError::Invalid {
                key: "KINEHAND_FAULTS",
                value: std::env::var("KINEHAND_FAULTS").unwrap_or_default(),
                reason,
            })
        })?;
        if faults != fault::Faults::default() {
            warn!("fault injection on: {faults:?}");
        }
        let started_ns = monotonic_ns();
        let device = match config.device {
            Device::Cpu => tch::Device::Cpu,
            Device::Cuda => {
                if !tch::Cuda::is_available() {
                    return Err(ServiceError::Device {
                        device: Device::Cuda,
                        message: "libtorch sees no CUDA device (or was built without CUDA)".into(),
                    });
                }
                tch::Device::Cuda(0)
            }
        };
        tch::set_num_threads(config.torch_threads as i32);

        // Dead nodes: creating a node removes them; the explicit pass reports what is left.
        let dead_before = transport::dead_node_pids().unwrap_or_default();
        let node = transport::node("kinehand-service").map_err(transport_error("node"))?;
        let (cleaned, failed) = transport::cleanup_dead_nodes(&node);
        if !dead_before.is_empty() || cleaned > 0 || failed > 0 {
            info!(
                "dead-node clean-up: {} dead iceoryx2 node(s) found (pids {:?}); removed at node creation, {cleaned} more by the explicit pass, {failed} failed",
                dead_before.len(),
                dead_before
            );
        }

        let model_error = |e: kinehand_estimator::EstimatorError| ServiceError::Model {
            dir: config.model_dir.clone(),
            message: first_line(&e.to_string()).to_owned(),
        };
        // `max_batch`: the largest batch it will run.
        let load = |i: usize, max_batch: usize| -> Result<Estimator, ServiceError> {
            let options = EstimatorOptions {
                device,
                // No warm-up at load: `warm_up` below runs every batch size the worker will
                // use (and fails the start the same way if the model cannot run).
                warmup_batch: 0,
            };
            let mut e = Estimator::load(&config.model_dir, options).map_err(model_error)?;
            warm_up(&mut e, max_batch, false).map_err(model_error)?;
            if i == 0 {
                info!(
                    "model {} ({}) from {}",
                    e.manifest().name,
                    e.manifest().variant.title(),
                    config.model_dir.display()
                );
            }
            Ok(e)
        };
        // One module for every worker (its weights once in memory), or one each.
        let shared = config.share_model || config.workers == 1;
        let estimators = if shared {
            let mut all = vec![load(0, config.max_batch)?];
            for _ in 1..config.workers {
                let mut e = all[0].sharing();
                warm_up(&mut e, config.max_batch, false).map_err(model_error)?;
                all.push(e);
            }
            all
        } else {
            (0..config.workers)
                .map(|i| load(i, config.max_batch))
                .collect::<Result<Vec<_>, _>>()?
        };
        // The cache warmer (docs/PERFORMANCE.md): only where one module serves every worker.
        let warmer = if config.warm_caches && shared {
            Some(estimators[0].cache_warmer().map_err(model_error)?)
        } else {
            if config.warm_caches {
                warn!("warm-caches needs share-model with several workers: off");
            }
            None
        };

        let mut streams = Vec::with_capacity(config.streams.len());
        let mut senders = Vec::with_capacity(config.streams.len());
        for (idx, &id) in config.streams.iter().enumerate() {
            let frames = FrameReceiver::new(&node, &config.prefix, id)
                .map_err(transport_error("frames subscriber"))?;
            streams.push(receiver::Stream::new(idx, id, frames));
            senders.push(
                ResultSender::new(&node, &config.prefix, id)
                    .map_err(transport_error("results publisher"))?,
            );
        }
        let stats_sender =
            StatsSender::new(&node, &config.prefix).map_err(transport_error("stats publisher"))?;

        let queue = config.queue_capacity();
        // (+ the frames of the searches queued for the searcher, and the one it runs)
        let in_flight = queue + config.workers * config.max_batch + 2 + worker::SEARCH_QUEUE + 1;
        let (jobs_tx, jobs_rx) = crossbeam_channel::bounded(queue);
        let (pool_tx, pool_rx) = crossbeam_channel::bounded(in_flight);
        let (answers_tx, answers_rx) = crossbeam_channel::bounded(in_flight + 1024);
        let stop = Arc::new(AtomicBool::new(false));
        let counters = Arc::new(Counters::new(config.streams.len()));
        let tracks: worker::Tracks = Arc::new(
            (0..config.streams.len())
                .map(|_| Mutex::new(hands::StreamHands::default()))
                .collect(),
        );

        // Shape lock-in: the stored shapes load (and are checked) before anything runs.
        let lock_in = config.lock_shape_after > 0 || !config.shapes.is_empty();
        let shape_locks: shape_lock::ShapeLocks = Arc::new(
            config
                .streams
                .iter()
                .flat_map(|id| std::iter::repeat_n(id, hands::MAX_HANDS))
                .map(|id| {
                    let stored = config
                        .shapes
                        .iter()
                        .find(|s| s.stream == *id)
                        .map(|s| s.load())
                        .transpose()?;
                    Ok(Mutex::new(shape_lock::ShapeLock::new(
                        config.lock_shape_after,
                        stored,
                    )))
                })
                .collect::<Result<Vec<_>, ConfigError>>()?,
        );
        // The IK re-posing's fitters live as long as the process (made once, leaked; a
        // worker's scratch space is its own).
        let fitters: Option<[&'static kinehand_hand::ik::Fitter<'static>; 2]> =
            (lock_in && config.lock_shape_refine == shape_lock::LockRefine::Ik).then(|| {
                let model: &'static kinehand_hand::fkine::HandModel = Box::leak(Box::default());
                let map: &'static kinehand_hand::joint_map::JointMap = Box::leak(Box::new(
                    kinehand_hand::joint_map::DatasetFormat::Hands17.joint_map(),
                ));
                [
                    shape_lock::IK_ITERATIONS,
                    kinehand_hand::ik::IkConfig::default().max_iterations,
                ]
                .map(|max_iterations| {
                    let ik = kinehand_hand::ik::IkConfig {
                        max_iterations,
                        ..kinehand_hand::ik::IkConfig::default()
                    };
                    &*Box::leak(Box::new(kinehand_hand::ik::Fitter::new(model, map, ik)))
                })
            });

        let budget_ns = config.latency_budget_ns();
        let publisher = publisher::PublisherThread {
            senders,
            stats: stats_sender,
            answers: answers_rx,
            counters: Arc::clone(&counters),
            stream_ids: config.streams.clone(),
            smooth: config
                .streams
                .iter()
                .map(|id| config.smooth.contains(id))
                .collect(),
            workers: config.workers as u32,
            interval: Duration::from_millis(config.stats_interval_ms),
            stall_limit: Duration::from_nanos(budget_ns.saturating_mul(3))
                .max(Duration::from_secs(5)),
            started_ns,
            faults,
        };
        let publisher = spawn("kh-publisher".into(), move || publisher.run())?;

        let mut workers = Vec::with_capacity(config.workers);
        let (warmed_tx, warmed_rx) = crossbeam_channel::bounded(config.workers);
        // The periodic searches for another hand run on a thread of their own at the lowest
        // priority (docs/DESIGN.md §5): an answer's publisher and consumer, woken while a
        // search runs, take the core from it at once.
        let searching = config.max_hands > 1
            && config
                .streams
                .iter()
                .any(|id| !config.left_hands.contains(id) && !config.right_hands.contains(id));
        let (search_tx, search_rx) = crossbeam_channel::bounded(worker::SEARCH_QUEUE);
        let (found_tx, found_rx) = crossbeam_channel::bounded(worker::SEARCH_QUEUE);
        // A model of its own: libtorch's executor takes a lock per call on a shared module.
        let search_estimator = searching
            .then(|| load(config.workers, worker::SEARCH_BATCH))
            .transpose()?;
        let new_worker = |id: usize,
                          estimator: Estimator,
                          jobs: crossbeam_channel::Receiver<receiver::Job>,
                          searches: Option<crossbeam_channel::Sender<worker::Deferred>>,
                          found_tx: Option<crossbeam_channel::Sender<worker::FoundBeside>>,
                          found_rx: crossbeam_channel::Receiver<worker::FoundBeside>,
                          warmed: crossbeam_channel::Sender<()>| {
            worker::Worker {
                id,
                estimator,
                jobs,
                searches,
                found_tx,
                found_rx,
                pool: pool_tx.clone(),
                answers: answers_tx.clone(),
                tracks: Arc::clone(&tracks),
                max_hands: config
                    .streams
                    .iter()
                    .map(|id| {
                        let declared =
                            config.left_hands.contains(id) || config.right_hands.contains(id);
                        if declared {
                            1
                        } else {
                            config.max_hands
                        }
                    })
                    .collect(),
                sides: config
                    .streams
                    .iter()
                    .map(|id| {
                        if config.left_hands.contains(id) {
                            Some(kinehand_proto::Handedness::LEFT)
                        } else if config.right_hands.contains(id) {
                            Some(kinehand_proto::Handedness::RIGHT)
                        } else {
                            None
                        }
                    })
                    .collect(),
                detect_interval_ns: config.detect_interval_ms * 1_000_000,
                counters: Arc::clone(&counters),
                max_batch: config.max_batch,
                batch_window_ns: config.batch_window_us * 1000,
                newest_first: config
                    .streams
                    .iter()
                    .map(|id| config.newest_first.contains(id))
                    .collect(),
                budget_ns,
                budget_ms: config.latency_budget_ms,
                torch_threads: config.torch_threads,
                nice: config.worker_nice,
                pin: config.pin_workers,
                spin_ns: config.worker_spin_us * 1000,
                track_margin_mm: config.track_window_mm,
                lock_in: lock_in.then(|| worker::LockIn {
                    locks: Arc::clone(&shape_locks),
                    min_confidence: config.lock_shape_confidence,
                    model: kinehand_hand::fkine::HandModel::default(),
                    ik: fitters.map(|[warm, cold]| worker::IkRefine {
                        warm,
                        cold,
                        ws: std::cell::RefCell::new(Box::default()),
                    }),
                }),
                faults,
                warmed,
            }
        };
        for (id, estimator) in estimators.into_iter().enumerate() {
            let searches = searching.then(|| search_tx.clone());
            let w = new_worker(
                id,
                estimator,
                jobs_rx.clone(),
                searches,
                None,
                found_rx.clone(),
                warmed_tx.clone(),
            );
            workers.push(spawn(format!("kh-worker-{id}"), move || w.run())?);
        }
        let mut searcher = None;
        if let Some(estimator) = search_estimator {
            // It takes no frames and signals no warm-up of its own (it is not needed to serve).
            let (warmed, _) = crossbeam_channel::bounded(1);
            let id = config.workers;
            use crossbeam_channel::never;
            let s = new_worker(
                id,
                estimator,
                never(),
                None,
                Some(found_tx),
                never(),
                warmed,
            );
            searcher = Some(spawn("kh-search".into(), move || {
                s.run_searches(search_rx)
            })?);
        }
        drop((search_tx, found_rx));
        drop((jobs_rx, pool_tx, warmed_tx));
        // Frames are taken only once every worker has warmed up on its own thread, so the
        // first ones do not queue behind the warm-up. A worker that ended early closes its
        // sender, which ends the wait too.
        for _ in 0..config.workers {
            if warmed_rx.recv().is_err() {
                break;
            }
        }

        let (warm_tx, warm_thread) = match warmer {
            Some(warmer) => {
                let (tx, rx) = crossbeam_channel::bounded::<()>(1);
                let torch_threads = config.torch_threads;
                let thread = spawn("kh-warmer".into(), move || {
                    tch::set_num_threads(torch_threads as i32);
                    // Ends when the receiver drops its sender.
                    while rx.recv().is_ok() {
                        if let Err(e) = warmer.warm() {
                            warn!("cache warmer: {e}; it stops");
                            break;
                        }
                    }
                })?;
                (Some(tx), Some(thread))
            }
            None => (None, None),
        };
        let receiver = receiver::ReceiverThread {
            warm: warm_tx.map(receiver::WarmTrigger::new),
            streams,
            jobs: jobs_tx,
            pool: pool_rx,
            answers: answers_tx,
            counters: Arc::clone(&counters),
            stop: Arc::clone(&stop),
            spin: config.spin,
            budget_bytes: config.frame_memory_bytes().0,
            stream_share_bytes: config.frame_memory_bytes().1,
            spare: std::cell::RefCell::new(Vec::with_capacity(in_flight)),
            pool_use: receiver::PoolUse::new(),
        };
        let receiver = spawn("kh-receiver".into(), move || receiver.run())?;

        info!(
            "serving streams {:?} under prefix {:?}: {} worker(s) × {} torch thread(s) on {} ({}{}), max batch {}, window {} µs, budget {} ms, queue {} frames, {}{}{}{}{}",
            config.streams,
            config.prefix,
            config.workers,
            config.torch_threads,
            config.device,
            if shared {
                "one copy of the model"
            } else {
                "a copy of the model per worker"
            },
            if warm_thread.is_some() {
                ", caches warmed"
            } else {
                ""
            },
            config.max_batch,
            config.batch_window_us,
            config.latency_budget_ms,
            queue,
            if config.spin { "busy-polling" } else { "event-driven (WaitSet)" },
            if config.newest_first.is_empty() {
                String::new()
            } else {
                format!(", newest-first streams {:?}", config.newest_first)
            },
            if config.smooth.is_empty() {
                String::new()
            } else {
                format!(", smoothed streams {:?}", config.smooth)
            },
            if lock_in {
                format!(
                    ", shapes locked after {} frames of confidence {} ({:?}), {} stored",
                    config.lock_shape_after,
                    config.lock_shape_confidence,
                    config.lock_shape_refine,
                    config.shapes.len()
                )
            } else {
                String::new()
            },
            match (config.worker_nice, config.pin_workers) {
                (0, false) => String::new(),
                (n, pin) => format!(
                    ", workers at nice {n}{}",
                    if pin { ", pinned" } else { "" }
                ),
            },
        );
        Ok(ServiceHandle {
            stop,
            counters,
            receiver: Some(receiver),
            workers,
            searcher,
            warmer: warm_thread,
            publisher: Some(publisher),
            _node: Some(node),
        })
    }
}

impl ServiceHandle {
    /// The flag that stops the service when set (signal handlers set it).
    pub fn stop_flag(&self) -> Arc<AtomicBool> {
        Arc::clone(&self.stop)
    }

    /// Asks the service to stop: no more frames are taken; what is in flight is answered.
    pub fn request_stop(&self) {
        self.stop.store(true, Ordering::SeqCst);
    }

    /// Whether every thread still runs. The receiver ends on a stop request or a transport
    /// failure; a worker or the publisher only by a panic, and then the service must stop
    /// (and `join` reports it) rather than take frames it can no longer answer.
    pub fn is_running(&self) -> bool {
        fn alive<T>(t: &Option<JoinHandle<T>>) -> bool {
            t.as_ref().is_some_and(|t| !t.is_finished())
        }
        alive(&self.receiver)
            && alive(&self.publisher)
            && self.workers.iter().all(|w| !w.is_finished())
    }

    /// Frames received so far, all streams.
    pub fn frames_in(&self) -> u64 {
        self.counters.frames_in.load(Ordering::Relaxed)
    }

    /// Stops the service (if not yet asked), waits until every frame taken in is answered,
    /// and returns the summary.
    pub fn join(mut self) -> Result<Summary, ServiceError> {
        self.shutdown()
    }

    fn shutdown(&mut self) -> Result<Summary, ServiceError> {
        self.request_stop();
        let mut failure = None;
        if let Some(r) = self.receiver.take() {
            match r.join() {
                Ok(Ok(())) => {}
                Ok(Err(e)) => failure = Some(e),
                Err(_) => failure = Some(ServiceError::Thread("the receiver panicked".into())),
            }
        }
        // (the receiver's end closed the warmer's channel)
        if let Some(w) = self.warmer.take() {
            if w.join().is_err() {
                failure = Some(ServiceError::Thread("the cache warmer panicked".into()));
            }
        }
        for (i, w) in self.workers.drain(..).enumerate() {
            if w.join().is_err() {
                warn!("worker {i} panicked");
                failure.get_or_insert(ServiceError::Thread(format!("worker {i} panicked")));
            }
        }
        // It ends once every worker is gone (they hold its queue's senders).
        if let Some(s) = self.searcher.take() {
            if s.join().is_err() {
                warn!("the searcher for another hand panicked (the workers searched instead)");
            }
        }
        let summary = match self.publisher.take() {
            Some(p) => p
                .join()
                .map_err(|_| ServiceError::Thread("the publisher panicked".into()))?,
            None => return Err(ServiceError::Thread("already joined".into())),
        };
        let c = &self.counters;
        info!(
            "localized by hint {}, tracking {}, automatic {}; searches for another hand {}, \
             hands found {}, searches skipped (searcher busy) {}",
            c.by_hint.load(Ordering::Relaxed),
            c.by_tracking.load(Ordering::Relaxed),
            c.by_automatic.load(Ordering::Relaxed),
            c.searches.load(Ordering::Relaxed),
            c.searches_found.load(Ordering::Relaxed),
            c.searches_skipped.load(Ordering::Relaxed)
        );
        self._node.take();
        match failure {
            Some(e) => Err(e),
            None => Ok(summary),
        }
    }
}

impl Drop for ServiceHandle {
    fn drop(&mut self) {
        if self.publisher.is_some() {
            let _ = self.shutdown();
        }
    }
}

/// The `kinehand-service` program as the binaries run it (`main.rs`, and the tests package's
/// copy that Cargo needs for `CARGO_BIN_EXE_*`): logging to stderr (`KINEHAND_LOG`), the
/// command line, [`run`], the summary on stdout, and the exit code — 0 after a clean stop,
/// [`ServiceError::exit_code`] otherwise (2 for a bad configuration, with the message on one
/// `kinehand-service: …` line).
pub fn cli_main() -> std::process::ExitCode {
    use clap::Parser;
    use std::process::ExitCode;

    // iceoryx2 warns on stderr that no config file exists; IOX2_LOG_LEVEL=info brings it back.
    iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Error);
    let filter = tracing_subscriber::EnvFilter::try_from_env("KINEHAND_LOG")
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info"));
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_target(false)
        .init();

    let cli = Cli::parse();
    let config = match cli.config() {
        Ok(c) => c,
        Err(e) => {
            eprintln!("kinehand-service: {e}");
            return ExitCode::from(ServiceError::Config(e).exit_code());
        }
    };
    match run(config) {
        Ok(summary) => {
            print!("{summary}");
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("kinehand-service: {e}");
            ExitCode::from(e.exit_code())
        }
    }
}

/// The whole program: start, print `ready` on stdout, serve until SIGINT/SIGTERM (a second
/// one exits at once) or `run-seconds`, then drain and return the summary.
pub fn run(config: Config) -> Result<Summary, ServiceError> {
    let run_for = config.run_seconds.map(Duration::from_secs_f64);
    let handle = Service::start(config)?;
    let stop = handle.stop_flag();
    for signal in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        // Registered first, so it sees the flag of an earlier signal: the second one exits.
        signal_hook::flag::register_conditional_shutdown(signal, 1, Arc::clone(&stop))
            .and_then(|_| signal_hook::flag::register(signal, Arc::clone(&stop)))
            .map_err(|e| ServiceError::Thread(format!("cannot handle signal {signal}: {e}")))?;
    }
    println!("ready");
    let started = Instant::now();
    while !stop.load(Ordering::SeqCst) && handle.is_running() {
        if run_for.is_some_and(|d| started.elapsed() >= d) {
            info!("run-seconds reached");
            break;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    if stop.load(Ordering::SeqCst) {
        info!("stop requested; draining");
    }
    handle.join()
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::fmt::Write;

    #[test]
    fn text_buf_cuts_at_63_bytes_on_a_char_boundary_and_flattens_lines() {
        let mut t = TextBuf::new();
        write!(t, "line one\nline two").unwrap();
        assert_eq!(t.as_str(), "line one line two");
        let mut t = TextBuf::new();
        write!(t, "{}", "é".repeat(40)).unwrap();
        assert_eq!(t.as_str().len(), 62);
        assert!(t.as_str().chars().all(|c| c == 'é'));
        assert_eq!(first_line("a: b\nException raised from x\n"), "a: b");
    }
}
