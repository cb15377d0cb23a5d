//! `kinehand data`: training sets as `.npy` shards.
//!
//! `synth` renders synthetic subjects (subject k of seed S is the same hand in every call;
//! the frame seed varies poses, views and noise) and runs every frame through the same
//! localization and pre-processing the service uses. `prepare` does the same for a real
//! dataset's frames, with Λ fitted to its labels (see [`prepare`]).

pub mod fakenect;
pub mod labels;
pub mod prepare;

use anyhow::{bail, Context, Result};
use clap::{Args, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};
use kinehand_data::shards::ShardWriter;
use kinehand_datagen::args::SceneArgs;
use kinehand_depth::localize::{LocalizeConfig, Localizer};
use kinehand_depth::preprocess::{Crop, CubeConfig, Preprocessor};
use kinehand_depth::Intrinsics;
use kinehand_synth::{ArmPose, FrameSampler, SynthConfig, Synthesizer};
use nalgebra::Vector3;
use rayon::prelude::*;
use serde::Serialize;
use std::path::PathBuf;
use std::time::Instant;

#[derive(Subcommand)]
pub enum DataCommand {
    /// Render synthetic subjects into pre-processed shards.
    Synth(SynthArgs),
    /// Synthetic training frames on standard output, each a hand of its own, pre-processed and
    /// pooled (the trainer's fresh data: training/kinehand_training/stream.py).
    Stream(kinehand_datagen::stream::StreamArgs),
    /// Pre-process a real dataset (NYU, ICVL, MSRA, HANDS 2017) into shards, Λ fitted to its
    /// labels.
    Prepare(prepare::PrepareArgs),
    /// A contact sheet: the real NYU frame 1 crop next to synthetic crops, skeletons drawn.
    Sheet(SheetArgs),
    /// Label files in a dataset's convention from hands of known shape (synthetic subjects or
    /// a fit's Λ), to test the fit against the truth.
    Labels(labels::LabelsArgs),
    /// A fakenect dump (libfreenect's replay format) from a dataset's or a recording's frames,
    /// for `camera freenect` without a Kinect.
    FakenectDump(fakenect::FakenectDumpArgs),
}

#[derive(Args)]
pub struct SheetArgs {
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Synthetic tiles after the real one.
    #[arg(long, default_value_t = 11)]
    count: u32,
    /// The NYU folder with `depth_1_0000001.png` (default: the shared data).
    #[arg(long)]
    nyu_root: Option<PathBuf>,
    #[arg(long)]
    out: PathBuf,
}

#[derive(Args)]
pub struct SynthArgs {
    /// Subject seed: subject k of seed S is always the same hand (stored subject id
    /// S·1000 + k, so ids of different seeds never collide).
    #[arg(long)]
    seed: u64,
    /// Subjects of this seed, at most 1000 (with --from-fit: the fit's subjects).
    #[arg(long, required_unless_present = "from_fit")]
    subjects: Option<u32>,
    /// Frames per subject (with --from-fit: the fit's frames).
    #[arg(long, required_unless_present = "from_fit")]
    frames_per_subject: Option<u64>,
    /// Render the hands of a `kinehand fit --out` report instead of sampled ones: every
    /// frame's fitted Λ (real poses and each subject's fitted shape, in that dataset's camera)
    /// with a straight forearm, this command's noise and background. Subject k of the fit gets
    /// id seed·1000 + k.
    #[arg(long, conflicts_with_all = ["subjects", "frames_per_subject", "spread", "prior"])]
    from_fit: Option<PathBuf>,
    /// With --from-fit: keep each hand's shape and angles, but draw its view and position as
    /// the sampler does (view kinds, --max-tilt-deg, distances): the fit's poses seen from
    /// the training data's views, to tell a real-pose test set's poses from its views.
    #[arg(long, requires = "from_fit")]
    resample_views: bool,
    /// Frame seed: poses, views and noise (another value gives other frames of the same
    /// subjects).
    #[arg(long, default_value_t = 0)]
    frame_seed: u64,
    #[command(flatten)]
    scene: SceneArgs,
    /// Space the subjects' overall scales evenly over the population's range, smallest and
    /// largest included, instead of drawing them (test sets that span every hand size).
    #[arg(long)]
    spread: bool,
    /// Poses and views: distinct for every frame of every subject, or shared (frame i of
    /// every subject has the same pose and view on another hand: round 1's sets, which the
    /// default model's recipe keeps so that its data stay the same).
    #[arg(long, value_enum, default_value = "distinct")]
    poses: PosesArg,
    #[arg(long, default_value_t = 1024)]
    shard_size: usize,
    #[arg(long)]
    out: PathBuf,
}

/// `--poses`.
#[derive(Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum PosesArg {
    Distinct,
    Shared,
}

impl PosesArg {
    fn name(self) -> &'static str {
        match self {
            PosesArg::Distinct => "distinct",
            PosesArg::Shared => "shared",
        }
    }
}

