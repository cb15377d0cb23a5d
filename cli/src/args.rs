//! Argument types and checks that several commands share, so that no command imports
//! another: the dataset format, the stream, the synthetic loop, the rate, a dataset to replay,
//! the population, and the range parsers.

use anyhow::{bail, ensure, Context, Result};
use clap::Args;
use kinehand_client::prelude::*;
use kinehand_hand::joint_map::DatasetFormat;
use std::ops::Range;
use std::path::PathBuf;

pub use kinehand_datagen::args::{Format, PopulationArg};

/// Which service and stream.
#[derive(Args, Clone)]
pub struct StreamArgs {
    /// iceoryx2 service-name prefix of the service.
    #[arg(long, default_value = DEFAULT_PREFIX)]
    pub prefix: String,
    /// Stream id.
    #[arg(long, default_value_t = 0)]
    pub stream: u32,
}

/// The synthetic loop: which hand, which camera, how it moves.
#[derive(Args, Clone)]
pub struct SynthLoopArgs {
    /// The sensor to simulate (its intrinsics; hands17 and nyu are 640×480).
    #[arg(id = "sensor", long = "sensor", value_enum, default_value = "hands17")]
    pub camera: Format,
    /// Subject seed, as `data synth --seed`: subject k of seed S is always the same hand
    /// (id S·1000 + k). The default model was trained on seed 1.
    #[arg(long, default_value_t = 2)]
    pub seed: u64,
    /// Subject k of the seed.
    #[arg(long, default_value_t = 0)]
    pub subject: u32,
    /// Seed of the key poses the hand moves through.
    #[arg(long, default_value_t = 0)]
    pub motion_seed: u64,
    /// Frames in the pre-rendered loop (memory: the hand's box, about 100 kB each at 640×480;
    /// 600 kB each with --background). More frames per key pose: slower motion per frame.
    #[arg(long, default_value_t = 600)]
    pub loop_frames: usize,
    /// Key poses in the loop; the motion eases between consecutive ones and the last leads
    /// back to the first.
    #[arg(long, default_value_t = 5)]
    pub key_poses: usize,
    /// A flat wall behind the hand (the loop then fills every pixel).
    #[arg(long)]
    pub background: bool,
    /// Loop frames per second of motion: the frame sent is the one of the time since the
    /// first send, whatever the rate, so the hand moves at the same physical speed at 30 or
    /// 1500 FPS (the default: 600 frames, one key pose a second). 0: one loop frame per send.
    #[arg(long, default_value_t = 120.0)]
    pub motion_fps: f64,
    /// Hold the first key pose for the whole loop (a still hand; the sensor noise still
    /// changes every frame).
    #[arg(long)]
    pub still: bool,
    /// Hands in view: 1, or 2 (the subject's right and left hands, apart, near each other and
    /// one partly in front of the other in turn).
    #[arg(long, default_value_t = 1)]
    pub hands: usize,
    /// With one hand: a left hand (the mirror image of the subject's right) instead.
    #[arg(long)]
    pub left: bool,
    /// Key poses alternate an open hand and a pinch (thumb tip on index tip).
    #[arg(long)]
    pub pinch: bool,
}

/// How fast to send.
#[derive(Args, Clone)]
pub struct RateArgs {
    /// Frames per second; 0 = as fast as the service answers (at most --in-flight frames
    /// unanswered).
    #[arg(long, default_value_t = 30.0)]
    pub rate: f64,
    /// With --rate 0: frames sent but not yet answered, at most (kept below the service's
    /// 128-frame subscriber buffer, which overwrites its oldest frame when full).
    #[arg(long, default_value_t = 8)]
    pub in_flight: u64,
}

/// A dataset folder's reader, with its own or the given label file, the error naming both.
pub fn open_dataset(
    format: DatasetFormat,
    root: &std::path::Path,
    labels: Option<&std::path::Path>,
) -> Result<Box<dyn kinehand_data::readers::DatasetReader>> {
    kinehand_data::readers::open_dataset_from(format, root, labels).with_context(|| {
        format!(
            "cannot open the {} dataset at {}",
            format.name(),
            root.display()
        )
    })
}

/// A dataset folder to replay (or convert).
#[derive(Args, Clone)]
pub struct ReplaySource {
    /// The dataset's format.
    #[arg(long, value_enum, requires = "root")]
    pub format: Option<Format>,
    /// The dataset folder (as for `data prepare`).
    #[arg(long, requires = "format")]
    pub root: Option<PathBuf>,
    /// A label file to read instead of the one `--root` holds.
    #[arg(long, requires = "format")]
    pub labels: Option<PathBuf>,
    /// Frames to replay: a half-open range `START..END` of 0-based label lines (default:
    /// all, within the memory limit).
    #[arg(long, requires = "format")]
    pub frames: Option<String>,
}

impl RateArgs {
    /// Rejects a negative, non-finite or absurd rate and an empty in-flight window.
    pub fn check(&self) -> Result<()> {
        check_rate(self.rate)?;
        ensure!(self.in_flight >= 1, "--in-flight must be at least 1");
        Ok(())
    }
}

/// Most frames per second any tool offers: far above what pacing or the transport can do.
pub const MAX_RATE: f64 = 1_000_000.0;

pub fn check_rate(rate: f64) -> Result<()> {
    ensure!(
        rate.is_finite() && (0.0..=MAX_RATE).contains(&rate),
        "rate {rate} must be 0 (as fast as answered) or a positive number of frames per second up to {MAX_RATE}"
    );
    Ok(())
}

pub fn check_seconds(name: &str, s: f64) -> Result<()> {
    ensure!(
        s.is_finite() && s > 0.0,
        "{name} {s} must be a positive number of seconds"
    );
    Ok(())
}

/// Parses `START..END` (half-open, within `len` frames).
pub fn parse_range(text: &str, len: usize) -> Result<Range<usize>> {
    let (a, b) = text
        .trim()
        .split_once("..")
        .with_context(|| format!("--frames '{text}' is not of the form START..END"))?;
    let a: usize = a
        .trim()
        .parse()
        .with_context(|| format!("bad start in --frames '{text}'"))?;
    let b: usize = b
        .trim()
        .parse()
        .with_context(|| format!("bad end in --frames '{text}'"))?;
    if a >= b || b > len {
        bail!("--frames {a}..{b} is empty or outside the dataset's {len} frames");
    }
    Ok(a..b)
}

/// Parse `a..b,c..d` into ranges covering frames in order.
pub fn parse_subjects(text: &str, frames: usize) -> Result<Vec<std::ops::Range<usize>>> {
    let mut out = Vec::new();
    for part in text.split(',') {
        let (a, b) = part
            .trim()
            .split_once("..")
            .with_context(|| format!("subject range '{part}' is not of the form START..END"))?;
        let a: usize = a
            .trim()
            .parse()
            .with_context(|| format!("bad start in '{part}'"))?;
        let b: usize = b
            .trim()
            .parse()
            .with_context(|| format!("bad end in '{part}'"))?;
        if a >= b || b > frames {
            bail!("subject range {a}..{b} is empty or outside the {frames} frames");
        }
        if let Some(prev) = out.last() {
            let prev: &std::ops::Range<usize> = prev;
            if a < prev.end {
                bail!(
                    "subject range {a}..{b} overlaps {}..{}",
                    prev.start,
                    prev.end
                );
            }
        }
        out.push(a..b);
    }
    Ok(out)
}
