//! `kinehand fit`, `demo` and `golden` as a user runs them: real processes, real NYU labels.

mod common;

use common::{kinehand, last_line};
use std::path::PathBuf;

fn nyu_labels() -> String {
    kinehand_data::require_data("nyu/test_labels_uvd.txt")
        .display()
        .to_string()
}

/// Parses `mean residual X.XX mm, limit violations Y.YY% of frames, N frames, T.T s`.
fn summary(line: &str) -> (f64, f64, usize) {
    let nums: Vec<&str> = line
        .split(|c: char| !(c.is_ascii_digit() || c == '.'))
        .filter(|s| !s.is_empty() && *s != ".")
        .collect();
    assert!(line.starts_with("mean residual "), "summary line: {line}");
    assert!(line.ends_with(" s"), "summary line: {line}");
    (
        nums[0].parse().unwrap(),
        nums[1].parse().unwrap(),
        nums[2].parse().unwrap(),
    )
}

#[test]
fn fit_on_two_nyu_subjects_ends_with_the_summary_line() {
    let out_dir = tempfile::tempdir().unwrap();
    let json = out_dir.path().join("fit.json");
    let o = kinehand(&[
        "fit",
        "--format",
        "nyu",
        "--labels",
        &nyu_labels(),
        "--frames",
        "400",
        "--subjects",
        "0..200,200..400",
        "--out",
        json.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let (residual, violations, frames) = summary(&last_line(&o));
    assert_eq!(frames, 400);
    assert!(residual < 2.0, "mean residual {residual} mm");
    assert_eq!(violations, 0.0, "limits are enforced");
    let stdout = String::from_utf8_lossy(&o.stdout);
    for joint in ["PTIP", "TPIP", "W", "Palm"] {
        assert!(stdout.contains(joint), "table lacks {joint}");
    }
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert_eq!(report["params"].as_array().unwrap().len(), 400);
    assert_eq!(report["params"][0].as_array().unwrap().len(), 61);
    assert_eq!(report["subjects"].as_array().unwrap().len(), 2);
}

#[test]
fn fit_with_free_limits_and_a_mean_shape_runs() {
    for extra in [["--limits", "free"], ["--shape", "mean"]] {
        let mut args = vec![
            "fit",
            "--format",
            "nyu",
            "--labels",
            &*Box::leak(nyu_labels().into_boxed_str()),
            "--frames",
            "120",
        ];
        args.extend_from_slice(&extra);
        let o = kinehand(&args);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let (residual, violations, frames) = summary(&last_line(&o));
        assert_eq!(frames, 120);
        assert!(residual.is_finite() && (0.0..=100.0).contains(&violations));
    }
}

#[test]
fn bad_arguments_fail_with_a_clear_message() {
    let labels = nyu_labels();
    let cases: [(&[&str], &str); 3] = [
        (&["--subjects", "0..10,5..20"], "overlaps"),
        (&["--subjects", "10..5"], "empty or outside"),
        (&["--subjects", "0-10"], "START..END"),
    ];
    for (extra, message) in cases {
        let mut args = vec![
            "fit", "--format", "nyu", "--labels", &labels, "--frames", "30",
        ];
        args.extend_from_slice(extra);
        let o = kinehand(&args);
        assert!(!o.status.success());
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(err.contains(message), "{err}");
    }
    let o = kinehand(&[
        "fit",
        "--format",
        "nyu",
        "--labels",
        "/nonexistent/labels.txt",
    ]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("cannot read /nonexistent/labels.txt"));
}

#[test]
fn the_hand_demo_recovers_random_hands() {
    let o = kinehand(&["hand-demo", "--hands", "50"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let line = last_line(&o);
    assert!(line.starts_with("demo: 50 hands, IK residual "), "{line}");
    let known: f64 = line
        .split("IK residual ")
        .nth(1)
        .and_then(|s| s.split(' ').next())
        .and_then(|s| s.parse().ok())
        .unwrap();
    assert!(known < 0.1, "{line}");
}

#[test]
fn the_committed_golden_file_is_what_golden_writes() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("g.json");
    let o = kinehand(&["golden", "--out", path.to_str().unwrap()]);
    assert!(o.status.success());
    let fresh: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    let committed: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(
            PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../hand/tests/golden/fkine.json"),
        )
        .unwrap(),
    )
    .unwrap();
    assert_eq!(fresh["params"], committed["params"]);
    let (a, b) = (
        fresh["joints"].as_array().unwrap(),
        committed["joints"].as_array().unwrap(),
    );
    assert_eq!(a.len(), b.len());
    for (x, y) in a
        .iter()
        .flat_map(|h| h.as_array().unwrap())
        .zip(b.iter().flat_map(|h| h.as_array().unwrap()))
    {
        for c in 0..3 {
            assert!((x[c].as_f64().unwrap() - y[c].as_f64().unwrap()).abs() < 1e-9);
        }
    }
}

#[test]
fn view_writes_pictures_of_the_raw_nyu_frame_and_its_crop() {
    let dir = tempfile::tempdir().unwrap();
    let root = PathBuf::from(nyu_labels()).parent().unwrap().to_path_buf();
    for (extra, size) in [(vec![], (640, 480)), (vec!["--crop"], (528, 528))] {
        let out = dir.path().join("v.png");
        let mut args = vec![
            "view",
            "--format",
            "nyu",
            "--root",
            root.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ];
        args.extend(extra);
        let o = kinehand(&args);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let img = image::open(&out).unwrap();
        assert_eq!((img.width(), img.height()), size);
    }
    // A frame whose image is not there is a clear error.
    let o = kinehand(&[
        "view",
        "--format",
        "nyu",
        "--root",
        root.to_str().unwrap(),
        "--frame",
        "5",
        "--out",
        dir.path().join("x.png").to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("depth_1_0000006.png"), "{err}");
}

#[test]
fn data_synth_writes_shards_deterministically() {
    let dir = tempfile::tempdir().unwrap();
    let run = |name: &str, frame_seed: &str| {
        let out = dir.path().join(name);
        let o = kinehand(&[
            "data",
            "synth",
            "--seed",
            "3",
            "--subjects",
            "2",
            "--frames-per-subject",
            "6",
            "--frame-seed",
            frame_seed,
            "--shard-size",
            "5",
            "--out",
            out.to_str().unwrap(),
        ]);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let line = last_line(&o);
        assert!(
            line.starts_with("12 frames in ") && line.ends_with(" frames/s)"),
            "{line}"
        );
        out
    };
    let a = run("a", "0");
    let b = run("b", "0");
    let c = run("c", "1");
    let read = |d: &PathBuf, f: &str| std::fs::read(d.join(f)).unwrap();
    // 12 frames in shards of 5: three shards.
    for s in 0..3 {
        let f = format!("shard_{s:05}_images.npy");
        assert_eq!(read(&a, &f), read(&b, &f), "same seeds, same frames");
    }
    assert_ne!(
        read(&a, "shard_00000_images.npy"),
        read(&c, "shard_00000_images.npy")
    );
    // Subjects are fixed by the seed: the same shape (Λ[6..36]) whatever the frame seed.
    let sa = kinehand_data::shards::read_shard(&a, 0).unwrap();
    let sc = kinehand_data::shards::read_shard(&c, 0).unwrap();
    // Subject ids are seed·1000 + k: subject 0 of seed 3; the last shard holds subject 1.
    assert_eq!(sa[0].subject, 3000);
    assert_eq!(sc[0].subject, 3000);
    let last = kinehand_data::shards::read_shard(&a, 2).unwrap();
    assert_eq!(last.last().unwrap().subject, 3001);
    let (pa, pc) = (sa[0].params.unwrap(), sc[0].params.unwrap());
    assert_eq!(pa[6..36], pc[6..36]);
    assert_ne!(pa[36..61], pc[36..61]);
    // The manifest says what was made.
    let manifest: serde_json::Value =
        serde_json::from_str(&String::from_utf8(read(&a, "synth.json")).unwrap()).unwrap();
    assert_eq!(manifest["frames"], 12);
    assert_eq!(manifest["shards"], 3);
}

#[test]
fn data_sheet_tiles_the_real_frame_and_synthetic_ones() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("sheet.png");
    let o = kinehand(&[
        "data",
        "sheet",
        "--count",
        "3",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let img = image::open(&out).unwrap();
    assert_eq!((img.width(), img.height()), (4 * 176, 176));
}

/// Bone lengths of the `shape` array of a fit report subject or a truth file (Λ[6..36]).
fn bones(shape: &serde_json::Value) -> Vec<f64> {
    shape.as_array().unwrap()[15..30]
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect()
}

#[test]
fn icvl_convention_labels_of_known_hands_fit_inside_the_anatomical_bounds() {
    // Synthetic hands labelled as ICVL labels them (MCP, PIP and TIP only, no DIP, no
    // wrist): the fit per subject, limits enforced, must stay inside the anatomical bounds,
    // explain the labels and find the bones. Round 1 collapsed the middle phalanges to 1 mm
    // on such labels.
    let dir = tempfile::tempdir().unwrap();
    let labels = dir.path().join("icvl.txt");
    let truth = dir.path().join("truth.json");
    let report = dir.path().join("fit.json");
    let made = kinehand(&[
        "data",
        "labels",
        "--convention",
        "icvl",
        "--seed",
        "21",
        "--subjects",
        "2",
        "--frames-per-subject",
        "150",
        "--out",
        labels.to_str().unwrap(),
        "--truth",
        truth.to_str().unwrap(),
    ]);
    assert!(
        made.status.success(),
        "{}",
        String::from_utf8_lossy(&made.stderr)
    );
    let o = kinehand(&[
        "fit",
        "--format",
        "icvl",
        "--labels",
        labels.to_str().unwrap(),
        "--subjects",
        "0..150,150..300",
        "--out",
        report.to_str().unwrap(),
    ]);
    let out = common::stdout(&o);
    assert!(
        out.contains("shapes outside the anatomical bounds: none of 300 frames"),
        "{out}"
    );
    let (residual, violations, frames) = summary(&last_line(&o));
    assert_eq!(frames, 300);
    assert_eq!(violations, 0.0);
    assert!(residual < 0.5, "noise-free labels fit to {residual} mm");
    let truth: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&truth).unwrap()).unwrap();
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap();
    for k in 0..2 {
        let t = bones(&truth["shapes"][k]);
        let f = bones(&report["subjects"][k]["shape"]);
        let mean = t.iter().zip(&f).map(|(a, b)| (a - b).abs()).sum::<f64>() / 15.0;
        let shortest = f.iter().copied().fold(f64::MAX, f64::min);
        assert!(shortest > 8.0, "subject {k}: a {shortest:.1} mm bone");
        assert!(mean < 3.0, "subject {k}: bones {mean:.2} mm off on average");
    }
}

#[test]
fn without_the_anatomical_bounds_noisy_icvl_labels_give_impossible_hands() {
    // With 2 mm of label noise and no DIP labelled, the unbounded fit of round 1 puts some
    // phalanges outside what real hands have; the bounded fit does not.
    let dir = tempfile::tempdir().unwrap();
    let labels = dir.path().join("icvl.txt");
    let made = kinehand(&[
        "data",
        "labels",
        "--seed",
        "21",
        "--subjects",
        "3",
        "--frames-per-subject",
        "200",
        "--noise-mm",
        "2",
        "--out",
        labels.to_str().unwrap(),
    ]);
    assert!(
        made.status.success(),
        "{}",
        String::from_utf8_lossy(&made.stderr)
    );
    let fit = |bounds: &str| {
        let out = common::stdout(&kinehand(&[
            "fit",
            "--format",
            "icvl",
            "--labels",
            labels.to_str().unwrap(),
            "--subjects",
            "0..200,200..400,400..600",
            "--shape-bounds",
            bounds,
        ]));
        out.lines()
            .find(|l| l.starts_with("shapes outside the anatomical bounds"))
            .expect("the bounds line")
            .to_string()
    };
    assert_eq!(
        fit("anatomical"),
        "shapes outside the anatomical bounds: none of 600 frames"
    );
    let free = fit("none");
    assert!(
        !free.contains("none of") && free.contains("of 600 frames (first: "),
        "{free}"
    );
}
