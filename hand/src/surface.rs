//! The hand's surface around its skeleton: how thick the typical adult's bones and palm are.
//! The synthetic renderer draws these volumes (`synth/src/render.rs`) and the OpenXR joints
//! report them as joint radii ([`crate::openxr`]); both scale them by [`hand_size`].

use crate::params::HandShape;

/// Capsule radius per digit (T, I, M, R, P) and bone (proximal → distal) of
/// [`HandShape::typical_adult`], mm.
pub const TYPICAL_ADULT_BONE_RADIUS_MM: [[f64; 3]; 5] = [
    [12.0, 10.5, 8.5], // thumb: metacarpal (thenar), proximal, distal
    [9.5, 8.5, 7.0],
    [9.5, 8.5, 7.0],
    [9.0, 8.0, 6.5],
    [8.0, 7.0, 6.0],
];

/// Half the typical adult palm's thickness, mm.
pub const TYPICAL_ADULT_PALM_HALF_THICKNESS_MM: f64 = 13.5;

/// The hand size of a shape: its total bone length over [`HandShape::typical_adult`]'s.
pub fn hand_size(shape: &HandShape) -> f64 {
    shape.total_bone_length() / HandShape::typical_adult().total_bone_length()
}
