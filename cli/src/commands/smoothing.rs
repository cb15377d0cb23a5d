//! `kinehand smoothing`: measures the client's One Euro filter and `pose_at` prediction
//! (`kinehand_client::smoothing`, docs/SMOOTHING.md) on synthetic motion with sensor noise,
//! through the real service. Two phases at the camera rate: a still hand (the first key pose
//! held; the sensor noise changes every frame), then the smooth motion loop. Every result is
//! kept with its capture time and the ground truth of its frame; then, on the same results:
//! - jitter: the rms distance of each joint from its own mean over the still phase, raw and
//!   filtered;
//! - lag: the time shift τ that minimizes the mean joint error between the estimates at t and
//!   the ground truth at t − τ (ground truth interpolated between frames), raw and filtered;
//! - prediction: the mean joint error at t + 10, 20, 33 ms against the ground truth then, for
//!   holding the last pose, extrapolating the raw poses, and extrapolating the filtered ones.

use crate::args::{check_rate, check_seconds, SynthLoopArgs};
use crate::live::{resolve_model, wait_for_service, ServiceArgs, ServiceProcess};
use crate::live::{stop_on_signals, FrameLoop, FrameSender, Limits, Pace};
use anyhow::{ensure, Result};
use clap::Args;
use kinehand_client::prelude::*;
use kinehand_client::proto::WireJoints;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

#[derive(Args)]
pub struct SmoothingArgs {
    /// Seconds per phase (still, then moving).
    #[arg(long, default_value_t = 10.0)]
    pub seconds: f64,
    /// Camera frames per second.
    #[arg(long, default_value_t = 90.0)]
    pub rate: f64,
    /// The exported model (relative paths also resolve against the workspace root).
    #[arg(long, default_value = "models/default")]
    pub model: PathBuf,
    /// The One Euro filter's cutoff of a still hand, Hz.
    #[arg(long, default_value_t = OneEuro::default().min_cutoff_hz)]
    pub min_cutoff_hz: f64,
    /// The One Euro filter's cutoff slope, Hz per (mm/s).
    #[arg(long, default_value_t = OneEuro::default().beta)]
    pub beta: f64,
    #[command(flatten)]
    pub synth: SynthLoopArgs,
    #[command(flatten)]
    pub service: ServiceArgs,
}

/// How long the last answers may take after the camera stops.
const GRACE: Duration = Duration::from_secs(2);
/// The prediction horizons, ms.
const HORIZONS_MS: [u64; 3] = [10, 20, 33];

/// One result with a pose: capture time, estimate, the frame's ground truth.
#[derive(Clone, Copy)]
pub(crate) struct Sample {
    pub t_ns: u64,
    pub estimate: WireJoints,
    pub truth: WireJoints,
}

pub fn run(args: SmoothingArgs) -> Result<()> {
    check_seconds("--seconds", args.seconds)?;
    check_rate(args.rate)?;
    ensure!(args.rate > 0.0, "--rate must be above 0 (a camera's rate)");
    let filter = OneEuro {
        min_cutoff_hz: args.min_cutoff_hz,
        beta: args.beta,
        ..OneEuro::default()
    };
    ensure!(
        filter.min_cutoff_hz > 0.0 && filter.beta >= 0.0 && filter.beta.is_finite(),
        "--min-cutoff-hz must be above 0 and --beta 0 or more"
    );
    let model = resolve_model(&args.model)?;
    let stop = stop_on_signals()?;
    let prefix = unique_prefix("smoothing");
    let mut still_args = args.synth.clone();
    still_args.still = true;
    let (loops, service) = std::thread::scope(|s| {
        let render = s.spawn(|| -> Result<_> {
            Ok((
                FrameLoop::synth(&still_args)?,
                FrameLoop::synth(&args.synth)?,
            ))
        });
        let service = ServiceProcess::start(&model, &prefix, &args.service);
        (render.join().expect("the render thread"), service)
    });
    let service = service?;
    let (still, moving) = loops?;
    println!("still: {}", still.description);
    println!("moving: {}", moving.description);
    println!(
        "filter: One Euro, min cutoff {} Hz, beta {} per mm/s, speed cutoff {} Hz; camera {} frames/s, {} s per phase",
        filter.min_cutoff_hz, filter.beta, filter.d_cutoff_hz, args.rate, args.seconds
    );
    let consumer = Consumer::new(&prefix, 0)?;
    let still_samples = phase(&still, &consumer, &prefix, args.seconds, args.rate, &stop)?;
    let moving_samples = phase(&moving, &consumer, &prefix, args.seconds, args.rate, &stop)?;
    service.stop()?;
    ensure!(
        still_samples.len() >= 20 && moving_samples.len() >= 20,
        "too few results with a pose ({} still, {} moving)",
        still_samples.len(),
        moving_samples.len()
    );

    let filtered = |samples: &[Sample]| -> Vec<Sample> {
        let mut f = JointFilter::new(filter);
        samples
            .iter()
            .map(|s| Sample {
                estimate: f.filter(s.t_ns, &s.estimate),
                ..*s
            })
            .collect()
    };
    let (still_f, moving_f) = (filtered(&still_samples), filtered(&moving_samples));
    println!(
        "still hand: jitter raw {:.2} mm rms, filtered {:.2} mm rms; error raw {:.1} mm, filtered {:.1} mm ({} results)",
        jitter(&still_samples),
        jitter(&still_f),
        mean_error(&still_samples, 0),
        mean_error(&still_f, 0),
        still_samples.len()
    );
    let (lag_raw, err_raw) = lag(&moving_samples);
    let (lag_f, err_f) = lag(&moving_f);
    println!(
        "moving hand: lag raw {lag_raw} ms, filtered {lag_f} ms; error raw {:.1} mm, filtered {:.1} mm (at their best shifts {:.1} / {:.1} mm; {} results)",
        mean_error(&moving_samples, 0),
        mean_error(&moving_f, 0),
        err_raw,
        err_f,
        moving_samples.len()
    );
    for h in HORIZONS_MS {
        let [hold, raw, smooth] = prediction(&moving_samples, filter, h * 1_000_000);
        println!(
            "prediction +{h} ms: hold the last pose {hold:.1} mm, extrapolate raw {raw:.1} mm, extrapolate filtered {smooth:.1} mm"
        );
    }
    Ok(())
}

