//! The live 3D view (`kinehand watch --rerun`, cargo feature `rerun`; docs/VIEWER.md): logs a
//! stream to the Rerun viewer, or into an `.rrd` file, as the watcher receives its results.
//!
//! Entities (timelines `frame`, the frame's sequence, and `capture`, its capture time on
//! `CLOCK_MONOTONIC`):
//! - `world`: the camera's frame (x right, y down, z forward, metres);
//! - `world/camera`: the pinhole from the frame's intrinsics, and `world/camera/depth`, the
//!   depth image (the viewer also lifts it into 3D);
//! - `world/hands/0/joints`, `…/bones`: the 21 joints and the five finger chains, coloured by
//!   finger; `world/hands/0/truth`: the frame's ground-truth joints, grey, when it has them;
//! - `crop`: the 176×176 crop the network saw (pre-processing run again here on the frame,
//!   around the result's centre; dark is near, white is background);
//! - `series/latency_ms` (capture → received here), `series/confidence`, `series/error_mm`
//!   (against ground truth).
//!
//! Images are heavy (600 kB a 640×480 frame), so they are logged at most `image_fps` times a
//! second; joints and series for every result.

use anyhow::{Context, Result};
use kinehand_client::proto::{FrameHeader, PoseResult, Status, WireJoints, NUM_JOINTS};
use kinehand_client::transport::{self as tp, FrameReceiver};
use kinehand_depth::preprocess::{Crop, CubeConfig, Preprocessor};
use kinehand_depth::{DepthFrame, Intrinsics};
use nalgebra::Vector3;
use std::collections::VecDeque;
use std::path::PathBuf;

/// The version of the Rerun SDK this build logs with; the viewer (PyPI `rerun-sdk`) must be
/// the same (docs/VIEWER.md).
pub const RERUN_VERSION: &str = "0.36.3";

/// Frames kept for their result (the newest few: a result comes a few milliseconds after its
/// frame).
const KEPT_FRAMES: usize = 8;

/// Where the view goes.
pub enum Target {
    /// Start the viewer (the `rerun` program on `PATH`), or stream to one already running.
    Spawn,
    /// Write an `.rrd` file.
    Save(PathBuf),
}

/// Finger colours, thumb to little (RGB).
const FINGER_COLOURS: [[u8; 3]; 5] = [
    [230, 25, 75],
    [245, 130, 48],
    [60, 180, 75],
    [0, 130, 200],
    [145, 30, 180],
];
const WRIST_COLOUR: [u8; 3] = [200, 200, 200];
const TRUTH_COLOUR: [u8; 3] = [128, 128, 128];

/// The joints of finger `f` (0 thumb … 4 little) from the wrist out, in the wire's joint
/// order (W, five MCPs, then PIP, DIP, TIP per finger).
fn finger_chain(f: usize) -> [usize; 5] {
    [0, 1 + f, 6 + 3 * f, 7 + 3 * f, 8 + 3 * f]
}

/// The finger of joint `j`, `None` for the wrist.
fn finger_of(j: usize) -> Option<usize> {
    match j {
        0 => None,
        1..=5 => Some(j - 1),
        _ => Some((j - 6) / 3),
    }
}

fn metres(p: &[f32; 3]) -> [f32; 3] {
    [p[0] * 1e-3, p[1] * 1e-3, p[2] * 1e-3]
}

struct KeptFrame {
    header: FrameHeader,
    pixels: Vec<u16>,
}

/// A stream's view in Rerun: its own subscription to the stream's frames (a frames
/// subscriber slot, like a recorder's) and a recording stream.
pub struct Viewer {
    rec: rerun::RecordingStream,
    frames: FrameReceiver,
    _node: iceoryx2::node::Node<tp::Ipc>,
    kept: VecDeque<KeptFrame>,
    spare: Vec<Vec<u16>>,
    image_interval_ns: u64,
    last_image_capture_ns: Option<u64>,
    pinhole: Option<(u32, u32, [u64; 4])>,
    preprocessor: Preprocessor,
    crop: Crop,
    crop_l8: Vec<u8>,
    /// Images logged (depth image and crop pairs).
    pub images: u64,
    /// Results logged.
    pub results: u64,
}

