//! Dataset readers: depth frames with their labelled points, behind one interface.
//!
//! [`open_dataset`](crate::readers::open_dataset) opens a dataset folder of one of the four public formats and returns a
//! [`DatasetReader`](crate::readers::DatasetReader); [`DatasetReader::frame`](crate::readers::DatasetReader::frame) loads frame `i` as a [`Sample`](crate::readers::Sample): the depth frame
//! (`u16` mm, the dataset's intrinsics), the dataset's labelled points in kinehand's camera
//! frame (x right, y down, z forward, mm; converted by [`read_labels`](crate::labels::read_labels)) and the
//! frame's name. Labels are read when the dataset is opened; images are read lazily, one per
//! [`DatasetReader::frame`](crate::readers::DatasetReader::frame) call, so a folder may hold only some of the images (a missing one
//! is an error naming the paths tried, never a panic).
//! [`open_dataset_with_labels`](crate::readers::open_dataset_with_labels) does the same with a
//! label file given apart from the folder.
//!
//! | format | `root` | labels | images | pixels |
//! |---|---|---|---|---|
//! | NYU | folder with `test_labels_uvd.txt` and `test_list.txt` | 14 × uvd per line | the names of `test_list.txt` (`test/depth_1_0000001.png`), looked up in `root`, then by file name directly in `root` | 640×480 8-bit RGB PNG, depth mm = G·256 + B |
//! | ICVL | folder with `labels.txt` or `test.txt`, or the label file itself | image path + 16 × uvd per line | the path of the line, under `root`, then `root/Depth` | 320×240 16-bit grey PNG, mm |
//! | MSRA 2015 | one sequence folder (`P0/1`) with `joint.txt` | header count, then 21 × xyz per line | `root/000000_depth.bin`, `000001_depth.bin`, … | [`read_msra_bin`](crate::readers::read_msra_bin): 6 × i32 header, f32 patch in a 320×240 frame, rounded to mm |
//! | HANDS 2017 | folder with `Training_Annotation.txt`, or that file | image name + 21 × xyz per line | the name, under `root`, then `root/images` | 640×480 16-bit grey PNG, mm |
//!
//! Checks: the image size must equal the intrinsics' (else [`ReadError::ImageSize`](crate::readers::ReadError::ImageSize)); the
//! number of label frames must equal the number of frame names (NYU's list, ICVL's and HANDS
//! 2017's per-line names) or of `*_depth.bin` files (MSRA), else [`ReadError::FrameCount`](crate::readers::ReadError::FrameCount) /
//! [`ReadError::MissingNames`](crate::readers::ReadError::MissingNames) when the dataset is opened.

mod msra;
mod png;

pub use msra::{read_msra_bin, MsraBinHeader, MsraReader};
pub use png::{read_nyu_png, read_png16, PngDepth, PngReader};

use crate::labels::{DataError, Labels};
use kinehand_depth::camera::Intrinsics;
use kinehand_depth::depth::DepthFrame;
use kinehand_hand::joint_map::DatasetFormat;
use nalgebra::Vector3;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use thiserror::Error;

/// Why a dataset or one of its frames could not be read.
#[derive(Debug, Error)]
#[non_exhaustive]
pub enum ReadError {
    /// The label file itself is malformed or unreadable.
    #[error(transparent)]
    Labels(#[from] DataError),
    #[error("cannot read {path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{root}: no {format} label file (looked for {})", paths(tried))]
    NoLabelFile {
        format: &'static str,
        root: PathBuf,
        tried: Vec<PathBuf>,
    },
    #[error(
        "frame {index} ('{name}'): image not found (looked for {})",
        paths(tried)
    )]
    MissingImage {
        index: usize,
        name: String,
        tried: Vec<PathBuf>,
    },
    #[error("cannot decode {path}: {source}")]
    Decode {
        path: PathBuf,
        source: image::ImageError,
    },
    #[error("{path}: expected a {expected} PNG, found pixel type {found:?}")]
    PixelFormat {
        path: PathBuf,
        expected: &'static str,
        found: image::ColorType,
    },
    #[error(
        "{path}: image is {}×{}, the {format} intrinsics need {}×{}",
        found.0, found.1, expected.0, expected.1
    )]
    ImageSize {
        path: PathBuf,
        format: &'static str,
        expected: (u32, u32),
        found: (u32, u32),
    },
    #[error("{labels} has {label_frames} frames, but {other} has {found} {what}")]
    FrameCount {
        labels: PathBuf,
        label_frames: usize,
        other: PathBuf,
        found: usize,
        what: &'static str,
    },
    #[error("{path}: only {names} of its {frames} label lines start with an image name")]
    MissingNames {
        path: PathBuf,
        frames: usize,
        names: usize,
    },
    #[error("{path}: {found} bytes, too short for the 24-byte MSRA header")]
    BinHeaderTruncated { path: PathBuf, found: u64 },
    #[error("{path}: bad MSRA header ({header}) for a {}×{} frame", expected.0, expected.1)]
    BinHeader {
        path: PathBuf,
        header: MsraBinHeader,
        expected: (u32, u32),
    },
    #[error("{path}: {found} bytes, the MSRA header ({header}) needs {expected}")]
    BinSize {
        path: PathBuf,
        header: MsraBinHeader,
        expected: u64,
        found: u64,
    },
    #[error("{path}: depth {value} mm at patch pixel {index} does not fit a u16")]
    DepthRange {
        path: PathBuf,
        index: usize,
        value: f32,
    },
    #[error("frame {index} out of range: the dataset has {len} frames")]
    Index { index: usize, len: usize },
}

