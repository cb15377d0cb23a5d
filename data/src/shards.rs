//! The training-set shard format: pre-processed samples as `.npy` arrays in one folder.
//!
//! A shard is the group of files `shard_NNNNN_<array>.npy` (index zero-padded to 5 digits,
//! counting from 0), every array with the same first dimension N (the shard's sample count;
//! every shard but the last holds exactly the writer's shard size). All arrays are C order,
//! little-endian, `.npy` version 1 (`numpy.load` reads them as they are):
//!
//! | array | dtype | shape | meaning |
//! |---|---|---|---|
//! | `images` | `<f4` | (N, 176, 176) | the pre-processed depth crop, row-major (row = cube y, down; column = cube x, right), values in [−1, 1], background +1 (see [`kinehand_depth::preprocess`]) |
//! | `joints_cube` | `<f4` | (N, 21, 3) | the 21 joints (HANDS 2017 order) in the cube frame `R_CAM·(p − COM)`, mm |
//! | `com` | `<f4` | (N, 3) | the hand centre (COM), camera frame, mm |
//! | `r_cam` | `<f4` | (N, 3, 3) | R_CAM, row-major: `cube = r_cam @ (p − com)` |
//! | `subject` | `<i4` | (N,) | subject (hand) id, for seen/unseen splits |
//! | `t` | `<f4` | (N, 3) | ground-truth translation MMCP − COM in the cube frame, mm |
//! | `alpha_z` | `<f4` | (N,) | ground-truth in-plane angle of MTIP − MMCP from +x, rad |
//! | `scale` | `<f4` | (N,) | ground-truth hand scale s |
//! | `params` | `<f4` | (N, 61) | hand parameters Λ (DESIGN.md §2 order); a row of NaN where unknown |
//! | `has_params` | `\|u1` | (N,) | 1 where the `params` row is known, else 0 |
//!
//! [`ShardWriter`](crate::shards::ShardWriter) also writes `README.txt` into the folder: this table in plain text, plus
//! the shard size and, after [`ShardWriter::finish`](crate::shards::ShardWriter::finish), the shard and sample counts. Each array
//! is written to a `.partial` file and renamed when complete, so a crashed writer leaves no
//! complete-looking truncated array. [`read_shard`](crate::shards::read_shard) reads one shard back (checking dtypes and
//! shapes), [`shard_indices`](crate::shards::shard_indices) lists the shards present.

use std::fs::File;
use std::io::{BufReader, BufWriter};
use std::ops::Range;
use std::path::{Path, PathBuf};
use thiserror::Error;

/// Side of the square image, pixels.
pub const IMAGE_SIZE: usize = 176;
/// Joints per sample.
pub const JOINTS: usize = 21;
/// Hand parameters per sample.
pub const PARAMS: usize = 61;

/// The arrays of a shard, in file-name order of the module table.
pub const ARRAYS: [&str; 10] = [
    "images",
    "joints_cube",
    "com",
    "r_cam",
    "subject",
    "t",
    "alpha_z",
    "scale",
    "params",
    "has_params",
];

#[derive(Debug, Error)]
#[non_exhaustive]
pub enum ShardError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("the shard size must be at least 1")]
    ZeroShardSize,
    #[error("{dir} already holds shard files; write into an empty or new folder")]
    NotEmpty { dir: PathBuf },
    #[error("sample image has {found} values, expected {expected} (176×176)")]
    ImageLength { expected: usize, found: usize },
    #[error("{path}: dtype {found}, expected {expected}")]
    Dtype {
        path: PathBuf,
        expected: String,
        found: String,
    },
    #[error("{path}: shape {found:?}, expected {expected:?} (N = the shard's sample count)")]
    Shape {
        path: PathBuf,
        expected: Vec<u64>,
        found: Vec<u64>,
    },
    #[error("{path}: has_params[{row}] is {value}, expected 0 or 1")]
    BadFlag {
        path: PathBuf,
        row: usize,
        value: u8,
    },
}

pub type Result<T> = std::result::Result<T, ShardError>;

/// One training sample as stored in a shard.
#[derive(Debug, Clone, PartialEq)]
pub struct ShardSample {
    /// `IMAGE_SIZE²` values, row-major.
    pub image: Vec<f32>,
    pub joints_cube: [[f32; 3]; JOINTS],
    pub com: [f32; 3],
    /// Row-major.
    pub r_cam: [[f32; 3]; 3],
    pub subject: i32,
    pub t: [f32; 3],
    pub alpha_z: f32,
    pub scale: f32,
    /// Λ where known (stored as a NaN row with `has_params` 0 where not).
    pub params: Option<[f32; PARAMS]>,
}

