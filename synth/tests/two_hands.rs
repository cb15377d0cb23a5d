//! Two-hand frames: mirroring of left hands, one z-buffer for several hands, the layouts,
//! and a speed report.

use kinehand_depth::Intrinsics;
use kinehand_hand::joints::Joint;
use kinehand_synth::two_hands::{
    centre_of_mass, segment_distance, APART_DISTANCE_MM, APART_MAX_OFFSET_MM, NEAR_GAP_MM,
    OVERLAP_DEPTH_MM, OVERLAP_SHARE,
};
use kinehand_synth::{
    mirror_joints, HandInScene, Handedness, MultiHandFrame, RenderOptions, Renderer, SynthConfig,
    SynthFrame, Synthesizer, TwoHandLayout, TwoHandPlacement, TwoHandSynthesizer,
};
use std::time::Instant;

/// NYU's focal lengths with the principal point at the image's centre, so that the column
/// flip u → 639 − u is the mirror x → −x exactly.
const CENTRED: Intrinsics = Intrinsics {
    fx: 588.03,
    fy: 587.07,
    cx: 319.5,
    cy: 239.5,
    width: 640,
    height: 480,
};

/// The clean frame of some hands alone (no background, no noise) and the renderer's float
/// image.
fn clean_render(s: &mut Synthesizer, hands: &[HandInScene]) -> (Vec<u16>, Vec<f32>) {
    let mut out = MultiHandFrame::empty(s.config().sampler.intrinsics);
    s.render_hands_into(hands, 0, 0, 0, &mut out).unwrap();
    (out.frame.pixels, s.renderer().image().depth_mm().to_vec())
}

#[test]
fn a_left_hand_renders_as_the_column_flipped_right_hand() {
    let k = CENTRED;
    let (w, h) = (k.width as usize, k.height as usize);
    let mut s = Synthesizer::new(SynthConfig::new(5, k).clean()).unwrap();
    let (mut pixels, mut equal, mut worst_f32) = (0usize, 0usize, 0f32);
    for i in 0..40u64 {
        let hand = s.sampler().sample(5, (i % 6) as u32, 17, i);
        let right = HandInScene::from_sampled(&hand, Handedness::Right);
        let left = HandInScene {
            handedness: Handedness::Left,
            ..right
        };
        let (rp, rf) = clean_render(&mut s, &[right]);
        let mut lf_out = MultiHandFrame::empty(k);
        s.render_hands_into(&[left], 0, 0, 0, &mut lf_out).unwrap();
        let lp = lf_out.frame.pixels.clone();
        let lf = s.renderer().image().depth_mm().to_vec();
        // The labels are the mirrored FKINE joints.
        let fk = s.sampler().model().fkine(&hand.params);
        assert_eq!(lf_out.hands[0].joints, mirror_joints(&fk));
        assert_eq!(lf_out.hands[0].handedness, Handedness::Left);
        assert!(rp.iter().filter(|&&d| d > 0).count() > 1000, "frame {i}");
        for v in 0..h {
            for u in 0..w {
                let (a, b) = (lp[v * w + u], rp[v * w + w - 1 - u]);
                pixels += usize::from(a > 0 || b > 0);
                equal += usize::from((a > 0 || b > 0) && a == b);
                assert!(a.abs_diff(b) <= 1, "frame {i} ({u}, {v}): {a} vs {b}");
                worst_f32 = worst_f32.max((lf[v * w + u] - rf[v * w + w - 1 - u]).abs());
            }
        }
    }
    // Every primitive's per-pixel arithmetic is the mirror's exactly (IEEE rounding is
    // symmetric under negation, and u → 639 − u negates the ray's x exactly); only which
    // columns a palm border capsule skips inside the palm face (whole pixels found by
    // floor/ceil) and which blocks the occlusion test skips differ, and there the two
    // surfaces agree to single-precision rounding. So depths agree to < 0.01 mm, and the
    // 1 mm frames are equal (they could differ by 1 only where such a depth lay exactly on
    // a rounding boundary; none does in these frames).
    assert!(worst_f32 < 0.01, "largest float difference {worst_f32} mm");
    assert_eq!(equal, pixels, "hand pixels equal");
}

