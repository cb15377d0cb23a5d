//! The PNG datasets: NYU (RGB-packed depth), ICVL and HANDS 2017 (16-bit grey).

use super::{
    check_index, find_label_file, intrinsics_of, DatasetReader, ReadError, Result, Sample,
};
use crate::labels::{read_labels, Labels};
use image::{DynamicImage, ImageReader};
use kinehand_depth::camera::Intrinsics;
use kinehand_depth::depth::DepthFrame;
use kinehand_hand::joint_map::DatasetFormat;
use std::path::{Path, PathBuf};

/// How a PNG stores depth.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PngDepth {
    /// 8-bit RGB (or RGBA), depth mm = G·256 + B (NYU); R is ignored.
    NyuRgb,
    /// 16-bit grey, depth mm (ICVL, HANDS 2017).
    Gray16,
}

/// The sub-folders searched after the root: ICVL's and HANDS 2017's.
pub(super) const ICVL_IMAGE_DIR: &str = "Depth";
pub(super) const HANDS17_IMAGE_DIR: &str = "images";

/// A PNG dataset: NYU, ICVL or HANDS 2017.
#[derive(Debug, Clone)]
pub struct PngReader {
    format: DatasetFormat,
    encoding: PngDepth,
    labels: Labels,
    names: Vec<String>,
    /// Folders an image name is looked up in, in order.
    search: Vec<PathBuf>,
}

impl PngReader {
    /// NYU: `root/test_labels_uvd.txt` and `root/test_list.txt`; images at `root/<name>` or
    /// `root/<file name of name>`.
    pub fn open_nyu(root: &Path) -> Result<Self> {
        let (label_path, root) =
            find_label_file(DatasetFormat::Nyu, root, &["test_labels_uvd.txt"])?;
        Self::nyu_from(label_path, root)
    }

    /// NYU from a given label file, with `root/test_list.txt` and the images under `root`.
    pub(super) fn nyu_from(label_path: PathBuf, root: PathBuf) -> Result<Self> {
        let labels = read_labels(DatasetFormat::Nyu, &label_path)?;
        let list_path = root.join("test_list.txt");
        let text = std::fs::read_to_string(&list_path).map_err(|source| ReadError::Io {
            path: list_path.clone(),
            source,
        })?;
        let names: Vec<String> = text
            .lines()
            .map(str::trim)
            .filter(|l| !l.is_empty())
            .map(str::to_string)
            .collect();
        if names.len() != labels.frames() {
            return Err(ReadError::FrameCount {
                labels: label_path,
                label_frames: labels.frames(),
                other: list_path,
                found: names.len(),
                what: "names",
            });
        }
        Ok(PngReader {
            format: DatasetFormat::Nyu,
            encoding: PngDepth::NyuRgb,
            labels,
            names,
            search: vec![root],
        })
    }

    /// ICVL: `root/labels.txt` or `root/test.txt` (or `root` is the label file); the lines
    /// must carry image paths, looked up under `root`, then `root/Depth`.
    pub fn open_icvl(root: &Path) -> Result<Self> {
        Self::open_named(
            DatasetFormat::Icvl,
            root,
            &["labels.txt", "test.txt"],
            ICVL_IMAGE_DIR,
        )
    }

    /// HANDS 2017 / BigHand: `root/Training_Annotation.txt` (or `root` is that file); images
    /// under `root`, then `root/images`.
    pub fn open_hands17(root: &Path) -> Result<Self> {
        Self::open_named(
            DatasetFormat::Hands17,
            root,
            &["Training_Annotation.txt"],
            HANDS17_IMAGE_DIR,
        )
    }

    fn open_named(
        format: DatasetFormat,
        root: &Path,
        label_names: &[&str],
        image_dir: &str,
    ) -> Result<Self> {
        let (label_path, root) = find_label_file(format, root, label_names)?;
        Self::named_from(format, label_path, root, image_dir)
    }

    /// ICVL or HANDS 2017 from a given label file, images under `root`, then `root/image_dir`.
    pub(super) fn named_from(
        format: DatasetFormat,
        label_path: PathBuf,
        root: PathBuf,
        image_dir: &str,
    ) -> Result<Self> {
        let labels = read_labels(format, &label_path)?;
        if labels.images.len() != labels.frames() {
            return Err(ReadError::MissingNames {
                path: label_path,
                frames: labels.frames(),
                names: labels.images.len(),
            });
        }
        let names = labels.images.clone();
        Ok(PngReader {
            format,
            encoding: PngDepth::Gray16,
            labels,
            names,
            search: vec![root.clone(), root.join(image_dir)],
        })
    }

