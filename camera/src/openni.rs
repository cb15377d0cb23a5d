//! OpenNI2 as a [`DepthSource`], through its C API (`OniCAPI.h`, OpenNI 2.2): PrimeSense,
//! Asus Xtion and Orbbec Astra class devices.
//!
//! - [`list`]: the devices OpenNI sees (URI, vendor, name, USB ids);
//! - [`OpenNi::open`]: a device by URI, by index, or the first; a depth mode by resolution and
//!   rate among the device's mm and 100 µm modes;
//! - intrinsics from the stream's horizontal and vertical field of view;
//! - capture times: the frame's device timestamp (µs) mapped onto `CLOCK_MONOTONIC`
//!   ([`ClockMap`]);
//! - a resolution change mid-stream (another process, a driver reset) is followed: every
//!   frame carries its own size and intrinsics.

use std::ffi::{c_char, c_int, c_void, CStr, CString};
use std::time::{Duration, Instant};

use kinehand_proto::monotonic_ns;

use crate::{intrinsics_from_fov, CameraError, ClockMap, DepthSource, FrameInfo, Result};

const ONI_MAX_STR: usize = 256;
const API_VERSION: c_int = 2 * 1000 + 2;
const STATUS_OK: c_int = 0;
const STATUS_TIME_OUT: c_int = 102;
const SENSOR_DEPTH: c_int = 3;
const PIXEL_DEPTH_1_MM: c_int = 100;
const PIXEL_DEPTH_100_UM: c_int = 101;
const PROP_HORIZONTAL_FOV: c_int = 1;
const PROP_VERTICAL_FOV: c_int = 2;
const PROP_VIDEO_MODE: c_int = 3;

#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct VideoMode {
    pixel_format: c_int,
    resolution_x: c_int,
    resolution_y: c_int,
    fps: c_int,
}

#[repr(C)]
struct SensorInfo {
    sensor_type: c_int,
    num_supported_video_modes: c_int,
    supported_video_modes: *const VideoMode,
}

#[repr(C)]
struct DeviceInfo {
    uri: [c_char; ONI_MAX_STR],
    vendor: [c_char; ONI_MAX_STR],
    name: [c_char; ONI_MAX_STR],
    usb_vendor_id: u16,
    usb_product_id: u16,
}

#[repr(C)]
struct Frame {
    data_size: c_int,
    data: *mut c_void,
    sensor_type: c_int,
    timestamp: u64,
    frame_index: c_int,
    width: c_int,
    height: c_int,
    video_mode: VideoMode,
    cropping_enabled: c_int,
    crop_origin_x: c_int,
    crop_origin_y: c_int,
    stride: c_int,
}

type Handle = *mut c_void;

#[link(name = "OpenNI2")]
extern "C" {
    fn oniInitialize(api_version: c_int) -> c_int;
    fn oniShutdown();
    fn oniGetExtendedError() -> *const c_char;
    fn oniGetDeviceList(devices: *mut *mut DeviceInfo, count: *mut c_int) -> c_int;
    fn oniReleaseDeviceList(devices: *mut DeviceInfo) -> c_int;
    fn oniDeviceOpen(uri: *const c_char, device: *mut Handle) -> c_int;
    fn oniDeviceClose(device: Handle) -> c_int;
    fn oniDeviceGetSensorInfo(device: Handle, sensor: c_int) -> *const SensorInfo;
    fn oniDeviceCreateStream(device: Handle, sensor: c_int, stream: *mut Handle) -> c_int;
    fn oniStreamDestroy(stream: Handle);
    fn oniStreamStart(stream: Handle) -> c_int;
    fn oniStreamStop(stream: Handle);
    fn oniStreamSetProperty(stream: Handle, id: c_int, data: *const c_void, size: c_int) -> c_int;
    fn oniStreamGetProperty(
        stream: Handle,
        id: c_int,
        data: *mut c_void,
        size: *mut c_int,
    ) -> c_int;
    fn oniWaitForAnyStream(
        streams: *mut Handle,
        count: c_int,
        index: *mut c_int,
        timeout_ms: c_int,
    ) -> c_int;
    fn oniStreamReadFrame(stream: Handle, frame: *mut *mut Frame) -> c_int;
    fn oniFrameRelease(frame: *mut Frame);
}

