//! Frames with two hands: a left and a right hand in one depth image.
//!
//! # Left hands are mirrored right hands
//!
//! The hand model (FKINE) is a right hand. A left hand is its mirror image through the
//! camera's x: joints `M · FKINE(Λ)` with `M = diag(−1, 1, 1)` in camera coordinates, so the
//! Λ of a left hand is the Λ of its mirror image (a right hand at (−X, Y, Z)). A reflection
//! keeps every length, angle and depth, so the left hand has the same shape, pose and depth
//! statistics as the right hand it mirrors, and a model trained on right hands can be fed a
//! left hand by flipping the image columns (with `cx = (width − 1) / 2` the flip is exact).
//!
//! # One z-buffer
//!
//! [`Synthesizer::render_hands_into`] draws every [`HandInScene`] (hand, palm, forearm) into
//! the renderer's one z-buffer with [`Renderer::render_hand_add`], so the nearest surface
//! wins and a hand in front of the other occludes it; then the background and the sensor
//! noise are applied once, as for one hand.
//!
//! # Layouts
//!
//! A [`TwoHandPlacer`] takes two sampled right hands (their poses, views and wrists) and
//! places them as a left + right pair ([`TwoHandLayout`]): apart, near each other without
//! touching, or one partly in front of the other. It only translates the hands, so each
//! keeps its sampled pose and orientation. Every draw comes from the caller's RNG;
//! [`TwoHandSynthesizer`] seeds it from the frame's identity.

use crate::error::{Result, SynthError};
use crate::noise::Background;
use crate::render::{hand_size, ArmPose, Capsule, RenderOptions, Renderer};
use crate::rng::{mix_seed, stream, SynthRng};
use crate::sampler::{SampledHand, SamplerConfig};
use crate::{SynthConfig, Synthesizer};
use kinehand_depth::{DepthFrame, Intrinsics};
use kinehand_hand::fkine::{HandModel, Joints};
use kinehand_hand::joints::Joint;
use kinehand_hand::params::HandParams;
use nalgebra::Vector3;
use rand::Rng;

/// Which hand: the model's own (right) or its mirror image (left).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Handedness {
    Left,
    Right,
}

impl Handedness {
    pub fn name(self) -> &'static str {
        match self {
            Handedness::Left => "left",
            Handedness::Right => "right",
        }
    }

    /// The camera-frame joints of this hand from the right hand's FKINE joints: mirrored
    /// for a left hand, as they are for a right hand.
    pub fn apply(self, right: &Joints) -> Joints {
        match self {
            Handedness::Left => mirror_joints(right),
            Handedness::Right => *right,
        }
    }
}

/// `M · p` with `M = diag(−1, 1, 1)`: the mirror image through the camera's x.
pub fn mirror_point(p: &Vector3<f64>) -> Vector3<f64> {
    Vector3::new(-p.x, p.y, p.z)
}

/// Every joint mirrored through the camera's x ([`mirror_point`]): a right hand's joints
/// become a left hand's (and back).
pub fn mirror_joints(j: &Joints) -> Joints {
    j.map(|p| mirror_point(&p))
}

/// One hand of a scene: Λ (of the right hand it mirrors, for a left hand), wrist, side.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HandInScene {
    pub params: HandParams,
    pub arm: ArmPose,
    pub handedness: Handedness,
}

impl HandInScene {
    /// A hand from a sampler's draw.
    pub fn from_sampled(hand: &SampledHand, handedness: Handedness) -> Self {
        HandInScene {
            params: hand.params,
            arm: hand.arm,
            handedness,
        }
    }

    /// The camera-frame joints: FKINE(Λ), mirrored for a left hand.
    pub fn joints(&self, model: &HandModel) -> Joints {
        self.handedness.apply(&model.fkine(&self.params))
    }

    /// Move the hand by `d` in camera mm: Λ's translation moves by `d`, or by `M · d` for a
    /// left hand (whose Λ is that of its mirror image).
    pub fn translate(&mut self, d: &Vector3<f64>) {
        let d = match self.handedness {
            Handedness::Left => mirror_point(d),
            Handedness::Right => *d,
        };
        for (t, dt) in self.params.0[0..3].iter_mut().zip(d.iter()) {
            *t += dt;
        }
    }
}

