//! `kinehand hand-demo`: the hand-model demo (the main job before the live service demo).
//! Random hands go through FKINE and back through IK, once with the true shape known and once
//! with the shape fitted per frame from the 21 joints; it prints residuals, recovery errors
//! and timings.

use anyhow::Result;
use clap::Args;
use kinehand_hand::ik::Workspace;
use kinehand_hand::prelude::*;
use kinehand_hand::sample::random_params;
use nalgebra::Vector3;
use rand::SeedableRng;
use std::hint::black_box;
use std::time::Instant;

#[derive(Args)]
pub struct HandDemoArgs {
    /// Number of random hands.
    #[arg(long, default_value_t = 1000)]
    hands: usize,
    #[arg(long, default_value_t = 1)]
    seed: u64,
}

pub fn run(args: HandDemoArgs) -> Result<()> {
    anyhow::ensure!(args.hands > 0, "--hands must be at least 1");
    let model = HandModel::default();
    let limits = JointLimits::default();
    let map = DatasetFormat::Hands17.joint_map();
    let fitter = Fitter::new(&model, &map, IkConfig::default());
    let mut rng = rand::rngs::StdRng::seed_from_u64(args.seed);
    let truth: Vec<HandParams> = (0..args.hands)
        .map(|_| random_params(&mut rng, &limits, 0.02))
        .collect();

    // FKINE: single hands and one batch.
    let reps = (200_000 / args.hands).max(1);
    let mut out = [Vector3::zeros(); 21];
    let t0 = Instant::now();
    for _ in 0..reps {
        for p in &truth {
            model.fkine_into(black_box(&p.0), &mut out);
            black_box(&out);
        }
    }
    let fk_ns = t0.elapsed().as_nanos() as f64 / (reps * args.hands) as f64;
    let flat: Vec<f64> = truth.iter().flat_map(|p| p.0).collect();
    let mut joints_flat = vec![0.0; args.hands * 63];
    let t0 = Instant::now();
    for _ in 0..reps {
        model.fkine_batch(black_box(&flat), &mut joints_flat)?;
    }
    let fk_batch_ns = t0.elapsed().as_nanos() as f64 / (reps * args.hands) as f64;

    let targets: Vec<Vec<Vector3<f64>>> = truth
        .iter()
        .map(|p| {
            let mut t = Vec::new();
            map.targets_into(&model.fkine(p), &mut t);
            t
        })
        .collect();

    // IK with the true shape: pose only.
    let mut ws = Workspace::default();
    let t0 = Instant::now();
    let fits: Vec<HandParams> = truth
        .iter()
        .zip(&targets)
        .map(|(p, t)| fitter.fit_pose(&p.shape(), t, None, &mut ws))
        .collect::<kinehand_hand::error::Result<_>>()?;
    let ik_ms = t0.elapsed().as_secs_f64() * 1e3 / args.hands as f64;
    let (res_known, worst_known) = residual_stats(&model, &fits, &targets);
    let angle_err_deg = fits
        .iter()
        .zip(&truth)
        .map(|(f, t)| {
            f.angles()
                .iter()
                .zip(t.angles())
                .map(|(a, b)| (a - b).abs())
                .sum::<f64>()
                / 25.0
        })
        .sum::<f64>()
        .to_degrees()
        / args.hands as f64;

    // IK with the shape unknown: a shape per frame from the 21 joints.
    let flat_targets: Vec<Vector3<f64>> = targets.iter().flatten().copied().collect();
    let t0 = Instant::now();
    let per_frame = fitter.fit_frames(&flat_targets, &ShapeMode::PerFrame)?;
    let ik_shape_ms = t0.elapsed().as_secs_f64() * 1e3 / args.hands as f64;
    let res_shape =
        per_frame.residuals_mm.iter().sum::<f64>() / per_frame.residuals_mm.len() as f64;
    let worst_shape = per_frame.residuals_mm.iter().cloned().fold(0.0, f64::max);
    let bone_err = per_frame
        .params
        .iter()
        .zip(&truth)
        .map(|(f, t)| {
            f.shape()
                .bones()
                .iter()
                .zip(t.shape().bones())
                .map(|(a, b)| (a - b).abs())
                .sum::<f64>()
                / 15.0
        })
        .sum::<f64>()
        / args.hands as f64;

    println!(
        "kinehand hand-model demo: {} random hands (seed {}), angles inside the limits",
        args.hands, args.seed
    );
    println!("{:<34} {:>14} {:>14} {:>14}", "", "mean", "worst", "time");
    println!(
        "{:<34} {:>14} {:>14} {:>11.0} ns",
        "FKINE, one hand per call", "", "", fk_ns
    );
    println!(
        "{:<34} {:>14} {:>14} {:>11.0} ns",
        "FKINE, batched, per hand", "", "", fk_batch_ns
    );
    println!(
        "{:<34} {:>11.4} mm {:>11.4} mm {:>11.3} ms",
        "IK, shape known: joint residual", res_known, worst_known, ik_ms
    );
    println!(
        "{:<34} {:>10.4} deg {:>14} {:>14}",
        "IK, shape known: angle error", angle_err_deg, "", ""
    );
    println!(
        "{:<34} {:>11.4} mm {:>11.4} mm {:>11.3} ms",
        "IK, shape per frame: residual", res_shape, worst_shape, ik_shape_ms
    );
    println!(
        "{:<34} {:>11.4} mm {:>14} {:>14}",
        "IK, shape per frame: bone error", bone_err, "", ""
    );
    println!(
        "demo: {} hands, IK residual {:.4} mm (shape known), {:.4} mm (shape per frame), FKINE {:.0} ns/hand",
        args.hands, res_known, res_shape, fk_ns
    );
    Ok(())
}

fn residual_stats(
    model: &HandModel,
    fits: &[HandParams],
    targets: &[Vec<Vector3<f64>>],
) -> (f64, f64) {
    let mut sum = 0.0;
    let mut worst: f64 = 0.0;
    for (f, t) in fits.iter().zip(targets) {
        let j = model.fkine(f);
        let r = j.iter().zip(t).map(|(a, b)| (a - b).norm()).sum::<f64>() / 21.0;
        sum += r;
        worst = worst.max(r);
    }
    (sum / fits.len() as f64, worst)
}
