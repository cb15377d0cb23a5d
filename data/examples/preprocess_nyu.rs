//! Pre-process the real NYU frame 1 many times (for profilers: `valgrind --tool=callgrind`
//! counts instructions whatever else the machine is doing).
//!
//!     cargo run --release -p kinehand-data --example preprocess_nyu -- [ITERATIONS]

use kinehand_data::readers::open_dataset;
use kinehand_data::require_data;
use kinehand_depth::localize::{LocalizeConfig, Localizer};
use kinehand_depth::preprocess::{Crop, CubeConfig, Preprocessor};
use kinehand_hand::joint_map::DatasetFormat;

fn main() {
    let n: usize = std::env::args()
        .nth(1)
        .and_then(|a| a.parse().ok())
        .unwrap_or(200);
    let reader = open_dataset(DatasetFormat::Nyu, &require_data("nyu"))
        .expect("the shared NYU frame (set KINEHAND_DATA)");
    let frame = reader.frame(0).expect("frame 1").frame;
    let com = Localizer::new(LocalizeConfig::default())
        .automatic(&frame)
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
    println!("{n} runs, {:.1} µs per run (checksum {sum:.3})", dt * 1e6);
}