fn extended_error() -> String {
    // SAFETY: OpenNI returns a NUL-terminated string it owns (or null).
    unsafe {
        let p = oniGetExtendedError();
        if p.is_null() {
            String::new()
        } else {
            CStr::from_ptr(p).to_string_lossy().trim().to_string()
        }
    }
}

fn check(call: &'static str, status: c_int) -> Result<()> {
    if status == STATUS_OK {
        Ok(())
    } else {
        Err(CameraError::Library {
            call,
            detail: format!("status {status}: {}", extended_error()),
        })
    }
}

fn text(chars: &[c_char]) -> String {
    let bytes: Vec<u8> = chars
        .iter()
        .take_while(|&&c| c != 0)
        .map(|&c| c as u8)
        .collect();
    String::from_utf8_lossy(&bytes).into_owned()
}

/// One device OpenNI sees.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Device {
    pub uri: String,
    pub vendor: String,
    pub name: String,
    pub usb_vendor_id: u16,
    pub usb_product_id: u16,
}

/// OpenNI initialized for as long as this lives.
struct Library;

impl Library {
    fn start() -> Result<Library> {
        // SAFETY: plain C call; balanced by oniShutdown in Drop.
        check("oniInitialize", unsafe { oniInitialize(API_VERSION) })?;
        Ok(Library)
    }

    fn devices(&self) -> Result<Vec<Device>> {
        let mut list = std::ptr::null_mut();
        let mut n: c_int = 0;
        // SAFETY: OpenNI fills a list it owns until oniReleaseDeviceList.
        unsafe {
            check("oniGetDeviceList", oniGetDeviceList(&mut list, &mut n))?;
            let out = if list.is_null() || n <= 0 {
                Vec::new()
            } else {
                std::slice::from_raw_parts(list, n as usize)
                    .iter()
                    .map(|d| Device {
                        uri: text(&d.uri),
                        vendor: text(&d.vendor),
                        name: text(&d.name),
                        usb_vendor_id: d.usb_vendor_id,
                        usb_product_id: d.usb_product_id,
                    })
                    .collect()
            };
            if !list.is_null() {
                oniReleaseDeviceList(list);
            }
            Ok(out)
        }
    }
}

impl Drop for Library {
    fn drop(&mut self) {
        // SAFETY: balanced with oniInitialize.
        unsafe { oniShutdown() }
    }
}

fn no_device() -> CameraError {
    CameraError::NoDevice(
        "openni: no depth camera found (OpenNI2 lists 0 devices; is one plugged in, and its driver under /usr/lib/x86_64-linux-gnu/OpenNI2/Drivers?)".into(),
    )
}

/// The devices OpenNI sees now (empty: none plugged in).
pub fn list() -> Result<Vec<Device>> {
    Library::start()?.devices()
}

/// Which device: a URI, an index into [`list`], or the first.
#[derive(Debug, Clone)]
pub enum Pick {
    First,
    Index(usize),
    Uri(String),
}

/// A depth mode request: any field left `None` takes the device's default (640 × 480 at
/// 30 frames/s where offered, else its first mm mode).
#[derive(Debug, Clone, Copy, Default)]
pub struct ModeRequest {
    pub width: Option<u32>,
    pub height: Option<u32>,
    pub fps: Option<u32>,
}

/// An open OpenNI depth stream.
pub struct OpenNi {
    device_name: String,
    uri: String,
    device: Handle,
    stream: Handle,
    mode: VideoMode,
    hfov: f64,
    vfov: f64,
    clock: ClockMap,
    last_frame: Instant,
    stall: Duration,
    // Last: shut OpenNI down after the handles close.
    _library: Library,
}

