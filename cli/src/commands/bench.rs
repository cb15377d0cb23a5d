//! `kinehand bench`: the service's load generator (docs/PERFORMANCE.md). Starts
//! `kinehand-service` on a model (or attaches to a running one), offers the synthetic
//! camera's pre-rendered loop at one or several rates on one stream, receives every result
//! on its main thread and reports per rate: offered and sustained frames/s (ok results per
//! second of the measured window),
//! end-to-end latency of the ok results (capture → received by bench, `CLOCK_MONOTONIC`),
//! counts per status, lost frames (no result within the grace period after the last send),
//! and the CPU time of the service and of bench itself over the window (`/proc`, % of one
//! core). Each rate first runs a warm-up at the same rate that is not counted.
//!
//! It ends with `sustained F FPS, p50 A ms, p99 B ms, max C ms, lost L, late K` for the
//! (last) rate.

use crate::args::{check_rate, check_seconds, SynthLoopArgs};
use crate::live::Tally;
use crate::live::{cpu_seconds, resolve_model, wait_for_service, ServiceArgs, ServiceProcess};
use crate::live::{stop_on_signals, FrameLoop, FrameSender, Limits, Pace, SendReport};
use crate::plot::{plot_latency, LatencyPoint};
use anyhow::{bail, ensure, Context, Result};
use clap::Args;
use kinehand_client::prelude::*;
use std::fmt::Write;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

#[derive(Args)]
pub struct BenchArgs {
    /// Offered frames per second; 0 = as fast as the service answers (default 800).
    #[arg(long, conflicts_with = "rates")]
    pub rate: Option<f64>,
    /// Several rates, one after the other on the same service (e.g. 250,500,800,1000,1500,0).
    #[arg(long, value_delimiter = ',', num_args = 1..)]
    pub rates: Option<Vec<f64>>,
    /// Measured seconds per rate.
    #[arg(long, default_value_t = 5.0)]
    pub seconds: f64,
    /// Seconds sent at each rate before measuring, not counted (0: none).
    #[arg(long, default_value_t = 1.0)]
    pub warmup_seconds: f64,
    /// After the last send of a rate, how long its answers are waited for before the frames
    /// without one count as lost, ms.
    #[arg(long, default_value_t = 2000)]
    pub grace_ms: u64,
    /// With rate 0: frames sent but not yet answered, at most (kept below the service's
    /// 128-frame subscriber buffer, which overwrites its oldest frame when full).
    #[arg(long, default_value_t = 8)]
    pub in_flight: u64,
    /// Use a running service (at --prefix) instead of starting one.
    #[arg(long)]
    pub attach: bool,
    /// With --attach: the iceoryx2 prefix of the service.
    #[arg(long, requires = "attach")]
    pub prefix: Option<String>,
    /// The stream to offer frames on.
    #[arg(long, default_value_t = 0)]
    pub stream: u32,
    /// Also draw the latency percentiles (p50, p99, p99.9, max) against the offered rate
    /// into this PNG.
    #[arg(long, value_name = "FILE.png")]
    pub plot: Option<PathBuf>,
    /// The exported model of the service bench starts (relative paths also resolve against
    /// the workspace root).
    #[arg(long, default_value = "models/default")]
    pub model: PathBuf,
    #[command(flatten)]
    pub synth: SynthLoopArgs,
    #[command(flatten)]
    pub service: ServiceArgs,
}

/// What one rate gave.
struct RateResult {
    rate: f64,
    measured: SendReport,
    tally: Tally,
    lost: u64,
    /// CPU over the measured window, % of one core: the service's (`None` when attached)
    /// and this process's.
    service_cpu: Option<f64>,
    own_cpu: f64,
}

impl RateResult {
    fn sustained(&self) -> f64 {
        if self.measured.seconds > 0.0 {
            self.tally.count(Status::OK) as f64 / self.measured.seconds
        } else {
            0.0
        }
    }

    fn offered(&self) -> String {
        if self.rate > 0.0 {
            format!("{}", self.rate)
        } else {
            "max".into()
        }
    }

