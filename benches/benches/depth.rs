//! Localization and pre-processing of a real 640×480 NYU frame (test frame 1).

use criterion::{black_box, criterion_group, criterion_main, Criterion};
use kinehand_data::readers::open_dataset;
use kinehand_data::require_data;
use kinehand_depth::localize::{LocalizeConfig, Localizer};
use kinehand_depth::preprocess::{Crop, CubeConfig, Preprocessor};
use kinehand_hand::joint_map::DatasetFormat;

fn depth(c: &mut Criterion) {
    let reader = open_dataset(DatasetFormat::Nyu, &require_data("nyu"))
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
    // The service's periodic search for another hand: the labelled hand's connected pixels
    // (its arm and the body) left out, the nearest object of the rest.
    let hand = &sample.points[..];
    g.bench_function("search beside the labelled hand", |b| {
        b.iter(|| localizer.automatic_beside(black_box(&frame), &[hand], 15.0))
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

/// What the service does with a tracked frame of `kinehand bench`'s camera: a synthetic hand
/// (640×480, HANDS 2017 camera, sensor noise, no background) located from the previous
/// frame's pose (here its own joints, as a track one frame old is close to them), then
/// pre-processed.
fn tracked(c: &mut Criterion) {
    use kinehand_data::readers::intrinsics_of;
    use kinehand_depth::DepthFrame;
    use kinehand_synth::{
        FrameSampler, NoiseOptions, RenderOptions, Renderer, SamplerConfig, SensorNoise, SynthRng,
    };
    let k = intrinsics_of(DatasetFormat::Hands17);
    let mut config = SamplerConfig::new(k);
    config.distance_mm = (450.0, 450.0);
    config.view_weights = [0.5, 0.5, 0.0];
    let sampler = FrameSampler::new(config).unwrap();
    let hand = sampler.sample(2, 0, 0, 3);
    let joints = sampler.model().fkine(&hand.params);
    let mut renderer = Renderer::new(k, RenderOptions::default()).unwrap();
    renderer
        .render_with_arm(&joints, &hand.params.shape(), &hand.arm)
        .unwrap();
    let mut frame = DepthFrame::empty(k, 1.0);
    SensorNoise::new(NoiseOptions::default()).unwrap().apply(
        renderer.image(),
        &mut SynthRng::seed_from_u64(7),
        &mut frame,
    );
    let mut localizer = Localizer::new(LocalizeConfig::default());
    let mut pre = Preprocessor::new(CubeConfig::default());
    let mut crop = Crop::new(CubeConfig::default());
    let mut g = c.benchmark_group("synthetic hand 640x480, tracked");
    g.bench_function("localization from the last pose", |b| {
        b.iter(|| {
            localizer
                .centre_from_joints(black_box(&frame), &joints)
                .unwrap()
        })
    });
    let com = localizer.centre_from_joints(&frame, &joints).unwrap();
    g.bench_function("pre-processing to 176x176", |b| {
        b.iter(|| pre.run(black_box(&frame), &com, &mut crop).unwrap())
    });
    g.finish();
}

criterion_group!(benches, depth, tracked);
criterion_main!(benches);
