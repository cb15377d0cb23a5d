//! Hand shape from 21 joints: the hand-base frame, base vectors and bone lengths, the hand
//! scale s, and the ground-truth transforms t, α_z, s of the cascade (DESIGN.md §2).
//!
//! The hand-base frame of a set of joints: origin MMCP; x along W → MMCP; y toward IMCP from
//! PMCP, made orthogonal to x; z = x × y (out of the back of a right hand). With this choice
//! the wrist vector of a measured hand is (−|W − MMCP|, 0, 0).

use crate::error::{HandError, Result};
use crate::fkine::Joints;
use crate::joints::{Finger, Joint};
use crate::params::{self, HandShape};
use nalgebra::{Matrix3, Rotation3, Vector3};

/// The hand-base frame of a set of joints: rotation (columns x, y, z in camera axes) and
/// origin (MMCP).
pub fn hand_base_frame(joints: &Joints) -> Result<(Rotation3<f64>, Vector3<f64>)> {
    for (i, j) in joints.iter().enumerate() {
        if !j.iter().all(|v| v.is_finite()) {
            return Err(HandError::NonFiniteJoint { joint: i });
        }
    }
    let w = joints[Joint::W.index()];
    let m = joints[Joint::MMCP.index()];
    let x = m - w;
    if x.norm() < 1e-6 {
        return Err(HandError::DegenerateFrame { a: "W", b: "MMCP" });
    }
    let x = x.normalize();
    let across = joints[Joint::IMCP.index()] - joints[Joint::PMCP.index()];
    let y = across - x * across.dot(&x);
    if y.norm() < 1e-6 {
        return Err(HandError::DegenerateFrame {
            a: "IMCP",
            b: "PMCP",
        });
    }
    let y = y.normalize();
    let z = x.cross(&y);
    let r = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x, y, z]));
    Ok((r, m))
}

/// Shape (base vectors and bone lengths) and base pose of a set of 21 joints.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MeasuredHand {
    pub shape: HandShape,
    pub base_rotation: Rotation3<f64>,
    pub base_translation: Vector3<f64>,
}

pub fn shape_from_joints(joints: &Joints) -> Result<MeasuredHand> {
    let (r, origin) = hand_base_frame(joints)?;
    let rt = r.inverse();
    let mut shape = HandShape::default();
    for f in Finger::ALL {
        if let Some(slot) = params::vector_slot(f) {
            shape.set_vector(slot, rt * (joints[f.base_joint().index()] - origin));
        }
        let chain = f.chain_joints();
        let mut prev = joints[f.base_joint().index()];
        for (k, j) in chain.iter().enumerate() {
            let p = joints[j.index()];
            shape.0[15 + 3 * f.index() + k] = (p - prev).norm();
            prev = p;
        }
    }
    shape.set_vector(
        params::WRIST_VECTOR_SLOT,
        rt * (joints[Joint::W.index()] - origin),
    );
    Ok(MeasuredHand {
        shape,
        base_rotation: r,
        base_translation: origin,
    })
}

/// Sum of the 20 bone lengths of a set of joints (5 wrist-to-base + 15 finger bones), mm.
pub fn total_bone_length(joints: &Joints) -> f64 {
    crate::joints::BONES
        .iter()
        .map(|&(a, b)| (joints[a] - joints[b]).norm())
        .sum()
}

/// Hand scale s: the hand's total bone length over the training set's mean total.
pub fn hand_scale(joints: &Joints, mean_total_bone_length_mm: f64) -> f64 {
    total_bone_length(joints) / mean_total_bone_length_mm
}

/// The cascade's ground-truth transforms of one hand, in the pre-processed cube frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GroundTruthTransforms {
    /// MMCP − COM, mm (BoxNet's target).
    pub t_mm: Vector3<f64>,
    /// Angle of MTIP − MMCP in the image plane, from +x toward +y (y down), radians in
    /// (−π, π] (RotNet's target).
    pub alpha_z_rad: f64,
    /// Hand scale s (ScaleNet's target).
    pub scale: f64,
}

/// Transforms of joints already in the cube frame (rotated by R_CAM), relative to `com`.
pub fn ground_truth_transforms(
    joints_cube: &Joints,
    com_cube: &Vector3<f64>,
    mean_total_bone_length_mm: f64,
) -> GroundTruthTransforms {
    let mmcp = joints_cube[Joint::MMCP.index()];
    let dir = joints_cube[Joint::MTIP.index()] - mmcp;
    GroundTruthTransforms {
        t_mm: mmcp - com_cube,
        alpha_z_rad: dir.y.atan2(dir.x),
        scale: hand_scale(joints_cube, mean_total_bone_length_mm),
    }
}

/// The paper's back-transform (eq. 5): `j = R_z(α_z) · (s · j̃) + t`.
pub fn back_transform(
    normalized: &Joints,
    t_mm: &Vector3<f64>,
    alpha_z_rad: f64,
    scale: f64,
) -> Joints {
    let rz = Rotation3::from_axis_angle(&Vector3::z_axis(), alpha_z_rad);
    normalized.map(|j| rz * (j * scale) + t_mm)
}

/// Mean of several shapes, value by value (the paper's "fixed hand").
pub fn mean_shape(shapes: &[HandShape]) -> Option<HandShape> {
    if shapes.is_empty() {
        return None;
    }
    let mut m = HandShape::default();
    for s in shapes {
        for (a, b) in m.0.iter_mut().zip(s.0.iter()) {
            *a += b;
        }
    }
    for a in m.0.iter_mut() {
        *a /= shapes.len() as f64;
    }
    Some(m)
}
