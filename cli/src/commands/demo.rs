//! `kinehand demo`: the live service demo (the main job). Starts `kinehand-service` on the
//! default model under a prefix of its own, a synthetic camera (this process, a thread) and a
//! watcher (this process, the main thread); after `--seconds` it stops the camera, waits for
//! the last answers, stops the service with SIGTERM, prints the summary (frames, rate,
//! latency percentiles, statuses, the error against ground truth) and writes PNG snapshots:
//! the depth frame in grey, the service's estimated skeleton, the ground truth as crosses.

use crate::args::{check_rate, check_seconds, SynthLoopArgs};
use crate::live::{resolve_model, wait_for_service, ServiceArgs, ServiceProcess};
use crate::live::{stop_on_signals, FrameLoop, FrameSender, Limits, Pace};
use crate::live::{HandsTally, Recorder, Watcher};
use anyhow::{ensure, Context, Result};
use clap::Args;
use kinehand_client::prelude::*;
use kinehand_data::picture::depth_picture;
use kinehand_hand::joint_map::DatasetFormat;
use nalgebra::{Vector2, Vector3};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

#[derive(Args)]
pub struct DemoArgs {
    /// How long the camera sends, seconds.
    #[arg(long, default_value_t = 10.0)]
    pub seconds: f64,
    /// Camera frames per second; 0 = as fast as the service answers.
    #[arg(long, default_value_t = 200.0)]
    pub rate: f64,
    /// With --rate 0: frames sent but not yet answered, at most (kept below the service's
    /// 128-frame subscriber buffer, which overwrites its oldest frame when full).
    #[arg(long, default_value_t = 8)]
    pub in_flight: u64,
    /// The exported model (relative paths also resolve against the workspace root).
    #[arg(long, default_value = "models/default")]
    pub model: PathBuf,
    /// Where the PNG snapshots go.
    #[arg(long, default_value = "target/demo")]
    pub out: PathBuf,
    /// Snapshots to write, spread over the run.
    #[arg(long, default_value_t = 4)]
    pub snapshots: usize,
    /// The camera: the synthetic loop, or a real one (a build with `--features openni` or
    /// `--features freenect`; a fakenect dump through `freenect`).
    #[arg(long, value_enum, default_value = "synth")]
    pub camera: DemoCamera,
    /// Record the demo's stream (frames, results, the service's settings, the model) into
    /// this MCAP file (`kinehand recording check` reads it back).
    #[arg(long, value_name = "FILE.mcap")]
    pub record: Option<PathBuf>,
    #[command(flatten)]
    pub synth: SynthLoopArgs,
    #[command(flatten)]
    pub service: ServiceArgs,
}

#[derive(Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum DemoCamera {
    Synth,
    Openni,
    Freenect,
}

/// After the camera stops, answers still on their way are waited for this long at most.
const GRACE: Duration = Duration::from_secs(2);

