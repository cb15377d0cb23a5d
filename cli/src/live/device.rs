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
#[derive(Debug)]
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
            let p = Producer::builder(prefix)
                .stream(stream)
                .max_size(k.width, k.height)
                .create()
                .with_context(|| format!("cannot create a producer for prefix {prefix:?}"))?;
            producer = Some((p, k.width, k.height));
        }
        let (p, _, _) = producer.as_mut().expect("set above");
        let mut loan = p.loan(k.width, k.height)?;
        loan.pixels_mut().copy_from_slice(&pixels);
        loan.set_intrinsics(Intrinsics::new(k.fx, k.fy, k.cx, k.cy))
            .set_depth_unit_mm(info.depth_unit_mm)
            .set_capture_ns(info.capture_ns)
            .set_tag(info.frame_index);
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

#[cfg(test)]
mod tests {
    use super::*;
    use kinehand_camera::FrameInfo;
    use kinehand_depth::Intrinsics;
    use std::sync::atomic::AtomicBool;
    use std::sync::Arc;

    /// A camera that changes its mode mid-stream, then is unplugged.
    struct Scripted {
        sizes: Vec<(u32, u32)>,
        next: usize,
    }

    impl DepthSource for Scripted {
        fn describe(&self) -> String {
            "scripted".into()
        }

        fn read(
            &mut self,
            _timeout: Duration,
            pixels: &mut Vec<u16>,
        ) -> kinehand_camera::Result<Option<FrameInfo>> {
            let Some(&(w, h)) = self.sizes.get(self.next) else {
                return Err(CameraError::NoDevice("unplugged".into()));
            };
            self.next += 1;
            pixels.clear();
            pixels.resize((w * h) as usize, 700);
            Ok(Some(FrameInfo {
                intrinsics: Intrinsics {
                    fx: 500.0,
                    fy: 500.0,
                    cx: f64::from(w) / 2.0,
                    cy: f64::from(h) / 2.0,
                    width: w,
                    height: h,
                },
                depth_unit_mm: 1.0,
                capture_ns: kinehand_proto::monotonic_ns(),
                frame_index: self.next as u64,
            }))
        }
    }

    /// `send_camera` of a scripted camera under a prefix of its own.
    fn send_scripted(sizes: Vec<(u32, u32)>) -> Result<CameraReport> {
        let mut camera = Scripted { sizes, next: 0 };
        let limits = Limits {
            seconds: Some(30.0),
            frames: None,
            stop: Arc::new(AtomicBool::new(false)),
        };
        let prefix = kinehand_proto::unique_prefix("device-test");
        send_camera(&mut camera, &prefix, 0, &limits)
    }

    #[test]
    fn a_mode_change_gets_a_new_producer_and_the_end_is_reported() {
        let report = send_scripted(vec![
            (320, 240),
            (320, 240),
            (640, 480),
            (160, 120),
            (640, 480),
        ])
        .unwrap();
        assert_eq!(report.sent, 5);
        // Larger than the producer: a new one; smaller frames fit the one there is.
        assert_eq!(report.mode_changes, 1);
        assert_eq!(report.ended.as_deref(), Some("unplugged"));
    }

    #[test]
    fn a_camera_that_fails_before_any_frame_is_an_error() {
        let err = send_scripted(vec![]).unwrap_err();
        assert!(format!("{err:#}").contains("unplugged"), "{err:#}");
    }
}
