//! The kinehand hand model: a kinematic hand whose shape (bone lengths, finger bases) is a
//! variable, as in Wöhlke, Li & Lee, "Model-based hand pose estimation for generalized hand
//! shape with appearance normalization" (Sec. IV-C).
//!
//! Λ (61 parameters, [`params`]) → [`fkine`] → 21 joints ([`joints`], HANDS 2017 order), with
//! the DH tables in [`dh`], joint limits and L_constr in [`limits`], shape and ground-truth
//! transforms from joints in [`shape`], and fits of Λ to labelled points in [`ik`] through the
//! dataset maps of [`joint_map`].
//!
//! ```
//! use kinehand_hand::prelude::*;
//!
//! let model = HandModel::default();
//! let mut p = HandParams::from_parts(&HandShape::typical_adult(), &HandPose::default());
//! p.0[angle_index(Finger::Index, 3)] = 0.5; // bend the index PIP
//! let joints = model.fkine(&p);
//! assert_eq!(joints.len(), 21);
//! ```

/// Anatomical bounds of the hand shape.
pub mod anatomy;
/// Denavit–Hartenberg tables of the digits.
pub mod dh;
/// Typed errors.
pub mod error;
/// Forward kinematics and its Jacobian.
pub mod fkine;
/// Inverse kinematics.
pub mod ik;
/// Dataset joint maps.
pub mod joint_map;
/// The 21 joints and five digits.
pub mod joints;
/// Joint limits, L_constr, violation statistics.
pub mod limits;
/// OpenXR-style joints: 26 poses with orientations and radii.
pub mod openxr;
/// The parameter vector Λ.
pub mod params;
/// Random hands for tests, benchmarks and the demo.
pub mod sample;
/// Shape from joints, hand scale, ground-truth transforms.
pub mod shape;
/// The thickness of bones and palm around the skeleton.
pub mod surface;

/// The common imports.
pub mod prelude {
    pub use crate::error::{HandError, Result};
    pub use crate::fkine::{HandModel, Joints};
    pub use crate::ik::{Fitter, IkConfig, ShapeMode};
    pub use crate::joint_map::{DatasetFormat, JointMap};
    pub use crate::joints::{Finger, Joint};
    pub use crate::limits::{JointLimits, ViolationStats};
    pub use crate::params::{angle_index, bone_index, HandParams, HandPose, HandShape};
}
