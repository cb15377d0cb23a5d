//! # kinehand-synth: synthetic depth frames of hands
//!
//! Labelled depth frames without a camera: a hand shape per subject, a pose and a viewpoint
//! per frame, both from integer seeds, turned into 21 joints by the kinehand hand model
//! (FKINE), rendered as a depth image of capsules, and corrupted like a real sensor's output.
//! Every frame is a pure function of `(seed, subject, frame_seed, index)` and the options:
//! the same arguments give byte-identical pixels on every run.
//!
//! ## The pipeline
//!
//! 1. [`sampler`]: [`subject_shape`] gives subject k's [`HandShape`]; a [`FrameSampler`]
//!    draws a gesture (open, fist, point, pinch, OK, peace, thumbs-up, relaxed; with
//!    [`PosePrior::Wide`] also everyday gestures and grasp types of the GRASP taxonomy) with
//!    coupled finger angles inside the joint limits, a view (palm or back toward the camera,
//!    or egocentric) and a placement that keeps the hand inside the image: a [`HandParams`] Λ.
//! 2. FKINE (`kinehand_hand`) maps Λ to the 21 joints, camera mm.
//! 3. [`render`]: a [`Renderer`] ray-casts the hand's capsules, palm slab and forearm into a
//!    z-buffer of any [`Intrinsics`].
//! 4. [`noise`]: an optional [`Background`] (wall, body) is composited, then [`SensorNoise`]
//!    adds depth-dependent Gaussian noise, drops edge pixels and punches holes, and writes the
//!    `u16` [`DepthFrame`] (1 mm per unit).
//!
//! Two hands in one frame (a left hand is the mirror image of the right-hand model, both in
//! one z-buffer, placed apart, near or overlapping): [`two_hands`], [`TwoHandSynthesizer`].
//!
//! ## One frame
//!
//! ```
//! use kinehand_depth::Intrinsics;
//! use kinehand_synth::{SynthConfig, Synthesizer};
//!
//! let mut synth = Synthesizer::new(SynthConfig::new(7, Intrinsics::NYU)).unwrap();
//! let f = synth.synth_frame(/* subject */ 3, /* frame_seed */ 11, /* index */ 0).unwrap();
//! assert_eq!(f.frame.pixels.len(), 640 * 480);
//! assert!(f.frame.pixels.iter().any(|&d| d > 0));
//! // The joints are the labels: MMCP lies between 250 and ~900 mm (further if it had to
//! // move back to fit the image).
//! assert!(f.joints[3].z > 240.0);
//! ```
//!
//! ## Many frames, no allocation
//!
//! ```
//! use kinehand_depth::Intrinsics;
//! use kinehand_synth::{SynthConfig, SynthFrame, Synthesizer};
//!
//! let mut synth = Synthesizer::new(SynthConfig::new(7, Intrinsics::ICVL)).unwrap();
//! let mut frame = SynthFrame::empty(Intrinsics::ICVL);
//! for i in 0..4 {
//!     synth.synth_frame_into(i % 2, 100, u64::from(i), &mut frame).unwrap();
//!     // ... use frame.frame, frame.joints ...
//! }
//! ```
//!
//! ## Pieces on their own
//!
//! ```
//! use kinehand_depth::Intrinsics;
//! use kinehand_hand::prelude::*;
//! use kinehand_synth::{subject_shape, Renderer, RenderOptions};
//!
//! let shape = subject_shape(1, 0);
//! let mut p = HandParams::from_parts(&shape, &HandPose::default());
//! p.0[2] = 500.0; // MMCP 500 mm in front of the camera, palm facing it
//! let joints = HandModel::default().fkine(&p);
//! let mut r = Renderer::new(Intrinsics::HANDS17, RenderOptions::default()).unwrap();
//! let img = r.render(&joints, &shape).unwrap();
//! let (u, v) = kinehand_synth::render::project_to_pixel(&Intrinsics::HANDS17, &joints[3]).unwrap();
//! let z = img.at(u, v); // the palm surface, in front of MMCP by the palm's half thickness
//! assert!(z > 480.0 && z < 500.0);
//! ```
//!
//! ## Speed and tools
//!
//! One 640×480 frame (sampling, rendering, noise; no background) takes about 0.22 ms on one
//! core of the project's 2-core machine (≈ 4500 frames/s; with wall and body about 0.85 ms,
//! 2026-12-24, a training job on the other core). The wall, the body and their noise cover
//! every pixel; a consumer that reads only a part of each frame (a training sample's crop)
//! asks for a deferred frame instead ([`Synthesizer::synth_frame_deferred`] and
//! [`Synthesizer::complete`]: the same pixels where computed, about 0.2 ms plus the part's
//! share of the rest). `cargo test --release -p kinehand-synth --test synth speed_report --
//! --nocapture` prints the numbers; the `stage_times` example times sampling, rendering,
//! noise and the deferred frames apart, and `contact_sheet` writes a PNG of frames with
//! their joints for a look at the data (`--gallery=grasps`: every grasp of the wide prior).

