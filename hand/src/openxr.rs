//! OpenXR-style hand joints from Λ: the 26 joints of `XR_EXT_hand_tracking`, in
//! `XrHandJointEXT` order, each with a position, an orientation and a radius (docs/HAND_MODEL.md,
//! "OpenXR joints").
//!
//! - **Positions**: the 21 FKINE joints where OpenXR has them (the thumb's metacarpal joint is
//!   TMCP, its proximal TPIP, its distal TDIP; a finger's proximal joint is its MCP,
//!   intermediate PIP, distal DIP). The four fingers' metacarpal (carpometacarpal) joints are
//!   not in the model: they are put on the wrist→MCP segment at [`METACARPAL_FRACTION`] of its
//!   length. The palm is the middle of the middle finger's metacarpal bone, as OpenXR defines
//!   it.
//! - **Orientations** come from the kinematic chain: each joint takes the frame of the bone
//!   that starts at it (a tip the frame of the bone that ends at it). OpenXR's axes: −Z along
//!   the bone toward the fingertip, +Y out of the back of the finger, +X = Y × Z. The bone's
//!   flexion axis f and direction d give X = −f, Y = d × f, Z = −d; so they stay defined for a
//!   straight finger, where the joints alone could not tell which way the nail faces. The
//!   metacarpals and the wrist (rigid with the palm) take d from the wrist toward their MCP
//!   and f from the hand base's +y.
//! - **Radii**: the distance from the joint to the skin, the typical adult's bone and palm
//!   thickness ([`crate::surface`]) scaled by the hand's size.
//!
//! Everything is in the frame Λ lives in (the camera's, mm, for a service result: x right,
//! y down, z forward, a right-handed frame), for a right hand.

use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};

use crate::fkine::{BoneFrames, HandModel, Joints};
use crate::joints::{Finger, Joint, N_JOINTS};
use crate::params::HandParams;
use crate::surface::{
    hand_size, TYPICAL_ADULT_BONE_RADIUS_MM, TYPICAL_ADULT_PALM_HALF_THICKNESS_MM,
};

/// Number of OpenXR hand joints (`XR_HAND_JOINT_COUNT_EXT`).
pub const XR_JOINT_COUNT: usize = 26;

/// The joints' names, in `XrHandJointEXT` order (`XR_HAND_JOINT_<NAME>_EXT`).
pub const XR_JOINT_NAMES: [&str; XR_JOINT_COUNT] = [
    "PALM",
    "WRIST",
    "THUMB_METACARPAL",
    "THUMB_PROXIMAL",
    "THUMB_DISTAL",
    "THUMB_TIP",
    "INDEX_METACARPAL",
    "INDEX_PROXIMAL",
    "INDEX_INTERMEDIATE",
    "INDEX_DISTAL",
    "INDEX_TIP",
    "MIDDLE_METACARPAL",
    "MIDDLE_PROXIMAL",
    "MIDDLE_INTERMEDIATE",
    "MIDDLE_DISTAL",
    "MIDDLE_TIP",
    "RING_METACARPAL",
    "RING_PROXIMAL",
    "RING_INTERMEDIATE",
    "RING_DISTAL",
    "RING_TIP",
    "LITTLE_METACARPAL",
    "LITTLE_PROXIMAL",
    "LITTLE_INTERMEDIATE",
    "LITTLE_DISTAL",
    "LITTLE_TIP",
];

/// Where a finger's carpometacarpal joint is put on the segment from the wrist to its MCP.
/// The CMC joints lie in the distal row of the carpus, about a quarter of the way from the
/// wrist to the knuckles (the metacarpals are about three quarters of that distance long).
pub const METACARPAL_FRACTION: f64 = 0.25;

/// One OpenXR joint.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct XrJoint {
    /// Position, mm.
    pub position_mm: Vector3<f64>,
    /// Orientation: its rotation's columns are the joint's X, Y, Z axes.
    pub orientation: UnitQuaternion<f64>,
    /// Distance from the joint to the skin, mm.
    pub radius_mm: f64,
}

/// Where each OpenXR joint comes from: the FKINE joint it sits on (or, for the palm and the
/// fingers' metacarpals, the MCP they lead to) and its bone frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Source {
    /// The middle of the middle finger's metacarpal bone.
    Palm,
    /// W.
    Wrist,
    /// A finger's (not the thumb's) carpometacarpal joint, before its MCP.
    Metacarpal(Finger),
    /// An FKINE joint, with the bone (0..3 of its digit) whose frame it takes.
    Joint(Joint, usize),
}

/// The source of each OpenXR joint, in `XrHandJointEXT` order.
pub fn sources() -> [Source; XR_JOINT_COUNT] {
    let mut s = [Source::Palm; XR_JOINT_COUNT];
    s[1] = Source::Wrist;
    for finger in Finger::ALL {
        let base = finger.base_joint();
        let [pip, dip, tip] = finger.chain_joints();
        // The thumb: metacarpal (TMCP), proximal, distal, tip from index 2; a finger: its
        // metacarpal, then proximal (MCP), intermediate, distal, tip.
        let first = if finger == Finger::Thumb {
            2
        } else {
            s[1 + 5 * finger.index()] = Source::Metacarpal(finger);
            2 + 5 * finger.index()
        };
        for (k, (joint, bone)) in [(base, 0), (pip, 1), (dip, 2), (tip, 2)]
            .into_iter()
            .enumerate()
        {
            s[first + k] = Source::Joint(joint, bone);
        }
    }
    s
}

