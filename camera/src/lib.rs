//! kinehand's depth cameras: a [`DepthSource`] gives frames in the camera's depth unit with
//! their intrinsics and a capture time on `CLOCK_MONOTONIC`; the `kinehand camera` commands
//! send them to the service.
//!
//! - [`openni`] (feature `openni`): OpenNI2, for PrimeSense, Asus Xtion and Orbbec Astra class
//!   devices: device list, a depth mode by resolution and rate, intrinsics from the device's
//!   field of view, the device clock mapped onto `CLOCK_MONOTONIC`.
//! - [`freenect`] (feature `freenect`): libfreenect, for Kinect v1, in mm; or, under fakenect
//!   (`FAKENECT_PATH` set, libfreenect's replay library loaded instead of the real one), the
//!   raw 11-bit disparity of the dump, converted to mm here.
//! - [`fakenect`]: writes a fakenect dump (`INDEX.txt` and `d-*.pgm` raw 11-bit frames) from
//!   depth frames, and the raw ↔ mm conversion both directions use.
//!
//! Neither library is needed by the default build: the features link them.

pub mod fakenect;
#[cfg(feature = "freenect")]
pub mod freenect;
#[cfg(feature = "openni")]
pub mod openni;

use std::time::Duration;

use kinehand_depth::Intrinsics;

/// What a camera can fail at.
#[derive(Debug, thiserror::Error)]
pub enum CameraError {
    /// No device there to open (the one clear line a user without a camera sees).
    #[error("{0}")]
    NoDevice(String),
    /// The library refused a call: which call, and its own words.
    #[error("{call} failed: {detail}")]
    Library { call: &'static str, detail: String },
    /// A depth mode that the device does not offer.
    #[error("{0}")]
    BadMode(String),
    /// No frame for this long: unplugged, or the stream stalled.
    #[error("no depth frame for {0:?} (camera unplugged or stalled?)")]
    Stalled(Duration),
    #[error("{0}")]
    Io(#[from] std::io::Error),
}

pub type Result<T, E = CameraError> = std::result::Result<T, E>;

/// One frame's description; its pixels are in the buffer passed to [`DepthSource::read`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameInfo {
    pub intrinsics: Intrinsics,
    /// Millimetres per depth unit (1.0, or 0.1 for OpenNI's 100 µm format).
    pub depth_unit_mm: f32,
    /// `CLOCK_MONOTONIC` ns of the capture (the device clock mapped, where it has one).
    pub capture_ns: u64,
    /// The device's frame number.
    pub frame_index: u64,
}

/// A depth camera.
pub trait DepthSource {
    /// What it is, for the tools' output (device, mode, intrinsics and where they came from).
    fn describe(&self) -> String;
    /// The next frame into `pixels` (resized to width × height), waiting up to `timeout`;
    /// `Ok(None)` on a timeout, [`CameraError::Stalled`] once frames stopped for longer than
    /// the source allows, and `Ok(Some)` with the frame's description otherwise. A recorded
    /// source that ran out of frames returns [`CameraError::NoDevice`] with why.
    fn read(&mut self, timeout: Duration, pixels: &mut Vec<u16>) -> Result<Option<FrameInfo>>;
}

/// Maps a device clock onto `CLOCK_MONOTONIC`: the offset is the smallest (arrival − device
/// time) seen so far, so transport delay jitter does not move the capture times, and a
/// capture time never lies after its frame's arrival.
#[derive(Debug, Clone, Copy, Default)]
pub struct ClockMap {
    offset_ns: Option<i128>,
}

impl ClockMap {
    /// The capture time of a frame with device time `device_ns` that arrived at `arrival_ns`.
    pub fn capture_ns(&mut self, device_ns: u64, arrival_ns: u64) -> u64 {
        let seen = i128::from(arrival_ns) - i128::from(device_ns);
        let offset = self.offset_ns.map_or(seen, |o| o.min(seen));
        self.offset_ns = Some(offset);
        (i128::from(device_ns) + offset).clamp(0, i128::from(arrival_ns)) as u64
    }
}

/// Intrinsics from fields of view (radians) at a resolution: the pinhole whose image spans
/// them, principal point at the centre.
pub fn intrinsics_from_fov(width: u32, height: u32, hfov: f64, vfov: f64) -> Intrinsics {
    Intrinsics {
        fx: f64::from(width) / 2.0 / (hfov / 2.0).tan(),
        fy: f64::from(height) / 2.0 / (vfov / 2.0).tan(),
        cx: f64::from(width) / 2.0,
        cy: f64::from(height) / 2.0,
        width,
        height,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_clock_map_keeps_the_smallest_delay() {
        let mut c = ClockMap::default();
        // Device clock at 0, frames arrive 5, 3, 9 ms after their device times.
        assert_eq!(c.capture_ns(1_000_000, 6_000_000), 6_000_000);
        assert_eq!(c.capture_ns(2_000_000, 5_000_000), 5_000_000);
        // The offset is now 3 ms: a frame that arrives late keeps its capture time.
        assert_eq!(c.capture_ns(3_000_000, 12_000_000), 6_000_000);
        // Never after its own arrival.
        assert!(c.capture_ns(10_000_000, 1_000) <= 1_000);
    }

    #[test]
    fn intrinsics_from_a_58_by_45_degree_view() {
        let k = intrinsics_from_fov(640, 480, 58.0f64.to_radians(), 45.0f64.to_radians());
        assert!((k.fx - 577.3).abs() < 0.5, "{k:?}");
        assert!((k.fy - 579.4).abs() < 0.5, "{k:?}");
        assert_eq!((k.cx, k.cy, k.width, k.height), (320.0, 240.0, 640, 480));
    }
}
