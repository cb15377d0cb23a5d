//! Depth rendering of a hand from its 21 joints: capsules, a palm slab and a forearm, ray-cast
//! analytically into a z-buffer.
//!
//! # Geometry
//!
//! All sizes are those of [`HandDimensions::typical_adult`] scaled by the hand size
//! ([`hand_size`](crate::render::hand_size): the shape's total bone length over the typical hand's).
//!
//! - **Digits**: every bone (MCP→PIP, PIP→DIP, DIP→TIP; the thumb's TMCP→TPIP→TDIP→TTIP) is a
//!   capsule, a segment swept by a sphere, with a radius per bone that tapers from the base to
//!   the tip (fingers 8–9.5 mm proximal, 6–7 mm distal; the thumb 12 / 10.5 / 8.5 mm). The
//!   distal capsule ends half a radius before the TIP joint, so the fingertip surface lies
//!   half a radius beyond the labelled tip.
//! - **Palm**: the convex hull of the four MCPs (moved back by [`HandDimensions::knuckle_inset_mm`]),
//!   the thumb's TMCP and two points across the wrist, all in the palm plane (the hand-base
//!   xy-plane through MMCP), thickened by a sphere of radius
//!   [`HandDimensions::palm_half_thickness_mm`]: a flat slab with rounded borders (the exact
//!   Minkowski sum of the polygon and the sphere: a prism plus one capsule per hull edge).
//! - **Forearm**: from W backwards along the hand's −x (bent by an optional [`ArmPose`]), a
//!   chain of capsules whose radius grows from the wrist's to the forearm's.
//!
//! # Rasterization
//!
//! Each primitive is drawn only over its projected screen bounding box (exact for spheres),
//! and every row of a capsule only over the span where the ray meets the capsule's infinite
//! cylinder (a quadratic in the ray's x, solved per row). Per pixel the ray `(x, y, 1)·t`
//! from the camera centre is intersected analytically with the capsule (the cylinder's
//! entry where it lies on the segment, else the end sphere on that side) or with the palm
//! slab's face toward the camera (the face plane, then the hull's side planes); since the
//! ray's z component is 1, the ray parameter *is* the depth z. The nearest depth wins
//! (z-buffer). Pixel (u, v) is the ray through `u = fx·x/z + cx`, `v = fy·y/z + cy` exactly
//! (the convention of [`Intrinsics::xyz_to_uvd`]).
//!
//! The per-pixel kernels run in single precision (depth errors below 0.01 mm at 1 m, far under
//! the 1 mm unit of the output) in branch-free blocks of eight pixels that the compiler
//! vectorizes; the per-row set-up is in double precision. Capsules are drawn front to back
//! and a block whose stored depths are all in front of a capsule's nearest point skips it;
//! the palm border capsules skip the columns inside the palm face, which is always in front
//! of them there. Every row remembers the span of columns it has drawn, so clearing and the
//! noise pass touch only those pixels.
//!
//! A [`Renderer`] holds the z-buffer and primitive buffers and reuses them: after the first
//! frame nothing is allocated. [`Renderer::render_hand_add`] draws a further hand (right or
//! mirrored left) into the same z-buffer without clearing it, for frames with two hands. Geometry in front of [`RenderOptions::near_mm`] is clipped.

use crate::error::{Result, SynthError};
use crate::two_hands::Handedness;
use kinehand_depth::{DepthFrame, Intrinsics};
use kinehand_hand::fkine::Joints;
use kinehand_hand::joints::{Finger, Joint};
use kinehand_hand::params::HandShape;
use kinehand_hand::shape::hand_base_frame;
use nalgebra::{Matrix3, Vector3};

/// A half-open pixel rectangle `u0..u1` × `v0..v1`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct PixelRect {
    pub u0: usize,
    pub v0: usize,
    pub u1: usize,
    pub v1: usize,
}

impl PixelRect {
    /// The whole image.
    pub fn full(width: usize, height: usize) -> Self {
        PixelRect {
            u0: 0,
            v0: 0,
            u1: width,
            v1: height,
        }
    }

    pub fn is_empty(&self) -> bool {
        self.u0 >= self.u1 || self.v0 >= self.v1
    }

    pub fn width(&self) -> usize {
        self.u1.saturating_sub(self.u0)
    }

    pub fn height(&self) -> usize {
        self.v1.saturating_sub(self.v0)
    }

    /// Number of pixels.
    pub fn area(&self) -> usize {
        self.width() * self.height()
    }

    /// The smallest rectangle holding both.
    pub fn union(&self, other: &PixelRect) -> PixelRect {
        if self.is_empty() {
            return *other;
        }
        if other.is_empty() {
            return *self;
        }
        PixelRect {
            u0: self.u0.min(other.u0),
            v0: self.v0.min(other.v0),
            u1: self.u1.max(other.u1),
            v1: self.v1.max(other.v1),
        }
    }

    /// Whether pixel (u, v) lies inside.
    pub fn contains(&self, u: usize, v: usize) -> bool {
        u >= self.u0 && u < self.u1 && v >= self.v0 && v < self.v1
    }
}

/// A capsule: the points within `radius_mm` of the segment `a`–`b` (camera mm).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Capsule {
    pub a: Vector3<f64>,
    pub b: Vector3<f64>,
    pub radius_mm: f64,
}

impl Capsule {
    /// Distance from a point to the capsule's surface (negative inside).
    pub fn signed_distance(&self, p: &Vector3<f64>) -> f64 {
        let ab = self.b - self.a;
        let l2 = ab.norm_squared();
        let t = if l2 > 0.0 {
            ((p - self.a).dot(&ab) / l2).clamp(0.0, 1.0)
        } else {
            0.0
        };
        (p - (self.a + ab * t)).norm() - self.radius_mm
    }
}

/// The hand size of a shape (its total bone length over [`HandShape::typical_adult`]'s); the
/// renderer scales every radius by it.
pub use kinehand_hand::surface::hand_size;

/// Radii and lengths of the rendered volumes, mm.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HandDimensions {
    /// Capsule radius per digit (T, I, M, R, P) and bone (proximal → distal).
    pub bone_radius_mm: [[f64; 3]; 5],
    /// Half the palm's thickness (the radius of its rounded border).
    pub palm_half_thickness_mm: f64,
    /// How far behind each MCP (along the hand's −x) the palm polygon's corner lies, and how
    /// far the index and pinky corners are moved toward the palm's centre line.
    pub knuckle_inset_mm: f64,
    /// Half the wrist's width: the palm polygon's two wrist corners lie
    /// `wrist_half_width_mm − palm_half_thickness_mm` to either side of W.
    pub wrist_half_width_mm: f64,
    /// Forearm radius at the wrist.
    pub forearm_wrist_radius_mm: f64,
    /// Forearm radius at its far end.
    pub forearm_radius_mm: f64,
    /// Forearm length from W.
    pub forearm_length_mm: f64,
}

impl Default for HandDimensions {
    fn default() -> Self {
        Self::typical_adult()
    }
}

impl HandDimensions {
    /// The volumes of [`HandShape::typical_adult`] (total bone length about 790 mm).
    pub fn typical_adult() -> Self {
        HandDimensions {
            bone_radius_mm: kinehand_hand::surface::TYPICAL_ADULT_BONE_RADIUS_MM,
            palm_half_thickness_mm: kinehand_hand::surface::TYPICAL_ADULT_PALM_HALF_THICKNESS_MM,
            knuckle_inset_mm: 8.0,
            wrist_half_width_mm: 28.0,
            forearm_wrist_radius_mm: 22.0,
            forearm_radius_mm: 28.0,
            forearm_length_mm: 260.0,
        }
    }

