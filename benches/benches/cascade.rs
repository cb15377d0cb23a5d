//! The exported cascade through the estimator (tch + Rust FKINE + back-transform), per batch
//! size, on the real NYU frame 1's crop: the inference cost the service pays per frame.
//!
//! Uses `models/default` (or `$KINEHAND_MODEL`); with one libtorch thread unless
//! `KINEHAND_TORCH_THREADS` says otherwise.

use criterion::{black_box, criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use kinehand_data::readers::open_dataset;
use kinehand_data::require_data;
use kinehand_depth::localize::{LocalizeConfig, Localizer};
use kinehand_depth::preprocess::{Crop, CubeConfig, Preprocessor};
use kinehand_estimator::{Estimate, Estimator, EstimatorOptions};
use kinehand_hand::joint_map::DatasetFormat;
use std::path::PathBuf;

fn cascade(c: &mut Criterion) {
    let threads = std::env::var("KINEHAND_TORCH_THREADS")
        .ok()
        .and_then(|t| t.parse().ok())
        .unwrap_or(1);
    tch::set_num_threads(threads);
    match std::env::var("KINEHAND_JIT").as_deref() {
        Ok("no-opt") => tch::jit::set_graph_executor_optimize(false),
        Ok("legacy") => tch::jit::set_profiling_mode(false),
        _ => {}
    }
    let dir = std::env::var_os("KINEHAND_MODEL")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../models/default"));
    let mut est = Estimator::load(&dir, EstimatorOptions::default()).unwrap_or_else(|e| {
        panic!("{e} (train it with scripts/train_default.sh or set KINEHAND_MODEL)")
    });
    let reader = open_dataset(DatasetFormat::Nyu, &require_data("nyu"))
        .expect("the shared NYU frame (set KINEHAND_DATA)");
    let frame = reader.frame(0).unwrap().frame;
    let com = Localizer::new(LocalizeConfig::default())
        .automatic(&frame)
        .unwrap();
    let mut crop = Crop::new(CubeConfig::default());
    Preprocessor::new(CubeConfig::default())
        .run(&frame, &com, &mut crop)
        .unwrap();
    let mut g = c.benchmark_group(format!("cascade ({threads} torch thread(s))"));
    for batch in [1usize, 4, 8, 16, 32, 64] {
        let images: Vec<f32> = (0..batch)
            .flat_map(|_| crop.image.iter().copied())
            .collect();
        let frames = vec![crop.geometry; batch];
        let mut out = vec![Estimate::default(); batch];
        g.throughput(Throughput::Elements(batch as u64));
        g.bench_with_input(BenchmarkId::new("batch", batch), &batch, |b, _| {
            b.iter(|| est.estimate(black_box(&images), &frames, &mut out).unwrap())
        });
        // Where the time goes: the median of each part over 200 calls.
        let mut parts: Vec<Vec<u64>> = vec![Vec::new(); 7];
        for _ in 0..200 {
            est.estimate(&images, &frames, &mut out).unwrap();
            let t = est.last_times();
            let v = [
                t.pool_ns,
                t.windows_ns,
                t.module_ns[0],
                t.module_ns[1],
                t.module_ns[2],
                t.module_ns[3],
                t.post_ns,
            ];
            for (p, x) in parts.iter_mut().zip(v) {
                p.push(x);
            }
        }
        let median = |p: &mut Vec<u64>| {
            p.sort_unstable();
            p[p.len() / 2] as f64 * 1e-3
        };
        let m: Vec<f64> = parts.iter_mut().map(median).collect();
        eprintln!(
            "  batch {batch}: median µs per call: pool {:.1}, windows {:.1}, box {:.1}, rot {:.1}, scale {:.1}, param {:.1}, post {:.1}",
            m[0], m[1], m[2], m[3], m[4], m[5], m[6]
        );
    }
    g.finish();
}

/// The estimator's own per-frame steps around the networks: pooling the crop, splitting a
/// source into the sampling planes, sampling a window.
fn steps(c: &mut Criterion) {
    use kinehand_depth::window::{
        pool_depth2, sample_window, SourcePlanes, WindowPose, WindowShape, HALF_PX, INPUT_PX,
        QUARTER_PX,
    };
    let reader = open_dataset(DatasetFormat::Nyu, &require_data("nyu"))
        .expect("the shared NYU frame (set KINEHAND_DATA)");
    let frame = reader.frame(0).unwrap().frame;
    let com = Localizer::new(LocalizeConfig::default())
        .automatic(&frame)
        .unwrap();
    let mut crop = Crop::new(CubeConfig::default());
    Preprocessor::new(CubeConfig::default())
        .run(&frame, &com, &mut crop)
        .unwrap();
    let mut half = vec![0f32; HALF_PX * HALF_PX];
    let mut quarter = vec![0f32; QUARTER_PX * QUARTER_PX];
    let mut g = c.benchmark_group("estimator steps (NYU frame 1 crop)");
    g.bench_function("pool 176 -> 88 -> 44", |b| {
        b.iter(|| {
            pool_depth2(black_box(&crop.image), INPUT_PX, &mut half);
            pool_depth2(&half, HALF_PX, &mut quarter);
        })
    });
    let mut planes = SourcePlanes::default();
    g.bench_function("sampling planes of the 88-pixel source", |b| {
        b.iter(|| planes.fill(black_box(&half), HALF_PX))
    });
    let pose = WindowPose {
        t_mm: [12.0, -20.0, 8.0],
        alpha_rad: 0.7,
        scale: 1.05,
    };
    for (px, patch) in [(64usize, 4usize), (32, 4), (64, 1)] {
        let shape = WindowShape {
            px,
            patch,
            half_mm: 150.0,
            window_mm: (128.0 * 300.0 / 176.0) as f32,
        };
        let mut out = vec![0f32; px * px];
        planes.fill(&half, HALF_PX);
        g.bench_function(format!("window {px} px, patches of {patch}"), |b| {
            b.iter(|| sample_window(&planes, black_box(&pose), &shape, &mut out))
        });
    }
    g.finish();
}

criterion_group!(benches, cascade, steps);
criterion_main!(benches);