/// The labels of one rendered hand.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RenderedHand {
    /// The 21 joints (HANDS 2017 order), camera mm: FKINE of `params`, mirrored for a left
    /// hand.
    pub joints: Joints,
    pub params: HandParams,
    pub handedness: Handedness,
    pub arm: ArmPose,
    /// The far end of its forearm, if one was drawn.
    pub forearm_end: Option<Vector3<f64>>,
}

/// A frame with several hands and their labels, in the order they were given.
#[derive(Debug, Clone, PartialEq)]
pub struct MultiHandFrame {
    /// The noisy depth frame, 1 mm per unit, 0 = no measurement.
    pub frame: DepthFrame,
    pub hands: Vec<RenderedHand>,
}

impl MultiHandFrame {
    /// An all-zero frame to fill with [`Synthesizer::render_hands_into`].
    pub fn empty(intrinsics: Intrinsics) -> Self {
        MultiHandFrame {
            frame: DepthFrame::empty(intrinsics, 1.0),
            hands: Vec::with_capacity(2),
        }
    }

    /// The hand of a side, if the frame has one (the first such).
    pub fn hand(&self, handedness: Handedness) -> Option<&RenderedHand> {
        self.hands.iter().find(|h| h.handedness == handedness)
    }
}

impl Synthesizer {
    /// A frame of several hands (one or more; two for a left + right pair) in one z-buffer,
    /// on the configured background (placed behind all of them) and through the sensor
    /// noise, whose draws come from `(seed, subject, frame_seed, index)` as in
    /// [`Synthesizer::render_into`]. One right hand gives exactly `render_into`'s pixels.
    pub fn render_hands_into(
        &mut self,
        hands: &[HandInScene],
        subject: u32,
        frame_seed: u64,
        index: u64,
        out: &mut MultiHandFrame,
    ) -> Result<()> {
        let parts = [self.config.seed, u64::from(subject), frame_seed, index];
        let background = self.config.noise.background;
        let mut rng =
            SynthRng::from_parts(&[stream::NOISE, parts[0], parts[1], parts[2], parts[3]]);
        self.render_hands_scene_into(
            hands,
            |rendered| {
                let bg = background.as_ref()?;
                let mut rng = SynthRng::from_parts(&[
                    stream::BACKGROUND,
                    parts[0],
                    parts[1],
                    parts[2],
                    parts[3],
                ]);
                Some(Background::sample_hands(
                    bg,
                    rendered.iter().map(|h| (&h.joints, h.forearm_end)),
                    &mut rng,
                ))
            },
            &mut rng,
            out,
        )
    }

    /// [`Synthesizer::render_scene_into`] for several hands: each hand drawn into the same
    /// z-buffer (nearest surface wins), then the scene `scene` returns for the rendered
    /// hands composited behind them, then the sensor noise from `rng`, once. Sets
    /// `out.frame` and `out.hands` (reusing their buffers). An empty list is an error.
    pub fn render_hands_scene_into(
        &mut self,
        hands: &[HandInScene],
        scene: impl FnOnce(&[RenderedHand]) -> Option<Background>,
        rng: &mut SynthRng,
        out: &mut MultiHandFrame,
    ) -> Result<()> {
        if hands.is_empty() {
            return Err(SynthError::InvalidOption {
                name: "hands",
                reason: "a frame needs at least one hand",
            });
        }
        self.renderer.clear();
        out.hands.clear();
        for h in hands {
            let joints = h.joints(self.sampler.model());
            self.renderer
                .render_hand_add(&joints, &h.params.shape(), &h.arm, h.handedness)?;
            out.hands.push(RenderedHand {
                joints,
                params: h.params,
                handedness: h.handedness,
                arm: h.arm,
                forearm_end: self.renderer.forearm_end(),
            });
        }
        if let Some(bg) = scene(&out.hands) {
            bg.composite(self.renderer.image_mut());
        }
        self.noise.apply(self.renderer.image(), rng, &mut out.frame);
        Ok(())
    }
}