    /// Every length multiplied by `s`.
    pub fn scaled(&self, s: f64) -> Self {
        HandDimensions {
            bone_radius_mm: self.bone_radius_mm.map(|r| r.map(|v| v * s)),
            palm_half_thickness_mm: self.palm_half_thickness_mm * s,
            knuckle_inset_mm: self.knuckle_inset_mm * s,
            wrist_half_width_mm: self.wrist_half_width_mm * s,
            forearm_wrist_radius_mm: self.forearm_wrist_radius_mm * s,
            forearm_radius_mm: self.forearm_radius_mm * s,
            forearm_length_mm: self.forearm_length_mm * s,
        }
    }

    /// The typical volumes scaled by the shape's [`hand_size`].
    pub fn for_shape(shape: &HandShape) -> Self {
        Self::typical_adult().scaled(hand_size(shape))
    }

    /// The largest radius among the volumes that hold a joint: how far in front of the joint
    /// the surface can lie when the joint is seen from the side of its bone (W: the forearm
    /// when `forearm` is true, else the palm; MCPs and TMCP: the palm; PIP/DIP: the thicker of
    /// the two bones; TIP: the distal bone).
    pub fn joint_radius_mm(&self, joint: Joint, forearm: bool) -> f64 {
        let palm = self.palm_half_thickness_mm;
        match joint.finger() {
            None => {
                if forearm {
                    palm.max(self.forearm_wrist_radius_mm)
                } else {
                    palm
                }
            }
            Some(f) => {
                let r = self.bone_radius_mm[f.index()];
                let i = joint.index();
                if (1..=5).contains(&i) {
                    palm.max(r[0])
                } else {
                    match (i - 6) % 3 {
                        0 => r[0].max(r[1]),
                        1 => r[1].max(r[2]),
                        _ => r[2],
                    }
                }
            }
        }
    }
}

/// Wrist angles that bend the forearm away from the hand's −x axis (the hand model has no
/// wrist joint; these only move the rendered forearm).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ArmPose {
    /// Flexion > 0 bends the hand toward the palm (the forearm leaves toward the palm side).
    pub wrist_flexion_rad: f64,
    /// Radial deviation > 0 bends the hand toward the thumb.
    pub wrist_deviation_rad: f64,
}

impl ArmPose {
    /// Direction from W along the forearm, in the hand-base frame.
    pub fn forearm_direction_hand(&self) -> Vector3<f64> {
        let (sf, cf) = self.wrist_flexion_rad.sin_cos();
        let (sd, cd) = self.wrist_deviation_rad.sin_cos();
        Vector3::new(-cf * cd, cf * sd, -sf).normalize()
    }
}

/// Options of the renderer.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RenderOptions {
    /// Geometry closer to the camera than this (z, mm) is clipped away.
    pub near_mm: f64,
    /// Draw the forearm.
    pub forearm: bool,
    /// Number of capsules the forearm is split into (tighter screen boxes, tapering radius).
    pub forearm_segments: usize,
}

impl Default for RenderOptions {
    fn default() -> Self {
        RenderOptions {
            near_mm: 50.0,
            forearm: true,
            forearm_segments: 2,
        }
    }
}

impl RenderOptions {
    fn validate(&self) -> Result<()> {
        if !(self.near_mm.is_finite() && self.near_mm > 0.0) {
            return Err(SynthError::InvalidOption {
                name: "near_mm",
                reason: "must be finite and > 0",
            });
        }
        if self.forearm_segments == 0 || self.forearm_segments > MAX_FOREARM_SEGMENTS {
            return Err(SynthError::InvalidOption {
                name: "forearm_segments",
                reason: "must be 1..=16",
            });
        }
        Ok(())
    }
}

const MAX_FOREARM_SEGMENTS: usize = 16;
const MAX_HULL: usize = 8;

/// A floating-point depth image: z in mm per pixel, 0 where nothing was hit, plus the ray
/// directions of its intrinsics. Every row keeps the span of columns that may be non-zero
/// ([`DepthImage::row_span`]); outside the spans, and so outside [`DepthImage::roi`], every
/// pixel is 0, which lets clearing, noise and conversion visit only the drawn pixels.
#[derive(Debug, Clone)]
pub struct DepthImage {
    intrinsics: Intrinsics,
    depth_mm: Vec<f32>,
    roi: PixelRect,
    spans: Vec<[u32; 2]>,
    ray_x: Vec<f64>,
    ray_x32: Vec<f32>,
    ray_y: Vec<f64>,
    scratch: Vec<f32>,
}

/// Checks that intrinsics can be rendered into.
pub fn validate_intrinsics(k: &Intrinsics) -> Result<()> {
    if k.width == 0 || k.height == 0 {
        return Err(SynthError::InvalidIntrinsics {
            reason: "zero width or height",
        });
    }
    if u64::from(k.width) * u64::from(k.height) > (1 << 28) {
        return Err(SynthError::InvalidIntrinsics {
            reason: "image larger than 2^28 pixels",
        });
    }
    let finite = [k.fx, k.fy, k.cx, k.cy].iter().all(|v| v.is_finite());
    if !finite || k.fx <= 0.0 || k.fy <= 0.0 {
        return Err(SynthError::InvalidIntrinsics {
            reason: "focal lengths must be finite and > 0, the principal point finite",
        });
    }
    Ok(())
}

impl DepthImage {
    /// An empty image of the intrinsics' size.
    pub fn new(intrinsics: Intrinsics) -> Result<Self> {
        validate_intrinsics(&intrinsics)?;
        let mut img = DepthImage {
            intrinsics,
            depth_mm: Vec::new(),
            roi: PixelRect::default(),
            spans: Vec::new(),
            ray_x: Vec::new(),
            ray_x32: Vec::new(),
            ray_y: Vec::new(),
            scratch: Vec::new(),
        };
        img.resize();
        Ok(img)
    }

    fn resize(&mut self) {
        let k = self.intrinsics;
        let (w, h) = (k.width as usize, k.height as usize);
        self.depth_mm.clear();
        self.depth_mm.resize(w * h, 0.0);
        self.ray_x.clear();
        self.ray_x.extend((0..w).map(|u| (u as f64 - k.cx) / k.fx));
        self.ray_x32.clear();
        self.ray_x32.extend(self.ray_x.iter().map(|&x| x as f32));
        self.ray_y.clear();
        self.ray_y.extend((0..h).map(|v| (v as f64 - k.cy) / k.fy));
        self.spans.clear();
        self.spans.resize(h, [0, 0]);
        self.roi = PixelRect::default();
    }

    /// Switch to other intrinsics (reallocates only when the size grows); the image is cleared.
    pub fn set_intrinsics(&mut self, intrinsics: Intrinsics) -> Result<()> {
        validate_intrinsics(&intrinsics)?;
        if intrinsics != self.intrinsics {
            self.intrinsics = intrinsics;
            self.resize();
        } else {
            self.clear();
        }
        Ok(())
    }

    pub fn intrinsics(&self) -> &Intrinsics {
        &self.intrinsics
    }

    pub fn width(&self) -> usize {
        self.intrinsics.width as usize
    }

    pub fn height(&self) -> usize {
        self.intrinsics.height as usize
    }

    /// Row-major depths, mm (0: nothing).
    pub fn depth_mm(&self) -> &[f32] {
        &self.depth_mm
    }

    /// Depth at pixel (u, v), mm; 0 for nothing or outside the image.
    pub fn at(&self, u: usize, v: usize) -> f32 {
        if u >= self.width() || v >= self.height() {
            return 0.0;
        }
        self.depth_mm[v * self.width() + u]
    }

    /// The rectangle outside which every pixel is 0 (the bounding box of the row spans).
    pub fn roi(&self) -> PixelRect {
        self.roi
    }

