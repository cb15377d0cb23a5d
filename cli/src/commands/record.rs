//! `kinehand record` and `kinehand recording check`: sessions as MCAP recordings
//! (docs/RECORDING.md).
//!
//! - `record --out F.mcap [--prefix P --stream S] [--seconds N]`: a live stream, beside the
//!   service: every frame as sent and every result, with the model's manifest and what is
//!   known of the service's settings (`--service-config`, the service's stats).
//! - `record --out F.mcap --format F --root DIR [--frames A..B]`: a dataset folder converted,
//!   its labels as ground truth, capture times at a nominal 30 frames/s.
//! - `recording check F.mcap`: reads every message back under this build's schemas; ends with
//!   `recording: N frames, M results, schemas ok`.

use crate::args::{check_seconds, ReplaySource, StreamArgs};
use crate::live::{recording_metadata, resolve_model, stop_on_signals, FrameLoop, Recorder};
use anyhow::{Context, Result};
use clap::{Args, Subcommand};
use kinehand_client::StatsConsumer;
use kinehand_proto::{FrameHeader, GroundTruth};
use kinehand_recording::{model_metadata, RecordingWriter, META_MODEL, META_SERVICE};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

#[derive(Args)]
pub struct RecordArgs {
    /// The recording to write (MCAP).
    #[arg(long)]
    pub out: PathBuf,
    #[command(flatten)]
    pub stream: StreamArgs,
    /// Stop after this many seconds (default: until Ctrl-C).
    #[arg(long)]
    pub seconds: Option<f64>,
    /// The model the service runs: its manifest goes into the recording.
    #[arg(long, default_value = "models/default")]
    pub model: PathBuf,
    /// The service's TOML config, recorded as its settings.
    #[arg(long, value_name = "FILE")]
    pub service_config: Option<PathBuf>,
    /// Convert a dataset folder instead of recording a live stream.
    #[command(flatten)]
    pub dataset: ReplaySource,
}

#[derive(Subcommand)]
pub enum RecordingCommand {
    /// Read a recording back: every message, schema and the metadata.
    Check(CheckArgs),
}

#[derive(Args)]
pub struct CheckArgs {
    pub file: PathBuf,
}

/// After a live recording stops, results of its last frames are waited for this long.
const GRACE: Duration = Duration::from_secs(2);
/// How long a live recording waits for the service's stats (its settings as it reports them).
const STATS_WAIT: Duration = Duration::from_millis(1500);
/// Capture times given to a dataset's frames.
const DATASET_FPS: f64 = 30.0;

pub fn run(args: RecordArgs) -> Result<()> {
    if let Some(s) = args.seconds {
        check_seconds("--seconds", s)?;
    }
    if args.dataset.format.is_some() {
        convert(&args)
    } else {
        live(&args)
    }
}

pub fn run_recording(command: RecordingCommand) -> Result<()> {
    match command {
        RecordingCommand::Check(a) => check(&a.file),
    }
}

/// Writes the model metadata when the model folder is there; says so in the service's.
fn write_model(writer: &mut RecordingWriter, model: &Path) -> Result<()> {
    match resolve_model(model) {
        Ok(dir) => writer.write_metadata(META_MODEL, model_metadata(&dir)?)?,
        Err(e) => writer.write_metadata(
            META_MODEL,
            BTreeMap::from([("unavailable".to_string(), format!("{e:#}"))]),
        )?,
    }
    Ok(())
}