/// How two hands are placed relative to each other.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum TwoHandLayout {
    /// Side by side, centres [`APART_DISTANCE_MM`] apart sideways, at about the same depth.
    Apart,
    /// Side by side with [`NEAR_GAP_MM`] between their closest joints, not touching.
    Near,
    /// One [`OVERLAP_DEPTH_MM`] in front of the other, shifted so that it hides
    /// [`OVERLAP_SHARE`] of the back hand's pixels while no pixel of its own is hidden.
    Overlap,
}

impl TwoHandLayout {
    pub const ALL: [TwoHandLayout; 3] = [
        TwoHandLayout::Apart,
        TwoHandLayout::Near,
        TwoHandLayout::Overlap,
    ];

    pub fn name(self) -> &'static str {
        match self {
            TwoHandLayout::Apart => "apart",
            TwoHandLayout::Near => "near",
            TwoHandLayout::Overlap => "overlap",
        }
    }
}

/// [`TwoHandLayout::Apart`]: sideways (camera x) distance between the hands' centres of
/// mass (mean of the 21 joints), mm.
pub const APART_DISTANCE_MM: (f64, f64) = (250.0, 350.0);
/// [`TwoHandLayout::Apart`]: largest vertical and depth offset between the centres, mm.
pub const APART_MAX_OFFSET_MM: f64 = 40.0;
/// [`TwoHandLayout::Near`]: distance between the closest joints of the two hands, mm.
pub const NEAR_GAP_MM: (f64, f64) = (20.0, 60.0);
/// The least distance between the two hands' surfaces (capsules, palm, forearm), mm: they
/// never touch or pass through each other in any layout.
pub const MIN_CLEARANCE_MM: f64 = 2.0;
/// [`TwoHandLayout::Overlap`]: how far the front hand's centre is in front of the back
/// hand's (depth), mm.
pub const OVERLAP_DEPTH_MM: (f64, f64) = (60.0, 120.0);
/// [`TwoHandLayout::Overlap`]: the share of the back hand's rendered pixels (hand and
/// forearm) that the front hand (hand and forearm) covers.
pub const OVERLAP_SHARE: (f64, f64) = (0.10, 0.60);

/// Where a [`TwoHandPlacer`] put the hands, and what it measured.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TwoHandPlacement {
    /// `[left, right]`, placed.
    pub hands: [HandInScene; 2],
    pub layout: TwoHandLayout,
    /// The index into `hands` of the hand in front ([`TwoHandLayout::Overlap`] only).
    pub front: Option<usize>,
    /// The share of the back hand's pixels the front hand covers (Overlap; else 0).
    pub covered_share: f64,
    /// Distance between the closest joints of the two hands, mm.
    pub joint_gap_mm: f64,
    /// Distance between the two hands' surfaces (approximated by capsules), mm.
    pub clearance_mm: f64,
}

/// Attempts (fresh draws) before a placement gives up.
const ATTEMPTS: usize = 64;

/// The primitives of one hand for the clearance test, relative to its centre of mass.
#[derive(Debug, Clone, Default)]
struct HandGeometry {
    /// Joints relative to the centre of mass.
    rel: Vec<Vector3<f64>>,
    /// Capsules (digits, palm border and a fan over the palm's interior, forearm), relative
    /// to the centre of mass.
    capsules: Vec<Capsule>,
    /// MMCP relative to the centre of mass.
    mmcp: Vector3<f64>,
    /// Margin around the joints that must stay in the image (the sampler's 15 mm × size).
    margin_mm: f64,
}

/// Places two sampled right hands as a left + right pair ([`TwoHandLayout`]) inside the
/// camera's image and the sampler's MMCP depth range. Holds a renderer to measure the
/// occlusion of [`TwoHandLayout::Overlap`] and buffers, reused between calls.
#[derive(Debug, Clone)]
pub struct TwoHandPlacer {
    config: SamplerConfig,
    model: HandModel,
    probe: Renderer,
    geometry: [HandGeometry; 2],
    back_depth: Vec<f32>,
}

