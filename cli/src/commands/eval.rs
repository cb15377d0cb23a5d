//! `kinehand eval --model DIR [--model DIR ...] --data DIR [--data DIR ...] [--out DIR]`: run
//! exported models over prepared test shards and print the paper's tables (its Sec. V; ours
//! in docs/VARIANTS.md).
//!
//! Every model runs through [`kinehand_estimator::Estimator`] — the code the service runs — on
//! the shards' pre-processed crops and cube frames; errors are 3D distances in camera mm to
//! the shards' joints. A frame is *seen* when its subject id is among the training subjects in
//! the model's manifest, else *unseen*. Tables:
//!
//! - I: the hand-model layer (Fixed / Variable / Direct, without the cascade);
//! - II: joint-limit violations (Λ's angles; the Direct variant's joints through inverse
//!   kinematics, fitted inside the limits and then let free, as `kinehand fit --limits free`);
//! - III: transformation errors of Box/Rot/ScaleNet next to the mean ground-truth magnitudes;
//! - IV: every model given, the cascade study.
//!
//! The report folder gets `report.md` (the tables), `report.json`, `per_joint.csv` and
//! `within_d.png`. The last stdout line is about the first model:
//! `mean error X.XX mm (seen Y.YY, unseen Z.ZZ) over N frames`.

use crate::plot::{plot_within_d_curves, MAX_D_MM};
use anyhow::{bail, Context, Result};
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use kinehand_data::shards::{read_shard, shard_indices, ShardSample, IMAGE_SIZE};
use kinehand_depth::preprocess::{CubeConfig, CubeFrame};
use kinehand_estimator::{Estimate, Estimator, EstimatorOptions, Kind, Net, Stage};
use kinehand_hand::ik::{Fitter, IkConfig, ShapeMode};
use kinehand_hand::joint_map::DatasetFormat;
use kinehand_hand::joints::Joint;
use kinehand_hand::prelude::*;
use kinehand_hand::shape::total_bone_length;
use nalgebra::{Matrix3, Rotation3, Vector3};
use serde::Serialize;
use std::collections::HashSet;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::time::Instant;

#[derive(Args)]
pub struct EvalArgs {
    /// An exported model folder (manifest.json + cascade.pt); repeat for a table of variants.
    /// The first one is the one the last line reports.
    #[arg(long = "model", required = true)]
    models: Vec<PathBuf>,
    /// A prepared test-set folder (shards from `data synth` / `data prepare`); repeat to pool.
    #[arg(long = "data", required = true)]
    data: Vec<PathBuf>,
    /// The report folder (default: `target/eval/NAME` in the working directory, NAME the first
    /// model's folder name; never the model folder itself unless given here).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Frames per forward pass.
    #[arg(long, default_value_t = 32)]
    batch: usize,
    /// At most this many frames from each data folder.
    #[arg(long)]
    limit: Option<usize>,
}

/// One test frame.
struct Frame {
    sample: ShardSample,
    geometry: CubeFrame,
    /// Ground-truth joints, camera mm.
    joints_camera: Joints,
    joints_cube: Joints,
}

#[derive(Debug, Clone, Default, Serialize)]
struct Mean {
    sum: f64,
    n: usize,
}

impl Mean {
    fn add(&mut self, v: f64) {
        self.sum += v;
        self.n += 1;
    }
    fn get(&self) -> Option<f64> {
        (self.n > 0).then(|| self.sum / self.n as f64)
    }
}

#[derive(Debug, Clone, Default, Serialize)]
struct Transform {
    error: Mean,
    ground_truth: Mean,
}

#[derive(Debug, Clone, Serialize)]
struct ModelReport {
    dir: PathBuf,
    name: String,
    title: String,
    /// The ParamNet's training steps (from the manifest), when recorded.
    param_steps: Option<u64>,
    kind: Kind,
    net: Net,
    stages: Vec<Stage>,
    training_subjects: Vec<i32>,
    frames: usize,
    mean_mm: Mean,
    seen_mm: Mean,
    unseen_mm: Mean,
    per_joint_mm: Vec<Mean>,
    within_d: Vec<f64>,
    /// Table II, over all frames.
    violations: Violations,
    box_t_mm: Option<Transform>,
    rot_alpha_deg: Option<Transform>,
    scale_s: Option<Transform>,
    seconds: f64,
    frames_per_second: f64,
}