    /// The closing line.
    fn final_line(&self) -> String {
        let ms = |v: Option<f64>| v.map_or("n/a".into(), |v| format!("{v:.2}"));
        let l = self.tally.latency();
        format!(
            "sustained {:.1} FPS, p50 {} ms, p99 {} ms, max {} ms, lost {}, late {}",
            self.sustained(),
            ms(l.map(|l| l.p50_ms())),
            ms(l.map(|l| l.p99_ms())),
            ms(l.map(|l| l.max_ms())),
            self.lost,
            self.tally.count(Status::LATE)
        )
    }

    fn describe(&self) -> String {
        let mut s = format!(
            "rate {}: sent {:.1} frames/s ({} in {:.2} s), {}; {}",
            self.offered(),
            self.measured.fps(),
            self.measured.sent,
            self.measured.seconds,
            self.tally.statuses(),
            self.final_line()
        );
        if let Some(l) = self.tally.latency() {
            let _ = write!(s, ", p99.9 {:.2} ms", l.p999_ms());
        }
        if let Some((mean, worst, _)) = self.tally.gt_error() {
            let _ = write!(
                s,
                "; error vs ground truth {mean:.1} mm (worst frame {worst:.1} mm)"
            );
        }
        let _ = write!(
            s,
            "; CPU service {}, bench {:.0}%",
            self.service_cpu
                .map_or("not measured (attached)".into(), |c| format!("{c:.0}%")),
            self.own_cpu
        );
        if self.measured.skipped_slots > 0 {
            let _ = write!(
                s,
                "; {} send slots skipped (bench behind schedule)",
                self.measured.skipped_slots
            );
        }
        s
    }
}

/// Which measured frames got an answer.
#[derive(Default)]
struct Seen {
    words: Vec<u64>,
    count: u64,
}

impl Seen {
    fn insert(&mut self, i: u64) {
        let (w, b) = ((i / 64) as usize, i % 64);
        if w >= self.words.len() {
            self.words.resize(w + 1 + w / 2, 0);
        }
        if self.words[w] & (1 << b) == 0 {
            self.words[w] |= 1 << b;
            self.count += 1;
        }
    }
}

pub fn run(args: BenchArgs) -> Result<()> {
    let rates = match (&args.rates, args.rate) {
        (Some(r), _) => r.clone(),
        (None, Some(r)) => vec![r],
        (None, None) => vec![800.0],
    };
    ensure!(!rates.is_empty(), "--rates lists no rate");
    for &r in &rates {
        check_rate(r)?;
    }
    check_seconds("--seconds", args.seconds)?;
    ensure!(
        args.warmup_seconds.is_finite() && args.warmup_seconds >= 0.0,
        "--warmup-seconds must be 0 or more"
    );
    ensure!(args.in_flight >= 1, "--in-flight must be at least 1");
    if args.attach && args.service.is_set() {
        bail!("service options (--workers, --max-batch, …) configure the service bench starts; with --attach the running service keeps its own");
    }
    let stop = stop_on_signals()?;
    let (prefix, service, frames) = if args.attach {
        let prefix = args.prefix.clone().unwrap_or_else(|| DEFAULT_PREFIX.into());
        (prefix, None, FrameLoop::synth(&args.synth)?)
    } else {
        let model = resolve_model(&args.model)?;
        let prefix = unique_prefix("bench");
        // The loop renders while the service loads (started from this thread: it gets
        // SIGTERM when this thread ends).
        let (frames, service) = std::thread::scope(|sc| {
            let render = sc.spawn(|| FrameLoop::synth(&args.synth));
            let service = ServiceProcess::start(&model, &prefix, &args.service);
            (render.join().expect("the render thread"), service)
        });
        let service = service?;
        println!("model: {}", model.display());
        (prefix, Some(service), frames?)
    };
    let cores = std::thread::available_parallelism().map_or(0, |n| n.get());
    println!("machine: {cores} CPU cores visible to bench (producer, service and consumer all share them)");
    match &service {
        Some(s) => println!(
            "service (started by bench): {} (pid {}): {}",
            s.program,
            s.pid(),
            s.serving_line()
                .unwrap_or_else(|| "its settings line was not logged".into())
        ),
        None => println!(
            "service: attached to prefix {prefix:?} stream {} (its settings are its own)",
            args.stream
        ),
    }
    println!("camera: {}", frames.description);
    println!(
        "per rate: {} s warm-up at that rate (not counted), then {} s measured; a frame is lost when no result came within {} ms of the last send; latency = capture → received by bench, ok results; CPU = user+sys time over the measured window (/proc), % of one core",
        args.warmup_seconds, args.seconds, args.grace_ms
    );

    let consumer = Consumer::new(&prefix, args.stream)?;
    let mut sender = FrameSender::new(&frames, &prefix, args.stream)?;
    wait_for_service(sender.producer(), &consumer)?;
    let answered = Arc::new(AtomicU64::new(0));
    let mut results = Vec::with_capacity(rates.len());
    for &rate in &rates {
        if stop.load(Ordering::Relaxed) {
            break;
        }
        let r = bench_rate(
            rate,
            &args,
            &mut sender,
            &consumer,
            &answered,
            service.as_ref(),
            &stop,
        )?;
        println!("{}", r.describe());
        results.push(r);
    }
    if let Some(s) = service {
        s.finish(
            "the service's own summary (all rates, warm-ups included):",
            "  ",
            "bench",
        )?;
    }
    let Some(last) = results.last() else {
        bail!("stopped before any rate was measured");
    };
    if results.len() > 1 {
        print!("{}", table(&results));
    }
    if let Some(path) = &args.plot {
        plot(&results, path)?;
        println!("plot: {}", path.display());
    }
    println!("{}", last.final_line());
    Ok(())
}

