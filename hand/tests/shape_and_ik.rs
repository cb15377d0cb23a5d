//! Shape from joints, ground-truth transforms and inverse kinematics.

use approx::assert_relative_eq;
use kinehand_hand::ik::Workspace;
use kinehand_hand::prelude::*;
use kinehand_hand::sample::{random_params, random_pose, random_shape};
use kinehand_hand::shape::{
    back_transform, ground_truth_transforms, hand_scale, shape_from_joints, total_bone_length,
};
use nalgebra::{Rotation3, Vector3};
use rand::SeedableRng;

/// A shape in the gauge `shape_from_joints` measures: the wrist on −x, IMCP and PMCP at the
/// same height.
fn gauge_shape(rng: &mut rand::rngs::StdRng) -> HandShape {
    let mut s = random_shape(rng);
    let w = s.vector(4);
    s.set_vector(4, Vector3::new(-w.norm(), 0.0, 0.0));
    let (mut i, mut p) = (s.vector(1), s.vector(3));
    i.z = 0.0;
    p.z = 0.0;
    s.set_vector(1, i);
    s.set_vector(3, p);
    s
}

#[test]
fn shape_from_joints_recovers_the_shape_and_base_pose() {
    let model = HandModel::default();
    let mut rng = rand::rngs::StdRng::seed_from_u64(5);
    for _ in 0..50 {
        let shape = gauge_shape(&mut rng);
        let pose = random_pose(&mut rng, &JointLimits::default(), 0.0);
        let p = HandParams::from_parts(&shape, &pose);
        let m = shape_from_joints(&model.fkine(&p)).unwrap();
        for k in 0..30 {
            assert!((m.shape.0[k] - shape.0[k]).abs() < 1e-9, "shape value {k}");
        }
        assert_relative_eq!(m.base_translation, p.base_translation(), epsilon = 1e-9);
        assert_relative_eq!(
            m.base_rotation.matrix(),
            p.base_rotation().matrix(),
            epsilon = 1e-9
        );
    }
}

#[test]
fn degenerate_joints_are_an_error_not_a_panic() {
    let mut j = [Vector3::zeros(); 21];
    assert!(matches!(
        shape_from_joints(&j),
        Err(HandError::DegenerateFrame { a: "W", .. })
    ));
    j[Joint::W.index()] = Vector3::new(-80.0, 0.0, 0.0);
    assert!(matches!(
        shape_from_joints(&j),
        Err(HandError::DegenerateFrame { a: "IMCP", .. })
    ));
    j[4].x = f64::NAN;
    assert!(matches!(
        shape_from_joints(&j),
        Err(HandError::NonFiniteJoint { joint: 4 })
    ));
}

#[test]
fn hand_scale_and_ground_truth_transforms() {
    let model = HandModel::default();
    let shape = HandShape::typical_adult();
    let mut p = HandParams::from_parts(&shape, &HandPose::default());
    let total = total_bone_length(&model.fkine(&p));
    assert_relative_eq!(total, shape.total_bone_length(), epsilon = 1e-9);
    // Rotate the flat hand in the image plane by 30° about the camera z axis and move it.
    let rz = Rotation3::from_axis_angle(&Vector3::z_axis(), 30f64.to_radians());
    p.0[3..6].copy_from_slice(rz.scaled_axis().as_slice());
    p.0[0..3].copy_from_slice(&[12.0, -7.0, 3.0]);
    let j = model.fkine(&p);
    assert_relative_eq!(hand_scale(&j, total), 1.0, epsilon = 1e-12);
    assert_relative_eq!(hand_scale(&j, total / 1.1), 1.1, epsilon = 1e-12);
    let com = Vector3::new(2.0, 3.0, -1.0);
    let gt = ground_truth_transforms(&j, &com, total);
    assert_relative_eq!(gt.t_mm, Vector3::new(10.0, -10.0, 4.0), epsilon = 1e-9);
    assert_relative_eq!(gt.alpha_z_rad, 30f64.to_radians(), epsilon = 1e-12);
    // The back-transform of the normalised hand (MMCP at origin, unrotated, unit scale) returns it.
    let mut n = p;
    n.0[0..6].fill(0.0);
    let normalized = model.fkine(&n).map(|v| v / 1.25);
    let back = back_transform(&normalized, &p.base_translation(), gt.alpha_z_rad, 1.25);
    for (a, b) in back.iter().zip(j.iter()) {
        assert_relative_eq!(a, b, epsilon = 1e-9);
    }
}

fn hands17_targets(j: &Joints) -> Vec<Vector3<f64>> {
    let map = DatasetFormat::Hands17.joint_map();
    let mut t = Vec::new();
    map.targets_into(j, &mut t);
    t
}

#[test]
fn ik_recovers_random_in_limit_poses_from_21_joints() {
    let model = HandModel::default();
    let map = DatasetFormat::Hands17.joint_map();
    let fitter = Fitter::new(&model, &map, IkConfig::default());
    let lim = JointLimits::default();
    let mut rng = rand::rngs::StdRng::seed_from_u64(21);
    let mut ws = Workspace::default();
    let mut worst: f64 = 0.0;
    for _ in 0..200 {
        let truth = random_params(&mut rng, &lim, 0.02);
        let targets = hands17_targets(&model.fkine(&truth));
        let fit = fitter
            .fit_pose(&truth.shape(), &targets, None, &mut ws)
            .unwrap();
        let j = model.fkine(&fit);
        let res = j
            .iter()
            .zip(&targets)
            .map(|(a, b)| (a - b).norm())
            .sum::<f64>()
            / 21.0;
        worst = worst.max(res);
        assert_eq!(lim.l_constr(fit.angles()), 0.0);
    }
    assert!(worst < 0.1, "worst mean residual {worst} mm");
}