    /// Columns `u0..u1` of row `v` outside which the row is 0 (empty: `u0 == u1`).
    pub fn row_span(&self, v: usize) -> (usize, usize) {
        let [a, b] = self.spans[v];
        (a as usize, b as usize)
    }

    /// Widen row `v`'s span to hold `u0..u1`.
    #[inline]
    fn extend_span(&mut self, v: usize, u0: usize, u1: usize) {
        let s = &mut self.spans[v];
        if s[0] == s[1] {
            *s = [u0 as u32, u1 as u32];
        } else {
            s[0] = s[0].min(u0 as u32);
            s[1] = s[1].max(u1 as u32);
        }
    }

    /// Recompute the ROI from the row spans.
    fn update_roi(&mut self) {
        let mut r = PixelRect::default();
        for (v, s) in self.spans.iter().enumerate() {
            if s[0] < s[1] {
                r = r.union(&PixelRect {
                    u0: s[0] as usize,
                    u1: s[1] as usize,
                    v0: v,
                    v1: v + 1,
                });
            }
        }
        self.roi = r;
    }

    /// Ray direction `(x, y, 1)` through pixel column `u` / row `v`: a point at depth z on the
    /// pixel's ray is `z·(ray_x(u), ray_y(v), 1)`.
    pub fn ray_x(&self, u: usize) -> f64 {
        self.ray_x[u]
    }

    pub fn ray_y(&self, v: usize) -> f64 {
        self.ray_y[v]
    }

    /// Set every pixel to 0.
    pub fn clear(&mut self) {
        let w = self.width();
        for (v, s) in self.spans.iter_mut().enumerate() {
            if s[0] < s[1] {
                self.depth_mm[v * w + s[0] as usize..v * w + s[1] as usize].fill(0.0);
            }
            *s = [0, 0];
        }
        self.roi = PixelRect::default();
    }

    /// Composite a scene behind (or in front of) what is drawn: `depth_of(x, y)` gives the
    /// depth z (mm) where the ray `(x, y, 1)` meets the scene, or anything not finite and
    /// > 0 for no hit; every pixel keeps the nearer depth. The ROI becomes the whole image.
    pub fn composite_with<F: FnMut(f64, f64) -> f64>(&mut self, mut depth_of: F) {
        let xs = std::mem::take(&mut self.ray_x);
        self.composite_rows(|_, y, _, buf| {
            for (b, &x) in buf.iter_mut().zip(&xs) {
                *b = depth_of(x, y) as f32;
            }
        });
        self.ray_x = xs;
    }

    /// Row-wise [`DepthImage::composite_with`]: `fill(v, y, xs, buf)` writes the scene's
    /// depth for every pixel of row `v` (ray `(xs[u], y, 1)`) into `buf` (pre-filled with ∞;
    /// not finite or ≤ 0: no hit). Allocation-free.
    pub fn composite_rows<F: FnMut(usize, f64, &[f32], &mut [f32])>(&mut self, fill: F) {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU has AVX2, checked just above.
            unsafe { self.composite_rows_avx2(fill) };
            return;
        }
        self.composite_rows_with(fill);
    }

    /// [`Self::composite_rows_with`] compiled for AVX2: the same operations on wider
    /// registers (no fused multiply-add), so the same depths.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn composite_rows_avx2<F: FnMut(usize, f64, &[f32], &mut [f32])>(&mut self, fill: F) {
        self.composite_rows_with(fill);
    }

    #[inline(always)]
    fn composite_rows_with<F: FnMut(usize, f64, &[f32], &mut [f32])>(&mut self, mut fill: F) {
        let w = self.width();
        let mut buf = std::mem::take(&mut self.scratch);
        buf.resize(w, f32::INFINITY);
        for v in 0..self.height() {
            buf.fill(f32::INFINITY);
            fill(v, self.ray_y[v], &self.ray_x32, &mut buf);
            let row = &mut self.depth_mm[v * w..(v + 1) * w];
            for (d, &z) in row.iter_mut().zip(&buf) {
                *d = nearer(*d, z);
            }
        }
        self.scratch = buf;
        self.spans.fill([0, w as u32]);
        self.roi = PixelRect::full(w, self.height());
    }

    /// The ray directions' x per column in single precision (what [`Self::composite_rows`]
    /// passes as `xs`).
    pub(crate) fn ray_x32(&self) -> &[f32] {
        &self.ray_x32
    }

    /// Write the depths into a `u16` frame with a depth unit of 1 mm (rounded, saturating at
    /// 65535 mm). The frame is resized to these intrinsics if needed.
    pub fn write_frame(&self, out: &mut DepthFrame) {
        prepare_frame(&self.intrinsics, out);
        let w = self.width();
        for v in self.roi.v0..self.roi.v1 {
            let (u0, u1) = self.row_span(v);
            let src = &self.depth_mm[v * w + u0..v * w + u1];
            let dst = &mut out.pixels[v * w + u0..v * w + u1];
            for (o, &z) in dst.iter_mut().zip(src) {
                *o = quantize_mm(z);
            }
        }
    }

    /// The image as a new `u16` frame (depth unit 1 mm).
    pub fn to_frame(&self) -> DepthFrame {
        let mut f = DepthFrame::empty(self.intrinsics, 1.0);
        self.write_frame(&mut f);
        f
    }
}

/// A drawn depth `d` (0: nothing) composited with a scene's depth `z` (not finite or ≤ 0: no
/// hit): the nearer of the two.
#[inline]
pub(crate) fn nearer(d: f32, z: f32) -> f32 {
    let hit = z.is_finite() & (z > 0.0);
    let cur = if d == 0.0 { f32::INFINITY } else { d };
    if hit & (z < cur) {
        z
    } else {
        d
    }
}

/// Round a depth in mm to the `u16` unit of 1 mm; 0 stays 0, values ≥ 65534.5 saturate.
#[inline]
pub fn quantize_mm(z: f32) -> u16 {
    if z > 0.0 {
        (z + 0.5).min(65535.0) as u16
    } else {
        0
    }
}

/// [`quantize_mm`] of a depth known to be ≥ 0 (what the noise keeps lies in its range, which
/// starts at ≥ 0), written so that it vectorizes: the same value for every such depth, +∞
/// included (the minimum brings it into 0.5..=65535, where truncating through `i32` is
/// truncating `as u16`; ±0 gives 0.5, which truncates to 0 as `quantize_mm` gives 0).
// Not `clamp`: a NaN must become 0 here, which `max` does and `clamp` does not.
#[allow(clippy::manual_clamp)]
#[inline(always)]
pub(crate) fn quantize_kept_mm(z: f32) -> u16 {
    // Clamped into 0..=65535 (NaN goes to 0), so the unchecked conversion is defined; for a
    // depth ≥ 0 the lower bound changes nothing.
    let x = (z + 0.5).max(0.0).min(65535.0);
    // SAFETY: x is finite and within 0..=65535, so it truncates to a value of i32.
    (unsafe { x.to_int_unchecked::<i32>() }) as u16
}

/// Make `out` an all-zero frame of `k`'s size with depth unit 1 mm (no allocation when the
/// size already matches).
pub(crate) fn prepare_frame(k: &Intrinsics, out: &mut DepthFrame) {
    let n = k.width as usize * k.height as usize;
    out.intrinsics = *k;
    out.depth_unit_mm = 1.0;
    if out.pixels.len() != n {
        out.pixels.clear();
        out.pixels.resize(n, 0);
    } else {
        out.pixels.fill(0);
    }
}

