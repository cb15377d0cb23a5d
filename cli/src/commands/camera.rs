//! `kinehand camera`: depth frames into the service over iceoryx2, the way a camera sends them.
//!
//! - `synth`: a loop of smooth synthetic hand motion with its ground truth. Rendering costs
//!   about 0.4 ms a frame, too slow to keep up with 800+ frames/s live, so the loop is rendered
//!   once at start ([`FrameLoop::synth`]) and sent cyclically with fresh sequence numbers and
//!   capture times stamped at send.
//! - `replay`: the frames of a recording ([`FrameLoop::from_recording`]) as they were sent,
//!   at a rate or at the recorded times (`--realtime`); or the frames of a dataset folder
//!   ([`FrameLoop::replay`]), its labels as ground truth; held in memory for the same reason.
//!
//! Sending ([`FrameSender`]) is loan, copy the stored frame, send: no allocation per frame.
//! A fixed rate is paced against absolute deadlines (sleep until just before the deadline,
//! then spin); rate 0 sends as fast as the service answers, with at most `--in-flight`
//! frames unanswered ([`Pace::InFlight`]).

use crate::args::{check_seconds, RateArgs, ReplaySource, StreamArgs, SynthLoopArgs};
use crate::live::{stop_on_signals, AnswerCounter, FrameLoop, FrameSender, Limits, Pace};
use anyhow::{ensure, Result};
use clap::{Args, Subcommand};
use std::sync::Arc;

#[derive(Subcommand)]
pub enum CameraCommand {
    /// Smooth synthetic hand motion (pre-rendered loop) with ground truth on every frame.
    Synth(SynthCameraArgs),
    /// A recording's frames as they were sent (`--recording`), or a dataset folder's frames
    /// with its labels as ground truth (`--format`, `--root`).
    Replay(ReplayArgs),
    /// An OpenNI2 depth camera (PrimeSense, Asus Xtion, Orbbec Astra class; build with
    /// `--features openni`).
    Openni(OpenniArgs),
    /// A Kinect v1 through libfreenect, or a fakenect dump (`FAKENECT_PATH`; build with
    /// `--features freenect`).
    Freenect(FreenectArgs),
}

/// How long a real camera may send nothing before the run ends with an error.
#[cfg_attr(not(any(feature = "openni", feature = "freenect")), allow(dead_code))]
const STALL: std::time::Duration = std::time::Duration::from_secs(3);

#[derive(Args)]
#[cfg_attr(not(feature = "openni"), allow(dead_code))]
pub struct OpenniArgs {
    #[command(flatten)]
    pub stream: StreamArgs,
    /// List the devices and exit.
    #[arg(long)]
    pub list: bool,
    /// The device: its URI, or its index in `--list` (default: the first).
    #[arg(long)]
    pub device: Option<String>,
    /// The depth mode, `WxH@FPS` (any part may be `*`; default 640x480@30 where offered).
    #[arg(long)]
    pub mode: Option<String>,
    /// Stop after this many seconds (default: until Ctrl-C).
    #[arg(long)]
    pub seconds: Option<f64>,
    /// Stop after this many frames.
    #[arg(long)]
    pub frames: Option<u64>,
}

#[derive(Args)]
#[cfg_attr(not(feature = "freenect"), allow(dead_code))]
pub struct FreenectArgs {
    #[command(flatten)]
    pub stream: StreamArgs,
    /// The device index.
    #[arg(long, default_value_t = 0)]
    pub device: i32,
    /// Depth intrinsics `fx,fy,cx,cy` (default: the Kinect v1's nominal 575.8, 575.8, 320,
    /// 240; libfreenect does not report them).
    #[arg(long)]
    pub intrinsics: Option<String>,
    /// Stop after this many seconds (default: until Ctrl-C or a dump's end).
    #[arg(long)]
    pub seconds: Option<f64>,
    /// Stop after this many frames.
    #[arg(long)]
    pub frames: Option<u64>,
}

#[derive(Args)]
pub struct SynthCameraArgs {
    #[command(flatten)]
    pub stream: StreamArgs,
    #[command(flatten)]
    pub synth: SynthLoopArgs,
    #[command(flatten)]
    pub rate: RateArgs,
    /// Stop after this many seconds (default: until Ctrl-C).
    #[arg(long, conflicts_with = "frames")]
    pub seconds: Option<f64>,
    /// Stop after this many frames.
    #[arg(long)]
    pub frames: Option<u64>,
}

