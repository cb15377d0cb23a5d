//! Dataset joint maps: how each dataset's labelled points correspond to the model's joints.
//!
//! An entry pairs a fixed combination of model joints with a fixed combination of dataset
//! points (usually one of each). Points with no counterpart in the model are left out and
//! named, with the reason, in `left_out`.
//!
//! | dataset | points | map |
//! |---|---|---|
//! | NYU (14) | Pinky/Ring/Mid/Index .T, .R; Thumb.T, .R2, .R1; Wrist2, Wrist1; Palm | `.T` → TIP, `.R` → PIP (it lies 45–57 mm from the tip); Thumb.T → TTIP, Thumb.R2 → TDIP, Thumb.R1 → TPIP; W → midpoint of Wrist1 and Wrist2; Palm left out |
//! | ICVL (16) | Palm; Thumb, Index, Middle, Ring, Pinky × Root, Mid, Tip | finger Root → MCP, Mid → PIP, Tip → TIP; thumb Root → TPIP, Mid → TDIP, Tip → TTIP; Palm left out |
//! | MSRA (21) | Wrist; Index, Middle, Ring, Pinky, Thumb × MCP, PIP, DIP, TIP | one to one (thumb MCP → TMCP) |
//! | HANDS 2017 (21) | the model's own order | identity |

use crate::joints::Joint;
use nalgebra::Vector3;

/// The label formats kinehand reads.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum DatasetFormat {
    Nyu,
    Icvl,
    Msra,
    Hands17,
}

impl DatasetFormat {
    pub const ALL: [DatasetFormat; 4] = [
        DatasetFormat::Nyu,
        DatasetFormat::Icvl,
        DatasetFormat::Msra,
        DatasetFormat::Hands17,
    ];

    pub fn name(self) -> &'static str {
        match self {
            DatasetFormat::Nyu => "nyu",
            DatasetFormat::Icvl => "icvl",
            DatasetFormat::Msra => "msra",
            DatasetFormat::Hands17 => "hands17",
        }
    }

    /// Number of labelled points per frame.
    pub fn point_count(self) -> usize {
        match self {
            DatasetFormat::Nyu => 14,
            DatasetFormat::Icvl => 16,
            DatasetFormat::Msra | DatasetFormat::Hands17 => 21,
        }
    }

    pub fn joint_map(self) -> JointMap {
        match self {
            DatasetFormat::Nyu => nyu(),
            DatasetFormat::Icvl => icvl(),
            DatasetFormat::Msra => msra(),
            DatasetFormat::Hands17 => hands17(),
        }
    }
}

/// One corresponding point: Σ w·model joint ≙ Σ w·dataset point.
#[derive(Debug, Clone, PartialEq)]
pub struct MapEntry {
    pub name: String,
    pub model: Vec<(Joint, f64)>,
    pub dataset: Vec<(usize, f64)>,
}

impl MapEntry {
    fn one(joint: Joint, index: usize) -> Self {
        MapEntry {
            name: joint.name().to_string(),
            model: vec![(joint, 1.0)],
            dataset: vec![(index, 1.0)],
        }
    }
}

/// The map of one dataset.
#[derive(Debug, Clone, PartialEq)]
pub struct JointMap {
    pub format: DatasetFormat,
    /// The dataset's point names in label order.
    pub dataset_names: Vec<&'static str>,
    pub entries: Vec<MapEntry>,
    /// Dataset points not used, with the reason.
    pub left_out: Vec<(&'static str, &'static str)>,
}

impl JointMap {
    /// For a dataset whose labels are the 21 joints (one label per model joint, weight 1): the
    /// label index of each model joint, in HANDS 2017 order; `None` when some model joint is
    /// not one label (NYU, ICVL).
    pub fn label_of_each_joint(&self) -> Option<[usize; 21]> {
        let mut out = [usize::MAX; 21];
        for e in &self.entries {
            if let ([(joint, w)], [(label, v)]) = (e.model.as_slice(), e.dataset.as_slice()) {
                if *w == 1.0 && *v == 1.0 {
                    out[joint.index()] = *label;
                }
            }
        }
        out.iter().all(|&i| i != usize::MAX).then_some(out)
    }

    pub fn dataset_points(&self) -> usize {
        self.dataset_names.len()
    }

    /// The target point of every entry from one frame's dataset points.
    pub fn targets_into(&self, points: &[Vector3<f64>], out: &mut Vec<Vector3<f64>>) {
        out.clear();
        out.extend(self.entries.iter().map(|e| {
            e.dataset
                .iter()
                .fold(Vector3::zeros(), |acc, &(i, w)| acc + points[i] * w)
        }));
    }

    /// The model side of every entry from 21 model joints.
    pub fn model_points_into(&self, joints: &[Vector3<f64>; 21], out: &mut Vec<Vector3<f64>>) {
        out.clear();
        out.extend(self.entries.iter().map(|e| {
            e.model
                .iter()
                .fold(Vector3::zeros(), |acc, &(j, w)| acc + joints[j.index()] * w)
        }));
    }
}

