//! The pose priors: the default (gestures) keeps every existing data set as it was; the wide
//! prior draws every one of its kinds, stays inside the joint limits with its flexion
//! coupled, reaches side-on views and is a pure function of its seeds.

use kinehand_depth::Intrinsics;
use kinehand_hand::prelude::*;
use kinehand_synth::{
    FrameSampler, Gesture, GestureFamily, PosePrior, SampledHand, SamplerConfig, SynthConfig,
    Synthesizer, ViewKind,
};
use nalgebra::Vector3;

/// FNV-1a, 64 bits.
fn fnv(hash: &mut u64, bytes: &[u8]) {
    for &b in bytes {
        *hash ^= u64::from(b);
        *hash = hash.wrapping_mul(0x0100_0000_01b3);
    }
}

const FNV_START: u64 = 0xcbf2_9ce4_8422_2325;

/// Every bit of Λ, the kind, the view and the wrist of `frames` sampled hands.
fn params_checksum(config: SamplerConfig, frames: u64) -> u64 {
    let s = FrameSampler::new(config).unwrap();
    let mut h = FNV_START;
    for i in 0..frames {
        let hand = s.sample(5, (i % 7) as u32, 3, i);
        for v in hand.params.0 {
            fnv(&mut h, &v.to_bits().to_le_bytes());
        }
        fnv(
            &mut h,
            &[hand.gesture.index() as u8, hand.view.index() as u8],
        );
        fnv(&mut h, &hand.arm.wrist_flexion_rad.to_bits().to_le_bytes());
        fnv(
            &mut h,
            &hand.arm.wrist_deviation_rad.to_bits().to_le_bytes(),
        );
    }
    h
}

/// Every pixel of `frames` rendered frames.
fn pixels_checksum(config: SynthConfig, frames: u64) -> u64 {
    let mut synth = Synthesizer::new(config).unwrap();
    let mut h = FNV_START;
    for i in 0..frames {
        let f = synth.synth_frame((i % 3) as u32, 9, i).unwrap();
        for p in &f.frame.pixels {
            fnv(&mut h, &p.to_le_bytes());
        }
    }
    h
}

#[test]
fn the_default_prior_gives_exactly_the_frames_it_gave_before_the_wide_prior_existed() {
    // Computed with the sampler before the wide prior was added. A change here means that
    // every existing data set (and every recipe that regenerates one) has changed.
    let cases = [
        (
            Intrinsics::HANDS17,
            0xe6c9_3f0f_a672_7932u64,
            0xbe4a_79ab_0da9_d060u64,
            0x5843_8692_c91d_eebau64,
        ),
        (
            Intrinsics::NYU,
            0x2fe3_7794_be06_54e7,
            0xbb2f_4cf5_85db_fbd7,
            0x90cd_18fd_96fb_19f5,
        ),
    ];
    for (k, params, with_background, clean) in cases {
        assert_eq!(SamplerConfig::new(k).prior, PosePrior::Gestures);
        assert_eq!(
            params_checksum(SamplerConfig::new(k), 200),
            params,
            "Λ, {k:?}"
        );
        assert_eq!(
            params_checksum(SamplerConfig::new(k).with_prior(PosePrior::Gestures), 200),
            params,
            "Λ with the gestures prior chosen, {k:?}"
        );
        assert_eq!(
            pixels_checksum(SynthConfig::new(2, k).with_background(), 6),
            with_background,
            "pixels with a background, {k:?}"
        );
        assert_eq!(
            pixels_checksum(SynthConfig::new(2, k), 6),
            clean,
            "pixels, {k:?}"
        );
    }
}

fn wide() -> FrameSampler {
    FrameSampler::new(SamplerConfig::new(Intrinsics::HANDS17).with_prior(PosePrior::Wide)).unwrap()
}

fn wide_hands(n: u64) -> Vec<SampledHand> {
    let s = wide();
    (0..n)
        .map(|i| s.sample(11, (i % 13) as u32, 4, i))
        .collect()
}