/// Sends `frames` on stream 0 for `seconds` at `rate` frames/s and keeps every result with a
/// pose, with the ground truth of its frame.
pub(crate) fn phase(
    frames: &FrameLoop,
    consumer: &Consumer,
    prefix: &str,
    seconds: f64,
    rate: f64,
    stop: &Arc<AtomicBool>,
) -> Result<Vec<Sample>> {
    let mut sender = FrameSender::new(frames, prefix, 0)?;
    wait_for_service(sender.producer(), consumer)?;
    let limits = Limits {
        seconds: Some(seconds),
        frames: None,
        stop: Arc::clone(stop),
    };
    let pace = Pace::Fixed { fps: rate };
    let done = AtomicBool::new(false);
    let mut samples = Vec::new();
    let mut received = 0u64;
    let take = |r: PoseResult, samples: &mut Vec<Sample>, received: &mut u64| {
        *received += 1;
        let truth = frames
            .position_of_tag(r.user_tag)
            .and_then(|i| frames.truth(i));
        if let (Some(estimate), Some(truth)) = (r.pose(), truth) {
            samples.push(Sample {
                t_ns: r.capture_ns,
                estimate: *estimate,
                truth: *truth,
            });
        }
    };
    let report = std::thread::scope(|s| -> Result<_> {
        let camera = s.spawn(|| {
            let r = sender.run(&pace, &limits);
            done.store(true, Ordering::Release);
            r
        });
        while !done.load(Ordering::Acquire) {
            if let Some(r) = consumer.next(Duration::from_millis(50))?.result() {
                take(r, &mut samples, &mut received);
            }
        }
        camera.join().expect("the camera thread")
    })?;
    let drain = Instant::now();
    while received < report.sent && drain.elapsed() < GRACE {
        if let Some(r) = consumer.next(Duration::from_millis(50))?.result() {
            take(r, &mut samples, &mut received);
        }
    }
    Ok(samples)
}

pub(crate) fn dist(a: &[f32; 3], b: &[f32; 3]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (f64::from(*x) - f64::from(*y)).powi(2))
        .sum::<f64>()
        .sqrt()
}

pub(crate) fn joints_error(a: &WireJoints, b: &WireJoints) -> f64 {
    a.iter().zip(b).map(|(p, q)| dist(p, q)).sum::<f64>() / a.len() as f64
}

/// The rms distance of every joint from its mean over the samples, mm.
fn jitter(samples: &[Sample]) -> f64 {
    let n = samples.len() as f64;
    let mut mean = [[0.0f64; 3]; NUM_JOINTS];
    for s in samples {
        for (m, p) in mean.iter_mut().zip(&s.estimate) {
            for c in 0..3 {
                m[c] += f64::from(p[c]) / n;
            }
        }
    }
    let mut sq = 0.0;
    for s in samples {
        for (m, p) in mean.iter().zip(&s.estimate) {
            sq += (0..3)
                .map(|c| (f64::from(p[c]) - m[c]).powi(2))
                .sum::<f64>();
        }
    }
    (sq / (n * NUM_JOINTS as f64)).sqrt()
}

