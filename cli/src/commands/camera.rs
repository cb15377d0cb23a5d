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

use super::Format;
use anyhow::{bail, ensure, Context, Result};
use clap::{Args, Subcommand};
use kinehand_client::prelude::*;
use kinehand_client::FrameLoan;
use kinehand_data::readers::{intrinsics_of, ReadError};
use kinehand_depth::{DepthFrame, Intrinsics};
use kinehand_hand::prelude::*;
use kinehand_proto::WireJoints;
use kinehand_synth::{
    subject_shape, ArmPose, Background, FrameSampler, NoiseOptions, RenderOptions, Renderer,
    SamplerConfig, SensorNoise, SynthRng, Wall,
};
use nalgebra::{UnitQuaternion, Vector3};
use std::num::NonZeroU64;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

#[derive(Subcommand)]
pub enum CameraCommand {
    /// Smooth synthetic hand motion (pre-rendered loop) with ground truth on every frame.
    Synth(SynthCameraArgs),
    /// A dataset folder's frames, its labels as ground truth.
    Replay(ReplayArgs),
}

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
    #[arg(long, value_enum, default_value = "hands17")]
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
}

/// How fast to send.
#[derive(Args, Clone)]
pub struct RateArgs {
    /// Frames per second; 0 = as fast as the service answers (at most --in-flight frames
    /// unanswered).
    #[arg(long, default_value_t = 30.0)]
    pub rate: f64,
    /// With --rate 0: frames sent but not yet answered, at most (kept below the service's
    /// 40-frame subscriber buffer, which overwrites its oldest frame when full).
    #[arg(long, default_value_t = 8)]
    pub in_flight: u64,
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
    #[arg(long, value_enum)]
    pub format: Format,
    /// The dataset folder (as for `data prepare`).
    #[arg(long)]
    pub root: PathBuf,
    /// A label file to read instead of the one `--root` holds.
    #[arg(long)]
    pub labels: Option<PathBuf>,
    /// Frames to replay: a half-open range `START..END` of 0-based label lines (default:
    /// all, within the memory limit).
    #[arg(long)]
    pub frames: Option<String>,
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
    let frames = FrameLoop::replay(&args)?;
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

/// A flag that SIGINT and SIGTERM set, so a tool stops cleanly (and tells its child service).
pub fn stop_on_signals() -> Result<Arc<AtomicBool>> {
    let stop = Arc::new(AtomicBool::new(false));
    for signal in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(signal, Arc::clone(&stop))
            .with_context(|| format!("cannot handle signal {signal}"))?;
    }
    Ok(stop)
}

/// One stored frame: the bounding box of its measured pixels (the rest is 0, which a fresh
/// loan already holds), its ground truth and its tag.
struct LoopFrame {
    u0: usize,
    v0: usize,
    width: usize,
    height: usize,
    /// `width × height` pixels of the box, row-major.
    pixels: Vec<u16>,
    truth: Option<WireJoints>,
    tag: u64,
}

/// Frames ready to send, in order.
pub struct FrameLoop {
    pub intrinsics: Intrinsics,
    pub depth_unit_mm: f64,
    frames: Vec<LoopFrame>,
    /// What the frames are, for the tools' output.
    pub description: String,
    /// Loop frames per second of wall time (`--motion-fps`); `None`: one frame per send.
    pub motion_fps: Option<f64>,
}

/// The motion's key poses come from the sampler at these distances, front views only (a
/// hand turning between palm and back toward the camera).
const LOOP_DISTANCE_MM: (f64, f64) = (300.0, 600.0);
const LOOP_VIEW_WEIGHTS: [f64; 3] = [0.5, 0.5, 0.0];
/// The wall of `--background`: this far behind the farthest joint of any key pose.
const WALL_GAP_MM: f64 = 250.0;
/// Sensor-noise stream of the loop's frames (any constant apart from the synth crate's).
const NOISE_STREAM: u64 = 0x6c6f_6f70;
/// Replay keeps its frames in memory; more than this is refused.
const MAX_REPLAY_BYTES: usize = 1 << 30;

impl FrameLoop {
    fn new(intrinsics: Intrinsics, depth_unit_mm: f64) -> Self {
        FrameLoop {
            intrinsics,
            depth_unit_mm,
            frames: Vec::new(),
            description: String::new(),
            motion_fps: None,
        }
    }

    pub fn len(&self) -> usize {
        self.frames.len()
    }

