//! Writes a contact sheet of synthetic frames to a PNG: each tile is one frame's depth (near
//! bright, far dark, no measurement black) with the projected joints in red.
//!
//! `cargo run --release -p kinehand-synth --example contact_sheet -- OUT.png [seed] [count]
//! [--clean] [--background] [--icvl] [--zoom] [--wide]`: frames as the sampler draws them
//! (`--wide`: with [`PosePrior::Wide`]).
//!
//! `... --example contact_sheet -- OUT.png [seed] --gallery=FAMILY` (FAMILY: gestures,
//! everyday or grasps): one row per kind of that family, the wide prior's draw of it seen
//! from the palm, the thumb's side, the back and the fingertips, shaded, the joints coloured
//! per digit (thumb red, index green, middle blue, ring yellow, pinky magenta).

use kinehand_depth::Intrinsics;
use kinehand_hand::fkine::Joints;
use kinehand_synth::{
    ArmPose, FrameSampler, Gesture, GestureFamily, PosePrior, RenderOptions, Renderer,
    SamplerConfig, SynthConfig, Synthesizer,
};
use nalgebra::{Matrix3, Rotation3, Vector3};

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
    if let Some(family) = flags.iter().find_map(|f| f.strip_prefix("--gallery=")) {
        gallery(out, seed, family);
        return;
    }
    let mut cfg = SynthConfig::new(seed, k);
    if flags.contains(&"--wide") {
        cfg.sampler = cfg.sampler.with_prior(PosePrior::Wide);
    }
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

/// One row per kind of `family`: four views of the wide prior's draw of it.
fn gallery(out: &str, seed: u64, family: &str) {
    let family = match family {
        "gestures" => GestureFamily::Gestures,
        "everyday" => GestureFamily::Everyday,
        "grasps" => GestureFamily::Grasps,
        other => panic!("--gallery={other}: gestures, everyday or grasps"),
    };
    let kinds: Vec<Gesture> = Gesture::ALL
        .into_iter()
        .filter(|g| g.family() == family)
        .collect();
    // Hand → camera rotations (columns: the images of the hand's x toward the fingers, y toward
    // the thumb, z out of the back), the fingers up: palm, thumb side, back, fingertips.
    let (x, y, z) = (Vector3::x(), Vector3::y(), Vector3::z());
    // (The back view is turned by 10° about the image's x axis: a half turn's axis is
    // ill-defined in axis-angle form.)
    let tilt = Rotation3::from_axis_angle(&Vector3::x_axis(), 10f64.to_radians()).into_inner();
    let views = [
        Matrix3::from_columns(&[-y, x, z]),
        Matrix3::from_columns(&[-y, -z, x]),
        tilt * Matrix3::from_columns(&[-y, -x, -z]),
        Matrix3::from_columns(&[-z, x, -y]),
    ];
    let tile = 250u32;
    // At most 5 rows a picture: OUT, or OUT_1.png, OUT_2.png, ...
    let pictures = kinds.len().div_ceil(5);
    for (n, part) in kinds.chunks(kinds.len().div_ceil(pictures)).enumerate() {
        let path = match pictures {
            1 => out.to_string(),
            _ => format!("{}_{}.png", out.trim_end_matches(".png"), n + 1),
        };
        gallery_picture(&path, seed, part, &views, tile);
    }
}

fn gallery_picture(out: &str, seed: u64, kinds: &[Gesture], views: &[Matrix3<f64>], tile: u32) {
    let k = Intrinsics::NYU;
    let sampler = FrameSampler::new(SamplerConfig::new(k).with_prior(PosePrior::Wide)).unwrap();
    let mut r = Renderer::new(k, RenderOptions::default()).unwrap();
    let mut img = image::RgbImage::new(tile * views.len() as u32, tile * kinds.len() as u32);
    for (row, &g) in kinds.iter().enumerate() {
        let mut cfg = SamplerConfig::new(k).with_prior(PosePrior::Wide);
        cfg.gesture_weights = [0.0; Gesture::COUNT];
        cfg.gesture_weights[g.index()] = 1.0;
        let hand = FrameSampler::new(cfg).unwrap().sample(seed, 0, 1, 0);
        for (col, m) in views.iter().enumerate() {
            let mut p = hand.params;
            let rot = Rotation3::from_matrix_unchecked(*m);
            p.0[3..6].copy_from_slice(rot.scaled_axis().as_slice());
            p.0[0..3].fill(0.0);
            let rel = sampler.model().fkine(&p);
            let c = rel.iter().fold(Vector3::zeros(), |a, j| a + j) / 21.0;
            p.0[0..3].copy_from_slice((Vector3::new(0.0, 0.0, 450.0) - c).as_slice());
            let joints = sampler.model().fkine(&p);
            let arm = ArmPose::default();
            let depth = r
                .render_with_arm(&joints, &p.shape(), &arm)
                .unwrap()
                .clone();
            draw_tile(
                &mut img,
                &depth,
                &joints,
                &k,
                col as u32 * tile,
                row as u32 * tile,
                tile,
            );
        }
        println!("row {row}: {}", g.name());
    }
    img.save(out).expect("write png");
}

/// The depth around the image centre, shaded by its normals, with the joints on top.
fn draw_tile(
    img: &mut image::RgbImage,
    depth: &kinehand_synth::DepthImage,
    joints: &Joints,
    k: &Intrinsics,
    ox: u32,
    oy: u32,
    tile: u32,
) {
    // 2 camera pixels per tile pixel around the image centre.
    let step = 1.4;
    let (cu, cv) = (k.cx, k.cy);
    let at = |u: f64, v: f64| depth.at(u.round().max(0.0) as usize, v.round().max(0.0) as usize);
    let light = Vector3::new(-0.4, -0.5, -1.0).normalize();
    for ty in 0..tile {
        for tx in 0..tile {
            let u = cu + (f64::from(tx) - f64::from(tile) / 2.0) * step;
            let v = cv + (f64::from(ty) - f64::from(tile) / 2.0) * step;
            let d = at(u, v);
            let g = if d <= 0.0 {
                25u8
            } else {
                let dzu = f64::from(at(u + 1.0, v) - at(u - 1.0, v));
                let dzv = f64::from(at(u, v + 1.0) - at(u, v - 1.0));
                let px = f64::from(d) / k.fx;
                let n = Vector3::new(dzu / (2.0 * px), dzv / (2.0 * px), -1.0);
                let shade = if dzu.abs() > 40.0 || dzv.abs() > 40.0 {
                    0.3
                } else {
                    n.normalize().dot(&light).max(0.0)
                };
                (40.0 + 215.0 * shade) as u8
            };
            img.put_pixel(ox + tx, oy + ty, image::Rgb([g, g, g]));
        }
    }
    let colours = [
        [255, 40, 40],
        [40, 220, 40],
        [60, 120, 255],
        [240, 220, 30],
        [230, 40, 230],
    ];
    for (i, j) in joints.iter().enumerate() {
        let digit = match i {
            0 => continue,
            1..=5 => i - 1,
            _ => (i - 6) / 3,
        };
        let p = k.xyz_to_uvd(j);
        let tx = ((p.x - cu) / step + f64::from(tile) / 2.0).round() as i64;
        let ty = ((p.y - cv) / step + f64::from(tile) / 2.0).round() as i64;
        for (dx, dy) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
            let (x, y) = (tx + dx, ty + dy);
            if x >= 0 && y >= 0 && (x as u32) < tile && (y as u32) < tile {
                img.put_pixel(ox + x as u32, oy + y as u32, image::Rgb(colours[digit]));
            }
        }
    }
}
