//! `kinehand camera`: depth frames into the service over iceoryx2, the way a camera sends them.
//!
//! - `synth`: a loop of smooth synthetic hand motion with its ground truth. Rendering costs
//!   about 0.4 ms a frame, too slow to keep up with 800+ frames/s live, so the loop is rendered
//!   once at start ([`FrameLoop::synth`]) and sent cyclically with fresh sequence numbers and
//!   capture times stamped at send.
//! - `replay`: the frames of a dataset folder ([`FrameLoop::replay`]), its labels as ground
//!   truth, held in memory for the same reason.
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
    /// A dataset folder's frames, its labels as ground truth.
    Replay(ReplayArgs),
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
    }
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
    send(&frames, &args.stream, &args.rate, &limits)
}

fn replay(args: ReplayArgs) -> Result<()> {
    args.rate.check()?;
    if let Some(s) = args.seconds {
        check_seconds("--seconds", s)?;
    }
    let stop = stop_on_signals()?;
    let frames = FrameLoop::replay(&args.source)?;
    println!("{}", frames.description);
    let limits = Limits {
        seconds: args.seconds,
        // Without --loop: every frame once.
        frames: (!args.repeat).then_some(frames.len() as u64),
        stop: Arc::clone(&stop),
    };
    send(&frames, &args.stream, &args.rate, &limits)
}

/// The send loop of both camera commands, with an answer counter for rate 0.
fn send(frames: &FrameLoop, stream: &StreamArgs, rate: &RateArgs, limits: &Limits) -> Result<()> {
    let mut sender = FrameSender::new(frames, &stream.prefix, stream.stream)?;
    let counter = (rate.rate == 0.0)
        .then(|| AnswerCounter::start(&stream.prefix, stream.stream))
        .transpose()?;
    let pace = match &counter {
        Some(c) => Pace::in_flight(
            rate.in_flight,
            Arc::clone(&c.answered),
            sender.next_sequence(),
        ),
        None => Pace::Fixed { fps: rate.rate },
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
