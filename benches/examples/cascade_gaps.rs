//! The batch-1 pre-processing and cascade called with idle gaps between calls, as at camera
//! rates: how much slower a call is after the worker slept, or spun, for the gap than back to
//! back, and with the cache warmer (`Estimator::cache_warmer`, the service's `warm-caches`)
//! re-running the weights on another thread when the "frame" arrives.
//!
//!     cargo run --release -p kinehand-benches --example cascade_gaps -- [GAP_MS] [CALLS]
//!
//! `MODES=back-to-back,sleep,spin,sleep+warm` (the default) picks the modes; `KINEHAND_MODEL`
//! the model (default `models/default`). Prints p50 and p99 per mode.

use kinehand_data::readers::open_dataset;
use kinehand_data::require_data;
use kinehand_depth::localize::{LocalizeConfig, Localizer};
use kinehand_depth::preprocess::{Crop, CubeConfig, Preprocessor};
use kinehand_estimator::{Estimate, Estimator, EstimatorOptions};
use kinehand_hand::joint_map::DatasetFormat;
use std::path::PathBuf;
use std::time::{Duration, Instant};

fn main() {
    let mut args = std::env::args().skip(1);
    let gap_ms: f64 = args.next().and_then(|a| a.parse().ok()).unwrap_or(33.0);
    let calls: usize = args.next().and_then(|a| a.parse().ok()).unwrap_or(150);
    tch::set_num_threads(1);
    let dir = std::env::var_os("KINEHAND_MODEL")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../models/default"));
    let mut est = Estimator::load(&dir, EstimatorOptions::default()).expect("model");
    let reader = open_dataset(DatasetFormat::Nyu, &require_data("nyu")).expect("nyu");
    let frame = reader.frame(0).unwrap().frame;
    let com = Localizer::new(LocalizeConfig::default())
        .automatic(&frame)
        .unwrap();
    let mut crop = Crop::new(CubeConfig::default());
    let mut pre = Preprocessor::new(CubeConfig::default());
    pre.run(&frame, &com, &mut crop).unwrap();
    let frames = vec![crop.geometry; 1];
    let mut out = vec![Estimate::default(); 1];
    let gap = Duration::from_secs_f64(gap_ms / 1e3);
    // A second thread that warms the caches with the same module when a frame "arrives".
    let warmer = est.cache_warmer().expect("warmer");
    let (go, wait) = std::sync::mpsc::channel::<()>();
    std::thread::spawn(move || {
        tch::set_num_threads(1);
        while wait.recv().is_ok() {
            warmer.warm().expect("warm");
        }
    });
    let modes: Vec<String> = std::env::var("MODES")
        .unwrap_or("back-to-back,sleep,spin,sleep+warm".into())
        .split(',')
        .map(String::from)
        .collect();
    for mode in modes.iter().map(String::as_str) {
        let mut cascade = Vec::new();
        let mut prep = Vec::new();
        for _ in 0..calls {
            match mode {
                "sleep" => std::thread::sleep(gap),
                "sleep+warm" => {
                    std::thread::sleep(gap);
                    go.send(()).unwrap();
                }
                "spin" => {
                    let t = Instant::now();
                    while t.elapsed() < gap {
                        if std::env::var_os("PAUSE").is_some() {
                            std::hint::spin_loop();
                        }
                    }
                }
                _ => {}
            }
            let t0 = Instant::now();
            pre.run(&frame, &com, &mut crop).unwrap();
            let t1 = Instant::now();
            est.estimate(&crop.image, &frames, &mut out).unwrap();
            prep.push(t1.duration_since(t0).as_secs_f64() * 1e3);
            cascade.push(t1.elapsed().as_secs_f64() * 1e3);
        }
        let q = |v: &mut Vec<f64>, p: f64| {
            v.sort_by(f64::total_cmp);
            v[((v.len() - 1) as f64 * p) as usize]
        };
        println!(
            "{mode:>13} (gap {gap_ms} ms): preprocess p50 {:.3} p99 {:.3} ms; cascade p50 {:.3} p99 {:.3} ms",
            q(&mut prep, 0.5),
            q(&mut prep, 0.99),
            q(&mut cascade, 0.5),
            q(&mut cascade, 0.99)
        );
    }
}
