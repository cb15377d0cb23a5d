//! FKINE behaviour: rest-pose geometry, rigid bones, rigid base motion, the Jacobian, the
//! batched form and the golden vectors.

use approx::assert_relative_eq;
use kinehand_hand::dh;
use kinehand_hand::fkine::Jacobian;
use kinehand_hand::joints::BONES;
use kinehand_hand::prelude::*;
use kinehand_hand::sample::{random_params, random_pose};
use nalgebra::{Rotation3, Vector3};
use proptest::prelude::*;
use rand::SeedableRng;

fn rest(shape: &HandShape) -> HandParams {
    HandParams::from_parts(shape, &HandPose::default())
}

#[test]
fn rest_pose_is_a_flat_open_hand_with_the_fingers_along_x() {
    let shape = HandShape::typical_adult();
    let j = HandModel::default().fkine(&rest(&shape));
    assert_eq!(j[Joint::MMCP.index()], Vector3::zeros());
    assert_relative_eq!(j[Joint::W.index()], shape.vector(4), epsilon = 1e-12);
    for f in [Finger::Index, Finger::Middle, Finger::Ring, Finger::Pinky] {
        let base = j[f.base_joint().index()];
        let mut along = 0.0;
        for (k, joint) in f.chain_joints().iter().enumerate() {
            along += shape.bone(f, k);
            assert_relative_eq!(
                j[joint.index()],
                base + Vector3::new(along, 0.0, 0.0),
                epsilon = 1e-9
            );
        }
    }
    // The thumb lies straight along its rest direction in the palm plane.
    let dir = Vector3::new(
        dh::THUMB_REST_DIRECTION_RAD.cos(),
        dh::THUMB_REST_DIRECTION_RAD.sin(),
        0.0,
    );
    let base = j[Joint::TMCP.index()];
    let mut along = 0.0;
    for (k, joint) in Finger::Thumb.chain_joints().iter().enumerate() {
        along += shape.bone(Finger::Thumb, k);
        assert_relative_eq!(j[joint.index()], base + dir * along, epsilon = 1e-9);
    }
}

#[test]
fn positive_flexion_bends_toward_the_palm_and_abduction_toward_the_thumb() {
    let model = HandModel::default();
    let shape = HandShape::typical_adult();
    for f in [Finger::Index, Finger::Middle, Finger::Ring, Finger::Pinky] {
        let tip = f.chain_joints()[2].index();
        let base = rest(&shape);
        for (n, axis, sign) in [(2, 2, -1.0), (3, 2, -1.0), (4, 2, -1.0), (0, 1, 1.0)] {
            let mut p = base;
            p.0[angle_index(f, n)] = 0.3;
            let moved = model.fkine(&p)[tip] - model.fkine(&base)[tip];
            assert!(moved[axis] * sign > 1.0, "{f:?} angle {n}: {moved:?}");
        }
        // Twist alone leaves a straight finger where it is.
        let mut p = base;
        p.0[angle_index(f, 1)] = 0.3;
        assert_relative_eq!(
            model.fkine(&p)[tip],
            model.fkine(&base)[tip],
            epsilon = 1e-9
        );
    }
    // Thumb IP flexion moves the thumb tip toward the palm side (−z).
    let mut p = rest(&shape);
    p.0[angle_index(Finger::Thumb, 4)] = 0.5;
    let moved =
        model.fkine(&p)[Joint::TTIP.index()] - model.fkine(&rest(&shape))[Joint::TTIP.index()];
    assert!(moved.z < -1.0, "{moved:?}");
}

proptest! {
    #[test]
    fn every_bone_keeps_its_length_under_any_angles(
        seed in 0u64..10_000,
        angles in proptest::collection::vec(-7.0f64..7.0, 25),
    ) {
        let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
        let mut p = random_params(&mut rng, &JointLimits::default(), 0.0);
        p.angles_mut().copy_from_slice(&angles);
        let model = HandModel::default();
        let at_rest = model.fkine(&rest(&p.shape()));
        let j = model.fkine(&p);
        for (a, b) in BONES {
            let l0 = (at_rest[a] - at_rest[b]).norm();
            let l = (j[a] - j[b]).norm();
            prop_assert!((l - l0).abs() < 1e-9, "bone {a}-{b}: {l} vs {l0}");
        }
        // Finger bones are exactly the shape's lengths.
        for f in Finger::ALL {
            let mut prev = j[f.base_joint().index()];
            for (k, joint) in f.chain_joints().iter().enumerate() {
                prop_assert!(((j[joint.index()] - prev).norm() - p.shape().bone(f, k)).abs() < 1e-9);
                prev = j[joint.index()];
            }
        }
    }

    #[test]
    fn a_base_rotation_moves_all_joints_rigidly(
        seed in 0u64..10_000,
        axis in proptest::collection::vec(-2.0f64..2.0, 3),
        t in proptest::collection::vec(-500.0f64..500.0, 3),
    ) {
        let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
        let mut p = random_params(&mut rng, &JointLimits::default(), 0.0);
        p.0[0..6].fill(0.0);
        let model = HandModel::default();
        let local = model.fkine(&p);
        let aa = Vector3::new(axis[0], axis[1], axis[2]);
        let tv = Vector3::new(t[0], t[1], t[2]);
        p.0[0..3].copy_from_slice(tv.as_slice());
        p.0[3..6].copy_from_slice(aa.as_slice());
        let moved = model.fkine(&p);
        let r = Rotation3::new(aa);
        for (a, b) in local.iter().zip(moved.iter()) {
            prop_assert!((r * a + tv - b).norm() < 1e-9);
        }
    }
}

