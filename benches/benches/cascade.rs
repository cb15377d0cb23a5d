//! The exported cascade through the estimator (tch + Rust FKINE + back-transform), per batch
//! size, on the real NYU frame 1's crop: the inference cost the service pays per frame.
//!
//! Uses `models/default` (or `$KINEHAND_MODEL`); with one libtorch thread unless
//! `KINEHAND_TORCH_THREADS` says otherwise.

use criterion::{black_box, criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use kinehand_data::localize::{LocalizeConfig, Localizer};
use kinehand_data::preprocess::{Crop, CubeConfig, Preprocessor};
use kinehand_data::readers::open_dataset;
use kinehand_data::shared_data_dir;
use kinehand_estimator::{Estimate, Estimator, EstimatorOptions};
use kinehand_hand::joint_map::DatasetFormat;
use std::path::PathBuf;

fn cascade(c: &mut Criterion) {
    let threads = std::env::var("KINEHAND_TORCH_THREADS")
        .ok()
        .and_then(|t| t.parse().ok())
        .unwrap_or(1);
    tch::set_num_threads(threads);
    let dir = std::env::var_os("KINEHAND_MODEL")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../models/default"));
    let mut est = Estimator::load(&dir, EstimatorOptions::default()).unwrap_or_else(|e| {
        panic!("{e} (train it with scripts/train_default.sh or set KINEHAND_MODEL)")
    });
    let reader = open_dataset(DatasetFormat::Nyu, &shared_data_dir().join("nyu"))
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
    }
    g.finish();
}

criterion_group!(benches, cascade);
criterion_main!(benches);
