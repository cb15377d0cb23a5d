//! The service's configuration: a TOML file (kebab-case keys, unknown keys rejected) with one
//! command-line override per key, checked as a whole before anything starts.
//!
//! ```toml
//! model-dir = "models/default"
//! prefix = "kinehand"
//! streams = [0, 1]
//! workers = 2
//! max-batch = 32         # only while every worker is busy: then batches pay
//! batch-window-us = 0     # a free worker takes what is queued now, never waits for more
//! latency-budget-ms = 20
//! newest-first = []       # streams whose older queued frames give way to their newest
//! smooth = []             # streams whose joints are One Euro filtered (docs/SMOOTHING.md)
//! max-hands = 2           # hands tracked per stream (1 or 2; docs/DESIGN.md §5, "Two hands")
//! left-hands = []         # streams that show one hand, a left one (no estimate needed)
//! right-hands = []        # streams that show one hand, a right one
//! detect-interval-ms = 200 # while fewer than max-hands are tracked, look for another this often
//! lock-shape-after = 90   # confident frames of a hand before its shape is locked (0: off;
//! lock-shape-confidence = 0.5 #                        docs/DESIGN.md §5, "Shape lock-in")
//! lock-shape-refine = "ik" # or "fkine": how a frame is re-posed with the locked shape
//! # shapes = [{ stream = 0, file = "alice.json" }]  # a known user's shape, locked at once
//! worker-nice = 0         # nice value of the worker threads (above 0: receiver and
//!                         # publisher wake up ahead of a busy worker)
//! pin-workers = false     # pin worker i to CPU i (mod the CPUs this process may use)
//! share-model = true      # one copy of the model's weights for all workers (the
//!                         # searcher for another hand has its own)
//! warm-caches = false     # an idle service re-runs the weights on a helper thread when a
//!                         # frame arrives (p50 −0.3 ms at camera rates, +50 % CPU)
//! device = "cpu"          # or "cuda"
//! torch-threads = 1
//! spin = false
//! stats-interval-ms = 1000
//! frame-memory-mib = 256  # frame buffers the service may hold, all streams (each stream
//!                         # gets an equal share); frames past it are answered `late`
//! # run-seconds = 30      # exit after this long (tools, tests)
//! ```
//!
//! Every key is optional; [`Config::default`] holds the defaults above. Overrides from the
//! command line ([`Overrides`]) win over the file. The defaults are latency-first, as measured
//! with `kinehand bench` on the project's 2-core machine (docs/PERFORMANCE.md): two workers of
//! one libtorch thread keep both cores busy; a worker that is free takes every frame queued at
//! that moment (up to `max-batch`) and starts at once, so a lone frame never waits for a batch
//! to fill, and batches form only while every worker is busy — which is when they pay. A
//! `batch-window-us` above 0 brings back waiting for more frames (throughput over latency).

use std::path::{Path, PathBuf};
use std::time::Duration;

use serde::{Deserialize, Serialize};

/// Most streams one service serves: each costs a subscriber, a results publisher and their
/// shared memory.
pub const MAX_STREAMS: usize = 64;
/// Most worker threads.
pub const MAX_WORKERS: usize = 64;
/// Largest inference batch.
pub const MAX_BATCH: usize = 256;
/// Longest batch window (1 s: longer is never useful under any budget).
pub const MAX_BATCH_WINDOW_US: u64 = 1_000_000;
/// Largest latency budget (one minute).
pub const MAX_LATENCY_BUDGET_MS: f64 = 60_000.0;
/// Largest frame memory budget, MiB (64 GiB).
pub const MAX_FRAME_MEMORY_MIB: u64 = 65_536;
/// Longest prefix: the longest service name it makes (`{prefix}/stream/4294967295/results`)
/// stays within iceoryx2's 255 bytes.
pub const MAX_PREFIX_LEN: usize = 200;

/// Where the cascade runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum Device {
    /// libtorch on the CPU.
    #[default]
    Cpu,
    /// The first CUDA device (`tch::Device::Cuda(0)`); the service refuses to start without one.
    Cuda,
}

impl std::fmt::Display for Device {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Device::Cpu => "cpu",
            Device::Cuda => "cuda",
        })
    }
}

