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

pub use manifest::{Entry, Kind, Manifest, Net, Stage, Variant};

use kinehand_data::preprocess::CubeFrame;
use kinehand_hand::fkine::{HandModel, Joints};
use kinehand_hand::params::{HandParams, N_PARAMS};
use kinehand_hand::shape::back_transform;
use nalgebra::{Rotation3, Vector3};
use std::path::{Path, PathBuf};
use thiserror::Error;

/// Side of the input crops, pixels (SPEC §4).
pub const INPUT_PX: usize = 176;
/// Values per input crop.
pub const INPUT_LEN: usize = INPUT_PX * INPUT_PX;
/// The crop pooled by 2: the ParamNet window's source.
pub const HALF_PX: usize = INPUT_PX / 2;
/// The crop pooled by 4: BoxNet's input and the Rot/ScaleNet windows' source.
pub const QUARTER_PX: usize = INPUT_PX / 4;

/// A value below this is a measured depth; background is +1 (the cascade's own threshold,
/// training/kinehand_training/geometry.py `pool_depth`).
const MEASURED_BELOW: f32 = (1.0f64 - 1e-3) as f32;

/// Average-pools an `n`×`n` depth image by 2 over measured pixels only, exactly as the
/// cascade's `pool_depth(x, 2)` (same sums in the same order, so the same bits): a 2×2 block
/// with fewer than 2 measured pixels is background (+1), else the mean of its measured ones.
/// Non-finite pixels count as not measured. `dst` holds (n/2)² values.
pub fn pool_depth2(src: &[f32], n: usize, dst: &mut [f32]) {
    let m = n / 2;
    debug_assert!(src.len() >= n * n && dst.len() >= m * m);
    let take = |v: f32| -> (f32, f32) {
        if v < MEASURED_BELOW {
            (v, 1.0)
        } else {
            (0.0, 0.0)
        }
    };
    for (j, out_row) in dst[..m * m].chunks_exact_mut(m).enumerate() {
        let top = &src[2 * j * n..2 * j * n + n];
        let bottom = &src[(2 * j + 1) * n..(2 * j + 1) * n + n];
        for (i, out) in out_row.iter_mut().enumerate() {
            let (a, wa) = take(top[2 * i]);
            let (b, wb) = take(top[2 * i + 1]);
            let (c, wc) = take(bottom[2 * i]);
            let (d, wd) = take(bottom[2 * i + 1]);
            // (columns first, then rows: the graph's order of the strided sums)
            let depth = (a + b) + (c + d);
            let weight = (wa + wb) + (wc + wd);
            *out = if weight < 2.0 { 1.0 } else { depth / weight };
        }
    }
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

/// A loaded model.
pub struct Estimator {
    module: tch::CModule,
    manifest: Manifest,
    dir: PathBuf,
    model: HandModel,
    device: tch::Device,
    /// Host copies of the last batch's outputs (reused between calls).
    out: Vec<f32>,
    t: Vec<f32>,
    alpha: Vec<f32>,
    s: Vec<f32>,
    /// The batch pooled by 2 and 4 for [`Entry::ForwardPooled`] (reused between calls).
    half: Vec<f32>,
    quarter: Vec<f32>,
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
        let pt = dir.join(&manifest.file);
        if let Err(source) = std::fs::metadata(&pt) {
            return Err(EstimatorError::Missing { path: pt, source });
        }
        let module = tch::CModule::load_on_device(&pt, options.device).map_err(|source| {
            EstimatorError::Load {
                path: pt.clone(),
                source,
            }
        })?;
        let mut e = Estimator {
            module,
            manifest,
            dir,
            model: HandModel::default(),
            device: options.device,
            out: Vec::new(),
            t: Vec::new(),
            alpha: Vec::new(),
            s: Vec::new(),
            half: Vec::new(),
            quarter: Vec::new(),
        };
        if options.warmup_batch > 0 {
            // Background everywhere: a valid input that exercises every stage.
            let n = options.warmup_batch;
            let images = vec![1.0f32; n * INPUT_LEN];
            let frame = CubeFrame::new(
                Vector3::new(0.0, 0.0, 500.0),
                kinehand_data::preprocess::CubeConfig::default(),
            )
            .expect("a valid centre");
            let frames = vec![frame; n];
            let mut out = vec![Estimate::default(); n];
            e.estimate(&images, &frames, &mut out)?;
        }
        Ok(e)
    }

    pub fn manifest(&self) -> &Manifest {
        &self.manifest
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Run the cascade on a batch: `images` holds `frames.len()` crops of [`INPUT_LEN`] values
    /// (row-major, as [`kinehand_data::preprocess::Crop::image`]), `frames` their cube frames;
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
        self.forward(images, b)?;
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
        Ok(())
    }

    /// The module on `b` images; outputs into the host buffers, shapes and values checked.
    fn forward(&mut self, images: &[f32], b: usize) -> Result<()> {
        let _guard = tch::no_grad_guard();
        let result = match self.manifest.entry {
            Entry::Forward => {
                let n = INPUT_PX as i64;
                let input = tch::Tensor::from_slice(images)
                    .view([b as i64, n, n])
                    .to_device(self.device);
                self.module.forward_is(&[tch::IValue::Tensor(input)])?
            }
            Entry::ForwardPooled => {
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
            let numel = tensor.numel();
            if tensor.size().first().copied() != Some(b as i64) || numel != b * per {
                return Err(EstimatorError::BadOutput(format!(
                    "{name} of shape {:?}, expected {b} × {per} (manifest output_size {width})",
                    tensor.size()
                )));
            }
            let tensor = tensor
                .to_device(tch::Device::Cpu)
                .to_kind(tch::Kind::Float)
                .contiguous();
            buf.resize(numel, 0.0);
            tensor.f_copy_data(buf, numel)?;
            if let Some(k) = buf.iter().position(|v| !v.is_finite()) {
                return Err(EstimatorError::NonFinite {
                    output: name,
                    index: k,
                    value: buf[k],
                });
            }
        }
        Ok(())
    }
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
