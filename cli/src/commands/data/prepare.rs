//! `kinehand data prepare`: a real dataset (NYU, ICVL, MSRA 2015, HANDS 2017) as training
//! shards, in the same arrays and pre-processing as `data synth`.
//!
//! Per frame: the depth image and labels through the dataset reader
//! ([`kinehand_data::readers`]), the hand centre from the labelled points
//! ([`Localizer::centre_from_joints`], the training-time centre), the paper's pre-processing
//! into a 176×176 crop, and one shard sample.
//!
//! What is labelled and what is fitted:
//! - `params` (Λ) is always fitted: inverse kinematics of the hand model to the labels through
//!   the dataset's joint map, joint limits enforced, one shape shared by all selected frames of
//!   a subject (what `kinehand fit` does by default); `has_params` is 1. Λ is stored in the
//!   camera frame (FKINE(Λ) gives camera millimetres), as `data synth` stores it.
//! - `joints_cube`: for MSRA and HANDS 2017, whose labels are the 21 joints, the labels
//!   themselves; for NYU (14 points) and ICVL (16), which lack some of the 21 joints, FKINE of
//!   the fitted Λ. Either way in HANDS 2017 order, in the cube frame `R_CAM·(p − COM)`.
//! - `t`, `alpha_z`, `scale` from `joints_cube` as in `data synth`. The scale reference (the
//!   denominator of s) is the mean over the selected subjects of each subject's mean bone-length
//!   sum of those joints (over all its selected labelled frames, images present or not).
//!
//! Frames whose image is missing or unreadable, whose labels lie outside every `--subjects`
//! range, or whose localization or pre-processing fails are skipped and counted by reason (on
//! stdout and in `prepare.json`); a run that writes no frame at all is an error.

use crate::args::{open_dataset, parse_range, parse_subjects, Format};
use anyhow::{bail, Context, Result};
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use kinehand_data::readers::{DatasetReader, ReadError};
use kinehand_data::shards::{SampleBuilder, SampleError, ShardSample, ShardWriter};
use kinehand_depth::preprocess::CubeConfig;
use kinehand_depth::Intrinsics;
use kinehand_hand::prelude::*;
use kinehand_hand::shape::total_bone_length;
use rayon::prelude::*;
use serde::Serialize;
use std::ops::Range;
use std::path::PathBuf;
use std::time::Instant;

#[derive(Args)]
pub struct PrepareArgs {
    #[arg(long, value_enum)]
    format: Format,
    /// The dataset folder (NYU: `test_labels_uvd.txt`, `test_list.txt` and the images; ICVL:
    /// `labels.txt`/`test.txt`; MSRA: one sequence folder with `joint.txt`; HANDS 2017:
    /// `Training_Annotation.txt`).
    #[arg(long)]
    root: PathBuf,
    /// A label file to read instead of the one `--root` holds; images (and NYU's frame list)
    /// are still looked up in `--root`.
    #[arg(long)]
    labels: Option<PathBuf>,
    /// Frames to prepare: a half-open range `START..END` of 0-based label lines. Default: all.
    #[arg(long)]
    frames: Option<String>,
    /// Half-open frame ranges, one per subject (`0..2440,2440..8252`); subject ids are the
    /// ranges' positions (0, 1, …). Default: every frame is subject 0.
    #[arg(long)]
    subjects: Option<String>,
    #[arg(long, default_value_t = 1024)]
    shard_size: usize,
    #[arg(long)]
    out: PathBuf,
}

/// Why a frame was not written.
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
enum Skip {
    ImageMissing,
    ImageUnreadable,
    NoSubject,
    Localization,
    Preprocess,
}

impl Skip {
    const ALL: [Skip; 5] = [
        Skip::ImageMissing,
        Skip::ImageUnreadable,
        Skip::NoSubject,
        Skip::Localization,
        Skip::Preprocess,
    ];

    fn name(self) -> &'static str {
        match self {
            Skip::ImageMissing => "image missing",
            Skip::ImageUnreadable => "image unreadable",
            Skip::NoSubject => "outside every --subjects range",
            Skip::Localization => "localization failed",
            Skip::Preprocess => "pre-processing failed",
        }
    }
}

/// One subject: its frame range, the part of it selected by `--frames`, and its fit.
struct Subject {
    id: i32,
    range: Range<usize>,
    selected: Range<usize>,
    /// Λ per selected frame.
    params: Vec<HandParams>,
    shape: Option<HandShape>,
    fit_residual_mm: f64,
    bone_length_sum_mm: f64,
}

#[derive(Serialize)]
struct SubjectManifest {
    id: i32,
    start: usize,
    end: usize,
    /// Frames of this subject in `--frames`.
    frames_selected: usize,
    frames_written: usize,
    /// Mean over the selected frames of the bone-length sum of the stored joints, mm.
    bone_length_sum_mm: f64,
    /// Mean distance of the fitted model to the mapped labels, mm.
    fit_mean_residual_mm: f64,
    /// The subject's fitted shape Λ[6..36].
    shape: Option<Vec<f64>>,
}