#[test]
fn the_wide_prior_draws_every_one_of_its_grasp_and_gesture_kinds() {
    let weights = PosePrior::Wide.weights();
    assert!(weights.iter().all(|&w| w > 0.0), "{weights:?}");
    assert!((weights.iter().sum::<f64>() - 1.0).abs() < 1e-12);
    let grasps: Vec<_> = Gesture::ALL
        .iter()
        .filter(|g| g.family() == GestureFamily::Grasps)
        .collect();
    assert!(grasps.len() >= 12, "{} grasps", grasps.len());
    assert!(grasps.iter().all(|g| g.feix_grasp().is_some()));
    let mut counts = [0usize; Gesture::COUNT];
    for h in wide_hands(4000) {
        counts[h.gesture.index()] += 1;
    }
    for g in Gesture::ALL {
        // Expected 4000 · weight: 105 for a grasp, 133 for a gesture (267 relaxed).
        let expected = 4000.0 * weights[g.index()];
        let n = counts[g.index()] as f64;
        assert!(
            n > 0.6 * expected && n < 1.4 * expected,
            "{}: {n} of 4000, expected {expected:.0}",
            g.name()
        );
    }
    // The gestures prior never draws a kind of the wide prior's own.
    let s = FrameSampler::new(SamplerConfig::new(Intrinsics::HANDS17)).unwrap();
    for i in 0..2000u64 {
        let g = s.sample(11, (i % 13) as u32, 4, i).gesture;
        assert_eq!(g.family(), GestureFamily::Gestures, "{}", g.name());
    }
}

#[test]
fn every_angle_of_the_wide_prior_stays_inside_the_joint_limits() {
    let limits = JointLimits::default();
    let mut stats = ViolationStats::default();
    for h in wide_hands(3000) {
        assert!(h.params.0.iter().all(|v| v.is_finite()));
        stats.add(&limits, h.params.angles());
        for (i, a) in h.params.angles().iter().enumerate() {
            assert!(
                *a >= limits.low_rad[i] && *a <= limits.up_rad[i],
                "{}: angle {i} = {a}",
                h.gesture.name()
            );
        }
    }
    assert_eq!(stats.angles_violating, 0, "{stats:?}");
}

#[test]
fn the_wide_prior_couples_dip_with_pip_and_neighbouring_fingers_in_every_kind() {
    let fingers = [Finger::Index, Finger::Middle, Finger::Ring, Finger::Pinky];
    // Per kind: every frame's flexion (MCP + PIP) of each finger, and DIP/PIP where PIP bends.
    let mut flex: Vec<[Vec<f64>; 4]> = (0..Gesture::COUNT).map(|_| Default::default()).collect();
    let (mut ratio_sum, mut ratio_n) = (0.0, 0);
    for h in wide_hands(6000) {
        let a = h.params.angles();
        for (i, f) in fingers.iter().enumerate() {
            let pip = a[JointLimits::slot(*f, 3)];
            let dip = a[JointLimits::slot(*f, 4)];
            if pip > 0.5 && dip < 1.7 {
                ratio_sum += dip / pip;
                ratio_n += 1;
            }
            flex[h.gesture.index()][i].push(a[JointLimits::slot(*f, 2)] + pip);
        }
    }
    let ratio = ratio_sum / f64::from(ratio_n);
    println!("wide prior: mean DIP/PIP {ratio:.3} over {ratio_n} flexed fingers");
    assert!((0.55..0.8).contains(&ratio), "DIP/PIP {ratio:.3}");
    // Neighbours' deviations from their kind's mean correlate, pooled over the grasps.
    let centred = |x: &[f64]| {
        let m = x.iter().sum::<f64>() / x.len() as f64;
        x.iter().map(|v| v - m).collect::<Vec<_>>()
    };
    for i in 0..3 {
        let (mut xy, mut xx, mut yy) = (0.0, 0.0, 0.0);
        for g in Gesture::ALL
            .iter()
            .filter(|g| g.family() == GestureFamily::Grasps)
        {
            let (x, y) = (
                centred(&flex[g.index()][i]),
                centred(&flex[g.index()][i + 1]),
            );
            xy += x.iter().zip(&y).map(|(a, b)| a * b).sum::<f64>();
            xx += x.iter().map(|a| a * a).sum::<f64>();
            yy += y.iter().map(|b| b * b).sum::<f64>();
        }
        let c = xy / (xx * yy).sqrt();
        println!(
            "grasps: flexion of fingers {i} and {} correlate {c:.2}",
            i + 1
        );
        assert!(
            c > 0.5,
            "grasps: flexion of fingers {i} and {} correlate {c:.2}",
            i + 1
        );
    }
}