#[test]
fn one_right_hand_renders_exactly_as_the_single_hand_path() {
    // With noise and a background: the same draws and the same bytes as `render_into`.
    let cfg = SynthConfig::new(9, Intrinsics::NYU).with_background();
    let mut a = Synthesizer::new(cfg.clone()).unwrap();
    let mut b = Synthesizer::new(cfg).unwrap();
    let mut single = SynthFrame::empty(Intrinsics::NYU);
    let mut multi = MultiHandFrame::empty(Intrinsics::NYU);
    for i in 0..12u64 {
        let hand = a.sampler().sample(9, 2, 4, i);
        a.render_into(&hand.params, &hand.arm, 2, 4, i, &mut single)
            .unwrap();
        b.render_hands_into(
            &[HandInScene::from_sampled(&hand, Handedness::Right)],
            2,
            4,
            i,
            &mut multi,
        )
        .unwrap();
        assert_eq!(single.frame, multi.frame, "frame {i}");
        assert_eq!(single.joints, multi.hands[0].joints);
    }
}

/// A clean two-hand synthesizer on NYU and the frame of one layout.
fn two_hand_frame(
    s: &mut TwoHandSynthesizer,
    layout: TwoHandLayout,
    i: u64,
) -> (TwoHandPlacement, MultiHandFrame) {
    let mut out = MultiHandFrame::empty(Intrinsics::NYU);
    let p = s
        .synth_frame_into(
            layout,
            [(i % 5) as u32, (i % 3) as u32 + 5],
            31,
            i,
            &mut out,
        )
        .unwrap();
    (p, out)
}

#[test]
fn two_hands_apart_render_as_the_union_of_the_single_hands() {
    let mut s = TwoHandSynthesizer::new(SynthConfig::new(3, Intrinsics::NYU).clean()).unwrap();
    for i in 0..10u64 {
        let (p, both) = two_hand_frame(&mut s, TwoHandLayout::Apart, i);
        let ca = centre_of_mass(&both.hands[0].joints);
        let cb = centre_of_mass(&both.hands[1].joints);
        let dx = (ca.x - cb.x).abs();
        assert!(
            (APART_DISTANCE_MM.0 - 1e-6..=APART_DISTANCE_MM.1 + 1e-6).contains(&dx),
            "frame {i}: {dx} mm apart"
        );
        assert!((ca.y - cb.y).abs() <= APART_MAX_OFFSET_MM + 1e-6);
        assert!((ca.z - cb.z).abs() <= APART_MAX_OFFSET_MM + 1e-6);
        let synth = s.synthesizer_mut();
        let (a, _) = clean_render(synth, &p.hands[..1]);
        let (b, _) = clean_render(synth, &p.hands[1..]);
        let (mut mismatched, mut px) = (0usize, 0usize);
        for ((&c, &a), &b) in both.frame.pixels.iter().zip(&a).zip(&b) {
            let union = match (a, b) {
                (0, x) | (x, 0) => x,
                (x, y) => x.min(y),
            };
            assert!(c.abs_diff(union) <= 1, "frame {i}: {c} vs {a}, {b}");
            mismatched += usize::from(c != union);
            px += usize::from(union > 0);
        }
        assert!(a.iter().filter(|&&d| d > 0).count() > 500, "frame {i}");
        assert!(b.iter().filter(|&&d| d > 0).count() > 500, "frame {i}");
        // Exactly the union: a pixel's depth does not depend on what else was drawn (but
        // for single-precision ties at a rounding boundary, which none of these frames has).
        assert_eq!(
            mismatched, 0,
            "frame {i}: {mismatched} of {px} pixels differ"
        );
    }
}

