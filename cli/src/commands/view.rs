//! `kinehand view`: a PNG of a raw frame or of its 176×176 crop with the labelled points
//! projected on it, so a person can look at what the data (and later the model) do.

use super::Format;
use anyhow::{Context, Result};
use clap::{Args, ValueEnum};
use image::Rgb;
use kinehand_data::localize::{LocalizeConfig, Localizer};
use kinehand_data::picture::{crop_picture, depth_picture, draw_points, draw_skeleton};
use kinehand_data::preprocess::{Crop, CubeConfig, Preprocessor};
use kinehand_data::readers::open_dataset;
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
    #[arg(long, value_enum)]
    format: Format,
    /// The dataset folder.
    #[arg(long)]
    root: PathBuf,
    /// Frame index (0-based, label order).
    #[arg(long, default_value_t = 0)]
    frame: usize,
    /// Show the pre-processed 176×176 crop instead of the raw frame.
    #[arg(long)]
    crop: bool,
    /// How the crop finds the hand.
    #[arg(long, value_enum, default_value = "auto")]
    locate: Locate,
    /// Screen pixels per crop pixel.
    #[arg(long, default_value_t = 3)]
    scale: u32,
    #[arg(long)]
    out: PathBuf,
}

pub fn run(args: ViewArgs) -> Result<()> {
    let format: DatasetFormat = args.format.into();
    let reader = open_dataset(format, &args.root)?;
    let sample = reader.frame(args.frame)?;
    let frame = &sample.frame;
    let k = frame.intrinsics;
    let img = if args.crop {
        let mut localizer = Localizer::new(LocalizeConfig::default());
        let com = match args.locate {
            Locate::Auto => localizer.automatic(frame)?,
            Locate::Labels => localizer.centre_from_joints(frame, &sample.points)?,
        };
        let mut pre = Preprocessor::new(CubeConfig::default());
        let mut crop = Crop::new(CubeConfig::default());
        pre.run(frame, &com, &mut crop)?;
        println!("hand centre {:.1} {:.1} {:.1} mm", com.x, com.y, com.z);
        let s = f64::from(args.scale);
        let mut img = crop_picture(&crop, args.scale);
        let to_px = |p: &Vector3<f64>| {
            let g = crop.geometry.cube_to_grid(&crop.geometry.camera_to_cube(p));
            Vector2::new(g.x * s, g.y * s)
        };
        overlay(&mut img, format, &sample.points, to_px);
        img
    } else {
        let mut img = depth_picture(frame, None);
        overlay(&mut img, format, &sample.points, |p| {
            let q = k.xyz_to_uvd(p);
            Vector2::new(q.x, q.y)
        });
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

/// Labels as a skeleton where the dataset has all 21 joints, else as crosses.
fn overlay(
    img: &mut image::RgbImage,
    format: DatasetFormat,
    points: &[Vector3<f64>],
    to_px: impl Fn(&Vector3<f64>) -> Vector2<f64>,
) {
    let map = format.joint_map();
    if map.entries.len() == 21 {
        let mut joints = [Vector2::zeros(); 21];
        for e in &map.entries {
            let (j, _) = e.model[0];
            joints[j.index()] = to_px(&points[e.dataset[0].0]);
        }
        draw_skeleton(img, &joints);
    } else {
        let px: Vec<Vector2<f64>> = points.iter().map(&to_px).collect();
        draw_points(img, &px, Rgb([255, 60, 60]));
    }
}
