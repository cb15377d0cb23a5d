//! `kinehand soak`: the service, a synthetic camera at a fixed rate and a consumer, for minutes,
//! watching the service's resident memory, file descriptors and mapped shared-memory segments
//! (docs/RELIABILITY.md). One line a minute; the last line is
//! `soak: M min, N frames, ok X, late Y, lost L, service rss start A MiB peak B MiB end C MiB, fds D -> E, shm F -> G`.
//! "start" is after the first minute (`--settle-seconds`: libtorch's and the pools' memory, the
//! producer's and consumer's segments are all there by then; before the first frame when the
//! run is shorter), peak and end over the rest of the run.

use crate::args::SynthLoopArgs;
use crate::live::{resolve_model, wait_for_service, ServiceArgs, ServiceProcess};
use crate::live::{stop_on_signals, FrameLoop, FrameSender, Limits, Pace};
use anyhow::{ensure, Context, Result};
use clap::Args;
use kinehand_client::prelude::*;
use std::collections::BTreeSet;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

#[derive(Args)]
pub struct SoakArgs {
    /// How long to run, minutes.
    #[arg(long, default_value_t = 1.0)]
    pub minutes: f64,
    /// Frames per second offered.
    #[arg(long, default_value_t = 500.0)]
    pub rate: f64,
    /// When the "start" sample is taken, seconds after the first frame: what the service
    /// holds by then (libtorch, pools, the peers' segments) is its steady state.
    #[arg(long, default_value_t = 60.0)]
    pub settle_seconds: f64,
    /// After the last send, how long the answers are waited for, ms.
    #[arg(long, default_value_t = 5000)]
    pub grace_ms: u64,
    /// The exported model of the service soak starts.
    #[arg(long, default_value = "models/default")]
    pub model: PathBuf,
    #[command(flatten)]
    pub synth: SynthLoopArgs,
    #[command(flatten)]
    pub service: ServiceArgs,
}

/// What /proc says of the service.
#[derive(Debug, Clone, Copy)]
struct Sample {
    /// VmRSS: everything resident, the libraries' pages and the mapped shared memory too.
    rss_mib: f64,
    /// RssAnon: the process's own heap and stacks, where a leak would show.
    anon_mib: f64,
    /// RssShmem: pages of shared memory it touched, most of them the peers' segments (the
    /// camera's frame slots), bounded by their size.
    shmem_mib: f64,
    fds: usize,
    shm: usize,
}

fn sample(pid: u32) -> Result<Sample> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status"))
        .with_context(|| format!("cannot read /proc/{pid}/status"))?;
    let kb = |key: &str| -> Result<f64> {
        status
            .lines()
            .find_map(|l| l.strip_prefix(key))
            .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
            .with_context(|| format!("no {key} in /proc/{pid}/status"))
    };
    let (rss_kb, anon_kb, shmem_kb) = (kb("VmRSS:")?, kb("RssAnon:")?, kb("RssShmem:")?);
    let fds = std::fs::read_dir(format!("/proc/{pid}/fd"))
        .with_context(|| format!("cannot list /proc/{pid}/fd"))?
        .count();
    let maps = std::fs::read_to_string(format!("/proc/{pid}/maps"))
        .with_context(|| format!("cannot read /proc/{pid}/maps"))?;
    let shm: BTreeSet<&str> = maps
        .lines()
        .filter_map(|l| l.split_whitespace().nth(5))
        .filter(|p| p.starts_with("/dev/shm/"))
        .collect();
    Ok(Sample {
        rss_mib: rss_kb / 1024.0,
        anon_mib: anon_kb / 1024.0,
        shmem_mib: shmem_kb / 1024.0,
        fds,
        shm: shm.len(),
    })
}

