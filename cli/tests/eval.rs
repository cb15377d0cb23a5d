//! `kinehand eval` as a user runs it: an exported (untrained) cascade over a small synthetic
//! test set, seen / unseen decided from the manifest's training subjects, the report files,
//! and the errors a user can make.

mod common;

use common::{kinehand, stdout};
use std::path::Path;

fn export(dir: &Path, kind: &str, stages: &str) {
    kinehand_tests::export_test_model(dir, kind, stages);
}

fn synth(dir: &Path, seed: &str) {
    let o = kinehand(&[
        "data",
        "synth",
        "--seed",
        seed,
        "--subjects",
        "2",
        "--frames-per-subject",
        "4",
        "--frame-seed",
        "5",
        "--out",
        dir.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}

/// Name subjects 4000 and 4001 (subjects 0 and 1 of seed 4) as the model's training subjects.
fn set_training_subjects(model: &Path, subjects: &str) {
    let p = model.join("manifest.json");
    let text = std::fs::read_to_string(&p).unwrap();
    let text = text.replace("\"subjects\": []", &format!("\"subjects\": [{subjects}]"));
    std::fs::write(&p, text).unwrap();
}

#[test]
fn eval_splits_seen_and_unseen_and_writes_the_report() {
    let dir = tempfile::tempdir().unwrap();
    let (seen, unseen) = (dir.path().join("seen"), dir.path().join("unseen"));
    synth(&seen, "4");
    synth(&unseen, "9");
    let variable = dir.path().join("variable");
    export(&variable, "variable", "box,rot,scale");
    set_training_subjects(&variable, "4000, 4001");
    let direct = dir.path().join("direct");
    export(&direct, "direct", "none");
    let out = dir.path().join("report");
    let text = stdout(&kinehand(&[
        "eval",
        "--model",
        variable.to_str().unwrap(),
        "--model",
        direct.to_str().unwrap(),
        "--data",
        seen.to_str().unwrap(),
        "--data",
        unseen.to_str().unwrap(),
        "--batch",
        "3",
        "--out",
        out.to_str().unwrap(),
    ]));
    let last = text.lines().last().unwrap();
    // 16 frames: the 8 of seed 4 are seen, the 8 of seed 9 unseen.
    let re = |s: &str| -> Vec<f64> {
        s.split(|c: char| !(c.is_ascii_digit() || c == '.'))
            .filter(|t| !t.is_empty() && t.contains('.'))
            .map(|t| t.parse().unwrap())
            .collect()
    };
    assert!(
        last.starts_with("mean error ") && last.ends_with(" over 16 frames"),
        "{last}"
    );
    let v = re(last);
    assert_eq!(v.len(), 3, "{last}");
    // The mean over all frames is the mean of the two equal-sized halves.
    assert!((v[0] - 0.5 * (v[1] + v[2])).abs() < 0.011, "{last}");
    assert!(text.contains("## Table I"), "{text}");
    assert!(
        text.contains("| Direct patch CNN |"),
        "Table I lists the model without cascade"
    );
    assert!(text.contains("Variable Hand patch CNN with Box+Rot+ScaleNet | BoxNet"));
    assert!(text.contains("inverse kinematics on the joints"));
    for f in ["report.md", "report.json", "per_joint.csv", "within_d.png"] {
        assert!(out.join(f).exists(), "{f}");
    }
    let json: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("report.json")).unwrap()).unwrap();
    let models = json["models"].as_array().unwrap();
    assert_eq!(models.len(), 2);
    assert_eq!(models[0]["seen_mm"]["n"], 8);
    assert_eq!(models[0]["unseen_mm"]["n"], 8);
    // The Direct model names no training subjects: every frame is unseen for it.
    assert_eq!(models[1]["unseen_mm"]["n"], 16);
    let within = models[0]["within_d"].as_array().unwrap();
    assert_eq!(within.len(), 81);
    let w: Vec<f64> = within.iter().map(|x| x.as_f64().unwrap()).collect();
    assert!(w.windows(2).all(|p| p[0] <= p[1]), "within-D is a CDF");
}

