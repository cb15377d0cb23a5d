//! `kinehand data prepare` as a user runs it: the real NYU folder (one image among 8252
//! labelled frames), HANDS 2017 and MSRA 2015 folders written here from synthetic hands, and
//! folders that are not datasets.

mod common;

use common::{failure, kinehand, stdout};
use kinehand_data::shards::{read_shard, shard_indices, ShardSample};
use kinehand_depth::Intrinsics;
use kinehand_hand::prelude::*;
use kinehand_synth::{SynthConfig, SynthFrame, Synthesizer};
use nalgebra::{Matrix3, Vector3};
use std::fs;
use std::path::Path;

/// Checks `N frames in T.T s (R frames/s), S skipped` and returns (N, S).
fn summary(out: &str) -> (usize, usize) {
    let line = out.lines().last().unwrap_or_default();
    let (frames, rest) = line.split_once(" frames in ").expect(line);
    let (_, skipped) = rest.split_once(" frames/s), ").expect(line);
    let skipped = skipped.strip_suffix(" skipped").expect(line);
    (frames.parse().expect(line), skipped.parse().expect(line))
}

fn manifest(dir: &Path) -> serde_json::Value {
    serde_json::from_str(&fs::read_to_string(dir.join("prepare.json")).unwrap()).unwrap()
}

/// All samples of a folder, shard by shard.
fn samples(dir: &Path) -> Vec<ShardSample> {
    shard_indices(dir)
        .unwrap()
        .into_iter()
        .flat_map(|i| read_shard(dir, i).unwrap())
        .collect()
}

/// The stored joints back in camera mm: `p = R_CAMᵀ·c + COM`.
fn joints_camera(s: &ShardSample) -> Joints {
    let r = Matrix3::from_fn(|i, j| f64::from(s.r_cam[i][j]));
    let com = Vector3::from(s.com.map(f64::from));
    s.joints_cube
        .map(|c| r.transpose() * Vector3::from(c.map(f64::from)) + com)
}

fn fkine(s: &ShardSample) -> Joints {
    let p = s.params.expect("params are fitted for every frame");
    HandModel::default().fkine(&HandParams(p.map(f64::from)))
}

fn max_distance(a: &[Vector3<f64>], b: &[Vector3<f64>]) -> f64 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(p, q)| (p - q).norm())
        .fold(0.0, f64::max)
}

fn mean_distance(a: &[Vector3<f64>], b: &[Vector3<f64>]) -> f64 {
    a.iter().zip(b).map(|(p, q)| (p - q).norm()).sum::<f64>() / a.len() as f64
}

/// The crop is normalized and shows a hand (not only background).
fn check_image(s: &ShardSample) {
    assert!(s.image.iter().all(|v| (-1.0..=1.0).contains(v)));
    let hand = s.image.iter().filter(|&&v| v < 0.99).count();
    assert!(hand > 500, "only {hand} hand pixels in the crop");
}

/// The ground-truth transforms follow from the stored joints.
fn check_transforms(s: &ShardSample) {
    let mmcp = s.joints_cube[Joint::MMCP.index()];
    assert_eq!(s.t, mmcp);
    let tip = s.joints_cube[Joint::MTIP.index()];
    let alpha = (tip[1] - mmcp[1]).atan2(tip[0] - mmcp[0]);
    assert!((s.alpha_z - alpha).abs() < 1e-4);
}

// ---------------------------------------------------------------- NYU (real)

fn nyu_root() -> String {
    kinehand_data::require_data("nyu").display().to_string()
}