/// A capsule prepared for one image: clipped, with its per-pixel constants and screen box.
#[derive(Debug, Clone, Copy)]
struct CapsuleRaster {
    pa: [f64; 3],
    pb: [f64; 3],
    axis: [f64; 3],
    len: f64,
    /// −axis·pa (the axis coordinate of the camera centre).
    baoa: f64,
    /// |pa|² − baoa² − r² (squared distance of the camera centre from the axis, minus r²).
    c: f64,
    pa_c: f64,
    pb_c: f64,
    zmin: f32,
    bbox: PixelRect,
    /// A capsule along the palm polygon's border (may skip the face's interior).
    palm_border: bool,
}

/// The palm slab's face toward the camera, prepared for one image: the face plane
/// `n·p = c` and the hull's side planes `m·p ≤ c`.
#[derive(Debug, Clone, Copy)]
struct SlabRaster {
    face: [f64; 4],
    sides: [[f64; 4]; MAX_HULL],
    bbox: PixelRect,
}

/// Screen extent of a sphere in front of the camera (z > r): inclusive pixel bounds.
pub(crate) fn sphere_bounds(k: &Intrinsics, c: &Vector3<f64>, r: f64) -> (f64, f64, f64, f64) {
    let z = c.z;
    let denom = z * z - r * r;
    let ext = |x: f64, f: f64, cc: f64| {
        let s = r * (x * x + denom).max(0.0).sqrt();
        let lo = (x * z - s) / denom;
        let hi = (x * z + s) / denom;
        (f * lo + cc, f * hi + cc)
    };
    let (u0, u1) = ext(c.x, k.fx, k.cx);
    let (v0, v1) = ext(c.y, k.fy, k.cy);
    (u0, u1, v0, v1)
}

fn bounds_to_rect(w: usize, h: usize, b: (f64, f64, f64, f64)) -> PixelRect {
    let (u0, u1, v0, v1) = b;
    if !(u0.is_finite() && u1.is_finite() && v0.is_finite() && v1.is_finite()) {
        return PixelRect::full(w, h);
    }
    // Truncation with a margin bounds floor(x) − 1 and ceil(x) + 2 (no libm calls).
    let lo = |x: f64, n: usize| ((x as i64).saturating_sub(2)).clamp(0, n as i64) as usize;
    let hi = |x: f64, n: usize| ((x as i64).saturating_add(3)).clamp(0, n as i64) as usize;
    PixelRect {
        u0: lo(u0, w),
        u1: hi(u1, w),
        v0: lo(v0, h),
        v1: hi(v1, h),
    }
}

/// Per-row constants of a capsule for the pixel kernel (single precision).
#[derive(Debug, Clone, Copy)]
struct CapsuleRow {
    ax: f32,
    k1: f32,
    k3: f32,
    b1: f32,
    b0: f32,
    c: f32,
    baoa: f32,
    len: f32,
    pax: f32,
    pa_yz: f32,
    pa_c: f32,
    pbx: f32,
    pb_yz: f32,
    pb_c: f32,
    /// The capsule's nearest depth: a block already nearer everywhere is skipped.
    zmin: f32,
}

/// The capsule's depth along each pixel's ray `(x, y, 1)` of one row span, kept where nearer
/// (0 in the buffer means empty). Branch-free within blocks of [`LANES`] pixels so that it
/// vectorizes: the infinite cylinder's entry `t`, used where its axis coordinate lies on the
/// segment, else the end sphere on that side (the exact capsule entry); no hit where the ray
/// misses the cylinder. The spheres are only evaluated for blocks where a pixel needs them.
#[inline(always)]
fn capsule_kernel(row: &mut [f32], xs: &[f32], k: &CapsuleRow) {
    for_blocks(row, xs, |r, x| capsule_block(r, x, k));
}

/// Runs `block` over a row span in blocks of [`LANES`] pixels (the last one padded), so the
/// per-block arithmetic has fixed-size arrays the compiler vectorizes.
#[inline(always)]
fn for_blocks(
    row: &mut [f32],
    xs: &[f32],
    mut block: impl FnMut(&mut [f32; LANES], &[f32; LANES]),
) {
    let mut rc = row.chunks_exact_mut(LANES);
    let mut xc = xs.chunks_exact(LANES);
    for (r, x) in (&mut rc).zip(&mut xc) {
        let r: &mut [f32; LANES] = r.try_into().expect("chunk of LANES");
        let x: &[f32; LANES] = x.try_into().expect("chunk of LANES");
        block(r, x);
    }
    let rest = rc.into_remainder();
    let n = rest.len();
    if n > 0 {
        let mut r = [0.0f32; LANES];
        let mut x = [0.0f32; LANES];
        r[..n].copy_from_slice(rest);
        x[..n].copy_from_slice(xc.remainder());
        block(&mut r, &x);
        rest.copy_from_slice(&r[..n]);
    }
}

#[inline(always)]
fn capsule_block(r: &mut [f32; LANES], x: &[f32; LANES], k: &CapsuleRow) {
    let mut hidden = true;
    for &d in r.iter() {
        hidden &= (d != 0.0) & (d <= k.zmin);
    }
    if hidden {
        return;
    }
    let mut z = [f32::INFINITY; LANES];
    let mut along = [0.0f32; LANES];
    let mut dd = [0.0f32; LANES];
    let mut need_cap = false;
    for i in 0..LANES {
        let xi = x[i];
        let bard = k.ax * xi + k.k1;
        dd[i] = xi * xi + k.k3;
        let a = (dd[i] - bard * bard).max(1e-12);
        let b = k.b1 * xi + k.b0;
        let h = b * b - a * k.c;
        let t = (-b - h.max(0.0).sqrt()) / a;
        let al = k.baoa + t * bard;
        let on_body = (al >= 0.0) & (al <= k.len);
        let hit = h >= 0.0;
        z[i] = if hit & on_body { t } else { f32::INFINITY };
        // Misses of the cylinder become NaN: neither below nor above, so no cap.
        along[i] = if hit { al } else { f32::NAN };
        need_cap |= hit & !on_body;
    }
    if need_cap {
        for i in 0..LANES {
            let below = along[i] < 0.0;
            let above = along[i] > k.len;
            let qx = if below { k.pax } else { k.pbx };
            let qyz = if below { k.pa_yz } else { k.pb_yz };
            let qc = if below { k.pa_c } else { k.pb_c };
            let bq = -(qx * x[i] + qyz);
            let hq = bq * bq - dd[i] * qc;
            let ts = (-bq - hq.max(0.0).sqrt()) / dd[i];
            let cap = (below | above) & (hq >= 0.0);
            z[i] = if cap { ts } else { z[i] };
        }
    }
    keep_nearer(r, &z);
}

/// `r = min(r, z)` per pixel, where `r == 0` means empty (anything is nearer) and `z = ∞`
/// means no hit.
#[inline(always)]
fn keep_nearer(r: &mut [f32; LANES], z: &[f32; LANES]) {
    for i in 0..LANES {
        let cur = if r[i] == 0.0 { f32::INFINITY } else { r[i] };
        r[i] = if z[i] < cur { z[i] } else { r[i] };
    }
}

/// Per-row constants of the palm face: face plane `e0·x + e1` with offset `cf`, side planes
/// `(m0·x + m1)·t ≤ c` (unused sides: always true).
#[derive(Debug, Clone, Copy)]
struct SlabRow {
    e0: f32,
    e1: f32,
    cf: f32,
    sides: [[f32; 3]; MAX_HULL],
}

#[inline(always)]
fn slab_kernel(row: &mut [f32], xs: &[f32], k: &SlabRow) {
    for_blocks(row, xs, |r, x| slab_block(r, x, k));
}