impl OpenNi {
    /// Opens the device `pick` and starts depth in the requested mode. No frame for `stall`
    /// ends the stream with [`CameraError::Stalled`].
    pub fn open(pick: &Pick, request: ModeRequest, stall: Duration) -> Result<Self> {
        let library = Library::start()?;
        let devices = library.devices()?;
        let chosen = match pick {
            Pick::First => devices.first().cloned().ok_or_else(no_device)?,
            Pick::Index(i) => devices.get(*i).cloned().ok_or_else(|| {
                if devices.is_empty() {
                    no_device()
                } else {
                    CameraError::NoDevice(format!(
                        "openni: no device {i} (OpenNI lists {}: 0..{})",
                        devices.len(),
                        devices.len() - 1
                    ))
                }
            })?,
            Pick::Uri(u) => devices
                .iter()
                .find(|d| &d.uri == u)
                .cloned()
                .ok_or_else(|| {
                    CameraError::NoDevice(format!(
                        "openni: no device with URI {u:?} (OpenNI lists {})",
                        if devices.is_empty() {
                            "none".to_string()
                        } else {
                            devices
                                .iter()
                                .map(|d| d.uri.clone())
                                .collect::<Vec<_>>()
                                .join(", ")
                        }
                    ))
                })?,
        };
        let uri = CString::new(chosen.uri.clone()).map_err(|_| no_device())?;
        let mut device: Handle = std::ptr::null_mut();
        // SAFETY: C calls on handles OpenNI gave; closed in Drop (or below on failure).
        unsafe {
            check("oniDeviceOpen", oniDeviceOpen(uri.as_ptr(), &mut device))?;
            let info = oniDeviceGetSensorInfo(device, SENSOR_DEPTH);
            if info.is_null() {
                oniDeviceClose(device);
                return Err(CameraError::BadMode(format!(
                    "openni: {} has no depth sensor",
                    chosen.name
                )));
            }
            let info = &*info;
            let modes: Vec<VideoMode> = if info.supported_video_modes.is_null() {
                Vec::new()
            } else {
                std::slice::from_raw_parts(
                    info.supported_video_modes,
                    info.num_supported_video_modes.max(0) as usize,
                )
                .iter()
                .copied()
                .filter(|m| matches!(m.pixel_format, PIXEL_DEPTH_1_MM | PIXEL_DEPTH_100_UM))
                .collect()
            };
            let mode = match choose_mode(&modes, request) {
                Ok(m) => m,
                Err(e) => {
                    oniDeviceClose(device);
                    return Err(e);
                }
            };
            let mut stream: Handle = std::ptr::null_mut();
            let created = check(
                "oniDeviceCreateStream",
                oniDeviceCreateStream(device, SENSOR_DEPTH, &mut stream),
            )
            .and_then(|()| {
                check(
                    "oniStreamSetProperty(video mode)",
                    oniStreamSetProperty(
                        stream,
                        PROP_VIDEO_MODE,
                        (&mode as *const VideoMode).cast(),
                        std::mem::size_of::<VideoMode>() as c_int,
                    ),
                )
            })
            .and_then(|()| check("oniStreamStart", oniStreamStart(stream)));
            if let Err(e) = created {
                if !stream.is_null() {
                    oniStreamDestroy(stream);
                }
                oniDeviceClose(device);
                return Err(e);
            }
            let fov = |id| {
                let mut v: f32 = 0.0;
                let mut size = std::mem::size_of::<f32>() as c_int;
                let ok = oniStreamGetProperty(stream, id, (&mut v as *mut f32).cast(), &mut size)
                    == STATUS_OK;
                (ok && v.is_finite() && v > 0.0 && v < 3.0).then_some(f64::from(v))
            };
            let (hfov, vfov) = match (fov(PROP_HORIZONTAL_FOV), fov(PROP_VERTICAL_FOV)) {
                (Some(h), Some(v)) => (h, v),
                _ => {
                    oniStreamStop(stream);
                    oniStreamDestroy(stream);
                    oniDeviceClose(device);
                    return Err(CameraError::Library {
                        call: "oniStreamGetProperty(field of view)",
                        detail: "the device reports no usable field of view, so no intrinsics"
                            .into(),
                    });
                }
            };
            Ok(OpenNi {
                device_name: format!("{} {}", chosen.vendor, chosen.name),
                uri: chosen.uri,
                device,
                stream,
                mode,
                hfov,
                vfov,
                clock: ClockMap::default(),
                last_frame: Instant::now(),
                stall,
                _library: library,
            })
        }
    }
}