#[test]
fn overlap_hides_part_of_the_back_hand_and_none_of_the_front_hand() {
    let mut s = TwoHandSynthesizer::new(SynthConfig::new(4, Intrinsics::NYU).clean()).unwrap();
    let mut shares = Vec::new();
    for i in 0..12u64 {
        let (p, both) = two_hand_frame(&mut s, TwoHandLayout::Overlap, i);
        let front = p.front.expect("an overlap has a front hand");
        let back = 1 - front;
        // The ground truth: FKINE of the placed Λ, mirrored for the left hand.
        let model = s.synthesizer().sampler().model();
        assert_eq!(both.hands[0].handedness, Handedness::Left);
        assert_eq!(both.hands[1].handedness, Handedness::Right);
        assert_eq!(
            both.hands[0].joints,
            mirror_joints(&model.fkine(&p.hands[0].params))
        );
        assert_eq!(both.hands[1].joints, model.fkine(&p.hands[1].params));
        let dz = centre_of_mass(&both.hands[back].joints).z
            - centre_of_mass(&both.hands[front].joints).z;
        assert!(
            (OVERLAP_DEPTH_MM.0 - 1e-6..=OVERLAP_DEPTH_MM.1 + 1e-6).contains(&dz),
            "frame {i}: front {dz} mm in front"
        );
        let synth = s.synthesizer_mut();
        let (f, _) = clean_render(synth, &p.hands[front..front + 1]);
        let (b, _) = clean_render(synth, &p.hands[back..back + 1]);
        let c = &both.frame.pixels;
        // The front hand's pixels are unchanged.
        for (n, &fz) in f.iter().enumerate() {
            if fz > 0 {
                assert!(
                    c[n].abs_diff(fz) <= 1,
                    "frame {i}, pixel {n}: {} vs {fz}",
                    c[n]
                );
            }
        }
        let back_px = b.iter().filter(|&&z| z > 0).count();
        // Covered: the back hand's pixel now shows something nearer (by more than the 1 mm
        // of rounding).
        let covered = b
            .iter()
            .zip(c)
            .filter(|(&bz, &cz)| bz > 0 && cz + 1 < bz)
            .count();
        let share = covered as f64 / back_px as f64;
        assert!(
            (OVERLAP_SHARE.0..=OVERLAP_SHARE.1).contains(&share),
            "frame {i}: {share:.3} of the back hand covered"
        );
        assert!(
            (share - p.covered_share).abs() < 0.01,
            "frame {i}: {share} vs measured {}",
            p.covered_share
        );
        // Elsewhere the back hand shows as it is alone.
        for (n, (&bz, &fz)) in b.iter().zip(&f).enumerate() {
            if bz > 0 && fz == 0 {
                assert!(c[n].abs_diff(bz) <= 1, "frame {i}, pixel {n}");
            }
        }
        shares.push(share);
    }
    // Not always the same share: the target is drawn per frame.
    let spread =
        shares.iter().copied().fold(0.0, f64::max) - shares.iter().copied().fold(1.0, f64::min);
    assert!(spread > 0.1, "shares {shares:?}");
}

#[test]
fn every_layout_keeps_both_hands_in_the_image_and_the_depth_range() {
    let k = Intrinsics::NYU;
    let mut s = TwoHandSynthesizer::new(SynthConfig::new(6, k).clean()).unwrap();
    let (lo, hi) = s.synthesizer().config().sampler.distance_mm;
    let mut probe = Renderer::new(k, RenderOptions::default()).unwrap();
    let mut sides = [0usize; 2];
    for layout in TwoHandLayout::ALL {
        for i in 0..12u64 {
            let (p, f) = two_hand_frame(&mut s, layout, i);
            assert_eq!(p.layout, layout);
            for h in &f.hands {
                for (n, j) in h.joints.iter().enumerate() {
                    assert!(j.z > 0.0, "{layout:?} {i}: joint {n} at z {}", j.z);
                    let u = k.fx * j.x / j.z + k.cx;
                    let v = k.fy * j.y / j.z + k.cy;
                    assert!(
                        u >= 0.0 && v >= 0.0 && u <= 639.0 && v <= 479.0,
                        "{layout:?} {i}: joint {n} at ({u:.0}, {v:.0})"
                    );
                }
                let z = h.joints[Joint::MMCP.index()].z;
                assert!(
                    z >= lo - 1e-6 && z <= hi + 1e-6,
                    "{layout:?} {i}: MMCP at {z} mm"
                );
            }
            let (l, r) = (&f.hands[0].joints, &f.hands[1].joints);
            sides[usize::from(centre_of_mass(l).x < centre_of_mass(r).x)] += 1;
            let gap = l
                .iter()
                .flat_map(|a| r.iter().map(move |b| (a - b).norm()))
                .fold(f64::INFINITY, f64::min);
            assert!((gap - p.joint_gap_mm).abs() < 1e-6, "{layout:?} {i}");
            if layout == TwoHandLayout::Near {
                assert!(
                    (NEAR_GAP_MM.0..=NEAR_GAP_MM.1).contains(&gap),
                    "{i}: closest joints {gap} mm apart"
                );
            }
            // Not touching: the capsules of the two hands, digits, palm border and forearm,
            // keep apart (recomputed here from the renderer's primitives).
            let caps: Vec<_> = p
                .hands
                .iter()
                .zip([l, r])
                .map(|(h, j)| {
                    probe
                        .build_hand(j, &h.params.shape(), &h.arm, h.handedness)
                        .unwrap()
                        .to_vec()
                })
                .collect();
            let clearance = caps[0]
                .iter()
                .flat_map(|a| {
                    caps[1].iter().map(move |b| {
                        segment_distance(&a.a, &a.b, &b.a, &b.b) - a.radius_mm - b.radius_mm
                    })
                })
                .fold(f64::INFINITY, f64::min);
            assert!(
                clearance > 0.0,
                "{layout:?} {i}: surfaces {clearance} mm apart"
            );
            // Both hands are seen.
            let synth = s.synthesizer_mut();
            for h in &p.hands {
                let (px, _) = clean_render(synth, std::slice::from_ref(h));
                assert!(
                    px.iter().filter(|&&d| d > 0).count() > 300,
                    "{layout:?} {i}"
                );
            }
        }
    }
    // The left hand is on either side of the right one.
    assert!(sides[0] > 3 && sides[1] > 3, "{sides:?}");
}

