//! libfreenect (Kinect v1) as a [`DepthSource`], through its C API (`libfreenect.h`, 0.5).
//!
//! Only calls that libfreenect's replay library fakenect also has are used, so the same
//! binary runs a dump (`LD_LIBRARY_PATH=/usr/lib/x86_64-linux-gnu/fakenect FAKENECT_PATH=DIR`).
//! A real Kinect is read in `FREENECT_DEPTH_MM`; fakenect delivers only `FREENECT_DEPTH_11BIT`
//! (and aborts on any other mode), so with `FAKENECT_PATH` set the raw disparity is read and
//! converted to mm ([`fakenect::raw_to_mm`]).
//!
//! libfreenect gives neither a host-clock capture time (its timestamp is the device's frame
//! clock) nor, without its registration module that fakenect lacks, the depth intrinsics:
//! the capture time is when the frame's callback ran, on `CLOCK_MONOTONIC`, and the
//! intrinsics are the Kinect v1 depth camera's nominal ones unless given.

use std::ffi::{c_int, c_void};
use std::time::{Duration, Instant};

use kinehand_depth::Intrinsics;
use kinehand_proto::monotonic_ns;

use crate::fakenect::{self, HEIGHT, WIDTH};
use crate::{CameraError, DepthSource, FrameInfo, Result};

#[repr(C)]
struct Context {
    _private: [u8; 0],
}
#[repr(C)]
struct Device {
    _private: [u8; 0],
}

/// `freenect_frame_mode` (24 bytes, returned and passed by value).
#[repr(C)]
#[derive(Clone, Copy, Debug)]
struct FrameMode {
    reserved: u32,
    resolution: c_int,
    format: i32,
    bytes: i32,
    width: i16,
    height: i16,
    data_bits_per_pixel: i8,
    padding_bits_per_pixel: i8,
    framerate: i8,
    is_valid: i8,
}

type DepthCallback = extern "C" fn(dev: *mut Device, depth: *mut c_void, timestamp: u32);

const RESOLUTION_MEDIUM: c_int = 1;
const DEPTH_11BIT: c_int = 0;
const DEPTH_MM: c_int = 5;
const DEVICE_CAMERA: c_int = 0x02;
const LOG_ERROR: c_int = 1;

#[link(name = "freenect")]
extern "C" {
    fn freenect_init(ctx: *mut *mut Context, usb_ctx: *mut c_void) -> c_int;
    fn freenect_shutdown(ctx: *mut Context) -> c_int;
    fn freenect_set_log_level(ctx: *mut Context, level: c_int);
    fn freenect_select_subdevices(ctx: *mut Context, subdevs: c_int);
    fn freenect_num_devices(ctx: *mut Context) -> c_int;
    fn freenect_open_device(ctx: *mut Context, dev: *mut *mut Device, index: c_int) -> c_int;
    fn freenect_close_device(dev: *mut Device) -> c_int;
    fn freenect_set_user(dev: *mut Device, user: *mut c_void);
    fn freenect_get_user(dev: *mut Device) -> *mut c_void;
    fn freenect_set_depth_callback(dev: *mut Device, cb: DepthCallback);
    fn freenect_find_depth_mode(res: c_int, fmt: c_int) -> FrameMode;
    fn freenect_set_depth_mode(dev: *mut Device, mode: FrameMode) -> c_int;
    fn freenect_start_depth(dev: *mut Device) -> c_int;
    fn freenect_stop_depth(dev: *mut Device) -> c_int;
    fn freenect_process_events_timeout(ctx: *mut Context, timeout: *mut Timeval) -> c_int;
}

#[repr(C)]
struct Timeval {
    tv_sec: i64,
    tv_usec: i64,
}

/// The Kinect v1 depth camera at 640 × 480: f = reference distance / (2 × reference pixel
/// size) = 120 mm / (2 × 0.1042 mm) = 575.8 px (libfreenect's registration.c zero plane),
/// principal point at the centre.
pub const KINECT_V1_DEPTH: Intrinsics = Intrinsics {
    fx: 575.8,
    fy: 575.8,
    cx: 320.0,
    cy: 240.0,
    width: WIDTH,
    height: HEIGHT,
};

/// What the depth callback hands to [`Freenect::read`] (boxed: its address is the device's
/// user pointer).
struct Shared {
    pixels: Vec<u16>,
    fresh: bool,
    arrival_ns: u64,
    timestamp: u32,
}