pub type Result<T> = std::result::Result<T, ReadError>;

fn paths(p: &[PathBuf]) -> String {
    let mut s = String::new();
    for (i, p) in p.iter().enumerate() {
        if i > 0 {
            s.push_str(", ");
        }
        let _ = write!(s, "{}", p.display());
    }
    s
}

/// One frame of a dataset.
#[derive(Debug, Clone, PartialEq)]
pub struct Sample {
    /// The depth image, mm, with the dataset's intrinsics.
    pub frame: DepthFrame,
    /// The dataset's labelled points in label order (see [`DatasetFormat::joint_map`]),
    /// camera frame (x right, y down, z forward), mm.
    pub points: Vec<Vector3<f64>>,
    /// The frame's name: its image name as the label/list file gives it (NYU, ICVL, HANDS
    /// 2017), or the `.bin` file name (MSRA).
    pub name: String,
}

/// A dataset opened for reading: labels in memory, images read per [`frame`](Self::frame).
pub trait DatasetReader: Send + Sync {
    fn format(&self) -> DatasetFormat;

    /// The intrinsics of every frame.
    fn intrinsics(&self) -> Intrinsics {
        intrinsics_of(self.format())
    }

    /// Number of frames (label lines).
    fn len(&self) -> usize;

    fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// All labels, without reading any image.
    fn labels(&self) -> &Labels;

    /// The name of frame `i` (as in [`Sample::name`]).
    fn name(&self, i: usize) -> Result<String>;

    /// Reads frame `i`: its image, labelled points and name.
    fn frame(&self, i: usize) -> Result<Sample>;
}

impl dyn DatasetReader + '_ {
    /// Frames 0, 1, … in order.
    pub fn samples(&self) -> impl Iterator<Item = Result<Sample>> + '_ {
        (0..self.len()).map(move |i| self.frame(i))
    }
}

/// The intrinsics of a dataset's camera.
pub fn intrinsics_of(format: DatasetFormat) -> Intrinsics {
    match format {
        DatasetFormat::Nyu => Intrinsics::NYU,
        DatasetFormat::Icvl => Intrinsics::ICVL,
        DatasetFormat::Msra => Intrinsics::MSRA,
        DatasetFormat::Hands17 => Intrinsics::HANDS17,
    }
}

/// Opens a dataset folder of the given format (layouts in the [module docs](self)).
pub fn open_dataset(format: DatasetFormat, root: &Path) -> Result<Box<dyn DatasetReader>> {
    Ok(match format {
        DatasetFormat::Nyu => Box::new(PngReader::open_nyu(root)?),
        DatasetFormat::Icvl => Box::new(PngReader::open_icvl(root)?),
        DatasetFormat::Msra => Box::new(MsraReader::open(root)?),
        DatasetFormat::Hands17 => Box::new(PngReader::open_hands17(root)?),
    })
}

/// [`open_dataset`], or [`open_dataset_with_labels`] when a label file is given.
pub fn open_dataset_from(
    format: DatasetFormat,
    root: &Path,
    labels: Option<&Path>,
) -> Result<Box<dyn DatasetReader>> {
    match labels {
        Some(l) => open_dataset_with_labels(format, root, l),
        None => open_dataset(format, root),
    }
}

/// Opens a dataset with a label file given apart from its folder: the images (and NYU's
/// `test_list.txt`, MSRA's `*_depth.bin`) are looked up in `root` as by [`open_dataset`], the
/// labels read from `labels` instead of the file that `root` would give.
pub fn open_dataset_with_labels(
    format: DatasetFormat,
    root: &Path,
    labels: &Path,
) -> Result<Box<dyn DatasetReader>> {
    let (labels, root) = (labels.to_path_buf(), root.to_path_buf());
    Ok(match format {
        DatasetFormat::Nyu => Box::new(PngReader::nyu_from(labels, root)?),
        DatasetFormat::Icvl => Box::new(PngReader::named_from(
            format,
            labels,
            root,
            png::ICVL_IMAGE_DIR,
        )?),
        DatasetFormat::Msra => Box::new(MsraReader::from_files(labels, root)?),
        DatasetFormat::Hands17 => Box::new(PngReader::named_from(
            format,
            labels,
            root,
            png::HANDS17_IMAGE_DIR,
        )?),
    })
}

/// `root` may be a folder holding one of `names`, or a label file itself; returns
/// (label file, folder).
fn find_label_file(
    format: DatasetFormat,
    root: &Path,
    names: &[&str],
) -> Result<(PathBuf, PathBuf)> {
    if root.is_file() {
        let dir = root
            .parent()
            .map(Path::to_path_buf)
            .unwrap_or_else(|| PathBuf::from("."));
        return Ok((root.to_path_buf(), dir));
    }
    let tried: Vec<PathBuf> = names.iter().map(|n| root.join(n)).collect();
    match tried.iter().find(|p| p.is_file()) {
        Some(p) => Ok((p.clone(), root.to_path_buf())),
        None => Err(ReadError::NoLabelFile {
            format: format.name(),
            root: root.to_path_buf(),
            tried,
        }),
    }
}

fn check_index(i: usize, len: usize) -> Result<()> {
    if i < len {
        Ok(())
    } else {
        Err(ReadError::Index { index: i, len })
    }
}