pub fn run(args: SoakArgs) -> Result<()> {
    ensure!(
        args.minutes.is_finite() && args.minutes > 0.0,
        "--minutes must be above 0"
    );
    ensure!(
        args.settle_seconds.is_finite() && args.settle_seconds >= 0.0,
        "--settle-seconds must be 0 or more"
    );
    ensure!(
        args.rate.is_finite() && args.rate > 0.0,
        "--rate must be above 0"
    );
    let stop = stop_on_signals()?;
    let model = resolve_model(&args.model)?;
    let prefix = unique_prefix("soak");
    let (frames, service) = std::thread::scope(|sc| {
        let render = sc.spawn(|| FrameLoop::synth(&args.synth));
        let service = ServiceProcess::start(&model, &prefix, &args.service);
        (render.join().expect("the render thread"), service)
    });
    let (frames, mut service) = (frames?, service?);
    let pid = service.pid();
    println!(
        "soak: {} min at {} frames/s, service pid {pid}: {}",
        args.minutes,
        args.rate,
        service.serving_line().unwrap_or_default()
    );
    let consumer = Consumer::new(&prefix, 0)?;
    let mut sender = FrameSender::new(&frames, &prefix, 0)?;
    wait_for_service(sender.producer(), &consumer)?;
    let before = sample(pid)?;

    let done = AtomicBool::new(false);
    let sent_total = AtomicU64::new(u64::MAX);
    let started = Instant::now();
    let (mut ok, mut late, mut received) = (0u64, 0u64, 0u64);
    let mut first_minute: Option<Sample> = None;
    let (mut peak, mut last) = (0.0f64, before);
    let settle = started + Duration::from_secs_f64(args.settle_seconds);
    let mut next_report = started + Duration::from_secs(60);
    let report = std::thread::scope(|s| -> Result<_> {
        let camera = s.spawn(|| {
            let r = sender.run(
                &Pace::Fixed { fps: args.rate },
                &Limits {
                    seconds: Some(args.minutes * 60.0),
                    frames: None,
                    stop: Arc::clone(&stop),
                },
            );
            if let Ok(report) = &r {
                sent_total.store(report.sent, Ordering::Release);
            }
            done.store(true, Ordering::Release);
            r
        });
        let grace = Duration::from_millis(args.grace_ms);
        let mut done_at = None;
        loop {
            if let Some(r) = consumer.next(Duration::from_millis(20))?.result() {
                received += 1;
                match r.status {
                    Status::OK => ok += 1,
                    Status::LATE => late += 1,
                    _ => {}
                }
            }
            let now = Instant::now();
            if first_minute.is_none() && now >= settle {
                first_minute = Some(sample(pid)?);
            }
            if now >= next_report {
                last = sample(pid)?;
                let minute = (now - started).as_secs_f64() / 60.0;
                if first_minute.is_some() {
                    peak = peak.max(last.rss_mib);
                }
                println!(
                    "minute {minute:.0}: {received} results, ok {ok}, late {late}, rss {:.1} MiB (anonymous {:.1}, shared pages {:.1}), fds {}, shm {}",
                    last.rss_mib, last.anon_mib, last.shmem_mib, last.fds, last.shm
                );
                next_report += Duration::from_secs(60);
            }
            if done.load(Ordering::Acquire) {
                let at = *done_at.get_or_insert_with(Instant::now);
                let sent = sent_total.load(Ordering::Acquire);
                if at.elapsed() > grace || received >= sent {
                    break;
                }
            }
            if !service.is_running() {
                break;
            }
        }
        camera.join().expect("the camera thread")
    })?;
    let end = sample(pid)?;
    let start = first_minute.unwrap_or(before);
    let peak = peak.max(end.rss_mib).max(start.rss_mib);
    service.finish("the service's own summary:", "  ", "soak")?;
    let lost = report.sent.saturating_sub(received);
    println!(
        "rss growth after the first minute {:+.1} MiB (end − start), {:+.1} MiB (peak − start); anonymous memory (heap) {:.1} -> {:.1} MiB ({:+.1}); shared-memory pages {:.1} -> {:.1} MiB ({:+.1})",
        end.rss_mib - start.rss_mib,
        peak - start.rss_mib,
        start.anon_mib,
        end.anon_mib,
        end.anon_mib - start.anon_mib,
        start.shmem_mib,
        end.shmem_mib,
        end.shmem_mib - start.shmem_mib
    );
    println!(
        "soak: {} min, {} frames, ok {ok}, late {late}, lost {lost}, service rss start {:.1} MiB peak {:.1} MiB end {:.1} MiB, fds {} -> {}, shm {} -> {}",
        args.minutes,
        report.sent,
        start.rss_mib,
        peak,
        end.rss_mib,
        start.fds,
        end.fds,
        start.shm,
        end.shm
    );
    Ok(())
}