/// Why [`SampleBuilder::build`] made no sample of a frame.
#[derive(Debug, Error)]
pub enum SampleError {
    /// The training-time centre could not be found from the labelled points.
    #[error("localization: {0}")]
    Localization(#[from] kinehand_depth::localize::LocalizeError),
    /// The crop could not be made around that centre.
    #[error("pre-processing: {0}")]
    Preprocess(#[from] kinehand_depth::preprocess::PreprocessError),
}

/// The one contract of a training sample, for every source (synthetic subjects, datasets):
/// the centre from the labelled points (as the paper does at training time), the
/// pre-processed crop around it, the 21 joints in the crop's cube frame, the cascade's
/// ground-truth t, α_z, s against the reference bone-length sum, and Λ where known. One per
/// thread: its buffers are reused.
pub struct SampleBuilder {
    localizer: kinehand_depth::localize::Localizer,
    pre: kinehand_depth::preprocess::Preprocessor,
    crop: kinehand_depth::preprocess::Crop,
    cube: kinehand_depth::preprocess::CubeConfig,
    box_margin_px: f64,
}

impl SampleBuilder {
    /// A builder for crops of `cube`.
    pub fn new(cube: kinehand_depth::preprocess::CubeConfig) -> Self {
        use kinehand_depth::localize::{LocalizeConfig, Localizer};
        use kinehand_depth::preprocess::{Crop, Preprocessor};
        let config = LocalizeConfig::default();
        SampleBuilder {
            box_margin_px: config.box_margin_px,
            localizer: Localizer::new(config),
            pre: Preprocessor::new(cube),
            crop: Crop::new(cube),
            cube,
        }
    }

    /// The sample of `frame`: centred from `centre_points` (the labelled points, camera mm),
    /// with `joints` (the 21 model joints, camera mm) as its labels.
    pub fn build(
        &mut self,
        frame: &kinehand_depth::DepthFrame,
        centre_points: &[nalgebra::Vector3<f64>],
        joints: &kinehand_hand::fkine::Joints,
        subject: i32,
        params: Option<&kinehand_hand::params::HandParams>,
        reference_bone_sum: f64,
    ) -> std::result::Result<ShardSample, SampleError> {
        let com = self.localizer.centre_from_joints(frame, centre_points)?;
        self.pre.run(frame, &com, &mut self.crop)?;
        Ok(self.sample(&com, joints, subject, params, reference_bone_sum))
    }

    /// [`SampleBuilder::build`] of a frame that is computed where it is read: before each
    /// step reads the frame, `fill(frame, columns, rows)` must make the frame's pixels in that
    /// half-open box final (a deferred synthetic frame: `kinehand_synth::Synthesizer::complete`).
    /// The boxes hold every pixel [`SampleBuilder::build`] reads, so the sample is the same,
    /// bit for bit, as `build` on the whole final frame: the box of the labelled points grown
    /// by the localizer's margin (and a pixel for its rounding), then the image of the cube
    /// around the centre found (a pixel more on every side). When a step fails before it reads
    /// pixels (bad points, a bad centre) no box is asked for and the error is `build`'s.
    #[allow(clippy::too_many_arguments)] // build's, and the fill
    pub fn build_lazy<F>(
        &mut self,
        frame: &mut kinehand_depth::DepthFrame,
        mut fill: F,
        centre_points: &[nalgebra::Vector3<f64>],
        joints: &kinehand_hand::fkine::Joints,
        subject: i32,
        params: Option<&kinehand_hand::params::HandParams>,
        reference_bone_sum: f64,
    ) -> std::result::Result<ShardSample, SampleError>
    where
        F: FnMut(&mut kinehand_depth::DepthFrame, Range<usize>, Range<usize>),
    {
        if let Some((cols, rows)) = points_window(frame, centre_points, self.box_margin_px) {
            fill(frame, cols, rows);
        }
        let com = self.localizer.centre_from_joints(frame, centre_points)?;
        if let Some((cols, rows)) = cube_window(frame, &com, self.cube) {
            fill(frame, cols, rows);
        }
        self.pre.run(frame, &com, &mut self.crop)?;
        Ok(self.sample(&com, joints, subject, params, reference_bone_sum))
    }

    /// The sample of the crop just made around `com`.
    fn sample(
        &self,
        com: &nalgebra::Vector3<f64>,
        joints: &kinehand_hand::fkine::Joints,
        subject: i32,
        params: Option<&kinehand_hand::params::HandParams>,
        reference_bone_sum: f64,
    ) -> ShardSample {
        let geo = &self.crop.geometry;
        let joints_cube = joints.map(|j| geo.camera_to_cube(&j));
        let gt = kinehand_hand::shape::ground_truth_transforms(
            &joints_cube,
            &nalgebra::Vector3::zeros(),
            reference_bone_sum,
        );
        let r = geo.r_cam.matrix();
        ShardSample {
            image: self.crop.image.clone(),
            joints_cube: joints_cube.map(|j| [j.x as f32, j.y as f32, j.z as f32]),
            com: [com.x as f32, com.y as f32, com.z as f32],
            r_cam: [0, 1, 2].map(|i| [0, 1, 2].map(|j| r[(i, j)] as f32)),
            subject,
            t: [gt.t_mm.x as f32, gt.t_mm.y as f32, gt.t_mm.z as f32],
            alpha_z: gt.alpha_z_rad as f32,
            scale: gt.scale as f32,
            params: params.map(|p| p.0.map(|v| v as f32)),
        }
    }
}

/// An inclusive pixel box (u0, u1, v0, v1) grown by a pixel on every side and clipped to
/// the frame, half-open; the whole frame when a bound is NaN.
fn grown_window(
    frame: &kinehand_depth::DepthFrame,
    (u0, u1, v0, v1): (f64, f64, f64, f64),
) -> Option<(Range<usize>, Range<usize>)> {
    let (w, h) = (frame.width(), frame.height());
    if w == 0 || h == 0 {
        return None;
    }
    if [u0, u1, v0, v1].iter().any(|x| x.is_nan()) {
        return Some((0..w, 0..h));
    }
    let clip = |x: f64, n: usize| x.clamp(0.0, n as f64 - 1.0) as usize;
    let cols = clip(u0.floor() - 1.0, w)..clip(u1.ceil() + 1.0, w) + 1;
    let rows = clip(v0.floor() - 1.0, h)..clip(v1.ceil() + 1.0, h) + 1;
    Some((cols, rows))
}

/// The pixels `Localizer::centre_from_joints(frame, points)` reads, and a pixel more: the
/// points' projected box grown by `margin` (it rounds the box's bounds; none for points it
/// refuses before reading).
fn points_window(
    frame: &kinehand_depth::DepthFrame,
    points: &[nalgebra::Vector3<f64>],
    margin: f64,
) -> Option<(Range<usize>, Range<usize>)> {
    if points.is_empty()
        || points
            .iter()
            .any(|j| !j.iter().all(|v| v.is_finite()) || j.z <= 0.0)
    {
        return None;
    }
    let mut b = (
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
    );
    for j in points {
        let p = frame.intrinsics.xyz_to_uvd(j);
        b = (b.0.min(p.x), b.1.max(p.x), b.2.min(p.y), b.3.max(p.y));
    }
    grown_window(
        frame,
        (b.0 - margin, b.1 + margin, b.2 - margin, b.3 + margin),
    )
}

/// The pixels `Preprocessor::run(frame, com)` reads, and a pixel more: the box of the cube's
/// projected corners (none for a centre it refuses before reading).
fn cube_window(
    frame: &kinehand_depth::DepthFrame,
    com: &nalgebra::Vector3<f64>,
    cube: kinehand_depth::preprocess::CubeConfig,
) -> Option<(Range<usize>, Range<usize>)> {
    let geo = kinehand_depth::preprocess::CubeFrame::new(*com, cube).ok()?;
    let half = cube.half_mm();
    let rt = geo.r_cam.inverse();
    let mut b = (
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
    );
    for corner in 0..8 {
        let c = nalgebra::Vector3::new(
            if corner & 1 == 0 { -half } else { half },
            if corner & 2 == 0 { -half } else { half },
            if corner & 4 == 0 { -half } else { half },
        );
        let mut p = rt * c + com;
        p.z = p.z.max(1.0);
        let q = frame.intrinsics.xyz_to_uvd(&p);
        b = (b.0.min(q.x), b.1.max(q.x), b.2.min(q.y), b.3.max(q.y));
    }
    grown_window(frame, b)
}

/// What a finished writer wrote.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ShardSummary {
    pub shards: usize,
    pub samples: usize,
    pub shard_size: usize,
}

/// The path of one array of one shard.
pub fn shard_path(dir: &Path, index: usize, array: &str) -> PathBuf {
    dir.join(format!("shard_{index:05}_{array}.npy"))
}

/// Buffers samples and writes a shard every `shard_size` of them; [`finish`](Self::finish)
/// writes the rest. Samples still buffered when a writer is dropped without `finish` are lost.
#[derive(Debug)]
pub struct ShardWriter {
    dir: PathBuf,
    shard_size: usize,
    buffer: Vec<ShardSample>,
    shards: usize,
    samples: usize,
}

impl ShardWriter {
    /// Creates `dir` (and its parents) if needed; it must not already hold `shard_*` files.
    pub fn create(dir: &Path, shard_size: usize) -> Result<Self> {
        if shard_size == 0 {
            return Err(ShardError::ZeroShardSize);
        }
        let io = |source| ShardError::Io {
            path: dir.to_path_buf(),
            source,
        };
        std::fs::create_dir_all(dir).map_err(io)?;
        for entry in std::fs::read_dir(dir).map_err(io)? {
            if entry
                .map_err(io)?
                .file_name()
                .to_string_lossy()
                .starts_with("shard_")
            {
                return Err(ShardError::NotEmpty {
                    dir: dir.to_path_buf(),
                });
            }
        }
        let w = ShardWriter {
            dir: dir.to_path_buf(),
            shard_size,
            buffer: Vec::with_capacity(shard_size),
            shards: 0,
            samples: 0,
        };
        w.write_readme(None)?;
        Ok(w)
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Shards written so far.
    pub fn shards_written(&self) -> usize {
        self.shards
    }

    /// Adds a sample; writes a shard when `shard_size` are buffered.
    pub fn push(&mut self, sample: ShardSample) -> Result<()> {
        let expected = IMAGE_SIZE * IMAGE_SIZE;
        if sample.image.len() != expected {
            return Err(ShardError::ImageLength {
                expected,
                found: sample.image.len(),
            });
        }
        self.buffer.push(sample);
        if self.buffer.len() == self.shard_size {
            self.flush()?;
        }
        Ok(())
    }

    /// Writes the buffered samples as a last (smaller) shard, if any, and the final README.
    pub fn finish(mut self) -> Result<ShardSummary> {
        if !self.buffer.is_empty() {
            self.flush()?;
        }
        let summary = ShardSummary {
            shards: self.shards,
            samples: self.samples,
            shard_size: self.shard_size,
        };
        self.write_readme(Some(summary))?;
        Ok(summary)
    }

    fn flush(&mut self) -> Result<()> {
        let b = &self.buffer;
        let n = b.len() as u64;
        let s = IMAGE_SIZE as u64;
        let i = self.shards;
        let d = &self.dir;
        write_npy_f32_rows(
            &shard_path(d, i, "images"),
            &[n, s, s],
            b.iter().map(|x| x.image.as_slice()),
        )?;
        write_npy(
            &shard_path(d, i, "joints_cube"),
            &[n, JOINTS as u64, 3],
            b.iter().flat_map(|x| x.joints_cube.into_iter().flatten()),
        )?;
        write_npy(
            &shard_path(d, i, "com"),
            &[n, 3],
            b.iter().flat_map(|x| x.com),
        )?;
        write_npy(
            &shard_path(d, i, "r_cam"),
            &[n, 3, 3],
            b.iter().flat_map(|x| x.r_cam.into_iter().flatten()),
        )?;
        write_npy(
            &shard_path(d, i, "subject"),
            &[n],
            b.iter().map(|x| x.subject),
        )?;
        write_npy(&shard_path(d, i, "t"), &[n, 3], b.iter().flat_map(|x| x.t))?;
        write_npy(
            &shard_path(d, i, "alpha_z"),
            &[n],
            b.iter().map(|x| x.alpha_z),
        )?;
        write_npy(&shard_path(d, i, "scale"), &[n], b.iter().map(|x| x.scale))?;
        write_npy(
            &shard_path(d, i, "params"),
            &[n, PARAMS as u64],
            b.iter()
                .flat_map(|x| x.params.unwrap_or([f32::NAN; PARAMS])),
        )?;
        write_npy(
            &shard_path(d, i, "has_params"),
            &[n],
            b.iter().map(|x| u8::from(x.params.is_some())),
        )?;
        self.shards += 1;
        self.samples += b.len();
        self.buffer.clear();
        Ok(())
    }

    fn write_readme(&self, summary: Option<ShardSummary>) -> Result<()> {
        let path = self.dir.join("README.txt");
        let mut text = String::from(README);
        text.push_str(&format!("\nshard size: {}\n", self.shard_size));
        match summary {
            Some(s) => text.push_str(&format!(
                "shards: {} (shard_00000 .. shard_{:05})\nsamples: {}\n",
                s.shards,
                s.shards.saturating_sub(1),
                s.samples
            )),
            None => text.push_str("status: being written (no final counts yet)\n"),
        }
        std::fs::write(&path, text).map_err(|source| ShardError::Io { path, source })
    }
}

const README: &str = "\
kinehand training shards

A shard is the group of files shard_NNNNN_<array>.npy (NNNNN from 00000). All arrays of a
shard share the first dimension N (its sample count; every shard but the last holds exactly
the shard size). C order, little-endian; numpy.load reads them.

array        dtype  shape          meaning
images       <f4    (N, 176, 176)  pre-processed depth crop, rows = cube y (down), columns =
                                   cube x (right), values in [-1, 1], background +1
joints_cube  <f4    (N, 21, 3)     21 joints (HANDS 2017 order) in the cube frame
                                   R_CAM (p - COM), mm
com          <f4    (N, 3)         hand centre (COM), camera frame (x right, y down, z
                                   forward), mm
r_cam        <f4    (N, 3, 3)      R_CAM, row-major: cube = r_cam @ (p - com)
subject      <i4    (N,)           subject (hand) id
t            <f4    (N, 3)         ground truth MMCP - COM in the cube frame, mm
alpha_z      <f4    (N,)           ground truth angle of MTIP - MMCP in the image plane,
                                   from +x, rad
scale        <f4    (N,)           ground truth hand scale s
params       <f4    (N, 61)        hand parameters (docs/DESIGN.md §2 order); NaN row
                                   where unknown
has_params   |u1    (N,)           1 where the params row is known, else 0
";

/// An I/O error of `path`, as [`ShardError::Io`].
fn io_error(path: &Path) -> impl FnOnce(std::io::Error) -> ShardError {
    let path = path.to_path_buf();
    move |source| ShardError::Io { path, source }
}

/// Writes `path` through `write` into `path.partial`, then renames it: a reader never sees
/// a half-written array.
fn write_via_partial(
    path: &Path,
    write: impl FnOnce(&Path, BufWriter<File>) -> Result<()>,
) -> Result<()> {
    let mut partial = path.as_os_str().to_owned();
    partial.push(".partial");
    let partial = PathBuf::from(partial);
    let file = File::create(&partial).map_err(io_error(&partial))?;
    write(&partial, BufWriter::new(file))?;
    std::fs::rename(&partial, path).map_err(io_error(path))
}

fn write_npy<T: npyz::AutoSerialize>(
    path: &Path,
    shape: &[u64],
    data: impl IntoIterator<Item = T>,
) -> Result<()> {
    write_via_partial(path, |partial, file| {
        use npyz::WriterBuilder;
        let mut w = npyz::WriteOptions::new()
            .default_dtype()
            .shape(shape)
            .writer(file)
            .begin_nd()
            .map_err(io_error(partial))?;
        w.extend(data).map_err(io_error(partial))?;
        w.finish().map_err(io_error(partial))
    })
}

/// [`write_npy`] of `f32` rows (the images, most of a shard's bytes): the same header (npyz
/// writes it), then each row's little-endian bytes at once instead of a write per value.
fn write_npy_f32_rows<'a>(
    path: &Path,
    shape: &[u64],
    rows: impl IntoIterator<Item = &'a [f32]>,
) -> Result<()> {
    write_via_partial(path, |partial, file| {
        use npyz::WriterBuilder;
        use std::io::Write;
        let mut w = npyz::WriteOptions::<f32>::new()
            .default_dtype()
            .shape(shape)
            .writer(file)
            .write_header_only()
            .map_err(io_error(partial))?;
        let expected: u64 = shape.iter().product();
        let (mut written, mut bytes) = (0u64, Vec::new());
        for row in rows {
            bytes.clear();
            bytes.extend(row.iter().flat_map(|v| v.to_le_bytes()));
            w.write_all(&bytes).map_err(io_error(partial))?;
            written += row.len() as u64;
        }
        if written != expected {
            return Err(ShardError::Io {
                path: partial.to_path_buf(),
                source: std::io::Error::new(
                    std::io::ErrorKind::InvalidData,
                    format!("shape has {expected} item(s), but {written} item(s) were written!"),
                ),
            });
        }
        w.flush().map_err(io_error(partial))
    })
}

fn read_npy<T: npyz::AutoSerialize + npyz::Deserialize>(
    path: &Path,
    rows: Option<u64>,
    tail: &[u64],
) -> Result<(u64, Vec<T>)> {
    let io = |source| ShardError::Io {
        path: path.to_path_buf(),
        source,
    };
    let file = File::open(path).map_err(io)?;
    let npy = npyz::NpyFile::new(BufReader::new(file)).map_err(io)?;
    let expected_dtype = T::default_dtype();
    if npy.dtype() != expected_dtype {
        return Err(ShardError::Dtype {
            path: path.to_path_buf(),
            expected: expected_dtype.descr(),
            found: npy.dtype().descr(),
        });
    }
    let shape = npy.shape().to_vec();
    let n = shape.first().copied().unwrap_or(0);
    let mut expected: Vec<u64> = vec![rows.unwrap_or(n)];
    expected.extend_from_slice(tail);
    if shape != expected || npy.order() != npyz::Order::C {
        return Err(ShardError::Shape {
            path: path.to_path_buf(),
            expected,
            found: shape,
        });
    }
    Ok((n, npy.into_vec().map_err(io)?))
}

fn arrays<const N: usize>(v: &[f32]) -> impl Iterator<Item = [f32; N]> + '_ {
    v.chunks_exact(N)
        .map(|c| c.try_into().expect("chunks of N"))
}

