//! `manifest.json` of an exported model (training/kinehand_training/train.py writes it).

use crate::{EstimatorError, Result, INPUT_PX};
use kinehand_depth::preprocess::CubeConfig;
use kinehand_hand::params::LAYOUT_VERSION;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// What `format` says in every manifest this code reads.
pub const FORMAT: &str = "kinehand-cascade";
/// The manifest / module contract version this code implements.
pub const FORMAT_VERSION: u32 = 1;

/// What the ParamNet regresses (paper Sec. V-A).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Kind {
    /// 21 joints directly (63 outputs), no kinematic layer.
    Direct,
    /// Pose only; the shape is fixed to the training mean.
    Fixed,
    /// All 61 hand parameters: shape regressed per frame.
    Variable,
}

/// A network kind (training/kinehand_training/nets.py).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Net {
    /// The basic CNN: convolutions with max pooling, two fully connected layers.
    #[default]
    Cnn,
    /// The patch CNN: the input cut into patches, strided convolutions, two fully connected
    /// layers (the latency-first layout).
    Pcnn,
    /// The ResNet ParamNet.
    Resnet,
}

/// One appearance-normalization stage.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Stage {
    Box,
    Rot,
    Scale,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Variant {
    pub kind: Kind,
    /// The ParamNet.
    pub net: Net,
    /// Box-, Rot- and ScaleNet (exports before the patch CNN: the basic CNN).
    #[serde(default)]
    pub aux_net: Net,
    pub stages: Vec<Stage>,
}

impl Variant {
    pub fn has(&self, s: Stage) -> bool {
        self.stages.contains(&s)
    }

    /// "Variable Hand CNN with Box+Rot+ScaleNet", as the paper's tables name them.
    pub fn title(&self) -> String {
        let kind = match self.kind {
            Kind::Direct => "Direct",
            Kind::Fixed => "Fixed Hand",
            Kind::Variable => "Variable Hand",
        };
        let net = match self.net {
            Net::Cnn => "CNN",
            Net::Pcnn => "patch CNN",
            Net::Resnet => "ResNet",
        };
        if self.stages.is_empty() {
            return format!("{kind} {net}");
        }
        let names: Vec<&str> = self
            .stages
            .iter()
            .map(|s| match s {
                Stage::Box => "Box",
                Stage::Rot => "Rot",
                Stage::Scale => "Scale",
            })
            .collect();
        format!("{kind} {net} with {}Net", names.join("+"))
    }
}

/// The parts of the manifest the Rust side uses; the rest (training record) is kept as JSON.
/// Which entry of the TorchScript module the estimator calls.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Entry {
    /// `forward(images)` on the (B, 176, 176) crops (exports before the pooled entry).
    #[default]
    Forward,
    /// `forward_pooled(half, quarter)` on the crops pooled by 2 and 4 over measured pixels
    /// ([`crate::pool_depth2`]), which the estimator computes per frame.
    ForwardPooled,
    /// One call per network (`box_stage`, `rot_stage`, `scale_stage`, `param_stage`) on
    /// inputs the estimator pools, samples ([`crate::window`]) and cuts into the networks'
    /// patches itself: the graph holds only the networks.
    Stages,
}

/// The patch side each stage's entry takes its input in (`pixel_unshuffle`'s layout; 1: the
/// image as it is).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Patches {
    #[serde(rename = "box")]
    pub box_net: usize,
    pub rot: usize,
    pub scale: usize,
    pub param: usize,
}

impl Default for Patches {
    fn default() -> Self {
        Patches {
            box_net: 1,
            rot: 1,
            scale: 1,
            param: 1,
        }
    }
}

fn default_aux_px() -> usize {
    32
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    pub format: String,
    pub format_version: u32,
    pub layout_version: u32,
    pub name: String,
    pub variant: Variant,
    pub input_px: usize,
    pub cube_edge_mm: f64,
    /// The ParamNet window's side, pixels.
    pub crop_px: usize,
    /// The Rot- and ScaleNet windows' side, pixels.
    #[serde(default = "default_aux_px")]
    pub aux_px: usize,
    pub window_mm: f64,
    pub outputs: String,
    pub output_size: usize,
    pub mean_bone_sum_mm: f64,
    pub mean_shape: Vec<f64>,
    pub training: serde_json::Value,
    #[serde(default)]
    pub entry: Entry,
    #[serde(default)]
    pub patches: Patches,
    #[serde(default)]
    pub export: serde_json::Value,
    /// The TorchScript file, from `export.file` (default `cascade.pt`).
    #[serde(skip)]
    pub file: String,
    /// The handedness classifier beside the cascade, if the model has one
    /// (`training/kinehand_training/handedness.py`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub handedness: Option<HandednessNet>,
}

