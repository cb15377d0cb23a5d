//! `kinehand watch`: what a stream's consumers get. Subscribes to the results of one stream
//! (and the service's stats) and prints once a second: results per second, end-to-end
//! latency of the ok results (capture → received here, `CLOCK_MONOTONIC`, hdrhistogram),
//! counts per status and the service's mean joint error against the frames' ground truth;
//! at the end a summary table (the [`Watcher`] of the live module, shared with `demo` and `bench`).
//! With `--rerun` (cargo feature `rerun`) it also logs the stream to the Rerun viewer, or with
//! `--save FILE.rrd` into a file (docs/VIEWER.md).

use crate::args::{check_seconds, StreamArgs};
#[cfg(feature = "rerun")]
use crate::live::viewer;
use crate::live::{stop_on_signals, Watcher};
use anyhow::{Context, Result};
use clap::Args;
use kinehand_client::prelude::*;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

#[derive(Args)]
pub struct WatchArgs {
    #[command(flatten)]
    pub stream: StreamArgs,
    /// Stop after this many seconds (default: until Ctrl-C).
    #[arg(long)]
    pub seconds: Option<f64>,
    /// Log the stream to the Rerun viewer (started if none runs; docs/VIEWER.md). Needs a
    /// build with the cargo feature `rerun`.
    #[arg(long)]
    pub rerun: bool,
    /// With --rerun: write the view into this `.rrd` file instead of a viewer.
    #[arg(long, requires = "rerun", value_name = "FILE.rrd")]
    pub save: Option<std::path::PathBuf>,
    /// With --rerun: depth images and crops logged per second at most (joints and series go
    /// in for every result); 0 logs none.
    #[arg(long, requires = "rerun", default_value_t = 15.0)]
    pub image_fps: f64,
}

pub fn run(args: WatchArgs) -> Result<()> {
    if let Some(s) = args.seconds {
        check_seconds("--seconds", s)?;
    }
    let (prefix, stream) = (&args.stream.prefix, args.stream.stream);
    #[cfg(not(feature = "rerun"))]
    if args.rerun {
        anyhow::bail!(
            "--rerun needs a kinehand built with the cargo feature `rerun` \
             (cargo build --release -p kinehand --features rerun; docs/VIEWER.md)"
        );
    }
    #[cfg(feature = "rerun")]
    let mut viewer = if args.rerun {
        anyhow::ensure!(
            args.image_fps.is_finite() && args.image_fps >= 0.0,
            "--image-fps must be 0 or more, got {}",
            args.image_fps
        );
        let target = match &args.save {
            Some(path) => viewer::Target::Save(path.clone()),
            None => viewer::Target::Spawn,
        };
        Some(viewer::Viewer::open(
            prefix,
            stream,
            &target,
            args.image_fps,
        )?)
    } else {
        None
    };
    let stop = stop_on_signals()?;
    let consumer = Consumer::new(prefix, stream)
        .with_context(|| format!("cannot subscribe to prefix {prefix:?} stream {stream}"))?;
    let stats = StatsConsumer::new(prefix).context("cannot subscribe to the service's stats")?;
    println!(
        "watching prefix {prefix:?} stream {stream} (latency: capture → received here, ok results)"
    );
    let mut watcher = Watcher::new();
    let end = args
        .seconds
        .map(|s| Instant::now() + Duration::from_secs_f64(s));
    let mut log_error: Option<anyhow::Error> = None;
    while !stop.load(Ordering::Relaxed) && end.is_none_or(|e| Instant::now() < e) {
        watcher.step(&consumer, Some(&stats), end, &stop, |_r| {
            #[cfg(feature = "rerun")]
            if let (Some(v), None) = (viewer.as_mut(), &log_error) {
                if let Err(e) = v.log(_r, kinehand_proto::monotonic_ns()) {
                    log_error = Some(e);
                }
            }
        })?;
        if let Some(e) = log_error.take() {
            return Err(e.context("logging to Rerun"));
        }
    }
    print!("{}", watcher.total.table(watcher.seconds()));
    #[cfg(feature = "rerun")]
    if let Some(v) = viewer {
        let (results, images) = (v.results, v.images);
        v.finish()?;
        match &args.save {
            Some(path) => println!(
                "rerun: {results} results and {images} images logged into {}",
                path.display()
            ),
            None => println!("rerun: {results} results and {images} images logged to the viewer"),
        }
    }
    Ok(())
}
