//! Prints the automatic localization's centre (exact, shortest round-trip decimals) of the
//! NYU frame and of synthetic hands with their arms: a change that must keep the centres
//! bit-identical shows here.
//!
//!     cargo run --release -p kinehand-benches --example localize_centres

use kinehand_data::readers::{intrinsics_of, open_dataset};
use kinehand_data::require_data;
use kinehand_depth::localize::{LocalizeConfig, Localizer};
use kinehand_depth::DepthFrame;
use kinehand_hand::joint_map::DatasetFormat;
use kinehand_synth::{
    FrameSampler, NoiseOptions, RenderOptions, Renderer, SamplerConfig, SensorNoise, SynthRng,
};

fn main() {
    let mut localizer = Localizer::new(LocalizeConfig::default());
    let reader = open_dataset(DatasetFormat::Nyu, &require_data("nyu"))
        .expect("the shared NYU frame (set KINEHAND_DATA)");
    let nyu = reader.frame(0).expect("NYU frame 1").frame;
    println!(
        "nyu frame 1: {:?}",
        localizer.automatic(&nyu).map(|c| c.data.0)
    );
    let k = intrinsics_of(DatasetFormat::Hands17);
    let sampler = FrameSampler::new(SamplerConfig::new(k)).expect("sampler");
    let mut renderer = Renderer::new(k, RenderOptions::default()).expect("renderer");
    let noise = SensorNoise::new(NoiseOptions::default()).expect("noise");
    for seed in 0..8u64 {
        let hand = sampler.sample(seed, 0, 0, 3);
        let joints = sampler.model().fkine(&hand.params);
        renderer
            .render_with_arm(&joints, &hand.params.shape(), &hand.arm)
            .expect("render");
        let mut frame = DepthFrame::empty(k, 1.0);
        noise.apply(
            renderer.image(),
            &mut SynthRng::seed_from_u64(seed),
            &mut frame,
        );
        println!(
            "synthetic {seed}: {:?}",
            localizer.automatic(&frame).map(|c| c.data.0)
        );
    }
}