fn live(args: &RecordArgs) -> Result<()> {
    let (prefix, stream) = (&args.stream.prefix, args.stream.stream);
    let stop = stop_on_signals()?;
    let mut writer = RecordingWriter::create(
        &args.out,
        recording_metadata(&format!("live stream {stream}"), prefix, stream),
    )?;
    write_model(&mut writer, &args.model)?;
    // The service's settings as far as a recorder beside it knows them: its stats, and the
    // config file it was given.
    let mut service = BTreeMap::new();
    let stats = StatsConsumer::new(prefix)?;
    match stats.next(STATS_WAIT)?.result() {
        Some(s) => {
            service.insert("workers".into(), s.workers.to_string());
            service.insert("streams".into(), s.streams.to_string());
            service.insert(
                "uptime_s".into(),
                format!("{:.1}", s.uptime_ns as f64 * 1e-9),
            );
        }
        None => {
            service.insert(
                "stats".into(),
                format!(
                    "none within {} ms (is the service running?)",
                    STATS_WAIT.as_millis()
                ),
            );
        }
    }
    drop(stats);
    if let Some(c) = &args.service_config {
        let text =
            std::fs::read_to_string(c).with_context(|| format!("cannot read {}", c.display()))?;
        service.insert("config.toml".into(), text);
    }
    writer.write_metadata(META_SERVICE, service)?;
    let recorder = Recorder::start(prefix, stream, writer, args.out.clone(), GRACE)?;
    println!(
        "recording prefix {prefix:?} stream {stream} into {} (Ctrl-C ends it)",
        args.out.display()
    );
    let started = Instant::now();
    while !stop.load(Ordering::Relaxed)
        && args
            .seconds
            .is_none_or(|s| started.elapsed().as_secs_f64() < s)
    {
        std::thread::sleep(Duration::from_millis(20));
    }
    let report = recorder.finish()?;
    println!("{}", report.describe(&args.out));
    Ok(())
}

/// A dataset folder into a recording: each frame as a producer would send it (sequence i,
/// capture time i / 30 s), its labels as ground truth, no results.
fn convert(args: &RecordArgs) -> Result<()> {
    let frames = FrameLoop::replay(&args.dataset)?;
    println!("{}", frames.description);
    let format = args
        .dataset
        .format
        .map(|f| kinehand_hand::joint_map::DatasetFormat::from(f).name());
    let root = args.dataset.root.as_deref().unwrap_or(Path::new(""));
    let mut writer = RecordingWriter::create(
        &args.out,
        recording_metadata(
            &format!("dataset {} at {}", format.unwrap_or("?"), root.display()),
            "",
            args.stream.stream,
        ),
    )?;
    writer.write_metadata(
        META_SERVICE,
        BTreeMap::from([(
            "none".to_string(),
            "a converted dataset: no service ran".to_string(),
        )]),
    )?;
    let k = frames.intrinsics;
    for i in 0..frames.len() {
        let frame = frames.depth_frame(i);
        let capture_ns = (i as f64 * 1e9 / DATASET_FPS) as u64;
        let mut header = FrameHeader {
            stream: args.stream.stream,
            sequence: i as u64,
            capture_ns,
            user_tag: frames.tag(i),
            width: k.width,
            height: k.height,
            depth_unit_mm: frames.depth_unit_mm as f32,
            ..FrameHeader::default()
        };
        header.set_intrinsics(k.fx, k.fy, k.cx, k.cy);
        header.ground_truth = frames
            .truth(i)
            .copied()
            .map(GroundTruth::new)
            .unwrap_or_default();
        writer.write_frame(&header, &frame.pixels, capture_ns)?;
    }
    let counts = writer.finish()?;
    println!(
        "recorded {} frames into {} (capture times at a nominal {DATASET_FPS} frames/s)",
        counts.frames,
        args.out.display()
    );
    Ok(())
}

fn check(path: &Path) -> Result<()> {
    let report = kinehand_recording::check(path)?;
    for (name, map) in &report.metadata {
        let keys: Vec<String> = map
            .iter()
            .map(|(k, v)| {
                let v = v.lines().next().unwrap_or_default();
                let v = if v.chars().count() > 60 {
                    format!("{}…", v.chars().take(60).collect::<String>())
                } else {
                    v.to_string()
                };
                format!("{k}={v}")
            })
            .collect();
        println!("metadata {name}: {}", keys.join(", "));
    }
    println!(
        "streams {:?}; frames whose payload is not width × height: {}",
        report.streams, report.odd_frames
    );
    println!(
        "recording: {} frames, {} results, schemas ok",
        report.counts.frames, report.counts.results
    );
    Ok(())
}