#[derive(Serialize)]
struct SkipManifest {
    reason: &'static str,
    count: usize,
    /// The message of the first frame skipped for this reason.
    first: String,
}

/// What `prepare` writes beside the shards (`prepare.json`).
#[derive(Serialize)]
struct PrepareManifest {
    format: &'static str,
    root: String,
    /// The `--labels` file, if one was given (else the reader's file in `root`).
    labels: Option<String>,
    /// The half-open range of label lines considered.
    frames_start: usize,
    frames_end: usize,
    subjects: Vec<SubjectManifest>,
    joints_cube_from: &'static str,
    params_from: &'static str,
    /// The frame Λ is expressed in.
    params_frame: &'static str,
    camera: Intrinsics,
    cube_edge_mm: f64,
    /// Hand scale s is the total bone length over this, mm.
    scale_reference_mm: f64,
    frames: usize,
    shards: usize,
    skipped: usize,
    skipped_by_reason: Vec<SkipManifest>,
    seconds: f64,
}

pub fn run(args: PrepareArgs) -> Result<()> {
    let start = Instant::now();
    let format: DatasetFormat = args.format.into();
    let reader = open_dataset(format, &args.root, args.labels.as_deref())?;
    let len = reader.len();
    let frames = match &args.frames {
        Some(t) => parse_range(t, len)?,
        None => 0..len,
    };
    let ranges = match &args.subjects {
        Some(s) => parse_subjects(s, len).context("bad --subjects")?,
        None => std::iter::once(0..len).collect(),
    };
    let map = format.joint_map();
    let from_labels = map.label_of_each_joint();
    let model = HandModel::default();
    let fitter = Fitter::new(&model, &map, IkConfig::default());
    let labels = reader.labels();
    let joints_of = |i: usize, p: &HandParams| -> Joints {
        match &from_labels {
            Some(idx) => {
                let pts = labels.frame(i);
                idx.map(|k| pts[k])
            }
            None => model.fkine(p),
        }
    };

    // Before the fits, which can be long: an output folder that cannot take shards fails now.
    let mut writer = ShardWriter::create(&args.out, args.shard_size)
        .with_context(|| format!("cannot write shards into {}", args.out.display()))?;

    // Fit Λ per subject over its selected labels (images are not needed for that).
    let mut subjects = Vec::new();
    let mut targets = Vec::new();
    let mut buf = Vec::new();
    for (id, range) in ranges.iter().enumerate() {
        let selected = range.start.max(frames.start)..range.end.min(frames.end);
        if selected.is_empty() {
            continue;
        }
        eprintln!(
            "fitting the hand model to subject {id}: frames {}..{} ({})",
            selected.start,
            selected.end,
            selected.len()
        );
        targets.clear();
        for i in selected.clone() {
            map.targets_into(labels.frame(i), &mut buf);
            targets.extend_from_slice(&buf);
        }
        let outcome = fitter
            .fit_frames(&targets, &ShapeMode::Shared)
            .with_context(|| format!("fitting subject {id} (frames {range:?})"))?;
        let bone_length_sum_mm = selected
            .clone()
            .zip(&outcome.params)
            .map(|(i, p)| total_bone_length(&joints_of(i, p)))
            .sum::<f64>()
            / selected.len() as f64;
        let r = &outcome.residuals_mm;
        subjects.push(Subject {
            id: id as i32,
            range: range.clone(),
            selected,
            fit_residual_mm: r.iter().sum::<f64>() / r.len() as f64,
            params: outcome.params,
            shape: outcome.shape,
            bone_length_sum_mm,
        });
    }
    if subjects.is_empty() {
        bail!("no --subjects range overlaps --frames {frames:?}");
    }
    let reference =
        subjects.iter().map(|s| s.bone_length_sum_mm).sum::<f64>() / subjects.len() as f64;

    let cube = CubeConfig::default();
    let bar = ProgressBar::new(frames.len() as u64);
    bar.set_style(
        ProgressStyle::with_template("{bar:40} {pos}/{len} frames, {per_sec}, eta {eta}")
            .expect("a fixed template"),
    );
    let mut written = vec![0usize; subjects.len()];
    let mut skipped: Vec<(Skip, usize, String)> = Vec::new();
    // Frames in chunks of a shard: read and pre-processed in parallel, written in order.
    let mut next = frames.start;
    while next < frames.end {
        let end = (next + args.shard_size).min(frames.end);
        let outcomes: Vec<Outcome> = (next..end)
            .into_par_iter()
            .map_init(
                || Worker::new(reader.as_ref(), cube),
                |w, i| {
                    let Some(k) = subjects.iter().position(|s| s.selected.contains(&i)) else {
                        return Outcome::Skipped(Skip::NoSubject, format!("frame {i}"));
                    };
                    let s = &subjects[k];
                    let p = &s.params[i - s.selected.start];
                    w.sample(i, s.id, p, &joints_of(i, p), reference)
                },
            )
            .collect();
        for o in outcomes {
            match o {
                Outcome::Sample(sample) => {
                    let k = subjects
                        .iter()
                        .position(|s| s.id == sample.subject)
                        .expect("a sample's subject is one of the subjects");
                    written[k] += 1;
                    writer.push(*sample)?;
                }
                Outcome::Skipped(why, message) => match skipped.iter_mut().find(|s| s.0 == why) {
                    Some(entry) => entry.1 += 1,
                    None => skipped.push((why, 1, message)),
                },
            }
        }
        bar.inc((end - next) as u64);
        next = end;
    }
    bar.finish_and_clear();
    let summary = writer.finish()?;
    let seconds = start.elapsed().as_secs_f64();
    skipped.sort_by_key(|s| Skip::ALL.iter().position(|&k| k == s.0));
    let skipped_total: usize = skipped.iter().map(|s| s.1).sum();
    for (why, count, first) in &skipped {
        println!("skipped {count} frame(s): {} (first: {first})", why.name());
    }
    if summary.samples == 0 {
        bail!(
            "every one of the {} frames {}..{} was skipped, nothing to train on",
            frames.len(),
            frames.start,
            frames.end
        );
    }

    let manifest = PrepareManifest {
        format: format.name(),
        root: args.root.display().to_string(),
        labels: args.labels.as_ref().map(|l| l.display().to_string()),
        frames_start: frames.start,
        frames_end: frames.end,
        subjects: subjects
            .iter()
            .zip(&written)
            .map(|(s, &w)| SubjectManifest {
                id: s.id,
                start: s.range.start,
                end: s.range.end,
                frames_selected: s.selected.len(),
                frames_written: w,
                bone_length_sum_mm: s.bone_length_sum_mm,
                fit_mean_residual_mm: s.fit_residual_mm,
                shape: s.shape.map(|x| x.0.to_vec()),
            })
            .collect(),
        joints_cube_from: if from_labels.is_some() {
            "labels (the 21 labelled joints)"
        } else {
            "FKINE of the fitted params"
        },
        params_from: "inverse kinematics to the labels, limits enforced, one shape per subject",
        params_frame: "camera",
        camera: reader.intrinsics(),
        cube_edge_mm: cube.edge_mm,
        scale_reference_mm: reference,
        frames: summary.samples,
        shards: summary.shards,
        skipped: skipped_total,
        skipped_by_reason: skipped
            .iter()
            .map(|(why, count, first)| SkipManifest {
                reason: why.name(),
                count: *count,
                first: first.clone(),
            })
            .collect(),
        seconds,
    };
    let path = args.out.join("prepare.json");
    std::fs::write(&path, serde_json::to_string_pretty(&manifest)? + "\n")
        .with_context(|| format!("cannot write {}", path.display()))?;
    println!(
        "{} frames in {:.1} s ({:.0} frames/s), {} skipped",
        summary.samples,
        seconds,
        summary.samples as f64 / seconds,
        skipped_total
    );
    Ok(())
}

