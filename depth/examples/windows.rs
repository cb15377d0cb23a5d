//! Samples the cascade's windows many times from a synthetic source (for profilers:
//! `valgrind --tool=callgrind` counts instructions whatever else the machine is doing).
//!
//!     cargo run --release -p kinehand-depth --example windows -- [ITERATIONS]

use kinehand_depth::window::{sample_window, SourcePlanes, WindowPose, WindowShape, HALF_PX};

fn main() {
    let n: usize = std::env::args()
        .nth(1)
        .and_then(|a| a.parse().ok())
        .unwrap_or(2000);
    // A disc of depth on background, like a hand in the middle of the crop.
    let src: Vec<f32> = (0..HALF_PX * HALF_PX)
        .map(|k| {
            let (x, y) = ((k % HALF_PX) as f32 - 44.0, (k / HALF_PX) as f32 - 44.0);
            if x * x + y * y < 900.0 {
                0.01 * x
            } else {
                1.0
            }
        })
        .collect();
    let mut planes = SourcePlanes::default();
    let pose = WindowPose {
        t_mm: [12.0, -20.0, 8.0],
        alpha_rad: 0.7,
        scale: 1.05,
    };
    let shape = WindowShape {
        px: 64,
        patch: 1,
        half_mm: 150.0,
        window_mm: (128.0 * 300.0 / 176.0) as f32,
    };
    let mut out = vec![0f32; 64 * 64];
    let start = std::time::Instant::now();
    let mut sum = 0.0f64;
    for _ in 0..n {
        planes.fill(&src, HALF_PX);
        sample_window(&planes, &pose, &shape, &mut out);
        sum += f64::from(out[32 * 64 + 32]);
    }
    let dt = start.elapsed().as_secs_f64() / n as f64;
    println!(
        "{n} runs, {:.1} µs per plane fill + 64-px window (checksum {sum:.3})",
        dt * 1e6
    );
}
