//! End-to-end checks of the synthetic data: geometry of the rendered hand against its joints,
//! background, determinism, subjects, limits, cameras, noise statistics, and a speed report.

use kinehand_depth::{DepthFrame, Intrinsics};
use kinehand_hand::prelude::*;
use kinehand_synth::render::{hand_size, project_to_pixel};
use kinehand_synth::{
    subject_shape, Background, DepthImage, FrameSampler, Gesture, GestureFamily, HandDimensions,
    NoiseOptions, RenderOptions, Renderer, SamplerConfig, SensorNoise, SynthConfig, SynthFrame,
    SynthRng, Synthesizer, ViewKind, Wall,
};
use nalgebra::{Rotation3, Vector3};
use std::time::Instant;

/// An open hand, palm (or back) toward the camera, rotated in the image plane by `gamma`,
/// MMCP at `t`.
fn open_hand(shape: &HandShape, gamma: f64, back: bool, t: Vector3<f64>) -> HandParams {
    let mut p = HandParams::from_parts(shape, &HandPose::default());
    let mut r = Rotation3::from_axis_angle(&Vector3::z_axis(), gamma);
    if back {
        r *= Rotation3::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI);
    }
    p.0[3..6].copy_from_slice(r.scaled_axis().as_slice());
    p.0[0..3].copy_from_slice(t.as_slice());
    // Spread the fingers a little so that no finger touches its neighbour.
    for (f, a) in [
        (Finger::Index, 8.0),
        (Finger::Ring, -6.0),
        (Finger::Pinky, -12.0),
    ] {
        p.0[angle_index(f, 0)] = f64::to_radians(a);
    }
    p
}

#[test]
fn joints_lie_just_behind_the_rendered_surface_of_an_unoccluded_hand() {
    let model = HandModel::default();
    for (k, name) in [(Intrinsics::NYU, "NYU"), (Intrinsics::ICVL, "ICVL")] {
        for forearm in [true, false] {
            let opts = RenderOptions {
                forearm,
                ..RenderOptions::default()
            };
            let mut r = Renderer::new(k, opts).unwrap();
            for subject in 0..4 {
                let shape = subject_shape(5, subject);
                let dims = HandDimensions::for_shape(&shape);
                for (i, &(gamma, back, z)) in [
                    (0.0, false, 450.0),
                    (1.3, true, 600.0),
                    (-2.2, false, 750.0),
                    (3.0, true, 380.0),
                ]
                .iter()
                .enumerate()
                {
                    let p = open_hand(&shape, gamma, back, Vector3::new(-20.0, 15.0, z));
                    let joints = model.fkine(&p);
                    let img = r.render(&joints, &shape).unwrap();
                    for (j, joint) in Joint::ALL.iter().enumerate() {
                        let (u, v) = project_to_pixel(&k, &joints[j])
                            .unwrap_or_else(|| panic!("{name}: joint {j} outside the image"));
                        let d = f64::from(img.at(u, v));
                        let zj = joints[j].z;
                        let radius = dims.joint_radius_mm(*joint, forearm);
                        assert!(
                            d > 0.0,
                            "{name} case {i} subject {subject}: no surface at {}",
                            joint.name()
                        );
                        assert!(
                            d <= zj + 1.0,
                            "{name} case {i}: surface {d:.1} behind {} at {zj:.1}",
                            joint.name()
                        );
                        assert!(
                            d >= zj - 1.2 * radius,
                            "{name} case {i} subject {subject} forearm {forearm}: surface {d:.1} \
                             more than 1.2×{radius:.1} mm in front of {} at {zj:.1}",
                            joint.name()
                        );
                    }
                }
            }
        }
    }
}

#[test]
fn every_joint_of_a_sampled_hand_is_inside_the_image_and_its_volume() {
    // Whatever occludes it, the surface on a joint's ray is never behind the joint.
    for k in [Intrinsics::HANDS17, Intrinsics::NYU, Intrinsics::ICVL] {
        every_joint_inside(k);
    }
}