/// Frames computed only where they are read (a training sample's crop).
mod deferred;
/// Typed errors.
pub mod error;
/// Sensor noise model and background (wall, body).
/// Smooth motion between key poses (the live tools' synthetic camera).
pub mod motion;
pub mod noise;
/// Capsule depth renderer with a reusable z-buffer.
pub mod render;
/// Seed mixing and the portable xoshiro256++ generator.
pub mod rng;
/// Subject shapes, gesture poses, viewpoints.
pub mod sampler;
/// Frames with two hands (a left and a right): mirroring, one shared z-buffer, layouts.
pub mod two_hands;

pub use error::{Result, SynthError};
pub use noise::{Background, BackgroundOptions, Body, NoiseOptions, SensorNoise, Wall};
pub use render::{
    ArmPose, Capsule, DepthImage, HandDimensions, PixelRect, RenderOptions, Renderer,
};
pub use rng::{mix_seed, SynthRng};
pub use sampler::{
    subject_shape, subject_shape_of, subject_shape_spread, FrameSampler, Gesture, GestureFamily,
    GraspClass, Population, PosePrior, SampledHand, SamplerConfig, ViewKind,
};
pub use two_hands::{
    mirror_joints, HandInScene, Handedness, MultiHandFrame, RenderedHand, TwoHandLayout,
    TwoHandPlacement, TwoHandPlacer, TwoHandSynthesizer,
};

use kinehand_depth::{DepthFrame, Intrinsics};
use kinehand_hand::fkine::Joints;
use kinehand_hand::params::{HandParams, HandShape};
use nalgebra::Vector3;
use rng::stream;

/// One synthetic frame with its labels.
#[derive(Debug, Clone, PartialEq)]
pub struct SynthFrame {
    /// The noisy depth frame, 1 mm per unit, 0 = no measurement.
    pub frame: DepthFrame,
    /// The 21 joints (HANDS 2017 order), camera mm: FKINE of `params`.
    pub joints: Joints,
    /// Λ of the hand.
    pub params: HandParams,
    /// The subject whose shape the hand has.
    pub subject: u32,
    /// The frame seed and index the pose was drawn from.
    pub frame_seed: u64,
    pub index: u64,
    pub gesture: Gesture,
    pub view: ViewKind,
}

impl SynthFrame {
    /// An all-zero frame to fill with [`Synthesizer::synth_frame_into`].
    pub fn empty(intrinsics: Intrinsics) -> Self {
        SynthFrame {
            frame: DepthFrame::empty(intrinsics, 1.0),
            joints: [Vector3::zeros(); 21],
            params: HandParams::default(),
            subject: 0,
            frame_seed: 0,
            index: 0,
            gesture: Gesture::Open,
            view: ViewKind::PalmFront,
        }
    }

    /// The subject's shape (Λ[6..36]).
    pub fn shape(&self) -> HandShape {
        self.params.shape()
    }
}

/// Everything a [`Synthesizer`] needs.
#[derive(Debug, Clone, PartialEq)]
pub struct SynthConfig {
    /// Dataset seed: selects the subjects' shapes and, with the frame seed, the poses.
    pub seed: u64,
    /// Camera, distances, gesture and view weights.
    pub sampler: SamplerConfig,
    pub render: RenderOptions,
    /// Sensor noise and background; [`NoiseOptions::none`] for clean frames.
    pub noise: NoiseOptions,
}

impl SynthConfig {
    /// Defaults for a camera: default sampler, renderer and noise, no background.
    pub fn new(seed: u64, intrinsics: Intrinsics) -> Self {
        SynthConfig {
            seed,
            sampler: SamplerConfig::new(intrinsics),
            render: RenderOptions::default(),
            noise: NoiseOptions::default(),
        }
    }

    /// The same with a background (wall and body with default placement).
    pub fn with_background(mut self) -> Self {
        self.noise.background = Some(BackgroundOptions::default());
        self
    }

