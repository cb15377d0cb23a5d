//! Random hands for tests, benchmarks and the demo: shapes around a typical adult hand,
//! angles uniform inside the limits, base poses in front of the camera. Deterministic from
//! the caller's RNG.

use crate::limits::JointLimits;
use crate::params::{HandParams, HandPose, HandShape};
use nalgebra::{Rotation3, Unit, Vector3};
use rand::Rng;

/// A shape: the typical adult hand scaled by U(0.8, 1.2), each value jittered by ±8 %.
pub fn random_shape<R: Rng>(rng: &mut R) -> HandShape {
    let mut s = HandShape::typical_adult();
    let scale = rng.random_range(0.8..1.2);
    for v in s.0.iter_mut() {
        *v *= scale * rng.random_range(0.92..1.08);
    }
    s
}

/// A pose: every angle uniform in its limits (shrunk by `margin` radians on each side),
/// a uniformly random base rotation, the hand base 300–700 mm in front of the camera.
pub fn random_pose<R: Rng>(rng: &mut R, limits: &JointLimits, margin: f64) -> HandPose {
    let mut p = HandPose::default();
    p.0[0] = rng.random_range(-100.0..100.0);
    p.0[1] = rng.random_range(-100.0..100.0);
    p.0[2] = rng.random_range(300.0..700.0);
    let axis = loop {
        let v = Vector3::new(
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
        );
        let n: f64 = v.norm();
        if n > 0.1 && n <= 1.0 {
            break Unit::new_normalize(v);
        }
    };
    let r = Rotation3::from_axis_angle(&axis, rng.random_range(0.0..std::f64::consts::PI));
    p.0[3..6].copy_from_slice(r.scaled_axis().as_slice());
    for i in 0..25 {
        let (lo, hi) = (limits.low_rad[i] + margin, limits.up_rad[i] - margin);
        p.0[6 + i] = rng.random_range(lo..hi);
    }
    p
}

/// Random shape and pose together.
pub fn random_params<R: Rng>(rng: &mut R, limits: &JointLimits, margin: f64) -> HandParams {
    HandParams::from_parts(&random_shape(rng), &random_pose(rng, limits, margin))
}
