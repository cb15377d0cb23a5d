//! `kinehand fuzz`: structure-aware mutations of valid frames through the real service.
//!
//! Starts its own service the way `bench` does (or `--attach --prefix P`), renders a short loop
//! of valid synthetic frames, and sends `--frames N` frames over iceoryx2, each a valid frame
//! or one mutated by the seeded generator (docs/RELIABILITY.md): header sizes from 0 to past
//! the maximum, payloads one pixel off, NaN / ±inf / 0 / denormal / huge values in every float
//! (intrinsics, depth unit, hint, ground truth), all-zero, all-0xFFFF and random depth, random
//! hints and ground truth, unknown streams and wire versions, capture times in the future. The
//! sequence number and the user tag are the fuzzer's own bookkeeping and stay intact. At most
//! `--in-flight` frames are unanswered at once, so the service's subscriber buffer never
//! overflows and every frame must be answered. Its last line is
//! `fuzz: N sent, N answered (ok A, no-hand B, bad-frame C, late D, model-error E), lost 0, panics 0, service alive, T s`.
//! A panic is a result whose reason says one was caught, or a service log line saying so.

use crate::args::SynthLoopArgs;
use crate::live::FrameLoop;
use crate::live::{resolve_model, wait_for_service, ServiceArgs, ServiceProcess};
use anyhow::{bail, ensure, Context, Result};
use clap::Args;
use kinehand_client::prelude::*;
use kinehand_client::transport::qos;
use kinehand_proto::{HintKind, MAX_HEIGHT, MAX_WIDTH};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use std::path::PathBuf;
use std::time::{Duration, Instant};

#[derive(Args)]
pub struct FuzzArgs {
    /// Frames to send.
    #[arg(long, default_value_t = 10_000)]
    pub frames: u64,
    /// Seed of the mutations (the same seed sends the same frames).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Frames sent but not yet answered, at most.
    #[arg(long, default_value_t = 16)]
    pub in_flight: u64,
    /// How long a frame's answer is waited for before it counts as lost, ms.
    #[arg(long, default_value_t = 10_000)]
    pub grace_ms: u64,
    /// Use a running service (at --prefix) instead of starting one.
    #[arg(long)]
    pub attach: bool,
    /// With --attach: the iceoryx2 prefix of the service.
    #[arg(long, requires = "attach")]
    pub prefix: Option<String>,
    /// The stream to send on.
    #[arg(long, default_value_t = 0)]
    pub stream: u32,
    /// The exported model of the service fuzz starts.
    #[arg(long, default_value = "models/default")]
    pub model: PathBuf,
    #[command(flatten)]
    pub service: ServiceArgs,
}

/// The valid frames the mutations start from.
struct Bases {
    frames: Vec<Vec<u16>>,
    width: u32,
    height: u32,
    intrinsics: (f64, f64, f64, f64),
}

impl Bases {
    fn render() -> Result<Bases> {
        let args = SynthLoopArgs {
            camera: crate::args::Format::Hands17,
            seed: 2,
            subject: 0,
            motion_seed: 0,
            loop_frames: 24,
            key_poses: 3,
            background: true,
            motion_fps: 0.0,
            still: false,
            hands: 1,
            left: false,
            pinch: false,
        };
        let lp = FrameLoop::synth(&args)?;
        let k = lp.intrinsics;
        Ok(Bases {
            frames: (0..lp.len()).map(|i| lp.depth_frame(i).pixels).collect(),
            width: k.width,
            height: k.height,
            intrinsics: (k.fx, k.fy, k.cx, k.cy),
        })
    }
}

/// Special values for a float field.
fn odd_f64(rng: &mut StdRng) -> f64 {
    const ODD: [f64; 11] = [
        f64::NAN,
        f64::INFINITY,
        f64::NEG_INFINITY,
        0.0,
        -0.0,
        5e-324,
        1e-300,
        1e300,
        f64::MAX,
        -1.0,
        1e9,
    ];
    if rng.random_bool(0.2) {
        f64::from_bits(rng.random())
    } else {
        ODD[rng.random_range(0..ODD.len())]
    }
}

fn odd_f32(rng: &mut StdRng) -> f32 {
    const ODD: [f32; 11] = [
        f32::NAN,
        f32::INFINITY,
        f32::NEG_INFINITY,
        0.0,
        -0.0,
        1e-45,
        1e-38,
        1e30,
        f32::MAX,
        -1.0,
        1e-30,
    ];
    if rng.random_bool(0.2) {
        f32::from_bits(rng.random())
    } else {
        ODD[rng.random_range(0..ODD.len())]
    }
}

fn odd_size(rng: &mut StdRng, normal: u32, max: u32) -> u32 {
    let options = [
        0,
        1,
        normal - 1,
        normal + 1,
        max,
        max + 1,
        u32::MAX,
        rng.random(),
    ];
    options[rng.random_range(0..options.len())]
}