#[test]
fn the_jacobian_matches_finite_differences() {
    let model = HandModel::default();
    let mut rng = rand::rngs::StdRng::seed_from_u64(7);
    let mut jac = Jacobian::zeros();
    let mut joints = [Vector3::zeros(); 21];
    for _ in 0..20 {
        let p = random_params(&mut rng, &JointLimits::default(), 0.0);
        model.fkine_with_jacobian(&p, &mut joints, &mut jac);
        assert_eq!(joints, model.fkine(&p));
        for k in 0..61 {
            let h = 1e-6;
            let (mut a, mut b) = (p, p);
            a.0[k] += h;
            b.0[k] -= h;
            let (ja, jb) = (model.fkine(&a), model.fkine(&b));
            for j in 0..21 {
                let fd = (ja[j] - jb[j]) / (2.0 * h);
                assert!(
                    (fd - jac.0[j][k]).norm() < 1e-5 * (1.0 + fd.norm()),
                    "joint {j} param {k}: analytic {:?} numeric {:?}",
                    jac.0[j][k],
                    fd
                );
            }
        }
    }
}

#[test]
fn the_batched_form_equals_single_calls_in_f64_and_f32() {
    let model = HandModel::default();
    let mut rng = rand::rngs::StdRng::seed_from_u64(3);
    let hands: Vec<HandParams> = (0..9)
        .map(|_| random_params(&mut rng, &JointLimits::default(), 0.0))
        .collect();
    let flat: Vec<f64> = hands.iter().flat_map(|p| p.0).collect();
    let mut out = vec![0.0; 9 * 63];
    model.fkine_batch(&flat, &mut out).unwrap();
    let flat32: Vec<f32> = flat.iter().map(|&v| v as f32).collect();
    let mut out32 = vec![0.0f32; 9 * 63];
    model.fkine_batch_f32(&flat32, &mut out32).unwrap();
    for (b, p) in hands.iter().enumerate() {
        for (j, v) in model.fkine(p).iter().enumerate() {
            for c in 0..3 {
                assert_eq!(out[b * 63 + 3 * j + c], v[c]);
                assert!((f64::from(out32[b * 63 + 3 * j + c]) - v[c]).abs() < 0.05);
            }
        }
    }
    let mut short = vec![0.0; 62];
    assert!(matches!(
        model.fkine_batch(&flat, &mut short),
        Err(HandError::BatchShape { .. })
    ));
}

#[derive(serde::Deserialize)]
struct Golden {
    layout_version: u32,
    params: Vec<Vec<f64>>,
    joints: Vec<Vec<[f64; 3]>>,
}

/// The golden vectors pin the model: a failure means the parameter layout or the DH tables
/// changed (a model migration, and every exported model with it), not that the file needs
/// regenerating.
#[test]
fn fkine_reproduces_the_golden_vectors() {
    let text = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/golden/fkine.json"
    ))
    .expect("golden file");
    let g: Golden = serde_json::from_str(&text).unwrap();
    assert_eq!(g.layout_version, kinehand_hand::params::LAYOUT_VERSION);
    assert!(g.params.len() >= 30);
    let model = HandModel::default();
    for (p, j) in g.params.iter().zip(&g.joints) {
        let out = model.fkine(&HandParams::from_slice(p).unwrap());
        for (a, b) in out.iter().zip(j) {
            assert!((a - Vector3::new(b[0], b[1], b[2])).norm() < 1e-9);
        }
    }
}

#[test]
fn random_poses_stay_inside_the_limits() {
    let lim = JointLimits::default();
    let mut rng = rand::rngs::StdRng::seed_from_u64(11);
    for _ in 0..100 {
        let p = random_pose(&mut rng, &lim, 0.01);
        assert_eq!(lim.l_constr(&p.0[6..]), 0.0);
    }
}