/// The manifest's `handedness` entry: a TorchScript module scoring the ParamNet's window at
/// the cascade's estimates, `forward(window (B, 1, px, px)) -> logit (B,)` of a right hand.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct HandednessNet {
    pub file: String,
    /// The window's side, pixels (over the manifest's `window_mm`).
    pub window_px: usize,
}

impl Manifest {
    /// Read and check `dir/manifest.json`.
    pub fn read(dir: &Path) -> Result<Manifest> {
        let path = dir.join("manifest.json");
        let text = std::fs::read_to_string(&path).map_err(|source| EstimatorError::Missing {
            path: path.clone(),
            source,
        })?;
        let mut m: Manifest =
            serde_json::from_str(&text).map_err(|e| EstimatorError::Manifest {
                path: path.clone(),
                reason: e.to_string(),
            })?;
        m.file = m
            .export
            .get("file")
            .and_then(|f| f.as_str())
            .unwrap_or("cascade.pt")
            .to_string();
        m.check(&path)?;
        Ok(m)
    }

    fn check(&self, path: &Path) -> Result<()> {
        let mismatch = |what: &'static str, found: String, expected: String| {
            Err(EstimatorError::Mismatch {
                path: path.to_path_buf(),
                what,
                found,
                expected,
            })
        };
        if self.format != FORMAT {
            return mismatch("format", self.format.clone(), FORMAT.into());
        }
        if self.format_version != FORMAT_VERSION {
            return mismatch(
                "format_version",
                self.format_version.to_string(),
                FORMAT_VERSION.to_string(),
            );
        }
        if self.layout_version != LAYOUT_VERSION {
            return mismatch(
                "layout_version (Λ layout)",
                self.layout_version.to_string(),
                LAYOUT_VERSION.to_string(),
            );
        }
        if self.input_px != INPUT_PX {
            return mismatch("input_px", self.input_px.to_string(), INPUT_PX.to_string());
        }
        let cube = CubeConfig::default();
        if self.cube_edge_mm != cube.edge_mm {
            return mismatch(
                "cube_edge_mm (pre-processing)",
                self.cube_edge_mm.to_string(),
                cube.edge_mm.to_string(),
            );
        }
        let want = match self.variant.kind {
            Kind::Direct => (63, "joints"),
            Kind::Fixed | Kind::Variable => (61, "params"),
        };
        if self.output_size != want.0 || self.outputs != want.1 {
            return mismatch(
                "outputs",
                format!("{} × {}", self.output_size, self.outputs),
                format!("{} × {}", want.0, want.1),
            );
        }
        let p = &self.patches;
        for (what, px, patch) in [
            (
                "patches.box (BoxNet's 44-pixel input)",
                crate::QUARTER_PX,
                p.box_net,
            ),
            ("patches.rot (aux_px window)", self.aux_px, p.rot),
            ("patches.scale (aux_px window)", self.aux_px, p.scale),
            ("patches.param (crop_px window)", self.crop_px, p.param),
        ] {
            if patch == 0 || px == 0 || px % patch != 0 || px > kinehand_depth::window::MAX_PX {
                return mismatch(
                    what,
                    format!("{patch} for {px} pixels"),
                    "a divisor of the side".into(),
                );
            }
        }
        for (what, px) in [("aux_px", self.aux_px), ("crop_px", self.crop_px)] {
            if px % 8 != 0 {
                return mismatch(
                    what,
                    px.to_string(),
                    "a multiple of 8 (the windows' lanes)".into(),
                );
            }
        }
        if let Some(h) = &self.handedness {
            let px = h.window_px;
            if px == 0 || px % 8 != 0 || px > kinehand_depth::window::MAX_PX {
                return mismatch(
                    "handedness.window_px",
                    px.to_string(),
                    "a multiple of 8 up to the windows' largest side".into(),
                );
            }
        }
        if !(self.window_mm.is_finite() && self.window_mm > 0.0) {
            return Err(EstimatorError::Manifest {
                path: path.to_path_buf(),
                reason: format!("window_mm {} is not > 0", self.window_mm),
            });
        }
        if !(self.mean_bone_sum_mm.is_finite() && self.mean_bone_sum_mm > 0.0) {
            return Err(EstimatorError::Manifest {
                path: path.to_path_buf(),
                reason: format!("mean_bone_sum_mm {} is not > 0", self.mean_bone_sum_mm),
            });
        }
        Ok(())
    }

    /// The subject ids the model was trained on (`training.subjects`), for seen/unseen splits.
    pub fn training_subjects(&self) -> Vec<i32> {
        self.training
            .get("subjects")
            .and_then(|s| s.as_array())
            .map(|a| {
                a.iter()
                    .filter_map(|v| v.as_i64())
                    .map(|v| v as i32)
                    .collect()
            })
            .unwrap_or_default()
    }
}
