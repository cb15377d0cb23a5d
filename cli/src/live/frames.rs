//! The frames a live tool sends: a pre-rendered loop of smooth synthetic motion, or a dataset
//! folder's frames with their labels as ground truth, held in memory.

use crate::args::{ReplaySource, SynthLoopArgs};
use anyhow::{bail, ensure, Context, Result};
use kinehand_client::FrameLoan;
use kinehand_data::labels::ModelJoints;
use kinehand_data::readers::{intrinsics_of, ReadError};
use kinehand_depth::{DepthFrame, Intrinsics};
use kinehand_hand::prelude::*;
use kinehand_proto::{HandHint, WireJoints};
use kinehand_synth::{
    motion, Background, NoiseOptions, RenderOptions, SamplerConfig, SynthConfig, SynthFrame,
    SynthRng, Synthesizer, Wall,
};
use nalgebra::Vector3;
use std::path::Path;
use std::time::Instant;

/// One stored frame: the bounding box of its measured pixels (the rest is 0, which a fresh
/// loan already holds), its ground truth and its tag.
struct LoopFrame {
    u0: usize,
    v0: usize,
    width: usize,
    height: usize,
    /// `width × height` pixels of the box, row-major.
    pixels: Vec<u16>,
    truth: Option<WireJoints>,
    tag: u64,
    /// The producer's hint (a recording's frames keep theirs; the others send none).
    hint: HandHint,
}

/// Frames ready to send, in order.
pub struct FrameLoop {
    pub intrinsics: Intrinsics,
    pub depth_unit_mm: f64,
    frames: Vec<LoopFrame>,
    /// What the frames are, for the tools' output.
    pub description: String,
    /// Loop frames per second of wall time (`--motion-fps`); `None`: one frame per send.
    pub motion_fps: Option<f64>,
    /// A recording's capture times, ns after its first frame (for `--realtime`).
    pub offsets_ns: Option<Vec<u64>>,
}

/// The motion's key poses come from the sampler at these distances, front views only (a
/// hand turning between palm and back toward the camera).
const LOOP_DISTANCE_MM: (f64, f64) = (300.0, 600.0);
const LOOP_VIEW_WEIGHTS: [f64; 3] = [0.5, 0.5, 0.0];
/// The wall of `--background`: this far behind the farthest joint of any key pose.
const WALL_GAP_MM: f64 = 250.0;
/// Sensor-noise stream of the loop's frames (any constant apart from the synth crate's).
const NOISE_STREAM: u64 = 0x6c6f_6f70;
/// Replay keeps its frames in memory; more than this is refused.
const MAX_REPLAY_BYTES: usize = 1 << 30;

impl FrameLoop {
    fn new(intrinsics: Intrinsics, depth_unit_mm: f64) -> Self {
        FrameLoop {
            intrinsics,
            depth_unit_mm,
            frames: Vec::new(),
            description: String::new(),
            motion_fps: None,
            offsets_ns: None,
        }
    }

    pub fn len(&self) -> usize {
        self.frames.len()
    }

    /// Bytes of stored pixels.
    pub fn bytes(&self) -> usize {
        self.frames.iter().map(|f| f.pixels.len() * 2).sum()
    }

    /// The ground truth of frame `i`.
    pub fn truth(&self, i: usize) -> Option<&WireJoints> {
        self.frames[i].truth.as_ref()
    }

    /// The tag of frame `i` (echoed back in its result's `user_tag`).
    pub fn tag(&self, i: usize) -> u64 {
        self.frames[i].tag
    }

    /// The index of the frame whose tag is `tag` (tags echo back in results' `user_tag`).
    pub fn position_of_tag(&self, tag: u64) -> Option<usize> {
        self.frames.iter().position(|f| f.tag == tag)
    }

    /// Frame `i` as a depth frame again (for pictures).
    pub fn depth_frame(&self, i: usize) -> DepthFrame {
        let f = &self.frames[i];
        let mut out = DepthFrame::empty(self.intrinsics, self.depth_unit_mm);
        let w = self.intrinsics.width as usize;
        for row in 0..f.height {
            let dst = (f.v0 + row) * w + f.u0;
            out.pixels[dst..dst + f.width]
                .copy_from_slice(&f.pixels[row * f.width..(row + 1) * f.width]);
        }
        out
    }

    fn push(&mut self, frame: &DepthFrame, truth: Option<WireJoints>, tag: u64) {
        self.push_with_hint(frame, truth, tag, HandHint::none());
    }