fn choose_mode(modes: &[VideoMode], r: ModeRequest) -> Result<VideoMode> {
    let fits = |m: &&VideoMode| {
        r.width.is_none_or(|w| m.resolution_x as u32 == w)
            && r.height.is_none_or(|h| m.resolution_y as u32 == h)
            && r.fps.is_none_or(|f| m.fps as u32 == f)
    };
    let default = |m: &&VideoMode| (m.resolution_x, m.resolution_y, m.fps) == (640, 480, 30);
    let candidates: Vec<&VideoMode> = modes.iter().filter(fits).collect();
    candidates
        .iter()
        .find(|m| default(m) || (r.width.is_some() && r.height.is_some() && r.fps.is_some()))
        .or(candidates.first())
        .map(|m| **m)
        .ok_or_else(|| {
            let offered: Vec<String> = modes
                .iter()
                .map(|m| format!("{}x{}@{}", m.resolution_x, m.resolution_y, m.fps))
                .collect();
            CameraError::BadMode(format!(
                "openni: no depth mode {}x{}@{} (the device offers {})",
                r.width.map_or("*".into(), |v| v.to_string()),
                r.height.map_or("*".into(), |v| v.to_string()),
                r.fps.map_or("*".into(), |v| v.to_string()),
                if offered.is_empty() {
                    "no mm depth modes".to_string()
                } else {
                    offered.join(", ")
                }
            ))
        })
}

// SAFETY: the handles are used by one thread at a time (`read` and `drop` take `&mut self`);
// OpenNI's C API has no thread affinity.
unsafe impl Send for OpenNi {}

impl DepthSource for OpenNi {
    fn describe(&self) -> String {
        let k = intrinsics_from_fov(
            self.mode.resolution_x as u32,
            self.mode.resolution_y as u32,
            self.hfov,
            self.vfov,
        );
        format!(
            "openni {} ({}): depth {}x{}@{} in {}, intrinsics fx {:.1} fy {:.1} cx {:.1} cy {:.1} (from the field of view {:.1}° × {:.1}°), capture time: the device clock on CLOCK_MONOTONIC",
            self.device_name,
            self.uri,
            self.mode.resolution_x,
            self.mode.resolution_y,
            self.mode.fps,
            if self.mode.pixel_format == PIXEL_DEPTH_100_UM { "100 µm" } else { "mm" },
            k.fx,
            k.fy,
            k.cx,
            k.cy,
            self.hfov.to_degrees(),
            self.vfov.to_degrees()
        )
    }

