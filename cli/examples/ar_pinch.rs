//! A small AR application on `kinehand-client` alone: it reads both hands of stream 0, runs
//! each hand (by its id) through a One Euro filter and a predictor, renders — here: looks —
//! at the time its frame would reach the display, and prints a pinch event per hand when the
//! thumb and index tips come together: closer than 30 mm starts a pinch, further than 60 mm
//! ends it, and either only after three results in a row, so a pinch held across a noisy
//! frame is one event.
//!
//! `cargo run --release -p kinehand --example ar_pinch -- [SECONDS]` against a running
//! service (`KINEHAND_PREFIX` picks the iceoryx2 prefix; default `kinehand`). It prints
//! `pinch start: hand ID (SIDE) …` and `pinch end: …` lines, and at the end
//! `pinch events: left N, right M` (the starts per side).

use std::collections::HashMap;
use std::time::{Duration, Instant};

use kinehand_client::prelude::*;
use kinehand_client::smoothing::OneEuro;

/// Thumb and index tips closer than this start a pinch, mm.
const PINCH_START_MM: f32 = 30.0;
/// …and further apart than this end it (between the two: no change).
const PINCH_END_MM: f32 = 60.0;
/// A change counts once it held for this many results in a row (fingertips are the noisiest
/// joints: one frame's swing is not a gesture). At 60 FPS: 50 ms.
const HOLD_RESULTS: u32 = 3;
/// How far ahead of a result's capture time the app renders: the display's delay, ns.
const DISPLAY_AHEAD_NS: u64 = 10_000_000;
/// A hand id not seen this long is forgotten.
const FORGET_NS: u64 = 1_000_000_000;
/// TTIP and ITIP in the HANDS 2017 order (`JOINT_NAMES`).
const TTIP: usize = 8;
const ITIP: usize = 11;

struct HandState {
    predictor: PosePredictor,
    side: Handedness,
    pinched: bool,
    /// Results in a row that asked for the other state.
    pending: u32,
    last_seen_ns: u64,
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let seconds: f64 = std::env::args()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(10.0);
    let prefix = std::env::var("KINEHAND_PREFIX").unwrap_or_else(|_| DEFAULT_PREFIX.to_string());
    let consumer = Consumer::new(&prefix, 0)?;
    println!("ar_pinch: reading stream 0 of {prefix} for {seconds} s");
    let mut hands: HashMap<u32, HandState> = HashMap::new();
    let mut starts = [0u32; 2];
    let started = Instant::now();
    while started.elapsed() < Duration::from_secs_f64(seconds) {
        let Some(r) = consumer.next(Duration::from_millis(100))?.result() else {
            continue;
        };
        for pose in r.poses() {
            let h = hands.entry(pose.hand_id).or_insert_with(|| HandState {
                predictor: PosePredictor::new(Some(OneEuro::default())),
                side: pose.handedness,
                pinched: false,
                pending: 0,
                last_seen_ns: r.capture_ns,
            });
            h.side = pose.handedness;
            h.last_seen_ns = r.capture_ns;
            h.predictor.push(r.capture_ns, pose.joints);
            let Some(joints) = h.predictor.pose_at(r.capture_ns + DISPLAY_AHEAD_NS) else {
                continue;
            };
            let d = distance(&joints[TTIP], &joints[ITIP]);
            let t = started.elapsed().as_secs_f64();
            let flip = if h.pinched {
                d > PINCH_END_MM
            } else {
                d < PINCH_START_MM
            };
            h.pending = if flip { h.pending + 1 } else { 0 };
            if h.pending < HOLD_RESULTS {
                continue;
            }
            h.pending = 0;
            if !h.pinched {
                h.pinched = true;
                if let Some(k) = h.side.index() {
                    starts[k] += 1;
                }
                println!(
                    "pinch start: hand {} ({}) at {t:.3} s, thumb-index {d:.0} mm",
                    pose.hand_id,
                    h.side.name()
                );
            } else {
                h.pinched = false;
                println!(
                    "pinch end: hand {} ({}) at {t:.3} s, thumb-index {d:.0} mm",
                    pose.hand_id,
                    h.side.name()
                );
            }
        }
        hands.retain(|_, h| r.capture_ns.saturating_sub(h.last_seen_ns) <= FORGET_NS);
    }
    println!("pinch events: left {}, right {}", starts[0], starts[1]);
    Ok(())
}

fn distance(a: &[f32; 3], b: &[f32; 3]) -> f32 {
    let d = [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
    (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt()
}
