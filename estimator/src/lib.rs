//! The estimator: an exported cascade (`training/`, TorchScript through tch) on pre-processed
//! frames, turned into hand poses in camera millimetres.
//!
//! A model folder holds `cascade.pt` and `manifest.json` (written by
//! `python -m kinehand_training.train`). The module maps a batch of 176×176 crops to
//! `(out, t, α_z, s)`: Λ (61) or 21 joints (63) in the normalized frame, and the cascade's
//! translation (mm), in-plane angle (rad) and hand scale. The estimator then runs, per frame:
//!
//! 1. FKINE on Λ (Rust, [`kinehand_hand`]) — or takes the Direct variant's joints as they are;
//! 2. the paper's back-transform `j = R_z(α)·(s·j̃) + t` into the cube frame;
//! 3. the cube frame's inverse `R_CAM⁻¹·j + COM` into camera millimetres.
//!
//! It also expresses Λ in the camera frame (base pose composed with the back-transform and the
//! cube frame, lengths multiplied by s), so `FKINE(params_camera)` is the camera-frame pose.
//! Loading checks the manifest against what this code expects and runs a warm-up batch, so a
//! missing, corrupt or mismatched model fails at load with a clear [`EstimatorError`].

mod manifest;

use kinehand_depth::window::{
    cut_into_patches, sample_window, SourcePlanes, WindowPose, WindowShape,
};
pub use kinehand_depth::window::{pool_depth2, HALF_PX, INPUT_LEN, INPUT_PX, QUARTER_PX};
pub use manifest::{Entry, HandednessNet, Kind, Manifest, Net, Patches, Stage, Variant};

use kinehand_depth::preprocess::CubeFrame;
use kinehand_hand::fkine::{HandModel, Joints};
use kinehand_hand::params::{HandParams, N_PARAMS};
use kinehand_hand::shape::back_transform;
use nalgebra::{Rotation3, Vector3};
use std::path::{Path, PathBuf};
use std::time::Instant;
use thiserror::Error;

fn elapsed_ns(since: Instant) -> u64 {
    since.elapsed().as_nanos() as u64
}

