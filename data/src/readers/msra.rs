//! MSRA 2015: one sequence folder with `joint.txt` and `000000_depth.bin`, `000001_depth.bin`, ….

use super::{check_index, find_label_file, DatasetReader, ReadError, Result, Sample};
use crate::labels::{read_labels, Labels};
use kinehand_depth::camera::Intrinsics;
use kinehand_depth::depth::DepthFrame;
use kinehand_hand::joint_map::DatasetFormat;
use std::fmt;
use std::path::{Path, PathBuf};

/// The six little-endian `i32` that open an MSRA `.bin`: the full image size and the
/// bounding box of the stored depth patch (columns `left..right`, rows `top..bottom`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MsraBinHeader {
    pub width: i32,
    pub height: i32,
    pub left: i32,
    pub top: i32,
    pub right: i32,
    pub bottom: i32,
}

impl fmt::Display for MsraBinHeader {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{}×{}, patch columns {}..{}, rows {}..{}",
            self.width, self.height, self.left, self.right, self.top, self.bottom
        )
    }
}

impl MsraBinHeader {
    /// Size of the header in bytes.
    pub const BYTES: usize = 24;

    fn valid_for(&self, k: &Intrinsics) -> bool {
        self.width == k.width as i32
            && self.height == k.height as i32
            && 0 <= self.left
            && self.left <= self.right
            && self.right <= self.width
            && 0 <= self.top
            && self.top <= self.bottom
            && self.bottom <= self.height
    }

    /// Pixels in the patch (for a valid header).
    pub fn patch_len(&self) -> usize {
        (self.right - self.left) as usize * (self.bottom - self.top) as usize
    }
}

/// Reads an MSRA 2015 `.bin`: the header, then `(bottom − top)·(right − left)` little-endian
/// `f32` depths (mm, row-major) placed at (left, top) of an otherwise empty 320×240 frame.
/// Depths are rounded to whole mm; values ≤ 0 or not finite become 0 (no measurement); a
/// depth above 65535 mm is an error, as are a header that does not fit the MSRA intrinsics
/// and a file whose length differs from what the header needs.
pub fn read_msra_bin(path: &Path) -> Result<DepthFrame> {
    let k = Intrinsics::MSRA;
    let bytes = std::fs::read(path).map_err(|source| ReadError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    if bytes.len() < MsraBinHeader::BYTES {
        return Err(ReadError::BinHeaderTruncated {
            path: path.to_path_buf(),
            found: bytes.len() as u64,
        });
    }
    let int = |i: usize| i32::from_le_bytes(bytes[4 * i..4 * i + 4].try_into().expect("4 bytes"));
    let header = MsraBinHeader {
        width: int(0),
        height: int(1),
        left: int(2),
        top: int(3),
        right: int(4),
        bottom: int(5),
    };
    if !header.valid_for(&k) {
        return Err(ReadError::BinHeader {
            path: path.to_path_buf(),
            header,
            expected: (k.width, k.height),
        });
    }
    let expected = (MsraBinHeader::BYTES + 4 * header.patch_len()) as u64;
    if bytes.len() as u64 != expected {
        return Err(ReadError::BinSize {
            path: path.to_path_buf(),
            header,
            expected,
            found: bytes.len() as u64,
        });
    }
    let mut frame = DepthFrame::empty(k, 1.0);
    let pw = (header.right - header.left) as usize;
    let (left, top) = (header.left as usize, header.top as usize);
    let w = k.width as usize;
    for (j, c) in bytes[MsraBinHeader::BYTES..].chunks_exact(4).enumerate() {
        let d = f32::from_le_bytes(c.try_into().expect("4 bytes"));
        let mm = if d.is_finite() && d > 0.0 {
            d.round()
        } else {
            0.0
        };
        if mm > f32::from(u16::MAX) {
            return Err(ReadError::DepthRange {
                path: path.to_path_buf(),
                index: j,
                value: d,
            });
        }
        let (row, col) = (top + j / pw, left + j % pw);
        frame.pixels[row * w + col] = mm as u16;
    }
    Ok(frame)
}

/// One MSRA 2015 sequence (e.g. `P0/1`): `joint.txt` and its `NNNNNN_depth.bin` frames.
#[derive(Debug, Clone)]
pub struct MsraReader {
    root: PathBuf,
    labels: Labels,
}

impl MsraReader {
    /// Opens a sequence folder (or its `joint.txt`). The number of `*_depth.bin` files in the
    /// folder must equal the frame count of `joint.txt`.
    pub fn open(root: &Path) -> Result<Self> {
        let (label_path, root) = find_label_file(DatasetFormat::Msra, root, &["joint.txt"])?;
        Self::from_files(label_path, root)
    }

    /// A sequence from a given label file, with the `*_depth.bin` frames in `root`.
    pub(super) fn from_files(label_path: PathBuf, root: PathBuf) -> Result<Self> {
        let labels = read_labels(DatasetFormat::Msra, &label_path)?;
        let io = |source| ReadError::Io {
            path: root.clone(),
            source,
        };
        let mut bins = 0;
        for entry in std::fs::read_dir(&root).map_err(io)? {
            let entry = entry.map_err(io)?;
            if entry.file_name().to_string_lossy().ends_with("_depth.bin") {
                bins += 1;
            }
        }
        if bins != labels.frames() {
            return Err(ReadError::FrameCount {
                labels: label_path,
                label_frames: labels.frames(),
                other: root,
                found: bins,
                what: "*_depth.bin files",
            });
        }
        Ok(MsraReader { root, labels })
    }

    /// The file name of frame `i`: `000000_depth.bin`, ….
    pub fn file_name(i: usize) -> String {
        format!("{i:06}_depth.bin")
    }
}

impl DatasetReader for MsraReader {
    fn format(&self) -> DatasetFormat {
        DatasetFormat::Msra
    }

    fn len(&self) -> usize {
        self.labels.frames()
    }

    fn labels(&self) -> &Labels {
        &self.labels
    }

    fn name(&self, i: usize) -> Result<String> {
        check_index(i, self.len())?;
        Ok(Self::file_name(i))
    }

    fn frame(&self, i: usize) -> Result<Sample> {
        let name = self.name(i)?;
        let path = self.root.join(&name);
        if !path.is_file() {
            return Err(ReadError::MissingImage {
                index: i,
                name,
                tried: vec![path],
            });
        }
        Ok(Sample {
            frame: read_msra_bin(&path)?,
            points: self.labels.frame(i).to_vec(),
            name,
        })
    }
}
