//! Pictures for people: depth frames and crops as grey images with a skeleton drawn over them
//! (used by `kinehand view`, later by the demo's snapshots).

use image::{Rgb, RgbImage};
use kinehand_depth::depth::DepthFrame;
use kinehand_depth::preprocess::Crop;
use nalgebra::Vector2;

/// The skeleton's bones as (parent, child) indices into 21 HANDS 2017 joints.
pub use kinehand_hand::joints::BONES as SKELETON_BONES;

/// A depth frame as grey levels: near is bright, far dark, no measurement black. The range
/// is the frame's own (the 1st to 99th percentile of valid depths), or `range_mm`.
pub fn depth_picture(frame: &DepthFrame, range_mm: Option<(f64, f64)>) -> RgbImage {
    let (w, h) = (frame.width() as u32, frame.height() as u32);
    let (lo, hi) = range_mm.unwrap_or_else(|| {
        let mut d: Vec<u16> = frame.pixels.iter().copied().filter(|&p| p != 0).collect();
        if d.is_empty() {
            return (0.0, 1.0);
        }
        d.sort_unstable();
        let at = |q: f64| f64::from(d[((d.len() - 1) as f64 * q) as usize]) * frame.depth_unit_mm;
        (at(0.01), at(0.99).max(at(0.01) + 1.0))
    });
    RgbImage::from_fn(w, h, |u, v| match frame.depth_mm(u as usize, v as usize) {
        None => Rgb([0, 0, 0]),
        Some(d) => {
            let t = ((hi - d) / (hi - lo)).clamp(0.0, 1.0);
            let g = (40.0 + 215.0 * t) as u8;
            Rgb([g, g, g])
        }
    })
}

/// A normalized crop ([−1, 1], background +1) as grey levels, `scale` screen pixels per cell.
pub fn crop_picture(crop: &Crop, scale: u32) -> RgbImage {
    let n = crop.geometry.cube.size_px as u32;
    RgbImage::from_fn(n * scale, n * scale, |x, y| {
        let v = crop.image[(y / scale * n + x / scale) as usize];
        if v >= 1.0 {
            Rgb([0, 0, 0])
        } else {
            let g = (40.0 + 215.0 * (1.0 - (f64::from(v) + 1.0) / 2.0)) as u8;
            Rgb([g, g, g])
        }
    })
}

/// Per-digit colours (wrist, thumb, index, middle, ring, pinky).
const COLOURS: [[u8; 3]; 6] = [
    [255, 255, 255],
    [255, 80, 80],
    [255, 200, 40],
    [80, 220, 80],
    [60, 160, 255],
    [200, 90, 255],
];

fn colour_of_joint(j: usize) -> Rgb<u8> {
    let c = match j {
        0 => 0,
        1..=5 => j,
        _ => 1 + (j - 6) / 3,
    };
    Rgb(COLOURS[c])
}

/// Draw a 21-joint skeleton at image positions `points` (pixels).
pub fn draw_skeleton(img: &mut RgbImage, points: &[Vector2<f64>; 21]) {
    for &(a, b) in SKELETON_BONES.iter() {
        draw_line(img, &points[a], &points[b], colour_of_joint(b));
    }
    for (j, p) in points.iter().enumerate() {
        draw_dot(img, p, 2, colour_of_joint(j));
    }
}

/// Draw labelled points that are not a 21-joint skeleton (e.g. NYU's 14), as crosses.
pub fn draw_points(img: &mut RgbImage, points: &[Vector2<f64>], colour: Rgb<u8>) {
    for p in points {
        for d in -3i64..=3 {
            put(img, p.x as i64 + d, p.y as i64, colour);
            put(img, p.x as i64, p.y as i64 + d, colour);
        }
    }
}

fn put(img: &mut RgbImage, x: i64, y: i64, c: Rgb<u8>) {
    if x >= 0 && y >= 0 && (x as u32) < img.width() && (y as u32) < img.height() {
        img.put_pixel(x as u32, y as u32, c);
    }
}

fn draw_dot(img: &mut RgbImage, p: &Vector2<f64>, r: i64, c: Rgb<u8>) {
    for dy in -r..=r {
        for dx in -r..=r {
            if dx * dx + dy * dy <= r * r {
                put(img, p.x.round() as i64 + dx, p.y.round() as i64 + dy, c);
            }
        }
    }
}

fn draw_line(img: &mut RgbImage, a: &Vector2<f64>, b: &Vector2<f64>, c: Rgb<u8>) {
    let steps = (b - a).norm().ceil().max(1.0) as usize;
    if !(a.iter().chain(b.iter()).all(|v| v.is_finite())) || steps > 100_000 {
        return;
    }
    for s in 0..=steps {
        let p = a + (b - a) * (s as f64 / steps as f64);
        put(img, p.x.round() as i64, p.y.round() as i64, c);
    }
}

/// The estimated joints (camera mm) as a skeleton with the labels as white crosses; without
/// an estimate, the labels as [`draw_labels`] draws them (`kinehand view` and the demo's
/// snapshots).
pub fn draw_estimate(
    img: &mut image::RgbImage,
    format: kinehand_hand::joint_map::DatasetFormat,
    points: &[nalgebra::Vector3<f64>],
    estimate: Option<&kinehand_hand::fkine::Joints>,
    to_px: impl Fn(&nalgebra::Vector3<f64>) -> Vector2<f64>,
) {
    match estimate {
        Some(joints) => {
            draw_skeleton(img, &joints.map(|j| to_px(&j)));
            let px: Vec<Vector2<f64>> = points.iter().map(&to_px).collect();
            draw_points(img, &px, Rgb([255, 255, 255]));
        }
        None => draw_labels(img, format, points, to_px),
    }
}

/// Labels as a skeleton where the dataset has all 21 joints, else as crosses.
pub fn draw_labels(
    img: &mut image::RgbImage,
    format: kinehand_hand::joint_map::DatasetFormat,
    points: &[nalgebra::Vector3<f64>],
    to_px: impl Fn(&nalgebra::Vector3<f64>) -> Vector2<f64>,
) {
    let map = format.joint_map();
    if map.entries.len() == 21 {
        let mut joints = [Vector2::zeros(); 21];
        for e in &map.entries {
            let (j, _) = e.model[0];
            joints[j.index()] = to_px(&points[e.dataset[0].0]);
        }
        draw_skeleton(img, &joints);
    } else {
        let px: Vec<Vector2<f64>> = points.iter().map(&to_px).collect();
        draw_points(img, &px, Rgb([255, 60, 60]));
    }
}