    /// The paths where the image of frame `i` is looked for, in order.
    pub fn candidates(&self, i: usize) -> Result<Vec<PathBuf>> {
        check_index(i, self.len())?;
        let name = &self.names[i];
        let mut out: Vec<PathBuf> = self.search.iter().map(|d| d.join(name)).collect();
        if let Some(file) = Path::new(name).file_name() {
            for d in &self.search {
                let p = d.join(file);
                if !out.contains(&p) {
                    out.push(p);
                }
            }
        }
        Ok(out)
    }

    /// The existing image file of frame `i`.
    pub fn image_path(&self, i: usize) -> Result<PathBuf> {
        let tried = self.candidates(i)?;
        match tried.iter().find(|p| p.is_file()) {
            Some(p) => Ok(p.clone()),
            None => Err(ReadError::MissingImage {
                index: i,
                name: self.names[i].clone(),
                tried,
            }),
        }
    }
}

impl DatasetReader for PngReader {
    fn format(&self) -> DatasetFormat {
        self.format
    }

    fn len(&self) -> usize {
        self.labels.frames()
    }

    fn labels(&self) -> &Labels {
        &self.labels
    }

    fn name(&self, i: usize) -> Result<String> {
        check_index(i, self.len())?;
        Ok(self.names[i].clone())
    }

    fn frame(&self, i: usize) -> Result<Sample> {
        let path = self.image_path(i)?;
        let k = intrinsics_of(self.format);
        let frame = match self.encoding {
            PngDepth::NyuRgb => read_nyu_png(&path)?,
            PngDepth::Gray16 => read_png16(&path, k, self.format.name())?,
        };
        Ok(Sample {
            frame,
            points: self.labels.frame(i).to_vec(),
            name: self.names[i].clone(),
        })
    }
}

fn decode(path: &Path) -> Result<DynamicImage> {
    let io = |source| ReadError::Io {
        path: path.to_path_buf(),
        source,
    };
    ImageReader::open(path)
        .map_err(io)?
        .with_guessed_format()
        .map_err(io)?
        .decode()
        .map_err(|source| ReadError::Decode {
            path: path.to_path_buf(),
            source,
        })
}

fn check_size(path: &Path, img: &DynamicImage, k: &Intrinsics, format: &'static str) -> Result<()> {
    let found = (img.width(), img.height());
    if found != (k.width, k.height) {
        return Err(ReadError::ImageSize {
            path: path.to_path_buf(),
            format,
            expected: (k.width, k.height),
            found,
        });
    }
    Ok(())
}

/// Reads an NYU depth PNG (640×480 RGB, depth mm = G·256 + B) with the NYU intrinsics.
pub fn read_nyu_png(path: &Path) -> Result<DepthFrame> {
    let k = Intrinsics::NYU;
    let img = decode(path)?;
    check_size(path, &img, &k, DatasetFormat::Nyu.name())?;
    let pixels: Vec<u16> = match &img {
        DynamicImage::ImageRgb8(b) => b
            .as_raw()
            .chunks_exact(3)
            .map(|p| u16::from(p[1]) << 8 | u16::from(p[2]))
            .collect(),
        DynamicImage::ImageRgba8(b) => b
            .as_raw()
            .chunks_exact(4)
            .map(|p| u16::from(p[1]) << 8 | u16::from(p[2]))
            .collect(),
        other => {
            return Err(ReadError::PixelFormat {
                path: path.to_path_buf(),
                expected: "8-bit RGB",
                found: other.color(),
            })
        }
    };
    Ok(DepthFrame {
        intrinsics: k,
        depth_unit_mm: 1.0,
        pixels,
    })
}

/// Reads a 16-bit grey depth PNG (mm) that must have the size of `intrinsics`; `format`
/// names the dataset in errors.
pub fn read_png16(path: &Path, intrinsics: Intrinsics, format: &'static str) -> Result<DepthFrame> {
    let img = decode(path)?;
    check_size(path, &img, &intrinsics, format)?;
    match img {
        DynamicImage::ImageLuma16(b) => Ok(DepthFrame {
            intrinsics,
            depth_unit_mm: 1.0,
            pixels: b.into_raw(),
        }),
        other => Err(ReadError::PixelFormat {
            path: path.to_path_buf(),
            expected: "16-bit grey",
            found: other.color(),
        }),
    }
}