#[derive(Debug, Error)]
#[non_exhaustive]
pub enum EstimatorError {
    #[error("no model at {path}: {source}")]
    Missing {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: not a valid model manifest: {reason}")]
    Manifest { path: PathBuf, reason: String },
    #[error("{path}: the model does not match this build: {what} is {found}, expected {expected}")]
    Mismatch {
        path: PathBuf,
        what: &'static str,
        found: String,
        expected: String,
    },
    #[error("{path}: cannot load the TorchScript module (corrupt or not a cascade): {source}")]
    Load {
        path: PathBuf,
        source: tch::TchError,
    },
    #[error("the model's warm-up or forward pass failed: {0}")]
    Forward(#[from] tch::TchError),
    #[error("the model returned {0}")]
    BadOutput(String),
    #[error("the model returned a non-finite {output} value ({value} at index {index})")]
    NonFinite {
        output: &'static str,
        index: usize,
        value: f32,
    },
    #[error("{images} image values for {frames} frames (expected {INPUT_LEN} per frame)")]
    BatchShape { images: usize, frames: usize },
    #[error("batch of {frames} frames but {outputs} output slots")]
    OutputSlots { frames: usize, outputs: usize },
}

pub type Result<T> = std::result::Result<T, EstimatorError>;

/// Where and how the module runs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EstimatorOptions {
    pub device: tch::Device,
    /// Frames in the warm-up batch run at load (0: none).
    pub warmup_batch: usize,
}

impl Default for EstimatorOptions {
    fn default() -> Self {
        EstimatorOptions {
            device: tch::Device::Cpu,
            warmup_batch: 8,
        }
    }
}

/// One frame's result.
#[derive(Debug, Clone, PartialEq)]
pub struct Estimate {
    /// The 21 joints (HANDS 2017 order), camera frame, mm.
    pub joints_camera_mm: Joints,
    /// The same joints in the cube frame of the pre-processing (R_CAM·(p − COM)), mm.
    pub joints_cube_mm: Joints,
    /// Λ in the camera frame (FKINE of it gives `joints_camera_mm`); `None` for the Direct
    /// variant, which has no hand parameters.
    pub params_camera: Option<HandParams>,
    /// Λ as the ParamNet output it, in the normalized frame.
    pub params_normalized: Option<HandParams>,
    /// The cascade's translation estimate (cube frame, MMCP − COM), mm; 0 without BoxNet.
    pub t_mm: Vector3<f64>,
    /// The cascade's in-plane angle estimate, rad; 0 without RotNet.
    pub alpha_z_rad: f64,
    /// The cascade's hand scale estimate; 1 without ScaleNet.
    pub scale: f64,
}

impl Default for Estimate {
    fn default() -> Self {
        Estimate {
            joints_camera_mm: [Vector3::zeros(); 21],
            joints_cube_mm: [Vector3::zeros(); 21],
            params_camera: None,
            params_normalized: None,
            t_mm: Vector3::zeros(),
            alpha_z_rad: 0.0,
            scale: 1.0,
        }
    }
}

/// Where the last [`Estimator::estimate`] call spent its time, ns (whole batch): what the
/// service's stage histograms and the benches report as the cascade's profile.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct CascadeTimes {
    /// Pooling the crops by 2 and 4 ([`pool_depth2`]).
    pub pool_ns: u64,
    /// Sampling the windows and cutting inputs into patches ([`window`]), all stages.
    pub windows_ns: u64,
    /// Inside the TorchScript module, per stage (box, rot, scale, param; the whole module in
    /// `param` for the single-entry exports), with the tensors in and out.
    pub module_ns: [u64; 4],
    /// FKINE, the back-transform and Λ in the camera frame.
    pub post_ns: u64,
}

impl CascadeTimes {
    /// All of it.
    pub fn total_ns(&self) -> u64 {
        self.pool_ns + self.windows_ns + self.module_ns.iter().sum::<u64>() + self.post_ns
    }
}

/// A loaded model.
pub struct Estimator {
    /// Shared with the [`CacheWarmer`]s made from it.
    module: std::sync::Arc<tch::CModule>,
    /// The handedness classifier, when the manifest names one ([`Estimator::handedness`]).
    side_module: Option<std::sync::Arc<tch::CModule>>,
    manifest: Manifest,
    dir: PathBuf,
    model: HandModel,
    device: tch::Device,
    /// Host copies of the last batch's outputs (reused between calls).
    out: Vec<f32>,
    t: Vec<f32>,
    alpha: Vec<f32>,
    s: Vec<f32>,
    /// The batch pooled by 2 and 4 for [`Entry::ForwardPooled`] and [`Entry::Stages`]
    /// (reused between calls).
    half: Vec<f32>,
    quarter: Vec<f32>,
    /// A stage's input for [`Entry::Stages`]: the batch's windows in patch layout.
    stage_in: Vec<f32>,
    /// `quarter` and `half` of one frame split for the windows' sampling.
    planes: SourcePlanes,
    times: CascadeTimes,
    /// [`Estimator::handedness`]'s pooled crop, windows and logits (reused between calls).
    side_half: Vec<f32>,
    side_in: Vec<f32>,
    side_out: Vec<f32>,
}

impl std::fmt::Debug for Estimator {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Estimator")
            .field("dir", &self.dir)
            .field("name", &self.manifest.name)
            .field("device", &self.device)
            .finish()
    }
}

