//! FKINE per hand (single and batched), FKINE with its Jacobian, and IK per frame.
//! Numbers with the machine they ran on are in docs/PERFORMANCE.md.

use criterion::{black_box, criterion_group, criterion_main, BatchSize, Criterion, Throughput};
use kinehand_benches::hands;
use kinehand_hand::fkine::Jacobian;
use kinehand_hand::ik::Workspace;
use kinehand_hand::prelude::*;
use nalgebra::Vector3;

fn fkine(c: &mut Criterion) {
    let model = HandModel::default();
    let hs = hands(256);
    let mut out = [Vector3::zeros(); 21];
    let mut g = c.benchmark_group("fkine");
    g.throughput(Throughput::Elements(1));
    g.bench_function("single hand", |b| {
        let mut i = 0;
        b.iter(|| {
            model.fkine_into(black_box(&hs[i % hs.len()].0), &mut out);
            i += 1;
            black_box(&out);
        })
    });
    for batch in [32usize, 256] {
        let flat: Vec<f64> = hs[..batch].iter().flat_map(|p| p.0).collect();
        let mut joints = vec![0.0; batch * 63];
        g.throughput(Throughput::Elements(batch as u64));
        g.bench_function(format!("batch of {batch}"), |b| {
            b.iter(|| model.fkine_batch(black_box(&flat), &mut joints).unwrap())
        });
        let flat32: Vec<f32> = flat.iter().map(|&v| v as f32).collect();
        let mut joints32 = vec![0.0f32; batch * 63];
        g.bench_function(format!("batch of {batch}, f32"), |b| {
            b.iter(|| {
                model
                    .fkine_batch_f32(black_box(&flat32), &mut joints32)
                    .unwrap()
            })
        });
    }
    g.throughput(Throughput::Elements(1));
    let mut jac = Jacobian::zeros();
    g.bench_function("single hand with Jacobian", |b| {
        let mut i = 0;
        b.iter(|| {
            model.fkine_with_jacobian(black_box(&hs[i % hs.len()]), &mut out, &mut jac);
            i += 1;
        })
    });
    g.finish();
}

fn ik(c: &mut Criterion) {
    let model = HandModel::default();
    let hs = hands(64);
    let mut g = c.benchmark_group("ik per frame");
    for format in [DatasetFormat::Hands17, DatasetFormat::Nyu] {
        let map = format.joint_map();
        let fitter = Fitter::new(&model, &map, IkConfig::default());
        // NYU-like targets: the model's own points through the NYU map (W for the wrist pair).
        let targets: Vec<Vec<Vector3<f64>>> = hs
            .iter()
            .map(|p| {
                let j = model.fkine(p);
                let mut t = Vec::new();
                map.model_points_into(&j, &mut t);
                t
            })
            .collect();
        let mut ws = Workspace::default();
        g.bench_function(format!("{} map, shape known", format.name()), |b| {
            let mut i = 0;
            b.iter_batched(
                || {
                    i += 1;
                    i % hs.len()
                },
                |k| {
                    fitter
                        .fit_pose(&hs[k].shape(), &targets[k], None, &mut ws)
                        .unwrap()
                },
                BatchSize::SmallInput,
            )
        });
    }
    g.finish();
}

criterion_group!(benches, fkine, ik);
criterion_main!(benches);
