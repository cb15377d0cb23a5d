//! Writes a contact sheet of synthetic frames to a PNG: each tile is one frame's depth (near
//! bright, far dark, no measurement black) with the projected joints in red.
//!
//! `cargo run --release -p kinehand-synth --example contact_sheet -- OUT.png [seed] [count]
//! [--clean] [--background] [--icvl]`

use kinehand_depth::Intrinsics;
use kinehand_synth::{SynthConfig, Synthesizer};

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let flags: Vec<&str> = args
        .iter()
        .map(String::as_str)
        .filter(|a| a.starts_with("--"))
        .collect();
    let pos: Vec<&str> = args
        .iter()
        .map(String::as_str)
        .filter(|a| !a.starts_with("--"))
        .collect();
    let out = pos.first().copied().unwrap_or("contact_sheet.png");
    let seed: u64 = pos.get(1).and_then(|s| s.parse().ok()).unwrap_or(1);
    let count: usize = pos.get(2).and_then(|s| s.parse().ok()).unwrap_or(16);
    let k = if flags.contains(&"--icvl") {
        Intrinsics::ICVL
    } else {
        Intrinsics::NYU
    };
    let mut cfg = SynthConfig::new(seed, k);
    if flags.contains(&"--background") {
        cfg = cfg.with_background();
    }
    if flags.contains(&"--clean") {
        cfg = cfg.clean();
    }
    let mut synth = Synthesizer::new(cfg).expect("config");
    let (w, h) = (k.width as usize, k.height as usize);
    let cols = 4usize;
    let rows = count.div_ceil(cols);
    let mut img = image::RgbImage::new((cols * w) as u32, (rows * h) as u32);
    for i in 0..count {
        let f = synth
            .synth_frame(i as u32 % 5, seed, i as u64)
            .expect("frame");
        let (ox, oy) = ((i % cols) * w, (i / cols) * h);
        // Source window: the whole frame, or with --zoom a square around the joints.
        let (mut s0, mut t0, mut side) = (0.0, 0.0, 1.0);
        if flags.contains(&"--zoom") {
            let uv: Vec<_> = f.joints.iter().map(|j| k.xyz_to_uvd(j)).collect();
            let (umin, umax) = uv
                .iter()
                .fold((f64::MAX, f64::MIN), |a, p| (a.0.min(p.x), a.1.max(p.x)));
            let (vmin, vmax) = uv
                .iter()
                .fold((f64::MAX, f64::MIN), |a, p| (a.0.min(p.y), a.1.max(p.y)));
            let span = (umax - umin).max(vmax - vmin) * 1.4 + 20.0;
            side = span / h as f64;
            s0 = 0.5 * (umin + umax) - 0.5 * span * w as f64 / h as f64;
            t0 = 0.5 * (vmin + vmax) - 0.5 * span;
        }
        let valid: Vec<u16> = f.frame.pixels.iter().copied().filter(|&d| d > 0).collect();
        let lo = valid.iter().copied().min().unwrap_or(0) as f64;
        let hi = valid.iter().copied().max().unwrap_or(1) as f64;
        for v in 0..h {
            for u in 0..w {
                let (su, sv) = (s0 + u as f64 * side, t0 + v as f64 * side);
                let d = if su >= 0.0 && sv >= 0.0 && (su as usize) < w && (sv as usize) < h {
                    f.frame.pixels[sv as usize * w + su as usize]
                } else {
                    0
                };
                let g = if d == 0 {
                    0u8
                } else {
                    (255.0 - 215.0 * (d as f64 - lo) / (hi - lo).max(1.0)) as u8
                };
                img.put_pixel((ox + u) as u32, (oy + v) as u32, image::Rgb([g, g, g]));
            }
        }
        for j in &f.joints {
            let p = k.xyz_to_uvd(j);
            let (u, v) = (
                ((p.x - s0) / side).round() as i64,
                ((p.y - t0) / side).round() as i64,
            );
            if u >= 0 && v >= 0 && (u as usize) < w && (v as usize) < h {
                img.put_pixel(
                    (ox + u as usize) as u32,
                    (oy + v as usize) as u32,
                    image::Rgb([255, 0, 0]),
                );
            }
        }
        println!(
            "{i}: {:?} {:?} MMCP z {:.0} mm",
            f.gesture, f.view, f.joints[3].z
        );
    }
    img.save(out).expect("write png");
}
