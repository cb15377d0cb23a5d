//! `kinehand data fakenect-dump`: a fakenect dump (libfreenect's replay format) from a dataset
//! folder's frames or a recording's, so `camera freenect` runs through the real libfreenect
//! API without a Kinect (`LD_LIBRARY_PATH=/usr/lib/x86_64-linux-gnu/fakenect
//! FAKENECT_PATH=DIR`). Depth becomes the Kinect v1's raw 11-bit disparity
//! (`kinehand_camera::fakenect`); fakenect plays 640 × 480 only.

use crate::args::ReplaySource;
use crate::live::FrameLoop;
use anyhow::{ensure, Context, Result};
use clap::Args;
use kinehand_camera::fakenect::DumpWriter;
use std::path::PathBuf;

#[derive(Args)]
pub struct FakenectDumpArgs {
    /// The dump folder to write (created).
    #[arg(long)]
    pub out: PathBuf,
    #[command(flatten)]
    pub dataset: ReplaySource,
    /// Frames of a recording instead of a dataset folder.
    #[arg(long, conflicts_with = "format", required_unless_present = "format")]
    pub recording: Option<PathBuf>,
    /// Each frame this many times in a row.
    #[arg(long, default_value_t = 1)]
    pub repeat: u32,
    /// Frames per second of the dump's times (fakenect sleeps their differences).
    #[arg(long, default_value_t = 30.0)]
    pub fps: f64,
}

pub fn run(args: FakenectDumpArgs) -> Result<()> {
    ensure!(args.repeat >= 1, "--repeat must be at least 1");
    ensure!(
        args.fps.is_finite() && args.fps > 0.0 && args.fps <= 1000.0,
        "--fps must be in (0, 1000] (got {})",
        args.fps
    );
    let frames = match &args.recording {
        Some(path) => FrameLoop::from_recording(path, None)?,
        None => FrameLoop::replay(&args.dataset)?,
    };
    println!("{}", frames.description);
    let k = frames.intrinsics;
    ensure!(
        (k.width, k.height) == (640, 480),
        "fakenect plays 640×480 frames only; these are {}×{}",
        k.width,
        k.height
    );
    let mut dump = DumpWriter::create(&args.out)
        .with_context(|| format!("cannot create {}", args.out.display()))?;
    let mut n = 0u64;
    for i in 0..frames.len() {
        let frame = frames.depth_frame(i);
        for _ in 0..args.repeat {
            let t = n as f64 / args.fps;
            // A stand-in for the Kinect's frame clock: increasing, as fakenect expects.
            let timestamp = (n as u32).wrapping_mul(2_000_000);
            dump.write_depth(&frame.pixels, frames.depth_unit_mm, t, timestamp)
                .with_context(|| format!("cannot write into {}", args.out.display()))?;
            n += 1;
        }
    }
    let written = dump.finish()?;
    println!(
        "fakenect dump: {written} frames into {} ({} s at {} frames/s); play it with LD_LIBRARY_PATH=/usr/lib/x86_64-linux-gnu/fakenect FAKENECT_PATH={} kinehand camera freenect",
        args.out.display(),
        written as f64 / args.fps,
        args.fps,
        args.out.display()
    );
    Ok(())
}