impl Viewer {
    /// Subscribes to `stream`'s frames under `prefix` and opens the view.
    pub fn open(prefix: &str, stream: u32, target: &Target, image_fps: f64) -> Result<Viewer> {
        let node = tp::node("kinehand-viewer")?;
        let frames = FrameReceiver::new(&node, prefix, stream)
            .with_context(|| format!("cannot subscribe to the frames of stream {stream}"))?;
        let builder = rerun::RecordingStreamBuilder::new("kinehand");
        let rec = match target {
            Target::Spawn => builder.spawn().with_context(|| {
                format!(
                    "cannot start the Rerun viewer: `rerun` must be on PATH \
                     (pip install rerun-sdk=={RERUN_VERSION}; docs/VIEWER.md)"
                )
            })?,
            Target::Save(path) => builder
                .save(path)
                .with_context(|| format!("cannot write {}", path.display()))?,
        };
        rec.log_static("world", &rerun::ViewCoordinates::RDF())?;
        let cube = CubeConfig::default();
        Ok(Viewer {
            rec,
            frames,
            _node: node,
            kept: VecDeque::with_capacity(KEPT_FRAMES),
            spare: Vec::new(),
            image_interval_ns: if image_fps > 0.0 {
                (1e9 / image_fps) as u64
            } else {
                u64::MAX
            },
            last_image_capture_ns: None,
            pinhole: None,
            preprocessor: Preprocessor::new(cube),
            crop: Crop::new(cube),
            crop_l8: Vec::new(),
            images: 0,
            results: 0,
        })
    }

    /// Takes the frames that arrived, keeping those whose image is due.
    fn take_frames(&mut self) -> Result<()> {
        while let Some(sample) = self.frames.try_receive()? {
            let header = *sample.user_header();
            let due = self.image_interval_ns != u64::MAX
                && self
                    .last_image_capture_ns
                    .is_none_or(|t| header.capture_ns >= t.saturating_add(self.image_interval_ns));
            if !due {
                continue;
            }
            self.last_image_capture_ns = Some(header.capture_ns);
            if self.kept.len() == KEPT_FRAMES {
                if let Some(old) = self.kept.pop_front() {
                    self.spare.push(old.pixels);
                }
            }
            let mut pixels = self.spare.pop().unwrap_or_default();
            pixels.clear();
            pixels.extend_from_slice(sample.payload());
            self.kept.push_back(KeptFrame { header, pixels });
        }
        Ok(())
    }

    /// Logs one result received at `received_ns` (and its frame's images when kept).
    pub fn log(&mut self, r: &PoseResult, received_ns: u64) -> Result<()> {
        self.take_frames()?;
        let rec = &self.rec;
        rec.set_time_sequence("frame", r.sequence as i64);
        rec.set_duration_secs("capture", r.capture_ns as f64 * 1e-9);
        rec.log(
            "series/latency_ms",
            &rerun::Scalars::single(r.age_ns(received_ns) as f64 * 1e-6),
        )?;
        if r.has_pose == 1 && r.status == Status::OK {
            rec.log(
                "series/confidence",
                &rerun::Scalars::single(f64::from(r.confidence)),
            )?;
            log_hand(rec, "world/hands/0", &r.joints)?;
        } else {
            rec.log("world/hands/0", &rerun::Clear::new(true))?;
        }
        if let Some(e) = r.hands().find_map(|h| h.gt_error_mm) {
            rec.log("series/error_mm", &rerun::Scalars::single(f64::from(e)))?;
        }
        // The kept frame of this result, if any; older kept frames will get no result now.
        while self
            .kept
            .front()
            .is_some_and(|k| k.header.sequence < r.sequence)
        {
            if let Some(old) = self.kept.pop_front() {
                self.spare.push(old.pixels);
            }
        }
        if self
            .kept
            .front()
            .is_some_and(|k| k.header.sequence == r.sequence)
        {
            if let Some(k) = self.kept.pop_front() {
                self.log_images(&k, r)?;
                self.spare.push(k.pixels);
            }
        }
        self.results += 1;
        Ok(())
    }