/// The whole configuration. See the [module docs](self) for the file format.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields, default)]
pub struct Config {
    /// The exported model: a folder with `manifest.json` and `cascade.pt`.
    pub model_dir: PathBuf,
    /// The iceoryx2 service-name prefix (`kinehand` in production; tests use unique ones).
    pub prefix: String,
    /// Stream ids served, each with its own frames and results services.
    pub streams: Vec<u32>,
    /// Inference worker threads, each with its own copy of the model.
    pub workers: usize,
    /// Largest batch a worker runs through the cascade at once.
    pub max_batch: usize,
    /// How long a worker waits for more frames after the first of a batch, µs (measured from
    /// the first frame's arrival, so a frame that already waited is not held back further);
    /// 0: it takes what is queued and starts.
    pub batch_window_us: u64,
    /// A frame older than this (capture → the moment a worker would start on it) is answered
    /// `late` without inference, ms.
    pub latency_budget_ms: f64,
    /// Streams served newest-first (AR: only the latest pose matters): when a worker takes
    /// frames, an older frame of such a stream taken with a newer one is answered `late`
    /// (`superseded`) without any work.
    pub newest_first: Vec<u32>,
    /// Streams whose published joints are smoothed with the client's One Euro filter
    /// (`kinehand_client::smoothing`, default settings; docs/SMOOTHING.md), in frame order by
    /// capture time. Λ and the error against ground truth stay those of the raw estimate.
    pub smooth: Vec<u32>,
    /// Hands tracked per stream, 1 or 2 ([`kinehand_proto::MAX_HANDS`]).
    pub max_hands: usize,
    /// Streams that show one hand, declared left: every pose is a left hand's (the frame's
    /// handedness hint is not needed and not estimated).
    pub left_hands: Vec<u32>,
    /// Streams that show one hand, declared right.
    pub right_hands: Vec<u32>,
    /// While a stream has fewer hands tracked than `max-hands`, a frame looks for another
    /// hand (a second automatic localization, once the frame is answered) at most this often,
    /// ms; 0: every frame.
    pub detect_interval_ms: u64,
    /// Confident frames of a hand whose regressed shapes are collected before the hand's
    /// shape is locked to their median (0: no lock-in; at most
    /// [`MAX_LOCK_FRAMES`](crate::shape_lock::MAX_LOCK_FRAMES)); docs/DESIGN.md §5.
    pub lock_shape_after: usize,
    /// A frame counts toward the lock-in when its confidence is at least this (0 to 1).
    pub lock_shape_confidence: f32,
    /// How a frame is re-posed with the locked shape.
    pub lock_shape_refine: crate::shape_lock::LockRefine,
    /// Stored shapes of known users, per stream: locked from the first frame.
    pub shapes: Vec<StoredShape>,
    /// Nice value of the worker threads, 0 to 19. Above 0 the short receiver and publisher
    /// threads (and the application's own) get the CPU first when a busy worker shares it.
    pub worker_nice: i32,
    /// Pin worker i to the i-th CPU this process may run on (mod their number).
    pub pin_workers: bool,
    /// All workers run one copy of the model (its weights once in memory, so the caches hold
    /// one copy, not one per worker); `false`: each worker loads its own.
    pub share_model: bool,
    /// When a frame arrives at a service with no frame in work, a helper thread runs the
    /// model once on a background input while the worker pre-processes the frame, so the
    /// weights are back in the caches when the worker needs them (at camera rates the caches
    /// go cold between frames). Needs `share-model`. Off by default: it lowers p50 by about
    /// 0.3 ms at 30 and 90 FPS but not p99, and costs half as much CPU again
    /// (docs/PERFORMANCE.md).
    pub warm_caches: bool,
    /// How long an idle worker polls the job queue before it sleeps, µs (0: it sleeps at
    /// once). Polling keeps its core out of idle states and its caches warm, at the cost of
    /// that core.
    pub worker_spin_us: u64,
    /// A tracked frame is pre-processed only within the last pose's pixel box grown by this
    /// margin, mm (0: the whole image of the cube, as for untracked frames).
    pub track_window_mm: f64,
    /// Where the cascade runs.
    pub device: Device,
    /// libtorch intra-op threads per worker.
    pub torch_threads: usize,
    /// Busy-poll the frame subscribers instead of sleeping on their events (lowest latency,
    /// one core spent on polling).
    pub spin: bool,
    /// How often statistics are published on the stats service and logged, ms.
    pub stats_interval_ms: u64,
    /// The frame memory budget, MiB: the pixel buffers the service holds (queued, in work and
    /// pooled for reuse), all streams together. Each stream may use an equal share; a frame
    /// that would exceed it is answered `late` (`memory-budget`) at once. The default holds
    /// every buffer the queue and the workers can use at 640×480 (about 200 frames, 117 MiB)
    /// with room to spare, and bounds a producer of 4096×4096 frames (32 MiB each) to eight.
    pub frame_memory_mib: u64,
    /// Exit (cleanly, with the summary) after this many seconds; `None`: run until a signal.
    pub run_seconds: Option<f64>,
}

impl Default for Config {
    fn default() -> Self {
        Config {
            model_dir: PathBuf::from("models/default"),
            prefix: kinehand_proto::DEFAULT_PREFIX.to_owned(),
            streams: vec![0],
            workers: 2,
            max_batch: 32,
            batch_window_us: 0,
            latency_budget_ms: 20.0,
            newest_first: Vec::new(),
            smooth: Vec::new(),
            max_hands: 2,
            left_hands: Vec::new(),
            right_hands: Vec::new(),
            detect_interval_ms: 200,
            lock_shape_after: 90,
            lock_shape_confidence: 0.5,
            lock_shape_refine: crate::shape_lock::LockRefine::Ik,
            shapes: Vec::new(),
            worker_nice: 0,
            pin_workers: false,
            share_model: true,
            warm_caches: false,
            worker_spin_us: 0,
            track_window_mm: 0.0,
            device: Device::Cpu,
            torch_threads: 1,
            spin: false,
            stats_interval_ms: 1000,
            frame_memory_mib: 256,
            run_seconds: None,
        }
    }
}

/// A known user's shape for a stream: a JSON file `{"shape": [30 numbers]}`, Λ[6..36] in
/// DESIGN.md §2 order, mm (e.g. `params[6..36]` of a result after lock-in).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StoredShape {
    /// The stream.
    pub stream: u32,
    /// The shape file.
    pub file: PathBuf,
}

impl std::str::FromStr for StoredShape {
    type Err = String;

    /// `STREAM=FILE`.
    fn from_str(s: &str) -> Result<Self, String> {
        let (stream, file) = s
            .split_once('=')
            .ok_or_else(|| format!("{s:?} is not STREAM=FILE"))?;
        let stream = stream
            .parse()
            .map_err(|_| format!("{stream:?} is not a stream id"))?;
        Ok(StoredShape {
            stream,
            file: PathBuf::from(file),
        })
    }
}