#[test]
fn the_real_nyu_frame_is_prepared_and_the_missing_ones_are_counted() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("nyu");
    let o = kinehand(&[
        "data",
        "prepare",
        "--format",
        "nyu",
        "--root",
        &nyu_root(),
        "--frames",
        "0..3",
        "--out",
        out.to_str().unwrap(),
    ]);
    let text = stdout(&o);
    assert_eq!(summary(&text), (1, 2), "{text}");
    assert!(text.contains("skipped 2 frame(s): image missing"), "{text}");

    let all = samples(&out);
    assert_eq!(all.len(), 1);
    let s = &all[0];
    assert_eq!(s.subject, 0);
    check_image(s);
    check_transforms(s);
    // One subject, one shape: its hand scale is 1.
    assert!((s.scale - 1.0).abs() < 1e-4, "{}", s.scale);

    // joints_cube is FKINE of the fitted Λ (Λ in camera mm) ...
    let camera = joints_camera(s);
    assert!(max_distance(&camera, &fkine(s)) < 0.05);
    // ... and lies on the labels where the NYU map has a joint.
    let labels = kinehand_data::read_labels(
        DatasetFormat::Nyu,
        &kinehand_data::require_data("nyu/test_labels_uvd.txt"),
    )
    .unwrap();
    let map = DatasetFormat::Nyu.joint_map();
    let (mut targets, mut model) = (Vec::new(), Vec::new());
    map.targets_into(labels.frame(0), &mut targets);
    map.model_points_into(&camera, &mut model);
    let (mean, max) = (
        mean_distance(&model, &targets),
        max_distance(&model, &targets),
    );
    assert!(
        mean < 1.5 && max < 5.0,
        "mean {mean:.2} mm, max {max:.2} mm"
    );
    // The crop's centre is near the hand: the labels' box centre at the hand's depth.
    let palm = labels.frame(0)[13];
    assert!((Vector3::from(s.com.map(f64::from)) - palm).norm() < 60.0);

    let m = manifest(&out);
    assert_eq!(m["format"], "nyu");
    assert_eq!(m["frames"], 1);
    assert_eq!(m["skipped"], 2);
    assert_eq!(m["skipped_by_reason"][0]["reason"], "image missing");
    assert_eq!(m["skipped_by_reason"][0]["count"], 2);
    assert_eq!(m["subjects"][0]["id"], 0);
    assert_eq!(m["subjects"][0]["frames_selected"], 3);
    assert_eq!(m["subjects"][0]["frames_written"], 1);
    let reference = m["scale_reference_mm"].as_f64().unwrap();
    assert!((600.0..1400.0).contains(&reference), "{reference}");
}

#[test]
fn a_run_that_skips_every_frame_fails() {
    let dir = tempfile::tempdir().unwrap();
    let o = kinehand(&[
        "data",
        "prepare",
        "--format",
        "nyu",
        "--root",
        &nyu_root(),
        "--frames",
        "1..3",
        "--out",
        dir.path().join("none").to_str().unwrap(),
    ]);
    let err = failure(&o);
    assert!(
        err.contains("every one of the 2 frames 1..3 was skipped"),
        "{err}"
    );
    assert!(String::from_utf8_lossy(&o.stdout).contains("image missing"));
}

#[test]
fn folders_that_are_not_datasets_and_bad_ranges_are_clear_errors() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    let out = out.to_str().unwrap();
    let empty = dir.path().join("empty");
    fs::create_dir(&empty).unwrap();
    let err = failure(&kinehand(&[
        "data",
        "prepare",
        "--format",
        "nyu",
        "--root",
        empty.to_str().unwrap(),
        "--out",
        out,
    ]));
    assert!(err.contains("cannot open the nyu dataset"), "{err}");
    assert!(err.contains("test_labels_uvd.txt"), "{err}");

    let garbage = dir.path().join("garbage");
    fs::create_dir(&garbage).unwrap();
    fs::write(garbage.join("Training_Annotation.txt"), "hello world\n").unwrap();
    let err = failure(&kinehand(&[
        "data",
        "prepare",
        "--format",
        "hands17",
        "--root",
        garbage.to_str().unwrap(),
        "--out",
        out,
    ]));
    assert!(err.contains("Training_Annotation.txt:1"), "{err}");

    for (flag, value, message) in [
        ("--frames", "5..2", "--frames 5..2 is empty"),
        ("--frames", "0..9000", "outside the dataset's 8252 frames"),
        ("--subjects", "0..10,5..20", "overlaps"),
    ] {
        let err = failure(&kinehand(&[
            "data",
            "prepare",
            "--format",
            "nyu",
            "--root",
            &nyu_root(),
            flag,
            value,
            "--out",
            out,
        ]));
        assert!(err.contains(message), "{flag} {value}: {err}");
    }
}

// ---------------------------------------------------------------- synthetic HANDS 2017 and MSRA

fn synth_frames(k: Intrinsics, frames: &[(u32, u64)]) -> Vec<SynthFrame> {
    let mut s = Synthesizer::new(SynthConfig::new(7, k)).unwrap();
    frames
        .iter()
        .map(|&(subject, index)| s.synth_frame(subject, 0, index).unwrap())
        .collect()
}

fn numbers(points: impl Iterator<Item = [f64; 3]>) -> String {
    points
        .flatten()
        .map(|v| format!("{v}"))
        .collect::<Vec<_>>()
        .join(" ")
}