/// Reads shard `index` of `dir` back, checking every array's dtype and shape.
pub fn read_shard(dir: &Path, index: usize) -> Result<Vec<ShardSample>> {
    let p = |a: &str| shard_path(dir, index, a);
    let s = IMAGE_SIZE as u64;
    let (n, images) = read_npy::<f32>(&p("images"), None, &[s, s])?;
    let rows = Some(n);
    let (_, joints) = read_npy::<f32>(&p("joints_cube"), rows, &[JOINTS as u64, 3])?;
    let (_, com) = read_npy::<f32>(&p("com"), rows, &[3])?;
    let (_, r_cam) = read_npy::<f32>(&p("r_cam"), rows, &[3, 3])?;
    let (_, subject) = read_npy::<i32>(&p("subject"), rows, &[])?;
    let (_, t) = read_npy::<f32>(&p("t"), rows, &[3])?;
    let (_, alpha_z) = read_npy::<f32>(&p("alpha_z"), rows, &[])?;
    let (_, scale) = read_npy::<f32>(&p("scale"), rows, &[])?;
    let (_, params) = read_npy::<f32>(&p("params"), rows, &[PARAMS as u64])?;
    let (_, has) = read_npy::<u8>(&p("has_params"), rows, &[])?;
    if let Some((row, &value)) = has.iter().enumerate().find(|(_, &v)| v > 1) {
        return Err(ShardError::BadFlag {
            path: p("has_params"),
            row,
            value,
        });
    }
    let px = IMAGE_SIZE * IMAGE_SIZE;
    let mut joints = arrays::<3>(&joints);
    let mut r_cam = arrays::<3>(&r_cam);
    let out = images
        .chunks_exact(px)
        .zip(arrays::<3>(&com))
        .zip(arrays::<3>(&t))
        .zip(arrays::<PARAMS>(&params))
        .enumerate()
        .map(|(k, (((image, com), t), params))| ShardSample {
            image: image.to_vec(),
            joints_cube: std::array::from_fn(|_| joints.next().expect("checked shape")),
            com,
            r_cam: std::array::from_fn(|_| r_cam.next().expect("checked shape")),
            subject: subject[k],
            t,
            alpha_z: alpha_z[k],
            scale: scale[k],
            params: (has[k] == 1).then_some(params),
        })
        .collect();
    Ok(out)
}

/// The indices of the shards in `dir` (those with an `images` array), ascending.
pub fn shard_indices(dir: &Path) -> Result<Vec<usize>> {
    let io = |source| ShardError::Io {
        path: dir.to_path_buf(),
        source,
    };
    let mut out = Vec::new();
    for entry in std::fs::read_dir(dir).map_err(io)? {
        let name = entry.map_err(io)?.file_name();
        let name = name.to_string_lossy();
        if let Some(num) = name
            .strip_prefix("shard_")
            .and_then(|r| r.strip_suffix("_images.npy"))
        {
            if let (5, Ok(i)) = (num.len(), num.parse::<usize>()) {
                out.push(i);
            }
        }
    }
    out.sort_unstable();
    Ok(out)
}
