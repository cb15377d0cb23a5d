//! The two-process example of the crate docs, runnable.
//!
//! Terminal 1, the service (or its stand-in that needs no model):
//! `cargo run -p kinehand-client --features service-side --bin kinehand-echo -- serve`
//! Terminal 2: `cargo run -p kinehand-client --example pipeline -- consumer`
//! Terminal 3: `cargo run -p kinehand-client --example pipeline -- producer`
//!
//! The producer sends 300 synthetic frames at 100 FPS; the consumer prints what comes back
//! and the end-to-end latency, and stops after 5 s without results. `KINEHAND_PREFIX` picks
//! another iceoryx2 prefix than the default (the test that runs this example does).

use std::time::Duration;

use kinehand_client::prelude::*;

fn prefix() -> String {
    std::env::var("KINEHAND_PREFIX").unwrap_or_else(|_| DEFAULT_PREFIX.to_string())
}

fn producer() -> Result<(), Error> {
    let mut producer = Producer::builder(&prefix())
        .stream(0)
        .max_size(640, 480)
        .intrinsics(Intrinsics::new(
            475.065948, 475.065857, 315.944855, 245.287079,
        ))
        .create()?;
    if !producer.wait_for_service(Duration::from_secs(10)) {
        println!("no service yet; sending anyway");
    }
    for _ in 0..300 {
        // Zero copy: the frame is filled where the service will read it.
        let mut frame = producer.loan(640, 480)?;
        for row in frame.pixels_mut().chunks_exact_mut(640).skip(180).take(120) {
            row[260..380].fill(650);
        }
        frame.set_hint(HandHint::com_uvd(320.0, 240.0, 650.0));
        let sequence = producer.send(frame)?;
        if sequence % 100 == 0 {
            println!("sent frame {sequence}");
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    Ok(())
}

fn consumer() -> Result<(), Error> {
    let consumer = Consumer::new(&prefix(), 0)?;
    println!("waiting for results (Ctrl-C to stop)");
    loop {
        let result = match consumer.next(Duration::from_secs(5))? {
            Next::Result(r) => r,
            Next::Timeout => break,
            Next::Interrupted => return Ok(()),
        };
        let latency_us = result.age_ns(monotonic_ns()) as f64 * 1e-3;
        match result.outcome() {
            Outcome::Pose(p) => println!(
                "#{:<5} ok, wrist {:>7.1} {:>7.1} {:>7.1} mm, {latency_us:.0} us",
                result.sequence, p.joints[0][0], p.joints[0][1], p.joints[0][2]
            ),
            other => println!(
                "#{:<5} {}: {}",
                result.sequence,
                result.status,
                other.why().map(|w| w.to_string()).unwrap_or_default()
            ),
        }
    }
    println!("no result for 5 s, done");
    Ok(())
}

fn main() -> Result<(), Error> {
    match std::env::args().nth(1).as_deref() {
        Some("producer") => producer(),
        Some("consumer") => consumer(),
        _ => {
            eprintln!("usage: pipeline producer|consumer");
            std::process::exit(2);
        }
    }
}