impl Estimator {
    /// Load `dir/manifest.json` and `dir/cascade.pt`, check them and run the warm-up.
    pub fn load(dir: impl AsRef<Path>, options: EstimatorOptions) -> Result<Estimator> {
        let dir = dir.as_ref().to_path_buf();
        let manifest = Manifest::read(&dir)?;
        let module = load_module(dir.join(&manifest.file), options.device)?;
        let side_module = match &manifest.handedness {
            Some(h) => Some(std::sync::Arc::new(load_module(
                dir.join(&h.file),
                options.device,
            )?)),
            None => None,
        };
        let mut e = Estimator::on(std::sync::Arc::new(module), manifest, dir, options.device);
        e.side_module = side_module;
        if options.warmup_batch > 0 {
            // Background everywhere: a valid input that exercises every stage.
            let n = options.warmup_batch;
            let images = vec![1.0f32; n * INPUT_LEN];
            let frame = CubeFrame::new(
                Vector3::new(0.0, 0.0, 500.0),
                kinehand_depth::preprocess::CubeConfig::default(),
            )
            .expect("a valid centre");
            let frames = vec![frame; n];
            let mut out = vec![Estimate::default(); n];
            e.estimate(&images, &frames, &mut out)?;
            if e.has_handedness() {
                let which: Vec<usize> = (0..n).collect();
                e.handedness(&images, &out, &which)?;
            }
        }
        Ok(e)
    }

    pub fn manifest(&self) -> &Manifest {
        &self.manifest
    }

    /// Another estimator on the same module (the same weights in memory, one copy for every
    /// worker: less for the caches to hold) with buffers of its own, so it can run on another
    /// thread at the same time (libtorch inference is read-only on the module).
    pub fn sharing(&self) -> Estimator {
        let mut e = Estimator::on(
            std::sync::Arc::clone(&self.module),
            self.manifest.clone(),
            self.dir.clone(),
            self.device,
        );
        e.side_module = self.side_module.clone();
        e
    }

    /// An estimator on a loaded module, with empty buffers.
    fn on(
        module: std::sync::Arc<tch::CModule>,
        manifest: Manifest,
        dir: PathBuf,
        device: tch::Device,
    ) -> Estimator {
        Estimator {
            module,
            side_module: None,
            manifest,
            dir,
            model: HandModel::default(),
            device,
            out: Vec::new(),
            t: Vec::new(),
            alpha: Vec::new(),
            s: Vec::new(),
            half: Vec::new(),
            quarter: Vec::new(),
            stage_in: Vec::new(),
            planes: SourcePlanes::default(),
            times: CascadeTimes::default(),
            side_half: Vec::new(),
            side_in: Vec::new(),
            side_out: Vec::new(),
        }
    }

    /// A handle that runs this estimator's module (the same weights in memory) on a
    /// background input from another thread: see [`CacheWarmer`].
    pub fn cache_warmer(&self) -> Result<CacheWarmer> {
        CacheWarmer::new(
            std::sync::Arc::clone(&self.module),
            &self.manifest,
            self.device,
        )
    }

    /// Whether the model has a handedness classifier ([`Estimator::handedness`]).
    pub fn has_handedness(&self) -> bool {
        self.side_module.is_some()
    }