    fn push_with_hint(
        &mut self,
        frame: &DepthFrame,
        truth: Option<WireJoints>,
        tag: u64,
        hint: HandHint,
    ) {
        let (w, h) = (frame.width(), frame.height());
        let (mut u0, mut u1, mut v0, mut v1) = (w, 0, h, 0);
        for (v, row) in frame.pixels.chunks_exact(w).enumerate() {
            if let (Some(a), Some(b)) = (
                row.iter().position(|&d| d != 0),
                row.iter().rposition(|&d| d != 0),
            ) {
                u0 = u0.min(a);
                u1 = u1.max(b + 1);
                v0 = v0.min(v);
                v1 = v + 1;
            }
        }
        let (u0, v0, width, height) = if u1 > u0 {
            (u0, v0, u1 - u0, v1 - v0)
        } else {
            (0, 0, 0, 0) // all zero: sent as such (the service answers bad-frame)
        };
        let mut pixels = Vec::with_capacity(width * height);
        for row in v0..v0 + height {
            pixels.extend_from_slice(&frame.pixels[row * w + u0..row * w + u0 + width]);
        }
        self.frames.push(LoopFrame {
            u0,
            v0,
            width,
            height,
            pixels,
            truth,
            tag,
            hint,
        });
    }

    /// Copies frame `i` into a fresh (zeroed) loan, with its ground truth and tag.
    pub(crate) fn fill(&self, i: usize, loan: &mut FrameLoan) {
        let f = &self.frames[i];
        let w = self.intrinsics.width as usize;
        let px = loan.pixels_mut();
        for row in 0..f.height {
            let dst = (f.v0 + row) * w + f.u0;
            px[dst..dst + f.width].copy_from_slice(&f.pixels[row * f.width..(row + 1) * f.width]);
        }
        loan.set_tag(f.tag).set_hint(f.hint);
        if let Some(truth) = &f.truth {
            loan.set_ground_truth(truth);
        }
    }

    /// A smooth loop of one synthetic subject's hand: key poses from the synth crate's
    /// sampler, eased in between (smoothstep: the hand slows into each key pose), rendered
    /// and given sensor noise like `data synth`'s frames. Tags are the loop indices.
    pub fn synth(args: &SynthLoopArgs) -> Result<FrameLoop> {
        ensure!(
            args.loop_frames >= 2,
            "--loop-frames must be at least 2 (got {})",
            args.loop_frames
        );
        ensure!(
            (2..=args.loop_frames).contains(&args.key_poses),
            "--key-poses must be 2 to --loop-frames ({}), got {}",
            args.loop_frames,
            args.key_poses
        );
        ensure!(
            args.seed <= u64::from(u32::MAX) && args.subject < 1000,
            "--seed must fit a subject id (seed·1000 + k) and --subject be below 1000"
        );
        let started = Instant::now();
        let intrinsics = intrinsics_of(args.camera.into());
        let mut config = SamplerConfig::new(intrinsics);
        config.distance_mm = LOOP_DISTANCE_MM;
        config.view_weights = LOOP_VIEW_WEIGHTS;
        let mut synth = Synthesizer::new(SynthConfig {
            seed: args.seed,
            sampler: config,
            render: RenderOptions::default(),
            noise: NoiseOptions::default(),
        })?;
        let keys: Vec<_> = (0..args.key_poses as u64)
            .map(|k| {
                let k = if args.still { 0 } else { k };
                synth
                    .sampler()
                    .sample(args.seed, args.subject, args.motion_seed, k)
            })
            .collect();
        let model = *synth.sampler().model();
        let background = args.background.then(|| {
            let far = keys
                .iter()
                .flat_map(|k| model.fkine(&k.params))
                .map(|j| j.z)
                .fold(0.0, f64::max);
            Background {
                wall: Some(Wall::fronto_parallel(far + WALL_GAP_MM)),
                body: None,
            }
        });
        let mut frame = SynthFrame::empty(intrinsics);
        let mut out = FrameLoop::new(intrinsics, 1.0);
        let (n, k) = (args.loop_frames, args.key_poses);
        for i in 0..n {
            let (from, to, s) = motion::loop_position(i, n, k);
            let (a, b) = (&keys[from], &keys[to]);
            let params = motion::blend(&a.params, &b.params, s);
            let arm = motion::blend_arm(&a.arm, &b.arm, s);
            let mut rng = SynthRng::from_parts(&[
                NOISE_STREAM,
                args.seed,
                u64::from(args.subject),
                args.motion_seed,
                i as u64,
            ]);
            synth.render_scene_into(&params, &arm, |_, _| background, &mut rng, &mut frame)?;
            out.push(&frame.frame, Some(to_wire(&frame.joints)), i as u64);
        }
        out.motion_fps = (args.motion_fps > 0.0).then_some(args.motion_fps);
        out.description = format!(
            "synthetic loop: {n} frames ({} MB) of subject {} (seed {}, k {}) {} (motion seed {}), {}×{} {} camera{}, rendered in {:.2} s",
            out.bytes() / 1_000_000,
            args.seed * 1000 + u64::from(args.subject),
            args.seed,
            args.subject,
            if args.still {
                "holding one pose".to_string()
            } else {
                format!("moving through {k} key poses")
            },
            args.motion_seed,
            intrinsics.width,
            intrinsics.height,
            DatasetFormat::from(args.camera).name(),
            if args.background { ", wall behind" } else { "" },
            started.elapsed().as_secs_f64()
        );
        if let Some(fps) = out.motion_fps {
            out.description += &format!(", {:.1} s of motion per loop", out.len() as f64 / fps);
        }
        Ok(out)
    }