/// A width × height within the frame limits holding exactly `n` pixels, if there is one.
fn shape_of(n: u32) -> Option<(u32, u32)> {
    (1..=MAX_WIDTH).find_map(|w| (n % w == 0 && n / w <= MAX_HEIGHT).then_some((w, n / w)))
}

/// What one frame is: its payload size and the header edits.
struct Mutation {
    payload: (u32, u32),
    edit: Vec<Edit>,
    depth: Depth,
}

enum Edit {
    Size(u32, u32),
    Intrinsic(usize, f64),
    DepthUnit(f32),
    Hint(HandHint),
    Truth(u32, Option<usize>, f32),
    Stream(u32),
    WireVersion(u32),
    FutureCapture(u64),
}

enum Depth {
    Base,
    Zero,
    Saturated,
    Random,
}

fn mutation(rng: &mut StdRng, b: &Bases, stream: u32) -> Mutation {
    let (w, h) = (b.width, b.height);
    let mut m = Mutation {
        payload: (w, h),
        edit: Vec::new(),
        depth: Depth::Base,
    };
    if rng.random_bool(0.3) {
        return m; // a valid frame
    }
    for _ in 0..rng.random_range(1..=2) {
        match rng.random_range(0..10) {
            0 => m.edit.push(Edit::Size(
                odd_size(rng, w, MAX_WIDTH),
                odd_size(rng, h, MAX_HEIGHT),
            )),
            1 => {
                // A payload one pixel short of what the header says, or one pixel long (the
                // header claiming a shape of one pixel less).
                if let Some(shape) = shape_of(w * h - 1) {
                    if rng.random_bool(0.5) {
                        m.payload = shape;
                    } else {
                        m.edit.push(Edit::Size(shape.0, shape.1));
                    }
                }
            }
            2 => m
                .edit
                .push(Edit::Intrinsic(rng.random_range(0..4), odd_f64(rng))),
            3 => m.edit.push(Edit::DepthUnit(odd_f32(rng))),
            4 => {
                let kind = HintKind([0, 1, 2, rng.random()][rng.random_range(0..4)]);
                let mut values = [0.0f32; 4];
                for v in &mut values {
                    *v = if rng.random_bool(0.5) {
                        odd_f32(rng)
                    } else {
                        rng.random_range(-1000.0..2000.0)
                    };
                }
                m.edit.push(Edit::Hint(HandHint { kind, values }));
            }
            5 => {
                let present = [0, 1, 1, rng.random()][rng.random_range(0..4)];
                let (at, value) = if rng.random_bool(0.5) {
                    (Some(rng.random_range(0..63)), odd_f32(rng))
                } else {
                    (None, rng.random_range(-500.0..1500.0))
                };
                m.edit.push(Edit::Truth(present, at, value));
            }
            6 => {
                m.depth = match rng.random_range(0..3) {
                    0 => Depth::Zero,
                    1 => Depth::Saturated,
                    _ => Depth::Random,
                }
            }
            7 => m.edit.push(Edit::Stream(
                stream.wrapping_add(rng.random_range(1..u32::MAX)),
            )),
            8 => m.edit.push(Edit::WireVersion(rng.random())),
            _ => m.edit.push(Edit::FutureCapture(if rng.random_bool(0.2) {
                u64::MAX
            } else {
                rng.random_range(2_000_000..1_000_000_000_000)
            })),
        }
    }
    m
}

fn send(
    p: &mut Producer,
    b: &Bases,
    base: usize,
    m: &Mutation,
    rng: &mut StdRng,
    seq: u64,
) -> Result<()> {
    let (pw, ph) = m.payload;
    let mut f = p.loan(pw, ph)?;
    let px = f.pixels_mut();
    let src = &b.frames[base];
    let n = px.len().min(src.len());
    px[..n].copy_from_slice(&src[..n]);
    match m.depth {
        Depth::Base => {}
        Depth::Zero => px.fill(0),
        Depth::Saturated => px.fill(u16::MAX),
        Depth::Random => px.iter_mut().for_each(|v| *v = rng.random()),
    }
    let hd = f.raw_header_mut();
    hd.width = b.width;
    hd.height = b.height;
    hd.sequence = seq;
    hd.user_tag = seq;
    for e in &m.edit {
        match *e {
            Edit::Size(w, h) => (hd.width, hd.height) = (w, h),
            Edit::Intrinsic(i, v) => *[&mut hd.fx, &mut hd.fy, &mut hd.cx, &mut hd.cy][i] = v,
            Edit::DepthUnit(v) => hd.depth_unit_mm = v,
            Edit::Hint(hint) => hd.hint = hint,
            Edit::Truth(present, at, value) => {
                hd.ground_truth.present = present;
                for (k, c) in hd.ground_truth.joints.iter_mut().flatten().enumerate() {
                    *c = if at == Some(k) {
                        value
                    } else {
                        value + k as f32
                    };
                }
            }
            Edit::Stream(s) => hd.stream = s,
            Edit::WireVersion(v) => hd.wire_version = v,
            Edit::FutureCapture(ahead) => hd.capture_ns = monotonic_ns().saturating_add(ahead),
        }
    }
    p.send(f)?;
    Ok(())
}