fn nyu() -> JointMap {
    use Joint::*;
    let pairs = [
        (PTIP, 0),
        (PPIP, 1),
        (RTIP, 2),
        (RPIP, 3),
        (MTIP, 4),
        (MPIP, 5),
        (ITIP, 6),
        (IPIP, 7),
        (TTIP, 8),
        (TDIP, 9),
        (TPIP, 10),
    ];
    let mut entries: Vec<MapEntry> = pairs.iter().map(|&(j, i)| MapEntry::one(j, i)).collect();
    entries.push(MapEntry {
        name: "W".to_string(),
        model: vec![(W, 1.0)],
        dataset: vec![(11, 0.5), (12, 0.5)],
    });
    JointMap {
        format: DatasetFormat::Nyu,
        dataset_names: vec![
            "Pinky.T", "Pinky.R", "Ring.T", "Ring.R", "Mid.T", "Mid.R", "Index.T", "Index.R",
            "Thumb.T", "Thumb.R2", "Thumb.R1", "Wrist2", "Wrist1", "Palm",
        ],
        entries,
        left_out: vec![(
            "Palm",
            "the palm centre is no joint of the model; Wrist1/Wrist2 enter as their midpoint (W)",
        )],
    }
}

fn icvl() -> JointMap {
    use Joint::*;
    let pairs = [
        (TPIP, 1),
        (TDIP, 2),
        (TTIP, 3),
        (IMCP, 4),
        (IPIP, 5),
        (ITIP, 6),
        (MMCP, 7),
        (MPIP, 8),
        (MTIP, 9),
        (RMCP, 10),
        (RPIP, 11),
        (RTIP, 12),
        (PMCP, 13),
        (PPIP, 14),
        (PTIP, 15),
    ];
    JointMap {
        format: DatasetFormat::Icvl,
        dataset_names: vec![
            "Palm",
            "Thumb.Root",
            "Thumb.Mid",
            "Thumb.Tip",
            "Index.Root",
            "Index.Mid",
            "Index.Tip",
            "Middle.Root",
            "Middle.Mid",
            "Middle.Tip",
            "Ring.Root",
            "Ring.Mid",
            "Ring.Tip",
            "Pinky.Root",
            "Pinky.Mid",
            "Pinky.Tip",
        ],
        entries: pairs.iter().map(|&(j, i)| MapEntry::one(j, i)).collect(),
        left_out: vec![("Palm", "the palm centre is no joint of the model")],
    }
}

fn msra() -> JointMap {
    use Joint::*;
    let order = [
        W, IMCP, IPIP, IDIP, ITIP, MMCP, MPIP, MDIP, MTIP, RMCP, RPIP, RDIP, RTIP, PMCP, PPIP,
        PDIP, PTIP, TMCP, TPIP, TDIP, TTIP,
    ];
    JointMap {
        format: DatasetFormat::Msra,
        dataset_names: vec![
            "Wrist", "I.MCP", "I.PIP", "I.DIP", "I.TIP", "M.MCP", "M.PIP", "M.DIP", "M.TIP",
            "R.MCP", "R.PIP", "R.DIP", "R.TIP", "P.MCP", "P.PIP", "P.DIP", "P.TIP", "T.MCP",
            "T.PIP", "T.DIP", "T.TIP",
        ],
        entries: order
            .iter()
            .enumerate()
            .map(|(i, &j)| MapEntry::one(j, i))
            .collect(),
        left_out: vec![],
    }
}

fn hands17() -> JointMap {
    JointMap {
        format: DatasetFormat::Hands17,
        dataset_names: Joint::NAMES.to_vec(),
        entries: Joint::ALL
            .iter()
            .enumerate()
            .map(|(i, &j)| MapEntry::one(j, i))
            .collect(),
        left_out: vec![],
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_map_uses_each_dataset_point_at_most_once_and_in_range() {
        for f in DatasetFormat::ALL {
            let m = f.joint_map();
            assert_eq!(m.dataset_points(), f.point_count(), "{}", f.name());
            let mut used = vec![0; m.dataset_points()];
            for e in &m.entries {
                let wsum: f64 = e.dataset.iter().map(|d| d.1).sum();
                assert!((wsum - 1.0).abs() < 1e-12);
                for &(i, _) in &e.dataset {
                    used[i] += 1;
                }
            }
            for (i, &u) in used.iter().enumerate() {
                let left = m.left_out.iter().any(|l| l.0 == m.dataset_names[i]);
                assert_eq!(u + usize::from(left), 1, "{} point {}", f.name(), i);
            }
        }
    }

    #[test]
    fn msra_and_hands17_cover_all_21_model_joints() {
        for f in [DatasetFormat::Msra, DatasetFormat::Hands17] {
            let m = f.joint_map();
            let mut seen = [false; 21];
            for e in &m.entries {
                seen[e.model[0].0.index()] = true;
            }
            assert!(seen.iter().all(|&s| s));
        }
    }
}
