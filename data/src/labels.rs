//! Label files of the public datasets, read into camera-frame points (x right, y down,
//! z forward, mm), one frame per line.
//!
//! | format  | file | line | conversion |
//! |---|---|---|---|
//! | nyu     | `test_labels_uvd.txt` | 14 × (u, v, d) | NYU intrinsics, y down |
//! | icvl    | `test.txt` / `labels.txt` | optional image path, 16 × (u, v, d) | ICVL intrinsics |
//! | msra    | per sequence `joint.txt` | first line the frame count, then 21 × (x, y, z) | (x, −y, −z): MSRA stores y up and z negated |
//! | hands17 | `Training_Annotation.txt` | image name, 21 × (x, y, z) | as stored |

use kinehand_depth::camera::Intrinsics;
use kinehand_hand::joint_map::DatasetFormat;
use nalgebra::Vector3;
use std::path::{Path, PathBuf};
use thiserror::Error;

#[derive(Debug, Error)]
#[non_exhaustive]
pub enum DataError {
    #[error("cannot read {path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}:{line}: expected {expected} numbers, found {found}")]
    FieldCount {
        path: PathBuf,
        line: usize,
        expected: usize,
        found: usize,
    },
    #[error("{path}:{line}: '{token}' is not a number")]
    BadNumber {
        path: PathBuf,
        line: usize,
        token: String,
    },
    #[error("{path}:{line}: {what} is not finite or not positive")]
    BadValue {
        path: PathBuf,
        line: usize,
        what: &'static str,
    },
    #[error("{path}: the header says {expected} frames, the file has {found}")]
    FrameCount {
        path: PathBuf,
        expected: usize,
        found: usize,
    },
    #[error("{path}: no frames")]
    Empty { path: PathBuf },
}

pub type Result<T> = std::result::Result<T, DataError>;

/// The labelled points of a file.
#[derive(Debug, Clone)]
pub struct Labels {
    pub format: DatasetFormat,
    /// Points per frame.
    pub points_per_frame: usize,
    /// `frames × points_per_frame` points, camera frame, mm.
    pub points: Vec<Vector3<f64>>,
    /// Image names where the file carries them.
    pub images: Vec<String>,
}

impl Labels {
    pub fn frames(&self) -> usize {
        self.points.len() / self.points_per_frame
    }

    pub fn frame(&self, i: usize) -> &[Vector3<f64>] {
        &self.points[i * self.points_per_frame..(i + 1) * self.points_per_frame]
    }
}

/// Read a label file of the given format.
pub fn read_labels(format: DatasetFormat, path: &Path) -> Result<Labels> {
    let text = std::fs::read_to_string(path).map_err(|source| DataError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let n = format.point_count();
    let mut labels = Labels {
        format,
        points_per_frame: n,
        points: Vec::new(),
        images: Vec::new(),
    };
    let mut lines = text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty());
    let header = if format == DatasetFormat::Msra {
        match lines.next() {
            Some((i, l)) => Some(parse_count(path, i + 1, l)?),
            None => None,
        }
    } else {
        None
    };
    let mut values = Vec::with_capacity(3 * n);
    for (i, line) in lines {
        let line_no = i + 1;
        let mut tokens: Vec<&str> = line.split_whitespace().collect();
        let has_name = matches!(format, DatasetFormat::Hands17 | DatasetFormat::Icvl)
            && tokens.first().is_some_and(|t| t.parse::<f64>().is_err());
        if has_name {
            labels.images.push(tokens.remove(0).to_string());
        }
        if tokens.len() != 3 * n {
            return Err(DataError::FieldCount {
                path: path.to_path_buf(),
                line: line_no,
                expected: 3 * n,
                found: tokens.len(),
            });
        }
        values.clear();
        for t in tokens {
            let v: f64 = t.parse().map_err(|_| DataError::BadNumber {
                path: path.to_path_buf(),
                line: line_no,
                token: t.to_string(),
            })?;
            if !v.is_finite() {
                return Err(DataError::BadValue {
                    path: path.to_path_buf(),
                    line: line_no,
                    what: "a coordinate",
                });
            }
            values.push(v);
        }
        for c in values.chunks_exact(3) {
            let p = match format {
                DatasetFormat::Nyu => uvd(&Intrinsics::NYU, c, path, line_no)?,
                DatasetFormat::Icvl => uvd(&Intrinsics::ICVL, c, path, line_no)?,
                DatasetFormat::Msra => Vector3::new(c[0], -c[1], -c[2]),
                DatasetFormat::Hands17 => Vector3::new(c[0], c[1], c[2]),
            };
            labels.points.push(p);
        }
    }
    if labels.points.is_empty() {
        return Err(DataError::Empty {
            path: path.to_path_buf(),
        });
    }
    if let Some(expected) = header {
        if expected != labels.frames() {
            return Err(DataError::FrameCount {
                path: path.to_path_buf(),
                expected,
                found: labels.frames(),
            });
        }
    }
    Ok(labels)
}

