//! `kinehand score` as a user runs it: the published NYU numbers, hand-made files with known
//! errors, and the errors a user can make.

mod common;

use common::{failure, kinehand_in, last_line};
use std::path::{Path, PathBuf};
use std::process::Output;

fn nyu(file: &str) -> String {
    kinehand_data::require_data("nyu")
        .join(file)
        .display()
        .to_string()
}

fn score(format: &str, labels: &str, predictions: &str, out_dir: Option<&Path>) -> Output {
    let mut args = vec![
        "score",
        "--format",
        format,
        "--labels",
        labels,
        "--predictions",
        predictions,
    ];
    let dir;
    if let Some(d) = out_dir {
        dir = d.display().to_string();
        args.extend(["--out-dir", &dir]);
    }
    let cwd = tempfile::tempdir().unwrap();
    let o = kinehand_in(&args, cwd.path());
    // Without --out-dir nothing is written, not even into the working directory.
    assert_eq!(std::fs::read_dir(cwd.path()).unwrap().count(), 0);
    o
}

fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

fn json(dir: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(dir.join("score.json")).unwrap()).unwrap()
}

#[test]
fn the_published_nyu_errors_are_reproduced() {
    let labels = nyu("test_labels_uvd.txt");
    for (file, line) in [
        (
            "predictions/DeepPrior++.txt",
            "mean error 12.238 mm over 8252 frames",
        ),
        (
            "predictions/DeepModel.txt",
            "mean error 17.036 mm over 8252 frames",
        ),
    ] {
        let o = score("nyu", &labels, &nyu(file), None);
        assert_eq!(last_line(&o), line, "{file}");
        let stdout = String::from_utf8_lossy(&o.stdout);
        for joint in ["Pinky.T", "Thumb.R2", "Wrist1", "Palm"] {
            assert!(stdout.contains(joint), "the table lacks {joint}");
        }
    }
}

#[test]
fn out_dir_gets_the_json_and_the_plot() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("deep_prior");
    let o = score(
        "nyu",
        &nyu("test_labels_uvd.txt"),
        &nyu("predictions/DeepPrior++.txt"),
        Some(&out),
    );
    assert_eq!(last_line(&o), "mean error 12.238 mm over 8252 frames");
    let j = json(&out);
    assert_eq!(j["frames"], 8252);
    assert!((j["mean_error_mm"].as_f64().unwrap() - 12.238).abs() < 5e-4);
    let per_joint = j["per_joint_mean_mm"].as_array().unwrap();
    assert_eq!(per_joint.len(), 14);
    assert_eq!(j["joint_names"][0], "Pinky.T");
    assert_eq!(j["joint_names"][13], "Palm");
    // The mean of the per-joint means is the overall mean (every frame has every joint).
    let m: f64 = per_joint.iter().map(|v| v.as_f64().unwrap()).sum::<f64>() / 14.0;
    assert!((m - j["mean_error_mm"].as_f64().unwrap()).abs() < 1e-9);
    let curve: Vec<f64> = j["within_d"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    assert_eq!(curve.len(), 81);
    assert_eq!(curve[0], 0.0);
    assert!(curve.windows(2).all(|w| w[0] <= w[1]), "not monotone");
    assert!(curve[80] > 0.9 && curve[80] <= 1.0, "{}", curve[80]);
    let png = image::open(out.join("within_d.png")).unwrap();
    assert_eq!((png.width(), png.height()), (800, 560));
}

#[test]
fn labels_against_themselves_score_zero() {
    let labels = nyu("test_labels_uvd.txt");
    let o = score("nyu", &labels, &labels, None);
    assert_eq!(last_line(&o), "mean error 0.000 mm over 8252 frames");
}

/// One NYU line: every joint at (u, v, d).
fn nyu_line(u: f64, v: f64, d: impl Fn(usize) -> f64) -> String {
    (0..14)
        .map(|j| format!("{u} {v} {}", d(j)))
        .collect::<Vec<_>>()
        .join(" ")
        + "\n"
}

#[test]
fn a_depth_shift_gives_the_error_the_geometry_says() {
    let dir = tempfile::tempdir().unwrap();
    let d = |j: usize| 600.0 + 10.0 * j as f64;
    // Frame 1 on the optical axis: 10 mm deeper is 10 mm away. Frame 2 at u − cx = 0.75·fx:
    // x grows with depth too, so the distance is 10·√(1 + 0.75²) = 12.5 mm.
    let off_axis = 320.0 + 0.75 * 588.03;
    let labels = write(
        dir.path(),
        "labels.txt",
        &(nyu_line(320.0, 240.0, d) + &nyu_line(off_axis, 240.0, d)),
    );
    let shifted = |j| d(j) + 10.0;
    let pred = write(
        dir.path(),
        "pred.txt",
        &(nyu_line(320.0, 240.0, shifted) + &nyu_line(off_axis, 240.0, shifted)),
    );
    let out = dir.path().join("out");
    let o = score(
        "nyu",
        labels.to_str().unwrap(),
        pred.to_str().unwrap(),
        Some(&out),
    );
    assert_eq!(last_line(&o), "mean error 11.250 mm over 2 frames");
    let j = json(&out);
    for v in j["per_joint_mean_mm"].as_array().unwrap() {
        assert!((v.as_f64().unwrap() - 11.25).abs() < 1e-9);
    }
    // Worst joints 10 and 12.5 mm: half the frames within 10 and 12 mm, all within 13.
    let curve = j["within_d"].as_array().unwrap();
    assert_eq!(curve[9], 0.0);
    assert_eq!(curve[10], 0.5);
    assert_eq!(curve[12], 0.5);
    assert_eq!(curve[13], 1.0);
    assert_eq!(curve[80], 1.0);

    // Only joint 3 of one frame moved by 10 mm: 10 mm for that joint, 10/28 overall.
    let moved = |j: usize| if j == 3 { d(j) + 10.0 } else { d(j) };
    let one = write(
        dir.path(),
        "one.txt",
        &(nyu_line(320.0, 240.0, moved) + &nyu_line(off_axis, 240.0, d)),
    );
    let out = dir.path().join("one");
    let o = score(
        "nyu",
        labels.to_str().unwrap(),
        one.to_str().unwrap(),
        Some(&out),
    );
    assert_eq!(
        last_line(&o),
        format!("mean error {:.3} mm over 2 frames", 10.0 / 28.0)
    );
    let per_joint = json(&out)["per_joint_mean_mm"].clone();
    assert!((per_joint[3].as_f64().unwrap() - 5.0).abs() < 1e-9);
    assert_eq!(per_joint[0].as_f64().unwrap(), 0.0);
}

