//! The estimator against the Python side: an untrained cascade exported the way training
//! exports one, run through tch, must give the joints the eager PyTorch model gives (FKINE
//! twin and back-transform in Python, FKINE and back-transform in Rust); and every way a model
//! folder can be wrong fails at load with its own error.

use kinehand_depth::preprocess::{CubeConfig, CubeFrame};
use kinehand_estimator::{
    Entry, Estimate, Estimator, EstimatorError, EstimatorOptions, Kind, INPUT_LEN,
};
use kinehand_hand::fkine::HandModel;
use nalgebra::Vector3;
use std::path::{Path, PathBuf};

fn export(dir: &Path, kind: &str, stages: &str) {
    kinehand_tests::export_test_model(dir, kind, stages);
}

fn export_with(dir: &Path, kind: &str, stages: &str, net: &str) {
    kinehand_tests::export_test_model_with(dir, kind, stages, net);
}

struct Reference {
    images: Vec<f32>,
    batch: usize,
    t: Vec<f64>,
    alpha: Vec<f64>,
    s: Vec<f64>,
    joints_cube: Vec<f64>,
}

fn reference(dir: &Path) -> Reference {
    let v: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("reference.json")).unwrap()).unwrap();
    let f = |k: &str| -> Vec<f64> {
        v[k].as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap())
            .collect()
    };
    Reference {
        images: f("images").into_iter().map(|x| x as f32).collect(),
        batch: v["batch"].as_u64().unwrap() as usize,
        t: f("t"),
        alpha: f("alpha"),
        s: f("s"),
        joints_cube: f("joints_cube"),
    }
}

fn frames(n: usize) -> Vec<CubeFrame> {
    (0..n)
        .map(|i| {
            CubeFrame::new(
                Vector3::new(-40.0 + 20.0 * i as f64, 30.0, 450.0 + 50.0 * i as f64),
                CubeConfig::default(),
            )
            .unwrap()
        })
        .collect()
}

fn run_against_python(kind: &str, stages: &str) {
    run_against_python_with(kind, stages, "pcnn");
}

fn run_against_python_with(kind: &str, stages: &str, net: &str) {
    let dir = tempfile::tempdir().unwrap();
    export_with(dir.path(), kind, stages, net);
    let r = reference(dir.path());
    let mut est = Estimator::load(dir.path(), EstimatorOptions::default()).unwrap();
    let frames = frames(r.batch);
    let mut out = vec![Estimate::default(); r.batch];
    est.estimate(&r.images, &frames, &mut out).unwrap();
    let model = HandModel::default();
    let mut worst: f64 = 0.0;
    for (b, e) in out.iter().enumerate() {
        assert!((e.t_mm.x - r.t[3 * b]).abs() < 1e-3, "t");
        assert!((e.t_mm.z - r.t[3 * b + 2]).abs() < 1e-3, "t");
        assert!((e.alpha_z_rad - r.alpha[b]).abs() < 1e-5, "alpha");
        assert!((e.scale - r.s[b]).abs() < 1e-5, "s");
        for (j, p) in e.joints_cube_mm.iter().enumerate() {
            assert!(p.iter().all(|v| v.is_finite()));
            for c in 0..3 {
                worst = worst.max((p[c] - r.joints_cube[b * 63 + 3 * j + c]).abs());
            }
        }
        // Camera joints are the cube joints through the frame's inverse.
        for (c, k) in e.joints_camera_mm.iter().zip(&e.joints_cube_mm) {
            assert!((frames[b].camera_to_cube(c) - k).norm() < 1e-9);
        }
        match est.manifest().variant.kind {
            Kind::Direct => assert!(e.params_camera.is_none()),
            _ => {
                // Λ in the camera frame reproduces the camera-frame joints through FKINE.
                let p = e.params_camera.unwrap();
                for (a, b) in model.fkine(&p).iter().zip(&e.joints_camera_mm) {
                    assert!((a - b).norm() < 1e-6, "{a} vs {b}");
                }
            }
        }
    }
    // float32 in libtorch vs float64 here over ~200 mm chains
    assert!(
        worst < 0.05,
        "{kind} {stages} {net}: worst joint deviation {worst} mm"
    );
}