#[derive(Debug, Clone, Default, Serialize)]
struct Violations {
    /// How the angles were obtained.
    source: String,
    angles_violating_percent: f64,
    mean_violation_when_violated_deg: f64,
    mean_violation_deg: f64,
    hands_violating_percent: f64,
}

pub fn run(args: EvalArgs) -> Result<()> {
    if args.batch == 0 {
        bail!("--batch must be at least 1");
    }
    let frames = load_frames(&args.data, args.limit)?;
    if frames.is_empty() {
        bail!("no frames in {:?}", args.data);
    }
    // Never into a model folder unless asked: evaluating the shipped model on other data
    // must not overwrite the report that ships beside it.
    let out = match &args.out {
        Some(o) => o.clone(),
        None => default_out(&args.models[0]),
    };
    std::fs::create_dir_all(&out).with_context(|| format!("cannot create {}", out.display()))?;
    let mut reports = Vec::new();
    for dir in &args.models {
        reports.push(evaluate(dir, &frames, args.batch)?);
    }
    disambiguate_titles(&mut reports);
    let md = render_tables(&reports, &args.data);
    print!("{md}");
    std::fs::write(out.join("report.md"), &md)?;
    std::fs::write(
        out.join("report.json"),
        serde_json::to_string_pretty(&serde_json::json!({
            "data": args.data,
            "frames": frames.len(),
            "models": reports,
        }))? + "\n",
    )?;
    let mut csv = String::from("model,joint,mean_mm\n");
    for r in &reports {
        for (j, m) in r.per_joint_mm.iter().enumerate() {
            writeln!(
                csv,
                "{},{},{:.3}",
                r.name,
                Joint::NAMES[j],
                m.get().unwrap_or(f64::NAN)
            )?;
        }
    }
    std::fs::write(out.join("per_joint.csv"), csv)?;
    let curves: Vec<(&str, &[f64])> = reports
        .iter()
        .map(|r| (r.title.as_str(), r.within_d.as_slice()))
        .collect();
    plot_within_d_curves(
        &curves,
        "share of frames with every joint within D",
        &out.join("within_d.png"),
    )?;
    println!("report in {}", out.display());
    let first = &reports[0];
    let f = |m: &Mean| m.get().map_or("n/a".to_string(), |v| format!("{v:.2}"));
    println!(
        "mean error {} mm (seen {}, unseen {}) over {} frames",
        f(&first.mean_mm),
        f(&first.seen_mm),
        f(&first.unseen_mm),
        first.frames
    );
    Ok(())
}

fn load_frames(dirs: &[PathBuf], limit: Option<usize>) -> Result<Vec<Frame>> {
    let cube = CubeConfig::default();
    let mut frames = Vec::new();
    for dir in dirs {
        let indices = shard_indices(dir)
            .with_context(|| format!("cannot list shards in {}", dir.display()))?;
        if indices.is_empty() {
            bail!("{}: no shards", dir.display());
        }
        let mut taken = 0;
        'shards: for i in indices {
            for sample in read_shard(dir, i)? {
                if limit.is_some_and(|l| taken >= l) {
                    break 'shards;
                }
                let com = Vector3::from(sample.com.map(f64::from));
                let r = Matrix3::from_fn(|a, b| f64::from(sample.r_cam[a][b]));
                let geometry = CubeFrame {
                    com_mm: com,
                    r_cam: Rotation3::from_matrix_unchecked(r),
                    cube,
                };
                let joints_cube: Joints =
                    std::array::from_fn(|j| Vector3::from(sample.joints_cube[j].map(f64::from)));
                let joints_camera = joints_cube.map(|j| geometry.cube_to_camera(&j));
                frames.push(Frame {
                    sample,
                    geometry,
                    joints_camera,
                    joints_cube,
                });
                taken += 1;
            }
        }
    }
    Ok(frames)
}

