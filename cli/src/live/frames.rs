//! The frames a live tool sends: a pre-rendered loop of smooth synthetic motion, or a dataset
//! folder's frames with their labels as ground truth, held in memory.

use crate::args::{ReplaySource, SynthLoopArgs};
use anyhow::{bail, ensure, Context, Result};
use kinehand_client::FrameLoan;
use kinehand_data::labels::ModelJoints;
use kinehand_data::readers::{intrinsics_of, ReadError};
use kinehand_depth::{DepthFrame, Intrinsics};
use kinehand_hand::prelude::*;
use kinehand_proto::{HandHint, Handedness, WireJoints};
use kinehand_synth::two_hands::{
    centre_of_mass, HandInScene, Handedness as SynthSide, MultiHandFrame,
};
use kinehand_synth::{
    motion, Background, FrameSampler, Gesture, NoiseOptions, RenderOptions, SamplerConfig,
    SynthConfig, SynthFrame, SynthRng, Synthesizer, Wall,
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
    /// The side of the hand `truth` labels (sent with it).
    truth_side: Handedness,
    /// A two-hand frame's other hand (kept here for the tools, not sent).
    other: Option<(Handedness, WireJoints)>,
    tag: u64,
    /// The producer's hint (a recording's frames keep theirs; the others send none).
    hint: HandHint,
    /// The producer's word on the frame's hand (a recording's frames keep theirs).
    handedness: Handedness,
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

    /// Every labelled hand of frame `i`: the sent ground truth's, then a two-hand frame's
    /// other hand.
    pub fn hand_truths(&self, i: usize) -> impl Iterator<Item = (Handedness, &WireJoints)> {
        let f = &self.frames[i];
        f.truth
            .as_ref()
            .map(|t| (f.truth_side, t))
            .into_iter()
            .chain(f.other.as_ref().map(|(side, t)| (*side, t)))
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
            truth_side: Handedness::UNKNOWN,
            other: None,
            tag,
            hint,
            handedness: Handedness::UNKNOWN,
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
        loan.set_tag(f.tag)
            .set_hint(f.hint)
            .set_handedness(f.handedness);
        if let Some(truth) = &f.truth {
            loan.set_ground_truth_of(truth, f.truth_side);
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
        ensure!(
            (1..=2).contains(&args.hands),
            "--hands must be 1 or 2 (got {})",
            args.hands
        );
        ensure!(
            !(args.left && args.hands == 2),
            "--left is for one hand (--hands 1)"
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
        let keys = key_poses(args, &config, args.motion_seed)?;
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
        let (n, k) = (args.loop_frames, args.key_poses);
        if args.hands == 2 || args.left {
            return FrameLoop::synth_hands(args, &mut synth, &keys, background, started);
        }
        let mut frame = SynthFrame::empty(intrinsics);
        let mut out = FrameLoop::new(intrinsics, 1.0);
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
            // The sampler's hand is a right hand: the ground truth says so (the service then
            // scores its right hand, and the tools can judge the estimated side).
            out.frames.last_mut().expect("just pushed").truth_side = Handedness::RIGHT;
        }
        out.motion_fps = (args.motion_fps > 0.0).then_some(args.motion_fps);
        out.describe_synth(args, "", &format!(" {}", args.motion_seed), started);
        Ok(out)
    }

    /// The description of a synthetic loop: `whose` hands ("" for the one right hand, else
    /// ending in " of "), its motion seed(s) (`" 3"` or `"s 3 and 4"`).
    fn describe_synth(&mut self, args: &SynthLoopArgs, whose: &str, seeds: &str, started: Instant) {
        let k = &self.intrinsics;
        self.description = format!(
            "synthetic loop: {} frames ({} MB) of {whose}subject {} (seed {}, k {}) {} (motion seed{seeds}), {}×{} {} camera{}, rendered in {:.2} s",
            args.loop_frames,
            self.bytes() / 1_000_000,
            args.seed * 1000 + u64::from(args.subject),
            args.seed,
            args.subject,
            if args.still {
                "holding one pose".to_string()
            } else {
                format!("moving through {} key poses", args.key_poses)
            },
            k.width,
            k.height,
            DatasetFormat::from(args.camera).name(),
            if args.background { ", wall behind" } else { "" },
            started.elapsed().as_secs_f64()
        );
        if let Some(fps) = self.motion_fps {
            self.description += &format!(", {:.1} s of motion per loop", self.len() as f64 / fps);
        }
    }

    /// The loop of `--hands 2` (or of one left hand, `--left`): the right hand moves through
    /// `keys` as in [`FrameLoop::synth`]; the left hand, the mirror image of the same
    /// subject's hand, through key poses of its own (motion seed + 1). The pair sits in front
    /// of the camera's axis at the right hand's depth, the right hand on the image's left (a
    /// camera facing the user), and their placement cycles smoothly through the three
    /// layouts of the synth crate: apart (centres 300 mm apart), near (190 mm: a few cm
    /// between the closest fingers for most poses) and overlapping (110 mm apart sideways,
    /// the left hand 110 mm nearer the camera, partly hiding the right). Ground truth sent:
    /// the right hand's, named right; the left hand's is kept for the tools.
    fn synth_hands(
        args: &SynthLoopArgs,
        synth: &mut Synthesizer,
        keys: &[kinehand_synth::SampledHand],
        background: Option<Background>,
        started: Instant,
    ) -> Result<FrameLoop> {
        let intrinsics = synth.config().sampler.intrinsics;
        let left_keys = key_poses(args, &synth.config().sampler, args.motion_seed + 1)?;
        let model = *synth.sampler().model();
        let mut frame = MultiHandFrame::empty(intrinsics);
        let mut out = FrameLoop::new(intrinsics, 1.0);
        let (n, k) = (args.loop_frames, args.key_poses);
        // (sideways centre distance, how much nearer the left hand is), mm: apart, near,
        // overlap, and back to apart.
        const LAYOUTS: [(f64, f64); 3] = [(300.0, 0.0), (190.0, 0.0), (110.0, 110.0)];
        for i in 0..n {
            let (from, to, s) = motion::loop_position(i, n, k);
            let hand = |keys: &[kinehand_synth::SampledHand], side| HandInScene {
                params: motion::blend(&keys[from].params, &keys[to].params, s),
                arm: motion::blend_arm(&keys[from].arm, &keys[to].arm, s),
                handedness: side,
            };
            let mut right = hand(keys, SynthSide::Right);
            let mut left = hand(&left_keys, SynthSide::Left);
            let depth = centre_of_mass(&right.joints(&model)).z.clamp(350.0, 550.0);
            let mut hands = Vec::with_capacity(2);
            if args.hands == 1 {
                // One left hand, where the right hand would be alone.
                let at = centre_of_mass(&right.joints(&model));
                let c = centre_of_mass(&left.joints(&model));
                left.translate(&(at - c));
                hands.push(left);
            } else {
                let phase = 3.0 * i as f64 / n as f64;
                let (a, b) = (
                    LAYOUTS[phase as usize % 3],
                    LAYOUTS[(phase as usize + 1) % 3],
                );
                let f = phase.fract();
                let t = f * f * (3.0 - 2.0 * f);
                let dx = a.0 + (b.0 - a.0) * t;
                let dz = a.1 + (b.1 - a.1) * t;
                let anchor = Vector3::new(0.0, 0.0, depth);
                for (h, target) in [
                    (&mut right, anchor + Vector3::new(-dx / 2.0, 0.0, 0.0)),
                    (&mut left, anchor + Vector3::new(dx / 2.0, 0.0, -dz)),
                ] {
                    let c = centre_of_mass(&h.joints(&model));
                    h.translate(&(target - c));
                }
                hands.push(right);
                hands.push(left);
            }
            let mut rng = SynthRng::from_parts(&[
                NOISE_STREAM,
                args.seed,
                u64::from(args.subject),
                args.motion_seed,
                i as u64,
            ]);
            synth.render_hands_scene_into(&hands, |_| background, &mut rng, &mut frame)?;
            let side = |h: SynthSide| match h {
                SynthSide::Left => Handedness::LEFT,
                SynthSide::Right => Handedness::RIGHT,
            };
            out.push(
                &frame.frame,
                Some(to_wire(&frame.hands[0].joints)),
                i as u64,
            );
            let last = out.frames.last_mut().expect("just pushed");
            last.truth_side = side(frame.hands[0].handedness);
            last.other = frame
                .hands
                .get(1)
                .map(|h| (side(h.handedness), to_wire(&h.joints)));
        }
        out.motion_fps = (args.motion_fps > 0.0).then_some(args.motion_fps);
        let whose = if args.hands == 2 {
            "both hands (right on the image's left; apart, near, overlapping in turn) of "
        } else {
            "the left hand of "
        };
        let seeds = format!("s {} and {}", args.motion_seed, args.motion_seed + 1);
        out.describe_synth(args, whose, &seeds, started);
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
            if let Some(last) = frames.frames.last_mut() {
                last.truth_side = header.ground_truth.handedness;
                last.handedness = header.handedness;
            }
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

/// The loop's key poses of `motion_seed`: drawn by the sampler; with `--pinch`, open hands
/// and pinches in turn (the sampler's gestures).
fn key_poses(
    args: &SynthLoopArgs,
    config: &SamplerConfig,
    motion_seed: u64,
) -> Result<Vec<kinehand_synth::SampledHand>> {
    let only = |g: Gesture| {
        let mut c = *config;
        c.gesture_weights = [0.0; Gesture::COUNT];
        c.gesture_weights[g.index()] = 1.0;
        FrameSampler::new(c)
    };
    let samplers = if args.pinch {
        [only(Gesture::Open)?, only(Gesture::Pinch)?]
    } else {
        [FrameSampler::new(*config)?, FrameSampler::new(*config)?]
    };
    Ok((0..args.key_poses as u64)
        .map(|k| {
            let k = if args.still { 0 } else { k };
            samplers[k as usize % 2].sample(args.seed, args.subject, motion_seed, k)
        })
        .collect())
}

fn to_wire(joints: &[Vector3<f64>; 21]) -> WireJoints {
    joints.map(|j| [j.x as f32, j.y as f32, j.z as f32])
}
