//! Deferred frames: every pixel they compute is the full frame's, bit for bit, and the rest
//! stays 0, whatever the camera, the background, the noise and the order of the rectangles.

use kinehand_depth::Intrinsics;
use kinehand_synth::{
    BackgroundOptions, NoiseOptions, PixelRect, PosePrior, SynthConfig, SynthFrame, Synthesizer,
};

fn configs() -> Vec<(&'static str, SynthConfig)> {
    let mut out = Vec::new();
    for (name, k) in [
        ("hands17", Intrinsics::HANDS17),
        ("nyu", Intrinsics::NYU),
        ("icvl", Intrinsics::ICVL),
    ] {
        out.push((name, SynthConfig::new(3, k).with_background()));
    }
    let k = Intrinsics::HANDS17;
    let only = |wall, body| BackgroundOptions {
        wall,
        body,
        ..BackgroundOptions::default()
    };
    let mut wall = SynthConfig::new(4, k);
    wall.noise.background = Some(only(true, false));
    out.push(("wall only", wall));
    // No wall: frames whose forearm points at the camera have nothing behind the hand.
    let mut body = SynthConfig::new(5, k);
    body.noise.background = Some(only(false, true));
    out.push(("body only", body));
    out.push((
        "clean",
        SynthConfig::new(6, Intrinsics::NYU)
            .with_background()
            .clean(),
    ));
    let mut holes = SynthConfig::new(7, k).with_background();
    holes.noise = NoiseOptions {
        holes_per_frame: 40.0,
        hole_radius_px: (1.0, 9.0),
        sigma_exponent: 1.5,
        edge_dropout_prob: 0.9,
        min_range_mm: 300.0,
        max_range_mm: 1400.0,
        ..holes.noise
    };
    out.push(("many holes, other noise", holes));
    let mut wide = SynthConfig::new(8, k).with_background();
    wide.sampler = wide.sampler.with_prior(PosePrior::Wide);
    out.push(("wide prior", wide));
    out.push(("no background", SynthConfig::new(9, k)));
    out
}

fn full_and_deferred(config: &SynthConfig, i: u64) -> (SynthFrame, Synthesizer, SynthFrame) {
    let mut full = Synthesizer::new(config.clone()).unwrap();
    let a = full.synth_frame((i % 4) as u32, 2, i).unwrap();
    let mut lazy = Synthesizer::new(config.clone()).unwrap();
    let mut b = SynthFrame::empty(config.sampler.intrinsics);
    lazy.synth_frame_deferred((i % 4) as u32, 2, i, &mut b)
        .unwrap();
    (a, lazy, b)
}

#[test]
fn a_deferred_frame_completed_everywhere_is_the_full_frame() {
    for (name, config) in configs() {
        let k = config.sampler.intrinsics;
        let all = PixelRect::full(k.width as usize, k.height as usize);
        for i in 0..12u64 {
            let (a, mut lazy, mut b) = full_and_deferred(&config, i);
            lazy.complete(&mut b.frame, all);
            assert_eq!(a, b, "{name}, frame {i}");
        }
    }
}

#[test]
fn a_deferred_frame_computes_the_rectangles_asked_for_and_nothing_else_wrong() {
    for (name, config) in configs() {
        let k = config.sampler.intrinsics;
        let (w, h) = (k.width as usize, k.height as usize);
        let deferred = config.noise.background.is_some();
        for i in 0..10u64 {
            let (a, mut lazy, mut b) = full_and_deferred(&config, i);
            assert_eq!((a.joints, a.params), (b.joints, b.params));
            // Overlapping and disjoint rectangles, at the borders and beyond them, one empty.
            let s = i as usize * 7;
            let rects = [
                PixelRect {
                    u0: 100 + s,
                    u1: 260 + s,
                    v0: 80,
                    v1: 200,
                },
                PixelRect {
                    u0: 40,
                    u1: 130 + s,
                    v0: 150,
                    v1: 300.min(h),
                },
                PixelRect {
                    u0: 0,
                    u1: 17,
                    v0: 0,
                    v1: h + 5,
                },
                PixelRect {
                    u0: w - 33,
                    u1: w + 10,
                    v0: h - 3 - s % 5,
                    v1: h,
                },
                PixelRect {
                    u0: 300,
                    u1: 300,
                    v0: 10,
                    v1: 20,
                },
                PixelRect {
                    u0: 250 + s,
                    u1: 290 + s,
                    v0: 90,
                    v1: 120,
                },
            ];
            let mut asked = vec![false; w * h];
            for r in rects {
                lazy.complete(&mut b.frame, r);
                for v in r.v0..r.v1.min(h) {
                    for u in r.u0..r.u1.min(w) {
                        asked[v * w + u] = true;
                    }
                }
                // Asked: the full frame's value. Not asked: that value too (a row's computed
                // columns are one run, so a gap between two runs is filled) or 0.
                for (p, (&x, &y)) in a.frame.pixels.iter().zip(&b.frame.pixels).enumerate() {
                    if asked[p] || !deferred {
                        assert_eq!(x, y, "{name}, frame {i}, pixel {p}");
                    } else {
                        assert!(y == x || y == 0, "{name}, frame {i}: pixel {p} is {y}");
                    }
                }
            }
        }
    }
}

#[test]
fn a_full_frame_after_a_deferred_one_is_not_completed_by_it() {
    let config = SynthConfig::new(3, Intrinsics::NYU).with_background();
    let mut s = Synthesizer::new(config.clone()).unwrap();
    let mut f = SynthFrame::empty(Intrinsics::NYU);
    s.synth_frame_deferred(0, 1, 0, &mut f).unwrap();
    let full = s.synth_frame(1, 1, 1).unwrap();
    let mut g = full.clone();
    s.complete(&mut g.frame, PixelRect::full(640, 480));
    assert_eq!(g, full, "complete after a full frame changes nothing");
}