fn uvd(k: &Intrinsics, c: &[f64], path: &Path, line: usize) -> Result<Vector3<f64>> {
    if c[2] <= 0.0 {
        return Err(DataError::BadValue {
            path: path.to_path_buf(),
            line,
            what: "a depth",
        });
    }
    Ok(k.uvd_to_xyz(c[0], c[1], c[2]))
}

fn parse_count(path: &Path, line: usize, text: &str) -> Result<usize> {
    text.trim().parse().map_err(|_| DataError::BadNumber {
        path: path.to_path_buf(),
        line,
        token: text.trim().to_string(),
    })
}

/// The 21 model joints (camera mm) of a range of labelled frames, and where they came from.
#[derive(Debug, Clone)]
pub enum ModelJoints {
    /// The labels are the 21 joints (MSRA, HANDS 2017): taken as they are.
    Labelled(Vec<kinehand_hand::fkine::Joints>),
    /// FKINE of the hand model fitted to the labels by inverse kinematics, one shape for all
    /// the frames (NYU, ICVL), with the fit's mean residual.
    Fitted {
        joints: Vec<kinehand_hand::fkine::Joints>,
        mean_residual_mm: f64,
    },
}

impl ModelJoints {
    /// The joints, however they were found.
    pub fn joints(&self) -> &[kinehand_hand::fkine::Joints] {
        match self {
            ModelJoints::Labelled(j) | ModelJoints::Fitted { joints: j, .. } => j,
        }
    }
}

