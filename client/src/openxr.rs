//! OpenXR-style joints of a result (cargo feature `openxr`): the 26 joints of
//! `XR_EXT_hand_tracking` in `XrHandJointEXT` order, each with a position, an orientation and
//! a radius, from the result's hand parameters Λ through the hand model's forward kinematics
//! (`kinehand_hand::openxr`, which documents the mapping; docs/HAND_MODEL.md).
//!
//! Positions and orientations are in the camera frame of the result (mm; x right, y down,
//! z forward, right-handed); an application moves them into its own space with the camera's
//! pose. The thumb, index, … joints of the 21-joint result are among them, equal to the
//! result's joints to single precision (the wire carries Λ as `f32`).

use kinehand_hand::fkine::HandModel;
use kinehand_hand::params::HandParams;
use kinehand_proto::PoseResult;

pub use kinehand_hand::openxr::{METACARPAL_FRACTION, XR_JOINT_COUNT, XR_JOINT_NAMES};

/// One OpenXR joint, in the layout of `XrHandJointLocationEXT`'s pose and radius.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct XrJoint {
    /// Position, camera mm.
    pub position_mm: [f32; 3],
    /// Orientation as a unit quaternion (x, y, z, w), like `XrQuaternionf`.
    pub orientation: [f32; 4],
    /// Distance from the joint to the skin, mm.
    pub radius_mm: f32,
}

/// The 26 OpenXR joints of a result's pose; `None` without a pose or without Λ (a network
/// that regresses joints directly).
pub fn xr_joints(result: &PoseResult) -> Option<[XrJoint; XR_JOINT_COUNT]> {
    let params = result.params()?;
    let mut p = HandParams::default();
    for (dst, &src) in p.0.iter_mut().zip(params) {
        *dst = f64::from(src);
    }
    let joints = kinehand_hand::openxr::xr_joints(&HandModel::default(), &p);
    Some(joints.map(|j| {
        let q = j.orientation.quaternion();
        XrJoint {
            position_mm: [
                j.position_mm.x as f32,
                j.position_mm.y as f32,
                j.position_mm.z as f32,
            ],
            orientation: [q.i as f32, q.j as f32, q.k as f32, q.w as f32],
            radius_mm: j.radius_mm as f32,
        }
    }))
}

#[cfg(test)]
mod tests {
    use super::*;
    use kinehand_hand::limits::JointLimits;
    use kinehand_hand::sample::random_params;
    use kinehand_proto::{Status, NUM_JOINTS};
    use rand::rngs::StdRng;
    use rand::SeedableRng;

    /// A result as the service makes it: Λ (as f32) and the joints FKINE gives for it.
    fn result_of(p: &HandParams) -> PoseResult {
        let mut r = PoseResult {
            has_pose: 1,
            has_params: 1,
            ..PoseResult::default()
        };
        for (dst, &src) in r.params.iter_mut().zip(&p.0) {
            *dst = src as f32;
        }
        let joints = HandModel::default().fkine(p);
        for (dst, j) in r.joints.iter_mut().zip(&joints) {
            *dst = [j.x as f32, j.y as f32, j.z as f32];
        }
        r
    }

    #[test]
    fn the_result_joints_are_among_the_openxr_joints() {
        let mut rng = StdRng::seed_from_u64(3);
        let limits = JointLimits::default();
        // XrHandJointEXT index of each of the 21 joints (W, MCPs, then PIP/DIP/TIP per digit).
        let mut of = [0usize; NUM_JOINTS];
        of[0] = 1;
        for f in 0..5 {
            let first = if f == 0 { 2 } else { 2 + 5 * f };
            of[1 + f] = first;
            for k in 0..3 {
                of[6 + 3 * f + k] = first + 1 + k;
            }
        }
        for _ in 0..20 {
            let mut p = random_params(&mut rng, &limits, 0.0);
            p.0[2] += 500.0; // in front of the camera
            let r = result_of(&p);
            let xr = xr_joints(&r).expect("a pose with Λ");
            for (j, &k) in of.iter().enumerate() {
                let d: f32 = (0..3)
                    .map(|c| (xr[k].position_mm[c] - r.joints[j][c]).powi(2))
                    .sum::<f32>()
                    .sqrt();
                assert!(d < 0.05, "joint {j} vs {}: {d} mm", XR_JOINT_NAMES[k]);
            }
            for j in &xr {
                let n: f32 = j.orientation.iter().map(|v| v * v).sum();
                assert!((n - 1.0).abs() < 1e-5, "unit quaternion");
                assert!(j.radius_mm > 0.0);
            }
        }
    }

    #[test]
    fn no_pose_or_no_params_gives_no_openxr_joints() {
        let p = HandParams::default();
        let mut r = result_of(&p);
        r.has_params = 0;
        assert!(xr_joints(&r).is_none(), "joints only (a Direct network)");
        let mut r = result_of(&p);
        r.set_status(
            Status::NO_HAND,
            kinehand_proto::Reason::NOTHING_IN_RANGE,
            "",
        );
        assert!(xr_joints(&r).is_none(), "no pose");
    }
}