    /// The handedness classifier on crops `which` of a batch that [`Estimator::estimate`]
    /// ran (`images` and `estimates` as it took and gave them): each crop pooled by 2, the
    /// ParamNet's window sampled at that crop's estimates t, α_z, s, scored as a right hand.
    /// The logits (> 0: right), one per index of `which`; the crop of a left hand run as it
    /// is (not mirrored) scores < 0. An error when the model has no classifier.
    pub fn handedness(
        &mut self,
        images: &[f32],
        estimates: &[Estimate],
        which: &[usize],
    ) -> Result<&[f32]> {
        let (Some(module), Some(h)) = (&self.side_module, &self.manifest.handedness) else {
            return Err(EstimatorError::BadOutput(
                "no handedness classifier in this model".into(),
            ));
        };
        let px = h.window_px;
        let n = which.len();
        if n == 0 {
            self.side_out.clear();
            return Ok(&self.side_out);
        }
        if let Some(&i) = which.iter().find(|&&i| i >= estimates.len()) {
            return Err(EstimatorError::OutputSlots {
                frames: i + 1,
                outputs: estimates.len(),
            });
        }
        if images.len() < estimates.len() * INPUT_LEN {
            return Err(EstimatorError::BatchShape {
                images: images.len(),
                frames: estimates.len(),
            });
        }
        let shape = WindowShape {
            px,
            patch: 1,
            half_mm: (0.5 * self.manifest.cube_edge_mm) as f32,
            window_mm: self.manifest.window_mm as f32,
        };
        self.side_half.resize(HALF_PX * HALF_PX, 0.0);
        self.side_in.resize(n * px * px, 0.0);
        for (&i, dst) in which.iter().zip(self.side_in.chunks_exact_mut(px * px)) {
            pool_depth2(
                &images[i * INPUT_LEN..(i + 1) * INPUT_LEN],
                INPUT_PX,
                &mut self.side_half,
            );
            self.planes.fill(&self.side_half, HALF_PX);
            let e = &estimates[i];
            let pose = WindowPose {
                t_mm: [e.t_mm.x as f32, e.t_mm.y as f32, e.t_mm.z as f32],
                alpha_rad: e.alpha_z_rad as f32,
                scale: e.scale as f32,
            };
            sample_window(&self.planes, &pose, &shape, dst);
        }
        let _guard = tch::no_grad_guard();
        let input = tch::Tensor::from_slice(&self.side_in)
            .view([n as i64, 1, px as i64, px as i64])
            .to_device(self.device);
        let out = module.forward_ts(&[input])?;
        copy_output(out, n, 1, "handedness", &mut self.side_out)?;
        Ok(&self.side_out)
    }