impl TwoHandPlacer {
    pub fn new(config: SamplerConfig, render: RenderOptions) -> Result<Self> {
        config.validate()?;
        Ok(TwoHandPlacer {
            config,
            model: HandModel::default(),
            probe: Renderer::new(config.intrinsics, render)?,
            geometry: Default::default(),
            back_depth: Vec::new(),
        })
    }

    pub fn config(&self) -> &SamplerConfig {
        &self.config
    }

    /// Place `left` (mirrored into a left hand) and `right` by `layout`: only their
    /// translations change. Deterministic for a given RNG state. Fails when no placement
    /// fits in 64 draws (a camera too small for two hands in the depth range).
    pub fn place<R: Rng + ?Sized>(
        &mut self,
        left: &SampledHand,
        right: &SampledHand,
        layout: TwoHandLayout,
        rng: &mut R,
    ) -> Result<TwoHandPlacement> {
        let mut hands = [
            HandInScene::from_sampled(left, Handedness::Left),
            HandInScene::from_sampled(right, Handedness::Right),
        ];
        // Centre each hand's joints at the origin (a nominal depth for the geometry, where
        // the forearm is not cut by the camera's near limit).
        let nominal = Vector3::new(
            0.0,
            0.0,
            0.5 * (self.config.distance_mm.0 + self.config.distance_mm.1),
        );
        for (h, g) in hands.iter_mut().zip(self.geometry.iter_mut()) {
            let j = h.joints(&self.model);
            let com = centre_of_mass(&j);
            h.translate(&(nominal - com));
            let j = h.joints(&self.model);
            let com = centre_of_mass(&j);
            g.rel.clear();
            g.rel.extend(j.iter().map(|p| p - com));
            g.mmcp = j[Joint::MMCP.index()] - com;
            g.margin_mm = 15.0 * hand_size(&h.params.shape());
            let caps = self
                .probe
                .build_hand(&j, &h.params.shape(), &h.arm, h.handedness)?;
            g.capsules.clear();
            g.capsules.extend(caps.iter().map(|c| Capsule {
                a: c.a - com,
                b: c.b - com,
                radius_mm: c.radius_mm,
            }));
            // The palm's interior: a fan from the hull's centre to its corners and edge
            // midpoints (the slab itself is no capsule).
            let palm = self.probe.palm_capsules();
            if !palm.is_empty() {
                let c = palm.iter().fold(Vector3::zeros(), |a, p| a + p.a) / palm.len() as f64;
                let r = palm[0].radius_mm;
                for p in palm {
                    for q in [p.a, 0.5 * (p.a + p.b)] {
                        g.capsules.push(Capsule {
                            a: c - com,
                            b: q - com,
                            radius_mm: r,
                        });
                    }
                }
            }
            // From here on the hand's centre of mass is at the origin.
            h.translate(&-com);
        }
        for _ in 0..ATTEMPTS {
            let placed = match layout {
                TwoHandLayout::Apart => self.try_side_by_side(&hands, false, rng),
                TwoHandLayout::Near => self.try_side_by_side(&hands, true, rng),
                TwoHandLayout::Overlap => self.try_overlap(&hands, rng)?,
            };
            if let Some(p) = placed {
                return Ok(p);
            }
        }
        Err(SynthError::InvalidOption {
            name: "layout",
            reason: "no placement of the two hands fits the image and the depth range",
        })
    }

