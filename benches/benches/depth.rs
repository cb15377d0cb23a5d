//! Localization and pre-processing of a real 640×480 NYU frame (test frame 1).

use criterion::{black_box, criterion_group, criterion_main, Criterion};
use kinehand_data::localize::{LocalizeConfig, Localizer};
use kinehand_data::preprocess::{Crop, CubeConfig, Preprocessor};
use kinehand_data::readers::open_dataset;
use kinehand_data::shared_data_dir;
use kinehand_hand::joint_map::DatasetFormat;

fn depth(c: &mut Criterion) {
    let reader = open_dataset(DatasetFormat::Nyu, &shared_data_dir().join("nyu"))
        .expect("the shared NYU frame (set KINEHAND_DATA)");
    let sample = reader.frame(0).unwrap();
    let frame = sample.frame;
    let mut localizer = Localizer::new(LocalizeConfig::default());
    let com = localizer.automatic(&frame).unwrap();
    let mut pre = Preprocessor::new(CubeConfig::default());
    let mut crop = Crop::new(CubeConfig::default());
    let mut g = c.benchmark_group("nyu 640x480");
    g.bench_function("automatic localization", |b| {
        b.iter(|| localizer.automatic(black_box(&frame)).unwrap())
    });
    g.bench_function("localization from labels", |b| {
        b.iter(|| {
            localizer
                .centre_from_joints(black_box(&frame), &sample.points)
                .unwrap()
        })
    });
    g.bench_function("pre-processing to 176x176", |b| {
        b.iter(|| pre.run(black_box(&frame), &com, &mut crop).unwrap())
    });
    g.finish();
}

criterion_group!(benches, depth);
criterion_main!(benches);
