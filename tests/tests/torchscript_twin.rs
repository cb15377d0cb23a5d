//! The Python FKINE twin, exported as TorchScript and run through libtorch (tch), agrees with
//! the Rust FKINE: the same path the trained cascade will take into the service.

use kinehand_hand::prelude::*;
use kinehand_hand::sample::random_params;
use kinehand_tests::{python, workspace_root};
use rand::SeedableRng;
use std::process::Command;

#[test]
fn the_exported_python_twin_matches_rust_fkine_through_libtorch() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("fkine.pt");
    let status = Command::new(python())
        .args(["-m", "kinehand_training.export_fkine", "--out"])
        .arg(&path)
        .current_dir(workspace_root().join("training"))
        .status()
        .expect("run the project's python (scripts/setup.sh makes .venv)");
    assert!(status.success(), "export failed");

    let module = tch::CModule::load(&path).expect("load the TorchScript twin");
    let model = HandModel::default();
    let mut rng = rand::rngs::StdRng::seed_from_u64(99);
    let hands: Vec<HandParams> = (0..64)
        .map(|_| random_params(&mut rng, &JointLimits::default(), 0.0))
        .collect();
    let flat: Vec<f32> = hands.iter().flat_map(|p| p.0.map(|v| v as f32)).collect();
    let input = tch::Tensor::from_slice(&flat).reshape([64, 61]);
    let output = module.forward_ts(&[input]).expect("forward");
    assert_eq!(output.size(), vec![64, 21, 3]);
    let values: Vec<f32> = Vec::<f32>::try_from(output.flatten(0, -1)).unwrap();
    let mut worst: f64 = 0.0;
    for (b, p) in hands.iter().enumerate() {
        // Compare against Rust on the same f32-rounded parameters.
        let mut q = *p;
        for (k, v) in q.0.iter_mut().enumerate() {
            *v = f64::from(flat[b * 61 + k]);
        }
        for (j, v) in model.fkine(&q).iter().enumerate() {
            for c in 0..3 {
                worst = worst.max((f64::from(values[b * 63 + 3 * j + c]) - v[c]).abs());
            }
        }
    }
    // float32 arithmetic over a ~200 mm chain.
    assert!(worst < 0.01, "worst deviation {worst} mm");
}
