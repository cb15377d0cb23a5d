//! The Denavit–Hartenberg tables of the five digits.
//!
//! Each digit is a chain of five revolute joints starting at its base (MCP for the fingers,
//! the thumb's CMC, called TMCP as in HANDS 2017). One DH row is
//! `T = Rz(θ + θ₀) · Tz(d) · Tx(a) · Rx(α)`, with θ the joint angle from Λ, θ₀ a fixed
//! offset, `d = 0` throughout, `a` either 0 or one of the finger's three bone lengths, and
//! α fixed. The chain starts in the hand-base frame, rotated by a fixed `base_rotation`
//! (identity for the fingers, the thumb's rest direction for the thumb).
//!
//! Hand-base frame: origin MMCP; +x toward the fingers (the middle finger at rest), +z out of
//! the back of the hand, +y = z × x (toward the thumb of a right hand). Rest pose (all θ = 0):
//! a flat open hand, the four fingers straight along +x, the thumb straight along its rest
//! direction in the palm plane.
//!
//! Fingers I, M, R, P (angles n = 0..5):
//!
//! | n | angle               | θ₀    | a   | α     | axis at rest          |
//! |---|---------------------|-------|-----|-------|-----------------------|
//! | 0 | MCP abduction       | −90°  | 0   | −90°  | +z (toward thumb > 0) |
//! | 1 | MCP twist           | −90°  | 0   | +90°  | +x (right-hand rule)  |
//! | 2 | MCP flexion         | +90°  | r₃  | 0     | +y (toward palm > 0)  |
//! | 3 | PIP flexion         | 0     | r₄  | 0     | +y                    |
//! | 4 | DIP flexion         | 0     | r₅  | 0     | +y                    |
//!
//! PIP, DIP and TIP are the origins after rows 2, 3 and 4. The twist turns the plane in which
//! the finger flexes about the finger's (abducted) rest direction, so flexed fingers may
//! converge as real ones do in a fist.
//!
//! Thumb (base rotation `Rz(φ)·Rx(−ψ)`: rest direction φ from +x toward +y in the palm
//! plane, pronated by ψ about it):
//!
//! | n | angle                      | θ₀ | a       | α     |
//! |---|----------------------------|----|---------|-------|
//! | 0 | CMC abduction (in plane)   | 0  | 0       | −90°  |
//! | 1 | CMC flexion (toward palm)  | 0  | r_T,2   | +90°  |
//! | 2 | MCP abduction              | 0  | 0       | −90°  |
//! | 3 | MCP flexion                | 0  | r_T,4   | 0     |
//! | 4 | IP flexion                 | 0  | r_T,5   | 0     |
//!
//! TPIP (the anatomical thumb MCP), TDIP (the IP joint) and TTIP are the origins after rows
//! 1, 3 and 4.

use crate::joints::Finger;
use nalgebra::{Matrix3, Rotation3, Vector3};
use std::f64::consts::FRAC_PI_2;

/// One DH row with its constants; `bone` names which of the finger's three bone lengths is
/// the row's `a` (`None`: a = 0).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DhRow {
    pub theta_offset_rad: f64,
    pub d_mm: f64,
    pub alpha_rad: f64,
    pub bone: Option<usize>,
}

impl DhRow {
    const fn new(theta_offset_rad: f64, alpha_rad: f64, bone: Option<usize>) -> Self {
        DhRow {
            theta_offset_rad,
            d_mm: 0.0,
            alpha_rad,
            bone,
        }
    }
}

/// The DH chain of one digit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ChainDef {
    /// Fixed rotation from the hand-base frame to the chain's frame 0.
    pub base_rotation: Matrix3<f64>,
    pub rows: [DhRow; 5],
    /// Rows after which PIP, DIP and TIP are reached.
    pub joint_rows: [usize; 3],
}

/// Thumb rest direction φ in the palm plane, from +x toward +y.
pub const THUMB_REST_DIRECTION_RAD: f64 = 50.0 * std::f64::consts::PI / 180.0;
/// Thumb pronation ψ about its rest direction: the thumb's nail faces partly sideways, so
/// its flexion moves the tip across the palm.
pub const THUMB_PRONATION_RAD: f64 = 60.0 * std::f64::consts::PI / 180.0;

/// Fingers I, M, R, P.
pub const FINGER_ROWS: [DhRow; 5] = [
    DhRow::new(-FRAC_PI_2, -FRAC_PI_2, None),
    DhRow::new(-FRAC_PI_2, FRAC_PI_2, None),
    DhRow::new(FRAC_PI_2, 0.0, Some(0)),
    DhRow::new(0.0, 0.0, Some(1)),
    DhRow::new(0.0, 0.0, Some(2)),
];

/// The thumb.
pub const THUMB_ROWS: [DhRow; 5] = [
    DhRow::new(0.0, -FRAC_PI_2, None),
    DhRow::new(0.0, FRAC_PI_2, Some(0)),
    DhRow::new(0.0, -FRAC_PI_2, None),
    DhRow::new(0.0, 0.0, Some(1)),
    DhRow::new(0.0, 0.0, Some(2)),
];

/// The chain of a digit for the given thumb rest direction and pronation.
pub fn chain(finger: Finger, thumb_direction_rad: f64, thumb_pronation_rad: f64) -> ChainDef {
    match finger {
        Finger::Thumb => ChainDef {
            base_rotation: (Rotation3::from_axis_angle(&Vector3::z_axis(), thumb_direction_rad)
                * Rotation3::from_axis_angle(&Vector3::x_axis(), -thumb_pronation_rad))
            .into_inner(),
            rows: THUMB_ROWS,
            joint_rows: [1, 3, 4],
        },
        _ => ChainDef {
            base_rotation: Matrix3::identity(),
            rows: FINGER_ROWS,
            joint_rows: [2, 3, 4],
        },
    }
}
