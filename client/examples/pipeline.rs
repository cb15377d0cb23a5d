//! The two-process example of the crate docs, runnable.
//!
//! Terminal 1, the service (or its stand-in that needs no model):
//! `cargo run -p kinehand-client --bin kinehand-echo -- serve`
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
    let mut producer = Producer::new(&prefix(), 0, 640, 480)?;
    producer.set_intrinsics(475.065948, 475.065857, 315.944855, 245.287079);
    for _ in 0..300 {
        // Zero copy: the frame is filled where the service will read it.
        let mut frame = producer.loan(640, 480)?;
        for row in frame.pixels_mut().chunks_exact_mut(640).skip(180).take(120) {
            row[260..380].fill(650);
        }
        frame.header_mut().hint = HandHint::com_uvd(320.0, 240.0, 650.0);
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
    while let Some(result) = consumer.next(Duration::from_secs(5))? {
        let latency_us = result.age_ns(monotonic_ns()) as f64 * 1e-3;
        match result.pose() {
            Some(joints) => println!(
                "#{:<5} ok, wrist {:>7.1} {:>7.1} {:>7.1} mm, {latency_us:.0} us",
                result.sequence, joints[0][0], joints[0][1], joints[0][2]
            ),
            None => println!(
                "#{:<5} {}: {}",
                result.sequence,
                result.status,
                result.reason_text()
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
