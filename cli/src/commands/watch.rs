//! `kinehand watch`: what a stream's consumers get. Subscribes to the results of one stream
//! (and the service's stats) and prints once a second: results per second, end-to-end
//! latency of the ok results (capture → received here, `CLOCK_MONOTONIC`, hdrhistogram),
//! counts per status and the service's mean joint error against the frames' ground truth;
//! at the end a summary table (the [`Watcher`] of the live module, shared with `demo` and `bench`).

use crate::args::{check_seconds, StreamArgs};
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
}

pub fn run(args: WatchArgs) -> Result<()> {
    if let Some(s) = args.seconds {
        check_seconds("--seconds", s)?;
    }
    let stop = stop_on_signals()?;
    let (prefix, stream) = (&args.stream.prefix, args.stream.stream);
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
    while !stop.load(Ordering::Relaxed) && end.is_none_or(|e| Instant::now() < e) {
        watcher.step(&consumer, Some(&stats), end, &stop, |_| {})?;
    }
    print!("{}", watcher.total.table(watcher.seconds()));
    Ok(())
}