#[test]
fn two_models_of_one_variant_are_told_apart_in_the_tables() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    synth(&data, "4");
    let mut models = Vec::new();
    for (name, steps) in [("short", "100"), ("long", "200"), ("long-again", "200")] {
        let m = dir.path().join(name);
        export(&m, "variable", "box,rot,scale");
        let p = m.join("manifest.json");
        let mut v: serde_json::Value = serde_json::from_slice(&std::fs::read(&p).unwrap()).unwrap();
        v["training"]["steps"] = serde_json::json!({ "param": steps.parse::<u64>().unwrap() });
        std::fs::write(&p, serde_json::to_string(&v).unwrap()).unwrap();
        models.push(m);
    }
    let mut args = vec!["eval".to_string()];
    for m in &models {
        args.extend(["--model".to_string(), m.display().to_string()]);
    }
    let out = dir.path().join("report");
    args.extend([
        "--data".into(),
        data.display().to_string(),
        "--out".into(),
        out.display().to_string(),
    ]);
    let text = stdout(&kinehand(
        &args.iter().map(String::as_str).collect::<Vec<_>>(),
    ));
    let title = "Variable Hand patch CNN with Box+Rot+ScaleNet";
    assert!(
        text.contains(&format!("| {title}, ParamNet 100 steps |")),
        "{text}"
    );
    // Same variant and budget: the folder tells them apart.
    for m in &models[1..] {
        let row = format!("| {title}, ParamNet 200 steps ({}) |", m.display());
        assert!(text.contains(&row), "{row} in {text}");
    }
}

#[test]
fn table_one_lists_every_cnn_without_cascade_whatever_its_title() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    synth(&data, "4");
    let (a, b) = (dir.path().join("a"), dir.path().join("b"));
    export(&a, "variable", "none");
    export(&b, "variable", "none");
    let text = stdout(&kinehand(&[
        "eval",
        "--model",
        a.to_str().unwrap(),
        "--model",
        b.to_str().unwrap(),
        "--data",
        data.to_str().unwrap(),
        "--out",
        dir.path().join("report").to_str().unwrap(),
    ]));
    let table = &text[text.find("## Table I ").unwrap()..text.find("## Table II").unwrap()];
    for m in [&a, &b] {
        assert!(
            table.contains(&format!("| Variable Hand patch CNN ({}) |", m.display())),
            "{table}"
        );
    }
}

#[test]
fn eval_without_out_writes_under_target_and_leaves_the_model_folder_alone() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("d");
    synth(&data, "4");
    let model = dir.path().join("shipped");
    export(&model, "fixed", "none");
    let before: Vec<_> = std::fs::read_dir(&model)
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    let work = dir.path().join("work");
    std::fs::create_dir_all(&work).unwrap();
    let o = common::kinehand_in(
        &[
            "eval",
            "--model",
            model.to_str().unwrap(),
            "--data",
            data.to_str().unwrap(),
        ],
        &work,
    );
    stdout(&o);
    assert!(work.join("target/eval/shipped/report.md").exists());
    let after: Vec<_> = std::fs::read_dir(&model)
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(before, after, "nothing written into the model folder");
}