#[inline(always)]
fn slab_block(r: &mut [f32; LANES], x: &[f32; LANES], k: &SlabRow) {
    let mut z = [f32::INFINITY; LANES];
    for i in 0..LANES {
        let e = k.e0 * x[i] + k.e1;
        let t = k.cf / e;
        let mut inside = e < 0.0;
        for s in &k.sides {
            inside &= (s[0] * x[i] + s[1]) * t <= s[2];
        }
        z[i] = if inside { t } else { f32::INFINITY };
    }
    keep_nearer(r, &z);
}

/// Pixels per block of the kernels; spans are widened to whole blocks (inside the image),
/// which changes nothing but speed since the kernels are exact everywhere.
const LANES: usize = 8;

/// Widen `u0..u1` to a multiple of [`LANES`] pixels inside `0..w`.
fn widen_span(u0: usize, u1: usize, w: usize) -> (usize, usize) {
    let n = (u1 - u0).div_ceil(LANES) * LANES;
    if n >= w {
        return (0, w);
    }
    let u1 = (u0 + n).min(w);
    (u1 - n, u1)
}

impl CapsuleRaster {
    fn new(cap: &Capsule, near: f64, k: &Intrinsics) -> Option<Self> {
        let r = cap.radius_mm;
        if r.partial_cmp(&0.0) != Some(std::cmp::Ordering::Greater) {
            return None;
        }
        let zc = near + r;
        let (mut a, mut b) = (cap.a, cap.b);
        if a.z < zc && b.z < zc {
            return None;
        }
        if a.z < zc {
            a += (b - a) * ((zc - a.z) / (b.z - a.z));
        } else if b.z < zc {
            b += (a - b) * ((zc - b.z) / (a.z - b.z));
        }
        let d = b - a;
        let len = d.norm();
        let axis = if len > 1e-9 { d / len } else { Vector3::z() };
        let (w, h) = (k.width as usize, k.height as usize);
        let ba = sphere_bounds(k, &a, r);
        let bb = sphere_bounds(k, &b, r);
        let bounds = (
            ba.0.min(bb.0),
            ba.1.max(bb.1),
            ba.2.min(bb.2),
            ba.3.max(bb.3),
        );
        let bbox = bounds_to_rect(w, h, bounds);
        if bbox.is_empty() {
            return None;
        }
        let baoa = -axis.dot(&a);
        let c = a.norm_squared() - baoa * baoa - r * r;
        Some(CapsuleRaster {
            pa: [a.x, a.y, a.z],
            pb: [b.x, b.y, b.z],
            axis: [axis.x, axis.y, axis.z],
            len,
            baoa,
            c,
            pa_c: a.norm_squared() - r * r,
            pb_c: b.norm_squared() - r * r,
            zmin: (a.z.min(b.z) - r) as f32,
            bbox,
            palm_border: false,
        })
    }

    /// Draw into the z-buffer: per row, the span where the ray meets the infinite cylinder
    /// (h(x) = αx² + βx + γ ≥ 0, a quadratic in the ray's x), then the pixel kernel. A palm
    /// border capsule skips the columns `skip[v]` where the palm face is certainly hit: there
    /// the face lies in front of it (the border lies between the face planes).
    fn raster(&self, img: &mut DepthImage, skip: Option<&[[u32; 2]]>) {
        let [ax, ay, az] = self.axis;
        let [px, py, pz] = self.pa;
        let (baoa, c) = (self.baoa, self.c);
        let b1 = -px - baoa * ax;
        let bb = self.bbox;
        let w = img.width();
        let (fx, cx) = (img.intrinsics.fx, img.intrinsics.cx);
        for v in bb.v0..bb.v1 {
            let y = img.ray_y[v];
            let k1 = ay * y + az;
            let k2 = -(py * y + pz);
            let k3 = y * y + 1.0;
            let b0 = k2 - baoa * k1;
            let alpha = b1 * b1 - c * (1.0 - ax * ax);
            let (mut u0, mut u1) = (bb.u0, bb.u1);
            if alpha < 0.0 {
                let beta = 2.0 * (b1 * b0 + c * ax * k1);
                let gamma = b0 * b0 - c * (k3 - k1 * k1);
                let disc = beta * beta - 4.0 * alpha * gamma;
                if disc < 0.0 {
                    continue;
                }
                let s = disc.sqrt();
                let xa = (-beta + s) / (2.0 * alpha);
                let xb = (-beta - s) / (2.0 * alpha);
                let (xlo, xhi) = if xa < xb { (xa, xb) } else { (xb, xa) };
                let ulo = ((fx * xlo + cx) as i64).saturating_sub(1);
                let uhi = ((fx * xhi + cx) as i64).saturating_add(2);
                u0 = u0.max(ulo.clamp(0, w as i64) as usize);
                u1 = u1.min(uhi.clamp(0, w as i64) as usize);
            }
            if u0 >= u1 {
                continue;
            }
            let k = CapsuleRow {
                ax: ax as f32,
                k1: k1 as f32,
                k3: k3 as f32,
                b1: b1 as f32,
                b0: b0 as f32,
                c: c as f32,
                baoa: baoa as f32,
                len: self.len as f32,
                pax: self.pa[0] as f32,
                pa_yz: (self.pa[1] * y + self.pa[2]) as f32,
                pa_c: self.pa_c as f32,
                pbx: self.pb[0] as f32,
                pb_yz: (self.pb[1] * y + self.pb[2]) as f32,
                pb_c: self.pb_c as f32,
                zmin: self.zmin,
            };
            let [s0, s1] = skip.map_or([0, 0], |s| s[v]);
            let (s0, s1) = (s0 as usize, s1 as usize);
            if s0 < s1 && s0 < u1 && s1 > u0 {
                // Two pieces around the face's interior.
                for (a, b) in [(u0, s0.max(u0)), (s1.min(u1), u1)] {
                    if a < b {
                        img.draw_capsule_span(v, a, b, &k);
                    }
                }
            } else {
                img.draw_capsule_span(v, u0, u1, &k);
            }
        }
    }
}

impl DepthImage {
    fn draw_capsule_span(&mut self, v: usize, u0: usize, u1: usize, k: &CapsuleRow) {
        let w = self.width();
        let (u0, u1) = widen_span(u0, u1, w);
        capsule_kernel(
            &mut self.depth_mm[v * w + u0..v * w + u1],
            &self.ray_x32[u0..u1],
            k,
        );
        self.extend_span(v, u0, u1);
    }
}

impl SlabRaster {
    /// Draw the face and record, per row, the columns certainly inside it (its exact span in
    /// x shrunk by two pixels) into `inner`.
    fn raster(&self, img: &mut DepthImage, inner: &mut [[u32; 2]]) {
        let bb = self.bbox;
        let w = img.width();
        let k = img.intrinsics;
        let f = self.face;
        let (u0, u1) = widen_span(bb.u0, bb.u1, w);
        inner.fill([0, 0]);
        for (v, inner_v) in inner.iter_mut().enumerate().take(bb.v1).skip(bb.v0) {
            let y = img.ray_y[v];
            let e1 = f[1] * y + f[2];
            let mut row = SlabRow {
                e0: f[0] as f32,
                e1: e1 as f32,
                cf: f[3] as f32,
                sides: [[0.0, 0.0, f32::INFINITY]; MAX_HULL],
            };
            // The face's span in this row: e(x) < 0 and, per side, (m0·x + m1)·cf ≥ c·e(x),
            // all linear in x.
            let (mut xlo, mut xhi) = (f64::NEG_INFINITY, f64::INFINITY);
            let mut half_line = |a: f64, b: f64| {
                // a·x ≥ b
                if a > 0.0 {
                    xlo = xlo.max(b / a);
                } else if a < 0.0 {
                    xhi = xhi.min(b / a);
                } else if b > 0.0 {
                    xhi = f64::NEG_INFINITY;
                }
            };
            half_line(-f[0], e1);
            for (dst, s) in row.sides.iter_mut().zip(&self.sides) {
                let m1 = s[1] * y + s[2];
                *dst = [s[0] as f32, m1 as f32, s[3] as f32];
                if s[3].is_finite() {
                    half_line(s[0] * f[3] - s[3] * f[0], s[3] * e1 - m1 * f[3]);
                }
            }
            if xlo < xhi {
                let a = (k.fx * xlo + k.cx).ceil() + 2.0;
                let b = (k.fx * xhi + k.cx).floor() - 1.0;
                if a < b && a >= 0.0 && b <= w as f64 {
                    *inner_v = [a as u32, b as u32];
                }
            }
            let w0 = v * w;
            slab_kernel(
                &mut img.depth_mm[w0 + u0..w0 + u1],
                &img.ray_x32[u0..u1],
                &row,
            );
            img.extend_span(v, u0, u1);
        }
    }
}

