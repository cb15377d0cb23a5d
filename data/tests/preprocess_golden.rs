//! The pre-processed crop, bit for bit: FNV-1a hashes of the crops' `f32` bits for a set of
//! frames, recorded with the pre-processing before its speed-ups (the straightforward
//! per-pixel loop of round 1). A failing hash means the crop changed — the networks were
//! trained on crops made this way, so a change must be deliberate and measured, not a side
//! effect of making it faster.

use kinehand_data::require_data;
use kinehand_depth::preprocess::{Crop, CubeConfig, Preprocessor};
use kinehand_depth::{DepthFrame, Intrinsics};
use nalgebra::Vector3;

fn fnv1a(values: &[f32]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for v in values {
        for b in v.to_bits().to_le_bytes() {
            h ^= u64::from(b);
            h = h.wrapping_mul(0x0100_0000_01b3);
        }
    }
    h
}

/// A wall at `wall_mm` with a ball (radius 60 mm) at `ball` and an arm-like slab toward the
/// camera: every case of the pixel loop (in the cube, beside it, behind it, holes).
fn scene(k: Intrinsics, unit_mm: f64, ball: Vector3<f64>, wall_mm: f64) -> DepthFrame {
    let mut f = DepthFrame::empty(k, unit_mm);
    let (w, h) = (k.width as usize, k.height as usize);
    for v in 0..h {
        for u in 0..w {
            let ray = Vector3::new((u as f64 - k.cx) / k.fx, (v as f64 - k.cy) / k.fy, 1.0);
            // ball: |d·ray − ball| = 60
            let b = ray.dot(&ball);
            let disc = b * b - ray.norm_squared() * (ball.norm_squared() - 3600.0);
            let mut d = wall_mm;
            if disc >= 0.0 {
                d = d.min((b - disc.sqrt()) / ray.norm_squared());
            }
            // a slab below the ball, tilted toward the camera
            let y = ray.y * d;
            if y > ball.y + 40.0 && (ray.x * d - ball.x).abs() < 35.0 {
                d = d.min(ball.z - 0.4 * (y - ball.y));
            }
            // holes: every 37th pixel has no measurement
            let raw = if (u * 7 + v * 13) % 37 == 0 {
                0
            } else {
                (d / unit_mm).round().clamp(0.0, 65535.0) as u16
            };
            f.pixels[v * w + u] = raw;
        }
    }
    f
}

fn crop_hash(frame: &DepthFrame, com: Vector3<f64>) -> u64 {
    let mut pre = Preprocessor::new(CubeConfig::default());
    let mut crop = Crop::new(CubeConfig::default());
    pre.run(frame, &com, &mut crop).expect("pre-processing");
    // Not a trivial crop: the hand and its surroundings cover a good part of it.
    let measured = crop.image.iter().filter(|&&v| v < 1.0).count();
    assert!(measured > 1500, "only {measured} measured cells");
    // The same preprocessor again: reused buffers must not change the result.
    let first = fnv1a(&crop.image);
    pre.run(frame, &com, &mut crop).expect("pre-processing");
    assert_eq!(first, fnv1a(&crop.image), "a second run differs");
    first
}

#[test]
fn synthetic_scenes_give_the_recorded_crops() {
    let hands17 = Intrinsics {
        fx: 475.065948,
        fy: 475.065857,
        cx: 315.944855,
        cy: 245.287079,
        width: 640,
        height: 480,
    };
    let small = Intrinsics {
        fx: 120.0,
        fy: 120.0,
        cx: 80.0,
        cy: 60.0,
        width: 160,
        height: 120,
    };
    // (name, camera, scale, com_mm, wall_mm, golden hash)
    type Case = (&'static str, Intrinsics, f64, Vector3<f64>, f64, u64);
    let cases: [Case; 6] = [
        // on the axis, wall behind the cube's far side
        (
            "centred",
            hands17,
            1.0,
            Vector3::new(0.0, 0.0, 500.0),
            900.0,
            11709687509360529771,
        ),
        // off the axis: R_CAM turns the cube; wall inside the cube's depth reach
        (
            "off-axis",
            hands17,
            1.0,
            Vector3::new(-180.0, 120.0, 600.0),
            760.0,
            3417608956839859810,
        ),
        // close: several camera pixels per cell (pixel stride > 1)
        (
            "close",
            hands17,
            1.0,
            Vector3::new(30.0, -20.0, 220.0),
            420.0,
            18042171842999378962,
        ),
        // far: a camera pixel covers several cells (splatting)
        (
            "far, coarse sensor",
            small,
            1.0,
            Vector3::new(40.0, 10.0, 1500.0),
            1700.0,
            8756817639127887177,
        ),
        // sub-millimetre depth units
        (
            "0.1 mm units",
            hands17,
            0.1,
            Vector3::new(60.0, 50.0, 450.0),
            700.0,
            16288982064186306097,
        ),
        // a wall right at the ball: the body-behind-the-hand case
        (
            "wall at the hand",
            hands17,
            1.0,
            Vector3::new(-40.0, 30.0, 650.0),
            700.0,
            6090472919698470065,
        ),
    ];
    let mut report = Vec::new();
    for (name, k, unit, ball, wall, _) in &cases {
        let frame = scene(*k, *unit, *ball, *wall);
        report.push((name, crop_hash(&frame, *ball)));
    }
    let want: Vec<(&&str, u64)> = cases.iter().map(|c| (&c.0, c.5)).collect();
    assert_eq!(
        report, want,
        "crop hashes (name, got) differ from the recorded ones"
    );
}

#[test]
fn nyu_frame_1_gives_the_recorded_crop() {
    let dir = require_data("nyu");
    let img = image::open(dir.join("depth_1_0000001.png"))
        .expect("the shared NYU frame (set KINEHAND_DATA)")
        .to_rgb8();
    let mut f = DepthFrame::empty(Intrinsics::NYU, 1.0);
    for (i, p) in img.pixels().enumerate() {
        f.pixels[i] = u16::from(p[1]) * 256 + u16::from(p[2]);
    }
    // The automatic centre of round 1 (data/tests/localize_nyu.rs finds it), fixed here so
    // that only the pre-processing is pinned.
    let com = Vector3::new(-77.0, 19.0, 742.0);
    assert_eq!(crop_hash(&f, com), 17052139081657434631);
}