    /// Apart or Near: the right hand's centre at `offset` from the left hand's, then the
    /// pair placed in the image.
    fn try_side_by_side<R: Rng + ?Sized>(
        &self,
        hands: &[HandInScene; 2],
        near: bool,
        rng: &mut R,
    ) -> Option<TwoHandPlacement> {
        let side = if rng.random_bool(0.5) { 1.0 } else { -1.0 };
        let offset = if near {
            // Approach from far away along a mostly sideways direction until the closest
            // joints are `gap` apart (or the surfaces nearly touch).
            let phi: f64 = rng.random_range(-0.6..0.6);
            let dz = rng.random_range(-20.0..20.0);
            let gap = rng.random_range(NEAR_GAP_MM.0 + 5.0..NEAR_GAP_MM.1 - 5.0);
            let dir = Vector3::new(side * phi.cos(), phi.sin(), 0.0);
            let at = |t: f64| dir * t + Vector3::new(0.0, 0.0, dz);
            // How far the hands may still approach: both distances change by at most the
            // step (the direction is a unit vector), so stepping by the smaller excess
            // never passes the first contact (sphere tracing).
            let excess = |t: f64| {
                let o = at(t);
                let e = self.joint_gap(&o) - gap;
                if e < 0.0 {
                    e
                } else {
                    e.min(self.clearance(&o) - MIN_CLEARANCE_MM)
                }
            };
            let reach = |g: &HandGeometry| g.rel.iter().map(|p| p.norm()).fold(0.0, f64::max);
            let mut t = reach(&self.geometry[0]) + reach(&self.geometry[1]) + 100.0;
            let mut e = excess(t);
            if e < 0.0 {
                return None;
            }
            for _ in 0..200 {
                if e < 0.05 {
                    break;
                }
                t -= e;
                e = excess(t);
            }
            at(t)
        } else {
            let dx = rng.random_range(APART_DISTANCE_MM.0..APART_DISTANCE_MM.1);
            let m = APART_MAX_OFFSET_MM;
            Vector3::new(side * dx, rng.random_range(-m..m), rng.random_range(-m..m))
        };
        let gap = self.joint_gap(&offset);
        let clearance = self.clearance(&offset);
        if clearance < MIN_CLEARANCE_MM || (near && !(NEAR_GAP_MM.0..=NEAR_GAP_MM.1).contains(&gap))
        {
            return None;
        }
        // The pair's centre halfway between the hands.
        let offsets = [-0.5 * offset, 0.5 * offset];
        let t = self.fit_pair(&offsets, 0.0, rng)?;
        let mut placed = *hands;
        for (h, o) in placed.iter_mut().zip(&offsets) {
            h.translate(&(t + o));
        }
        Some(TwoHandPlacement {
            hands: placed,
            layout: if near {
                TwoHandLayout::Near
            } else {
                TwoHandLayout::Apart
            },
            front: None,
            covered_share: 0.0,
            joint_gap_mm: gap,
            clearance_mm: clearance,
        })
    }