    /// The frames of a dataset folder with 21-joint ground truth: the labels themselves
    /// where they are the 21 joints (MSRA, HANDS 2017), else (NYU, ICVL) FKINE of the hand
    /// model fitted to the labels by inverse kinematics, one shape over the selected frames,
    /// as `data prepare` does. Frames without a readable image are skipped and counted.
    /// Tags are the dataset frame indices.
    pub fn replay(args: &ReplaySource) -> Result<FrameLoop> {
        let started = Instant::now();
        let (Some(format), Some(root)) = (args.format, args.root.as_deref()) else {
            bail!("a dataset replay needs --format and --root");
        };
        let format: DatasetFormat = format.into();
        let reader = crate::args::open_dataset(format, root, args.labels.as_deref())?;
        let len = reader.len();
        ensure!(len > 0, "{} holds no labelled frames", root.display());
        let range = match &args.frames {
            Some(t) => crate::args::parse_range(t, len)?,
            None => 0..len,
        };
        let k = reader.intrinsics();
        let frame_bytes = k.width as usize * k.height as usize * 2;
        if range.len() * frame_bytes > MAX_REPLAY_BYTES {
            bail!(
                "--frames selects {} frames ({} MB); replay holds its frames in memory, at most {} MB: choose a smaller --frames range",
                range.len(),
                range.len() * frame_bytes / 1_000_000,
                MAX_REPLAY_BYTES / 1_000_000
            );
        }
        let model_joints = kinehand_data::labels::model_joints(reader.labels(), range.clone())
            .context("fitting the hand model to the labels")?;
        let truth: Vec<WireJoints> = model_joints.joints().iter().map(to_wire).collect();
        let truth_from = match &model_joints {
            ModelJoints::Labelled(_) => "the 21 labelled joints".to_string(),
            ModelJoints::Fitted {
                mean_residual_mm, ..
            } => format!(
                "the hand model fitted to the {} labels (IK, one shape; mean residual {mean_residual_mm:.1} mm)",
                format.name()
            ),
        };
        let mut out = FrameLoop::new(k, 1.0);
        let (mut missing, mut unreadable, mut first_skip) = (0usize, 0usize, None);
        for (n, i) in range.clone().enumerate() {
            match reader.frame(i) {
                Ok(sample) => {
                    out.depth_unit_mm = sample.frame.depth_unit_mm;
                    out.push(&sample.frame, Some(truth[n]), i as u64);
                }
                Err(e) => {
                    match e {
                        ReadError::MissingImage { .. } => missing += 1,
                        _ => unreadable += 1,
                    }
                    first_skip.get_or_insert_with(|| e.to_string());
                }
            }
        }
        if out.frames.is_empty() {
            bail!(
                "none of the {} frames {}..{} has a readable image (first: {})",
                range.len(),
                range.start,
                range.end,
                first_skip.unwrap_or_default()
            );
        }
        let skipped = if missing + unreadable > 0 {
            format!(
                "; skipped {missing} without an image and {unreadable} unreadable (first: {})",
                first_skip.unwrap_or_default()
            )
        } else {
            String::new()
        };
        out.description = format!(
            "replay: {} {} frames of {}..{} from {} ({} MB, read in {:.2} s), ground truth: {truth_from}{skipped}",
            out.len(),
            format.name(),
            range.start,
            range.end,
            root.display(),
            out.bytes() / 1_000_000,
            started.elapsed().as_secs_f64()
        );
        Ok(out)
    }
}

