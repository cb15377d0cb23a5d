//! Smooth motion between key poses: what the live tools' synthetic camera moves through.
//!
//! A loop of `n` frames passes through `k` key poses, easing (smoothstep) from each to the
//! next and from the last back to the first; Λ between two hands of one shape blends
//! translation and angles linearly and the base rotation by slerp, the wrist pose linearly.

use crate::ArmPose;
use kinehand_hand::params::{self, HandParams};
use nalgebra::{UnitQuaternion, Vector3};

/// Linear interpolation from `a` (s = 0) to `b` (s = 1).
pub fn lerp(a: f64, b: f64, s: f64) -> f64 {
    a + (b - a) * s
}

/// Λ between two hands of the same shape: translation and angles linear, the base rotation
/// by slerp (the shorter way round); the shape is `a`'s.
pub fn blend(a: &HandParams, b: &HandParams, s: f64) -> HandParams {
    let mut p = *a;
    for i in params::BASE_T.chain(params::ANGLES) {
        p.0[i] = lerp(a.0[i], b.0[i], s);
    }
    let qa = UnitQuaternion::from_scaled_axis(a.base_axis_angle());
    let qb = UnitQuaternion::from_scaled_axis(b.base_axis_angle());
    let q = qa.try_slerp(&qb, s, 1e-9).unwrap_or(qa);
    let r: Vector3<f64> = q.scaled_axis();
    p.0[params::BASE_R].copy_from_slice(r.as_slice());
    p
}

/// The wrist pose between two key poses.
pub fn blend_arm(a: &ArmPose, b: &ArmPose, s: f64) -> ArmPose {
    ArmPose {
        wrist_flexion_rad: lerp(a.wrist_flexion_rad, b.wrist_flexion_rad, s),
        wrist_deviation_rad: lerp(a.wrist_deviation_rad, b.wrist_deviation_rad, s),
    }
}

/// Where frame `i` of a loop of `n` frames through `k` key poses lies: the key pose it
/// leaves, the one it goes to (the first again after the last), and the eased fraction of
/// the way (smoothstep, so the hand slows into and out of each key pose).
pub fn loop_position(i: usize, n: usize, k: usize) -> (usize, usize, f64) {
    let u = (i * k) as f64 / n as f64;
    let seg = (u.floor() as usize).min(k - 1);
    let t = u - seg as f64;
    (seg, (seg + 1) % k, t * t * (3.0 - 2.0 * t))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_loop_passes_every_key_pose_and_eases_between_them() {
        assert_eq!(loop_position(0, 10, 5), (0, 1, 0.0));
        assert_eq!(loop_position(2, 10, 5), (1, 2, 0.0));
        assert_eq!(loop_position(9, 10, 5), (4, 0, 0.5));
        let (_, _, s) = loop_position(1, 40, 5);
        assert!(
            s > 0.0 && s < 0.125,
            "eased: slower than linear at the start ({s})"
        );
    }

    #[test]
    fn blend_is_each_end_and_keeps_the_shape() {
        let mut a = HandParams::default();
        let mut b = HandParams::default();
        a.0[0] = 10.0;
        b.0[0] = 30.0;
        b.0[40] = 1.0;
        b.0[25] = 99.0; // a bone length: the blend keeps a's shape
        assert_eq!(blend(&a, &b, 0.0).0, a.0);
        let mid = blend(&a, &b, 0.5);
        assert_eq!((mid.0[0], mid.0[40], mid.0[25]), (20.0, 0.5, a.0[25]));
    }
}