    /// Bytes of stored pixels.
    pub fn bytes(&self) -> usize {
        self.frames.iter().map(|f| f.pixels.len() * 2).sum()
    }

    /// The ground truth of frame `i`.
    pub fn truth(&self, i: usize) -> Option<&WireJoints> {
        self.frames[i].truth.as_ref()
    }

    /// The index of the frame whose tag is `tag` (tags echo back in results' `user_tag`).
    pub fn position_of_tag(&self, tag: u64) -> Option<usize> {
        self.frames.iter().position(|f| f.tag == tag)
    }

    /// Frame `i` as a depth frame again (for pictures).
    pub fn depth_frame(&self, i: usize) -> DepthFrame {
        let f = &self.frames[i];
        let mut out = DepthFrame::empty(self.intrinsics, self.depth_unit_mm);
        let w = self.intrinsics.width as usize;
        for row in 0..f.height {
            let dst = (f.v0 + row) * w + f.u0;
            out.pixels[dst..dst + f.width]
                .copy_from_slice(&f.pixels[row * f.width..(row + 1) * f.width]);
        }
        out
    }

    fn push(&mut self, frame: &DepthFrame, truth: Option<WireJoints>, tag: u64) {
        let (w, h) = (frame.width(), frame.height());
        let (mut u0, mut u1, mut v0, mut v1) = (w, 0, h, 0);
        for (v, row) in frame.pixels.chunks_exact(w).enumerate() {
            if let (Some(a), Some(b)) = (
                row.iter().position(|&d| d != 0),
                row.iter().rposition(|&d| d != 0),
            ) {
                u0 = u0.min(a);
                u1 = u1.max(b + 1);
                v0 = v0.min(v);
                v1 = v + 1;
            }
        }
        let (u0, v0, width, height) = if u1 > u0 {
            (u0, v0, u1 - u0, v1 - v0)
        } else {
            (0, 0, 0, 0) // all zero: sent as such (the service answers bad-frame)
        };
        let mut pixels = Vec::with_capacity(width * height);
        for row in v0..v0 + height {
            pixels.extend_from_slice(&frame.pixels[row * w + u0..row * w + u0 + width]);
        }
        self.frames.push(LoopFrame {
            u0,
            v0,
            width,
            height,
            pixels,
            truth,
            tag,
        });
    }

    /// Copies frame `i` into a fresh (zeroed) loan, with its ground truth and tag.
    fn fill(&self, i: usize, loan: &mut FrameLoan) {
        let f = &self.frames[i];
        let w = self.intrinsics.width as usize;
        let px = loan.pixels_mut();
        for row in 0..f.height {
            let dst = (f.v0 + row) * w + f.u0;
            px[dst..dst + f.width].copy_from_slice(&f.pixels[row * f.width..(row + 1) * f.width]);
        }
        let h = loan.header_mut();
        h.user_tag = f.tag;
        h.ground_truth = f.truth.map(GroundTruth::new).unwrap_or_default();
    }