    /// Where the last [`Estimator::estimate`] spent its time.
    pub fn last_times(&self) -> &CascadeTimes {
        &self.times
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Run the cascade on a batch: `images` holds `frames.len()` crops of [`INPUT_LEN`] values
    /// (row-major, as [`kinehand_depth::preprocess::Crop::image`]), `frames` their cube frames;
    /// results go into `out[..frames.len()]`.
    pub fn estimate(
        &mut self,
        images: &[f32],
        frames: &[CubeFrame],
        out: &mut [Estimate],
    ) -> Result<()> {
        let b = frames.len();
        if images.len() != b * INPUT_LEN || b == 0 {
            return Err(EstimatorError::BatchShape {
                images: images.len(),
                frames: b,
            });
        }
        if out.len() < b {
            return Err(EstimatorError::OutputSlots {
                frames: b,
                outputs: out.len(),
            });
        }
        self.times = CascadeTimes::default();
        let t0 = Instant::now();
        self.forward(images, b)?;
        if self.manifest.entry != Entry::Stages {
            self.times.module_ns[3] = elapsed_ns(t0);
        }
        let t_post = Instant::now();
        let width = self.manifest.output_size;
        for (i, (frame, est)) in frames.iter().zip(out.iter_mut()).enumerate() {
            let raw = &self.out[i * width..(i + 1) * width];
            let t = Vector3::new(
                f64::from(self.t[3 * i]),
                f64::from(self.t[3 * i + 1]),
                f64::from(self.t[3 * i + 2]),
            );
            let alpha = f64::from(self.alpha[i]);
            let s = f64::from(self.s[i]);
            let normalized: Joints = match self.manifest.variant.kind {
                Kind::Direct => {
                    est.params_normalized = None;
                    est.params_camera = None;
                    std::array::from_fn(|j| {
                        Vector3::new(
                            f64::from(raw[3 * j]),
                            f64::from(raw[3 * j + 1]),
                            f64::from(raw[3 * j + 2]),
                        )
                    })
                }
                Kind::Fixed | Kind::Variable => {
                    let mut p = HandParams::default();
                    for (d, &v) in p.0.iter_mut().zip(raw) {
                        *d = f64::from(v);
                    }
                    let j = self.model.fkine(&p);
                    est.params_camera = Some(params_to_camera(&p, &t, alpha, s, frame));
                    est.params_normalized = Some(p);
                    j
                }
            };
            est.joints_cube_mm = back_transform(&normalized, &t, alpha, s);
            est.joints_camera_mm = est.joints_cube_mm.map(|j| frame.cube_to_camera(&j));
            est.t_mm = t;
            est.alpha_z_rad = alpha;
            est.scale = s;
        }
        self.times.post_ns = elapsed_ns(t_post);
        Ok(())
    }

    /// The module on `b` images; outputs into the host buffers, shapes and values checked.
    fn forward(&mut self, images: &[f32], b: usize) -> Result<()> {
        let _guard = tch::no_grad_guard();
        if self.manifest.entry == Entry::Stages {
            return self.forward_stages(images, b);
        }
        let result = match self.manifest.entry {
            Entry::Stages => unreachable!("handled above"),
            Entry::Forward => {
                let n = INPUT_PX as i64;
                let input = tch::Tensor::from_slice(images)
                    .view([b as i64, n, n])
                    .to_device(self.device);
                self.module.forward_is(&[tch::IValue::Tensor(input)])?
            }
            Entry::ForwardPooled => {
                self.pool(images, b);
                let tensor = |data: &[f32], px: usize| {
                    tch::Tensor::from_slice(data)
                        .view([b as i64, 1, px as i64, px as i64])
                        .to_device(self.device)
                };
                let half = tch::IValue::Tensor(tensor(&self.half, HALF_PX));
                let quarter = tch::IValue::Tensor(tensor(&self.quarter, QUARTER_PX));
                self.module.method_is("forward_pooled", &[half, quarter])?
            }
        };
        let tensors = match result {
            tch::IValue::Tuple(v) if v.len() == 4 => v,
            other => {
                return Err(EstimatorError::BadOutput(format!(
                    "{} (expected a tuple of 4 tensors: out, t, alpha, s)",
                    describe(&other)
                )))
            }
        };
        let width = self.manifest.output_size;
        let expected: [(usize, &str); 4] = [(width, "out"), (3, "t"), (1, "alpha"), (1, "s")];
        let bufs: [&mut Vec<f32>; 4] = [&mut self.out, &mut self.t, &mut self.alpha, &mut self.s];
        for ((value, (per, name)), buf) in tensors.into_iter().zip(expected).zip(bufs) {
            let tch::IValue::Tensor(tensor) = value else {
                return Err(EstimatorError::BadOutput(format!("{name} is not a tensor")));
            };
            copy_output(tensor, b, per, name, buf)?;
        }
        Ok(())
    }
}

impl Estimator {
    /// The batch pooled by 2 (`half`) and by 4 (`quarter`), as the cascade's `sources`.
    fn pool(&mut self, images: &[f32], b: usize) {
        let (h, q) = (HALF_PX * HALF_PX, QUARTER_PX * QUARTER_PX);
        self.half.resize(b * h, 0.0);
        self.quarter.resize(b * q, 0.0);
        for ((image, half), quarter) in images
            .chunks_exact(INPUT_LEN)
            .zip(self.half.chunks_exact_mut(h))
            .zip(self.quarter.chunks_exact_mut(q))
        {
            pool_depth2(image, INPUT_PX, half);
            pool_depth2(half, HALF_PX, quarter);
        }
    }