#[test]
fn variable_hand_cascade_matches_the_eager_python_model() {
    run_against_python("variable", "box,rot,scale");
}

#[test]
fn the_basic_cnn_cascade_through_the_stage_entries_matches_the_eager_python_model() {
    run_against_python_with("variable", "box,rot,scale", "cnn");
}

#[test]
fn every_entry_gives_what_the_image_entry_gives() {
    // Exports carry every entry; the manifest picks one. The stage entries get windows this
    // crate samples (window.rs) and the pooled entry crops this crate pools: each must feed
    // the networks what the graph's own geometry (inside `forward`) computes.
    for net in ["pcnn", "cnn"] {
        let dir = tempfile::tempdir().unwrap();
        export_with(dir.path(), "variable", "box,rot,scale", net);
        let r = reference(dir.path());
        let frames = frames(r.batch);
        let path = dir.path().join("manifest.json");
        let text = std::fs::read_to_string(&path).unwrap();
        assert!(
            text.contains("\"entry\": \"stages\""),
            "the export names its entry"
        );
        let mut results = Vec::new();
        for (name, entry) in [
            ("stages", Entry::Stages),
            ("forward-pooled", Entry::ForwardPooled),
            ("forward", Entry::Forward),
        ] {
            let edited = text.replace("\"entry\": \"stages\"", &format!("\"entry\": \"{name}\""));
            std::fs::write(&path, edited).unwrap();
            let mut est = Estimator::load(dir.path(), EstimatorOptions::default()).unwrap();
            assert_eq!(est.manifest().entry, entry);
            let mut out = vec![Estimate::default(); r.batch];
            est.estimate(&r.images, &frames, &mut out).unwrap();
            results.push(out);
        }
        for other in &results[1..] {
            for (a, b) in results[0].iter().zip(other) {
                assert!((a.alpha_z_rad - b.alpha_z_rad).abs() < 1e-5, "{net}");
                assert!((a.scale - b.scale).abs() < 1e-5, "{net}");
                for (p, q) in a.joints_camera_mm.iter().zip(&b.joints_camera_mm) {
                    assert!((p - q).norm() < 1e-3, "{net}: {p} vs {q}");
                }
            }
        }
    }
}

#[test]
fn fixed_hand_without_cascade_matches_the_eager_python_model() {
    run_against_python("fixed", "none");
}

#[test]
fn direct_with_box_matches_the_eager_python_model() {
    run_against_python("direct", "box");
}

#[test]
fn broken_model_folders_fail_at_load_with_their_own_error() {
    let dir = tempfile::tempdir().unwrap();
    // Nothing there.
    let err = Estimator::load(dir.path().join("nope"), EstimatorOptions::default()).unwrap_err();
    assert!(matches!(err, EstimatorError::Missing { .. }), "{err}");
    assert!(err.to_string().contains("no model at"), "{err}");

    let good = dir.path().join("good");
    export(&good, "variable", "box,rot,scale");
    let manifest = std::fs::read_to_string(good.join("manifest.json")).unwrap();
    let copy = |name: &str, manifest: &str, module: Option<&[u8]>| -> PathBuf {
        let d = dir.path().join(name);
        std::fs::create_dir_all(&d).unwrap();
        std::fs::write(d.join("manifest.json"), manifest).unwrap();
        match module {
            Some(bytes) => std::fs::write(d.join("cascade.pt"), bytes).unwrap(),
            None => {
                std::fs::copy(good.join("cascade.pt"), d.join("cascade.pt")).unwrap();
            }
        }
        d
    };
    let load = |d: &Path| Estimator::load(d, EstimatorOptions::default()).unwrap_err();

    // A corrupt module.
    let err = load(&copy(
        "corrupt",
        &manifest,
        Some(b"not a torchscript archive"),
    ));
    assert!(matches!(err, EstimatorError::Load { .. }), "{err}");
    // The manifest but no module.
    let d = dir.path().join("no-module");
    std::fs::create_dir_all(&d).unwrap();
    std::fs::write(d.join("manifest.json"), &manifest).unwrap();
    assert!(matches!(load(&d), EstimatorError::Missing { .. }));
    // Not JSON.
    let err = load(&copy("garbage", "{ not json", None));
    assert!(matches!(err, EstimatorError::Manifest { .. }), "{err}");
    // Another Λ layout.
    let err = load(&copy(
        "layout",
        &manifest.replace("\"layout_version\": 1", "\"layout_version\": 2"),
        None,
    ));
    assert!(
        matches!(err, EstimatorError::Mismatch { what, .. } if what.starts_with("layout_version")),
        "{err}"
    );
    // Another pre-processing cube.
    let err = load(&copy(
        "cube",
        &manifest.replace("\"cube_edge_mm\": 300.0", "\"cube_edge_mm\": 250.0"),
        None,
    ));
    assert!(matches!(err, EstimatorError::Mismatch { .. }), "{err}");
    // The manifest says Direct (63 joints) but the module returns 61 values: the warm-up
    // catches it.
    let lie = manifest
        .replace("\"kind\": \"variable\"", "\"kind\": \"direct\"")
        .replace("\"outputs\": \"params\"", "\"outputs\": \"joints\"")
        .replace("\"output_size\": 61", "\"output_size\": 63");
    let err = load(&copy("lie", &lie, None));
    assert!(matches!(err, EstimatorError::BadOutput(_)), "{err}");
    assert!(err.to_string().contains("expected 8 × 63"), "{err}");
}