/// What `synth` writes beside the shards (`synth.json`).
#[derive(Serialize)]
struct SynthManifest {
    seed: u64,
    subjects: u32,
    frames_per_subject: u64,
    frame_seed: u64,
    camera: Intrinsics,
    background: bool,
    /// Whose hands (the sampler's population) and whether their scales were spread evenly.
    population: &'static str,
    spread: bool,
    /// The front views' largest out-of-plane tilt, degrees.
    max_tilt_deg: f64,
    /// The pose prior (`gestures`, `wide`).
    prior: &'static str,
    /// `distinct`: frame i of subject k draws its pose and view as frame k·F + i (F frames
    /// per subject); `shared`: as frame i.
    poses: &'static str,
    /// The fit report the hands came from (--from-fit).
    from_fit: Option<String>,
    /// Their views and positions drawn by the sampler instead (--resample-views).
    resample_views: bool,
    /// Per subject (in order): the id and the wrist-to-middle-fingertip length, mm.
    subject_hand_length_mm: Vec<(i32, f64)>,
    cube_edge_mm: f64,
    /// Hand scale s is the total bone length over this (the mean over this export's
    /// subjects), mm.
    scale_reference_mm: f64,
    frames: usize,
    shards: usize,
}

pub fn run(command: DataCommand) -> Result<()> {
    match command {
        DataCommand::Synth(a) => synth(a),
        DataCommand::Stream(a) => kinehand_datagen::stream::run(a),
        DataCommand::Prepare(a) => prepare::run(a),
        DataCommand::Sheet(a) => sheet(a),
        DataCommand::Labels(a) => labels::run(a),
        DataCommand::FakenectDump(a) => fakenect::run(a),
    }
}

fn sheet(args: SheetArgs) -> Result<()> {
    use image::{GenericImage, Rgb, RgbImage};
    use kinehand_data::picture::{crop_picture, draw_points, draw_skeleton};
    use nalgebra::Vector2;
    let cube = CubeConfig::default();
    let n = cube.size_px as u32;
    let tiles = args.count + 1;
    let cols = 4u32;
    let rows = tiles.div_ceil(cols);
    let mut sheet = RgbImage::new(cols * n, rows * n);
    let mut localizer = Localizer::new(LocalizeConfig::default());
    let mut pre = Preprocessor::new(cube);
    let mut crop = Crop::new(cube);
    let grid = |crop: &Crop, p: &Vector3<f64>| {
        let g = crop.geometry.cube_to_grid(&crop.geometry.camera_to_cube(p));
        Vector2::new(g.x, g.y)
    };
    // Tile 0: the real frame, found automatically, its 14 NYU labels as crosses.
    let root = args
        .nyu_root
        .map_or_else(|| kinehand_data::data_path("nyu"), Ok)?;
    let reader =
        kinehand_data::readers::open_dataset(kinehand_hand::joint_map::DatasetFormat::Nyu, &root)?;
    let real = reader.frame(0)?;
    let com = localizer.automatic(&real.frame)?;
    pre.run(&real.frame, &com, &mut crop)?;
    let mut tile = crop_picture(&crop, 1);
    let px: Vec<Vector2<f64>> = real.points.iter().map(|p| grid(&crop, p)).collect();
    draw_points(&mut tile, &px, Rgb([255, 60, 60]));
    sheet.copy_from(&tile, 0, 0)?;
    // Synthetic tiles: NYU's camera, noise and background, the same pre-processing.
    let config = SynthConfig::new(args.seed, Intrinsics::NYU).with_background();
    let mut synth = Synthesizer::new(config)?;
    for k in 1..tiles {
        let f = synth.synth_frame(k % 5, 1, u64::from(k))?;
        let com = localizer.centre_from_joints(&f.frame, &f.joints)?;
        pre.run(&f.frame, &com, &mut crop)?;
        let mut tile = crop_picture(&crop, 1);
        draw_skeleton(&mut tile, &f.joints.map(|j| grid(&crop, &j)));
        sheet.copy_from(&tile, (k % cols) * n, (k / cols) * n)?;
    }
    sheet
        .save(&args.out)
        .with_context(|| format!("cannot write {}", args.out.display()))?;
    println!(
        "wrote {} ({} tiles: NYU frame 1, then {} synthetic)",
        args.out.display(),
        tiles,
        args.count
    );
    Ok(())
}

use kinehand_datagen::{SampleMaker, SUBJECTS_PER_SEED};
const MAX_SEED: u64 = (i32::MAX as u64) / SUBJECTS_PER_SEED as u64 - 1;