/// OpenXR's rotation from a unit bone direction `d` and a flexion-axis hint `f` (made
/// perpendicular to `d`; `fallback` when they are parallel): columns X = −f, Y = d × f,
/// Z = −d.
fn xr_rotation(d: Vector3<f64>, f: Vector3<f64>, fallback: Vector3<f64>) -> UnitQuaternion<f64> {
    let perp = |v: Vector3<f64>| (v - d * v.dot(&d)).try_normalize(1e-9);
    let f = perp(f)
        .or_else(|| perp(fallback))
        .unwrap_or_else(|| d.cross(&Vector3::x()).normalize());
    let m = Matrix3::from_columns(&[-f, d.cross(&f), -d]);
    UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(m))
}

/// The 26 OpenXR joints of Λ (one FKINE; no allocation).
pub fn xr_joints(model: &HandModel, p: &HandParams) -> [XrJoint; XR_JOINT_COUNT] {
    let mut joints: Joints = [Vector3::zeros(); N_JOINTS];
    let mut frames = BoneFrames::default();
    model.fkine_frames(p, &mut joints, &mut frames);
    let s = hand_size(&p.shape());
    let rb = frames.base_rotation;
    let (base_x, base_y) = (rb.column(0).into_owned(), rb.column(1).into_owned());
    let wrist = joints[Joint::W.index()];
    let palm_radius = TYPICAL_ADULT_PALM_HALF_THICKNESS_MM * s;
    // A metacarpal's position and frame: on the wrist→MCP segment, rigid with the palm.
    let metacarpal = |finger: Finger| {
        let mcp = joints[finger.base_joint().index()];
        let d = (mcp - wrist).try_normalize(1e-9).unwrap_or(base_x);
        (
            wrist + (mcp - wrist) * METACARPAL_FRACTION,
            xr_rotation(d, base_y, frames.flexion_axis[finger.index()][0]),
        )
    };
    sources().map(|src| match src {
        Source::Palm => {
            let (pos, orientation) = metacarpal(Finger::Middle);
            let mcp = joints[Finger::Middle.base_joint().index()];
            XrJoint {
                position_mm: (pos + mcp) * 0.5,
                orientation,
                radius_mm: palm_radius,
            }
        }
        Source::Wrist => {
            let mmcp = joints[Finger::Middle.base_joint().index()];
            let d = (mmcp - wrist).try_normalize(1e-9).unwrap_or(base_x);
            XrJoint {
                position_mm: wrist,
                orientation: xr_rotation(d, base_y, rb.column(2).into_owned()),
                radius_mm: palm_radius,
            }
        }
        Source::Metacarpal(finger) => {
            let (position_mm, orientation) = metacarpal(finger);
            XrJoint {
                position_mm,
                orientation,
                radius_mm: palm_radius,
            }
        }
        Source::Joint(joint, bone) => {
            let finger = joint.finger().expect("digit joints only");
            let d = frames.direction[finger.index()][bone];
            let f = frames.flexion_axis[finger.index()][bone];
            XrJoint {
                position_mm: joints[joint.index()],
                orientation: xr_rotation(d, f, base_y),
                radius_mm: TYPICAL_ADULT_BONE_RADIUS_MM[finger.index()][bone] * s,
            }
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::limits::JointLimits;
    use crate::params::{angle_index, HandPose, HandShape};
    use crate::sample::random_params;
    use rand::rngs::StdRng;
    use rand::SeedableRng;

    fn axes(j: &XrJoint) -> (Vector3<f64>, Vector3<f64>, Vector3<f64>) {
        let m = j.orientation.to_rotation_matrix().into_inner();
        (
            m.column(0).into_owned(),
            m.column(1).into_owned(),
            m.column(2).into_owned(),
        )
    }

    fn hands() -> Vec<HandParams> {
        let mut rng = StdRng::seed_from_u64(7);
        let mut v = vec![HandParams::from_parts(
            &HandShape::typical_adult(),
            &HandPose::default(),
        )];
        let limits = JointLimits::default();
        v.extend((0..50).map(|_| random_params(&mut rng, &limits, 0.0)));
        v
    }

    #[test]
    fn every_fkine_joint_is_an_openxr_joint_at_the_same_place() {
        let model = HandModel::default();
        for p in hands() {
            let fk = model.fkine(&p);
            let xr = xr_joints(&model, &p);
            let mut seen = [false; N_JOINTS];
            for (k, src) in sources().iter().enumerate() {
                if let Source::Joint(j, _) = src {
                    assert_eq!(xr[k].position_mm, fk[j.index()], "{}", XR_JOINT_NAMES[k]);
                    seen[j.index()] = true;
                }
            }
            assert_eq!(xr[1].position_mm, fk[0], "WRIST is W");
            seen[0] = true;
            assert!(seen.iter().all(|&s| s), "all 21 joints are mapped");
            for finger in [Finger::Index, Finger::Middle, Finger::Ring, Finger::Pinky] {
                let k = 1 + 5 * finger.index();
                let mcp = fk[finger.base_joint().index()];
                let expected = fk[0] + (mcp - fk[0]) * METACARPAL_FRACTION;
                assert!((xr[k].position_mm - expected).norm() < 1e-9);
            }
            let palm = (xr[11].position_mm + xr[12].position_mm) * 0.5;
            assert!((xr[0].position_mm - palm).norm() < 1e-9);
        }
    }

    #[test]
    fn minus_z_runs_along_each_bone_toward_the_fingertip() {
        let model = HandModel::default();
        for p in hands() {
            let xr = xr_joints(&model, &p);
            for finger in Finger::ALL {
                let first = if finger == Finger::Thumb {
                    2
                } else {
                    1 + 5 * finger.index()
                };
                // Every joint but the tip: −Z points at the next joint; the tip keeps the
                // distal bone's direction.
                let last = if finger == Finger::Thumb {
                    5
                } else {
                    first + 4
                };
                for k in first..last {
                    let (_, _, z) = axes(&xr[k]);
                    let to_next = (xr[k + 1].position_mm - xr[k].position_mm).normalize();
                    assert!(
                        (-z - to_next).norm() < 1e-9,
                        "{} −Z {:?} vs bone {:?}",
                        XR_JOINT_NAMES[k],
                        -z,
                        to_next
                    );
                }
                let (_, _, z_tip) = axes(&xr[last]);
                let (_, _, z_distal) = axes(&xr[last - 1]);
                assert!((z_tip - z_distal).norm() < 1e-12);
            }
        }
    }

    #[test]
    fn flexing_a_joint_moves_its_bone_toward_minus_y_in_its_plane() {
        let model = HandModel::default();
        let d = 1e-6;
        for p in hands() {
            let xr = xr_joints(&model, &p);
            let fk = model.fkine(&p);
            for finger in Finger::ALL {
                // The flexion rows of bones 0, 1, 2 and the OpenXR joints they start at.
                let (rows, first) = if finger == Finger::Thumb {
                    ([1, 3, 4], 2)
                } else {
                    ([2, 3, 4], 2 + 5 * finger.index())
                };
                let ends = finger.chain_joints();
                for bone in 0..3 {
                    let mut q = p;
                    q.0[angle_index(finger, rows[bone])] += d;
                    let moved = (model.fkine(&q)[ends[bone].index()] - fk[ends[bone].index()]) / d;
                    let (x, y, _) = axes(&xr[first + bone]);
                    let len = (fk[ends[bone].index()] - xr[first + bone].position_mm).norm();
                    // The bone's end moves palmward (−Y) at its length per radian, not sideways.
                    assert!(
                        (moved.dot(&y) + len).abs() < 1e-4 * len.max(1.0),
                        "{} bone {bone}: along Y {} for length {len}",
                        finger.letter(),
                        moved.dot(&y)
                    );
                    assert!(moved.dot(&x).abs() < 1e-4 * len.max(1.0));
                }
            }
        }
    }

    #[test]
    fn at_rest_the_backs_of_the_fingers_face_the_back_of_the_hand() {
        let model = HandModel::default();
        let p = HandParams::from_parts(&HandShape::typical_adult(), &HandPose::default());
        let rb = p.base_rotation().into_inner();
        let back = rb.column(2).into_owned();
        for (k, j) in xr_joints(&model, &p).iter().enumerate() {
            let (x, y, z) = axes(j);
            assert!((x.cross(&y) - z).norm() < 1e-12, "right-handed");
            // The thumb is pronated by 60° in the model: its nail faces half sideways.
            let min = if (2..=5).contains(&k) { 0.3 } else { 0.9 };
            assert!(
                y.dot(&back) > min,
                "{} +Y·back {}",
                XR_JOINT_NAMES[k],
                y.dot(&back)
            );
        }
    }

    #[test]
    fn radii_are_the_surface_thickness_scaled_by_hand_size() {
        let model = HandModel::default();
        let typical = HandParams::from_parts(&HandShape::typical_adult(), &HandPose::default());
        let mut big_shape = HandShape::typical_adult();
        big_shape.0.iter_mut().for_each(|v| *v *= 1.2);
        let big = HandParams::from_parts(&big_shape, &HandPose::default());
        let a = xr_joints(&model, &typical);
        let b = xr_joints(&model, &big);
        assert_eq!(a[0].radius_mm, TYPICAL_ADULT_PALM_HALF_THICKNESS_MM);
        assert_eq!(a[3].radius_mm, TYPICAL_ADULT_BONE_RADIUS_MM[0][1]);
        assert_eq!(a[10].radius_mm, TYPICAL_ADULT_BONE_RADIUS_MM[1][2]);
        for (ra, rb) in a.iter().zip(&b) {
            assert!((rb.radius_mm / ra.radius_mm - 1.2).abs() < 1e-12);
        }
    }
}