/// The ground truth at `t_ns`, linearly interpolated between the samples' frames; `None`
/// outside them.
fn truth_at(samples: &[Sample], t_ns: u64) -> Option<WireJoints> {
    let i = samples.partition_point(|s| s.t_ns <= t_ns);
    if i == 0 || i > samples.len() {
        return None;
    }
    let a = &samples[i - 1];
    if a.t_ns == t_ns {
        return Some(a.truth);
    }
    let b = samples.get(i)?;
    let w = (t_ns - a.t_ns) as f64 / (b.t_ns - a.t_ns) as f64;
    let mut out = a.truth;
    for (o, q) in out.iter_mut().flatten().zip(b.truth.iter().flatten()) {
        *o = (f64::from(*o) + w * (f64::from(*q) - f64::from(*o))) as f32;
    }
    Some(out)
}

/// The mean joint error of the estimates at t against the ground truth at t − `shift_ns`.
fn mean_error(samples: &[Sample], shift_ns: u64) -> f64 {
    let (mut sum, mut n) = (0.0, 0usize);
    for s in samples {
        if let Some(t) = s.t_ns.checked_sub(shift_ns) {
            if let Some(truth) = truth_at(samples, t) {
                sum += joints_error(&s.estimate, &truth);
                n += 1;
            }
        }
    }
    if n == 0 {
        f64::NAN
    } else {
        sum / n as f64
    }
}

/// The shift, whole ms from 0 to 150, whose error is least, and that error.
fn lag(samples: &[Sample]) -> (u64, f64) {
    (0..=150u64)
        .map(|ms| (ms, mean_error(samples, ms * 1_000_000)))
        .filter(|(_, e)| e.is_finite())
        .fold(
            (0, f64::INFINITY),
            |best, x| if x.1 < best.1 { x } else { best },
        )
}

/// The mean joint error at t + `ahead_ns` (against the ground truth then) of: holding the
/// last raw pose, extrapolating the raw poses, extrapolating the filtered poses.
fn prediction(samples: &[Sample], filter: OneEuro, ahead_ns: u64) -> [f64; 3] {
    let mut raw = PosePredictor::new(None);
    let mut smooth = PosePredictor::new(Some(filter));
    let mut sums = [0.0f64; 3];
    let mut n = 0usize;
    for s in samples {
        raw.push(s.t_ns, &s.estimate);
        smooth.push(s.t_ns, &s.estimate);
        let t = s.t_ns + ahead_ns;
        let Some(truth) = truth_at(samples, t) else {
            continue;
        };
        let (Some(r), Some(f)) = (raw.pose_at(t), smooth.pose_at(t)) else {
            continue;
        };
        sums[0] += joints_error(&s.estimate, &truth);
        sums[1] += joints_error(&r, &truth);
        sums[2] += joints_error(&f, &truth);
        n += 1;
    }
    sums.map(|v| v / n.max(1) as f64)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(t_ms: u64, truth_x: f32, estimate_x: f32) -> Sample {
        Sample {
            t_ns: t_ms * 1_000_000,
            estimate: [[estimate_x, 0.0, 500.0]; NUM_JOINTS],
            truth: [[truth_x, 0.0, 500.0]; NUM_JOINTS],
        }
    }

    #[test]
    fn lag_finds_the_shift_of_a_delayed_estimate() {
        // Truth moves 1 mm per ms; the estimate is the truth 20 ms earlier.
        let samples: Vec<_> = (0..200u64)
            .map(|k| sample(10 * k, (10 * k) as f32, (10 * k) as f32 - 20.0))
            .collect();
        let (ms, err) = lag(&samples);
        assert_eq!(ms, 20);
        assert!(err < 1e-6, "{err}");
        assert!((mean_error(&samples, 0) - 20.0).abs() < 1e-6);
    }

    #[test]
    fn jitter_is_the_rms_about_the_mean() {
        // x alternates 0 / 2: 1 mm from the mean 1 every time.
        let samples: Vec<_> = (0..10u64)
            .map(|k| sample(k, 0.0, if k % 2 == 0 { 0.0 } else { 2.0 }))
            .collect();
        assert!((jitter(&samples) - 1.0).abs() < 1e-9);
    }

    #[test]
    fn extrapolation_beats_holding_on_a_steady_motion() {
        let samples: Vec<_> = (0..300u64)
            .map(|k| sample(10 * k, (10 * k) as f32 * 0.5, (10 * k) as f32 * 0.5))
            .collect();
        let [hold, raw, smooth] = prediction(&samples, OneEuro::default(), 20_000_000);
        assert!(
            (hold - 10.0).abs() < 1e-6,
            "20 ms at 0.5 mm/ms held: {hold}"
        );
        // Exact after the first pose (which has no velocity yet and is held): 298 predictions
        // have ground truth 20 ms later, one of them 10 mm off.
        assert!((raw - 10.0 / 298.0).abs() < 1e-6, "{raw}");
        assert!(smooth < hold, "{smooth}");
    }
}