/// One ICVL line: every joint at (u, v, 400) with joint 0 (Palm) at u + palm_du.
fn icvl_line(name: Option<&str>, u: f64, palm_du: f64) -> String {
    let joints: Vec<String> = (0..16)
        .map(|j| {
            let du = if j == 0 { palm_du } else { 0.0 };
            format!("{} {} 400", u + du, 100 + j)
        })
        .collect();
    let mut line = joints.join(" ");
    if let Some(n) = name {
        line = format!("{n} {line}");
    }
    line + "\n"
}

#[test]
fn icvl_files_score_with_icvl_intrinsics() {
    let dir = tempfile::tempdir().unwrap();
    // The label lines carry image paths (as ICVL's test.txt), the predictions do not.
    let labels = write(
        dir.path(),
        "test.txt",
        &(icvl_line(Some("test_seq_1/image_0000.png"), 150.0, 0.0)
            + &icvl_line(Some("test_seq_1/image_0001.png"), 150.0, 0.0)),
    );
    // 0.1·fx pixels at 400 mm is 40 mm in x. Frame 1: every joint moved; frame 2: the palm.
    let du = 0.1 * 240.99;
    let pred = write(
        dir.path(),
        "pred.txt",
        &(icvl_line(None, 150.0 + du, 0.0) + &icvl_line(None, 150.0, du)),
    );
    let out = dir.path().join("out");
    let o = score(
        "icvl",
        labels.to_str().unwrap(),
        pred.to_str().unwrap(),
        Some(&out),
    );
    assert_eq!(last_line(&o), "mean error 21.250 mm over 2 frames");
    let j = json(&out);
    assert_eq!(j["joint_names"][0], "Palm");
    assert_eq!(j["joint_names"][15], "Pinky.Tip");
    assert!((j["per_joint_mean_mm"][0].as_f64().unwrap() - 40.0).abs() < 1e-9);
    assert!((j["per_joint_mean_mm"][1].as_f64().unwrap() - 20.0).abs() < 1e-9);
    // Both frames' worst joint is 40 mm away.
    assert_eq!(j["within_d"][39], 0.0);
    assert_eq!(j["within_d"][40], 1.0);
}

#[test]
fn mismatched_frame_counts_fail_naming_both_counts() {
    let dir = tempfile::tempdir().unwrap();
    let line = nyu_line(320.0, 240.0, |_| 600.0);
    let labels = write(dir.path(), "labels.txt", &line.repeat(2));
    let pred = write(dir.path(), "pred.txt", &line.repeat(3));
    let err = failure(&score(
        "nyu",
        labels.to_str().unwrap(),
        pred.to_str().unwrap(),
        None,
    ));
    assert!(err.contains("have 2 frames"), "{err}");
    assert!(err.contains("have 3"), "{err}");
    assert!(
        err.contains("labels.txt") && err.contains("pred.txt"),
        "{err}"
    );
}

#[test]
fn unparsable_and_nan_lines_fail_naming_the_file_and_line() {
    let dir = tempfile::tempdir().unwrap();
    let line = nyu_line(320.0, 240.0, |_| 600.0);
    let labels = write(dir.path(), "labels.txt", &line.repeat(2));
    let bad = write(
        dir.path(),
        "bad.txt",
        &(line.clone() + &line.replacen("600", "6o0", 1)),
    );
    let err = failure(&score(
        "nyu",
        labels.to_str().unwrap(),
        bad.to_str().unwrap(),
        None,
    ));
    assert!(err.contains("prediction file"), "{err}");
    assert!(err.contains("bad.txt:2"), "{err}");
    assert!(err.contains("6o0"), "{err}");

    let nan = write(
        dir.path(),
        "nan.txt",
        &(line.replacen("600", "NaN", 1) + &line),
    );
    let err = failure(&score(
        "nyu",
        labels.to_str().unwrap(),
        nan.to_str().unwrap(),
        None,
    ));
    assert!(err.contains("nan.txt:1"), "{err}");
    assert!(err.contains("not finite"), "{err}");

    let short = write(dir.path(), "short.txt", &(line.clone() + "1 2 3\n"));
    let err = failure(&score(
        "nyu",
        labels.to_str().unwrap(),
        short.to_str().unwrap(),
        None,
    ));
    assert!(
        err.contains("short.txt:2: expected 42 numbers, found 3"),
        "{err}"
    );

    let err = failure(&score(
        "nyu",
        dir.path().join("missing.txt").to_str().unwrap(),
        labels.to_str().unwrap(),
        None,
    ));
    assert!(
        err.contains("label file") && err.contains("missing.txt"),
        "{err}"
    );
}