/// Convex hull of 2D points (Andrew's monotone chain), counter-clockwise, into `out`;
/// returns the number of hull points.
fn convex_hull(points: &mut [[f64; 2]], out: &mut [[f64; 2]; MAX_HULL * 2]) -> usize {
    points.sort_unstable_by(|a, b| a[0].total_cmp(&b[0]).then(a[1].total_cmp(&b[1])));
    let cross = |o: [f64; 2], a: [f64; 2], b: [f64; 2]| {
        (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])
    };
    let mut k = 0;
    for &p in points.iter() {
        while k >= 2 && cross(out[k - 2], out[k - 1], p) <= 1e-9 {
            k -= 1;
        }
        out[k] = p;
        k += 1;
    }
    let lower = k + 1;
    for &p in points.iter().rev().skip(1) {
        while k >= lower && cross(out[k - 2], out[k - 1], p) <= 1e-9 {
            k -= 1;
        }
        out[k] = p;
        k += 1;
    }
    k.saturating_sub(1)
}

/// The reusable depth renderer of hands.
#[derive(Debug, Clone)]
pub struct Renderer {
    options: RenderOptions,
    image: DepthImage,
    capsules: Vec<Capsule>,
    rasters: Vec<CapsuleRaster>,
    slab: Option<SlabRaster>,
    forearm_end: Option<Vector3<f64>>,
    /// Per row, the columns certainly inside the palm face (from the slab raster).
    face_inner: Vec<[u32; 2]>,
    /// Skip the palm border capsules inside the palm face (off only to test that skipping
    /// changes nothing).
    skip_palm_interior: bool,
}

impl Renderer {
    pub fn new(intrinsics: Intrinsics, options: RenderOptions) -> Result<Self> {
        options.validate()?;
        Ok(Renderer {
            options,
            image: DepthImage::new(intrinsics)?,
            capsules: Vec::with_capacity(64),
            rasters: Vec::with_capacity(64),
            slab: None,
            forearm_end: None,
            face_inner: Vec::new(),
            skip_palm_interior: true,
        })
    }

    pub fn options(&self) -> &RenderOptions {
        &self.options
    }

    pub fn set_options(&mut self, options: RenderOptions) -> Result<()> {
        options.validate()?;
        self.options = options;
        Ok(())
    }

    pub fn intrinsics(&self) -> &Intrinsics {
        self.image.intrinsics()
    }

    /// Render into other intrinsics from now on.
    pub fn set_intrinsics(&mut self, intrinsics: Intrinsics) -> Result<()> {
        self.image.set_intrinsics(intrinsics)
    }

    /// The last rendered image.
    pub fn image(&self) -> &DepthImage {
        &self.image
    }

    /// The last rendered image, for compositing a background into it.
    pub fn image_mut(&mut self) -> &mut DepthImage {
        &mut self.image
    }

    /// The capsules of the last rendered hand (digits, palm border, forearm), unclipped.
    pub fn capsules(&self) -> &[Capsule] {
        &self.capsules
    }

    /// The palm border capsules of the last rendered hand (a sub-slice of
    /// [`Renderer::capsules`]: the hull edges of the palm polygon, radius the palm's half
    /// thickness), for callers that need the palm's extent.
    pub fn palm_capsules(&self) -> &[Capsule] {
        let n = self.capsules.len();
        let forearm = if self.forearm_end.is_some() {
            self.options.forearm_segments
        } else {
            0
        };
        &self.capsules[15.min(n)..n.saturating_sub(forearm).max(15.min(n))]
    }

    /// Build the primitives of a hand (see [`Renderer::render_hand_add`]) without drawing
    /// them: [`Renderer::capsules`] and [`Renderer::forearm_end`] then describe it, the image
    /// is unchanged. For geometric checks such as whether two hands touch.
    pub fn build_hand(
        &mut self,
        joints: &Joints,
        shape: &HandShape,
        arm: &ArmPose,
        handedness: Handedness,
    ) -> Result<&[Capsule]> {
        let dims = dims_of(shape)?;
        self.build(joints, &dims, arm, handedness == Handedness::Left)?;
        Ok(&self.capsules)
    }

    /// The far end of the last rendered forearm (the elbow side), if one was drawn.
    pub fn forearm_end(&self) -> Option<Vector3<f64>> {
        self.forearm_end
    }

    /// Render a hand with a straight wrist; see [`Renderer::render_with_arm`].
    pub fn render(&mut self, joints: &Joints, shape: &HandShape) -> Result<&DepthImage> {
        self.render_with_arm(joints, shape, &ArmPose::default())
    }

    /// Render the hand of `joints` (camera mm) with the volumes of `shape`'s size and the
    /// forearm bent by `arm`. Joints behind the camera are clipped, not an error.
    pub fn render_with_arm(
        &mut self,
        joints: &Joints,
        shape: &HandShape,
        arm: &ArmPose,
    ) -> Result<&DepthImage> {
        let size = hand_size(shape);
        if !(size.is_finite() && size > 0.0) {
            return Err(SynthError::InvalidOption {
                name: "shape",
                reason: "the total bone length must be finite and > 0",
            });
        }
        let dims = HandDimensions::typical_adult().scaled(size);
        self.render_dims(joints, &dims, arm)
    }

    /// Render with explicit volumes.
    pub fn render_dims(
        &mut self,
        joints: &Joints,
        dims: &HandDimensions,
        arm: &ArmPose,
    ) -> Result<&DepthImage> {
        self.build(joints, dims, arm, false)?;
        self.rasterize(true);
        Ok(&self.image)
    }

    /// Set every pixel of the image to 0 (before [`Renderer::render_hand_add`]).
    pub fn clear(&mut self) {
        self.image.clear();
    }

    /// Draw one more hand into the image without clearing it, the nearest surface winning
    /// per pixel, so several hands share one z-buffer (and occlude each other). `joints` are
    /// the hand's camera-frame joints: for a [`Handedness::Left`] hand the mirror image
    /// ([`crate::two_hands::mirror_joints`]) of a right hand's FKINE. The hand-base frame of
    /// mirrored joints is a proper rotation whose z axis is the mirror of the right hand's
    /// *negated* (x × y flips under a reflection), so for a left hand the forearm's z
    /// component in the hand frame is negated too: the forearm is then exactly the mirror
    /// of the right hand's. The palm slab and the capsules are mirrored exactly as they are
    /// (the slab uses both faces and orients its sides by the centroid). The row spans
    /// grow to hold the new hand; [`Renderer::capsules`] and [`Renderer::forearm_end`]
    /// describe the hand drawn last.
    pub fn render_hand_add(
        &mut self,
        joints: &Joints,
        shape: &HandShape,
        arm: &ArmPose,
        handedness: Handedness,
    ) -> Result<&DepthImage> {
        let dims = dims_of(shape)?;
        self.build(joints, &dims, arm, handedness == Handedness::Left)?;
        self.rasterize(false);
        Ok(&self.image)
    }

