//! `data synth` computes a frame with a background only where its training sample reads it
//! (a deferred frame, `SampleBuilder::build_lazy`): the sample must be the one of the whole
//! frame, bit for bit, for every camera, distance and pose, and `data synth` writes the same
//! shards either way.

use kinehand_data::shards::{SampleBuilder, ShardSample};
use kinehand_depth::preprocess::CubeConfig;
use kinehand_depth::Intrinsics;
use kinehand_hand::prelude::*;
use kinehand_synth::{PixelRect, PosePrior, SynthConfig, SynthFrame, Synthesizer};

/// The sample of frame `i` made as `data synth` made it before (the whole frame, then
/// `build`) and as it makes it now (deferred, then `build_lazy`).
fn both(config: &SynthConfig, i: u64, given: Option<&HandParams>) -> (ShardSample, ShardSample) {
    let k = config.sampler.intrinsics;
    let arm = kinehand_synth::ArmPose::default();
    let cube = CubeConfig::default();
    let (subject, seed) = ((i % 5) as u32, 6);
    let mut full = Synthesizer::new(config.clone()).unwrap();
    let mut f = SynthFrame::empty(k);
    match given {
        Some(p) => full.render_into(p, &arm, subject, seed, i, &mut f).unwrap(),
        None => full.synth_frame_into(subject, seed, i, &mut f).unwrap(),
    }
    let a = SampleBuilder::new(cube)
        .build(&f.frame, &f.joints, &f.joints, 7, Some(&f.params), 790.0)
        .unwrap();
    let mut lazy = Synthesizer::new(config.clone()).unwrap();
    let mut g = SynthFrame::empty(k);
    match given {
        Some(p) => lazy
            .render_deferred(p, &arm, subject, seed, i, &mut g)
            .unwrap(),
        None => lazy.synth_frame_deferred(subject, seed, i, &mut g).unwrap(),
    }
    let mut asked = 0;
    let b = SampleBuilder::new(cube)
        .build_lazy(
            &mut g.frame,
            |frame, cols, rows| {
                asked += 1;
                let rect = PixelRect {
                    u0: cols.start,
                    u1: cols.end,
                    v0: rows.start,
                    v1: rows.end,
                };
                lazy.complete(frame, rect)
            },
            &g.joints,
            &g.joints,
            7,
            Some(&g.params),
            790.0,
        )
        .unwrap();
    assert_eq!(asked, 2, "the localizer's box, then the cube's");
    (a, b)
}

fn assert_same(a: &ShardSample, b: &ShardSample, what: &str) {
    assert_eq!(a, b, "{what}");
    let bits = |s: &ShardSample| s.image.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
    assert_eq!(bits(a), bits(b), "{what}: image bits");
}

#[test]
fn a_training_sample_of_a_deferred_frame_is_the_sample_of_the_whole_frame() {
    for (name, k) in [
        ("hands17", Intrinsics::HANDS17),
        ("nyu", Intrinsics::NYU),
        ("icvl", Intrinsics::ICVL),
    ] {
        let mut configs = vec![SynthConfig::new(3, k).with_background()];
        let mut wide = SynthConfig::new(4, k).with_background();
        wide.sampler = wide.sampler.with_prior(PosePrior::Wide);
        configs.push(wide);
        // Near hands (the cube's image covers the frame), far ones, and no background.
        let mut near = SynthConfig::new(5, k).with_background();
        near.sampler.distance_mm = (250.0, 300.0);
        configs.push(near);
        let mut far = SynthConfig::new(5, k).with_background();
        far.sampler.distance_mm = (850.0, 900.0);
        configs.push(far);
        configs.push(SynthConfig::new(6, k));
        for (c, config) in configs.iter().enumerate() {
            for i in 0..25u64 {
                let (a, b) = both(config, i, None);
                assert_same(&a, &b, &format!("{name}, config {c}, frame {i}"));
            }
        }
    }
}

#[test]
fn a_given_hand_at_the_image_border_gives_the_same_sample_deferred() {
    // Hands of known Λ (as --from-fit renders them) placed near the image's corners.
    let k = Intrinsics::NYU;
    let config = SynthConfig::new(3, k).with_background();
    let synth = Synthesizer::new(config.clone()).unwrap();
    for i in 0..12u64 {
        let mut p = synth.sampler().sample(3, 0, 1, i).params;
        let z = 300.0 + 50.0 * i as f64;
        let (sx, sy) = (
            if i % 2 == 0 { -1.0 } else { 1.0 },
            if i % 4 < 2 { -1.0 } else { 1.0 },
        );
        p.0[0] = sx * 0.38 * z;
        p.0[1] = sy * 0.28 * z;
        p.0[2] = z;
        let (a, b) = both(&config, i, Some(&p));
        assert_same(&a, &b, &format!("given hand {i}"));
    }
}