/// The stored shape file's content.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct ShapeFile {
    shape: Vec<f64>,
}

impl StoredShape {
    /// Reads and checks the shape: 30 finite values inside the anatomical bounds
    /// (docs/HAND_MODEL.md, "Anatomical shapes").
    pub fn load(&self) -> Result<kinehand_hand::params::HandShape, ConfigError> {
        let bad = |reason: String| ConfigError::Invalid {
            key: "shapes",
            value: self.file.display().to_string(),
            reason,
        };
        let text = std::fs::read_to_string(&self.file).map_err(|e| bad(e.to_string()))?;
        let f: ShapeFile = serde_json::from_str(&text).map_err(|e| bad(e.to_string()))?;
        let mut shape = kinehand_hand::params::HandShape::default();
        if f.shape.len() != shape.0.len() || !f.shape.iter().all(|v| v.is_finite()) {
            return Err(bad(format!(
                "\"shape\" must be {} finite numbers (Λ[6..36], mm), got {}",
                shape.0.len(),
                f.shape.len()
            )));
        }
        shape.0.copy_from_slice(&f.shape);
        if let Some(v) = kinehand_hand::anatomy::ShapeBounds::anatomical().check(&shape, 1e-6) {
            return Err(bad(format!("not a possible hand: {v}")));
        }
        Ok(shape)
    }
}

/// What is wrong with a configuration.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file could not be read.
    #[error("cannot read the config file {path}: {source}")]
    Read {
        /// The file.
        path: PathBuf,
        /// Why.
        #[source]
        source: std::io::Error,
    },
    /// The file is not valid TOML or has unknown keys or values of the wrong type.
    #[error("config file {path}: {message}")]
    Parse {
        /// The file (`<string>` when parsed from text).
        path: PathBuf,
        /// toml's message, on one line.
        message: String,
    },
    /// A value is out of range.
    #[error("config: {key} = {value}: {reason}")]
    Invalid {
        /// The kebab-case key.
        key: &'static str,
        /// The value found.
        value: String,
        /// What it must be.
        reason: String,
    },
}

/// Command-line overrides, one per key; `None` keeps the file's (or the default) value.
#[derive(Debug, Clone, Default, PartialEq, clap::Args)]
pub struct Overrides {
    /// The exported model folder (manifest.json, cascade.pt).
    #[arg(long, value_name = "DIR")]
    pub model_dir: Option<PathBuf>,
    /// iceoryx2 service-name prefix.
    #[arg(long, value_name = "PREFIX")]
    pub prefix: Option<String>,
    /// Stream ids, comma separated (e.g. 0,1).
    #[arg(long, value_name = "IDS", value_delimiter = ',')]
    pub streams: Option<Vec<u32>>,
    /// How the service runs the cascade.
    #[command(flatten)]
    pub tuning: Tuning,
    /// Stats interval, ms.
    #[arg(long, value_name = "MS")]
    pub stats_interval_ms: Option<u64>,
    /// Frame memory budget, MiB (all streams).
    #[arg(long, value_name = "MIB")]
    pub frame_memory_mib: Option<u64>,
    /// Exit after this many seconds.
    #[arg(long, value_name = "S")]
    pub run_seconds: Option<f64>,
}