    /// [`Entry::Stages`]: pool, then per stage sample its windows here and run its network,
    /// each stage on the estimates of the ones before (t = 0, α = 0, s = 1 for a stage the
    /// variant does not have).
    fn forward_stages(&mut self, images: &[f32], b: usize) -> Result<()> {
        let t0 = Instant::now();
        self.pool(images, b);
        self.times.pool_ns = elapsed_ns(t0);
        let m = &self.manifest;
        let variant = m.variant.clone();
        let patches = m.patches;
        let half_mm = (0.5 * m.cube_edge_mm) as f32;
        let window_mm = m.window_mm as f32;
        let (aux_px, crop_px, width) = (m.aux_px, m.crop_px, m.output_size);
        let shape = |px: usize, patch: usize| WindowShape {
            px,
            patch,
            half_mm,
            window_mm,
        };
        self.t.clear();
        self.t.resize(3 * b, 0.0);
        self.alpha.clear();
        self.alpha.resize(b, 0.0);
        self.s.clear();
        self.s.resize(b, 1.0);
        let q = QUARTER_PX * QUARTER_PX;
        if variant.has(Stage::Box) {
            let t0 = Instant::now();
            self.stage_in.resize(b * q, 0.0);
            for (src, dst) in self
                .quarter
                .chunks_exact(q)
                .zip(self.stage_in.chunks_exact_mut(q))
            {
                cut_into_patches(src, QUARTER_PX, patches.box_net, dst);
            }
            let t1 = Instant::now();
            self.times.windows_ns += (t1 - t0).as_nanos() as u64;
            let input = StageInput::new(&self.stage_in, b, QUARTER_PX, patches.box_net);
            run_stage(
                &self.module,
                self.device,
                "box_stage",
                input,
                3,
                "t",
                &mut self.t,
            )?;
            self.times.module_ns[0] = elapsed_ns(t1);
        }
        let pose = |t: &[f32], alpha: &[f32], s: &[f32], i: usize| WindowPose {
            t_mm: [t[3 * i], t[3 * i + 1], t[3 * i + 2]],
            alpha_rad: alpha[i],
            scale: s[i],
        };
        for (k, stage, name, output) in [
            (1, Stage::Rot, "rot_stage", "alpha"),
            (2, Stage::Scale, "scale_stage", "s"),
        ] {
            if !variant.has(stage) {
                continue;
            }
            let t0 = Instant::now();
            let patch = if stage == Stage::Rot {
                patches.rot
            } else {
                patches.scale
            };
            let n = aux_px * aux_px;
            self.stage_in.resize(b * n, 0.0);
            for (i, (src, dst)) in self
                .quarter
                .chunks_exact(q)
                .zip(self.stage_in.chunks_exact_mut(n))
                .enumerate()
            {
                // Rot sees the window at (t, 0, 1) (α is still 0 then), Scale at (t, α, 1).
                let mut p = pose(&self.t, &self.alpha, &self.s, i);
                p.scale = 1.0;
                self.planes.fill(src, QUARTER_PX);
                sample_window(&self.planes, &p, &shape(aux_px, patch), dst);
            }
            let t1 = Instant::now();
            self.times.windows_ns += (t1 - t0).as_nanos() as u64;
            let input = StageInput::new(&self.stage_in, b, aux_px, patch);
            let out = if stage == Stage::Rot {
                &mut self.alpha
            } else {
                &mut self.s
            };
            run_stage(&self.module, self.device, name, input, 1, output, out)?;
            self.times.module_ns[k] = elapsed_ns(t1);
        }
        let t0 = Instant::now();
        let (h, n) = (HALF_PX * HALF_PX, crop_px * crop_px);
        self.stage_in.resize(b * n, 0.0);
        for (i, (src, dst)) in self
            .half
            .chunks_exact(h)
            .zip(self.stage_in.chunks_exact_mut(n))
            .enumerate()
        {
            let p = pose(&self.t, &self.alpha, &self.s, i);
            self.planes.fill(src, HALF_PX);
            sample_window(&self.planes, &p, &shape(crop_px, patches.param), dst);
        }
        let t1 = Instant::now();
        self.times.windows_ns += (t1 - t0).as_nanos() as u64;
        let input = StageInput::new(&self.stage_in, b, crop_px, patches.param);
        run_stage(
            &self.module,
            self.device,
            "param_stage",
            input,
            width,
            "out",
            &mut self.out,
        )?;
        self.times.module_ns[3] = elapsed_ns(t1);
        Ok(())
    }
}

/// Pulls a module's weights back into the CPU caches from another thread.
///
/// At camera rates a worker's caches go cold between two frames (on the shared development
/// machine, in 1–5 ms even while the core spins: the weights come back from memory at about
/// 13 GB/s instead of 60 GB/s from L3), and the cascade of a lone frame takes twice its
/// back-to-back time. Run on an idle core while the worker pre-processes a frame, one pass over
/// a background input reads the weights in the cascade's own order just ahead of the worker
/// (the module is shared, so they are the same bytes; inference is read-only and libtorch
/// modules may run on several threads at once). The results are thrown away.
pub struct CacheWarmer {
    module: std::sync::Arc<tch::CModule>,
    /// (entry, inputs) per call of one pass.
    calls: Vec<(&'static str, Vec<tch::Tensor>)>,
}

impl std::fmt::Debug for CacheWarmer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("CacheWarmer")
            .field("calls", &self.calls.len())
            .finish()
    }
}