#[derive(Args)]
pub struct ReplayArgs {
    #[command(flatten)]
    pub stream: StreamArgs,
    #[command(flatten)]
    pub source: ReplaySource,
    /// A recording (`kinehand record`, MCAP) to send again.
    #[arg(long, conflicts_with = "format", required_unless_present = "format")]
    pub recording: Option<std::path::PathBuf>,
    /// With --recording: which of its streams (default: the first frame's).
    #[arg(long, requires = "recording")]
    pub recorded_stream: Option<u32>,
    /// With --recording: send at the recorded capture times instead of --rate.
    #[arg(long, requires = "recording", conflicts_with = "rate")]
    pub realtime: bool,
    #[command(flatten)]
    pub rate: RateArgs,
    /// Start again after the last frame (until --seconds or Ctrl-C).
    #[arg(long = "loop")]
    pub repeat: bool,
    /// Stop after this many seconds.
    #[arg(long)]
    pub seconds: Option<f64>,
}

pub fn run(command: CameraCommand) -> Result<()> {
    match command {
        CameraCommand::Synth(a) => synth(a),
        CameraCommand::Replay(a) => replay(a),
        CameraCommand::Openni(a) => openni(a),
        CameraCommand::Freenect(a) => freenect(a),
    }
}

#[cfg_attr(not(any(feature = "openni", feature = "freenect")), allow(dead_code))]
fn device_limits(seconds: Option<f64>, frames: Option<u64>) -> Result<Limits> {
    if let Some(s) = seconds {
        check_seconds("--seconds", s)?;
    }
    ensure!(frames != Some(0), "--frames must be at least 1");
    Ok(Limits {
        seconds,
        frames,
        stop: stop_on_signals()?,
    })
}

/// Sends a camera's frames and prints what it did.
#[cfg(any(feature = "openni", feature = "freenect"))]
fn run_device(
    source: &mut dyn kinehand_camera::DepthSource,
    stream: &StreamArgs,
    limits: &Limits,
) -> Result<()> {
    println!("camera: {}", source.describe());
    println!(
        "sending to prefix {:?} stream {}",
        stream.prefix, stream.stream
    );
    let report = crate::live::send_camera(source, &stream.prefix, stream.stream, limits)?;
    println!("{}", report.describe());
    Ok(())
}

#[cfg(feature = "openni")]
fn openni(args: OpenniArgs) -> Result<()> {
    use kinehand_camera::openni::{self, ModeRequest, OpenNi, Pick};
    if args.list {
        let devices = openni::list()?;
        if devices.is_empty() {
            anyhow::bail!("openni: no depth camera found (OpenNI2 lists 0 devices)");
        }
        for (i, d) in devices.iter().enumerate() {
            println!(
                "{i}: {} {} ({:04x}:{:04x}) uri {}",
                d.vendor, d.name, d.usb_vendor_id, d.usb_product_id, d.uri
            );
        }
        return Ok(());
    }
    let limits = device_limits(args.seconds, args.frames)?;
    let pick = match &args.device {
        None => Pick::First,
        Some(d) => match d.parse::<usize>() {
            Ok(i) => Pick::Index(i),
            Err(_) => Pick::Uri(d.clone()),
        },
    };
    let request = match &args.mode {
        None => ModeRequest::default(),
        Some(m) => parse_mode(m)?,
    };
    let mut camera = OpenNi::open(&pick, request, STALL)?;
    run_device(&mut camera, &args.stream, &limits)
}

#[cfg(not(feature = "openni"))]
fn openni(_: OpenniArgs) -> Result<()> {
    anyhow::bail!(
        "this kinehand was built without OpenNI2: install libopenni2-dev and build with `cargo build --release -p kinehand --features openni`"
    )
}

/// `WxH@FPS`, any part `*`.
#[cfg(feature = "openni")]
fn parse_mode(text: &str) -> Result<kinehand_camera::openni::ModeRequest> {
    let bad = || anyhow::anyhow!("--mode must be WxH@FPS, any part * (got {text:?})");
    let (size, fps) = text.split_once('@').unwrap_or((text, "*"));
    let (w, h) = size.split_once('x').ok_or_else(bad)?;
    let part = |p: &str| -> Result<Option<u32>> {
        match p.trim() {
            "*" => Ok(None),
            v => v.parse::<u32>().map(Some).map_err(|_| bad()),
        }
    };
    Ok(kinehand_camera::openni::ModeRequest {
        width: part(w)?,
        height: part(h)?,
        fps: part(fps)?,
    })
}