pub fn run(args: FuzzArgs) -> Result<()> {
    ensure!(args.frames >= 1, "--frames must be at least 1");
    ensure!(
        (1..=qos::FRAMES_SUBSCRIBER_BUFFER as u64 / 2).contains(&args.in_flight),
        "--in-flight must be 1 to {} (half the service's subscriber buffer)",
        qos::FRAMES_SUBSCRIBER_BUFFER / 2
    );
    if args.attach && args.service.is_set() {
        bail!("service options configure the service fuzz starts; with --attach the running service keeps its own");
    }
    let started = Instant::now();
    let (prefix, mut service) = if args.attach {
        let prefix = args.prefix.clone().unwrap_or_else(|| DEFAULT_PREFIX.into());
        (prefix, None)
    } else {
        let model = resolve_model(&args.model)?;
        let prefix = unique_prefix("fuzz");
        (
            prefix.clone(),
            Some(ServiceProcess::start(&model, &prefix, &args.service)?),
        )
    };
    let bases = Bases::render()?;
    let consumer = Consumer::new(&prefix, args.stream)?;
    let (fx, fy, cx, cy) = bases.intrinsics;
    let mut producer = Producer::builder(&prefix)
        .stream(args.stream)
        .max_size(bases.width, bases.height)
        .intrinsics(Intrinsics::new(fx, fy, cx, cy))
        .create()
        .with_context(|| format!("cannot create a producer for prefix {prefix:?}"))?;
    wait_for_service(&producer, &consumer)?;

    let mut rng = StdRng::seed_from_u64(args.seed);
    let mut counts = [0u64; 5];
    let (mut sent, mut answered, mut panics, mut out_of_order) = (0u64, 0u64, 0u64, 0u64);
    let mut next_expected = 0u64;
    let mut last_progress = Instant::now();
    let grace = Duration::from_millis(args.grace_ms);
    let progress = indicatif::ProgressBar::new(args.frames);
    while answered < sent || sent < args.frames {
        while sent < args.frames && sent - answered < args.in_flight {
            let m = mutation(&mut rng, &bases, args.stream);
            let base = rng.random_range(0..bases.frames.len());
            send(&mut producer, &bases, base, &m, &mut rng, sent)?;
            sent += 1;
        }
        match consumer.next(Duration::from_millis(100))?.result() {
            Some(r) => {
                last_progress = Instant::now();
                if r.sequence != next_expected {
                    out_of_order += 1;
                }
                next_expected = r.sequence + 1;
                answered = answered.max(r.sequence + 1);
                let slot = [
                    Status::OK,
                    Status::NO_HAND,
                    Status::BAD_FRAME,
                    Status::LATE,
                    Status::MODEL_ERROR,
                ]
                .iter()
                .position(|&s| s == r.status);
                if let Some(i) = slot {
                    counts[i] += 1;
                }
                if r.reason_text().contains("panicked") {
                    panics += 1;
                }
                progress.set_position(answered);
            }
            None => {
                if last_progress.elapsed() > grace {
                    break;
                }
                if service.as_mut().is_some_and(|s| !s.is_running()) {
                    break;
                }
            }
        }
    }
    progress.finish_and_clear();
    let got: u64 = counts.iter().sum();
    let lost = sent - got.min(sent);
    let alive = match service.as_mut() {
        Some(s) => s.is_running(),
        None => Consumer::new(&prefix, args.stream).is_ok(),
    };
    if let Some(s) = service {
        let log_panics = s.logged_panics();
        panics = panics.max(log_panics);
        s.finish("the service's own summary:", "  ", "fuzz")?;
    }
    if out_of_order > 0 {
        println!("out of order: {out_of_order} results");
    }
    println!(
        "fuzz: {sent} sent, {got} answered (ok {}, no-hand {}, bad-frame {}, late {}, model-error {}), lost {lost}, panics {panics}, service {}, {:.1} s",
        counts[0],
        counts[1],
        counts[2],
        counts[3],
        counts[4],
        if alive { "alive" } else { "dead" },
        started.elapsed().as_secs_f64()
    );
    ensure!(
        lost == 0 && panics == 0 && alive && out_of_order == 0,
        "the service lost frames, panicked, answered out of order or died"
    );
    Ok(())
}