    /// The same without noise (clean frames, rounded to 1 mm).
    pub fn clean(mut self) -> Self {
        let background = self.noise.background;
        self.noise = NoiseOptions {
            background,
            ..NoiseOptions::none()
        };
        self
    }
}

/// Sampler, renderer and noise model with their buffers, for making many frames.
#[derive(Debug, Clone)]
pub struct Synthesizer {
    config: SynthConfig,
    sampler: FrameSampler,
    renderer: Renderer,
    noise: SensorNoise,
    /// The last frame of [`Synthesizer::synth_frame_deferred`], while it is pending.
    deferred: deferred::DeferredFrame,
}

impl Synthesizer {
    pub fn new(config: SynthConfig) -> Result<Self> {
        let sampler = FrameSampler::new(config.sampler)?;
        let renderer = Renderer::new(config.sampler.intrinsics, config.render)?;
        let noise = SensorNoise::new(config.noise)?;
        Ok(Synthesizer {
            config,
            sampler,
            renderer,
            noise,
            deferred: deferred::DeferredFrame::default(),
        })
    }

    pub fn config(&self) -> &SynthConfig {
        &self.config
    }

    pub fn sampler(&self) -> &FrameSampler {
        &self.sampler
    }

    /// The renderer; after a frame its image is the clean depth (with background; after a
    /// deferred frame the hand alone).
    pub fn renderer(&self) -> &Renderer {
        &self.renderer
    }

    /// Frame `index` of `frame_seed` for `subject` (allocates the output; see
    /// [`Synthesizer::synth_frame_into`]).
    pub fn synth_frame(&mut self, subject: u32, frame_seed: u64, index: u64) -> Result<SynthFrame> {
        let mut out = SynthFrame::empty(self.config.sampler.intrinsics);
        self.synth_frame_into(subject, frame_seed, index, &mut out)?;
        Ok(out)
    }

    /// Frame `index` of `frame_seed` for `subject` into `out`, reusing its pixel buffer.
    pub fn synth_frame_into(
        &mut self,
        subject: u32,
        frame_seed: u64,
        index: u64,
        out: &mut SynthFrame,
    ) -> Result<()> {
        self.sample_and(subject, frame_seed, index, out, Self::render_into)
    }

    /// Samples frame `index`'s hand and renders it with `render` (whole or deferred).
    fn sample_and(
        &mut self,
        subject: u32,
        frame_seed: u64,
        index: u64,
        out: &mut SynthFrame,
        render: fn(&mut Self, &HandParams, &ArmPose, u32, u64, u64, &mut SynthFrame) -> Result<()>,
    ) -> Result<()> {
        let hand = self
            .sampler
            .sample(self.config.seed, subject, frame_seed, index);
        render(
            self,
            &hand.params,
            &hand.arm,
            subject,
            frame_seed,
            index,
            out,
        )?;
        out.gesture = hand.gesture;
        out.view = hand.view;
        Ok(())
    }

    /// The random stream `which` (noise, background) of frame `(subject, frame_seed, index)`.
    fn frame_rng(&self, which: u64, subject: u32, frame_seed: u64, index: u64) -> SynthRng {
        SynthRng::from_parts(&[
            which,
            self.config.seed,
            u64::from(subject),
            frame_seed,
            index,
        ])
    }

    /// A frame of the given hand Λ (camera frame) with the forearm at `arm`: rendered,
    /// composited on the configured background and through the sensor noise, whose random
    /// draws come from `(seed, subject, frame_seed, index)` as for sampled frames. The hand
    /// must lie in front of the camera; `out.gesture` and `out.view` are left as they are.
    pub fn render_into(
        &mut self,
        params: &HandParams,
        arm: &ArmPose,
        subject: u32,
        frame_seed: u64,
        index: u64,
        out: &mut SynthFrame,
    ) -> Result<()> {
        let background = self.config.noise.background;
        let mut rng = self.frame_rng(stream::NOISE, subject, frame_seed, index);
        let mut bg_rng = self.frame_rng(stream::BACKGROUND, subject, frame_seed, index);
        self.render_scene_into(
            params,
            arm,
            |joints, forearm_end| {
                let bg = background.as_ref()?;
                Some(Background::sample(bg, joints, forearm_end, &mut bg_rng))
            },
            &mut rng,
            out,
        )?;
        out.subject = subject;
        out.frame_seed = frame_seed;
        out.index = index;
        Ok(())
    }