#[test]
fn a_batch_of_the_wrong_size_is_an_error_and_nan_pixels_are_background() {
    let dir = tempfile::tempdir().unwrap();
    export(dir.path(), "variable", "none");
    let mut est = Estimator::load(dir.path(), EstimatorOptions::default()).unwrap();
    let frames = frames(2);
    let mut out = vec![Estimate::default(); 2];
    let err = est
        .estimate(&vec![1.0; INPUT_LEN + 5], &frames, &mut out)
        .unwrap_err();
    assert!(matches!(err, EstimatorError::BatchShape { .. }), "{err}");
    let err = est
        .estimate(&vec![1.0; 2 * INPUT_LEN], &frames, &mut out[..1])
        .unwrap_err();
    assert!(matches!(err, EstimatorError::OutputSlots { .. }), "{err}");
    // NaN pixels count as "no measurement" in the cascade's sampling: the result is finite
    // and the same as for an all-background crop.
    est.estimate(&vec![f32::NAN; 2 * INPUT_LEN], &frames, &mut out)
        .unwrap();
    let nan = out[0].joints_camera_mm;
    est.estimate(&vec![1.0; 2 * INPUT_LEN], &frames, &mut out)
        .unwrap();
    for (a, b) in nan.iter().zip(&out[0].joints_camera_mm) {
        assert!(a.iter().all(|v| v.is_finite()));
        assert!((a - b).norm() < 1e-6, "{a} vs {b}");
    }
}

#[test]
fn the_shipped_model_gives_a_frame_the_same_pose_alone_and_in_a_batch() {
    // The service batches whatever is queued: a frame's pose must not depend on its
    // batchmates (a dynamically quantized model, whose activation scale is the batch's, fails
    // this by millimetres; the shipped int8 model's scales are fixed).
    let dir = kinehand_tests::workspace_root().join("models/default");
    let mut est = Estimator::load(&dir, EstimatorOptions::default()).unwrap();
    let n = 8;
    let side = kinehand_estimator::INPUT_PX;
    let mut images = vec![1.0f32; n * INPUT_LEN];
    for (k, image) in images.chunks_exact_mut(INPUT_LEN).enumerate() {
        // a palm-sized blob, tilted in depth, at a different place and size per frame
        let (cx, cy, r) = (
            70.0 + 5.0 * k as f32,
            95.0 - 4.0 * k as f32,
            30.0 + 3.0 * k as f32,
        );
        for (i, v) in image.iter_mut().enumerate() {
            let (x, y) = ((i % side) as f32, (i / side) as f32);
            let d2 = ((x - cx) / r).powi(2) + ((y - cy) / (1.4 * r)).powi(2);
            if d2 < 1.0 {
                *v = -0.2 + 0.1 * d2 + 0.002 * (x - cx) - 0.05 * k as f32;
            }
        }
    }
    let frames = frames(n);
    let mut batched = vec![Estimate::default(); n];
    est.estimate(&images, &frames, &mut batched).unwrap();
    let mut alone = vec![Estimate::default(); 1];
    for k in 0..n {
        est.estimate(
            &images[k * INPUT_LEN..(k + 1) * INPUT_LEN],
            &frames[k..k + 1],
            &mut alone,
        )
        .unwrap();
        for (a, b) in batched[k]
            .joints_camera_mm
            .iter()
            .zip(&alone[0].joints_camera_mm)
        {
            assert!(
                (a - b).norm() < 1e-3,
                "frame {k}: {a} in the batch, {b} alone"
            );
        }
    }
}