    /// A smooth loop of one synthetic subject's hand: key poses from the synth crate's
    /// sampler, eased in between (smoothstep: the hand slows into each key pose), rendered
    /// and given sensor noise like `data synth`'s frames. Tags are the loop indices.
    pub fn synth(args: &SynthLoopArgs) -> Result<FrameLoop> {
        ensure!(
            args.loop_frames >= 2,
            "--loop-frames must be at least 2 (got {})",
            args.loop_frames
        );
        ensure!(
            (2..=args.loop_frames).contains(&args.key_poses),
            "--key-poses must be 2 to --loop-frames ({}), got {}",
            args.loop_frames,
            args.key_poses
        );
        ensure!(
            args.seed <= u64::from(u32::MAX) && args.subject < 1000,
            "--seed must fit a subject id (seed·1000 + k) and --subject be below 1000"
        );
        let started = Instant::now();
        let intrinsics = intrinsics_of(args.camera.into());
        let mut config = SamplerConfig::new(intrinsics);
        config.distance_mm = LOOP_DISTANCE_MM;
        config.view_weights = LOOP_VIEW_WEIGHTS;
        let sampler = FrameSampler::new(config)?;
        let shape = subject_shape(args.seed, args.subject);
        let keys: Vec<_> = (0..args.key_poses as u64)
            .map(|k| sampler.sample(args.seed, args.subject, args.motion_seed, k))
            .collect();
        let model = sampler.model();
        let background = args.background.then(|| {
            let far = keys
                .iter()
                .flat_map(|k| model.fkine(&k.params))
                .map(|j| j.z)
                .fold(0.0, f64::max);
            Background {
                wall: Some(Wall::fronto_parallel(far + WALL_GAP_MM)),
                body: None,
            }
        });
        let mut renderer = Renderer::new(intrinsics, RenderOptions::default())?;
        let noise = SensorNoise::new(NoiseOptions::default())?;
        let mut frame = DepthFrame::empty(intrinsics, 1.0);
        let mut out = FrameLoop::new(intrinsics, 1.0);
        let (n, k) = (args.loop_frames, args.key_poses);
        for i in 0..n {
            let u = (i * k) as f64 / n as f64;
            let seg = (u.floor() as usize).min(k - 1);
            let t = u - seg as f64;
            let s = t * t * (3.0 - 2.0 * t);
            let (a, b) = (&keys[seg], &keys[(seg + 1) % k]);
            let params = blend(&a.params, &b.params, s);
            let arm = ArmPose {
                wrist_flexion_rad: lerp(a.arm.wrist_flexion_rad, b.arm.wrist_flexion_rad, s),
                wrist_deviation_rad: lerp(a.arm.wrist_deviation_rad, b.arm.wrist_deviation_rad, s),
            };
            let joints = model.fkine(&params);
            renderer.render_with_arm(&joints, &shape, &arm)?;
            if let Some(bg) = &background {
                bg.composite(renderer.image_mut());
            }
            let mut rng = SynthRng::from_parts(&[
                NOISE_STREAM,
                args.seed,
                u64::from(args.subject),
                args.motion_seed,
                i as u64,
            ]);
            noise.apply(renderer.image(), &mut rng, &mut frame);
            out.push(&frame, Some(to_wire(&joints)), i as u64);
        }
        out.motion_fps = (args.motion_fps > 0.0).then_some(args.motion_fps);
        out.description = format!(
            "synthetic loop: {n} frames ({} MB) of subject {} (seed {}, k {}) moving through {k} key poses (motion seed {}), {}×{} {} camera{}, rendered in {:.2} s",
            out.bytes() / 1_000_000,
            args.seed * 1000 + u64::from(args.subject),
            args.seed,
            args.subject,
            args.motion_seed,
            intrinsics.width,
            intrinsics.height,
            DatasetFormat::from(args.camera).name(),
            if args.background { ", wall behind" } else { "" },
            started.elapsed().as_secs_f64()
        );
        if let Some(fps) = out.motion_fps {
            out.description += &format!(", {:.1} s of motion per loop", out.len() as f64 / fps);
        }
        Ok(out)
    }