pub fn run(args: DemoArgs) -> Result<()> {
    check_seconds("--seconds", args.seconds)?;
    check_rate(args.rate)?;
    ensure!(args.in_flight >= 1, "--in-flight must be at least 1");
    ensure!(
        args.snapshots <= 100,
        "--snapshots must be at most 100 (got {})",
        args.snapshots
    );
    let model = resolve_model(&args.model)?;
    let stop = stop_on_signals()?;
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("cannot create {}", args.out.display()))?;
    let prefix = unique_prefix("demo");
    println!(
        "kinehand demo: model {}, iceoryx2 prefix {prefix}",
        model.display()
    );
    if args.camera != DemoCamera::Synth {
        return with_device(&args, &model, &prefix, &stop);
    }

    // The loop renders while the service loads its model. The service is started from this
    // (the main) thread: it gets SIGTERM when this thread ends.
    let (frames, service) = std::thread::scope(|s| {
        let render = s.spawn(|| FrameLoop::synth(&args.synth));
        let service = ServiceProcess::start(&model, &prefix, &args.service);
        (render.join().expect("the render thread"), service)
    });
    let service = service?;
    let frames = frames?;
    println!("camera: {}", frames.description);
    println!(
        "service: {} (pid {}): {}",
        service.program,
        service.pid(),
        service
            .serving_line()
            .unwrap_or_else(|| "its settings line was not logged".into())
    );

    let consumer = Consumer::new(&prefix, 0)?;
    let recorder = args
        .record
        .as_ref()
        .map(|path| start_recorder(path, &prefix, &model, &service, &args.service))
        .transpose()?;
    let mut sender = FrameSender::new(&frames, &prefix, 0)?;
    wait_for_service(sender.producer(), &consumer)?;
    let answered = Arc::new(AtomicU64::new(0));
    let pace = if args.rate > 0.0 {
        Pace::Fixed { fps: args.rate }
    } else {
        Pace::in_flight(
            args.in_flight,
            Arc::clone(&answered),
            sender.next_sequence(),
        )
    };
    println!(
        "camera sends for {} s at {}; latency below is capture → received by the watcher (ok results)",
        args.seconds,
        pace.describe()
    );
    let limits = Limits {
        seconds: Some(args.seconds),
        frames: None,
        stop: Arc::clone(&stop),
    };
    let camera_done = AtomicBool::new(false);
    let mut watcher = Watcher::new();
    let started = Instant::now();
    let mut snapshots: Vec<PoseResult> = Vec::with_capacity(args.snapshots);
    let mut hands = HandsTally::default();
    let several = args.synth.hands > 1 || args.synth.left;
    let mut on_result = |r: &PoseResult| {
        answered.fetch_add(1, Ordering::AcqRel);
        if let Some(i) = frames.position_of_tag(r.user_tag) {
            hands.add(r, frames.hand_truths(i));
        }
        // Snapshot k: the first result with a pose and its error after (k + ½)/n of the run.
        let k = snapshots.len();
        if k < args.snapshots && scored(r).is_some() {
            let due = args.seconds * (k as f64 + 0.5) / args.snapshots as f64;
            if started.elapsed().as_secs_f64() >= due {
                snapshots.push(*r);
            }
        }
    };
    let report = std::thread::scope(|s| -> Result<_> {
        let camera = s.spawn(|| {
            let r = sender.run(&pace, &limits);
            camera_done.store(true, Ordering::Release);
            r
        });
        while !camera_done.load(Ordering::Acquire) {
            watcher.step(&consumer, None, None, &stop, &mut on_result)?;
        }
        camera.join().expect("the camera thread")
    })?;
    // The answers still on their way.
    let drain = Instant::now();
    while watcher.total.received() < report.sent && drain.elapsed() < GRACE {
        watcher.step(&consumer, None, None, &stop, &mut on_result)?;
    }
    let seconds = started.elapsed().as_secs_f64();
    let unanswered = report.sent.saturating_sub(watcher.total.received());

    println!();
    println!(
        "kinehand demo summary: camera {}, {unanswered} of them unanswered {:.0} s after the last",
        report.describe(),
        GRACE.as_secs_f64()
    );
    print!("{}", watcher.total.table(seconds));
    println!("  {}", hands.details());
    if !several {
        println!("  {}", hands.line());
    }
    if let Some(r) = recorder {
        let path = r.path.clone();
        println!("  {}", r.finish()?.describe(&path));
    }
    let exit = service.finish("  the service's own summary:", "    ", "demo")?;
    println!(
        "  service exit: {}{}",
        exit.status,
        if exit.killed {
            " (killed: it did not stop on SIGTERM in time)"
        } else {
            ""
        }
    );

    // Snapshots: the frame as sent, the estimate and the ground truth.
    for (n, r) in snapshots.iter().enumerate() {
        let Some(i) = frames.position_of_tag(r.user_tag) else {
            continue;
        };
        let Some(truth) = frames.truth(i) else {
            continue;
        };
        let Some((estimate, error)) = scored(r) else {
            continue;
        };
        let path = args.out.join(format!("snapshot-{}.png", n + 1));
        snapshot(&frames, i, truth, estimate)
            .save(&path)
            .with_context(|| format!("cannot write {}", path.display()))?;
        println!(
            "wrote {}: frame {} (loop frame {i}), estimate as the skeleton, ground truth as white crosses, mean joint error {:.1} mm",
            path.display(),
            r.sequence,
            error
        );
    }
    if snapshots.len() < args.snapshots {
        println!(
            "{} of {} snapshots written: too few ok results with ground truth",
            snapshots.len(),
            args.snapshots
        );
    }
    if several {
        // The last line: what `--hands 2` is judged by.
        println!("{}", hands.line());
    }
    Ok(())
}