    /// Render and write the frame (depth unit 1 mm) into `out`.
    pub fn render_into(
        &mut self,
        joints: &Joints,
        shape: &HandShape,
        out: &mut DepthFrame,
    ) -> Result<()> {
        self.render(joints, shape)?;
        self.image.write_frame(out);
        Ok(())
    }

    /// Render into a new frame (allocates; prefer [`Renderer::render_into`] in loops).
    pub fn render_frame(&mut self, joints: &Joints, shape: &HandShape) -> Result<DepthFrame> {
        self.render(joints, shape)?;
        Ok(self.image.to_frame())
    }

    /// The primitives of one hand; `mirrored`: the joints are a left hand's (see
    /// [`Renderer::render_hand_add`]).
    fn build(
        &mut self,
        joints: &Joints,
        dims: &HandDimensions,
        arm: &ArmPose,
        mirrored: bool,
    ) -> Result<()> {
        for (i, j) in joints.iter().enumerate() {
            if !j.iter().all(|v| v.is_finite()) {
                return Err(SynthError::NonFiniteJoint { joint: i });
            }
        }
        let (rot, origin) = hand_base_frame(joints)?;
        let r: Matrix3<f64> = rot.into_inner();
        let (hx, hy, hz) = (
            r.column(0).into_owned(),
            r.column(1).into_owned(),
            r.column(2).into_owned(),
        );
        self.capsules.clear();
        self.forearm_end = None;

        // Digits.
        for f in Finger::ALL {
            let chain = f.chain_joints();
            let pts = [
                joints[f.base_joint().index()],
                joints[chain[0].index()],
                joints[chain[1].index()],
                joints[chain[2].index()],
            ];
            for k in 0..3 {
                let radius = dims.bone_radius_mm[f.index()][k];
                let (a, mut b) = (pts[k], pts[k + 1]);
                if k == 2 {
                    let d = b - a;
                    let l = d.norm();
                    if l > radius {
                        b -= d * (0.5 * radius / l);
                    }
                }
                self.capsules.push(Capsule {
                    a,
                    b,
                    radius_mm: radius,
                });
            }
        }

        // Palm polygon in the palm plane (hand-base xy through MMCP).
        let rp = dims.palm_half_thickness_mm;
        let to2 = |p: &Vector3<f64>| {
            let d = p - origin;
            [d.dot(&hx), d.dot(&hy)]
        };
        let inset = dims.knuckle_inset_mm;
        let mut pts2 = [[0.0; 2]; 7];
        for (n, (j, lateral)) in [
            (Joint::IMCP, -0.5),
            (Joint::MMCP, 0.0),
            (Joint::RMCP, 0.0),
            (Joint::PMCP, 0.5),
        ]
        .iter()
        .enumerate()
        {
            let p = to2(&joints[j.index()]);
            pts2[n] = [p[0] - inset, p[1] + lateral * inset];
        }
        pts2[4] = to2(&joints[Joint::TMCP.index()]);
        let w2 = to2(&joints[Joint::W.index()]);
        let half = (dims.wrist_half_width_mm - rp).max(0.0);
        pts2[5] = [w2[0], w2[1] + half];
        pts2[6] = [w2[0], w2[1] - half];
        let mut hull = [[0.0; 2]; MAX_HULL * 2];
        let nh = convex_hull(&mut pts2, &mut hull).min(MAX_HULL);
        let to3 = |p: [f64; 2]| origin + hx * p[0] + hy * p[1];
        for i in 0..nh {
            self.capsules.push(Capsule {
                a: to3(hull[i]),
                b: to3(hull[(i + 1) % nh]),
                radius_mm: rp,
            });
        }
        self.slab = if nh >= 3 {
            self.prepare_slab(&hull[..nh], &to3, &hz, rp)
        } else {
            None
        };

        // Forearm.
        if self.options.forearm {
            let mut dir_hand = arm.forearm_direction_hand();
            if mirrored {
                dir_hand.z = -dir_hand.z;
            }
            let dir = r * dir_hand;
            let w = joints[Joint::W.index()];
            let n = self.options.forearm_segments;
            let r0 = dims.forearm_wrist_radius_mm;
            let start = w + dir * (0.5 * r0);
            // A forearm pointing at the camera is cut where its surface would reach
            // FOREARM_NEAREST_MM: uncut, it can pass the camera and cover the whole image
            // (the elbow of a real arm bends away first).
            let mut length = dims.forearm_length_mm.max(0.5 * r0);
            let nearest = FOREARM_NEAREST_MM + dims.forearm_radius_mm;
            if dir.z < 0.0 && w.z + dir.z * length < nearest {
                length = ((w.z - nearest) / -dir.z).max(0.5 * r0);
            }
            let end = w + dir * length;
            for s in 0..n {
                let t0 = s as f64 / n as f64;
                let t1 = (s + 1) as f64 / n as f64;
                let radius = r0 + (dims.forearm_radius_mm - r0) * (t0 + t1) * 0.5;
                self.capsules.push(Capsule {
                    a: start + (end - start) * t0,
                    b: start + (end - start) * t1,
                    radius_mm: radius,
                });
            }
            self.forearm_end = Some(end);
        }

        let k = *self.image.intrinsics();
        let near = self.options.near_mm;
        self.rasters.clear();
        let palm = 15..15 + nh;
        self.rasters
            .extend(self.capsules.iter().enumerate().filter_map(|(i, c)| {
                CapsuleRaster::new(c, near, &k).map(|mut r| {
                    r.palm_border = palm.contains(&i);
                    r
                })
            }));
        // Front to back, so that occluded blocks are skipped.
        self.rasters
            .sort_unstable_by(|a, b| a.zmin.total_cmp(&b.zmin));
        Ok(())
    }

    fn prepare_slab(
        &self,
        hull: &[[f64; 2]],
        to3: &dyn Fn([f64; 2]) -> Vector3<f64>,
        hz: &Vector3<f64>,
        rp: f64,
    ) -> Option<SlabRaster> {
        let k = self.image.intrinsics();
        let nh = hull.len();
        let o = to3(hull[0]);
        // The face the camera sees: the plane with the camera on its outer side. Seen
        // edge-on (neither), the border capsules draw the palm alone.
        let top = (*hz, hz.dot(&o) + rp);
        let bottom = (-hz, -hz.dot(&o) + rp);
        let (n, c) = if top.1 < 0.0 {
            top
        } else if bottom.1 < 0.0 {
            bottom
        } else {
            return None;
        };
        let offset = n * rp;
        let centroid = hull.iter().fold(Vector3::zeros(), |acc, p| acc + to3(*p)) / nh as f64;
        let mut sides = [[0.0, 0.0, 0.0, f64::INFINITY]; MAX_HULL];
        for i in 0..nh {
            let a = to3(hull[i]);
            let b = to3(hull[(i + 1) % nh]);
            let mut m = (b - a).cross(hz);
            let l = m.norm();
            if l < 1e-9 {
                return None;
            }
            m /= l;
            let mut cm = m.dot(&a);
            if m.dot(&centroid) > cm {
                m = -m;
                cm = -cm;
            }
            sides[i] = [m.x, m.y, m.z, cm];
        }
        let mut bounds = (
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::INFINITY,
            f64::NEG_INFINITY,
        );
        for p in hull {
            let q = to3(*p) + offset;
            if q.z < self.options.near_mm {
                return None;
            }
            let u = k.fx * q.x / q.z + k.cx;
            let v = k.fy * q.y / q.z + k.cy;
            bounds = (
                bounds.0.min(u),
                bounds.1.max(u),
                bounds.2.min(v),
                bounds.3.max(v),
            );
        }
        let bbox = bounds_to_rect(k.width as usize, k.height as usize, bounds);
        if bbox.is_empty() {
            return None;
        }
        Some(SlabRaster {
            face: [n.x, n.y, n.z, c],
            sides,
            bbox,
        })
    }

