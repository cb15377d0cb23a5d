//! A small load generator against a running `kinehand-service`: offers 640×480 frames of a
//! synthetic hand blob at a fixed rate on one stream and reports what came back.
//!
//! ```text
//! cargo run --release -p kinehand-service --example load -- PREFIX RATE SECONDS
//! ```
//!
//! Prints `offered R FPS: sent N, answered A (F FPS), lost L, ok O, late K, other X,
//! e2e ok p50 … p99 … max … ms` (e2e: capture → received by this process). RATE 0 sends as
//! fast as possible.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use hdrhistogram::Histogram;
use kinehand_client::prelude::*;

const W: u32 = 640;
const H: u32 = 480;

fn render(pixels: &mut [u16], i: u64) {
    let (w, h) = (W as usize, H as usize);
    pixels.fill(900);
    let cx = 300.0 + 20.0 * ((i as f64) * 0.05).sin();
    let cy = 240.0 + 10.0 * ((i as f64) * 0.07).cos();
    let r = 38.0;
    for v in (cy - r) as usize..=(cy + r) as usize {
        for u in (cx - r) as usize..=(cx + r) as usize {
            let d2 = ((u as f64 - cx).powi(2) + (v as f64 - cy).powi(2)) / (r * r);
            if d2 <= 1.0 && u < w && v < h {
                pixels[v * w + u] = (450.0 + 15.0 * d2) as u16;
            }
        }
    }
    for f in 0..4 {
        let u0 = (cx - 30.0 + 17.0 * f as f64) as usize;
        let len = [60.0, 75.0, 70.0, 55.0][f];
        for v in (cy - r - len) as usize..(cy - r + 5.0) as usize {
            for u in u0..u0 + 11 {
                if u < w && v < h {
                    pixels[v * w + u] = 460;
                }
            }
        }
    }
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Error);
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [prefix, rate, seconds] = args.as_slice() else {
        return Err("usage: load PREFIX RATE SECONDS".into());
    };
    let rate: f64 = rate.parse()?;
    let seconds: f64 = seconds.parse()?;
    let consumer = Consumer::new(prefix, 0)?;
    let mut producer = Producer::new(prefix, 0, W, H)?;
    producer.set_intrinsics(475.065948, 475.065857, 315.944855, 245.287079);
    // A few frames rendered up front, copied per send: the producer costs one copy a frame.
    let frames: Vec<Vec<u16>> = (0..64)
        .map(|i| {
            let mut p = vec![0u16; (W * H) as usize];
            render(&mut p, i);
            p
        })
        .collect();

    let done = Arc::new(AtomicBool::new(false));
    let done_tx = Arc::clone(&done);
    let sender = std::thread::spawn(move || -> Result<u64, kinehand_client::Error> {
        let start = Instant::now();
        let mut sent = 0u64;
        while start.elapsed().as_secs_f64() < seconds {
            if rate > 0.0 {
                let due = start + Duration::from_secs_f64(sent as f64 / rate);
                let now = Instant::now();
                if due > now {
                    std::thread::sleep(due - now);
                }
            }
            let frame = producer.loan_copy(W, H, &frames[(sent % 64) as usize])?;
            producer.send(frame)?;
            sent += 1;
        }
        done_tx.store(true, Ordering::SeqCst);
        Ok(sent)
    });

    let mut e2e = Histogram::<u64>::new_with_bounds(1, 60_000_000_000, 3)?;
    let (mut answered, mut ok, mut late, mut other) = (0u64, 0u64, 0u64, 0u64);
    let mut first: Option<Instant> = None;
    let mut last = Instant::now();
    let mut idle_since: Option<Instant> = None;
    loop {
        match consumer.next(Duration::from_millis(100))? {
            Some(r) => {
                let now = Instant::now();
                first.get_or_insert(now);
                last = now;
                idle_since = None;
                answered += 1;
                match r.status {
                    Status::OK => {
                        ok += 1;
                        e2e.saturating_record(r.age_ns(monotonic_ns()).max(1));
                    }
                    Status::LATE => late += 1,
                    _ => other += 1,
                }
            }
            None => {
                if done.load(Ordering::SeqCst) {
                    let since = *idle_since.get_or_insert_with(Instant::now);
                    if since.elapsed() > Duration::from_secs(1) {
                        break;
                    }
                }
            }
        }
    }
    let sent = sender.join().expect("sender thread")?;
    let span = first
        .map_or(0.0, |f| last.duration_since(f).as_secs_f64())
        .max(1e-9);
    let ms = |q: f64| e2e.value_at_quantile(q) as f64 * 1e-6;
    println!(
        "offered {} FPS: sent {sent}, answered {answered} ({:.0} FPS, ok {:.0} FPS), lost {}, ok {ok}, late {late}, other {other}, e2e ok p50 {:.2} ms p99 {:.2} ms max {:.2} ms",
        if rate > 0.0 { format!("{rate:.0}") } else { "max".into() },
        answered as f64 / span,
        ok as f64 / span,
        sent.saturating_sub(answered),
        ms(0.5),
        ms(0.99),
        e2e.max() as f64 * 1e-6,
    );
    Ok(())
}