#[cfg(feature = "freenect")]
fn freenect(args: FreenectArgs) -> Result<()> {
    use kinehand_camera::freenect::{Freenect, KINECT_V1_DEPTH};
    let limits = device_limits(args.seconds, args.frames)?;
    let intrinsics = args
        .intrinsics
        .as_deref()
        .map(|t| {
            let v: Vec<f64> = t
                .split(',')
                .map(|x| x.trim().parse::<f64>())
                .collect::<Result<_, _>>()
                .map_err(|_| anyhow::anyhow!("--intrinsics must be fx,fy,cx,cy (got {t:?})"))?;
            ensure!(
                v.len() == 4 && v.iter().all(|x| x.is_finite()) && v[0] > 0.0 && v[1] > 0.0,
                "--intrinsics must be four finite numbers fx,fy,cx,cy with positive focal lengths (got {t:?})"
            );
            Ok(kinehand_depth::Intrinsics {
                fx: v[0],
                fy: v[1],
                cx: v[2],
                cy: v[3],
                ..KINECT_V1_DEPTH
            })
        })
        .transpose()?;
    let mut camera = Freenect::open(args.device, intrinsics, STALL)?;
    run_device(&mut camera, &args.stream, &limits)
}

#[cfg(not(feature = "freenect"))]
fn freenect(_: FreenectArgs) -> Result<()> {
    anyhow::bail!(
        "this kinehand was built without libfreenect: install libfreenect-dev and build with `cargo build --release -p kinehand --features freenect`"
    )
}

fn synth(args: SynthCameraArgs) -> Result<()> {
    args.rate.check()?;
    if let Some(s) = args.seconds {
        check_seconds("--seconds", s)?;
    }
    ensure!(args.frames != Some(0), "--frames must be at least 1");
    let stop = stop_on_signals()?;
    let frames = FrameLoop::synth(&args.synth)?;
    println!("{}", frames.description);
    let limits = Limits {
        seconds: args.seconds,
        frames: args.frames,
        stop: Arc::clone(&stop),
    };
    send(&frames, &args.stream, &args.rate, &limits, None)
}

fn replay(args: ReplayArgs) -> Result<()> {
    args.rate.check()?;
    if let Some(s) = args.seconds {
        check_seconds("--seconds", s)?;
    }
    ensure!(
        !args.realtime || args.recording.is_some(),
        "--realtime needs --recording (a dataset folder has no capture times)"
    );
    let stop = stop_on_signals()?;
    let frames = match &args.recording {
        Some(path) => FrameLoop::from_recording(path, args.recorded_stream)?,
        None => FrameLoop::replay(&args.source)?,
    };
    println!("{}", frames.description);
    let limits = Limits {
        seconds: args.seconds,
        // Without --loop: every frame once.
        frames: (!args.repeat).then_some(frames.len() as u64),
        stop: Arc::clone(&stop),
    };
    let pace = args.realtime.then_some(Pace::Recorded);
    send(&frames, &args.stream, &args.rate, &limits, pace)
}

/// The send loop of both camera commands, with an answer counter for rate 0.
/// `pace` overrides the rate (`--realtime`).
fn send(
    frames: &FrameLoop,
    stream: &StreamArgs,
    rate: &RateArgs,
    limits: &Limits,
    pace: Option<Pace>,
) -> Result<()> {
    let mut sender = FrameSender::new(frames, &stream.prefix, stream.stream)?;
    let counter = (rate.rate == 0.0 && pace.is_none())
        .then(|| AnswerCounter::start(&stream.prefix, stream.stream))
        .transpose()?;
    let pace = match (pace, &counter) {
        (Some(p), _) => p,
        (None, Some(c)) => Pace::in_flight(
            rate.in_flight,
            Arc::clone(&c.answered),
            sender.next_sequence(),
        ),
        (None, None) => Pace::Fixed { fps: rate.rate },
    };
    println!(
        "sending to prefix {:?} stream {} at {}",
        stream.prefix,
        stream.stream,
        pace.describe()
    );
    let report = sender.run(&pace, limits)?;
    if let Some(c) = counter {
        c.stop();
    }
    println!("{}", report.describe());
    Ok(())
}