enum Outcome {
    // Boxed: a sample holds the 176×176 image, a skip only a message.
    Sample(Box<ShardSample>),
    Skipped(Skip, String),
}

/// One thread's localizer and pre-processor over the shared reader.
struct Worker<'a> {
    reader: &'a dyn DatasetReader,
    builder: SampleBuilder,
}

impl<'a> Worker<'a> {
    fn new(reader: &'a dyn DatasetReader, cube: CubeConfig) -> Self {
        Worker {
            reader,
            builder: SampleBuilder::new(cube),
        }
    }

    fn sample(
        &mut self,
        i: usize,
        subject: i32,
        params: &HandParams,
        joints: &Joints,
        reference: f64,
    ) -> Outcome {
        let f = match self.reader.frame(i) {
            Ok(f) => f,
            Err(e @ ReadError::MissingImage { .. }) => {
                return Outcome::Skipped(Skip::ImageMissing, e.to_string())
            }
            // Reader errors name the frame or its file themselves.
            Err(e) => return Outcome::Skipped(Skip::ImageUnreadable, e.to_string()),
        };
        match self.builder.build(
            &f.frame,
            &f.points,
            joints,
            subject,
            Some(params),
            reference,
        ) {
            Ok(sample) => Outcome::Sample(Box::new(sample)),
            Err(e @ SampleError::Localization(_)) => {
                Outcome::Skipped(Skip::Localization, format!("frame {i}: {e}"))
            }
            Err(e @ SampleError::Preprocess(_)) => {
                Outcome::Skipped(Skip::Preprocess, format!("frame {i}: {e}"))
            }
        }
    }
}