/// The 21 model joints of `frames` of `labels` (what the live replay sends as ground truth
/// and `data prepare` trains on): the labels where they are the joints, else the hand model
/// fitted to them (one shape over the frames, limits enforced).
pub fn model_joints(
    labels: &Labels,
    frames: std::ops::Range<usize>,
) -> kinehand_hand::error::Result<ModelJoints> {
    use kinehand_hand::prelude::*;
    let map = labels.format.joint_map();
    if let Some(idx) = map.label_of_each_joint() {
        return Ok(ModelJoints::Labelled(
            frames
                .map(|i| {
                    let pts = labels.frame(i);
                    idx.map(|j| pts[j])
                })
                .collect(),
        ));
    }
    let model = HandModel::default();
    let fitter = Fitter::new(&model, &map, IkConfig::default());
    let (mut targets, mut buf) = (Vec::new(), Vec::new());
    for i in frames {
        map.targets_into(labels.frame(i), &mut buf);
        targets.extend_from_slice(&buf);
    }
    let fit = fitter.fit_frames(&targets, &ShapeMode::Shared)?;
    let mean_residual_mm = fit.residuals_mm.iter().sum::<f64>() / fit.residuals_mm.len() as f64;
    Ok(ModelJoints::Fitted {
        joints: fit.params.iter().map(|p| model.fkine(p)).collect(),
        mean_residual_mm,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Write;

    fn write(text: &str) -> tempfile::NamedTempFile {
        let mut f = tempfile::NamedTempFile::new().unwrap();
        f.write_all(text.as_bytes()).unwrap();
        f
    }

    fn line(n: usize, f: impl Fn(usize) -> [f64; 3]) -> String {
        (0..n)
            .flat_map(|i| f(i).map(|v| format!("{v}")))
            .collect::<Vec<_>>()
            .join(" ")
    }

    #[test]
    fn nyu_lines_become_camera_points_with_y_down() {
        let l = line(14, |i| [320.0 + i as f64, 240.0 + 2.0 * i as f64, 700.0]);
        let f = write(&format!("{l}\n{l}\n"));
        let labels = read_labels(DatasetFormat::Nyu, f.path()).unwrap();
        assert_eq!(labels.frames(), 2);
        let p = labels.frame(1)[3];
        assert!((p.x - 3.0 * 700.0 / 588.03).abs() < 1e-9);
        assert!((p.y - 6.0 * 700.0 / 587.07).abs() < 1e-9);
        assert_eq!(p.z, 700.0);
    }

    #[test]
    fn icvl_lines_may_start_with_an_image_path() {
        let l = line(16, |_| [160.0, 120.0, 400.0]);
        let f = write(&format!("201403121135/image_0000.png {l}\n{l}\n"));
        let labels = read_labels(DatasetFormat::Icvl, f.path()).unwrap();
        assert_eq!(labels.frames(), 2);
        assert_eq!(labels.images, vec!["201403121135/image_0000.png"]);
        assert_eq!(labels.frame(0)[5], Vector3::new(0.0, 0.0, 400.0));
    }

    #[test]
    fn msra_negates_y_and_z_and_checks_the_frame_count() {
        let l = line(21, |i| [i as f64, 10.0, -300.0]);
        let f = write(&format!("2\n{l}\n{l}\n"));
        let labels = read_labels(DatasetFormat::Msra, f.path()).unwrap();
        assert_eq!(labels.frame(0)[4], Vector3::new(4.0, -10.0, 300.0));
        let bad = write(&format!("3\n{l}\n{l}\n"));
        assert!(matches!(
            read_labels(DatasetFormat::Msra, bad.path()),
            Err(DataError::FrameCount {
                expected: 3,
                found: 2,
                ..
            })
        ));
    }

    #[test]
    fn hands17_reads_names_and_xyz() {
        let l = line(21, |i| [i as f64, -(i as f64), 500.0]);
        let f = write(&format!("image_D00000001.png {l}\n"));
        let labels = read_labels(DatasetFormat::Hands17, f.path()).unwrap();
        assert_eq!(labels.images[0], "image_D00000001.png");
        assert_eq!(labels.frame(0)[20], Vector3::new(20.0, -20.0, 500.0));
    }

    #[test]
    fn malformed_lines_name_the_line() {
        let l = line(14, |_| [1.0, 2.0, 3.0]);
        let short = write(&format!("{l}\n1 2 3\n"));
        match read_labels(DatasetFormat::Nyu, short.path()) {
            Err(DataError::FieldCount {
                line: 2,
                expected: 42,
                found: 3,
                ..
            }) => {}
            other => panic!("unexpected {other:?}"),
        }
        let nan = write(&l.replacen("1", "x1", 1));
        assert!(matches!(
            read_labels(DatasetFormat::Nyu, nan.path()),
            Err(DataError::BadNumber { line: 1, .. })
        ));
        let zero_depth = write(&line(14, |_| [1.0, 2.0, 0.0]));
        assert!(matches!(
            read_labels(DatasetFormat::Nyu, zero_depth.path()),
            Err(DataError::BadValue { .. })
        ));
        let empty = write("\n\n");
        assert!(matches!(
            read_labels(DatasetFormat::Nyu, empty.path()),
            Err(DataError::Empty { .. })
        ));
    }

    #[test]
    fn the_shared_nyu_test_labels_parse_to_8252_frames() {
        let path = crate::require_data("nyu/test_labels_uvd.txt");
        let labels = read_labels(DatasetFormat::Nyu, &path)
            .unwrap_or_else(|e| panic!("{e} (set KINEHAND_DATA to the shared data folder)"));
        assert_eq!(labels.frames(), 8252);
        assert_eq!(labels.points_per_frame, 14);
        // Frame 1, Pinky.T: u 169.221, v 199.638, d 736.417 (first numbers of the file).
        let p = labels.frame(0)[0];
        assert!((p.x - (169.221 - 320.0) * 736.417 / 588.03).abs() < 1e-9);
    }
}