    /// [`Synthesizer::synth_frame_into`] as a deferred frame: with a background (the frame's
    /// cost is then mostly the wall, the body and their noise), `out.frame` is all 0 until
    /// [`Synthesizer::complete`] computes a rectangle of it, and every pixel computed is the
    /// one `synth_frame_into` gives, bit for bit; without a background the whole frame is
    /// computed at once (`complete` does nothing). The joints, Λ and the rest of `out` are set
    /// as `synth_frame_into` sets them. For a consumer that reads a part of each frame (the
    /// training crops: `kinehand_data::shards::SampleBuilder::build_lazy`).
    pub fn synth_frame_deferred(
        &mut self,
        subject: u32,
        frame_seed: u64,
        index: u64,
        out: &mut SynthFrame,
    ) -> Result<()> {
        self.sample_and(subject, frame_seed, index, out, Self::render_deferred)
    }

    /// [`Synthesizer::render_into`] as a deferred frame (see
    /// [`Synthesizer::synth_frame_deferred`]).
    pub fn render_deferred(
        &mut self,
        params: &HandParams,
        arm: &ArmPose,
        subject: u32,
        frame_seed: u64,
        index: u64,
        out: &mut SynthFrame,
    ) -> Result<()> {
        let mut rng = self.frame_rng(stream::NOISE, subject, frame_seed, index);
        let mut bg_rng = self.frame_rng(stream::BACKGROUND, subject, frame_seed, index);
        self.deferred.clear();
        let joints = self.sampler.model().fkine(params);
        let shape = params.shape();
        self.renderer.render_with_arm(&joints, &shape, arm)?;
        let scene =
            self.config.noise.background.as_ref().map(|bg| {
                Background::sample(bg, &joints, self.renderer.forearm_end(), &mut bg_rng)
            });
        match scene {
            Some(scene) if !scene.is_empty() => self.deferred.begin(
                &self.config.noise,
                self.renderer.image(),
                &scene,
                &mut rng,
                &mut out.frame,
            ),
            // Nothing behind the hand: the noise visits the hand's pixels only, all at once.
            _ => self
                .noise
                .apply(self.renderer.image(), &mut rng, &mut out.frame),
        }
        out.joints = joints;
        out.params = *params;
        out.subject = subject;
        out.frame_seed = frame_seed;
        out.index = index;
        Ok(())
    }

    /// Computes the pixels of `rect` (clipped to the image) of the last deferred frame into
    /// `frame` (that frame's `out.frame`), those not computed yet; nothing when the last frame
    /// was not deferred or was computed whole.
    pub fn complete(&mut self, frame: &mut DepthFrame, rect: PixelRect) {
        self.deferred.complete(self.renderer.image(), rect, frame);
    }

    /// The renderer's part of every frame: the hand Λ (camera frame) with the forearm at
    /// `arm`; then the scene `scene` returns for the hand's joints and forearm end (none:
    /// the hand alone) composited behind it; then the sensor noise drawn from `rng`.
    /// [`Synthesizer::render_into`] picks the scene and the noise draws from the frame's
    /// identity; a caller with a scene of its own (the live tools' loop in front of one fixed
    /// wall) passes both. Sets `out.frame`, `out.joints` and `out.params`.
    pub fn render_scene_into(
        &mut self,
        params: &HandParams,
        arm: &ArmPose,
        scene: impl FnOnce(&Joints, Option<Vector3<f64>>) -> Option<Background>,
        rng: &mut SynthRng,
        out: &mut SynthFrame,
    ) -> Result<()> {
        self.deferred.clear();
        let joints = self.sampler.model().fkine(params);
        let shape = params.shape();
        self.renderer.render_with_arm(&joints, &shape, arm)?;
        if let Some(scene) = scene(&joints, self.renderer.forearm_end()) {
            scene.composite(self.renderer.image_mut());
        }
        self.noise.apply(self.renderer.image(), rng, &mut out.frame);
        out.joints = joints;
        out.params = *params;
        Ok(())
    }
}

/// One frame from a configuration (builds a [`Synthesizer`] each call: for many frames keep
/// one and call [`Synthesizer::synth_frame_into`]).
pub fn synth_frame(
    config: &SynthConfig,
    subject: u32,
    frame_seed: u64,
    index: u64,
) -> Result<SynthFrame> {
    Synthesizer::new(config.clone())?.synth_frame(subject, frame_seed, index)
}
