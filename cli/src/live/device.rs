//! Sending a real camera's frames ([`DepthSource`]): read, loan, copy, send, with the camera's
//! own capture time and intrinsics on every frame. A mode change mid-stream is followed (a
//! larger frame gets a new producer, which the service counts as a producer restart); a camera
//! that stops sending ends the run with its error, and the service carries on.

use super::sender::Limits;
use anyhow::{Context, Result};
use kinehand_camera::{CameraError, DepthSource};
use kinehand_client::prelude::*;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

/// One read waits this long before the stop flag is checked again.
const READ_SLICE: Duration = Duration::from_millis(100);

/// What [`send_camera`] did.
pub struct CameraReport {
    pub sent: u64,
    pub seconds: f64,
    /// Mode changes followed.
    pub mode_changes: u64,
    /// Why it ended, when the source ended it (a dump's end).
    pub ended: Option<String>,
}

impl CameraReport {
    pub fn describe(&self) -> String {
        let mut s = format!(
            "sent {} frames in {:.2} s ({:.1} frames/s)",
            self.sent,
            self.seconds,
            if self.seconds > 0.0 {
                self.sent as f64 / self.seconds
            } else {
                0.0
            }
        );
        if self.mode_changes > 0 {
            s += &format!(", {} camera mode changes followed", self.mode_changes);
        }
        if let Some(e) = &self.ended {
            s += &format!("; {e}");
        }
        s
    }
}

/// Sends `source`'s frames to `stream` under `prefix` until a limit or the source's end.
pub fn send_camera(
    source: &mut dyn DepthSource,
    prefix: &str,
    stream: u32,
    limits: &Limits,
) -> Result<CameraReport> {
    let started = Instant::now();
    let end = limits.seconds.map(|s| started + Duration::from_secs_f64(s));
    let mut pixels = Vec::new();
    let mut producer: Option<(Producer, u32, u32)> = None;
    let mut report = CameraReport {
        sent: 0,
        seconds: 0.0,
        mode_changes: 0,
        ended: None,
    };
    while !limits.stop.load(Ordering::Relaxed)
        && limits.frames.is_none_or(|n| report.sent < n)
        && end.is_none_or(|e| Instant::now() < e)
    {
        let info = match source.read(READ_SLICE, &mut pixels) {
            Ok(Some(info)) => info,
            Ok(None) => continue,
            // A recorded source's end after frames were sent is the end of the run.
            Err(CameraError::NoDevice(why)) if report.sent > 0 => {
                report.ended = Some(why);
                break;
            }
            Err(e) => return Err(e).context("camera"),
        };
        let k = info.intrinsics;
        let fits = producer
            .as_ref()
            .is_some_and(|(_, w, h)| k.width <= *w && k.height <= *h);
        if !fits {
            if producer.is_some() {
                report.mode_changes += 1;
                println!(
                    "camera: the frames are now {}×{}; sending through a new producer",
                    k.width, k.height
                );
            }
            drop(producer.take()); // the old port goes before the new one opens
            let p = Producer::new(prefix, stream, k.width, k.height)
                .with_context(|| format!("cannot create a producer for prefix {prefix:?}"))?;
            producer = Some((p, k.width, k.height));
        }
        let (p, _, _) = producer.as_mut().expect("set above");
        let mut loan = p.loan(k.width, k.height)?;
        loan.pixels_mut().copy_from_slice(&pixels);
        let h = loan.header_mut();
        h.set_intrinsics(k.fx, k.fy, k.cx, k.cy);
        h.depth_unit_mm = info.depth_unit_mm;
        h.capture_ns = info.capture_ns;
        h.user_tag = info.frame_index;
        p.send(loan)?;
        report.sent += 1;
    }
    report.seconds = started.elapsed().as_secs_f64();
    if let Some((mut p, _, _)) = producer {
        // Wait (bounded) for the answer to the last frame before the port goes.
        let _ = p.flush(Duration::from_secs(2));
    }
    Ok(report)
}