/// The angle between the palm's normal and the camera axis, degrees (0: palm or back facing
/// the camera, 90: side-on).
fn palm_normal_deg(h: &SampledHand) -> f64 {
    let n = h.params.base_rotation() * Vector3::z();
    n.z.abs().min(1.0).acos().to_degrees()
}

fn median(mut x: Vec<f64>) -> f64 {
    x.sort_by(f64::total_cmp);
    x[x.len() / 2]
}

#[test]
fn the_wide_priors_palm_normals_reach_side_on_and_its_fingers_point_at_the_camera() {
    let gestures = FrameSampler::new(SamplerConfig::new(Intrinsics::HANDS17)).unwrap();
    let narrow: Vec<f64> = (0..2000u64)
        .map(|i| palm_normal_deg(&gestures.sample(11, (i % 13) as u32, 4, i)))
        .collect();
    let hands = wide_hands(2000);
    let angles: Vec<f64> = hands.iter().map(palm_normal_deg).collect();
    let beyond =
        |x: &[f64], deg: f64| x.iter().filter(|&&a| a > deg).count() as f64 / x.len() as f64;
    // Fingers toward the camera: the middle finger's MCP → PIP more than 30° toward it.
    let toward = hands
        .iter()
        .filter(|h| {
            let j = HandModel::default().fkine(&h.params);
            let d = (j[Joint::MPIP.index()] - j[Joint::MMCP.index()]).normalize();
            d.z < -0.5
        })
        .count() as f64
        / hands.len() as f64;
    let front = hands
        .iter()
        .filter(|h| h.view != ViewKind::Egocentric)
        .count();
    println!(
        "palm normal to the camera axis over 2000 frames: gestures prior median {:.1}°, {:.2} % \
         beyond 70°; wide prior median {:.1}°, {:.2} % beyond 70° ({front} front views); \
         middle finger more than 30° toward the camera in {:.2} % of the wide prior's frames",
        median(narrow.clone()),
        100.0 * beyond(&narrow, 70.0),
        median(angles.clone()),
        100.0 * beyond(&angles, 70.0),
        100.0 * toward
    );
    assert!(
        beyond(&narrow, 70.0) < 0.01,
        "the default stays near facing the camera"
    );
    assert!(beyond(&angles, 70.0) >= 0.10, "side-on views");
    assert!(angles.iter().any(|&a| a > 80.0));
    let m = median(angles);
    assert!((40.0..65.0).contains(&m), "median {m:.1}°");
    assert!(
        toward > 0.05,
        "fingers toward the camera in {:.1} %",
        100.0 * toward
    );
}

#[test]
fn wide_frames_are_a_pure_function_of_their_seeds() {
    let config = SynthConfig {
        sampler: SamplerConfig::new(Intrinsics::NYU).with_prior(PosePrior::Wide),
        ..SynthConfig::new(4, Intrinsics::NYU).with_background()
    };
    let mut a = Synthesizer::new(config.clone()).unwrap();
    let mut b = Synthesizer::new(config).unwrap();
    let first: Vec<_> = (0..12u64)
        .map(|i| a.synth_frame(i as u32 % 3, 7, i).unwrap())
        .collect();
    // Another synthesizer, the frames in another order, others in between.
    for i in (0..12u64).rev() {
        b.synth_frame(5, 99, i + 100).unwrap();
        let f = b.synth_frame(i as u32 % 3, 7, i).unwrap();
        assert_eq!(f, first[i as usize], "frame {i}");
    }
    let s = wide();
    for i in 0..200u64 {
        assert_eq!(s.sample(3, 2, 1, i), s.sample(3, 2, 1, i));
    }
    assert_ne!(first[0].frame.pixels, first[1].frame.pixels);
}