/// The hand of a result the service scored against the frame's ground truth (with two
/// hands, the labelled one), and its error.
fn scored(r: &PoseResult) -> Option<(&kinehand_proto::WireJoints, f32)> {
    r.hands().find_map(|h| h.gt_error_mm.map(|e| (h.joints, e)))
}

/// A real camera (opened first, so that no camera fails before the service starts).
fn open_device(kind: DemoCamera) -> Result<Box<dyn kinehand_camera::DepthSource + Send>> {
    let stall = Duration::from_secs(3);
    match kind {
        #[cfg(feature = "openni")]
        DemoCamera::Openni => Ok(Box::new(kinehand_camera::openni::OpenNi::open(
            &kinehand_camera::openni::Pick::First,
            Default::default(),
            stall,
        )?)),
        #[cfg(feature = "freenect")]
        DemoCamera::Freenect => Ok(Box::new(kinehand_camera::freenect::Freenect::open(
            0, None, stall,
        )?)),
        other => {
            let _ = stall;
            let name = if other == DemoCamera::Openni {
                "openni"
            } else {
                "freenect"
            };
            anyhow::bail!(
                "this kinehand was built without {name}: build with `cargo build --release -p kinehand --features {name}`"
            )
        }
    }
}

/// The demo on a real camera: no ground truth, so no error and no snapshots.
fn with_device(
    args: &DemoArgs,
    model: &std::path::Path,
    prefix: &str,
    stop: &Arc<AtomicBool>,
) -> Result<()> {
    let mut device = open_device(args.camera)?;
    println!("camera: {}", device.describe());
    let service = ServiceProcess::start(model, prefix, &args.service)?;
    println!(
        "service: {} (pid {}): {}",
        service.program,
        service.pid(),
        service.serving_line().unwrap_or_default()
    );
    let consumer = Consumer::new(prefix, 0)?;
    let recorder = args
        .record
        .as_ref()
        .map(|path| start_recorder(path, prefix, model, &service, &args.service))
        .transpose()?;
    let limits = Limits {
        seconds: Some(args.seconds),
        frames: None,
        stop: Arc::clone(stop),
    };
    let camera_done = AtomicBool::new(false);
    let mut watcher = Watcher::new();
    let started = Instant::now();
    let report = std::thread::scope(|s| -> Result<_> {
        let camera = s.spawn(|| {
            let r = crate::live::send_camera(&mut *device, prefix, 0, &limits);
            camera_done.store(true, Ordering::Release);
            r
        });
        while !camera_done.load(Ordering::Acquire) {
            watcher.step(&consumer, None, None, stop, |_: &PoseResult| {})?;
        }
        camera.join().expect("the camera thread")
    })?;
    let drain = Instant::now();
    while watcher.total.received() < report.sent && drain.elapsed() < GRACE {
        watcher.step(&consumer, None, None, stop, |_: &PoseResult| {})?;
    }
    println!();
    println!("kinehand demo summary: camera {}", report.describe());
    print!("{}", watcher.total.table(started.elapsed().as_secs_f64()));
    if let Some(r) = recorder {
        let path = r.path.clone();
        println!("  {}", r.finish()?.describe(&path));
    }
    let exit = service.finish("  the service's own summary:", "    ", "demo")?;
    println!("  service exit: {}", exit.status);
    Ok(())
}