    /// The frames of a dataset folder with 21-joint ground truth: the labels themselves
    /// where they are the 21 joints (MSRA, HANDS 2017), else (NYU, ICVL) FKINE of the hand
    /// model fitted to the labels by inverse kinematics, one shape over the selected frames,
    /// as `data prepare` does. Frames without a readable image are skipped and counted.
    /// Tags are the dataset frame indices.
    pub fn replay(args: &ReplayArgs) -> Result<FrameLoop> {
        let started = Instant::now();
        let format: DatasetFormat = args.format.into();
        let reader = super::prepare::open_reader(format, &args.root, args.labels.as_deref())?;
        let len = reader.len();
        ensure!(len > 0, "{} holds no labelled frames", args.root.display());
        let range = match &args.frames {
            Some(t) => super::prepare::parse_range(t, len)?,
            None => 0..len,
        };
        let k = reader.intrinsics();
        let frame_bytes = k.width as usize * k.height as usize * 2;
        if range.len() * frame_bytes > MAX_REPLAY_BYTES {
            bail!(
                "--frames selects {} frames ({} MB); replay holds its frames in memory, at most {} MB: choose a smaller --frames range",
                range.len(),
                range.len() * frame_bytes / 1_000_000,
                MAX_REPLAY_BYTES / 1_000_000
            );
        }
        let map = format.joint_map();
        let labels = reader.labels();
        let (truth, truth_from): (Vec<WireJoints>, String) =
            match super::prepare::label_of_each_joint(&map) {
                Some(idx) => (
                    range
                        .clone()
                        .map(|i| {
                            let pts = labels.frame(i);
                            to_wire(&idx.map(|j| pts[j]))
                        })
                        .collect(),
                    "the 21 labelled joints".into(),
                ),
                None => {
                    let model = HandModel::default();
                    let fitter = Fitter::new(&model, &map, IkConfig::default());
                    let (mut targets, mut buf) = (Vec::new(), Vec::new());
                    for i in range.clone() {
                        map.targets_into(labels.frame(i), &mut buf);
                        targets.extend_from_slice(&buf);
                    }
                    let fit = fitter
                        .fit_frames(&targets, &ShapeMode::Shared)
                        .context("fitting the hand model to the labels")?;
                    let residual =
                        fit.residuals_mm.iter().sum::<f64>() / fit.residuals_mm.len() as f64;
                    (
                        fit.params.iter().map(|p| to_wire(&model.fkine(p))).collect(),
                        format!(
                            "the hand model fitted to the {} labels (IK, one shape; mean residual {residual:.1} mm)",
                            format.name()
                        ),
                    )
                }
            };
        let mut out = FrameLoop::new(k, 1.0);
        let (mut missing, mut unreadable, mut first_skip) = (0usize, 0usize, None);
        for (n, i) in range.clone().enumerate() {
            match reader.frame(i) {
                Ok(sample) => {
                    out.depth_unit_mm = sample.frame.depth_unit_mm;
                    out.push(&sample.frame, Some(truth[n]), i as u64);
                }
                Err(e) => {
                    match e {
                        ReadError::MissingImage { .. } => missing += 1,
                        _ => unreadable += 1,
                    }
                    first_skip.get_or_insert_with(|| e.to_string());
                }
            }
        }
        if out.frames.is_empty() {
            bail!(
                "none of the {} frames {}..{} has a readable image (first: {})",
                range.len(),
                range.start,
                range.end,
                first_skip.unwrap_or_default()
            );
        }
        let skipped = if missing + unreadable > 0 {
            format!(
                "; skipped {missing} without an image and {unreadable} unreadable (first: {})",
                first_skip.unwrap_or_default()
            )
        } else {
            String::new()
        };
        out.description = format!(
            "replay: {} {} frames of {}..{} from {} ({} MB, read in {:.2} s), ground truth: {truth_from}{skipped}",
            out.len(),
            format.name(),
            range.start,
            range.end,
            args.root.display(),
            out.bytes() / 1_000_000,
            started.elapsed().as_secs_f64()
        );
        Ok(out)
    }
}

fn lerp(a: f64, b: f64, s: f64) -> f64 {
    a + (b - a) * s
}

/// Λ between two hands of the same shape: translation and angles linear, the base rotation
/// by slerp (the shorter way round).
fn blend(a: &HandParams, b: &HandParams, s: f64) -> HandParams {
    let mut p = *a;
    for i in (0..3).chain(36..61) {
        p.0[i] = lerp(a.0[i], b.0[i], s);
    }
    let qa = UnitQuaternion::from_scaled_axis(a.base_axis_angle());
    let qb = UnitQuaternion::from_scaled_axis(b.base_axis_angle());
    let q = qa.try_slerp(&qb, s, 1e-9).unwrap_or(qa);
    let r: Vector3<f64> = q.scaled_axis();
    p.0[3..6].copy_from_slice(r.as_slice());
    p
}

fn to_wire(joints: &[Vector3<f64>; 21]) -> WireJoints {
    joints.map(|j| [j.x as f32, j.y as f32, j.z as f32])
}

/// How fast [`FrameSender::run`] sends.
pub enum Pace {
    /// This many frames per second against absolute deadlines.
    Fixed { fps: f64 },
    /// As fast as answered: at most `window` frames sent since `base_sequence` and not yet
    /// counted in `answered` (which counts from when the sender's sequence was
    /// `base_sequence`).
    InFlight {
        window: u64,
        answered: Arc<AtomicU64>,
        base_sequence: u64,
        base_answered: u64,
    },
}

impl Pace {
    /// [`Pace::InFlight`] starting now.
    pub fn in_flight(window: u64, answered: Arc<AtomicU64>, next_sequence: u64) -> Pace {
        let base_answered = answered.load(Ordering::Acquire);
        Pace::InFlight {
            window,
            answered,
            base_sequence: next_sequence,
            base_answered,
        }
    }

    pub fn describe(&self) -> String {
        match self {
            Pace::Fixed { fps } => format!("{fps} frames/s"),
            Pace::InFlight { window, .. } => {
                format!("as fast as answered (at most {window} frames unanswered)")
            }
        }
    }
}