    /// Overlap: the back hand placed in the image, the front hand `dz` in front of it on
    /// the same line of sight, then moved sideways until it covers the target share.
    fn try_overlap<R: Rng + ?Sized>(
        &mut self,
        hands: &[HandInScene; 2],
        rng: &mut R,
    ) -> Result<Option<TwoHandPlacement>> {
        let front = usize::from(rng.random_bool(0.5));
        let back = 1 - front;
        let dz = rng.random_range(OVERLAP_DEPTH_MM.0..OVERLAP_DEPTH_MM.1);
        let target: f64 = rng.random_range(0.2..0.5);
        let phi: f64 = rng.random_range(-std::f64::consts::PI..std::f64::consts::PI);
        let mut offsets = [Vector3::zeros(); 2];
        offsets[front] = Vector3::new(0.0, 0.0, -dz);
        // Room for the sideways shift: place as if the front hand were a little bigger.
        let Some(t) = self.fit_pair(&offsets, 40.0, rng) else {
            return Ok(None);
        };
        let mut placed = *hands;
        for (h, o) in placed.iter_mut().zip(&offsets) {
            h.translate(&(t + o));
        }
        // The back hand alone.
        let jb = placed[back].joints(&self.model);
        self.probe.clear();
        let img = self.probe.render_hand_add(
            &jb,
            &placed[back].params.shape(),
            &placed[back].arm,
            placed[back].handedness,
        )?;
        self.back_depth.clear();
        self.back_depth.extend_from_slice(img.depth_mm());
        let back_pixels = self.back_depth.iter().filter(|&&z| z > 0.0).count();
        if back_pixels < 50 {
            return Ok(None);
        }
        let dir = Vector3::new(phi.cos(), phi.sin(), 0.0);
        let base = placed[front];
        let mut share_at = |r: f64| -> Result<(f64, usize)> {
            let mut h = base;
            h.translate(&(dir * r));
            let j = h.joints(&self.model);
            self.probe.clear();
            let img = self
                .probe
                .render_hand_add(&j, &h.params.shape(), &h.arm, h.handedness)?;
            let roi = img.roi();
            let w = img.width();
            let (mut covered, mut hidden) = (0usize, 0usize);
            for v in roi.v0..roi.v1 {
                let (u0, u1) = img.row_span(v);
                let f = &img.depth_mm()[v * w + u0..v * w + u1];
                let b = &self.back_depth[v * w + u0..v * w + u1];
                for (&f, &b) in f.iter().zip(b) {
                    covered += usize::from(b > 0.0 && f > 0.0 && f < b);
                    hidden += usize::from(b > 0.0 && f > 0.0 && b < f);
                }
            }
            Ok((covered as f64 / back_pixels as f64, hidden))
        };
        // Bisection on the shift between a covering (r_in) and a non-covering (r_out) one.
        let s0 = share_at(0.0)?.0;
        if s0 < OVERLAP_SHARE.0 + 0.02 {
            return Ok(None);
        }
        let target = target.min(s0);
        let (mut r_in, mut r_out) = (0.0, 30.0);
        let mut found = false;
        for _ in 0..5 {
            if share_at(r_out)?.0 < target {
                found = true;
                break;
            }
            r_in = r_out;
            r_out *= 2.0;
        }
        if !found {
            return Ok(None);
        }
        let (mut share, mut hidden) = share_at(r_in)?;
        for _ in 0..10 {
            if (share - target).abs() < 0.02 {
                break;
            }
            let mid = 0.5 * (r_in + r_out);
            let (s, h) = share_at(mid)?;
            if s >= target {
                r_in = mid;
                (share, hidden) = (s, h);
            } else {
                r_out = mid;
            }
        }
        // In front means wholly in front: no pixel of the front hand is hidden.
        if !(OVERLAP_SHARE.0..=OVERLAP_SHARE.1).contains(&share) || hidden > 0 {
            return Ok(None);
        }
        placed[front].translate(&(dir * r_in));
        offsets[front] += dir * r_in;
        // Both hands inside the image and the depth range, not touching.
        let joints = placed.map(|h| h.joints(&self.model));
        if !joints
            .iter()
            .zip(&self.geometry)
            .all(|(j, g)| self.inside(j, g.margin_mm) && self.mmcp_in_range(j))
        {
            return Ok(None);
        }
        let rel = offsets[1] - offsets[0];
        let clearance = self.clearance(&rel);
        if clearance < MIN_CLEARANCE_MM {
            return Ok(None);
        }
        Ok(Some(TwoHandPlacement {
            hands: placed,
            layout: TwoHandLayout::Overlap,
            front: Some(front),
            covered_share: share,
            joint_gap_mm: self.joint_gap(&rel),
            clearance_mm: clearance,
        }))
    }

    /// Distance between the closest joints with the right hand's centre at `offset` from
    /// the left hand's.
    fn joint_gap(&self, offset: &Vector3<f64>) -> f64 {
        let [a, b] = &self.geometry;
        let mut d2 = f64::INFINITY;
        for p in &a.rel {
            for q in &b.rel {
                d2 = d2.min((q + offset - p).norm_squared());
            }
        }
        d2.sqrt()
    }

    /// Least distance between the two hands' surfaces (capsules) with the right hand's
    /// centre at `offset` from the left hand's; negative where they intersect.
    fn clearance(&self, offset: &Vector3<f64>) -> f64 {
        let [a, b] = &self.geometry;
        let mut best = f64::INFINITY;
        for p in &a.capsules {
            for q in &b.capsules {
                let d = segment_distance(&p.a, &p.b, &(q.a + offset), &(q.b + offset));
                best = best.min(d - p.radius_mm - q.radius_mm);
            }
        }
        best
    }