/// The rates that had `ok` results, as latency points (rate 0 at the rate it sent).
fn plot(results: &[RateResult], path: &std::path::Path) -> Result<()> {
    let points: Vec<LatencyPoint> = results
        .iter()
        .filter_map(|r| {
            let l = r.tally.latency()?;
            Some(LatencyPoint {
                rate: if r.rate > 0.0 {
                    r.rate
                } else {
                    r.measured.fps()
                },
                p50_ms: l.p50_ms(),
                p99_ms: l.p99_ms(),
                p999_ms: l.p999_ms(),
                max_ms: l.max_ms(),
            })
        })
        .collect();
    ensure!(!points.is_empty(), "--plot: no rate had ok results to plot");
    let cores = std::thread::available_parallelism().map_or(0, |n| n.get());
    plot_latency(
        &points,
        &format!("kinehand bench: latency against offered rate ({cores} cores)"),
        path,
    )
}

fn table(results: &[RateResult]) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "{:>8} {:>8} {:>9} {:>7} {:>7} {:>8} {:>7} {:>7} {:>6} {:>6} {:>5} {:>8} {:>6}",
        "offered",
        "sent/s",
        "sustained",
        "p50 ms",
        "p99 ms",
        "p99.9 ms",
        "max ms",
        "ok",
        "late",
        "other",
        "lost",
        "svc CPU",
        "bench"
    );
    for r in results {
        let l = r.tally.latency();
        let ms = |v: Option<f64>| v.map_or("n/a".into(), |v| format!("{v:.2}"));
        let ok = r.tally.count(Status::OK);
        let late = r.tally.count(Status::LATE);
        let _ = writeln!(
            s,
            "{:>8} {:>8.1} {:>9.1} {:>7} {:>7} {:>8} {:>7} {:>7} {:>6} {:>6} {:>5} {:>8} {:>5.0}%",
            r.offered(),
            r.measured.fps(),
            r.sustained(),
            ms(l.map(|l| l.p50_ms())),
            ms(l.map(|l| l.p99_ms())),
            ms(l.map(|l| l.p999_ms())),
            ms(l.map(|l| l.max_ms())),
            ok,
            late,
            r.tally.received() - ok - late,
            r.lost,
            r.service_cpu.map_or("n/a".into(), |c| format!("{c:.0}%")),
            r.own_cpu
        );
    }
    s
}

/// CPU seconds of the service (if bench started it) and of this process, and when.
struct CpuSample {
    at: Instant,
    service: Option<f64>,
    own: f64,
}

fn sample_cpu(service: Option<&ServiceProcess>) -> Result<CpuSample> {
    Ok(CpuSample {
        at: Instant::now(),
        service: service.map(|s| s.cpu_seconds()).transpose()?,
        own: cpu_seconds("/proc/self/stat")?,
    })
}