impl CacheWarmer {
    fn new(
        module: std::sync::Arc<tch::CModule>,
        m: &Manifest,
        device: tch::Device,
    ) -> Result<CacheWarmer> {
        let ones = |shape: &[i64]| tch::Tensor::ones(shape, tch::kind::FLOAT_CPU).to_device(device);
        let background = |px: usize, patch: usize| {
            let side = (px / patch) as i64;
            vec![ones(&[1, (patch * patch) as i64, side, side])]
        };
        let mut calls = Vec::new();
        match m.entry {
            Entry::Stages => {
                let v = &m.variant;
                if v.has(Stage::Box) {
                    calls.push(("box_stage", background(QUARTER_PX, m.patches.box_net)));
                }
                if v.has(Stage::Rot) {
                    calls.push(("rot_stage", background(m.aux_px, m.patches.rot)));
                }
                if v.has(Stage::Scale) {
                    calls.push(("scale_stage", background(m.aux_px, m.patches.scale)));
                }
                calls.push(("param_stage", background(m.crop_px, m.patches.param)));
            }
            // (older exports: their own entries, which take the whole crop)
            Entry::Forward => calls.push((
                "forward",
                vec![ones(&[1, INPUT_PX as i64, INPUT_PX as i64])],
            )),
            Entry::ForwardPooled => calls.push((
                "forward_pooled",
                vec![
                    ones(&[1, 1, HALF_PX as i64, HALF_PX as i64]),
                    ones(&[1, 1, QUARTER_PX as i64, QUARTER_PX as i64]),
                ],
            )),
        }
        let w = CacheWarmer { module, calls };
        w.warm()?;
        Ok(w)
    }

    /// One pass over the weights (about one batch-1 cascade of work).
    pub fn warm(&self) -> Result<()> {
        let _guard = tch::no_grad_guard();
        for (method, inputs) in &self.calls {
            if let [input] = inputs.as_slice() {
                let _ = self.module.method_ts(method, std::slice::from_ref(input))?;
            } else {
                let inputs: Vec<tch::IValue> = inputs
                    .iter()
                    .map(|t| tch::IValue::Tensor(t.shallow_clone()))
                    .collect();
                self.module.method_is(method, &inputs)?;
            }
        }
        Ok(())
    }
}

/// A batch of stage inputs: `b` windows of `px × px` values cut into `patch × patch` patches.
struct StageInput<'a> {
    data: &'a [f32],
    shape: [i64; 4],
}

impl<'a> StageInput<'a> {
    fn new(data: &'a [f32], b: usize, px: usize, patch: usize) -> Self {
        let side = (px / patch) as i64;
        StageInput {
            data: &data[..b * px * px],
            shape: [b as i64, (patch * patch) as i64, side, side],
        }
    }
}

/// Runs one stage entry of the module and copies its (B, per) or (B,) output into `out`,
/// checking its shape and that every value is finite.
fn run_stage(
    module: &tch::CModule,
    device: tch::Device,
    method: &str,
    input: StageInput,
    per: usize,
    name: &'static str,
    out: &mut Vec<f32>,
) -> Result<()> {
    let b = input.shape[0] as usize;
    let tensor = tch::Tensor::from_slice(input.data)
        .view(input.shape)
        .to_device(device);
    let result = module.method_ts(method, &[tensor])?;
    copy_output(result, b, per, name, out)
}