#[test]
fn ik_with_a_shared_shape_recovers_a_subject() {
    let model = HandModel::default();
    let map = DatasetFormat::Hands17.joint_map();
    let fitter = Fitter::new(&model, &map, IkConfig::default());
    let lim = JointLimits::default();
    let mut rng = rand::rngs::StdRng::seed_from_u64(8);
    let shape = random_shape(&mut rng);
    let mut targets = Vec::new();
    for _ in 0..150 {
        let p = HandParams::from_parts(&shape, &random_pose(&mut rng, &lim, 0.02));
        targets.extend(hands17_targets(&model.fkine(&p)));
    }
    let out = fitter.fit_frames(&targets, &ShapeMode::Shared).unwrap();
    let mean = out.residuals_mm.iter().sum::<f64>() / out.residuals_mm.len() as f64;
    assert!(mean < 0.1, "mean residual {mean} mm");
    let fitted = out.shape.unwrap();
    for f in Finger::ALL {
        for k in 0..3 {
            assert!(
                // Alternating pose and shape steps converge slowly: within 0.3 mm.
                (fitted.bone(f, k) - shape.bone(f, k)).abs() < 0.3,
                "{f:?} bone {k}: {} vs {}",
                fitted.bone(f, k),
                shape.bone(f, k)
            );
        }
    }
}

#[test]
fn a_fixed_shape_that_is_wrong_leaves_a_residual_and_per_frame_shape_removes_it() {
    let model = HandModel::default();
    let map = DatasetFormat::Hands17.joint_map();
    let fitter = Fitter::new(&model, &map, IkConfig::default());
    let lim = JointLimits::default();
    let mut rng = rand::rngs::StdRng::seed_from_u64(9);
    let mut big = HandShape::typical_adult();
    for v in big.0.iter_mut() {
        *v *= 1.2;
    }
    let mut targets = Vec::new();
    for _ in 0..40 {
        let p = HandParams::from_parts(&big, &random_pose(&mut rng, &lim, 0.02));
        targets.extend(hands17_targets(&model.fkine(&p)));
    }
    let mean = |o: &kinehand_hand::ik::FitOutcome| {
        o.residuals_mm.iter().sum::<f64>() / o.residuals_mm.len() as f64
    };
    let fixed = fitter
        .fit_frames(&targets, &ShapeMode::Fixed(HandShape::typical_adult()))
        .unwrap();
    let per_frame = fitter.fit_frames(&targets, &ShapeMode::PerFrame).unwrap();
    assert!(mean(&fixed) > 5.0, "fixed {}", mean(&fixed));
    assert!(mean(&per_frame) < 0.5, "per-frame {}", mean(&per_frame));
}

#[test]
fn wrong_target_counts_and_nan_targets_are_errors() {
    let model = HandModel::default();
    let map = DatasetFormat::Nyu.joint_map();
    let fitter = Fitter::new(&model, &map, IkConfig::default());
    let mut ws = Workspace::default();
    let shape = HandShape::typical_adult();
    let short = vec![Vector3::zeros(); 3];
    assert!(matches!(
        fitter.fit_pose(&shape, &short, None, &mut ws),
        Err(HandError::TargetCount {
            expected: 12,
            got: 3
        })
    ));
    let mut nan = vec![Vector3::new(1.0, 2.0, 500.0); 12];
    nan[5].y = f64::NAN;
    assert!(matches!(
        fitter.fit_pose(&shape, &nan, None, &mut ws),
        Err(HandError::NonFiniteJoint { joint: 5 })
    ));
    assert!(matches!(
        fitter.fit_frames(&[], &ShapeMode::Shared),
        Err(HandError::NoFrames)
    ));
}

#[test]
fn entries_that_combine_several_joints_fit_with_a_shared_shape() {
    use kinehand_hand::joint_map::MapEntry;
    // The HANDS 2017 map plus a palm centre made of the wrist and the four finger MCPs.
    let mut map = DatasetFormat::Hands17.joint_map();
    map.entries.push(MapEntry {
        name: "Palm".to_string(),
        model: vec![
            (Joint::W, 0.2),
            (Joint::IMCP, 0.2),
            (Joint::MMCP, 0.2),
            (Joint::RMCP, 0.2),
            (Joint::PMCP, 0.2),
        ],
        dataset: vec![(21, 1.0)],
    });
    map.dataset_names.push("Palm");
    let model = HandModel::default();
    let fitter = Fitter::new(&model, &map, IkConfig::default());
    let lim = JointLimits::default();
    let mut rng = rand::rngs::StdRng::seed_from_u64(4);
    let shape = random_shape(&mut rng);
    let mut targets = Vec::new();
    for _ in 0..60 {
        let p = HandParams::from_parts(&shape, &random_pose(&mut rng, &lim, 0.02));
        let mut t = Vec::new();
        map.model_points_into(&model.fkine(&p), &mut t);
        targets.extend(t);
    }
    let out = fitter.fit_frames(&targets, &ShapeMode::Shared).unwrap();
    let mean = out.residuals_mm.iter().sum::<f64>() / out.residuals_mm.len() as f64;
    assert!(mean < 0.1, "mean residual {mean} mm");
}
