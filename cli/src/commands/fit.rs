//! `kinehand fit`: inverse kinematics over a label file, a residual table per joint, and the
//! closing summary line.

use crate::args::{parse_subjects, Format};
use anyhow::{Context, Result};
use clap::{Args, ValueEnum};
use kinehand_data::read_labels;
use kinehand_hand::anatomy::ShapeBounds;
use kinehand_hand::ik::{frames_outside_limits, FitOutcome};
use kinehand_hand::prelude::*;
use kinehand_hand::shape::mean_shape;
use nalgebra::Vector3;
use serde::Serialize;
use std::path::PathBuf;
use std::time::Instant;

#[derive(Clone, Copy, PartialEq, ValueEnum)]
pub enum ShapeArg {
    /// A shape per frame.
    PerFrame,
    /// One shape per subject.
    PerSubject,
    /// The mean of the per-subject shapes for every frame (the paper's "fixed hand").
    Mean,
}

#[derive(Clone, Copy, PartialEq, ValueEnum)]
pub enum LimitsArg {
    Enforce,
    Free,
}

#[derive(Clone, Copy, PartialEq, ValueEnum)]
pub enum ShapeBoundsArg {
    /// Bone lengths, proportions and finger-base geometry of real hands (docs/HAND_MODEL.md).
    Anatomical,
    /// Only bones of at least 1 mm (round 1).
    None,
}

#[derive(Args)]
pub struct FitArgs {
    #[arg(long, value_enum)]
    format: Format,
    /// The label file.
    #[arg(long)]
    labels: PathBuf,
    /// Half-open frame ranges, one per subject: `0..2440,2440..8252`. Default: all frames are
    /// one subject.
    #[arg(long)]
    subjects: Option<String>,
    #[arg(long, value_enum, default_value = "per-subject")]
    shape: ShapeArg,
    #[arg(long, value_enum, default_value = "enforce")]
    limits: LimitsArg,
    /// Bounds on the fitted shapes.
    #[arg(long, value_enum, default_value = "anatomical")]
    shape_bounds: ShapeBoundsArg,
    /// Weight of the rest-pose prior on the angles, mm² per rad² (regularises directions the
    /// labels leave open).
    #[arg(long, default_value_t = IkConfig::default().angle_prior)]
    angle_prior: f64,
    /// Fit only the first N frames.
    #[arg(long)]
    frames: Option<usize>,
    /// Write Λ per frame, the shapes and the statistics as JSON.
    #[arg(long)]
    out: Option<PathBuf>,
}

#[derive(Serialize)]
struct SubjectReport {
    start: usize,
    end: usize,
    shape: Option<Vec<f64>>,
    total_bone_length_mm: Option<f64>,
    mean_residual_mm: f64,
}

#[derive(Serialize)]
struct FitReport {
    format: &'static str,
    shape_mode: &'static str,
    limits: &'static str,
    frames: usize,
    entries: Vec<String>,
    mean_residual_mm: f64,
    per_entry_mean_mm: Vec<f64>,
    frames_outside_limits: usize,
    frames_outside_limits_percent: f64,
    shape_bounds: &'static str,
    frames_outside_shape_bounds: usize,
    table2_violated_percent: f64,
    table2_mean_violation_when_violated_deg: f64,
    table2_mean_violation_deg: f64,
    mean_shape: Option<Vec<f64>>,
    subjects: Vec<SubjectReport>,
    seconds: f64,
    params: Vec<Vec<f64>>,
    residuals_mm: Vec<Vec<f64>>,
}