/// A (B, per) or (B,) output tensor into `out` (resized to B × per), shape and values checked.
/// A TorchScript file of the model folder: [`EstimatorError::Missing`] when it is not there,
/// [`EstimatorError::Load`] when libtorch cannot load it.
fn load_module(path: PathBuf, device: tch::Device) -> Result<tch::CModule> {
    if let Err(source) = std::fs::metadata(&path) {
        return Err(EstimatorError::Missing { path, source });
    }
    tch::CModule::load_on_device(&path, device)
        .map_err(|source| EstimatorError::Load { path, source })
}

fn copy_output(
    tensor: tch::Tensor,
    b: usize,
    per: usize,
    name: &'static str,
    out: &mut Vec<f32>,
) -> Result<()> {
    let numel = tensor.numel();
    if tensor.size().first().copied() != Some(b as i64) || numel != b * per {
        return Err(EstimatorError::BadOutput(format!(
            "{name} of shape {:?}, expected {b} × {per}",
            tensor.size()
        )));
    }
    let tensor = tensor
        .to_device(tch::Device::Cpu)
        .to_kind(tch::Kind::Float)
        .contiguous();
    out.resize(numel, 0.0);
    tensor.f_copy_data(out, numel)?;
    if let Some(k) = out.iter().position(|v| !v.is_finite()) {
        return Err(EstimatorError::NonFinite {
            output: name,
            index: k,
            value: out[k],
        });
    }
    Ok(())
}

fn describe(v: &tch::IValue) -> String {
    match v {
        tch::IValue::Tensor(t) => format!("one tensor of shape {:?}", t.size()),
        tch::IValue::Tuple(v) => format!("a tuple of {}", v.len()),
        _ => "something else".to_string(),
    }
}

/// Λ in the normalized frame → Λ in the camera frame: the base pose composed with
/// `R_CAM⁻¹ · (R_z(α)·s·(·) + t) + COM`, base vectors and bones multiplied by s, angles kept.
pub fn params_to_camera(
    p: &HandParams,
    t: &Vector3<f64>,
    alpha: f64,
    s: f64,
    frame: &CubeFrame,
) -> HandParams {
    let rz = Rotation3::from_axis_angle(&Vector3::z_axis(), alpha);
    let to_camera = frame.r_cam.inverse() * rz;
    let mut q = *p;
    let base_cube = rz * (p.base_translation() * s) + t;
    let base = frame.cube_to_camera(&base_cube);
    let rot = to_camera * p.base_rotation();
    let axis = rot.scaled_axis();
    q.0[0..3].copy_from_slice(base.as_slice());
    q.0[3..6].copy_from_slice(axis.as_slice());
    for v in &mut q.0[6..36] {
        *v *= s;
    }
    debug_assert_eq!(q.0.len(), N_PARAMS);
    q
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pooling_averages_measured_pixels_and_needs_two_of_four() {
        let bg = 1.0;
        #[rustfmt::skip]
        let src = [
            0.2, 0.4,   bg, -0.5,
            0.6, bg,    bg,  bg,
            f32::NAN, 0.1, -1.0, -0.5,
            bg, 0.3,    0.0,  0.5,
        ];
        let mut dst = [0.0f32; 4];
        pool_depth2(&src, 4, &mut dst);
        // three measured: their mean; one: background; NaN is not measured; four: their mean
        assert_eq!(
            dst,
            [(0.2f32 + 0.4 + 0.6) / 3.0, 1.0, (0.1f32 + 0.3) / 2.0, -0.25]
        );
        // a value at the threshold counts as background
        let edge = [0.999, 0.999, 0.5, 0.5];
        let mut one = [0.0f32];
        pool_depth2(&edge, 2, &mut one);
        assert_eq!(one, [0.5]);
    }
}