/// Two models of one variant (e.g. trained for different budgets) get their ParamNet budget,
/// and where that is the same too, their folder, in the tables' model column.
fn disambiguate_titles(reports: &mut [ModelReport]) {
    let with_steps = |r: &ModelReport| match r.param_steps {
        Some(steps) => format!("{}, ParamNet {steps} steps", r.title),
        None => r.title.clone(),
    };
    let titles: Vec<String> = reports.iter().map(|r| r.title.clone()).collect();
    let longer: Vec<String> = reports.iter().map(with_steps).collect();
    let repeated = |all: &[String], t: &String| all.iter().filter(|x| *x == t).count() > 1;
    for (i, r) in reports.iter_mut().enumerate() {
        if repeated(&titles, &titles[i]) {
            r.title = if repeated(&longer, &longer[i]) {
                format!("{} ({})", longer[i], r.dir.display())
            } else {
                longer[i].clone()
            };
        }
    }
}

/// `target/eval/NAME`, NAME the first model's folder name.
fn default_out(model: &Path) -> PathBuf {
    let name = std::fs::canonicalize(model)
        .ok()
        .and_then(|p| p.file_name().map(|n| n.to_os_string()))
        .unwrap_or_else(|| "model".into());
    Path::new("target").join("eval").join(name)
}

fn evaluate(dir: &Path, frames: &[Frame], batch: usize) -> Result<ModelReport> {
    let mut est = Estimator::load(dir, EstimatorOptions::default())
        .with_context(|| format!("cannot load the model in {}", dir.display()))?;
    let manifest = est.manifest().clone();
    let seen: HashSet<i32> = manifest.training_subjects().into_iter().collect();
    let variant = manifest.variant.clone();
    let bar = ProgressBar::new(frames.len() as u64);
    bar.set_style(
        ProgressStyle::with_template("{msg} {bar:30} {pos}/{len} frames, {per_sec}")
            .expect("a fixed template"),
    );
    bar.set_message(manifest.name.clone());
    let mut images = Vec::with_capacity(batch * IMAGE_SIZE * IMAGE_SIZE);
    let mut geometry = Vec::with_capacity(batch);
    let mut out = vec![Estimate::default(); batch];
    let mut estimates = Vec::with_capacity(frames.len());
    let start = Instant::now();
    for chunk in frames.chunks(batch) {
        images.clear();
        geometry.clear();
        for f in chunk {
            images.extend_from_slice(&f.sample.image);
            geometry.push(f.geometry);
        }
        est.estimate(&images, &geometry, &mut out)?;
        estimates.extend_from_slice(&out[..chunk.len()]);
        bar.inc(chunk.len() as u64);
    }
    let seconds = start.elapsed().as_secs_f64();
    bar.finish_and_clear();

    let mut report = ModelReport {
        dir: dir.to_path_buf(),
        name: manifest.name.clone(),
        title: variant.title(),
        param_steps: manifest.training["steps"]["param"].as_u64(),
        kind: variant.kind,
        net: variant.net,
        stages: variant.stages.clone(),
        training_subjects: manifest.training_subjects(),
        frames: frames.len(),
        mean_mm: Mean::default(),
        seen_mm: Mean::default(),
        unseen_mm: Mean::default(),
        per_joint_mm: vec![Mean::default(); 21],
        within_d: Vec::new(),
        violations: Violations::default(),
        box_t_mm: variant.has(Stage::Box).then(Transform::default),
        rot_alpha_deg: variant.has(Stage::Rot).then(Transform::default),
        scale_s: variant.has(Stage::Scale).then(Transform::default),
        seconds,
        frames_per_second: frames.len() as f64 / seconds,
    };
    let mut worst = Vec::with_capacity(frames.len());
    for (f, e) in frames.iter().zip(&estimates) {
        let mut sum = 0.0;
        let mut max: f64 = 0.0;
        for (j, (a, b)) in e.joints_camera_mm.iter().zip(&f.joints_camera).enumerate() {
            let d = (a - b).norm();
            report.per_joint_mm[j].add(d);
            sum += d;
            max = max.max(d);
        }
        let mean = sum / 21.0;
        report.mean_mm.add(mean);
        if seen.contains(&f.sample.subject) {
            report.seen_mm.add(mean);
        } else {
            report.unseen_mm.add(mean);
        }
        worst.push(max);
        // Table III: the estimates against the ground truth of the un-augmented test frame.
        let mmcp = f.joints_cube[Joint::MMCP.index()];
        if let Some(t) = report.box_t_mm.as_mut() {
            t.error.add((e.t_mm - mmcp).norm());
            t.ground_truth.add(mmcp.norm());
        }
        if let Some(t) = report.rot_alpha_deg.as_mut() {
            let d = f.joints_cube[Joint::MTIP.index()] - mmcp;
            let gt = d.y.atan2(d.x);
            let err = kinehand_hand::ik::wrap_angle(e.alpha_z_rad - gt).abs();
            t.error.add(err.to_degrees());
            t.ground_truth.add(gt.abs().to_degrees());
        }
        if let Some(t) = report.scale_s.as_mut() {
            let gt = total_bone_length(&f.joints_cube) / manifest.mean_bone_sum_mm;
            t.error.add((e.scale - gt).abs());
            t.ground_truth.add((gt - 1.0).abs());
        }
    }
    report.within_d = (0..=MAX_D_MM)
        .map(|d| worst.iter().filter(|&&w| w <= f64::from(d)).count() as f64 / worst.len() as f64)
        .collect();
    report.violations = violations(variant.kind, &estimates)?;
    Ok(report)
}