/// The overrides of how the service runs the cascade: the options `kinehand demo` and
/// `kinehand bench` pass through to the service they start ([`Tuning::to_args`]).
#[derive(Debug, Clone, Default, PartialEq, clap::Args)]
pub struct Tuning {
    /// Inference worker threads.
    #[arg(long, value_name = "N")]
    pub workers: Option<usize>,
    /// Largest inference batch.
    #[arg(long, value_name = "N")]
    pub max_batch: Option<usize>,
    /// Batch window, µs.
    #[arg(long, value_name = "US")]
    pub batch_window_us: Option<u64>,
    /// Latency budget, ms (older frames are answered `late`).
    #[arg(long, value_name = "MS")]
    pub latency_budget_ms: Option<f64>,
    /// Streams served newest-first, comma separated (older queued frames answered
    /// `late`/superseded).
    #[arg(long, value_name = "IDS", value_delimiter = ',')]
    pub newest_first: Option<Vec<u32>>,
    /// Streams whose joints are One Euro filtered, comma separated (Λ and the ground-truth
    /// error stay raw).
    #[arg(long, value_name = "IDS", value_delimiter = ',')]
    pub smooth: Option<Vec<u32>>,
    /// Hands tracked per stream (1 or 2).
    #[arg(long, value_name = "N")]
    pub max_hands: Option<usize>,
    /// Streams that show one left hand, comma separated.
    #[arg(long, value_name = "IDS", value_delimiter = ',')]
    pub left_hands: Option<Vec<u32>>,
    /// Streams that show one right hand, comma separated.
    #[arg(long, value_name = "IDS", value_delimiter = ',')]
    pub right_hands: Option<Vec<u32>>,
    /// How often a stream with fewer hands than max-hands looks for another, ms.
    #[arg(long, value_name = "MS")]
    pub detect_interval_ms: Option<u64>,
    /// Confident frames before a hand's shape is locked in (0: off).
    #[arg(long, value_name = "N")]
    pub lock_shape_after: Option<usize>,
    /// Least confidence of a frame that counts toward the lock-in.
    #[arg(long, value_name = "C")]
    pub lock_shape_confidence: Option<f32>,
    /// How frames are re-posed with the locked shape (fkine or ik).
    #[arg(long, value_name = "HOW")]
    pub lock_shape_refine: Option<crate::shape_lock::LockRefine>,
    /// A known user's shape for a stream, STREAM=FILE (repeatable).
    #[arg(long = "shape", value_name = "STREAM=FILE")]
    pub shapes: Option<Vec<StoredShape>>,
    /// Nice value of the worker threads (0 to 19).
    #[arg(long, value_name = "N", allow_negative_numbers = true)]
    pub worker_nice: Option<i32>,
    /// Pin worker i to CPU i (`--pin-workers`, or `--pin-workers false`).
    #[arg(long, value_name = "BOOL", num_args = 0..=1, default_missing_value = "true")]
    pub pin_workers: Option<bool>,
    /// One copy of the model for all workers (`--share-model false`: one per worker).
    #[arg(long, value_name = "BOOL", num_args = 0..=1, default_missing_value = "true")]
    pub share_model: Option<bool>,
    /// Re-run the weights on a helper thread when a frame reaches an idle service
    /// (`--warm-caches`, or `--warm-caches false`).
    #[arg(long, value_name = "BOOL", num_args = 0..=1, default_missing_value = "true")]
    pub warm_caches: Option<bool>,
    /// How long an idle worker polls for a frame before it sleeps, µs.
    #[arg(long, value_name = "US")]
    pub worker_spin_us: Option<u64>,
    /// Pre-process a tracked frame only within the last pose's box grown by this, mm (0:
    /// the whole cube).
    #[arg(long, value_name = "MM")]
    pub track_window_mm: Option<f64>,
    /// cpu or cuda.
    #[arg(long, value_name = "DEVICE")]
    pub device: Option<Device>,
    /// libtorch intra-op threads per worker.
    #[arg(long, value_name = "N")]
    pub torch_threads: Option<usize>,
    /// Busy-poll instead of event waits (`--spin`, or `--spin false`).
    #[arg(long, value_name = "BOOL", num_args = 0..=1, default_missing_value = "true")]
    pub spin: Option<bool>,
}

impl Tuning {
    /// Whether no override is set.
    pub fn is_empty(&self) -> bool {
        *self == Tuning::default()
    }

    /// The `kinehand-service` flags that set these overrides.
    pub fn to_args(&self) -> Vec<String> {
        let mut a = Vec::new();
        let mut push = |flag: &str, v: Option<String>| {
            if let Some(v) = v {
                a.push(flag.to_owned());
                a.push(v);
            }
        };
        push("--workers", self.workers.map(|v| v.to_string()));
        push("--max-batch", self.max_batch.map(|v| v.to_string()));
        push(
            "--batch-window-us",
            self.batch_window_us.map(|v| v.to_string()),
        );
        push(
            "--latency-budget-ms",
            self.latency_budget_ms.map(|v| v.to_string()),
        );
        push(
            "--newest-first",
            self.newest_first.as_ref().map(|ids| {
                ids.iter()
                    .map(|i| i.to_string())
                    .collect::<Vec<_>>()
                    .join(",")
            }),
        );
        push(
            "--smooth",
            self.smooth.as_ref().map(|ids| {
                ids.iter()
                    .map(|i| i.to_string())
                    .collect::<Vec<_>>()
                    .join(",")
            }),
        );
        push("--max-hands", self.max_hands.map(|v| v.to_string()));
        let ids = |v: &Option<Vec<u32>>| {
            v.as_ref().map(|ids| {
                ids.iter()
                    .map(|i| i.to_string())
                    .collect::<Vec<_>>()
                    .join(",")
            })
        };
        push("--left-hands", ids(&self.left_hands));
        push("--right-hands", ids(&self.right_hands));
        push(
            "--detect-interval-ms",
            self.detect_interval_ms.map(|v| v.to_string()),
        );
        push(
            "--lock-shape-after",
            self.lock_shape_after.map(|v| v.to_string()),
        );
        push(
            "--lock-shape-confidence",
            self.lock_shape_confidence.map(|v| v.to_string()),
        );
        push(
            "--lock-shape-refine",
            self.lock_shape_refine.map(|v| {
                match v {
                    crate::shape_lock::LockRefine::Fkine => "fkine",
                    crate::shape_lock::LockRefine::Ik => "ik",
                }
                .to_owned()
            }),
        );
        for s in self.shapes.iter().flatten() {
            push(
                "--shape",
                Some(format!("{}={}", s.stream, s.file.display())),
            );
        }
        push("--worker-nice", self.worker_nice.map(|v| v.to_string()));
        push("--pin-workers", self.pin_workers.map(|v| v.to_string()));
        push("--share-model", self.share_model.map(|v| v.to_string()));
        push("--warm-caches", self.warm_caches.map(|v| v.to_string()));
        push(
            "--worker-spin-us",
            self.worker_spin_us.map(|v| v.to_string()),
        );
        push(
            "--track-window-mm",
            self.track_window_mm.map(|v| v.to_string()),
        );
        push("--device", self.device.map(|v| v.to_string()));
        push("--torch-threads", self.torch_threads.map(|v| v.to_string()));
        push("--spin", self.spin.map(|v| v.to_string()));
        a
    }
}

