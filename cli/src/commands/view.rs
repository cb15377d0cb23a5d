//! `kinehand view`: a PNG of a raw frame or of its 176×176 crop with the labelled points
//! projected on it, so a person can look at what the data and the model do. With `--model`
//! the frame also runs through localization, pre-processing and the exported cascade (the
//! estimator the service runs): the estimated skeleton is drawn, the labels as crosses, and
//! the mean error over the dataset's mapped joints is printed.

use crate::args::Format;
use anyhow::{Context, Result};
use clap::{Args, ValueEnum};
use kinehand_data::picture::{crop_picture, depth_picture, draw_estimate};
use kinehand_data::readers::open_dataset;
use kinehand_data::shards::{read_shard, shard_indices};
use kinehand_depth::localize::{LocalizeConfig, Localizer};
use kinehand_depth::preprocess::{Crop, CubeConfig, CubeFrame, Preprocessor};
use kinehand_estimator::{Estimate, Estimator, EstimatorOptions};
use kinehand_hand::fkine::Joints;
use kinehand_hand::joint_map::DatasetFormat;
use nalgebra::{Vector2, Vector3};
use std::path::PathBuf;

#[derive(Clone, Copy, PartialEq, ValueEnum)]
pub enum Locate {
    /// The hand as the closest object.
    Auto,
    /// From the frame's labels (the training-time centre).
    Labels,
}

#[derive(Args)]
pub struct ViewArgs {
    #[arg(long, value_enum, required_unless_present = "shards")]
    format: Option<Format>,
    /// The dataset folder.
    #[arg(long, required_unless_present = "shards")]
    root: Option<PathBuf>,
    /// A shard folder (`data synth` / `data prepare`) instead of a dataset: the stored
    /// 176×176 crop of sample `--frame` with its stored joints.
    #[arg(long, conflicts_with_all = ["root", "format"])]
    shards: Option<PathBuf>,
    /// Frame index (0-based, label order; for `--shards`, counting over all shards).
    #[arg(long, default_value_t = 0)]
    frame: usize,
    /// Show the pre-processed 176×176 crop instead of the raw frame.
    #[arg(long)]
    crop: bool,
    /// How the crop finds the hand.
    #[arg(long, value_enum, default_value = "auto")]
    locate: Locate,
    /// An exported model folder: estimate the pose and draw it.
    #[arg(long)]
    model: Option<PathBuf>,
    /// Screen pixels per crop pixel.
    #[arg(long, default_value_t = 3)]
    scale: u32,
    #[arg(long)]
    out: PathBuf,
}

pub fn run(args: ViewArgs) -> Result<()> {
    if let Some(dir) = &args.shards {
        return view_shard(&args, dir);
    }
    let (Some(format), Some(root)) = (args.format, &args.root) else {
        anyhow::bail!("--format and --root name the dataset (or give --shards)");
    };
    let format: DatasetFormat = format.into();
    let reader = open_dataset(format, root)?;
    let sample = reader.frame(args.frame)?;
    let frame = &sample.frame;
    let k = frame.intrinsics;
    let needs_crop = args.crop || args.model.is_some();
    let crop = if needs_crop {
        let mut localizer = Localizer::new(LocalizeConfig::default());
        let com = match args.locate {
            Locate::Auto => localizer.automatic(frame)?,
            Locate::Labels => localizer.centre_from_joints(frame, &sample.points)?,
        };
        let mut pre = Preprocessor::new(CubeConfig::default());
        let mut crop = Crop::new(CubeConfig::default());
        pre.run(frame, &com, &mut crop)?;
        println!("hand centre {:.1} {:.1} {:.1} mm", com.x, com.y, com.z);
        Some(crop)
    } else {
        None
    };
    let estimate = match (&args.model, &crop) {
        (Some(dir), Some(crop)) => {
            let mut est = Estimator::load(dir, EstimatorOptions::default())
                .with_context(|| format!("cannot load the model in {}", dir.display()))?;
            let mut out = [Estimate::default()];
            est.estimate(&crop.image, &[crop.geometry], &mut out)?;
            let [e] = out;
            let map = format.joint_map();
            let (mut model_points, mut targets) = (Vec::new(), Vec::new());
            map.model_points_into(&e.joints_camera_mm, &mut model_points);
            map.targets_into(&sample.points, &mut targets);
            let errors: Vec<f64> = model_points
                .iter()
                .zip(&targets)
                .map(|(a, b)| (a - b).norm())
                .collect();
            println!(
                "{}: mean error {:.1} mm over the {} mapped joints of {} (max {:.1} mm)",
                est.manifest().variant.title(),
                errors.iter().sum::<f64>() / errors.len() as f64,
                errors.len(),
                format.name(),
                errors.iter().copied().fold(0.0, f64::max)
            );
            Some(e)
        }
        _ => None,
    };
    let img = if let (true, Some(crop)) = (args.crop, &crop) {
        let s = f64::from(args.scale);
        let mut img = crop_picture(crop, args.scale);
        let to_px = |p: &Vector3<f64>| {
            let g = crop.geometry.cube_to_grid(&crop.geometry.camera_to_cube(p));
            Vector2::new(g.x * s, g.y * s)
        };
        draw_estimate(
            &mut img,
            format,
            &sample.points,
            estimate.as_ref().map(|e| &e.joints_camera_mm),
            to_px,
        );
        img
    } else {
        let mut img = depth_picture(frame, None);
        draw_estimate(
            &mut img,
            format,
            &sample.points,
            estimate.as_ref().map(|e| &e.joints_camera_mm),
            |p| {
                let q = k.xyz_to_uvd(p);
                Vector2::new(q.x, q.y)
            },
        );
        img
    };
    img.save(&args.out)
        .with_context(|| format!("cannot write {}", args.out.display()))?;
    println!(
        "wrote {} ({}×{}) of {} frame {} ({})",
        args.out.display(),
        img.width(),
        img.height(),
        format.name(),
        args.frame,
        sample.name
    );
    Ok(())
}