/// Table II: the share of angles outside the limits and how far.
fn violations(kind: Kind, estimates: &[Estimate]) -> Result<Violations> {
    let limits = JointLimits::default();
    let mut stats = ViolationStats::default();
    let source = match kind {
        Kind::Fixed | Kind::Variable => {
            for e in estimates {
                let p = e
                    .params_normalized
                    .context("a hand-model variant without Λ")?;
                stats.add(&limits, p.angles());
            }
            "the regressed Λ"
        }
        Kind::Direct => {
            // Fit inside the limits first, then let the fit move to the free optimum nearby
            // (as `kinehand fit --limits free`): the angles the joints ask for.
            let model = HandModel::default();
            let map = DatasetFormat::Hands17.joint_map();
            let fitter = Fitter::new(&model, &map, IkConfig::default());
            let free = Fitter::new(
                &model,
                &map,
                IkConfig {
                    limits: None,
                    ..IkConfig::default()
                },
            );
            let mut targets = Vec::with_capacity(estimates.len() * 21);
            let mut buf = Vec::new();
            for e in estimates {
                map.targets_into(&e.joints_cube_mm, &mut buf);
                targets.extend_from_slice(&buf);
            }
            let mode = ShapeMode::PerFrame;
            let mut outcome = fitter.fit_frames(&targets, &mode)?;
            free.refine(&targets, &mut outcome, &mode)?;
            for p in &outcome.params {
                stats.add(&limits, p.angles());
            }
            "inverse kinematics on the joints (per-frame shape, limits free)"
        }
    };
    Ok(Violations {
        source: source.to_string(),
        angles_violating_percent: stats.violated_percent(),
        mean_violation_when_violated_deg: stats.mean_violation_when_violated_deg(),
        mean_violation_deg: stats.mean_violation_deg(),
        hands_violating_percent: stats.hands_violating_percent(),
    })
}

fn mm(m: &Mean) -> String {
    m.get().map_or("—".into(), |v| format!("{v:.2} mm"))
}