#[test]
fn eval_reports_a_missing_model_or_empty_data_clearly() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("d");
    synth(&data, "4");
    let o = kinehand(&[
        "eval",
        "--model",
        dir.path().join("nope").to_str().unwrap(),
        "--data",
        data.to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("cannot load the model") && err.contains("no model at"),
        "{err}"
    );
    let empty = dir.path().join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    let model = dir.path().join("m");
    export(&model, "fixed", "none");
    let o = kinehand(&[
        "eval",
        "--model",
        model.to_str().unwrap(),
        "--data",
        empty.to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("no shards"));
}

#[test]
fn view_draws_a_shard_sample_and_the_models_estimate() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("d");
    synth(&data, "4");
    let model = dir.path().join("m");
    export(&model, "variable", "box,rot,scale");
    let png = dir.path().join("v.png");
    // Sample 5 lies in the second subject (4 frames each).
    let text = stdout(&kinehand(&[
        "view",
        "--shards",
        data.to_str().unwrap(),
        "--frame",
        "5",
        "--model",
        model.to_str().unwrap(),
        "--out",
        png.to_str().unwrap(),
    ]));
    assert!(
        text.contains("mean error ") && text.contains("over the 21 joints"),
        "{text}"
    );
    assert!(text.contains("(subject 4001)"), "{text}");
    let img = image::open(&png).unwrap();
    assert_eq!((img.width(), img.height()), (528, 528));
    let o = kinehand(&[
        "view",
        "--shards",
        data.to_str().unwrap(),
        "--frame",
        "8",
        "--out",
        png.to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("fewer than 9 samples"));
}

#[test]
fn study_plot_draws_error_against_training_subjects_per_variant() {
    let dir = tempfile::tempdir().unwrap();
    let model = |kind: &str, subjects: usize, split: &str, sum: f64| {
        serde_json::json!({
            "title": format!("{kind} run"),
            "kind": kind,
            "training_subjects": (0..subjects).collect::<Vec<_>>(),
            split: { "n": 10, "sum": sum },
        })
    };
    let unseen = dir.path().join("unseen.json");
    let seen = dir.path().join("seen.json");
    let write = |p: &Path, models: Vec<serde_json::Value>| {
        std::fs::write(p, serde_json::json!({ "models": models }).to_string()).unwrap();
    };
    write(
        &unseen,
        vec![
            model("variable", 1, "unseen_mm", 200.0),
            model("variable", 20, "unseen_mm", 150.0),
            model("fixed", 1, "unseen_mm", 210.0),
        ],
    );
    write(&seen, vec![model("variable", 1, "seen_mm", 120.0)]);
    let png = dir.path().join("s.png");
    let text = stdout(&kinehand(&[
        "study-plot",
        "--unseen",
        unseen.to_str().unwrap(),
        "--seen",
        seen.to_str().unwrap(),
        "--out",
        png.to_str().unwrap(),
    ]));
    assert!(
        text.contains("Variable Hand, unseen: 1 subjects 20.00 mm, 20 subjects 15.00 mm"),
        "{text}"
    );
    assert!(
        text.contains("Variable Hand, seen: 1 subjects 12.00 mm"),
        "{text}"
    );
    assert!(
        text.contains("Fixed Hand, unseen: 1 subjects 21.00 mm"),
        "{text}"
    );
    assert!(png.metadata().unwrap().len() > 0);
    let o = kinehand(&[
        "study-plot",
        "--unseen",
        dir.path().join("none.json").to_str().unwrap(),
        "--out",
        png.to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("cannot read"));
}

#[test]
fn synth_draws_distinct_poses_per_subject_unless_asked_to_share_them() {
    let dir = tempfile::tempdir().unwrap();
    let poses = |mode: &str| -> Vec<Vec<f32>> {
        let out = dir.path().join(mode);
        stdout(&kinehand(&[
            "data",
            "synth",
            "--seed",
            "4",
            "--subjects",
            "2",
            "--frames-per-subject",
            "3",
            "--poses",
            mode,
            "--out",
            out.to_str().unwrap(),
        ]));
        let samples = kinehand_data::shards::read_shard(&out, 0).unwrap();
        assert_eq!(samples.len(), 6);
        // The finger joint angles Λ[41..61] of each frame (the shape differs by subject, and
        // so may the thumb's first five angles, which the sampler fits to the hand).
        samples
            .iter()
            .map(|s| s.params.unwrap()[41..61].to_vec())
            .collect()
    };
    let shared = poses("shared");
    let distinct = poses("distinct");
    for i in 0..3 {
        // Frame i of subject 1 has frame i of subject 0's pose only when shared.
        assert_eq!(shared[i], shared[3 + i], "frame {i}");
        assert_ne!(distinct[i], distinct[3 + i], "frame {i}");
    }
    // Subject 0 is drawn the same way in both.
    assert_eq!(shared[..3], distinct[..3]);
}

#[test]
fn synth_records_its_tilt_bound_and_population_and_refuses_a_tilt_beyond_90_degrees() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("wide");
    stdout(&kinehand(&[
        "data",
        "synth",
        "--seed",
        "4",
        "--subjects",
        "2",
        "--frames-per-subject",
        "2",
        "--population",
        "all",
        "--max-tilt-deg",
        "75",
        "--out",
        out.to_str().unwrap(),
    ]));
    let manifest: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("synth.json")).unwrap()).unwrap();
    assert_eq!(manifest["max_tilt_deg"].as_f64(), Some(75.0));
    assert_eq!(manifest["population"].as_str(), Some("all"));
    let o = kinehand(&[
        "data",
        "synth",
        "--seed",
        "4",
        "--subjects",
        "1",
        "--frames-per-subject",
        "1",
        "--max-tilt-deg",
        "95",
        "--out",
        dir.path().join("bad").to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("--max-tilt-deg 95 must be within 0 to 90 degrees"),
        "{err}"
    );
    assert!(!dir.path().join("bad").join("synth.json").exists());
}