    /// Draw the built primitives; `clear`: start from an empty image, else add to it.
    fn rasterize(&mut self, clear: bool) {
        let img = &mut self.image;
        if clear {
            img.clear();
        }
        self.face_inner.clear();
        self.face_inner.resize(img.height(), [0, 0]);
        if let Some(s) = &self.slab {
            s.raster(img, &mut self.face_inner);
        }
        let skip = self
            .slab
            .as_ref()
            .filter(|_| self.skip_palm_interior)
            .map(|_| &self.face_inner[..]);
        for c in &self.rasters {
            c.raster(img, if c.palm_border { skip } else { None });
        }
        img.update_roi();
    }
}

/// The volumes of a shape's size; an error for a shape without a positive bone length.
fn dims_of(shape: &HandShape) -> Result<HandDimensions> {
    let size = hand_size(shape);
    if !(size.is_finite() && size > 0.0) {
        return Err(SynthError::InvalidOption {
            name: "shape",
            reason: "the total bone length must be finite and > 0",
        });
    }
    Ok(HandDimensions::typical_adult().scaled(size))
}

/// The nearest the rendered forearm's surface comes to the camera (depth, mm).
pub const FOREARM_NEAREST_MM: f64 = 120.0;

/// The pixel a camera point projects to (rounded), if inside the image and in front.
pub fn project_to_pixel(k: &Intrinsics, p: &Vector3<f64>) -> Option<(usize, usize)> {
    if p.z <= 0.0 {
        return None;
    }
    let uvd = k.xyz_to_uvd(p);
    let (u, v) = (uvd.x.round(), uvd.y.round());
    if u < 0.0 || v < 0.0 || u >= f64::from(k.width) || v >= f64::from(k.height) {
        return None;
    }
    Some((u as usize, v as usize))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn brute_capsule_depth(c: &Capsule, x: f64, y: f64) -> Option<f64> {
        // March along the ray and bisect the first sign change of the signed distance.
        let d = Vector3::new(x, y, 1.0);
        let mut t = 1.0;
        let mut prev = c.signed_distance(&(d * t));
        while t < 5000.0 {
            let t2 = t + 0.05;
            let s = c.signed_distance(&(d * t2));
            if prev > 0.0 && s <= 0.0 {
                let (mut lo, mut hi) = (t, t2);
                for _ in 0..60 {
                    let mid = 0.5 * (lo + hi);
                    if c.signed_distance(&(d * mid)) > 0.0 {
                        lo = mid;
                    } else {
                        hi = mid;
                    }
                }
                return Some(hi);
            }
            prev = s;
            t = t2;
        }
        None
    }

    #[test]
    fn analytic_capsule_depth_matches_ray_marching() {
        let k = Intrinsics::ICVL;
        let c = Capsule {
            a: Vector3::new(-30.0, 10.0, 400.0),
            b: Vector3::new(40.0, -20.0, 430.0),
            radius_mm: 10.0,
        };
        let r = CapsuleRaster::new(&c, 50.0, &k).unwrap();
        let mut img = DepthImage::new(k).unwrap();
        r.raster(&mut img, None);
        img.update_roi();
        let depth = img.depth_mm().to_vec();
        let mut hits = 0;
        for v in (0..240).step_by(4) {
            for u in (0..320).step_by(4) {
                let (x, y) = (img.ray_x(u), img.ray_y(v));
                let got = depth[v * 320 + u];
                match brute_capsule_depth(&c, x, y) {
                    Some(z) => {
                        hits += 1;
                        assert!(r.bbox.contains(u, v), "hit outside the box at {u},{v}");
                        assert!(((got as f64) - z).abs() < 0.05, "{u},{v}: {got} vs {z}");
                    }
                    None => assert_eq!(got, 0.0, "{u},{v}"),
                }
            }
        }
        assert!(hits > 20);
    }

    #[test]
    fn skipping_the_palm_interior_changes_depths_by_rounding_only() {
        use crate::sampler::{FrameSampler, SamplerConfig};
        let k = Intrinsics::NYU;
        let sampler = FrameSampler::new(SamplerConfig::new(k)).unwrap();
        let mut fast = Renderer::new(k, RenderOptions::default()).unwrap();
        let mut full = fast.clone();
        full.skip_palm_interior = false;
        let mut skipped_any = false;
        for i in 0..150 {
            let h = sampler.sample(4, i % 7, 21, u64::from(i));
            let joints = sampler.model().fkine(&h.params);
            let shape = h.params.shape();
            let a = fast
                .render_with_arm(&joints, &shape, &h.arm)
                .unwrap()
                .clone();
            skipped_any |= fast.face_inner.iter().any(|s| s[0] < s[1]);
            let b = full.render_with_arm(&joints, &shape, &h.arm).unwrap();
            // Where the palm face and a border capsule meet tangentially, the two give the
            // same depth up to single-precision rounding.
            let worst = a
                .depth_mm()
                .iter()
                .zip(b.depth_mm())
                .map(|(x, y)| (x - y).abs())
                .fold(0.0f32, f32::max);
            assert!(worst < 0.01, "frame {i}: {worst} mm");
        }
        assert!(skipped_any);
    }

    #[test]
    fn convex_hull_drops_inner_points() {
        let mut pts = [
            [0.0, 0.0],
            [1.0, 0.0],
            [1.0, 1.0],
            [0.0, 1.0],
            [0.5, 0.5],
            [0.2, 0.8],
        ];
        let mut out = [[0.0; 2]; MAX_HULL * 2];
        assert_eq!(convex_hull(&mut pts, &mut out), 4);
    }

    #[test]
    fn bad_hands_are_errors_not_panics() {
        use kinehand_hand::prelude::*;
        let mut r = Renderer::new(Intrinsics::ICVL, RenderOptions::default()).unwrap();
        let shape = HandShape::typical_adult();
        let mut p = HandParams::from_parts(&shape, &HandPose::default());
        p.0[2] = 500.0;
        let good = HandModel::default().fkine(&p);
        let mut nan = good;
        nan[7].y = f64::NAN;
        assert_eq!(
            r.render(&nan, &shape).unwrap_err(),
            SynthError::NonFiniteJoint { joint: 7 }
        );
        let flat = [Vector3::new(0.0, 0.0, 500.0); 21];
        assert!(matches!(
            r.render(&flat, &shape),
            Err(SynthError::DegenerateHand(_))
        ));
        assert!(r.render(&good, &HandShape::default()).is_err());
        // A hand behind the camera renders nothing, without error.
        let behind = good.map(|j| Vector3::new(j.x, j.y, -j.z));
        let img = r.render(&behind, &shape).unwrap();
        assert!(img.depth_mm().iter().all(|&d| d == 0.0));
        assert!(img.roi().is_empty());
        // Straddling the near plane is clipped.
        let close = good.map(|j| Vector3::new(j.x, j.y, j.z - 470.0));
        assert!(r.render(&close, &shape).is_ok());
    }

    #[test]
    fn invalid_intrinsics_are_rejected() {
        let mut k = Intrinsics::NYU;
        k.width = 0;
        assert!(matches!(
            Renderer::new(k, RenderOptions::default()),
            Err(SynthError::InvalidIntrinsics { .. })
        ));
        let mut k = Intrinsics::NYU;
        k.fx = f64::NAN;
        assert!(DepthImage::new(k).is_err());
    }
}
