//! Pre-process the tracked synthetic frame of the `depth` bench many times (for profilers:
//! `valgrind --tool=callgrind` counts instructions whatever else the machine is doing). The
//! crop's hash shows whether a change kept it bit-identical.
//!
//!     cargo run --release -p kinehand-benches --example preprocess_tracked -- [ITERATIONS]

use kinehand_data::readers::intrinsics_of;
use kinehand_depth::localize::{LocalizeConfig, Localizer};
use kinehand_depth::preprocess::{Crop, CubeConfig, Preprocessor};
use kinehand_depth::DepthFrame;
use kinehand_hand::joint_map::DatasetFormat;
use kinehand_synth::{
    FrameSampler, NoiseOptions, RenderOptions, Renderer, SamplerConfig, SensorNoise, SynthRng,
};

fn main() {
    let n: usize = std::env::args()
        .nth(1)
        .and_then(|a| a.parse().ok())
        .unwrap_or(200);
    let k = intrinsics_of(DatasetFormat::Hands17);
    let mut config = SamplerConfig::new(k);
    config.distance_mm = (450.0, 450.0);
    config.view_weights = [0.5, 0.5, 0.0];
    let sampler = FrameSampler::new(config).expect("sampler");
    let hand = sampler.sample(2, 0, 0, 3);
    let joints = sampler.model().fkine(&hand.params);
    let mut renderer = Renderer::new(k, RenderOptions::default()).expect("renderer");
    renderer
        .render_with_arm(&joints, &hand.params.shape(), &hand.arm)
        .expect("render");
    let mut frame = DepthFrame::empty(k, 1.0);
    SensorNoise::new(NoiseOptions::default())
        .expect("noise")
        .apply(
            renderer.image(),
            &mut SynthRng::seed_from_u64(7),
            &mut frame,
        );
    let measured = frame.pixels.iter().filter(|&&p| p != 0).count();
    let mut localizer = Localizer::new(LocalizeConfig::default());
    let com = localizer
        .centre_from_joints(&frame, &joints)
        .expect("a hand");
    let mut pre = Preprocessor::new(CubeConfig::default());
    let mut crop = Crop::new(CubeConfig::default());
    let start = std::time::Instant::now();
    let mut sum = 0.0f64;
    for _ in 0..n {
        pre.run(&frame, &com, &mut crop).expect("pre-processing");
        sum += f64::from(crop.image[88 * 176 + 88]);
    }
    let dt = start.elapsed().as_secs_f64() / n as f64;
    // FNV-1a of every value's bits: the same crop gives the same hash.
    let hash = crop.image.iter().fold(0xcbf2_9ce4_8422_2325u64, |h, v| {
        (h ^ u64::from(v.to_bits())).wrapping_mul(0x100_0000_01b3)
    });
    println!(
        "{n} runs, {:.1} µs per run ({measured} measured pixels, centre {com:?}, checksum {sum:.3}, crop hash {hash:016x})",
        dt * 1e6
    );
}