/// When [`FrameSender::run`] stops: whichever comes first.
pub struct Limits {
    pub seconds: Option<f64>,
    pub frames: Option<u64>,
    pub stop: Arc<AtomicBool>,
}

/// What one [`FrameSender::run`] did.
#[derive(Debug, Clone, Copy)]
pub struct SendReport {
    pub sent: u64,
    /// First send to the end of the last.
    pub seconds: f64,
    /// Fixed rate: frame slots skipped because the sender fell more than [`CATCH_UP_LIMIT`]
    /// behind (a camera drops frames rather than bursting).
    pub skipped_slots: u64,
    /// Rate 0: waits for an answer given up after [`IN_FLIGHT_PATIENCE`].
    pub gave_up_waiting: u64,
}

impl SendReport {
    /// Frames per second actually sent.
    pub fn fps(&self) -> f64 {
        if self.seconds > 0.0 {
            self.sent as f64 / self.seconds
        } else {
            0.0
        }
    }

    pub fn describe(&self) -> String {
        let mut s = format!(
            "sent {} frames in {:.2} s ({:.1} frames/s)",
            self.sent,
            self.seconds,
            self.fps()
        );
        if self.skipped_slots > 0 {
            s += &format!(
                ", {} frame slots skipped (sender behind schedule)",
                self.skipped_slots
            );
        }
        if self.gave_up_waiting > 0 {
            s += &format!(
                ", {} times sent without waiting longer for answers",
                self.gave_up_waiting
            );
        }
        s
    }
}

/// With [`Pace::InFlight`]: how long to wait for an answer before sending anyway (answers
/// can be lost, and the window must not stall for good).
pub const IN_FLIGHT_PATIENCE: Duration = Duration::from_millis(200);
/// A fixed-rate sender this far behind its schedule skips the missed frame slots rather than
/// sending them in a burst (longer bursts could overflow the service's 40-frame buffer).
const CATCH_UP_LIMIT: Duration = Duration::from_millis(10);
/// Sleeps end this long before a deadline; the rest is spun (a sleep overshoots by tens of
/// µs even with a 1 µs timer slack on a loaded machine). Short: the capture time is stamped
/// at the send, so a late send costs no measured latency, while spinning costs the CPU the
/// service shares with the camera (at 3000 frames/s a 120 µs spin took a third of a core).
const SPIN_BEFORE_DEADLINE: Duration = Duration::from_micros(30);

/// Sends a [`FrameLoop`] cyclically through a [`Producer`].
pub struct FrameSender<'a> {
    producer: Producer,
    frames: &'a FrameLoop,
    position: usize,
    /// The first send (the motion clock of [`FrameLoop::motion_fps`]).
    first_send: Option<Instant>,
}

impl<'a> FrameSender<'a> {
    pub fn new(frames: &'a FrameLoop, prefix: &str, stream: u32) -> Result<Self> {
        let k = frames.intrinsics;
        let mut producer = Producer::new(prefix, stream, k.width, k.height)
            .with_context(|| format!("cannot create a producer for prefix {prefix:?}"))?;
        producer.set_intrinsics(k.fx, k.fy, k.cx, k.cy);
        producer.set_depth_unit_mm(frames.depth_unit_mm as f32);
        Ok(FrameSender {
            producer,
            frames,
            position: 0,
            first_send: None,
        })
    }

    /// The sequence number the next frame gets.
    pub fn next_sequence(&self) -> u64 {
        self.producer.next_sequence()
    }

    /// Loan, copy the next stored frame, send (capture time stamped at send).
    fn send_one(&mut self) -> Result<u64> {
        let k = self.frames.intrinsics;
        let mut loan = self.producer.loan(k.width, k.height)?;
        if let Some(fps) = self.frames.motion_fps {
            let first = *self.first_send.get_or_insert_with(Instant::now);
            let frame = (first.elapsed().as_secs_f64() * fps) as usize;
            self.position = frame % self.frames.len();
        }
        self.frames.fill(self.position, &mut loan);
        if self.frames.motion_fps.is_none() {
            self.position = (self.position + 1) % self.frames.len();
        }
        Ok(self.producer.send(loan)?)
    }