extern "C" fn on_depth(dev: *mut Device, depth: *mut c_void, timestamp: u32) {
    // SAFETY: the user pointer is the `Shared` that `Freenect` owns, set before the stream
    // starts and valid until after it stopped; libfreenect calls back only from
    // `freenect_process_events*`, which `read` calls with `&mut self`.
    let shared = unsafe { &mut *freenect_get_user(dev).cast::<Shared>() };
    // SAFETY: in 640×480 depth modes the buffer holds 640 × 480 u16 (libfreenect's mode
    // bytes). Read as bytes: fakenect hands a pointer just past the PGM header, not aligned.
    let src =
        unsafe { std::slice::from_raw_parts(depth.cast::<u8>(), (WIDTH * HEIGHT) as usize * 2) };
    for (d, b) in shared.pixels.iter_mut().zip(src.chunks_exact(2)) {
        *d = u16::from_ne_bytes([b[0], b[1]]);
    }
    shared.fresh = true;
    shared.arrival_ns = monotonic_ns();
    shared.timestamp = timestamp;
}

/// A Kinect v1 (or a fakenect dump) streaming depth.
pub struct Freenect {
    ctx: *mut Context,
    dev: *mut Device,
    shared: Box<Shared>,
    /// Raw disparity (fakenect) to mm; `None` when the device gives mm.
    raw_to_mm: Option<Vec<u16>>,
    intrinsics: Intrinsics,
    intrinsics_from: &'static str,
    index: i32,
    frames: u64,
    last_frame: Instant,
    stall: Duration,
    ended: bool,
}

impl Freenect {
    /// Whether the fakenect replay library is what runs (its `FAKENECT_PATH` is set).
    pub fn is_fakenect() -> bool {
        std::env::var_os("FAKENECT_PATH").is_some()
    }

    /// Opens device `index` and starts its depth stream; `intrinsics` overrides the nominal
    /// Kinect v1 ones. No frame for `stall` ends the stream with [`CameraError::Stalled`].
    pub fn open(index: i32, intrinsics: Option<Intrinsics>, stall: Duration) -> Result<Self> {
        let fake = Self::is_fakenect();
        if fake {
            let path = std::path::PathBuf::from(std::env::var_os("FAKENECT_PATH").unwrap());
            // fakenect exits the process when its index is missing: check first.
            if !path.join("INDEX.txt").is_file() {
                return Err(CameraError::NoDevice(format!(
                    "freenect: FAKENECT_PATH={} holds no INDEX.txt (a fakenect dump: `kinehand data fakenect-dump`)",
                    path.display()
                )));
            }
        }
        let mut ctx = std::ptr::null_mut();
        // SAFETY: plain C calls on pointers libfreenect gave us.
        unsafe {
            if freenect_init(&mut ctx, std::ptr::null_mut()) < 0 || ctx.is_null() {
                return Err(CameraError::NoDevice(
                    "freenect: no Kinect found (libfreenect could not start libusb: no USB here?)"
                        .into(),
                ));
            }
            freenect_set_log_level(ctx, LOG_ERROR);
            freenect_select_subdevices(ctx, DEVICE_CAMERA);
            let n = freenect_num_devices(ctx);
            if n <= 0 {
                freenect_shutdown(ctx);
                return Err(CameraError::NoDevice(
                    "freenect: no Kinect found (libfreenect sees 0 devices)".into(),
                ));
            }
            if index < 0 || index >= n {
                freenect_shutdown(ctx);
                return Err(CameraError::NoDevice(format!(
                    "freenect: no device {index} (libfreenect sees {n}: 0..{})",
                    n - 1
                )));
            }
            let mut dev = std::ptr::null_mut();
            if freenect_open_device(ctx, &mut dev, index) < 0 || dev.is_null() {
                freenect_shutdown(ctx);
                return Err(CameraError::Library {
                    call: "freenect_open_device",
                    detail: format!("device {index} could not be opened (in use? permissions?)"),
                });
            }
            let format = if fake { DEPTH_11BIT } else { DEPTH_MM };
            let mode = freenect_find_depth_mode(RESOLUTION_MEDIUM, format);
            if mode.is_valid == 0
                || (mode.width, mode.height) != (WIDTH as i16, HEIGHT as i16)
                || freenect_set_depth_mode(dev, mode) < 0
            {
                freenect_close_device(dev);
                freenect_shutdown(ctx);
                return Err(CameraError::BadMode(format!(
                    "freenect: the 640×480 {} depth mode is not available",
                    if fake { "11-bit" } else { "mm" }
                )));
            }
            let mut shared = Box::new(Shared {
                pixels: vec![0; (WIDTH * HEIGHT) as usize],
                fresh: false,
                arrival_ns: 0,
                timestamp: 0,
            });
            freenect_set_user(dev, (&mut *shared as *mut Shared).cast());
            freenect_set_depth_callback(dev, on_depth);
            if freenect_start_depth(dev) < 0 {
                freenect_close_device(dev);
                freenect_shutdown(ctx);
                return Err(CameraError::Library {
                    call: "freenect_start_depth",
                    detail: format!("device {index} would not stream depth"),
                });
            }
            let (intrinsics, intrinsics_from) = match intrinsics {
                Some(k) => (k, "as given"),
                None => (KINECT_V1_DEPTH, "the Kinect v1 depth camera's nominal ones"),
            };
            Ok(Freenect {
                ctx,
                dev,
                shared,
                raw_to_mm: fake.then(fakenect::raw_to_mm_table),
                intrinsics,
                intrinsics_from,
                index,
                frames: 0,
                last_frame: Instant::now(),
                stall,
                ended: false,
            })
        }
    }
}