    /// A translation of the pair (hand `i`'s centre at `t + offsets[i]`) keeping every joint
    /// in the image (with `extra_mm` more margin) and every MMCP in the depth range: the
    /// depth uniform among those allowed, moved back in steps of 6 % until the joints fit,
    /// the image position uniform among those that fit; none if nothing fits.
    fn fit_pair<R: Rng + ?Sized>(
        &self,
        offsets: &[Vector3<f64>; 2],
        extra_mm: f64,
        rng: &mut R,
    ) -> Option<Vector3<f64>> {
        let (lo, hi) = self.config.distance_mm;
        let mmcp = |i: usize| self.geometry[i].mmcp.z + offsets[i].z;
        let z_lo = lo - mmcp(0).min(mmcp(1));
        let z_hi = hi - mmcp(0).max(mmcp(1));
        if z_lo > z_hi {
            return None;
        }
        let k = &self.config.intrinsics;
        let (w, h) = (f64::from(k.width) - 1.0, f64::from(k.height) - 1.0);
        let mut z = if z_hi > z_lo {
            rng.random_range(z_lo..z_hi)
        } else {
            z_lo
        };
        while z <= z_hi {
            let mut b = [
                f64::NEG_INFINITY,
                f64::INFINITY,
                f64::NEG_INFINITY,
                f64::INFINITY,
            ];
            let mut in_front = true;
            for (g, o) in self.geometry.iter().zip(offsets) {
                let margin_mm = g.margin_mm + extra_mm;
                for p in &g.rel {
                    let j = p + o;
                    let zj = z + j.z;
                    if zj < 100.0 {
                        in_front = false;
                    }
                    let mu = k.fx * margin_mm / zj + self.config.margin_px;
                    let mv = k.fy * margin_mm / zj + self.config.margin_px;
                    b[0] = b[0].max((mu - k.cx) * zj / k.fx - j.x);
                    b[1] = b[1].min((w - mu - k.cx) * zj / k.fx - j.x);
                    b[2] = b[2].max((mv - k.cy) * zj / k.fy - j.y);
                    b[3] = b[3].min((h - mv - k.cy) * zj / k.fy - j.y);
                }
            }
            if in_front && b[0] <= b[1] && b[2] <= b[3] {
                let pick = |rng: &mut R, lo: f64, hi: f64| {
                    if hi > lo {
                        rng.random_range(lo..hi)
                    } else {
                        lo
                    }
                };
                let x = pick(rng, b[0], b[1]);
                let y = pick(rng, b[2], b[3]);
                return Some(Vector3::new(x, y, z));
            }
            if z >= z_hi {
                break;
            }
            z = (z * 1.06).min(z_hi);
        }
        None
    }

    /// Every joint inside the image with the sampler's margin (as [`crate::FrameSampler`]).
    fn inside(&self, joints: &Joints, margin_mm: f64) -> bool {
        let k = &self.config.intrinsics;
        let (w, h) = (f64::from(k.width) - 1.0, f64::from(k.height) - 1.0);
        joints.iter().all(|p| {
            if p.z < 100.0 {
                return false;
            }
            let mu = k.fx * margin_mm / p.z + self.config.margin_px;
            let mv = k.fy * margin_mm / p.z + self.config.margin_px;
            let u = k.fx * p.x / p.z + k.cx;
            let v = k.fy * p.y / p.z + k.cy;
            // A hair of slack for the rounding of the translation.
            u >= mu - 1e-6 && u <= w - mu + 1e-6 && v >= mv - 1e-6 && v <= h - mv + 1e-6
        })
    }

    fn mmcp_in_range(&self, joints: &Joints) -> bool {
        let (lo, hi) = self.config.distance_mm;
        let z = joints[Joint::MMCP.index()].z;
        z >= lo - 1e-6 && z <= hi + 1e-6
    }
}

/// The mean of the 21 joints.
pub fn centre_of_mass(j: &Joints) -> Vector3<f64> {
    j.iter().fold(Vector3::zeros(), |a, p| a + p) / j.len() as f64
}