    /// Sends until a limit is reached, paced by `pace`.
    pub fn run(&mut self, pace: &Pace, limits: &Limits) -> Result<SendReport> {
        // A 1 µs timer slack (default 50 µs) keeps sleeps close to their deadline; failing
        // to set it only costs accuracy.
        let _ = rustix::thread::set_current_timer_slack(NonZeroU64::new(1_000));
        let start = Instant::now();
        let end = limits.seconds.map(|s| start + Duration::from_secs_f64(s));
        let mut report = SendReport {
            sent: 0,
            seconds: 0.0,
            skipped_slots: 0,
            gave_up_waiting: 0,
        };
        let period = match pace {
            Pace::Fixed { fps } => Some(Duration::from_secs_f64(1.0 / fps)),
            Pace::InFlight { .. } => None,
        };
        let mut due = start;
        let mut first_send = None;
        let mut last_send = start;
        loop {
            if limits.stop.load(Ordering::Relaxed)
                || limits.frames.is_some_and(|n| report.sent >= n)
                || end.is_some_and(|e| Instant::now() >= e)
            {
                break;
            }
            match pace {
                Pace::Fixed { .. } => {
                    if end.is_some_and(|e| due >= e) {
                        break;
                    }
                    wait_until(due);
                }
                Pace::InFlight {
                    window,
                    answered,
                    base_sequence,
                    base_answered,
                } => {
                    let waiting_since = Instant::now();
                    loop {
                        let sent = self.next_sequence().wrapping_sub(*base_sequence);
                        let got = answered
                            .load(Ordering::Acquire)
                            .wrapping_sub(*base_answered);
                        if sent.saturating_sub(got) < *window || limits.stop.load(Ordering::Relaxed)
                        {
                            break;
                        }
                        if waiting_since.elapsed() > IN_FLIGHT_PATIENCE {
                            report.gave_up_waiting += 1;
                            break;
                        }
                        std::thread::sleep(Duration::from_micros(20));
                    }
                }
            }
            self.send_one()?;
            last_send = Instant::now();
            first_send.get_or_insert(last_send);
            report.sent += 1;
            if let Some(period) = period {
                // Absolute deadlines: a late wake-up is made up by sending the next frames at
                // once, so the rate holds over any window; beyond CATCH_UP_LIMIT behind, the
                // missed slots are dropped instead (as a camera drops frames).
                due += period;
                if last_send > due + CATCH_UP_LIMIT {
                    let behind = ((last_send - due).as_secs_f64() / period.as_secs_f64()).floor();
                    report.skipped_slots += behind as u64;
                    due += period.mul_f64(behind);
                }
            }
        }
        report.seconds = first_send.map_or(0.0, |f| (last_send - f).as_secs_f64());
        // n frames at a fixed rate span n − 1 periods from first to last send; count the
        // last period too so that fps() is the rate.
        if let Some(p) = period {
            if report.sent > 0 {
                report.seconds += p.as_secs_f64();
            }
        }
        Ok(report)
    }
}

/// Sleeps until just before `due`, then spins to it.
fn wait_until(due: Instant) {
    loop {
        let now = Instant::now();
        if now >= due {
            return;
        }
        let left = due - now;
        if left > SPIN_BEFORE_DEADLINE {
            std::thread::sleep(left - SPIN_BEFORE_DEADLINE);
        } else {
            std::hint::spin_loop();
        }
    }
}

/// Counts the results of a stream on a thread of its own (for [`Pace::InFlight`] when the
/// tool does not consume the results itself).
pub struct AnswerCounter {
    pub answered: Arc<AtomicU64>,
    stop: Arc<AtomicBool>,
    thread: std::thread::JoinHandle<Result<()>>,
}

impl AnswerCounter {
    pub fn start(prefix: &str, stream: u32) -> Result<Self> {
        let consumer = Consumer::new(prefix, stream)?;
        let answered = Arc::new(AtomicU64::new(0));
        let stop = Arc::new(AtomicBool::new(false));
        let (a, s) = (Arc::clone(&answered), Arc::clone(&stop));
        let thread = std::thread::Builder::new()
            .name("answer-counter".into())
            .spawn(move || {
                while !s.load(Ordering::Relaxed) {
                    if consumer.next(Duration::from_millis(50))?.is_some() {
                        a.fetch_add(1, Ordering::AcqRel);
                    }
                }
                Ok(())
            })?;
        Ok(AnswerCounter {
            answered,
            stop,
            thread,
        })
    }

    pub fn stop(self) {
        self.stop.store(true, Ordering::Relaxed);
        let _ = self.thread.join();
    }
}
