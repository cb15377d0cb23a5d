//! A pose's confidence from the crop the network saw (docs/DESIGN.md §5, "Confidence"): do the
//! estimated joints lie on the hand, just behind its surface?
//!
//! The cascade has no uncertainty output, but the depth it was given can check its answer at
//! no cost worth measuring (21 lookups of a 3×3 neighbourhood): a joint centre of a real hand
//! sits a few millimetres to a few centimetres behind the skin the camera sees. A joint that
//! projects onto background, or floats in front of the surface, is wrong. A joint far behind
//! the surface may be hidden by another finger (self-occlusion is common), so that side is
//! penalized more slowly.

use crate::preprocess::CubeFrame;
use nalgebra::Vector3;

/// A joint up to this far in front of the nearest surface (mm) still counts as on it: the
/// median filter and the sensor's noise move the surface by a few millimetres.
pub const IN_FRONT_TOLERANCE_MM: f64 = 10.0;
/// A joint up to this far behind the nearest surface (mm) counts as inside the hand: the palm
/// and the thumb's base are about 30 mm thick.
pub const BEHIND_TOLERANCE_MM: f64 = 30.0;
/// Beyond the tolerance, a joint's score falls as exp(−(excess / σ)²) with this σ in front…
pub const IN_FRONT_SIGMA_MM: f64 = 15.0;
/// …and this σ behind (possibly occluded).
pub const BEHIND_SIGMA_MM: f64 = 60.0;

/// One joint's agreement with the crop, in [0, 1]: 0 when its projection and the cells around
/// it are background or outside the crop.
pub fn joint_agreement(geometry: &CubeFrame, crop: &[f32], joint_camera_mm: &Vector3<f64>) -> f64 {
    let n = geometry.cube.size_px;
    if crop.len() != n * n || !joint_camera_mm.iter().all(|v| v.is_finite()) {
        return 0.0;
    }
    let g = geometry.cube_to_grid(&geometry.camera_to_cube(joint_camera_mm));
    let (ci, cj) = (g.x.floor(), g.y.floor());
    if !(0.0..n as f64).contains(&ci) || !(0.0..n as f64).contains(&cj) {
        return 0.0;
    }
    let (ci, cj) = (ci as usize, cj as usize);
    // The nearest surface within one cell: the smallest foreground value (+1 is background).
    let mut surface = f64::INFINITY;
    for j in cj.saturating_sub(1)..=(cj + 1).min(n - 1) {
        for i in ci.saturating_sub(1)..=(ci + 1).min(n - 1) {
            let v = f64::from(crop[j * n + i]);
            if v < 1.0 && v < surface {
                surface = v;
            }
        }
    }
    if !surface.is_finite() {
        return 0.0;
    }
    let behind_mm = (g.z - surface) * geometry.cube.half_mm();
    let excess_front = (-behind_mm - IN_FRONT_TOLERANCE_MM).max(0.0) / IN_FRONT_SIGMA_MM;
    let excess_behind = (behind_mm - BEHIND_TOLERANCE_MM).max(0.0) / BEHIND_SIGMA_MM;
    (-(excess_front * excess_front) - excess_behind * excess_behind).exp()
}

/// The mean agreement of `joints` with the crop, in [0, 1]; 0 for no joints.
pub fn depth_agreement(
    geometry: &CubeFrame,
    crop: &[f32],
    joints_camera_mm: &[Vector3<f64>],
) -> f32 {
    if joints_camera_mm.is_empty() {
        return 0.0;
    }
    let sum: f64 = joints_camera_mm
        .iter()
        .map(|p| joint_agreement(geometry, crop, p))
        .sum();
    (sum / joints_camera_mm.len() as f64) as f32
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::preprocess::CubeConfig;

    /// A flat surface 20 mm in front of the centre over the middle third of the crop,
    /// background elsewhere.
    fn slab() -> (CubeFrame, Vec<f32>) {
        let cube = CubeConfig::default();
        let geometry = CubeFrame::new(Vector3::new(0.0, 0.0, 500.0), cube).unwrap();
        let n = cube.size_px;
        let mut crop = vec![1.0f32; n * n];
        let surface = (-20.0 / cube.half_mm()) as f32;
        for j in n / 3..2 * n / 3 {
            for i in n / 3..2 * n / 3 {
                crop[j * n + i] = surface;
            }
        }
        (geometry, crop)
    }

    #[test]
    fn a_joint_just_behind_the_surface_scores_one() {
        let (g, crop) = slab();
        // The surface is at z = 480 mm on the axis; 10 mm behind it.
        let p = Vector3::new(0.0, 0.0, 490.0);
        assert_eq!(joint_agreement(&g, &crop, &p), 1.0);
        // At the tolerances' edges, still one.
        assert_eq!(
            joint_agreement(&g, &crop, &Vector3::new(0.0, 0.0, 471.0)),
            1.0
        );
        assert_eq!(
            joint_agreement(&g, &crop, &Vector3::new(0.0, 0.0, 509.0)),
            1.0
        );
    }

    #[test]
    fn off_the_silhouette_or_outside_the_crop_scores_zero() {
        let (g, crop) = slab();
        // 120 mm to the side: background there.
        assert_eq!(
            joint_agreement(&g, &crop, &Vector3::new(120.0, 0.0, 490.0)),
            0.0
        );
        // Far outside the cube.
        assert_eq!(
            joint_agreement(&g, &crop, &Vector3::new(900.0, 0.0, 490.0)),
            0.0
        );
        assert_eq!(
            joint_agreement(&g, &crop, &Vector3::new(f64::NAN, 0.0, 490.0)),
            0.0
        );
        // A crop of the wrong size.
        assert_eq!(
            joint_agreement(&g, &crop[1..], &Vector3::new(0.0, 0.0, 490.0)),
            0.0
        );
    }

    #[test]
    fn floating_in_front_falls_faster_than_hidden_behind() {
        let (g, crop) = slab();
        // 40 mm in front of the surface (30 mm past the tolerance) against 60 mm behind it
        // (30 mm past its tolerance).
        let front = joint_agreement(&g, &crop, &Vector3::new(0.0, 0.0, 440.0));
        let behind = joint_agreement(&g, &crop, &Vector3::new(0.0, 0.0, 540.0));
        assert!((front - (-4.0f64).exp()).abs() < 1e-3, "front {front}");
        assert!((behind - (-0.25f64).exp()).abs() < 1e-3, "behind {behind}");
        assert!(front < behind);
    }

    #[test]
    fn the_mean_over_joints() {
        let (g, crop) = slab();
        let on = Vector3::new(0.0, 0.0, 490.0);
        let off = Vector3::new(120.0, 0.0, 490.0);
        assert_eq!(depth_agreement(&g, &crop, &[on, on, off, off]), 0.5);
        assert_eq!(depth_agreement(&g, &crop, &[]), 0.0);
    }
}
