//! The 61 hand parameters Λ (DESIGN.md §2) and their layout.
//!
//! | slice   | meaning                                                   | unit |
//! |---------|-----------------------------------------------------------|------|
//! | 0..3    | hand base translation b_t (position of MMCP)              | mm   |
//! | 3..6    | hand base rotation b_r (axis-angle)                       | rad  |
//! | 6..21   | base vectors v_T, v_I, v_R, v_P, v_W in the hand-base frame | mm |
//! | 21..36  | bone lengths, 3 per finger, T, I, M, R, P                 | mm   |
//! | 36..61  | joint angles, 5 per finger, T, I, M, R, P                 | rad  |

use crate::joints::Finger;
use nalgebra::{Rotation3, Vector3};
use std::ops::Range;

/// Number of hand parameters.
pub const N_PARAMS: usize = 61;
/// Number of joint angles.
pub const N_ANGLES: usize = 25;
/// Number of finger bone lengths.
pub const N_BONE_LENGTHS: usize = 15;
/// Shape parameters: the five base vectors and the 15 bone lengths (Λ[6..36]).
pub const N_SHAPE: usize = 30;
/// Pose parameters: the base 6D pose and the 25 angles.
pub const N_POSE: usize = 31;

/// Parameter-layout version, carried by exported models and golden files.
pub const LAYOUT_VERSION: u32 = 1;

pub const BASE_T: Range<usize> = 0..3;
pub const BASE_R: Range<usize> = 3..6;
pub const VECTORS: Range<usize> = 6..21;
pub const BONES: Range<usize> = 21..36;
pub const ANGLES: Range<usize> = 36..61;
pub const SHAPE: Range<usize> = 6..36;

/// Slot of a digit's base vector among the five vectors (T, I, R, P, W); the middle
/// finger has none because its MCP is the hand base.
pub fn vector_slot(finger: Finger) -> Option<usize> {
    match finger {
        Finger::Thumb => Some(0),
        Finger::Index => Some(1),
        Finger::Middle => None,
        Finger::Ring => Some(2),
        Finger::Pinky => Some(3),
    }
}

/// Slot of the wrist vector v_W among the five vectors.
pub const WRIST_VECTOR_SLOT: usize = 4;

/// Index in Λ of the first coordinate of a base vector slot (0..5).
pub fn vector_index(slot: usize) -> usize {
    VECTORS.start + 3 * slot
}

/// Index in Λ of bone `k` (0..3, proximal to distal) of a finger.
pub fn bone_index(finger: Finger, k: usize) -> usize {
    BONES.start + 3 * finger.index() + k
}

/// Index in Λ of angle `n` (0..5, DH order) of a finger.
pub fn angle_index(finger: Finger, n: usize) -> usize {
    ANGLES.start + 5 * finger.index() + n
}

/// Index in Λ of the pose parameter `p` (0..31): b_t, b_r, then the 25 angles.
pub fn pose_param_index(p: usize) -> usize {
    if p < 6 {
        p
    } else {
        ANGLES.start + p - 6
    }
}

/// The hand parameters Λ as a plain array in the layout of docs/DESIGN.md §2.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HandParams(pub [f64; N_PARAMS]);

impl Default for HandParams {
    fn default() -> Self {
        HandParams([0.0; N_PARAMS])
    }
}

impl HandParams {
    pub fn from_slice(values: &[f64]) -> Option<Self> {
        let arr: [f64; N_PARAMS] = values.try_into().ok()?;
        Some(HandParams(arr))
    }

    /// Λ from a shape and a pose.
    pub fn from_parts(shape: &HandShape, pose: &HandPose) -> Self {
        let mut p = HandParams::default();
        p.set_shape(shape);
        p.set_pose(pose);
        p
    }

    pub fn base_translation(&self) -> Vector3<f64> {
        Vector3::new(self.0[0], self.0[1], self.0[2])
    }

    pub fn base_axis_angle(&self) -> Vector3<f64> {
        Vector3::new(self.0[3], self.0[4], self.0[5])
    }

    pub fn base_rotation(&self) -> Rotation3<f64> {
        Rotation3::new(self.base_axis_angle())
    }

    pub fn angles(&self) -> &[f64] {
        &self.0[ANGLES]
    }

    pub fn angles_mut(&mut self) -> &mut [f64] {
        &mut self.0[ANGLES]
    }

    pub fn shape(&self) -> HandShape {
        let mut s = HandShape::default();
        s.0.copy_from_slice(&self.0[SHAPE]);
        s
    }

    pub fn set_shape(&mut self, shape: &HandShape) {
        self.0[SHAPE].copy_from_slice(&shape.0);
    }

    pub fn pose(&self) -> HandPose {
        let mut p = HandPose::default();
        for (i, v) in p.0.iter_mut().enumerate() {
            *v = self.0[pose_param_index(i)];
        }
        p
    }

    pub fn set_pose(&mut self, pose: &HandPose) {
        for (i, v) in pose.0.iter().enumerate() {
            self.0[pose_param_index(i)] = *v;
        }
    }

    /// Keep the base rotation angle in [0, π] by wrapping the axis-angle vector
    /// (the same rotation, a canonical parameter).
    pub fn canonicalize_rotation(&mut self) {
        let r = self.base_axis_angle();
        let angle = r.norm();
        if angle > std::f64::consts::PI {
            let axis = r / angle;
            let wrapped = angle - 2.0 * std::f64::consts::PI;
            let v = axis * wrapped;
            self.0[3..6].copy_from_slice(v.as_slice());
        }
    }
}