#[test]
fn two_hand_frames_are_deterministic_and_differ_by_layout() {
    let cfg = SynthConfig::new(8, Intrinsics::NYU).with_background();
    let mut a = TwoHandSynthesizer::new(cfg.clone()).unwrap();
    let mut b = TwoHandSynthesizer::new(cfg).unwrap();
    let mut fa = MultiHandFrame::empty(Intrinsics::NYU);
    let mut fb = MultiHandFrame::empty(Intrinsics::NYU);
    for layout in TwoHandLayout::ALL {
        let pa = a.synth_frame_into(layout, [1, 2], 3, 4, &mut fa).unwrap();
        let pb = b.synth_frame_into(layout, [1, 2], 3, 4, &mut fb).unwrap();
        assert_eq!(pa, pb);
        assert_eq!(fa, fb);
    }
    let p1 = a
        .synth_frame_into(TwoHandLayout::Apart, [1, 2], 3, 4, &mut fa)
        .unwrap();
    let p2 = a
        .synth_frame_into(TwoHandLayout::Near, [1, 2], 3, 4, &mut fb)
        .unwrap();
    assert_ne!(p1.hands[1].params, p2.hands[1].params);
    assert_ne!(fa.frame, fb.frame);
    // The two hands have their own poses even for one subject.
    let [l, r] = a.sample_pair([1, 1], 3, 4);
    assert_ne!(l.params.angles(), r.params.angles());
}

#[test]
fn two_hand_speed_report() {
    // Prints µs per frame; asserts nothing about time. Meaningful with --release.
    let k = Intrinsics::NYU;
    let n = if cfg!(debug_assertions) { 20 } else { 1000 };
    let cfg = SynthConfig::new(1, k);
    let mut one = Synthesizer::new(cfg.clone()).unwrap();
    let mut two = TwoHandSynthesizer::new(cfg).unwrap();
    let mut single = SynthFrame::empty(k);
    let mut multi = MultiHandFrame::empty(k);
    // Placements made beforehand, to time rendering + noise alone.
    let placed: Vec<Vec<TwoHandPlacement>> = TwoHandLayout::ALL
        .iter()
        .map(|&l| {
            (0..50u64)
                .map(|i| {
                    two.synth_frame_into(l, [i as u32 % 10, 3], 2, i, &mut multi)
                        .unwrap()
                })
                .collect()
        })
        .collect();
    let time = |label: &str, f: &mut dyn FnMut(u64)| {
        for i in 0..20 {
            f(i);
        }
        let t = Instant::now();
        for i in 0..n {
            f(i);
        }
        println!(
            "two-hand speed [{label}] 640x480: {:.1} us/frame ({n} frames)",
            t.elapsed().as_secs_f64() * 1e6 / n as f64
        );
    };
    time("one hand: sample + render + noise", &mut |i| {
        one.synth_frame_into(i as u32 % 10, 2, i, &mut single)
            .unwrap()
    });
    time("one hand: render + noise", &mut |i| {
        let h = &placed[0][i as usize % 50].hands[1];
        one.render_into(&h.params, &h.arm, 0, 2, i, &mut single)
            .unwrap()
    });
    for (layout, p) in TwoHandLayout::ALL.iter().zip(&placed) {
        let synth = two.synthesizer_mut();
        time(
            &format!("two hands {}: render + noise", layout.name()),
            &mut |i| {
                synth
                    .render_hands_into(&p[i as usize % 50].hands, 0, 2, i, &mut multi)
                    .unwrap()
            },
        );
    }
    for layout in TwoHandLayout::ALL {
        time(
            &format!(
                "two hands {}: sample + place + render + noise",
                layout.name()
            ),
            &mut |i| {
                two.synth_frame_into(layout, [i as u32 % 10, 3], 2, i, &mut multi)
                    .map(|_| ())
                    .unwrap()
            },
        );
    }
}