/// Warm-up and measurement at one rate: the sender on a thread, the results here.
fn bench_rate(
    rate: f64,
    args: &BenchArgs,
    sender: &mut FrameSender,
    consumer: &Consumer,
    answered: &Arc<AtomicU64>,
    service: Option<&ServiceProcess>,
    stop: &Arc<AtomicBool>,
) -> Result<RateResult> {
    let measure_from = AtomicU64::new(u64::MAX);
    let measure_end = AtomicU64::new(u64::MAX);
    let done = AtomicBool::new(false);
    let expected = (rate.max(1000.0) * args.seconds * 1.2) as usize;
    let mut seen = Seen {
        words: Vec::with_capacity(expected / 64 + 1),
        count: 0,
    };
    let mut tally = Tally::default();
    let (mut cpu_start, mut cpu_end) = (None, None);
    let grace = Duration::from_millis(args.grace_ms);
    // One pace for warm-up and measurement: the in-flight count of rate 0 must include the
    // warm-up's frames still unanswered when measuring starts.
    let pace = if rate > 0.0 {
        Pace::Fixed { fps: rate }
    } else {
        Pace::in_flight(args.in_flight, Arc::clone(answered), sender.next_sequence())
    };
    let limits = |seconds: f64| Limits {
        seconds: Some(seconds),
        frames: None,
        stop: Arc::clone(stop),
    };
    let measured = std::thread::scope(|s| -> Result<SendReport> {
        let camera = s.spawn(|| {
            let r = warm_up_and_measure(sender, &pace, &limits, args, &measure_from, &measure_end);
            // Also on failure, so that the receiving side stops waiting.
            done.store(true, Ordering::Release);
            r
        });
        let mut done_at: Option<Instant> = None;
        loop {
            if let Some(r) = consumer.next(Duration::from_millis(5))?.result() {
                let received = monotonic_ns();
                answered.fetch_add(1, Ordering::AcqRel);
                let m0 = measure_from.load(Ordering::Acquire);
                if r.sequence >= m0 && r.sequence < measure_end.load(Ordering::Acquire) {
                    tally.record(&r, received);
                    seen.insert(r.sequence - m0);
                }
            }
            if cpu_start.is_none() && measure_from.load(Ordering::Acquire) != u64::MAX {
                cpu_start = Some(sample_cpu(service)?);
            }
            if done.load(Ordering::Acquire) {
                if cpu_end.is_none() {
                    cpu_end = Some(sample_cpu(service)?);
                }
                let at = *done_at.get_or_insert_with(Instant::now);
                let (m0, m1) = (
                    measure_from.load(Ordering::Acquire),
                    measure_end.load(Ordering::Acquire),
                );
                let all_in = m1 != u64::MAX && seen.count >= m1 - m0;
                if all_in || at.elapsed() > grace || m1 == u64::MAX {
                    break;
                }
            }
        }
        camera.join().expect("the camera thread")
    })
    .context("sending frames")?;
    let (m0, m1) = (
        measure_from.load(Ordering::Acquire),
        measure_end.load(Ordering::Acquire),
    );
    let lost = (m1 - m0).saturating_sub(seen.count);
    let (a, b) = (
        cpu_start.context("no CPU sample at the start")?,
        cpu_end.context("no CPU sample at the end")?,
    );
    let wall = (b.at - a.at).as_secs_f64().max(1e-9);
    Ok(RateResult {
        rate,
        measured,
        tally,
        lost,
        service_cpu: match (a.service, b.service) {
            (Some(x), Some(y)) => Some(100.0 * (y - x) / wall),
            _ => None,
        },
        own_cpu: 100.0 * (b.own - a.own) / wall,
    })
}

/// The sending side of [`bench_rate`]: the warm-up, then the measured run between the
/// sequence numbers it publishes in `measure_from` / `measure_end`.
fn warm_up_and_measure(
    sender: &mut FrameSender,
    pace: &Pace,
    limits: &impl Fn(f64) -> Limits,
    args: &BenchArgs,
    measure_from: &AtomicU64,
    measure_end: &AtomicU64,
) -> Result<SendReport> {
    if args.warmup_seconds > 0.0 {
        sender.run(pace, &limits(args.warmup_seconds))?;
    }
    measure_from.store(sender.next_sequence(), Ordering::Release);
    let measured = sender.run(pace, &limits(args.seconds))?;
    measure_end.store(sender.next_sequence(), Ordering::Release);
    Ok(measured)
}