fn synth(args: SynthArgs) -> Result<()> {
    // The hands: sampled subjects (k of the seed), or given Λ per frame (--from-fit).
    let given = match &args.from_fit {
        Some(path) => Some(labels::fit_params(path)?),
        None => None,
    };
    let (subjects, frames_per_subject) = match &given {
        Some(g) => (g.len() as u32, 0),
        None => (
            args.subjects.unwrap_or(0),
            args.frames_per_subject.unwrap_or(0),
        ),
    };
    if subjects == 0 || (given.is_none() && frames_per_subject == 0) {
        bail!("--subjects and --frames-per-subject must be at least 1");
    }
    if subjects > SUBJECTS_PER_SEED || args.seed > MAX_SEED {
        bail!("--subjects must be at most {SUBJECTS_PER_SEED} and --seed at most {MAX_SEED} (subject ids are seed·1000 + k in an i32)");
    }
    let mut config = args.scene.config(args.seed)?;
    let intrinsics = config.sampler.intrinsics;
    config.sampler.spread_over = args.spread.then_some(subjects);
    let sampler = FrameSampler::new(config.sampler)?;
    let shapes: Vec<_> = match &given {
        Some(g) => g.iter().map(|frames| frames[0].shape()).collect(),
        None => (0..subjects).map(|k| sampler.shape(args.seed, k)).collect(),
    };
    let reference = shapes.iter().map(|s| s.total_bone_length()).sum::<f64>() / f64::from(subjects);
    // Frame i: (subject, index within the subject).
    let frame_of: Vec<(u32, u64)> = match &given {
        Some(g) => g
            .iter()
            .enumerate()
            .flat_map(|(k, frames)| (0..frames.len() as u64).map(move |i| (k as u32, i)))
            .collect(),
        None => (0..subjects)
            .flat_map(|k| (0..frames_per_subject).map(move |i| (k, i)))
            .collect(),
    };
    let total = frame_of.len() as u64;
    let mut writer = ShardWriter::create(&args.out, args.shard_size)
        .with_context(|| format!("cannot write shards into {}", args.out.display()))?;
    let bar = ProgressBar::new(total);
    bar.set_style(
        ProgressStyle::with_template("{bar:40} {pos}/{len} frames, {per_sec}, eta {eta}")
            .expect("a fixed template"),
    );
    let start = Instant::now();
    let cube = CubeConfig::default();
    // Frames in chunks of a shard: rendered in parallel, written in order.
    let mut next = 0u64;
    while next < total {
        let end = (next + args.shard_size as u64).min(total);
        let samples = (next..end)
            .into_par_iter()
            .map_init(
                || SampleMaker::new(&config, intrinsics, cube),
                |w, i| {
                    let w = w.as_mut().map_err(|e| anyhow::anyhow!("{e}"))?;
                    let (subject, index) = frame_of[i as usize];
                    let id = (args.seed * u64::from(SUBJECTS_PER_SEED) + u64::from(subject)) as i32;
                    let hand = given.as_ref().map(|g| &g[subject as usize][index as usize]);
                    // The sampler draws a pose from (frame seed, index) whatever the subject.
                    let draw = match (&given, args.poses) {
                        (None, PosesArg::Distinct) => {
                            u64::from(subject) * frames_per_subject + index
                        }
                        _ => index,
                    };
                    let reviewed;
                    let hand = match hand {
                        Some(p) if args.resample_views => {
                            reviewed = w.synth.sampler().reviewed(p, args.seed, args.frame_seed, i);
                            Some((&reviewed.0, reviewed.1))
                        }
                        h => h.map(|p| (p, ArmPose::default())),
                    };
                    w.sample(subject, id, args.frame_seed, draw, reference, hand)
                },
            )
            .collect::<Result<Vec<_>>>()?;
        for s in samples {
            writer.push(s)?;
        }
        bar.inc(end - next);
        next = end;
    }
    bar.finish_and_clear();
    let summary = writer.finish()?;
    let seconds = start.elapsed().as_secs_f64();
    let manifest = SynthManifest {
        seed: args.seed,
        subjects,
        frames_per_subject,
        frame_seed: args.frame_seed,
        camera: intrinsics,
        background: args.scene.background,
        population: match &given {
            Some(_) => "from-fit",
            None => config.sampler.population.name(),
        },
        spread: args.spread,
        max_tilt_deg: args.scene.max_tilt_deg(),
        prior: match &given {
            Some(_) => "from-fit",
            None => config.sampler.prior.name(),
        },
        poses: args.poses.name(),
        from_fit: args.from_fit.as_ref().map(|p| p.display().to_string()),
        resample_views: args.resample_views,
        subject_hand_length_mm: shapes
            .iter()
            .enumerate()
            .map(|(k, s)| {
                let id = (args.seed * u64::from(SUBJECTS_PER_SEED) + k as u64) as i32;
                (id, s.hand_length_mm())
            })
            .collect(),
        cube_edge_mm: cube.edge_mm,
        scale_reference_mm: reference,
        frames: summary.samples,
        shards: summary.shards,
    };
    std::fs::write(
        args.out.join("synth.json"),
        serde_json::to_string_pretty(&manifest)? + "\n",
    )?;
    println!(
        "{} frames in {:.1} s ({:.0} frames/s)",
        summary.samples,
        seconds,
        summary.samples as f64 / seconds
    );
    Ok(())
}