/// The 30 shape parameters Λ[6..36]: base vectors v_T, v_I, v_R, v_P, v_W (mm, hand-base
/// frame) then the 15 bone lengths (mm).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HandShape(pub [f64; N_SHAPE]);

impl Default for HandShape {
    fn default() -> Self {
        HandShape([0.0; N_SHAPE])
    }
}

impl HandShape {
    /// A medium adult hand in round numbers (about 185 mm from wrist to middle fingertip).
    /// Only a starting point and the prior of regularized fits: every fit replaces it.
    pub fn typical_adult() -> Self {
        let mut s = HandShape::default();
        // Base vectors in the hand-base frame (x toward the fingers, y toward the thumb,
        // z out of the back of the hand), relative to MMCP.
        s.set_vector(0, Vector3::new(-62.0, 28.0, -12.0)); // thumb CMC
        s.set_vector(1, Vector3::new(-3.0, 22.0, 0.0)); // index MCP
        s.set_vector(2, Vector3::new(-5.0, -20.0, 0.0)); // ring MCP
        s.set_vector(3, Vector3::new(-14.0, -38.0, 0.0)); // pinky MCP
        s.set_vector(4, Vector3::new(-85.0, 0.0, 0.0)); // wrist
        let bones = [
            [44.0, 32.0, 28.0], // thumb: metacarpal, proximal, distal phalanx (to tip)
            [42.0, 25.0, 22.0],
            [46.0, 29.0, 24.0],
            [43.0, 28.0, 24.0],
            [34.0, 20.0, 21.0],
        ];
        for (f, b) in bones.iter().enumerate() {
            s.0[15 + 3 * f..15 + 3 * f + 3].copy_from_slice(b);
        }
        s
    }

    /// Base vector slot 0..5 (T, I, R, P, W).
    pub fn vector(&self, slot: usize) -> Vector3<f64> {
        Vector3::new(self.0[3 * slot], self.0[3 * slot + 1], self.0[3 * slot + 2])
    }

    pub fn set_vector(&mut self, slot: usize, v: Vector3<f64>) {
        self.0[3 * slot..3 * slot + 3].copy_from_slice(v.as_slice());
    }

    /// Bone `k` (0..3) of a finger, mm.
    pub fn bone(&self, finger: Finger, k: usize) -> f64 {
        self.0[15 + 3 * finger.index() + k]
    }

    pub fn bones(&self) -> &[f64] {
        &self.0[15..30]
    }

    /// Sum of the 20 bone lengths (5 wrist-to-base + 15 finger bones), mm: the numerator of
    /// the hand scale s.
    pub fn total_bone_length(&self) -> f64 {
        let wrist = self.vector(WRIST_VECTOR_SLOT);
        let mut sum: f64 = self.bones().iter().sum();
        for f in Finger::ALL {
            let base = match vector_slot(f) {
                Some(slot) => self.vector(slot),
                None => Vector3::zeros(),
            };
            sum += (base - wrist).norm();
        }
        sum
    }

    /// Wrist to middle fingertip along the straight hand, mm: the wrist vector's length plus
    /// the middle finger's three bones (anthropometry's hand length).
    pub fn hand_length_mm(&self) -> f64 {
        self.vector(WRIST_VECTOR_SLOT).norm()
            + (0..3).map(|k| self.bone(Finger::Middle, k)).sum::<f64>()
    }

    /// Every value finite and every bone at least `min_bone_mm` long.
    pub fn is_valid(&self, min_bone_mm: f64) -> bool {
        self.0.iter().all(|v| v.is_finite()) && self.bones().iter().all(|&b| b >= min_bone_mm)
    }
}

/// The 31 pose parameters: b_t (3), b_r (3), the 25 angles.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HandPose(pub [f64; N_POSE]);

impl Default for HandPose {
    fn default() -> Self {
        HandPose([0.0; N_POSE])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn layout_indices_cover_the_61_parameters_once() {
        let mut seen = [0u8; N_PARAMS];
        for i in BASE_T.chain(BASE_R) {
            seen[i] += 1;
        }
        for slot in 0..5 {
            for k in 0..3 {
                seen[vector_index(slot) + k] += 1;
            }
        }
        for f in Finger::ALL {
            for k in 0..3 {
                seen[bone_index(f, k)] += 1;
            }
            for n in 0..5 {
                seen[angle_index(f, n)] += 1;
            }
        }
        assert!(seen.iter().all(|&c| c == 1));
        assert_eq!(angle_index(Finger::Pinky, 4), 60);
        assert_eq!(bone_index(Finger::Thumb, 0), 21);
    }

    #[test]
    fn shape_and_pose_round_trip_through_params() {
        let shape = HandShape::typical_adult();
        let mut pose = HandPose::default();
        for (i, v) in pose.0.iter_mut().enumerate() {
            *v = i as f64 * 0.01;
        }
        let p = HandParams::from_parts(&shape, &pose);
        assert_eq!(p.shape(), shape);
        assert_eq!(p.pose(), pose);
        assert_eq!(p.0[36], pose.0[6]);
    }
}