pub fn run(args: FitArgs) -> Result<()> {
    let format: DatasetFormat = args.format.into();
    let labels = read_labels(format, &args.labels)?;
    let map = format.joint_map();
    let mut frames = labels.frames();
    if let Some(n) = args.frames {
        frames = frames.min(n);
    }
    let subjects = match &args.subjects {
        Some(s) => parse_subjects(s, frames)?,
        None => std::iter::once(0..frames).collect(),
    };
    let limits = JointLimits::default();
    let model = HandModel::default();
    // Every fit is first made inside the limits; `--limits free` then lets it move to the
    // unconstrained optimum next to it (so "free" asks whether the limits bind, not whether
    // an unconstrained search from scratch lands in some mirrored or wrapped configuration).
    let config = IkConfig {
        angle_prior: args.angle_prior,
        shape_bounds: match args.shape_bounds {
            ShapeBoundsArg::Anatomical => Some(ShapeBounds::anatomical()),
            ShapeBoundsArg::None => None,
        },
        ..IkConfig::default()
    };
    let fitter = Fitter::new(&model, &map, config.clone());
    let free_fitter = Fitter::new(
        &model,
        &map,
        IkConfig {
            limits: None,
            ..config
        },
    );

    let start = Instant::now();
    let m = map.entries.len();
    let mut targets = Vec::with_capacity(frames * m);
    let mut buf = Vec::new();
    for f in 0..frames {
        map.targets_into(labels.frame(f), &mut buf);
        targets.extend_from_slice(&buf);
    }
    let fit_subject = |r: &std::ops::Range<usize>, mode: &ShapeMode| -> Result<FitOutcome> {
        let t = &targets[r.start * m..r.end * m];
        let mut outcome = fitter.fit_frames(t, mode)?;
        if args.limits == LimitsArg::Free {
            free_fitter.refine(t, &mut outcome, mode)?;
        }
        Ok(outcome)
    };
    let per_subject_mode = match args.shape {
        ShapeArg::PerFrame => ShapeMode::PerFrame,
        _ => ShapeMode::Shared,
    };
    let mut outcomes = subjects
        .iter()
        .map(|r| fit_subject(r, &per_subject_mode))
        .collect::<Result<Vec<_>>>()?;
    let subject_shapes: Vec<HandShape> = outcomes.iter().filter_map(|o| o.shape).collect();
    let mean = mean_shape(&subject_shapes);
    if args.shape == ShapeArg::Mean {
        let mean = mean.context("no subject shapes to average")?;
        outcomes = subjects
            .iter()
            .map(|r| fit_subject(r, &ShapeMode::Fixed(mean)))
            .collect::<Result<Vec<_>>>()?;
    }
    let seconds = start.elapsed().as_secs_f64();

    // Statistics over all fitted frames.
    let params: Vec<HandParams> = outcomes.iter().flat_map(|o| o.params.clone()).collect();
    let residuals: Vec<f64> = outcomes
        .iter()
        .flat_map(|o| o.residuals_mm.clone())
        .collect();
    let fitted = params.len();
    let mean_residual = residuals.iter().sum::<f64>() / residuals.len() as f64;
    let mut per_entry = vec![0.0; m];
    let mut per_entry_sq = vec![0.0; m];
    let mut per_entry_max = vec![0.0f64; m];
    for row in residuals.chunks(m) {
        for (k, &r) in row.iter().enumerate() {
            per_entry[k] += r;
            per_entry_sq[k] += r * r;
            per_entry_max[k] = per_entry_max[k].max(r);
        }
    }
    per_entry.iter_mut().for_each(|v| *v /= fitted as f64);
    let outside = frames_outside_limits(&params, &limits);
    // Every fitted shape (one per frame, whatever the mode) against the anatomical bounds.
    let anatomy = ShapeBounds::anatomical();
    let violations: Vec<_> = params
        .iter()
        .filter_map(|p| anatomy.check(&p.shape(), 1e-6))
        .collect();
    let mut stats = ViolationStats::default();
    for p in &params {
        stats.add(&limits, p.angles());
    }

    println!(
        "kinehand fit: {} labels {}, {} frames in {} subject(s), shape {}, limits {}",
        format.name(),
        args.labels.display(),
        fitted,
        subjects.len(),
        shape_name(args.shape),
        limits_name(args.limits)
    );
    println!(
        "{:<8} {:>10} {:>10} {:>10}",
        "joint", "mean mm", "rms mm", "max mm"
    );
    for (k, e) in map.entries.iter().enumerate() {
        println!(
            "{:<8} {:>10.2} {:>10.2} {:>10.2}",
            e.name,
            per_entry[k],
            (per_entry_sq[k] / fitted as f64).sqrt(),
            per_entry_max[k]
        );
    }
    for (name, why) in &map.left_out {
        println!("{name:<8} {:>10}   ({why})", "—");
    }
    for (r, o) in subjects.iter().zip(&outcomes) {
        let res = o.residuals_mm.iter().sum::<f64>() / o.residuals_mm.len() as f64;
        match o.shape {
            Some(s) => println!(
                "subject {}..{}: mean residual {:.2} mm, total bone length {:.1} mm, hand length {:.1} mm; {}",
                r.start,
                r.end,
                res,
                s.total_bone_length(),
                s.hand_length_mm(),
                format_shape(&s)
            ),
            None => println!(
                "subject {}..{}: mean residual {:.2} mm",
                r.start, r.end, res
            ),
        }
    }
    if let Some(ms) = &mean {
        println!("mean shape (fixed hand): {}", format_shape(ms));
    }
    println!(
        "angles outside the limits: {:.3}% of angles, {:.2}° mean where violated, {:.3}° mean over all",
        stats.violated_percent(),
        stats.mean_violation_when_violated_deg(),
        stats.mean_violation_deg()
    );
    match violations.first() {
        None => println!("shapes outside the anatomical bounds: none of {fitted} frames"),
        Some(v) => println!(
            "shapes outside the anatomical bounds: {} of {fitted} frames (first: {v})",
            violations.len()
        ),
    }

    if let Some(path) = &args.out {
        let report = FitReport {
            format: format.name(),
            shape_mode: shape_name(args.shape),
            limits: limits_name(args.limits),
            frames: fitted,
            entries: map.entries.iter().map(|e| e.name.clone()).collect(),
            mean_residual_mm: mean_residual,
            per_entry_mean_mm: per_entry.clone(),
            frames_outside_limits: outside,
            frames_outside_limits_percent: 100.0 * outside as f64 / fitted as f64,
            shape_bounds: match args.shape_bounds {
                ShapeBoundsArg::Anatomical => "anatomical",
                ShapeBoundsArg::None => "none",
            },
            frames_outside_shape_bounds: violations.len(),
            table2_violated_percent: stats.violated_percent(),
            table2_mean_violation_when_violated_deg: stats.mean_violation_when_violated_deg(),
            table2_mean_violation_deg: stats.mean_violation_deg(),
            mean_shape: mean.map(|s| s.0.to_vec()),
            subjects: subjects
                .iter()
                .zip(&outcomes)
                .map(|(r, o)| SubjectReport {
                    start: r.start,
                    end: r.end,
                    shape: o.shape.map(|s| s.0.to_vec()),
                    total_bone_length_mm: o.shape.map(|s| s.total_bone_length()),
                    mean_residual_mm: o.residuals_mm.iter().sum::<f64>()
                        / o.residuals_mm.len() as f64,
                })
                .collect(),
            seconds,
            params: params.iter().map(|p| p.0.to_vec()).collect(),
            residuals_mm: residuals.chunks(m).map(|r| r.to_vec()).collect(),
        };
        let file = std::fs::File::create(path)
            .with_context(|| format!("cannot create {}", path.display()))?;
        serde_json::to_writer(std::io::BufWriter::new(file), &report)?;
    }
    println!(
        "mean residual {:.2} mm, limit violations {:.2}% of frames, {} frames, {:.1} s",
        mean_residual,
        100.0 * outside as f64 / fitted as f64,
        fitted,
        seconds
    );
    Ok(())
}

fn shape_name(s: ShapeArg) -> &'static str {
    match s {
        ShapeArg::PerFrame => "per-frame",
        ShapeArg::PerSubject => "per-subject",
        ShapeArg::Mean => "mean",
    }
}

fn limits_name(l: LimitsArg) -> &'static str {
    match l {
        LimitsArg::Enforce => "enforce",
        LimitsArg::Free => "free",
    }
}

/// The shape as the five base vectors and the 15 bone lengths, mm.
pub fn format_shape(s: &HandShape) -> String {
    let v = |slot: usize| {
        let x: Vector3<f64> = s.vector(slot);
        format!("({:.1}, {:.1}, {:.1})", x.x, x.y, x.z)
    };
    let bones: Vec<String> = Finger::ALL
        .iter()
        .map(|&f| {
            format!(
                "{} {:.1}/{:.1}/{:.1}",
                f.letter(),
                s.bone(f, 0),
                s.bone(f, 1),
                s.bone(f, 2)
            )
        })
        .collect();
    format!(
        "v_T {} v_I {} v_R {} v_P {} v_W {}; bones {}",
        v(0),
        v(1),
        v(2),
        v(3),
        v(4),
        bones.join(", ")
    )
}