/// One stored sample of a shard folder: its crop, its joints, and the model's estimate.
fn view_shard(args: &ViewArgs, dir: &std::path::Path) -> Result<()> {
    let mut index = args.frame;
    let mut found = None;
    for shard in shard_indices(dir)? {
        let samples = read_shard(dir, shard)?;
        if index < samples.len() {
            found = Some(samples.into_iter().nth(index).expect("index checked"));
            break;
        }
        index -= samples.len();
    }
    let sample = found.with_context(|| {
        format!(
            "{} holds fewer than {} samples",
            dir.display(),
            args.frame + 1
        )
    })?;
    let cube = CubeConfig::default();
    let r = nalgebra::Matrix3::from_fn(|a, b| f64::from(sample.r_cam[a][b]));
    let geometry = CubeFrame {
        com_mm: Vector3::from(sample.com.map(f64::from)),
        r_cam: nalgebra::Rotation3::from_matrix_unchecked(r),
        cube,
    };
    let joints: Joints = std::array::from_fn(|j| {
        geometry.cube_to_camera(&Vector3::from(sample.joints_cube[j].map(f64::from)))
    });
    let crop = Crop {
        geometry,
        image: sample.image,
    };
    let estimate = match &args.model {
        Some(m) => {
            let mut est = Estimator::load(m, EstimatorOptions::default())
                .with_context(|| format!("cannot load the model in {}", m.display()))?;
            let mut out = [Estimate::default()];
            est.estimate(&crop.image, &[crop.geometry], &mut out)?;
            let [e] = out;
            let err: f64 = e
                .joints_camera_mm
                .iter()
                .zip(&joints)
                .map(|(a, b)| (a - b).norm())
                .sum::<f64>()
                / 21.0;
            println!(
                "{}: mean error {err:.1} mm over the 21 joints",
                est.manifest().variant.title()
            );
            Some(e)
        }
        None => None,
    };
    let s = f64::from(args.scale);
    let mut img = crop_picture(&crop, args.scale);
    let to_px = |p: &Vector3<f64>| {
        let g = crop.geometry.cube_to_grid(&crop.geometry.camera_to_cube(p));
        Vector2::new(g.x * s, g.y * s)
    };
    draw_estimate(
        &mut img,
        DatasetFormat::Hands17,
        &joints,
        estimate.as_ref().map(|e| &e.joints_camera_mm),
        to_px,
    );
    img.save(&args.out)
        .with_context(|| format!("cannot write {}", args.out.display()))?;
    println!(
        "wrote {} ({}×{}) of sample {} of {} (subject {})",
        args.out.display(),
        img.width(),
        img.height(),
        args.frame,
        dir.display(),
        sample.subject
    );
    Ok(())
}