fn every_joint_inside(k: Intrinsics) {
    let sampler = FrameSampler::new(SamplerConfig::new(k)).unwrap();
    let mut r = Renderer::new(k, RenderOptions::default()).unwrap();
    for i in 0..300u64 {
        let h = sampler.sample(2, (i % 9) as u32, 77, i);
        let joints = sampler.model().fkine(&h.params);
        let img = r
            .render_with_arm(&joints, &h.params.shape(), &h.arm)
            .unwrap();
        for (j, p) in joints.iter().enumerate() {
            let (u, v) = project_to_pixel(&k, p).expect("the sampler keeps joints inside");
            let d = f64::from(img.at(u, v));
            assert!(
                d > 0.0 && d <= p.z + 1.0,
                "frame {i} joint {j}: {d} vs {}",
                p.z
            );
        }
    }
}

/// Pixel box of the projected joints grown by `margin_mm` at the nearest joint's depth.
fn joint_box(k: &Intrinsics, joints: &Joints, margin_mm: f64) -> (f64, f64, f64, f64) {
    let zmin = joints.iter().map(|j| j.z).fold(f64::INFINITY, f64::min);
    let m = k.fx * margin_mm / zmin + 2.0;
    let uv: Vec<_> = joints.iter().map(|j| k.xyz_to_uvd(j)).collect();
    let f = |g: fn(&Vector3<f64>) -> f64, init: f64, op: fn(f64, f64) -> f64| {
        uv.iter().map(g).fold(init, op)
    };
    (
        f(|p| p.x, f64::INFINITY, f64::min) - m,
        f(|p| p.x, f64::NEG_INFINITY, f64::max) + m,
        f(|p| p.y, f64::INFINITY, f64::min) - m,
        f(|p| p.y, f64::NEG_INFINITY, f64::max) + m,
    )
}

