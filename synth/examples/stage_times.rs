//! Times the stages of frame synthesis (sampling, rendering, noise) separately, single
//! threaded. `cargo run --release -p kinehand-synth --example stage_times
//! [render|noise|background|all]`; `background` times a frame with a wall and a body whole
//! (sampling, rendering, composite, noise) and deferred (the same drawn, then a 300 × 300
//! rectangle completed, about a training crop's share of the image, and then the rest).
use kinehand_depth::{DepthFrame, Intrinsics};
use kinehand_synth::{
    FrameSampler, NoiseOptions, PixelRect, RenderOptions, Renderer, SamplerConfig, SensorNoise,
    SynthConfig, SynthFrame, SynthRng, Synthesizer,
};
use std::time::Instant;

fn main() {
    let what = std::env::args().nth(1).unwrap_or_else(|| "all".into());
    let k = Intrinsics::NYU;
    let n = 2000u64;
    let sampler = FrameSampler::new(SamplerConfig::new(k)).unwrap();
    let t = Instant::now();
    let hands: Vec<_> = (0..n)
        .map(|i| sampler.sample(1, (i % 10) as u32, 2, i))
        .collect();
    let ts = t.elapsed().as_secs_f64() / n as f64;
    let joints: Vec<_> = hands
        .iter()
        .map(|h| sampler.model().fkine(&h.params))
        .collect();
    println!("sample + fkine: {:.1} us/frame", ts * 1e6);
    if what == "background" || what == "all" {
        let mut s = Synthesizer::new(SynthConfig::new(1, k).with_background()).unwrap();
        let mut f = SynthFrame::empty(k);
        let frames = 500u64;
        let time = |s: &mut Synthesizer,
                    f: &mut SynthFrame,
                    step: &dyn Fn(&mut Synthesizer, &mut SynthFrame, u64)| {
            let t = Instant::now();
            for i in 0..frames {
                step(s, f, i);
            }
            t.elapsed().as_secs_f64() / frames as f64 * 1e6
        };
        let whole = time(&mut s, &mut f, &|s, f, i| {
            s.synth_frame_into((i % 10) as u32, 2, i, f).unwrap()
        });
        let begin = time(&mut s, &mut f, &|s, f, i| {
            s.synth_frame_deferred((i % 10) as u32, 2, i, f).unwrap()
        });
        let (cu, cv) = (k.width as usize / 2, k.height as usize / 2);
        let crop = PixelRect {
            u0: cu - 150,
            u1: cu + 150,
            v0: cv - 150,
            v1: cv + 150,
        };
        let part = time(&mut s, &mut f, &|s, f, i| {
            s.synth_frame_deferred((i % 10) as u32, 2, i, f).unwrap();
            s.complete(&mut f.frame, crop);
        });
        let all = time(&mut s, &mut f, &|s, f, i| {
            s.synth_frame_deferred((i % 10) as u32, 2, i, f).unwrap();
            s.complete(&mut f.frame, crop);
            s.complete(
                &mut f.frame,
                PixelRect::full(k.width as usize, k.height as usize),
            );
        });
        println!(
            "with wall and body: whole frame {whole:.0} us; deferred {begin:.0} us, with a \
             300x300 rectangle completed {part:.0} us, then all of it {all:.0} us"
        );
    }
    let mut r = Renderer::new(k, RenderOptions::default()).unwrap();
    if what == "render" || what == "all" {
        for _ in 0..if what == "render" { 5 } else { 1 } {
            let t = Instant::now();
            let mut roi = 0usize;
            for (h, j) in hands.iter().zip(&joints) {
                let img = r.render_with_arm(j, &h.params.shape(), &h.arm).unwrap();
                roi += img.roi().area();
            }
            let tr = t.elapsed().as_secs_f64() / n as f64;
            println!(
                "render: {:.1} us/frame (mean ROI {} px)",
                tr * 1e6,
                roi / n as usize
            );
        }
    }
    if what == "noise" || what == "all" {
        let mut out = DepthFrame::empty(k, 1.0);
        let mut rng = SynthRng::seed_from_u64(1);
        let imgs: Vec<_> = hands
            .iter()
            .zip(&joints)
            .take(4)
            .map(|(h, j)| {
                r.render_with_arm(j, &h.params.shape(), &h.arm)
                    .unwrap()
                    .clone()
            })
            .collect();
        let valid: usize = imgs
            .iter()
            .map(|i| i.depth_mm().iter().filter(|&&d| d > 0.0).count())
            .sum::<usize>()
            / imgs.len();
        let span_px: usize = imgs
            .iter()
            .map(|i| {
                (0..i.height())
                    .map(|v| {
                        let (a, b) = i.row_span(v);
                        b - a
                    })
                    .sum::<usize>()
            })
            .sum::<usize>()
            / imgs.len();
        let t = Instant::now();
        for i in 0..n as usize {
            imgs[i % imgs.len()].write_frame(&mut out);
        }
        println!(
            "write_frame: {:.1} us/frame ({span_px} span px)",
            t.elapsed().as_secs_f64() / n as f64 * 1e6
        );
        for (name, o) in [
            ("default", NoiseOptions::default()),
            ("none", NoiseOptions::none()),
        ] {
            let nz = SensorNoise::new(o).unwrap();
            let t = Instant::now();
            for i in 0..n as usize {
                nz.apply(&imgs[i % imgs.len()], &mut rng, &mut out);
            }
            println!(
                "noise [{name}]: {:.1} us/frame ({valid} measured px)",
                t.elapsed().as_secs_f64() / n as f64 * 1e6
            );
        }
    }
}