/// The command line of `kinehand-service`.
#[derive(Debug, Clone, clap::Parser)]
#[command(
    name = "kinehand-service",
    version,
    about = "The kinehand hand-tracking service: depth frames in over iceoryx2, hand poses out"
)]
pub struct Cli {
    /// A TOML config file (kebab-case keys, see the crate docs); flags override it.
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Overrides of the config file's keys.
    #[command(flatten)]
    pub overrides: Overrides,
}

impl Cli {
    /// The configuration this command line asks for: the file (or the defaults), then the
    /// overrides, validated.
    pub fn config(&self) -> Result<Config, ConfigError> {
        let base = match &self.config {
            Some(path) => Config::from_file(path)?,
            None => Config::default(),
        };
        let config = base.with_overrides(&self.overrides);
        config.validate()?;
        Ok(config)
    }
}

impl Config {
    /// Parses TOML text (not validated: see [`Config::validate`]).
    pub fn from_toml(text: &str) -> Result<Config, ConfigError> {
        Self::parse(text, Path::new("<string>"))
    }

    /// Reads and parses a TOML file (not validated).
    pub fn from_file(path: &Path) -> Result<Config, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
            path: path.to_owned(),
            source,
        })?;
        Self::parse(&text, path)
    }

    fn parse(text: &str, path: &Path) -> Result<Config, ConfigError> {
        toml::from_str(text).map_err(|e| {
            let place = e.span().map(|span| {
                let before = &text[..span.start.min(text.len())];
                let line = before.matches('\n').count() + 1;
                let column = before.len() - before.rfind('\n').map_or(0, |i| i + 1) + 1;
                format!("line {line}, column {column}: ")
            });
            ConfigError::Parse {
                path: path.to_owned(),
                message: format!("{}{}", place.unwrap_or_default(), one_line(e.message())),
            }
        })
    }

    /// This configuration with the overrides that are set applied.
    pub fn with_overrides(mut self, o: &Overrides) -> Config {
        fn set<T: Clone>(dst: &mut T, src: &Option<T>) {
            if let Some(v) = src {
                *dst = v.clone();
            }
        }
        set(&mut self.model_dir, &o.model_dir);
        set(&mut self.prefix, &o.prefix);
        set(&mut self.streams, &o.streams);
        set(&mut self.workers, &o.tuning.workers);
        set(&mut self.max_batch, &o.tuning.max_batch);
        set(&mut self.batch_window_us, &o.tuning.batch_window_us);
        set(&mut self.latency_budget_ms, &o.tuning.latency_budget_ms);
        set(&mut self.newest_first, &o.tuning.newest_first);
        set(&mut self.smooth, &o.tuning.smooth);
        set(&mut self.max_hands, &o.tuning.max_hands);
        set(&mut self.left_hands, &o.tuning.left_hands);
        set(&mut self.right_hands, &o.tuning.right_hands);
        set(&mut self.detect_interval_ms, &o.tuning.detect_interval_ms);
        set(&mut self.lock_shape_after, &o.tuning.lock_shape_after);
        set(
            &mut self.lock_shape_confidence,
            &o.tuning.lock_shape_confidence,
        );
        set(&mut self.lock_shape_refine, &o.tuning.lock_shape_refine);
        set(&mut self.shapes, &o.tuning.shapes);
        set(&mut self.worker_nice, &o.tuning.worker_nice);
        set(&mut self.pin_workers, &o.tuning.pin_workers);
        set(&mut self.share_model, &o.tuning.share_model);
        set(&mut self.warm_caches, &o.tuning.warm_caches);
        set(&mut self.worker_spin_us, &o.tuning.worker_spin_us);
        set(&mut self.track_window_mm, &o.tuning.track_window_mm);
        set(&mut self.device, &o.tuning.device);
        set(&mut self.torch_threads, &o.tuning.torch_threads);
        set(&mut self.spin, &o.tuning.spin);
        set(&mut self.stats_interval_ms, &o.stats_interval_ms);
        set(&mut self.frame_memory_mib, &o.frame_memory_mib);
        if o.run_seconds.is_some() {
            self.run_seconds = o.run_seconds;
        }
        self
    }

    /// Checks every value; the first problem found is the error.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let invalid = |key: &'static str, value: String, reason: &str| {
            Err(ConfigError::Invalid {
                key,
                value,
                reason: reason.to_owned(),
            })
        };
        if self.model_dir.as_os_str().is_empty() {
            return invalid("model-dir", "\"\"".into(), "must name a folder");
        }
        let p = &self.prefix;
        if p.is_empty() || p.len() > MAX_PREFIX_LEN {
            return invalid(
                "prefix",
                format!("{p:?}"),
                &format!("must be 1 to {MAX_PREFIX_LEN} bytes long"),
            );
        }
        if p.chars().any(|c| c.is_control() || c.is_whitespace()) {
            return invalid(
                "prefix",
                format!("{p:?}"),
                "must not hold whitespace or control characters",
            );
        }
        let s = &self.streams;
        if s.is_empty() || s.len() > MAX_STREAMS {
            return invalid(
                "streams",
                format!("{s:?}"),
                &format!("must list 1 to {MAX_STREAMS} stream ids"),
            );
        }
        let mut sorted = s.clone();
        sorted.sort_unstable();
        if sorted.windows(2).any(|w| w[0] == w[1]) {
            return invalid("streams", format!("{s:?}"), "stream ids must be distinct");
        }
        if !(1..=MAX_WORKERS).contains(&self.workers) {
            return invalid(
                "workers",
                self.workers.to_string(),
                &format!("must be 1 to {MAX_WORKERS}"),
            );
        }
        if !(1..=MAX_BATCH).contains(&self.max_batch) {
            return invalid(
                "max-batch",
                self.max_batch.to_string(),
                &format!("must be 1 to {MAX_BATCH}"),
            );
        }
        if self.batch_window_us > MAX_BATCH_WINDOW_US {
            return invalid(
                "batch-window-us",
                self.batch_window_us.to_string(),
                &format!("must be at most {MAX_BATCH_WINDOW_US}"),
            );
        }
        let b = self.latency_budget_ms;
        if !(b.is_finite() && b > 0.0 && b <= MAX_LATENCY_BUDGET_MS) {
            return invalid(
                "latency-budget-ms",
                b.to_string(),
                &format!("must be above 0 and at most {MAX_LATENCY_BUDGET_MS}"),
            );
        }
        if let Some(id) = self.newest_first.iter().find(|id| !s.contains(id)) {
            return invalid(
                "newest-first",
                format!("{:?}", self.newest_first),
                &format!("stream {id} is not served (streams = {s:?})"),
            );
        }
        if let Some(id) = self.smooth.iter().find(|id| !s.contains(id)) {
            return invalid(
                "smooth",
                format!("{:?}", self.smooth),
                &format!("stream {id} is not served (streams = {s:?})"),
            );
        }
        if !(1..=kinehand_proto::MAX_HANDS).contains(&self.max_hands) {
            return invalid(
                "max-hands",
                self.max_hands.to_string(),
                &format!("must be 1 to {}", kinehand_proto::MAX_HANDS),
            );
        }
        for (key, ids) in [
            ("left-hands", &self.left_hands),
            ("right-hands", &self.right_hands),
        ] {
            if let Some(id) = ids.iter().find(|id| !s.contains(id)) {
                return invalid(
                    key,
                    format!("{ids:?}"),
                    &format!("stream {id} is not served (streams = {s:?})"),
                );
            }
        }
        if let Some(id) = self
            .left_hands
            .iter()
            .find(|id| self.right_hands.contains(id))
        {
            return invalid(
                "left-hands",
                format!("{:?}", self.left_hands),
                &format!("stream {id} is declared both left and right"),
            );
        }
        if self.detect_interval_ms > 60_000 {
            return invalid(
                "detect-interval-ms",
                self.detect_interval_ms.to_string(),
                "must be at most 60000",
            );
        }
        if self.lock_shape_after > crate::shape_lock::MAX_LOCK_FRAMES {
            return invalid(
                "lock-shape-after",
                self.lock_shape_after.to_string(),
                &format!(
                    "must be at most {} frames",
                    crate::shape_lock::MAX_LOCK_FRAMES
                ),
            );
        }
        if !(0.0..=1.0).contains(&self.lock_shape_confidence) {
            return invalid(
                "lock-shape-confidence",
                self.lock_shape_confidence.to_string(),
                "must be between 0 and 1",
            );
        }
        for (i, shape) in self.shapes.iter().enumerate() {
            if !s.contains(&shape.stream) {
                return invalid(
                    "shapes",
                    format!("{:?}", self.shapes),
                    &format!("stream {} is not served (streams = {s:?})", shape.stream),
                );
            }
            if self.shapes[..i].iter().any(|o| o.stream == shape.stream) {
                return invalid(
                    "shapes",
                    format!("{:?}", self.shapes),
                    &format!("stream {} has two shapes", shape.stream),
                );
            }
        }
        if self.worker_spin_us > MAX_BATCH_WINDOW_US {
            return invalid(
                "worker-spin-us",
                self.worker_spin_us.to_string(),
                &format!("must be at most {MAX_BATCH_WINDOW_US}"),
            );
        }
        let m = self.track_window_mm;
        if !(m.is_finite() && (0.0..=1000.0).contains(&m)) {
            return invalid("track-window-mm", m.to_string(), "must be 0 (off) to 1000");
        }
        if !(0..=19).contains(&self.worker_nice) {
            return invalid(
                "worker-nice",
                self.worker_nice.to_string(),
                "must be 0 to 19",
            );
        }
        if !(1..=256).contains(&self.torch_threads) {
            return invalid(
                "torch-threads",
                self.torch_threads.to_string(),
                "must be 1 to 256",
            );
        }
        if !(10..=3_600_000).contains(&self.stats_interval_ms) {
            return invalid(
                "stats-interval-ms",
                self.stats_interval_ms.to_string(),
                "must be 10 to 3600000",
            );
        }
        if !(1..=MAX_FRAME_MEMORY_MIB).contains(&self.frame_memory_mib) {
            return invalid(
                "frame-memory-mib",
                self.frame_memory_mib.to_string(),
                &format!("must be 1 to {MAX_FRAME_MEMORY_MIB}"),
            );
        }
        if let Some(r) = self.run_seconds {
            if !(r.is_finite() && r > 0.0) {
                return invalid("run-seconds", r.to_string(), "must be above 0");
            }
        }
        Ok(())
    }

    /// The frame memory budget in bytes, and each stream's share of it.
    pub fn frame_memory_bytes(&self) -> (u64, u64) {
        let total = self.frame_memory_mib << 20;
        (total, total / self.streams.len().max(1) as u64)
    }

    /// The latency budget in ns.
    pub fn latency_budget_ns(&self) -> u64 {
        (self.latency_budget_ms * 1e6) as u64
    }

    /// The batch window.
    pub fn batch_window(&self) -> Duration {
        Duration::from_micros(self.batch_window_us)
    }

    /// Capacity of the queue in front of the workers: `2 × max-batch × workers` frames,
    /// enough for every worker's next full batch while each runs one. A deeper queue would
    /// only hold frames that the budget answers `late` when their turn comes.
    pub fn queue_capacity(&self) -> usize {
        2 * self.max_batch * self.workers
    }
}