#[test]
fn the_handedness_classifier_scores_the_windows_as_the_python_model_does() {
    let dir = tempfile::tempdir().unwrap();
    kinehand_tests::export_test_model_with_handedness(dir.path());
    let r = reference(dir.path());
    let v: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.path().join("reference.json")).unwrap()).unwrap();
    let want: Vec<f64> = v["handedness"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect();
    assert_eq!(want.len(), r.batch);
    let mut est = Estimator::load(dir.path(), EstimatorOptions::default()).unwrap();
    assert!(est.has_handedness());
    let frames = frames(r.batch);
    let mut out = vec![Estimate::default(); r.batch];
    est.estimate(&r.images, &frames, &mut out).unwrap();
    // Every crop, in the reference's order; then a subset in another order.
    let all: Vec<usize> = (0..r.batch).collect();
    let logits = est.handedness(&r.images, &out, &all).unwrap().to_vec();
    let scale = want.iter().fold(0.0f64, |m, w| m.max(w.abs()));
    assert!(
        scale > 0.1,
        "reference logits too small to compare: {want:?}"
    );
    for (z, w) in logits.iter().zip(&want) {
        assert!(
            (f64::from(*z) - w).abs() < 1e-3 * scale,
            "logit {z} vs python {w} (all: {logits:?} vs {want:?})"
        );
    }
    // (libtorch's kernels differ by batch size in the last bits)
    let close = |a: &[f32], b: &[f32]| {
        a.len() == b.len()
            && a.iter()
                .zip(b)
                .all(|(x, y)| (x - y).abs() < 1e-5 * scale as f32)
    };
    let some = est.handedness(&r.images, &out, &[3, 1]).unwrap().to_vec();
    assert!(
        close(&some, &[logits[3], logits[1]]),
        "{some:?} vs {logits:?}"
    );
    assert!(est.handedness(&r.images, &out, &[]).unwrap().is_empty());
    // An index past the batch is an error, not a panic.
    assert!(matches!(
        est.handedness(&r.images, &out, &[r.batch]),
        Err(EstimatorError::OutputSlots { .. })
    ));
    // A sharing estimator has the classifier too.
    let mut other = est.sharing();
    let shared = other.handedness(&r.images, &out, &all).unwrap();
    assert!(close(shared, &logits), "{shared:?} vs {logits:?}");

    // Named in the manifest but missing: the load fails and names the file.
    std::fs::remove_file(dir.path().join("handedness.pt")).unwrap();
    let err = Estimator::load(dir.path(), EstimatorOptions::default()).unwrap_err();
    assert!(
        matches!(&err, EstimatorError::Missing { path, .. } if path.ends_with("handedness.pt")),
        "{err}"
    );
}

#[test]
fn a_model_without_a_classifier_says_so() {
    let dir = tempfile::tempdir().unwrap();
    export(dir.path(), "variable", "box,rot,scale");
    let r = reference(dir.path());
    let mut est = Estimator::load(dir.path(), EstimatorOptions::default()).unwrap();
    assert!(!est.has_handedness());
    let frames = frames(r.batch);
    let mut out = vec![Estimate::default(); r.batch];
    est.estimate(&r.images, &frames, &mut out).unwrap();
    let err = est.handedness(&r.images, &out, &[0]).unwrap_err();
    assert!(
        err.to_string().contains("no handedness classifier"),
        "{err}"
    );
}