/// Least distance between the segments `p0–p1` and `q0–q1` (closest points by clamped
/// parameters, Ericson, Real-Time Collision Detection §5.1.9).
pub fn segment_distance(
    p0: &Vector3<f64>,
    p1: &Vector3<f64>,
    q0: &Vector3<f64>,
    q1: &Vector3<f64>,
) -> f64 {
    let d1 = p1 - p0;
    let d2 = q1 - q0;
    let r = p0 - q0;
    let a = d1.norm_squared();
    let e = d2.norm_squared();
    let f = d2.dot(&r);
    let eps = 1e-12;
    let (s, t) = if a <= eps && e <= eps {
        (0.0, 0.0)
    } else if a <= eps {
        (0.0, (f / e).clamp(0.0, 1.0))
    } else {
        let c = d1.dot(&r);
        if e <= eps {
            ((-c / a).clamp(0.0, 1.0), 0.0)
        } else {
            let b = d1.dot(&d2);
            let denom = a * e - b * b;
            let mut s = if denom > eps {
                ((b * f - c * e) / denom).clamp(0.0, 1.0)
            } else {
                0.0
            };
            let mut t = (b * s + f) / e;
            if t < 0.0 {
                t = 0.0;
                s = (-c / a).clamp(0.0, 1.0);
            } else if t > 1.0 {
                t = 1.0;
                s = ((b - c) / a).clamp(0.0, 1.0);
            }
            (s, t)
        }
    };
    ((p0 + d1 * s) - (q0 + d2 * t)).norm()
}

/// Two-hand frames from seeds: two sampled hands (subjects and poses), placed by a layout,
/// rendered in one z-buffer with background and noise.
#[derive(Debug, Clone)]
pub struct TwoHandSynthesizer {
    synth: Synthesizer,
    placer: TwoHandPlacer,
}

impl TwoHandSynthesizer {
    pub fn new(config: SynthConfig) -> Result<Self> {
        let placer = TwoHandPlacer::new(config.sampler, config.render)?;
        Ok(TwoHandSynthesizer {
            synth: Synthesizer::new(config)?,
            placer,
        })
    }

    pub fn synthesizer(&self) -> &Synthesizer {
        &self.synth
    }

    pub fn synthesizer_mut(&mut self) -> &mut Synthesizer {
        &mut self.synth
    }

    /// The two right hands a frame starts from: `[left, right]` before mirroring and
    /// placement. The left one is [`crate::FrameSampler::sample`]`(seed, subjects[0],
    /// frame_seed, index)`; the right one draws from a frame seed derived from `frame_seed`,
    /// so the two hands have independent poses even for one subject.
    pub fn sample_pair(&self, subjects: [u32; 2], frame_seed: u64, index: u64) -> [SampledHand; 2] {
        let seed = self.synth.config().seed;
        let s = self.synth.sampler();
        [
            s.sample(seed, subjects[0], frame_seed, index),
            s.sample(
                seed,
                subjects[1],
                mix_seed(&[stream::SECOND_HAND, frame_seed]),
                index,
            ),
        ]
    }

    /// Frame `index` of `frame_seed`: subjects `subjects[0]` (left hand) and `subjects[1]`
    /// (right hand) placed by `layout` (draws from `(seed, subjects, frame_seed, index,
    /// layout)`), rendered into `out` (reused buffers). Returns the placement.
    pub fn synth_frame_into(
        &mut self,
        layout: TwoHandLayout,
        subjects: [u32; 2],
        frame_seed: u64,
        index: u64,
        out: &mut MultiHandFrame,
    ) -> Result<TwoHandPlacement> {
        let [l, r] = self.sample_pair(subjects, frame_seed, index);
        let mut rng = SynthRng::from_parts(&[
            stream::TWO_HANDS,
            self.synth.config().seed,
            u64::from(subjects[0]),
            u64::from(subjects[1]),
            frame_seed,
            index,
            layout as u64,
        ]);
        let placement = self.placer.place(&l, &r, layout, &mut rng)?;
        self.synth
            .render_hands_into(&placement.hands, subjects[0], frame_seed, index, out)?;
        Ok(placement)
    }
}