// SAFETY: the context and device are used by one thread at a time (`read` and `drop` take
// `&mut self`); libfreenect has no thread affinity, only no concurrent use of a context.
unsafe impl Send for Freenect {}

impl DepthSource for Freenect {
    fn describe(&self) -> String {
        let k = self.intrinsics;
        format!(
            "freenect device {}{}: 640×480 depth in {}, intrinsics fx {:.1} fy {:.1} cx {:.1} cy {:.1} ({}), capture time: the callback's arrival",
            self.index,
            if self.raw_to_mm.is_some() { " (fakenect dump)" } else { "" },
            if self.raw_to_mm.is_some() { "raw 11-bit disparity converted to mm" } else { "mm" },
            k.fx,
            k.fy,
            k.cx,
            k.cy,
            self.intrinsics_from
        )
    }

    fn read(&mut self, timeout: Duration, pixels: &mut Vec<u16>) -> Result<Option<FrameInfo>> {
        if self.ended {
            return Err(CameraError::NoDevice(
                "freenect: the fakenect dump has no more frames".into(),
            ));
        }
        let deadline = Instant::now() + timeout;
        self.shared.fresh = false;
        while !self.shared.fresh {
            let left = deadline.saturating_duration_since(Instant::now());
            let mut tv = Timeval {
                tv_sec: left.as_secs() as i64,
                tv_usec: i64::from(left.subsec_micros()),
            };
            // SAFETY: the context is live; callbacks write into `self.shared` (see on_depth).
            let r = unsafe { freenect_process_events_timeout(self.ctx, &mut tv) };
            if r < 0 {
                if self.raw_to_mm.is_some() {
                    self.ended = true;
                    return Err(CameraError::NoDevice(
                        "freenect: the fakenect dump has no more frames".into(),
                    ));
                }
                return Err(CameraError::Library {
                    call: "freenect_process_events_timeout",
                    detail: format!("error {r} (device unplugged?)"),
                });
            }
            if !self.shared.fresh && Instant::now() >= deadline {
                if self.last_frame.elapsed() > self.stall {
                    return Err(CameraError::Stalled(self.stall));
                }
                return Ok(None);
            }
        }
        self.last_frame = Instant::now();
        pixels.clear();
        match &self.raw_to_mm {
            Some(table) => pixels.extend(
                self.shared
                    .pixels
                    .iter()
                    .map(|&r| table[usize::from(r.min(fakenect::RAW_NO_VALUE))]),
            ),
            None => pixels.extend_from_slice(&self.shared.pixels),
        }
        self.frames += 1;
        Ok(Some(FrameInfo {
            intrinsics: self.intrinsics,
            depth_unit_mm: 1.0,
            capture_ns: self.shared.arrival_ns,
            frame_index: u64::from(self.shared.timestamp),
        }))
    }
}

impl Drop for Freenect {
    fn drop(&mut self) {
        // SAFETY: stop before the callback's target goes away; then close and shut down.
        unsafe {
            freenect_stop_depth(self.dev);
            freenect_close_device(self.dev);
            freenect_shutdown(self.ctx);
        }
    }
}