fn render_tables(reports: &[ModelReport], data: &[PathBuf]) -> String {
    let mut s = String::new();
    let frames = reports[0].frames;
    let seen = reports[0].seen_mm.n;
    let _ = writeln!(
        s,
        "# kinehand eval\n\n{frames} test frames from {} ({seen} of subjects the first model \
         was trained on, {} of unseen subjects). Errors: mean 3D joint distance, camera mm, \
         21 joints.\n",
        data.iter()
            .map(|d| format!("`{}`", d.display()))
            .collect::<Vec<_>>()
            .join(", "),
        frames - seen
    );
    let row = |s: &mut String, r: &ModelReport| {
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} |",
            r.title,
            mm(&r.mean_mm),
            mm(&r.seen_mm),
            mm(&r.unseen_mm)
        );
    };
    let header = "| model | avg test | seen | unseen |\n|---|---|---|---|\n";
    let _ = writeln!(s, "## Table I — hand model layer (no cascade)\n\n{header}");
    s.pop();
    let plain: Vec<&ModelReport> = reports
        .iter()
        .filter(|r| r.stages.is_empty() && r.net != Net::Resnet)
        .collect();
    for r in &plain {
        row(&mut s, r);
    }
    if plain.is_empty() {
        s.push_str("| (no model without the cascade given) | | | |\n");
    }
    let _ = writeln!(
        s,
        "\n## Table II — joint-limit violations\n\n| model | angles outside | mean violation \
         when violated | mean violation over all | hands with any | angles from |\n\
         |---|---|---|---|---|---|"
    );
    for r in reports {
        let v = &r.violations;
        let _ = writeln!(
            s,
            "| {} | {:.2} % | {:.2}° | {:.2}° | {:.1} % | {} |",
            r.title,
            v.angles_violating_percent,
            v.mean_violation_when_violated_deg,
            v.mean_violation_deg,
            v.hands_violating_percent,
            v.source
        );
    }
    let _ = writeln!(
        s,
        "\n## Table III — transformation errors\n\n| model | stage | avg ground truth | \
         error |\n|---|---|---|---|"
    );
    let mut any = false;
    for r in reports {
        let cells = [
            ("BoxNet: ‖t‖", &r.box_t_mm, " mm"),
            ("RotNet: |α_z|", &r.rot_alpha_deg, "°"),
            ("ScaleNet: |s − 1|", &r.scale_s, ""),
        ];
        for (name, t, unit) in cells {
            if let Some(t) = t {
                any = true;
                let f = |m: &Mean| m.get().map_or("—".into(), |v| format!("{v:.3}{unit}"));
                let _ = writeln!(
                    s,
                    "| {} | {name} | {} | {} |",
                    r.title,
                    f(&t.ground_truth),
                    f(&t.error)
                );
            }
        }
    }
    if !any {
        s.push_str("| (no model with the cascade given) | | | |\n");
    }
    let _ = writeln!(
        s,
        "\n## Table IV — the cascade study (every model)\n\n{header}"
    );
    s.pop();
    for r in reports {
        row(&mut s, r);
    }
    let _ = writeln!(
        s,
        "\n## Per joint (mean mm)\n\n| joint | {} |\n|---|{}",
        reports
            .iter()
            .map(|r| r.title.as_str())
            .collect::<Vec<_>>()
            .join(" | "),
        "---|".repeat(reports.len())
    );
    for (j, name) in Joint::NAMES.iter().enumerate() {
        let _ = writeln!(
            s,
            "| {name} | {} |",
            reports
                .iter()
                .map(|r| r.per_joint_mm[j]
                    .get()
                    .map_or("—".into(), |v| format!("{v:.2}")))
                .collect::<Vec<_>>()
                .join(" | ")
        );
    }
    let _ = writeln!(
        s,
        "\n## Within D\n\n| model | ≤ 10 mm | ≤ 20 mm | ≤ 40 mm | ≤ 80 mm | frames/s |\n|---|---|---|---|---|---|"
    );
    for r in reports {
        let w = |d: usize| format!("{:.1} %", 100.0 * r.within_d[d]);
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} | {} | {:.0} |",
            r.title,
            w(10),
            w(20),
            w(40),
            w(80),
            r.frames_per_second
        );
    }
    s.push('\n');
    s
}