impl FrameLoop {
    /// The frames of one stream of a recording (`kinehand record`), as they were sent: pixels,
    /// intrinsics, depth unit, hint, ground truth and tag; only the sequence numbers and
    /// capture times are new when sent again. The capture times are kept for `--realtime`.
    /// One resolution and one set of intrinsics per replay: a recording whose camera changed
    /// them is refused at the first frame that differs. Frames whose payload is not
    /// width × height pixels are skipped and counted.
    pub fn from_recording(path: &Path, stream: Option<u32>) -> Result<FrameLoop> {
        let started = Instant::now();
        let mut out: Option<FrameLoop> = None;
        let mut offsets = Vec::new();
        let (mut first_ns, mut stream_of, mut odd, mut other_streams) = (None, stream, 0u64, 0u64);
        let mut bytes = 0usize;
        for (i, entry) in kinehand_recording::RecordingReader::open(path)?.enumerate() {
            let kinehand_recording::Entry::Frame { header, pixels, .. } = entry? else {
                continue;
            };
            let s = *stream_of.get_or_insert(header.stream);
            if header.stream != s {
                other_streams += 1;
                continue;
            }
            if pixels.len() as u64 != header.pixel_count() || header.width == 0 {
                odd += 1;
                continue;
            }
            let k = Intrinsics {
                fx: header.fx,
                fy: header.fy,
                cx: header.cx,
                cy: header.cy,
                width: header.width,
                height: header.height,
            };
            let unit = f64::from(header.depth_unit_mm);
            let frames = out.get_or_insert_with(|| FrameLoop::new(k, unit));
            if frames.intrinsics != k || frames.depth_unit_mm != unit {
                bail!(
                    "{}: message {i} (sequence {}) is a {}×{} frame with intrinsics {:?} and depth unit {} mm, but the stream started as {}×{} with {:?} and {} mm: replay sends one camera mode (split the recording)",
                    path.display(),
                    header.sequence,
                    k.width,
                    k.height,
                    (k.fx, k.fy, k.cx, k.cy),
                    unit,
                    frames.intrinsics.width,
                    frames.intrinsics.height,
                    (frames.intrinsics.fx, frames.intrinsics.fy, frames.intrinsics.cx, frames.intrinsics.cy),
                    frames.depth_unit_mm
                );
            }
            bytes += pixels.len() * 2;
            ensure!(
                bytes <= MAX_REPLAY_BYTES,
                "{}: replay holds its frames in memory, at most {} MB; this stream has more",
                path.display(),
                MAX_REPLAY_BYTES / 1_000_000
            );
            let first = *first_ns.get_or_insert(header.capture_ns);
            offsets.push(header.capture_ns.saturating_sub(first));
            let frame = DepthFrame {
                intrinsics: k,
                depth_unit_mm: unit,
                pixels,
            };
            frames.push_with_hint(
                &frame,
                header.ground_truth.get().copied(),
                header.user_tag,
                header.hint,
            );
        }
        let Some(mut frames) = out else {
            bail!(
                "{}: no frames{} to replay",
                path.display(),
                stream
                    .map(|s| format!(" of stream {s}"))
                    .unwrap_or_default()
            );
        };
        let k = frames.intrinsics;
        let skipped = match (odd, other_streams) {
            (0, 0) => String::new(),
            _ => format!(
                "; skipped {odd} frames whose payload is not width × height and {other_streams} of other streams"
            ),
        };
        frames.description = format!(
            "replay: {} frames of stream {} from {} ({}×{}, {:.1} s of capture time, read in {:.2} s){skipped}",
            frames.len(),
            stream_of.unwrap_or_default(),
            path.display(),
            k.width,
            k.height,
            offsets.last().copied().unwrap_or_default() as f64 * 1e-9,
            started.elapsed().as_secs_f64()
        );
        frames.offsets_ns = Some(offsets);
        Ok(frames)
    }
}

fn to_wire(joints: &[Vector3<f64>; 21]) -> WireJoints {
    joints.map(|j| [j.x as f32, j.y as f32, j.z as f32])
}