fn dist_to_segment(p: (f64, f64), a: (f64, f64), b: (f64, f64)) -> f64 {
    let (dx, dy) = (b.0 - a.0, b.1 - a.1);
    let l2 = dx * dx + dy * dy;
    let t = if l2 > 0.0 {
        (((p.0 - a.0) * dx + (p.1 - a.1) * dy) / l2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    ((p.0 - a.0 - t * dx).powi(2) + (p.1 - a.1 - t * dy).powi(2)).sqrt()
}

#[test]
fn pixels_away_from_the_hand_are_empty_or_the_wall() {
    let k = Intrinsics::NYU;
    let sampler = FrameSampler::new(SamplerConfig::new(k)).unwrap();
    let mut bare = Renderer::new(
        k,
        RenderOptions {
            forearm: false,
            ..RenderOptions::default()
        },
    )
    .unwrap();
    let mut with_arm = Renderer::new(k, RenderOptions::default()).unwrap();
    for i in 0..40u64 {
        let h = sampler.sample(3, i as u32, 5, i);
        let joints = sampler.model().fkine(&h.params);
        let shape = h.params.shape();
        // The widest reach of the volumes past the joints: the wrist (28 mm half width).
        let (u0, u1, v0, v1) = joint_box(&k, &joints, 30.0 * hand_size(&shape));
        let outside = |u: usize, v: usize| {
            let (u, v) = (u as f64, v as f64);
            u < u0 || u > u1 || v < v0 || v > v1
        };

        let img = bare.render(&joints, &shape).unwrap();
        let mut hand_pixels = 0;
        for v in 0..480 {
            for u in 0..640 {
                let d = img.at(u, v);
                if d > 0.0 {
                    hand_pixels += 1;
                    assert!(
                        !outside(u, v),
                        "frame {i}: depth {d} at {u},{v} off the hand"
                    );
                }
            }
        }
        assert!(
            hand_pixels > 300,
            "frame {i}: only {hand_pixels} hand pixels"
        );

        // A wall 300 mm behind the farthest joint fills everything else.
        let zmax = joints.iter().map(|j| j.z).fold(0.0, f64::max);
        let wall_z = (zmax + 300.0).round();
        let mut img = bare.render(&joints, &shape).unwrap().clone();
        Background {
            wall: Some(Wall::fronto_parallel(wall_z)),
            body: None,
        }
        .composite(&mut img);
        let frame = img.to_frame();
        for v in (0..480).step_by(3) {
            for u in (0..640).step_by(3) {
                let d = frame.pixels[v * 640 + u];
                if outside(u, v) {
                    assert_eq!(f64::from(d), wall_z, "frame {i} at {u},{v}");
                } else {
                    assert!(d > 0 && f64::from(d) <= wall_z);
                }
            }
        }

        // With the forearm: still empty away from the hand and the forearm's segment.
        with_arm.render_with_arm(&joints, &shape, &h.arm).unwrap();
        let end = with_arm.forearm_end().unwrap();
        let img = with_arm.image();
        let (w, e) = (k.xyz_to_uvd(&joints[0]), k.xyz_to_uvd(&end));
        let r_px = k.fx * 35.0 * hand_size(&shape) / end.z.min(joints[0].z) + 3.0;
        for v in (0..480).step_by(2) {
            for u in (0..640).step_by(2) {
                let off_arm = dist_to_segment((u as f64, v as f64), (w.x, w.y), (e.x, e.y)) > r_px;
                if outside(u, v) && off_arm && end.z > 100.0 && joints[0].z > 100.0 {
                    assert_eq!(img.at(u, v), 0.0, "frame {i} at {u},{v}");
                }
            }
        }
    }
}

#[test]
fn the_same_seed_gives_the_same_bytes_and_another_frame_seed_another_frame() {
    for background in [false, true] {
        let mut cfg = SynthConfig::new(99, Intrinsics::NYU);
        if background {
            cfg = cfg.with_background();
        }
        let mut a = Synthesizer::new(cfg.clone()).unwrap();
        let mut b = Synthesizer::new(cfg.clone()).unwrap();
        let mut reused = SynthFrame::empty(Intrinsics::ICVL);
        for i in 0..6u64 {
            let fa = a.synth_frame(2, 1234, i).unwrap();
            // Interleave other frames in b: no state may leak between frames.
            b.synth_frame(7, 55, i + 100).unwrap();
            b.synth_frame_into(2, 1234, i, &mut reused).unwrap();
            assert_eq!(fa, reused, "frame {i}");
            let bytes_a: Vec<u8> = fa
                .frame
                .pixels
                .iter()
                .flat_map(|p| p.to_le_bytes())
                .collect();
            let bytes_b: Vec<u8> = reused
                .frame
                .pixels
                .iter()
                .flat_map(|p| p.to_le_bytes())
                .collect();
            assert_eq!(bytes_a, bytes_b);
            assert_eq!(fa, kinehand_synth::synth_frame(&cfg, 2, 1234, i).unwrap());

            let other = a.synth_frame(2, 1235, i).unwrap();
            assert_ne!(fa.frame.pixels, other.frame.pixels);
            assert_ne!(fa.params, other.params);
            let next = a.synth_frame(2, 1234, i + 1).unwrap();
            assert_ne!(fa.frame.pixels, next.frame.pixels);
        }
    }
}

#[test]
fn noise_is_deterministic_from_the_rng() {
    let k = Intrinsics::ICVL;
    let mut img = DepthImage::new(k).unwrap();
    Background {
        wall: Some(Wall::fronto_parallel(700.0)),
        body: None,
    }
    .composite(&mut img);
    let noise = SensorNoise::new(NoiseOptions::default()).unwrap();
    let mut f1 = DepthFrame::empty(k, 1.0);
    let mut f2 = DepthFrame::empty(k, 1.0);
    noise.apply(&img, &mut SynthRng::seed_from_u64(1), &mut f1);
    noise.apply(&img, &mut SynthRng::seed_from_u64(1), &mut f2);
    assert_eq!(f1, f2);
    noise.apply(&img, &mut SynthRng::seed_from_u64(2), &mut f2);
    assert_ne!(f1, f2);
}

#[test]
fn subjects_are_stable_and_distinct() {
    let typical = HandShape::typical_adult();
    let mut sizes = Vec::new();
    for s in 0..300u32 {
        let a = subject_shape(17, s);
        assert_eq!(a, subject_shape(17, s));
        assert_ne!(a, subject_shape(17, s + 1));
        assert_ne!(a, subject_shape(18, s));
        assert!(a.is_valid(5.0));
        let size = hand_size(&a);
        assert!((0.8 * 0.93..1.2 * 1.07).contains(&size), "size {size}");
        sizes.push(size);
        // Bone proportions stay within the per-bone variation of the overall scale.
        let scale_est = size;
        for (b, t) in a.bones().iter().zip(typical.bones()) {
            let rel = b / (t * scale_est);
            assert!((0.85..1.15).contains(&rel), "bone ratio {rel}");
        }
    }
    let min = sizes.iter().copied().fold(f64::INFINITY, f64::min);
    let max = sizes.iter().copied().fold(0.0, f64::max);
    assert!(min < 0.85 && max > 1.15, "sizes {min:.3}..{max:.3}");
    // The same subject in a frame is the same hand whatever the frame.
    let sampler = FrameSampler::new(SamplerConfig::new(Intrinsics::NYU)).unwrap();
    let s1 = sampler.sample(17, 4, 1, 0).params.shape();
    let s2 = sampler.sample(17, 4, 999, 31).params.shape();
    assert_eq!(s1, s2);
    assert_eq!(s1, subject_shape(17, 4));
}

#[test]
fn sampled_poses_stay_inside_the_limits_and_cover_gestures_and_views() {
    let sampler = FrameSampler::new(SamplerConfig::new(Intrinsics::HANDS17)).unwrap();
    let limits = JointLimits::default();
    let mut stats = ViolationStats::default();
    let mut gestures = [0usize; Gesture::COUNT];
    let mut views = [0usize; 3];
    let mut depths = Vec::new();
    for i in 0..3000u64 {
        let h = sampler.sample(11, (i % 13) as u32, 4, i);
        stats.add(&limits, h.params.angles());
        gestures[h.gesture.index()] += 1;
        views[h.view.index()] += 1;
        depths.push(h.params.0[2]);
        assert!(h.params.0.iter().all(|v| v.is_finite()));
    }
    assert_eq!(stats.angles_violating, 0, "{stats:?}");
    // The default (gestures) prior draws its eight gestures, none of the wide prior's kinds.
    for g in Gesture::ALL {
        let n = gestures[g.index()];
        match g.family() {
            GestureFamily::Gestures => assert!(n > 150, "{}: {gestures:?}", g.name()),
            _ => assert_eq!(n, 0, "{}", g.name()),
        }
    }
    assert!(views.iter().all(|&n| n > 300), "{views:?}");
    let near = depths.iter().filter(|&&z| z < 350.0).count();
    let far = depths.iter().filter(|&&z| z > 800.0).count();
    assert!(near > 100 && far > 100, "near {near} far {far}");
    assert!(depths.iter().all(|&z| z >= 250.0));
}

#[test]
fn finger_flexion_is_coupled() {
    let sampler = FrameSampler::new(SamplerConfig::new(Intrinsics::NYU)).unwrap();
    let mut rng = SynthRng::seed_from_u64(3);
    let (mut ratio_sum, mut ratio_n) = (0.0, 0);
    let mut flex = [Vec::new(), Vec::new(), Vec::new(), Vec::new()];
    for _ in 0..2000 {
        let a = sampler.gesture_angles(Gesture::Relaxed, &mut rng);
        for (i, f) in [Finger::Index, Finger::Middle, Finger::Ring, Finger::Pinky]
            .iter()
            .enumerate()
        {
            let pip = a[JointLimits::slot(*f, 3)];
            let dip = a[JointLimits::slot(*f, 4)];
            if pip > 0.5 && dip < 1.7 {
                ratio_sum += dip / pip;
                ratio_n += 1;
            }
            flex[i].push(a[JointLimits::slot(*f, 2)] + pip);
        }
    }
    let ratio = ratio_sum / ratio_n as f64;
    assert!((0.55..0.8).contains(&ratio), "DIP/PIP {ratio:.3}");
    let corr = |x: &[f64], y: &[f64]| {
        let n = x.len() as f64;
        let (mx, my) = (x.iter().sum::<f64>() / n, y.iter().sum::<f64>() / n);
        let cov: f64 = x.iter().zip(y).map(|(a, b)| (a - mx) * (b - my)).sum();
        let vx: f64 = x.iter().map(|a| (a - mx).powi(2)).sum();
        let vy: f64 = y.iter().map(|b| (b - my).powi(2)).sum();
        cov / (vx * vy).sqrt()
    };
    for i in 0..3 {
        let c = corr(&flex[i], &flex[i + 1]);
        assert!(
            c > 0.5,
            "flexion of fingers {i} and {} correlate {c:.2}",
            i + 1
        );
    }
    // Neighbours correlate more than index and pinky.
    assert!(corr(&flex[0], &flex[1]) > corr(&flex[0], &flex[3]));
}

#[test]
fn views_show_the_side_they_name() {
    let sampler = FrameSampler::new(SamplerConfig::new(Intrinsics::NYU)).unwrap();
    for i in 0..500u64 {
        let h = sampler.sample(1, 0, 8, i);
        let z_back = h.params.base_rotation() * Vector3::z(); // out of the back of the hand
        let x_fingers = h.params.base_rotation() * Vector3::x();
        match h.view {
            ViewKind::PalmFront => assert!(z_back.z > 0.3, "palm view with back normal {z_back}"),
            ViewKind::BackFront => assert!(z_back.z < -0.3),
            ViewKind::Egocentric => {
                assert!(z_back.z < 0.0, "egocentric views see the back");
                assert!(
                    x_fingers.z > 0.2,
                    "egocentric fingers point away: {x_fingers}"
                );
            }
        }
    }
}

#[test]
fn the_tilt_bound_limits_how_far_the_front_views_turn_from_the_camera() {
    // rx(α)·ry(β) turns the back normal to a camera z of cos α · cos β, so with |α|, |β| ≤ t
    // the front views' normal keeps |z| ≥ cos² t.
    for (deg, some_beyond_deg) in [(35.0f64, None), (75.0, Some(60.0f64))] {
        let mut config = SamplerConfig::new(Intrinsics::HANDS17);
        config.max_tilt_rad = deg.to_radians();
        let sampler = FrameSampler::new(config).unwrap();
        let floor = deg.to_radians().cos().powi(2) - 1e-9;
        let mut beyond = 0;
        for i in 0..600u64 {
            let h = sampler.sample(1, 0, 8, i);
            if h.view == ViewKind::Egocentric {
                continue;
            }
            let z = (h.params.base_rotation() * Vector3::z()).z.abs();
            assert!(z >= floor, "tilt {deg}°: normal z {z}");
            if let Some(b) = some_beyond_deg {
                beyond += usize::from(z < b.to_radians().cos());
            }
        }
        if some_beyond_deg.is_some() {
            assert!(
                beyond > 20,
                "{beyond} front views beyond 60° with a 75° bound"
            );
        }
    }
    let mut config = SamplerConfig::new(Intrinsics::HANDS17);
    config.max_tilt_rad = 1.6;
    assert!(
        FrameSampler::new(config).is_err(),
        "a tilt beyond 90° is refused"
    );
}

#[test]
fn populations_span_their_scale_ranges() {
    use kinehand_synth::sampler::{subject_shape_of, Population};
    let typical = hand_size(&HandShape::typical_adult());
    for (population, lo, hi) in [
        (Population::Adults, 0.8, 1.2),
        (Population::ChildrenToAdults, 0.6, 1.15),
        (Population::All, 0.6, 1.2),
    ] {
        assert_eq!(population.scale_range(), (lo, hi));
        let sizes: Vec<f64> = (0..400)
            .map(|k| hand_size(&subject_shape_of(population, 5, k)) / typical)
            .collect();
        let (min, max) = sizes
            .iter()
            .fold((f64::INFINITY, 0.0f64), |(a, b), &s| (a.min(s), b.max(s)));
        // Each bone varies by ±6 % around the overall scale.
        assert!(
            min >= lo * 0.93 && max <= hi * 1.07,
            "{population:?} {min:.3}..{max:.3}"
        );
        assert!(
            min < lo + 0.05 && max > hi - 0.05,
            "{population:?} {min:.3}..{max:.3}"
        );
    }
}

#[test]
fn nyu_and_icvl_cameras_render_the_same_hand() {
    let shape = subject_shape(0, 1);
    let p = open_hand(&shape, 0.4, false, Vector3::new(10.0, -5.0, 550.0));
    let joints = HandModel::default().fkine(&p);
    let mut depth_at_mmcp = Vec::new();
    let mut areas = Vec::new();
    // Without the forearm, which leaves the narrower NYU view sooner.
    let opts = RenderOptions {
        forearm: false,
        ..RenderOptions::default()
    };
    for k in [Intrinsics::NYU, Intrinsics::ICVL] {
        let mut r = Renderer::new(k, opts).unwrap();
        let f = r.render_frame(&joints, &shape).unwrap();
        assert_eq!(f.pixels.len(), (k.width * k.height) as usize);
        assert_eq!(f.depth_unit_mm, 1.0);
        let (u, v) = project_to_pixel(&k, &joints[Joint::MMCP.index()]).unwrap();
        depth_at_mmcp.push(f.depth_mm(u, v).unwrap());
        let n = f.pixels.iter().filter(|&&d| d > 0).count() as f64;
        areas.push(n / (k.fx * k.fy));
        // Reusing a renderer across cameras works too.
        let mut other = Renderer::new(Intrinsics::HANDS17, opts).unwrap();
        other.set_intrinsics(k).unwrap();
        assert_eq!(other.render_frame(&joints, &shape).unwrap(), f);
    }
    assert!((depth_at_mmcp[0] - depth_at_mmcp[1]).abs() <= 2.0);
    // The same solid angle: pixel counts scale with fx·fy.
    let rel = areas[0] / areas[1];
    assert!((0.9..1.1).contains(&rel), "area ratio {rel}");
}

fn wall_noise_sigma(k: Intrinsics, z: f64, seed: u64) -> f64 {
    let mut img = DepthImage::new(k).unwrap();
    Background {
        wall: Some(Wall::fronto_parallel(z)),
        body: None,
    }
    .composite(&mut img);
    let noise = SensorNoise::new(NoiseOptions::default()).unwrap();
    let mut f = DepthFrame::empty(k, 1.0);
    noise.apply(&img, &mut SynthRng::seed_from_u64(seed), &mut f);
    let vals: Vec<f64> = f
        .pixels
        .iter()
        .filter(|&&d| d > 0)
        .map(|&d| f64::from(d) - z)
        .collect();
    assert!(vals.len() > f.pixels.len() * 9 / 10);
    let mean = vals.iter().sum::<f64>() / vals.len() as f64;
    assert!(mean.abs() < 0.1, "noise is unbiased: mean {mean}");
    (vals.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / vals.len() as f64).sqrt()
}

#[test]
fn depth_noise_grows_with_depth() {
    let k = Intrinsics::NYU;
    let s400 = wall_noise_sigma(k, 400.0, 1);
    let s800 = wall_noise_sigma(k, 800.0, 2);
    let expect = |z: f64| {
        let s = NoiseOptions::default().sigma_mm(z);
        (s * s + 1.0 / 12.0).sqrt() // plus the 1 mm rounding
    };
    assert!(
        (s400 - expect(400.0)).abs() < 0.1 * expect(400.0),
        "σ(400) = {s400:.3}"
    );
    assert!(
        (s800 - expect(800.0)).abs() < 0.1 * expect(800.0),
        "σ(800) = {s800:.3}"
    );
    let ratio = s800 / s400;
    assert!((3.0..4.5).contains(&ratio), "σ(800)/σ(400) = {ratio:.2}");
}

#[test]
fn edges_lose_pixels_and_the_interior_keeps_them() {
    let k = Intrinsics::NYU;
    let shape = subject_shape(0, 2);
    let p = open_hand(&shape, 0.0, true, Vector3::new(0.0, 0.0, 450.0));
    let joints = HandModel::default().fkine(&p);
    let mut r = Renderer::new(k, RenderOptions::default()).unwrap();
    let clean = r.render(&joints, &shape).unwrap().clone();
    let opts = NoiseOptions {
        holes_per_frame: 0.0,
        ..NoiseOptions::default()
    };
    let mut f = DepthFrame::empty(k, 1.0);
    SensorNoise::new(opts)
        .unwrap()
        .apply(&clean, &mut SynthRng::seed_from_u64(4), &mut f);
    let (mut edge, mut edge_lost, mut inner, mut inner_lost) = (0, 0, 0, 0);
    for v in 1..479 {
        for u in 1..639 {
            let z = clean.at(u, v);
            if z == 0.0 {
                continue;
            }
            let n = [
                clean.at(u - 1, v),
                clean.at(u + 1, v),
                clean.at(u, v - 1),
                clean.at(u, v + 1),
            ];
            let is_edge = n.iter().any(|&d| d == 0.0 || (d - z).abs() > 20.0);
            let lost = f.pixels[v * 640 + u] == 0;
            if is_edge {
                edge += 1;
                edge_lost += lost as usize;
            } else {
                inner += 1;
                inner_lost += lost as usize;
            }
        }
    }
    let edge_rate = edge_lost as f64 / edge as f64;
    assert!(
        (0.4..0.6).contains(&edge_rate),
        "edge dropout {edge_rate:.3}"
    );
    assert_eq!(inner_lost, 0, "{inner} interior pixels");
}

#[test]
fn a_background_frame_has_a_wall_and_a_body() {
    let cfg = SynthConfig::new(5, Intrinsics::NYU)
        .with_background()
        .clean();
    let mut s = Synthesizer::new(cfg).unwrap();
    let mut filled = 0.0;
    for i in 0..10 {
        let f = s.synth_frame(0, 9, i).unwrap();
        let valid = f.frame.pixels.iter().filter(|&&d| d > 0).count();
        filled += valid as f64 / f.frame.pixels.len() as f64;
        let zmax = f.joints.iter().map(|j| j.z).fold(0.0, f64::max);
        // The far side of the image is the background, behind the hand.
        let bg = f
            .frame
            .pixels
            .iter()
            .filter(|&&d| f64::from(d) > zmax + 100.0)
            .count();
        assert!(bg > f.frame.pixels.len() / 2, "frame {i}");
    }
    assert!(filled / 10.0 > 0.95);
}

#[test]
fn speed_report() {
    // Prints frames per second; asserts nothing about time. Meaningful with --release.
    let k = Intrinsics::NYU;
    let report = |label: &str, cfg: SynthConfig, n: u64| {
        let mut s = Synthesizer::new(cfg).unwrap();
        let mut out = SynthFrame::empty(k);
        for i in 0..20 {
            s.synth_frame_into(i as u32 % 10, 1, i, &mut out).unwrap();
        }
        let t = Instant::now();
        let mut checksum = 0u64;
        for i in 0..n {
            s.synth_frame_into(i as u32 % 10, 2, i, &mut out).unwrap();
            checksum += u64::from(out.frame.pixels[(i as usize * 7919) % out.frame.pixels.len()]);
        }
        let dt = t.elapsed().as_secs_f64();
        println!(
            "synth speed [{label}] 640x480: {:.0} frames/s ({:.1} us/frame, {n} frames, checksum {checksum})",
            n as f64 / dt,
            1e6 * dt / n as f64
        );
    };
    let n = if cfg!(debug_assertions) { 50 } else { 2000 };
    report("noise, no background", SynthConfig::new(1, k), n);
    report("clean, no background", SynthConfig::new(1, k).clean(), n);
    report(
        "noise + background",
        SynthConfig::new(1, k).with_background(),
        n / 4,
    );
}

/// Regression: an egocentric forearm pointing at the camera once passed it and covered the
/// whole image at the near clip (frame 2413 of seed 1, subject 0: no hand pixel survived the
/// sensor's minimum range). The forearm is now cut short of the camera.
#[test]
fn a_forearm_pointing_at_the_camera_does_not_cover_the_hand() {
    let mut s = Synthesizer::new(SynthConfig::new(1, Intrinsics::HANDS17)).unwrap();
    let f = s.synth_frame(0, 0, 2413).unwrap();
    let nearest = s
        .renderer()
        .image()
        .depth_mm()
        .iter()
        .copied()
        .filter(|&z| z > 0.0)
        .fold(f32::INFINITY, f32::min);
    assert!(
        f64::from(nearest) >= kinehand_synth::render::FOREARM_NEAREST_MM,
        "nearest rendered depth {nearest} mm"
    );
    // The middle finger's MCP is measured (not dropped or occluded by the arm).
    let k = Intrinsics::HANDS17;
    let mmcp = f.joints[Joint::MMCP.index()];
    let (u, v) = project_to_pixel(&k, &mmcp).expect("MMCP inside the image");
    let window = (v.saturating_sub(3)..=v + 3)
        .flat_map(|y| (u.saturating_sub(3)..=u + 3).map(move |x| (x, y)))
        .filter(|&(x, y)| f.frame.pixels[y * k.width as usize + x] != 0)
        .count();
    assert!(window > 0, "no measured pixel near the MMCP");
}