    fn log_images(&mut self, k: &KeptFrame, r: &PoseResult) -> Result<()> {
        let h = &k.header;
        let key = (
            h.width,
            h.height,
            [
                h.fx.to_bits(),
                h.fy.to_bits(),
                h.cx.to_bits(),
                h.cy.to_bits(),
            ],
        );
        if self.pinhole != Some(key) {
            let (fx, fy, cx, cy) = (h.fx as f32, h.fy as f32, h.cx as f32, h.cy as f32);
            self.rec.log(
                "world/camera",
                &rerun::Pinhole::new([[fx, 0.0, 0.0], [0.0, fy, 0.0], [cx, cy, 1.0]])
                    .with_resolution([h.width as f32, h.height as f32])
                    .with_camera_xyz(rerun::components::ViewCoordinates::RDF),
            )?;
            self.pinhole = Some(key);
        }
        let bytes: Vec<u8> = k.pixels.iter().flat_map(|p| p.to_le_bytes()).collect();
        self.rec.log(
            "world/camera/depth",
            &rerun::DepthImage::from_gray16(bytes, [h.width, h.height])
                .with_meter(1000.0 / h.depth_unit_mm.max(1e-6)),
        )?;
        match h.ground_truth.get() {
            Some(truth) => log_points(&self.rec, "world/hands/0/truth", truth, true)?,
            None => self
                .rec
                .log("world/hands/0/truth", &rerun::Clear::new(false))?,
        }
        if r.has_pose == 1 {
            let frame = DepthFrame {
                intrinsics: Intrinsics {
                    fx: h.fx,
                    fy: h.fy,
                    cx: h.cx,
                    cy: h.cy,
                    width: h.width,
                    height: h.height,
                },
                depth_unit_mm: f64::from(h.depth_unit_mm),
                pixels: k.pixels.clone(),
            };
            let com = Vector3::new(
                f64::from(r.com[0]),
                f64::from(r.com[1]),
                f64::from(r.com[2]),
            );
            if self.preprocessor.run(&frame, &com, &mut self.crop).is_ok() {
                self.crop_l8.clear();
                self.crop_l8.extend(
                    self.crop
                        .image
                        .iter()
                        .map(|&v| ((v.clamp(-1.0, 1.0) + 1.0) * 127.5).round() as u8),
                );
                let n = self.crop.geometry.cube.size_px as u32;
                self.rec
                    .log("crop", &rerun::Image::from_l8(self.crop_l8.clone(), [n, n]))?;
            }
        }
        self.images += 1;
        Ok(())
    }

    /// Flushes what is logged (the file is complete when this returns).
    pub fn finish(self) -> Result<()> {
        self.rec.flush_blocking()?;
        Ok(())
    }
}

/// One hand: joints coloured by finger, and the five finger chains.
fn log_hand(rec: &rerun::RecordingStream, path: &str, joints: &WireJoints) -> Result<()> {
    log_points(rec, &format!("{path}/joints"), joints, false)?;
    let strips = (0..5).map(|f| finger_chain(f).map(|j| metres(&joints[j])));
    let colours = FINGER_COLOURS.map(|[r, g, b]| rerun::Color::from_rgb(r, g, b));
    rec.log(
        format!("{path}/bones"),
        &rerun::LineStrips3D::new(strips)
            .with_colors(colours)
            .with_radii([rerun::Radius::new_scene_units(0.003)]),
    )?;
    Ok(())
}

fn log_points(
    rec: &rerun::RecordingStream,
    path: &str,
    joints: &WireJoints,
    truth: bool,
) -> Result<()> {
    let colours = (0..NUM_JOINTS).map(|j| {
        let [r, g, b] = if truth {
            TRUTH_COLOUR
        } else {
            finger_of(j).map_or(WRIST_COLOUR, |f| FINGER_COLOURS[f])
        };
        rerun::Color::from_rgb(r, g, b)
    });
    rec.log(
        path,
        &rerun::Points3D::new(joints.iter().map(metres))
            .with_colors(colours)
            .with_radii([rerun::Radius::new_scene_units(if truth {
                0.004
            } else {
                0.006
            })]),
    )?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn finger_chains_cover_every_joint_once_besides_the_wrist() {
        let mut seen = [0; NUM_JOINTS];
        for f in 0..5 {
            let chain = finger_chain(f);
            assert_eq!(chain[0], 0);
            for &j in &chain[1..] {
                seen[j] += 1;
                assert_eq!(finger_of(j), Some(f), "joint {j}");
                // The names agree: every joint of the chain starts with the finger's letter.
                assert_eq!(
                    kinehand_client::proto::JOINT_NAMES[j].as_bytes()[0],
                    b"TIMRP"[f],
                    "joint {j}"
                );
            }
        }
        assert_eq!(seen[0], 0);
        assert!(seen[1..].iter().all(|&n| n == 1));
        assert_eq!(finger_of(0), None);
    }
}