/// A recorder of the demo's stream, with the service's settings as it logged them, the
/// options it was started with, and the model's manifest.
fn start_recorder(
    path: &std::path::Path,
    prefix: &str,
    model: &std::path::Path,
    service: &ServiceProcess,
    options: &ServiceArgs,
) -> Result<Recorder> {
    use kinehand_recording::{model_metadata, RecordingWriter, META_MODEL, META_SERVICE};
    let mut writer = RecordingWriter::create(
        path,
        crate::live::recording_metadata("kinehand demo (synthetic camera)", prefix, 0),
    )?;
    let mut settings = std::collections::BTreeMap::from([
        (
            "serving".to_string(),
            service.serving_line().unwrap_or_default(),
        ),
        ("program".to_string(), service.program.clone()),
        ("options".to_string(), options.describe()),
    ]);
    if let Some(c) = &options.service_config {
        let text =
            std::fs::read_to_string(c).with_context(|| format!("cannot read {}", c.display()))?;
        settings.insert("config.toml".to_string(), text);
    }
    writer.write_metadata(META_SERVICE, settings)?;
    writer.write_metadata(META_MODEL, model_metadata(model)?)?;
    println!("recording the stream into {}", path.display());
    Recorder::start(prefix, 0, writer, path.to_path_buf(), GRACE)
}

/// Screen size of a snapshot's longer side, pixels (the hand's region, enlarged).
const SNAPSHOT_PX: u32 = 480;

/// Loop frame `i` around the hand: depth in grey (contrast from the hand's depth range), the
/// estimate as a skeleton and the ground truth as crosses (`view`'s drawing), enlarged.
fn snapshot(
    frames: &FrameLoop,
    i: usize,
    truth: &kinehand_proto::WireJoints,
    estimate: &kinehand_proto::WireJoints,
) -> image::RgbImage {
    let k = frames.intrinsics;
    let v3 = |p: &[f32; 3]| Vector3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2]));
    let truth: Vec<Vector3<f64>> = truth.iter().map(v3).collect();
    let estimate = estimate.map(|j| v3(&j));
    // The region: the ground truth's image box with a margin, square where it fits.
    let uv: Vec<Vector3<f64>> = truth.iter().map(|p| k.xyz_to_uvd(p)).collect();
    let (mut u0, mut u1, mut v0, mut v1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for p in &uv {
        (u0, u1, v0, v1) = (u0.min(p.x), u1.max(p.x), v0.min(p.y), v1.max(p.y));
    }
    let side = (u1 - u0).max(v1 - v0) + 80.0;
    let (cu, cv) = ((u0 + u1) / 2.0, (v0 + v1) / 2.0);
    let (w, h) = (f64::from(k.width), f64::from(k.height));
    let x0 = (cu - side / 2.0).clamp(0.0, w - 1.0) as u32;
    let y0 = (cv - side / 2.0).clamp(0.0, h - 1.0) as u32;
    let cw = (side as u32).clamp(1, k.width - x0);
    let ch = (side as u32).clamp(1, k.height - y0);
    let (z0, z1) = uv
        .iter()
        .fold((f64::MAX, f64::MIN), |(a, b), p| (a.min(p.z), b.max(p.z)));
    let full = depth_picture(&frames.depth_frame(i), Some((z0 - 60.0, z1 + 60.0)));
    let s = f64::from(SNAPSHOT_PX) / f64::from(cw.max(ch));
    let mut img = image::imageops::resize(
        &image::imageops::crop_imm(&full, x0, y0, cw, ch).to_image(),
        (f64::from(cw) * s).round() as u32,
        (f64::from(ch) * s).round() as u32,
        image::imageops::FilterType::Nearest,
    );
    kinehand_data::picture::draw_estimate(
        &mut img,
        DatasetFormat::Hands17,
        &truth,
        Some(&estimate),
        |p| {
            let q = k.xyz_to_uvd(p);
            Vector2::new((q.x - f64::from(x0)) * s, (q.y - f64::from(y0)) * s)
        },
    );
    img
}