    fn read(&mut self, timeout: Duration, pixels: &mut Vec<u16>) -> Result<Option<FrameInfo>> {
        let mut index: c_int = 0;
        let ms = timeout.as_millis().min(i32::MAX as u128) as c_int;
        // SAFETY: the stream is live; the frame is released before returning.
        unsafe {
            let status = oniWaitForAnyStream(&mut self.stream, 1, &mut index, ms);
            if status == STATUS_TIME_OUT {
                if self.last_frame.elapsed() > self.stall {
                    return Err(CameraError::Stalled(self.stall));
                }
                return Ok(None);
            }
            check("oniWaitForAnyStream", status)?;
            let mut frame: *mut Frame = std::ptr::null_mut();
            check(
                "oniStreamReadFrame",
                oniStreamReadFrame(self.stream, &mut frame),
            )?;
            let f = &*frame;
            let arrival = monotonic_ns();
            let (w, h) = (f.width.max(0) as usize, f.height.max(0) as usize);
            let stride = (f.stride.max(0) as usize).max(w * 2);
            let ok = !f.data.is_null()
                && w > 0
                && h > 0
                && f.data_size as usize >= stride * (h - 1) + w * 2;
            if !ok {
                oniFrameRelease(frame);
                return Err(CameraError::Library {
                    call: "oniStreamReadFrame",
                    detail: format!("a {w}x{h} frame of {} bytes", f.data_size),
                });
            }
            pixels.clear();
            pixels.reserve(w * h);
            let base = f.data.cast::<u8>();
            for row in 0..h {
                let src = std::slice::from_raw_parts(base.add(row * stride).cast::<u16>(), w);
                pixels.extend_from_slice(src);
            }
            let unit = if f.video_mode.pixel_format == PIXEL_DEPTH_100_UM {
                0.1
            } else {
                1.0
            };
            // The frame's own mode: a resolution change mid-stream is followed. Cropped
            // frames keep the full image's pinhole, shifted.
            let (fw, fh) = (
                f.video_mode.resolution_x.max(1) as u32,
                f.video_mode.resolution_y.max(1) as u32,
            );
            let mut k = intrinsics_from_fov(fw, fh, self.hfov, self.vfov);
            if f.cropping_enabled != 0 {
                k.cx -= f64::from(f.crop_origin_x);
                k.cy -= f64::from(f.crop_origin_y);
            }
            k.width = w as u32;
            k.height = h as u32;
            let capture_ns = self
                .clock
                .capture_ns(f.timestamp.saturating_mul(1000), arrival);
            let frame_index = f.frame_index.max(0) as u64;
            self.mode = f.video_mode;
            oniFrameRelease(frame);
            self.last_frame = Instant::now();
            Ok(Some(FrameInfo {
                intrinsics: k,
                depth_unit_mm: unit,
                capture_ns,
                frame_index,
            }))
        }
    }
}

impl Drop for OpenNi {
    fn drop(&mut self) {
        // SAFETY: handles from open, closed once.
        unsafe {
            oniStreamStop(self.stream);
            oniStreamDestroy(self.stream);
            oniDeviceClose(self.device);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn m(x: c_int, y: c_int, fps: c_int) -> VideoMode {
        VideoMode {
            pixel_format: PIXEL_DEPTH_1_MM,
            resolution_x: x,
            resolution_y: y,
            fps,
        }
    }

    #[test]
    fn modes_default_to_vga_at_30_and_refuse_what_is_not_offered() {
        let modes = [m(320, 240, 60), m(640, 480, 30), m(320, 240, 30)];
        let any = ModeRequest::default();
        assert_eq!(choose_mode(&modes, any).unwrap(), m(640, 480, 30));
        let qvga = ModeRequest {
            width: Some(320),
            height: Some(240),
            fps: None,
        };
        assert_eq!(choose_mode(&modes, qvga).unwrap(), m(320, 240, 60));
        let exact = ModeRequest {
            fps: Some(30),
            ..qvga
        };
        assert_eq!(choose_mode(&modes, exact).unwrap(), m(320, 240, 30));
        let err = choose_mode(
            &modes,
            ModeRequest {
                width: Some(1280),
                height: Some(1024),
                fps: Some(30),
            },
        )
        .unwrap_err()
        .to_string();
        assert!(err.contains("no depth mode 1280x1024@30"), "{err}");
        assert!(err.contains("640x480@30"), "{err}");
        assert!(choose_mode(&[], any).is_err());
    }
}