/// Error text of a library (toml, tch) on one line.
pub(crate) fn one_line(text: &str) -> String {
    text.split('\n')
        .map(str::trim)
        .filter(|l| !l.is_empty())
        .collect::<Vec<_>>()
        .join(" ")
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    fn parse_cli(args: &[&str]) -> Cli {
        Cli::try_parse_from(std::iter::once("kinehand-service").chain(args.iter().copied()))
            .expect("parses")
    }

    #[test]
    fn kebab_case_keys_parse_and_unset_keys_take_the_defaults() {
        let c = Config::from_toml(
            r#"
            model-dir = "/m"
            streams = [0, 3]
            max-batch = 8
            batch-window-us = 250
            latency-budget-ms = 12.5
            device = "cuda"
            torch-threads = 2
            spin = true
            stats-interval-ms = 500
            run-seconds = 3
            "#,
        )
        .unwrap();
        c.validate().unwrap();
        assert_eq!(c.model_dir, PathBuf::from("/m"));
        assert_eq!(c.streams, vec![0, 3]);
        assert_eq!(c.max_batch, 8);
        assert_eq!(c.batch_window_us, 250);
        assert_eq!(c.latency_budget_ms, 12.5);
        assert_eq!(c.device, Device::Cuda);
        assert_eq!(c.torch_threads, 2);
        assert!(c.spin);
        assert_eq!(c.stats_interval_ms, 500);
        assert_eq!(c.run_seconds, Some(3.0));
        // Unset: defaults.
        assert_eq!(c.prefix, "kinehand");
        assert_eq!(c.workers, 2);
        // An integer budget is fine too.
        let c = Config::from_toml("latency-budget-ms = 20").unwrap();
        assert_eq!(c.latency_budget_ms, 20.0);
        assert_eq!(Config::from_toml("").unwrap(), Config::default());
        Config::default().validate().unwrap();
    }

    #[test]
    fn unknown_keys_and_snake_case_are_rejected() {
        for text in ["max_batch = 4", "workerz = 2", "[section]\nworkers = 2"] {
            let e = Config::from_toml(text).unwrap_err();
            assert!(matches!(e, ConfigError::Parse { .. }), "{text}: {e}");
            assert!(!e.to_string().contains('\n'), "one line: {e}");
        }
        let e = Config::from_toml("max_batch = 4").unwrap_err().to_string();
        assert!(e.contains("max_batch"), "{e}");
        // Wrong types too.
        assert!(Config::from_toml("workers = \"two\"").is_err());
        assert!(Config::from_toml("device = \"tpu\"").is_err());
        assert!(Config::from_toml("streams = [-1]").is_err());
    }

    #[test]
    fn invalid_values_are_rejected_with_the_key() {
        let cases: &[(&str, &str)] = &[
            ("streams = []", "streams"),
            ("streams = [1, 1]", "streams"),
            ("workers = 0", "workers"),
            ("max-batch = 0", "max-batch"),
            ("max-batch = 100000", "max-batch"),
            ("batch-window-us = 5000000", "batch-window-us"),
            ("latency-budget-ms = 0", "latency-budget-ms"),
            ("latency-budget-ms = -3", "latency-budget-ms"),
            ("latency-budget-ms = nan", "latency-budget-ms"),
            ("torch-threads = 0", "torch-threads"),
            ("stats-interval-ms = 1", "stats-interval-ms"),
            ("run-seconds = 0", "run-seconds"),
            ("prefix = \"\"", "prefix"),
            ("prefix = \"a b\"", "prefix"),
            ("model-dir = \"\"", "model-dir"),
            ("newest-first = [3]", "newest-first"),
            ("smooth = [3]", "smooth"),
            ("lock-shape-after = 257", "lock-shape-after"),
            ("lock-shape-confidence = 1.5", "lock-shape-confidence"),
            ("lock-shape-confidence = nan", "lock-shape-confidence"),
            ("shapes = [{ stream = 3, file = \"a.json\" }]", "shapes"),
            (
                "shapes = [{ stream = 0, file = \"a.json\" }, { stream = 0, file = \"b.json\" }]",
                "shapes",
            ),
        ];
        for (text, key) in cases {
            let c = Config::from_toml(text).unwrap();
            match c.validate() {
                Err(ConfigError::Invalid { key: k, .. }) => assert_eq!(k, *key, "{text}"),
                other => panic!("{text}: {other:?}"),
            }
        }
        let long = format!("prefix = \"{}\"", "p".repeat(MAX_PREFIX_LEN + 1));
        assert!(Config::from_toml(&long).unwrap().validate().is_err());
    }

    #[test]
    fn a_stored_shape_loads_when_it_is_a_possible_hand_and_says_why_not_otherwise() {
        let dir = std::env::temp_dir().join(format!("kinehand-shape-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let typical = kinehand_hand::params::HandShape::typical_adult();
        let write = |name: &str, text: String| {
            let path = dir.join(name);
            std::fs::write(&path, text).unwrap();
            "0=".to_owned() + path.to_str().unwrap()
        };
        let ok = write(
            "ok.json",
            format!("{{\"shape\": {:?}}}", typical.0.to_vec()),
        );
        let stored: StoredShape = ok.parse().unwrap();
        assert_eq!(stored.stream, 0);
        assert_eq!(stored.load().unwrap(), typical);

        let mut tiny = typical;
        tiny.0[15] = 0.5; // a 0.5 mm bone
        let cases = [
            write("short.json", "{\"shape\": [1.0, 2.0]}".into()),
            write(
                "bones.json",
                format!("{{\"shape\": {:?}}}", tiny.0.to_vec()),
            ),
            write("other.json", "{\"joints\": []}".into()),
            "0=/nonexistent/kinehand-shape.json".into(),
        ];
        for case in cases {
            let s: StoredShape = case.parse().unwrap();
            match s.load() {
                Err(ConfigError::Invalid { key: "shapes", .. }) => {}
                other => panic!("{case}: {other:?}"),
            }
        }
        assert!("zero=a.json".parse::<StoredShape>().is_err());
        assert!("a.json".parse::<StoredShape>().is_err());
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn command_line_overrides_win_over_the_file() {
        let dir =
            std::env::temp_dir().join(format!("kinehand-service-config-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let file = dir.join("service.toml");
        std::fs::write(
            &file,
            "model-dir = \"/from-file\"\nworkers = 3\nstreams = [5]\nspin = true\nmax-batch = 4\n",
        )
        .unwrap();
        let cli = parse_cli(&[
            "--config",
            file.to_str().unwrap(),
            "--workers",
            "2",
            "--streams",
            "0,1",
            "--spin",
            "false",
            "--latency-budget-ms",
            "7.5",
            "--device",
            "cpu",
            "--run-seconds",
            "2",
        ]);
        let c = cli.config().unwrap();
        assert_eq!(
            c.model_dir,
            PathBuf::from("/from-file"),
            "kept from the file"
        );
        assert_eq!(c.max_batch, 4, "kept from the file");
        assert_eq!(c.workers, 2);
        assert_eq!(c.streams, vec![0, 1]);
        assert!(!c.spin);
        assert_eq!(c.latency_budget_ms, 7.5);
        assert_eq!(c.run_seconds, Some(2.0));
        // A bare --spin means true; the overrides are validated like the file.
        let c = parse_cli(&["--spin", "--model-dir", "/m"])
            .config()
            .unwrap();
        assert!(c.spin);
        assert_eq!(c.model_dir, PathBuf::from("/m"));
        assert!(matches!(
            parse_cli(&["--workers", "0"]).config(),
            Err(ConfigError::Invalid { key: "workers", .. })
        ));
        // A missing file names itself.
        let e = parse_cli(&["--config", "/nonexistent/k.toml"])
            .config()
            .unwrap_err();
        assert!(e.to_string().contains("/nonexistent/k.toml"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn tuning_flags_parse_back_to_the_same_overrides() {
        assert!(Tuning::default().to_args().is_empty());
        assert!(Tuning::default().is_empty());
        let t = Tuning {
            workers: Some(3),
            max_batch: Some(7),
            batch_window_us: Some(1500),
            latency_budget_ms: Some(12.5),
            newest_first: Some(vec![2, 5]),
            smooth: Some(vec![1]),
            max_hands: Some(1),
            left_hands: Some(vec![2]),
            right_hands: Some(vec![1, 5]),
            detect_interval_ms: Some(50),
            lock_shape_after: Some(30),
            lock_shape_confidence: Some(0.25),
            lock_shape_refine: Some(crate::shape_lock::LockRefine::Ik),
            shapes: Some(vec![
                "0=a.json".parse().unwrap(),
                "2=/tmp/b c.json".parse().unwrap(),
            ]),
            worker_nice: Some(3),
            pin_workers: Some(true),
            share_model: Some(false),
            warm_caches: Some(false),
            worker_spin_us: Some(40),
            track_window_mm: Some(60.0),
            device: Some(Device::Cuda),
            torch_threads: Some(2),
            spin: Some(false),
        };
        assert!(!t.is_empty());
        let args = t.to_args();
        let flags: Vec<&str> = args.iter().map(String::as_str).collect();
        assert_eq!(parse_cli(&flags).overrides.tuning, t);
        // A set spin is written with its value, so `--spin false` survives the trip.
        let one = Tuning {
            spin: Some(true),
            ..Tuning::default()
        };
        assert_eq!(one.to_args(), ["--spin", "true"]);
        assert_eq!(parse_cli(&["--spin", "true"]).overrides.tuning, one);
    }

    #[test]
    fn hand_settings_are_checked() {
        let base = Config {
            streams: vec![0, 1],
            ..Config::default()
        };
        assert_eq!(base.max_hands, 2, "two hands by default");
        assert!(base.validate().is_ok());
        let bad = |c: Config, key: &str| {
            let e = c.validate().unwrap_err().to_string();
            assert!(e.contains(key), "{e}");
        };
        bad(
            Config {
                max_hands: 3,
                ..base.clone()
            },
            "max-hands",
        );
        bad(
            Config {
                max_hands: 0,
                ..base.clone()
            },
            "max-hands",
        );
        bad(
            Config {
                left_hands: vec![4],
                ..base.clone()
            },
            "left-hands",
        );
        bad(
            Config {
                left_hands: vec![1],
                right_hands: vec![1],
                ..base.clone()
            },
            "both left and right",
        );
        let ok = Config {
            left_hands: vec![0],
            right_hands: vec![1],
            max_hands: 1,
            ..base
        };
        assert!(ok.validate().is_ok());
    }
}