#[test]
fn hands17_frames_keep_their_labels_and_subjects() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("hands17");
    fs::create_dir_all(root.join("images")).unwrap();
    // Subject 0: two frames; subject 1: three, the last without an image.
    let frames = synth_frames(
        Intrinsics::HANDS17,
        &[(0, 0), (0, 1), (1, 0), (1, 1), (1, 2)],
    );
    let mut text = String::new();
    for (i, f) in frames.iter().enumerate() {
        let name = format!("image_D{:08}.png", i + 1);
        text += &format!(
            "{name} {}\n",
            numbers(f.joints.iter().map(|j| [j.x, j.y, j.z]))
        );
        if i < 4 {
            image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_raw(
                640,
                480,
                f.frame.pixels.clone(),
            )
            .unwrap()
            .save(root.join("images").join(name))
            .unwrap();
        }
    }
    // A label file under another name, given with --labels.
    let labels = root.join("subset_annotation.txt");
    fs::write(&labels, text).unwrap();
    let out = dir.path().join("out");
    let o = kinehand(&[
        "data",
        "prepare",
        "--format",
        "hands17",
        "--root",
        root.to_str().unwrap(),
        "--labels",
        labels.to_str().unwrap(),
        "--subjects",
        "0..2,2..5",
        "--shard-size",
        "3",
        "--out",
        out.to_str().unwrap(),
    ]);
    let text = stdout(&o);
    assert_eq!(summary(&text), (4, 1), "{text}");
    assert_eq!(shard_indices(&out).unwrap(), vec![0, 1]);
    assert_eq!(read_shard(&out, 0).unwrap().len(), 3);
    let all = samples(&out);
    assert_eq!(
        all.iter().map(|s| s.subject).collect::<Vec<_>>(),
        [0, 0, 1, 1]
    );
    for (s, f) in all.iter().zip(&frames) {
        check_image(s);
        check_transforms(s);
        // The labelled joints themselves, in the cube frame.
        assert!(max_distance(&joints_camera(s), &f.joints) < 0.01);
        // Λ fitted to them.
        let fit = mean_distance(&fkine(s), &f.joints);
        assert!(fit < 2.0, "fit {fit:.2} mm");
    }
    // s = bone-length sum over the mean of the two subjects' sums.
    let scale = |k: usize| f64::from(all[k].scale);
    assert!((scale(0) - scale(1)).abs() < 1e-4);
    assert!((0.5 * (scale(0) + scale(2)) - 1.0).abs() < 1e-4);
    let reference = manifest(&out)["scale_reference_mm"].as_f64().unwrap();
    let expected = kinehand_hand::shape::total_bone_length(&frames[0].joints) / reference;
    assert!((scale(0) - expected).abs() < 1e-4);

    let m = manifest(&out);
    assert_eq!(m["skipped_by_reason"][0]["reason"], "image missing");
    assert_eq!(m["subjects"][1]["frames_written"], 2);
    assert_eq!(m["subjects"][1]["frames_selected"], 3);
    assert!(m["joints_cube_from"].as_str().unwrap().contains("labels"));
}

/// HANDS 2017 index of each MSRA label: W, then I, M, R, P × MCP, PIP, DIP, TIP, then T.
const MSRA_ORDER: [usize; 21] = [
    0, 2, 9, 10, 11, 3, 12, 13, 14, 4, 15, 16, 17, 5, 18, 19, 20, 1, 6, 7, 8,
];

#[test]
fn msra_frames_come_out_in_the_hands17_order() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("P0").join("1");
    fs::create_dir_all(&root).unwrap();
    let frames = synth_frames(Intrinsics::MSRA, &[(0, 0), (0, 1), (0, 2)]);
    // joint.txt: the count, then x, y up, z negated per joint, MSRA order.
    let mut text = format!("{}\n", frames.len());
    for f in &frames {
        let j = &f.joints;
        text += &numbers(MSRA_ORDER.iter().map(|&k| [j[k].x, -j[k].y, -j[k].z]));
        text += "\n";
    }
    fs::write(root.join("joint.txt"), text).unwrap();
    for (i, f) in frames.iter().enumerate() {
        // The whole frame as the patch.
        let mut bytes: Vec<u8> = [320i32, 240, 0, 0, 320, 240]
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect();
        bytes.extend(
            f.frame
                .pixels
                .iter()
                .flat_map(|&d| f32::from(d).to_le_bytes()),
        );
        fs::write(root.join(format!("{i:06}_depth.bin")), bytes).unwrap();
    }
    let out = dir.path().join("out");
    let o = kinehand(&[
        "data",
        "prepare",
        "--format",
        "msra",
        "--root",
        root.to_str().unwrap(),
        "--frames",
        "1..3",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(summary(&stdout(&o)), (2, 0));
    let all = samples(&out);
    assert_eq!(all.len(), 2);
    for (s, f) in all.iter().zip(&frames[1..]) {
        assert_eq!(s.subject, 0);
        check_image(s);
        check_transforms(s);
        assert!(max_distance(&joints_camera(s), &f.joints) < 0.01);
        assert!(mean_distance(&fkine(s), &f.joints) < 2.0);
    }
    let m = manifest(&out);
    assert_eq!(m["frames_start"], 1);
    assert_eq!(m["frames_end"], 3);
    assert_eq!(m["skipped"], 0);
    assert_eq!(m["camera"]["fx"], 241.42);
}
