//! A depth-sensor noise model and an optional background (a wall and a body), both
//! deterministic from the caller's RNG.
//!
//! [`SensorNoise::apply`] reads a clean [`DepthImage`] and writes a `u16` [`DepthFrame`]
//! (1 mm unit) with, per pixel:
//!
//! 1. **Depth noise**: `z + σ(z)·N(0, 1)` with `σ(z) = σ₅₀₀·(z / 500 mm)^p`, by default
//!    σ₅₀₀ = 1.5 mm and p = 2 (the quadratic growth of structured-light and stereo sensors:
//!    0.4 mm at 250 mm, 4.9 mm at 900 mm), then rounded to 1 mm. The normal draws come from
//!    a table of 4096 normal quantiles indexed by random bits (see `normal_table`), which
//!    is exact to far below the 1 mm unit and costs one load per pixel.
//! 2. **Edge dropout**: a pixel whose 4-neighbourhood holds a depth jump larger than
//!    [`NoiseOptions::edge_threshold_mm`] (an empty neighbour counts as a jump) is dropped
//!    (set to 0) with probability [`NoiseOptions::edge_dropout_prob`], as sensors lose the
//!    pixels along silhouettes.
//! 3. **Holes**: a Poisson number (mean [`NoiseOptions::holes_per_frame`]) of small discs of
//!    radius [`NoiseOptions::hole_radius_px`] centred on measured pixels are dropped.
//! 4. **Range**: depths outside `min_range_mm..=max_range_mm` after the noise become 0.
//!
//! Edge tests read the clean image, so a dropped pixel never makes its neighbour an edge.
//! Only the clean image's ROI is visited: without a background the cost is that of the hand's
//! pixels. On x86-64 CPUs with AVX2 (detected at run time) the pixel pass and the background's
//! composite run compiled for AVX2: the same operations (no fused multiply-add), the same
//! frame. A frame of which only a part is read can be computed there only (the deferred
//! frames of [`crate::Synthesizer::synth_frame_deferred`]).
//!
//! A [`Background`] is geometry, not noise, but belongs to the sensor's view of the scene: a
//! [`Wall`] (a plane, possibly tilted, some distance behind the hand) and a [`Body`] (an
//! ellipsoid torso behind the forearm's far end). [`Background::sample`] places them from
//! [`BackgroundOptions`]; [`Background::composite`] draws them into a clean image before the
//! noise is applied (so the noise and the edge dropout see them).

use crate::error::{Result, SynthError};
use crate::render::{prepare_frame, quantize_kept_mm, sphere_bounds, DepthImage};
use crate::rng::SynthRng;
use kinehand_depth::{DepthFrame, Intrinsics};
use kinehand_hand::fkine::Joints;
use kinehand_hand::joints::Joint;
use nalgebra::{Matrix3, Rotation3, Vector3};
use rand::{Rng, RngCore};
use rand_distr::{Distribution, Poisson};
use std::ops::Range;
use std::sync::OnceLock;

/// Options of the noise model.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NoiseOptions {
    /// Standard deviation of the depth noise at 500 mm, mm.
    pub sigma_at_500_mm: f64,
    /// Growth exponent p of σ(z) = σ₅₀₀·(z/500)^p (2: quadratic).
    pub sigma_exponent: f64,
    /// A depth jump above this between 4-neighbours makes both pixels edge pixels, mm.
    pub edge_threshold_mm: f64,
    /// Probability that an edge pixel is dropped.
    pub edge_dropout_prob: f64,
    /// Mean number of random holes per frame (Poisson).
    pub holes_per_frame: f64,
    /// Hole radius range, pixels (uniform).
    pub hole_radius_px: (f64, f64),
    /// Nearest depth the sensor measures, mm.
    pub min_range_mm: f64,
    /// Farthest depth the sensor measures, mm.
    pub max_range_mm: f64,
    /// Background to draw behind the hand; `None`: the hand alone on 0.
    pub background: Option<BackgroundOptions>,
}

impl Default for NoiseOptions {
    fn default() -> Self {
        NoiseOptions {
            sigma_at_500_mm: 1.5,
            sigma_exponent: 2.0,
            edge_threshold_mm: 20.0,
            edge_dropout_prob: 0.5,
            holes_per_frame: 4.0,
            hole_radius_px: (1.0, 3.0),
            min_range_mm: 100.0,
            max_range_mm: 5000.0,
            background: None,
        }
    }
}

impl NoiseOptions {
    /// No noise at all (only rounding and the range limits): the clean frame.
    pub fn none() -> Self {
        NoiseOptions {
            sigma_at_500_mm: 0.0,
            edge_dropout_prob: 0.0,
            holes_per_frame: 0.0,
            min_range_mm: 0.0,
            max_range_mm: 65535.0,
            ..Self::default()
        }
    }

    pub fn validate(&self) -> Result<()> {
        let bad = |name, reason| Err(SynthError::InvalidOption { name, reason });
        if !(self.sigma_at_500_mm.is_finite() && self.sigma_at_500_mm >= 0.0) {
            return bad("sigma_at_500_mm", "must be finite and >= 0");
        }
        if !self.sigma_exponent.is_finite() {
            return bad("sigma_exponent", "must be finite");
        }
        if self.edge_threshold_mm.is_nan() || self.edge_threshold_mm < 0.0 {
            return bad("edge_threshold_mm", "must be >= 0");
        }
        if !(0.0..=1.0).contains(&self.edge_dropout_prob) {
            return bad("edge_dropout_prob", "must be in [0, 1]");
        }
        if !(self.holes_per_frame.is_finite() && self.holes_per_frame >= 0.0) {
            return bad("holes_per_frame", "must be finite and >= 0");
        }
        let (r0, r1) = self.hole_radius_px;
        if !(r0 >= 0.0 && r1 >= r0 && r1 < 1000.0) {
            return bad("hole_radius_px", "must be 0 <= min <= max < 1000");
        }
        if !(self.min_range_mm >= 0.0 && self.max_range_mm >= self.min_range_mm) {
            return bad("min_range_mm/max_range_mm", "must be 0 <= min <= max");
        }
        if let Some(b) = &self.background {
            b.validate()?;
        }
        Ok(())
    }

    /// σ(z) of the depth noise, mm.
    pub fn sigma_mm(&self, z_mm: f64) -> f64 {
        self.sigma_at_500_mm * (z_mm / 500.0).powf(self.sigma_exponent)
    }
}

/// The sensor noise model.
#[derive(Debug, Clone, PartialEq)]
pub struct SensorNoise {
    options: NoiseOptions,
}

impl SensorNoise {
    pub fn new(options: NoiseOptions) -> Result<Self> {
        options.validate()?;
        Ok(SensorNoise { options })
    }

    pub fn options(&self) -> &NoiseOptions {
        &self.options
    }

    /// Corrupt `clean` and write the result into `out` (resized to the image's intrinsics,
    /// depth unit 1 mm). Deterministic for a given RNG state; takes one `u64` from `rng`
    /// to seed the per-pixel stream, then a few draws for the holes.
    pub fn apply<R: Rng + ?Sized>(&self, clean: &DepthImage, rng: &mut R, out: &mut DepthFrame) {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU has AVX2, checked just above.
            unsafe { self.apply_avx2(clean, rng, out) };
            return;
        }
        self.apply_pixels(clean, rng, out);
    }

    /// [`Self::apply_pixels`] compiled for AVX2: the same operations on wider registers (no
    /// fused multiply-add), so the same frame.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn apply_avx2<R: Rng + ?Sized>(
        &self,
        clean: &DepthImage,
        rng: &mut R,
        out: &mut DepthFrame,
    ) {
        self.apply_pixels(clean, rng, out);
    }

    #[inline(always)]
    fn apply_pixels<R: Rng + ?Sized>(&self, clean: &DepthImage, rng: &mut R, out: &mut DepthFrame) {
        let o = &self.options;
        prepare_frame(clean.intrinsics(), out);
        let roi = clean.roi();
        let mut pixel_rng = SynthRng::seed_from_u64(rng.next_u64());
        if roi.is_empty() {
            return;
        }
        let (w, h) = (clean.width(), clean.height());
        let src = clean.depth_mm();
        let table: &[f32; 1 << NORMAL_TABLE_BITS] = normal_table()
            .try_into()
            .expect("the table has 2^bits entries");
        let params = PixelNoise::new(o);
        let mut rnd = [0u32; CHUNK];
        let mut nrm = [0f32; CHUNK];
        let (mut lbuf, mut rbuf) = ([0f32; CHUNK], [0f32; CHUNK]);
        for v in roi.v0..roi.v1 {
            let row = &src[v * w..(v + 1) * w];
            // Outside the image a neighbour counts as equal (no edge).
            let up = if v > 0 { &src[(v - 1) * w..v * w] } else { row };
            let down = if v + 1 < h {
                &src[(v + 1) * w..(v + 2) * w]
            } else {
                row
            };
            let dst = &mut out.pixels[v * w..(v + 1) * w];
            let (u0, u1) = clean.row_span(v);
            let mut u = u0;
            while u < u1 {
                let n = (u1 - u).min(CHUNK);
                // 32 random bits per pixel of the chunk, measured or not.
                for pair in rnd[..n.div_ceil(2) * 2].chunks_exact_mut(2) {
                    let r = pixel_rng.next_u64();
                    pair[0] = r as u32;
                    pair[1] = (r >> 32) as u32;
                }
                for (g, &r) in nrm[..n].iter_mut().zip(&rnd[..n]) {
                    *g = table[(r >> (32 - NORMAL_TABLE_BITS)) as usize];
                }
                let c = &row[u..u + n];
                let l = neighbours(row, u, n, -1, &mut lbuf);
                let r = neighbours(row, u, n, 1, &mut rbuf);
                params.run(
                    &mut dst[u..u + n],
                    c,
                    [l, r, &up[u..u + n], &down[u..u + n]],
                    &rnd[..n],
                    &nrm[..n],
                );
                u += n;
            }
        }
        if o.holes_per_frame > 0.0 {
            let count = Poisson::new(o.holes_per_frame)
                .map(|p| p.sample(rng))
                .unwrap_or(0.0) as usize;
            for _ in 0..count {
                let radius = if o.hole_radius_px.1 > o.hole_radius_px.0 {
                    rng.random_range(o.hole_radius_px.0..o.hole_radius_px.1)
                } else {
                    o.hole_radius_px.0
                };
                // A centre on a measured pixel (a few tries; holes in empty space are moot).
                for _ in 0..16 {
                    let u = rng.random_range(roi.u0..roi.u1);
                    let v = rng.random_range(roi.v0..roi.v1);
                    if out.pixels[v * w + u] != 0 {
                        punch_hole(&mut out.pixels, w, h, u, v, radius);
                        break;
                    }
                }
            }
        }
    }
}

/// Bits of the index into the table of normal quantiles.
pub(crate) const NORMAL_TABLE_BITS: u32 = 12;

/// Standard normal quantiles Φ⁻¹((i + ½)/2¹²), i = 0..2¹², rescaled to unit variance: a
/// uniform index into it is a standard normal draw discretized to 4096 levels (spacing
/// 6e-4 σ at the centre, tails to ±3.5 σ), far finer than the 1 mm depth unit, and one
/// load from a 16 KB table per pixel.
pub(crate) fn normal_table() -> &'static [f32] {
    static TABLE: OnceLock<Vec<f32>> = OnceLock::new();
    TABLE.get_or_init(|| {
        let n = 1usize << NORMAL_TABLE_BITS;
        let q: Vec<f64> = (0..n)
            .map(|i| inverse_normal_cdf((i as f64 + 0.5) / n as f64))
            .collect();
        let var = q.iter().map(|x| x * x).sum::<f64>() / n as f64;
        let s = 1.0 / var.sqrt();
        q.iter().map(|x| (x * s) as f32).collect()
    })
}

/// Φ⁻¹(p) for p in (0, 1): P. J. Acklam's rational approximation (relative error < 1.2e-9).
#[allow(clippy::excessive_precision)] // Acklam's coefficients, as published
pub fn inverse_normal_cdf(p: f64) -> f64 {
    const A: [f64; 6] = [
        -3.969_683_028_665_376e1,
        2.209_460_984_245_205e2,
        -2.759_285_104_469_687e2,
        1.383_577_518_672_690e2,
        -3.066_479_806_614_716e1,
        2.506_628_277_459_239,
    ];
    const B: [f64; 5] = [
        -5.447_609_879_822_406e1,
        1.615_858_368_580_409e2,
        -1.556_989_798_598_866e2,
        6.680_131_188_771_972e1,
        -1.328_068_155_288_572e1,
    ];
    const C: [f64; 6] = [
        -7.784_894_002_430_293e-3,
        -3.223_964_580_411_365e-1,
        -2.400_758_277_161_838,
        -2.549_732_539_343_734,
        4.374_664_141_464_968,
        2.938_163_982_698_783,
    ];
    const D: [f64; 4] = [
        7.784_695_709_041_462e-3,
        3.224_671_290_700_398e-1,
        2.445_134_137_142_996,
        3.754_408_661_907_416,
    ];
    const P_LOW: f64 = 0.02425;
    let tail = |q: f64| {
        (((((C[0] * q + C[1]) * q + C[2]) * q + C[3]) * q + C[4]) * q + C[5])
            / ((((D[0] * q + D[1]) * q + D[2]) * q + D[3]) * q + 1.0)
    };
    if p < P_LOW {
        tail((-2.0 * p.ln()).sqrt())
    } else if p <= 1.0 - P_LOW {
        let q = p - 0.5;
        let r = q * q;
        (((((A[0] * r + A[1]) * r + A[2]) * r + A[3]) * r + A[4]) * r + A[5]) * q
            / (((((B[0] * r + B[1]) * r + B[2]) * r + B[3]) * r + B[4]) * r + 1.0)
    } else {
        -tail((-2.0 * (1.0 - p).ln()).sqrt())
    }
}

/// Pixels per chunk of the noise pass (random bits and normals are drawn per chunk).
pub(crate) const CHUNK: usize = 64;

/// The columns `u..u + n` of `row` shifted by `du` (±1); at the image's edges the pixel
/// itself stands in for the missing neighbour (so a border pixel has no edge toward the
/// outside), built in `buf`.
pub(crate) fn neighbours<'a>(
    row: &'a [f32],
    u: usize,
    n: usize,
    du: isize,
    buf: &'a mut [f32; CHUNK],
) -> &'a [f32] {
    let w = row.len();
    if (du < 0 && u == 0) || (du > 0 && u + n == w) {
        for (i, b) in buf[..n].iter_mut().enumerate() {
            let j = (u + i) as isize + du;
            *b = if j < 0 || j >= w as isize {
                row[u + i]
            } else {
                row[j as usize]
            };
        }
        &buf[..n]
    } else {
        let start = (u as isize + du) as usize;
        &row[start..start + n]
    }
}

/// The per-pixel constants of [`SensorNoise::apply`].
#[derive(Debug, Clone)]
pub(crate) struct PixelNoise {
    thr: f32,
    drop_below: u32,
    k2: f32,
    zlo: f32,
    zhi: f32,
    /// Options for σ(z) when the exponent is not 2.
    general_sigma: Option<NoiseOptions>,
}

impl PixelNoise {
    pub(crate) fn new(o: &NoiseOptions) -> Self {
        let thr = o.edge_threshold_mm as f32;
        // Dropout when 16 random bits fall below the threshold (probability in 1/65536).
        let drop_below = (o.edge_dropout_prob * 65536.0).round() as u32;
        let quadratic = o.sigma_exponent == 2.0;
        let k2 = (o.sigma_at_500_mm / (500.0 * 500.0)) as f32;
        let (zlo, zhi) = (o.min_range_mm as f32, o.max_range_mm as f32);
        PixelNoise {
            thr,
            drop_below,
            k2,
            zlo,
            zhi,
            general_sigma: if quadratic { None } else { Some(*o) },
        }
    }

    /// One chunk: `c` the clean depths, `nb` the left, right, upper and lower neighbours,
    /// `rnd` 32 random bits per pixel (the low 16 decide an edge dropout), `nrm` the normal
    /// draws. Branch-free; σ(z) is quadratic unless the options say otherwise.
    #[inline(always)]
    pub(crate) fn run(
        &self,
        dst: &mut [u16],
        c: &[f32],
        nb: [&[f32]; 4],
        rnd: &[u32],
        nrm: &[f32],
    ) {
        match &self.general_sigma {
            None => self.run_with(dst, c, nb, rnd, nrm, |z| self.k2 * z * z),
            Some(o) => self.run_with(dst, c, nb, rnd, nrm, |z| o.sigma_mm(f64::from(z)) as f32),
        }
    }

    #[inline(always)]
    fn run_with<S: Fn(f32) -> f32>(
        &self,
        dst: &mut [u16],
        c: &[f32],
        nb: [&[f32]; 4],
        rnd: &[u32],
        nrm: &[f32],
        sigma_of: S,
    ) {
        let n = c.len();
        let [l, r, up, dn] = nb;
        let (l, r, up, dn, rnd, nrm, dst) = (
            &l[..n],
            &r[..n],
            &up[..n],
            &dn[..n],
            &rnd[..n],
            &nrm[..n],
            &mut dst[..n],
        );
        let thr = self.thr;
        for i in 0..n {
            let z = c[i];
            let jump = |q: f32| (q == 0.0) | ((q - z).abs() > thr);
            let edge = jump(l[i]) | jump(r[i]) | jump(up[i]) | jump(dn[i]);
            let dropped = edge & ((rnd[i] & 0xffff) < self.drop_below);
            let zn = z + sigma_of(z) * nrm[i];
            let keep = (z > 0.0) & !dropped & (zn >= self.zlo) & (zn <= self.zhi);
            // A kept depth lies in zlo..=zhi with zlo ≥ 0: quantize_mm(zn) there.
            let q = quantize_kept_mm(zn);
            dst[i] = if keep { q } else { 0 };
        }
    }
}

fn punch_hole(pixels: &mut [u16], w: usize, h: usize, u: usize, v: usize, radius: f64) {
    let r = radius.ceil() as isize;
    let r2 = radius * radius;
    for dv in -r..=r {
        for du in -r..=r {
            if (du * du + dv * dv) as f64 > r2 {
                continue;
            }
            let (uu, vv) = (u as isize + du, v as isize + dv);
            if uu >= 0 && vv >= 0 && (uu as usize) < w && (vv as usize) < h {
                pixels[vv as usize * w + uu as usize] = 0;
            }
        }
    }
}

/// How [`Background::sample`] places a background.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BackgroundOptions {
    /// Draw a wall.
    pub wall: bool,
    /// Distance of the wall behind the farthest point of the hand, forearm or body, mm
    /// (uniform in the range).
    pub wall_gap_mm: (f64, f64),
    /// Largest tilt of the wall's normal away from the optical axis.
    pub wall_max_tilt_rad: f64,
    /// Draw a body (torso ellipsoid) behind the forearm's far end, when the forearm points
    /// away from the camera.
    pub body: bool,
    /// Semi-axes of the torso: half width, half height, half depth, mm.
    pub body_radii_mm: [f64; 3],
    /// Distance of the torso's front behind the elbow or hand, mm (uniform).
    pub body_gap_mm: (f64, f64),
}

impl Default for BackgroundOptions {
    fn default() -> Self {
        BackgroundOptions {
            wall: true,
            wall_gap_mm: (150.0, 900.0),
            wall_max_tilt_rad: 25f64.to_radians(),
            body: true,
            body_radii_mm: [170.0, 260.0, 110.0],
            body_gap_mm: (50.0, 250.0),
        }
    }
}

impl BackgroundOptions {
    pub fn validate(&self) -> Result<()> {
        let bad = |name, reason| Err(SynthError::InvalidOption { name, reason });
        let range_ok = |r: (f64, f64)| r.0.is_finite() && r.1.is_finite() && r.0 <= r.1;
        if !range_ok(self.wall_gap_mm) || self.wall_gap_mm.0 < 0.0 {
            return bad("wall_gap_mm", "must be 0 <= min <= max");
        }
        if !(self.wall_max_tilt_rad >= 0.0 && self.wall_max_tilt_rad < 1.4) {
            return bad("wall_max_tilt_rad", "must be in [0, 1.4)");
        }
        if !self.body_radii_mm.iter().all(|r| r.is_finite() && *r > 0.0) {
            return bad("body_radii_mm", "must be finite and > 0");
        }
        if !range_ok(self.body_gap_mm) || self.body_gap_mm.0 < 0.0 {
            return bad("body_gap_mm", "must be 0 <= min <= max");
        }
        Ok(())
    }
}

/// A plane `normal · p = offset_mm` (camera mm), seen from the camera's side.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Wall {
    pub normal: Vector3<f64>,
    pub offset_mm: f64,
}

impl Wall {
    /// The plane z = `depth_mm`.
    pub fn fronto_parallel(depth_mm: f64) -> Self {
        Wall {
            normal: Vector3::z(),
            offset_mm: depth_mm,
        }
    }

    /// Depth where the ray (x, y, 1) meets the wall; ∞ if it does not (in front).
    #[inline]
    pub fn depth(&self, x: f64, y: f64) -> f64 {
        let e = self.normal.x * x + self.normal.y * y + self.normal.z;
        let t = self.offset_mm / e;
        if e.abs() > 1e-12 && t > 0.0 {
            t
        } else {
            f64::INFINITY
        }
    }
}

/// An ellipsoid: centre, semi-axes along the columns of `axes` (a rotation), mm.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Body {
    pub center: Vector3<f64>,
    pub radii_mm: [f64; 3],
    pub axes: Rotation3<f64>,
}

impl Body {
    /// The map into the unit-sphere frame: `M = S⁻¹·Rᵀ`, and `M·(−centre)`.
    fn unit_frame(&self) -> (Matrix3<f64>, Vector3<f64>) {
        let s_inv = Matrix3::from_diagonal(&Vector3::new(
            1.0 / self.radii_mm[0],
            1.0 / self.radii_mm[1],
            1.0 / self.radii_mm[2],
        ));
        let m = s_inv * self.axes.inverse().into_inner();
        (m, m * (-self.center))
    }

    /// Depth where the ray (x, y, 1) enters the ellipsoid; ∞ on a miss.
    pub fn depth(&self, x: f64, y: f64) -> f64 {
        let (m, o) = self.unit_frame();
        ellipsoid_depth(&m, &o, x, y)
    }
}

#[inline]
fn ellipsoid_depth(m: &Matrix3<f64>, o: &Vector3<f64>, x: f64, y: f64) -> f64 {
    let d = m * Vector3::new(x, y, 1.0);
    let a = d.norm_squared();
    let b = o.dot(&d);
    let c = o.norm_squared() - 1.0;
    let h = b * b - a * c;
    if h < 0.0 {
        return f64::INFINITY;
    }
    let t = (-b - h.sqrt()) / a;
    if t > 0.0 {
        t
    } else {
        f64::INFINITY
    }
}

/// The scene behind the hand.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Background {
    pub wall: Option<Wall>,
    pub body: Option<Body>,
}

impl Background {
    pub fn is_empty(&self) -> bool {
        self.wall.is_none() && self.body.is_none()
    }

    /// Place a background for a hand: the torso (if asked for, and the forearm points away
    /// from the camera) behind the forearm's far end, the wall behind everything.
    pub fn sample<R: Rng + ?Sized>(
        options: &BackgroundOptions,
        joints: &Joints,
        forearm_end: Option<Vector3<f64>>,
        rng: &mut R,
    ) -> Background {
        let mut far = joints.iter().map(|j| j.z).fold(f64::NEG_INFINITY, f64::max);
        let centre = joints.iter().fold(Vector3::zeros(), |a, j| a + j) / joints.len() as f64;
        let wrist = joints[Joint::W.index()];
        let mut bg = Background::default();
        if let Some(end) = forearm_end {
            far = far.max(end.z);
            if options.body && end.z > wrist.z {
                let [rx, ry, rz] = options.body_radii_mm;
                let gap = uniform(rng, options.body_gap_mm);
                let yaw = rng.random_range(-0.35..0.35);
                let z = end.z.max(far) + rz + gap;
                let body = Body {
                    center: Vector3::new(end.x, end.y + 0.3 * ry, z),
                    radii_mm: [rx, ry, rz],
                    axes: Rotation3::from_axis_angle(&Vector3::y_axis(), yaw),
                };
                far = far.max(z + rz);
                bg.body = Some(body);
            }
        }
        if options.wall {
            bg.wall = Some(sample_wall(options, rng, &centre, far));
        }
        bg
    }

    /// [`Background::sample`] for several hands in one frame (`(joints, forearm_end)` per
    /// hand): the wall behind the farthest point of any hand or forearm, centred on all the
    /// joints; the torso (if asked for) behind the far ends of the forearms that point away
    /// from the camera, centred between them, as one body carries both arms. For one hand
    /// the same draws and the same background as [`Background::sample`].
    pub fn sample_hands<'a, R, I>(options: &BackgroundOptions, hands: I, rng: &mut R) -> Background
    where
        R: Rng + ?Sized,
        I: IntoIterator<Item = (&'a Joints, Option<Vector3<f64>>)>,
        I::IntoIter: Clone,
    {
        let hands = hands.into_iter();
        let mut far = f64::NEG_INFINITY;
        let mut sum = Vector3::zeros();
        let mut count = 0usize;
        // Ends of the forearms pointing away: their sum, count and farthest depth.
        let (mut ends, mut n_ends) = (Vector3::zeros(), 0usize);
        for (joints, forearm_end) in hands.clone() {
            far = joints.iter().map(|j| j.z).fold(far, f64::max);
            sum = joints.iter().fold(sum, |a, j| a + j);
            count += joints.len();
            if let Some(end) = forearm_end {
                far = far.max(end.z);
                if end.z > joints[Joint::W.index()].z {
                    ends += end;
                    n_ends += 1;
                }
            }
        }
        let centre = sum / count.max(1) as f64;
        let mut bg = Background::default();
        if options.body && n_ends > 0 {
            let end = ends / n_ends as f64;
            let [rx, ry, rz] = options.body_radii_mm;
            let gap = uniform(rng, options.body_gap_mm);
            let yaw = rng.random_range(-0.35..0.35);
            // `far` already holds every forearm end.
            let z = far + rz + gap;
            bg.body = Some(Body {
                center: Vector3::new(end.x, end.y + 0.3 * ry, z),
                radii_mm: [rx, ry, rz],
                axes: Rotation3::from_axis_angle(&Vector3::y_axis(), yaw),
            });
            far = far.max(z + rz);
        }
        if options.wall {
            bg.wall = Some(sample_wall(options, rng, &centre, far));
        }
        bg
    }

    /// Depth where the ray (x, y, 1) meets the background; ∞ on a miss.
    pub fn depth(&self, x: f64, y: f64) -> f64 {
        let w = self.wall.map_or(f64::INFINITY, |w| w.depth(x, y));
        let b = self.body.map_or(f64::INFINITY, |b| b.depth(x, y));
        w.min(b)
    }

    /// Draw the background into a clean image (nearer depth wins per pixel).
    pub fn composite(&self, image: &mut DepthImage) {
        if self.is_empty() {
            return;
        }
        let raster = BackgroundRaster::new(self, image.intrinsics());
        image.composite_rows(|v, y, xs, buf| raster.fill(v, y, xs, 0..xs.len(), buf));
    }
}

/// A background's per-image constants: the wall, and the body's unit frame with the screen
/// box of its bounding sphere (the body is drawn only there). [`Background::composite`] and
/// the deferred frames ([`crate::deferred`]) draw every pixel with [`BackgroundRaster::fill`].
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct BackgroundRaster {
    wall: Option<Wall>,
    body: Option<BodyRaster>,
}

/// A body's M, M·(−centre), and the columns and the rows of its screen box.
type BodyRaster = (Matrix3<f64>, Vector3<f64>, (usize, usize), (usize, usize));

impl BackgroundRaster {
    pub(crate) fn new(bg: &Background, k: &Intrinsics) -> Self {
        let (w, h) = (k.width as usize, k.height as usize);
        // The body only over the screen box of its bounding sphere.
        let body = bg.body.map(|b| {
            let r = b.radii_mm.iter().copied().fold(0.0, f64::max);
            let (u0, u1, v0, v1) = if b.center.z > r + 1.0 {
                sphere_bounds(k, &b.center, r)
            } else {
                (0.0, w as f64, 0.0, h as f64)
            };
            let clamp = |x: f64, n: usize| x.clamp(0.0, n as f64) as usize;
            let cols = (clamp(u0.floor() - 1.0, w), clamp(u1.ceil() + 2.0, w));
            let rows = (clamp(v0.floor() - 1.0, h), clamp(v1.ceil() + 2.0, h));
            let (m, o) = b.unit_frame();
            (m, o, cols, rows)
        });
        BackgroundRaster {
            wall: bg.wall,
            body,
        }
    }

    /// The scene's depth at columns `cols` of row `v` (ray `(xs[u], y, 1)`) into `buf[cols]`
    /// (pre-filled with ∞; ∞ where nothing is hit).
    #[inline(always)]
    pub(crate) fn fill(&self, v: usize, y: f64, xs: &[f32], cols: Range<usize>, buf: &mut [f32]) {
        if let Some(wl) = &self.wall {
            let e0 = wl.normal.x as f32;
            let e1 = (wl.normal.y * y + wl.normal.z) as f32;
            let off = wl.offset_mm as f32;
            for (b, &x) in buf[cols.clone()].iter_mut().zip(&xs[cols.clone()]) {
                let e = e0 * x + e1;
                let t = off / e;
                *b = if (e > 1e-12) & (t > 0.0) {
                    t
                } else {
                    f32::INFINITY
                };
            }
        }
        if let Some((m, o, bc, br)) = &self.body {
            if v >= br.0 && v < br.1 {
                for u in bc.0.max(cols.start)..bc.1.min(cols.end) {
                    let z = ellipsoid_depth(m, o, f64::from(xs[u]), y) as f32;
                    if z < buf[u] {
                        buf[u] = z;
                    }
                }
            }
        }
    }
}

/// A draw from `r` (its low end when empty).
fn uniform<R: Rng + ?Sized>(rng: &mut R, r: (f64, f64)) -> f64 {
    if r.1 > r.0 {
        rng.random_range(r.0..r.1)
    } else {
        r.0
    }
}

/// A wall `wall_gap_mm` behind `far_mm`, facing the camera within `wall_max_tilt_rad`, through
/// the point behind `centre` (the draws both `Background` samplers share, in their order).
fn sample_wall<R: Rng + ?Sized>(
    options: &BackgroundOptions,
    rng: &mut R,
    centre: &Vector3<f64>,
    far_mm: f64,
) -> Wall {
    let gap = uniform(rng, options.wall_gap_mm);
    let tilt = if options.wall_max_tilt_rad > 0.0 {
        rng.random_range(0.0..options.wall_max_tilt_rad)
    } else {
        0.0
    };
    let az: f64 = rng.random_range(-std::f64::consts::PI..std::f64::consts::PI);
    let normal = Vector3::new(tilt.sin() * az.cos(), tilt.sin() * az.sin(), tilt.cos());
    let anchor = Vector3::new(centre.x, centre.y, far_mm + gap);
    Wall {
        normal,
        offset_mm: normal.dot(&anchor),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn body_depth_on_its_axis_is_its_front() {
        let b = Body {
            center: Vector3::new(0.0, 0.0, 1000.0),
            radii_mm: [100.0, 200.0, 50.0],
            axes: Rotation3::identity(),
        };
        assert!((b.depth(0.0, 0.0) - 950.0).abs() < 1e-9);
        assert!(b.depth(0.2, 0.0).is_infinite());
    }

    #[test]
    fn tilted_wall_depth_follows_the_plane() {
        let n = Vector3::new(0.3, 0.0, 1.0).normalize();
        let w = Wall {
            normal: n,
            offset_mm: n.dot(&Vector3::new(0.0, 0.0, 800.0)),
        };
        let z = w.depth(0.1, -0.05);
        let p = Vector3::new(0.1 * z, -0.05 * z, z);
        assert!((n.dot(&p) - w.offset_mm).abs() < 1e-9);
    }

    #[test]
    fn the_normal_table_is_standard_normal() {
        let t = normal_table();
        let n = t.len() as f64;
        let mean = t.iter().map(|&x| f64::from(x)).sum::<f64>() / n;
        let var = t.iter().map(|&x| f64::from(x).powi(2)).sum::<f64>() / n;
        let kurt = t.iter().map(|&x| f64::from(x).powi(4)).sum::<f64>() / n;
        assert!(
            mean.abs() < 1e-6 && (var - 1.0).abs() < 1e-5,
            "{mean} {var}"
        );
        assert!((kurt - 3.0).abs() < 0.05, "kurtosis {kurt}");
        assert!((inverse_normal_cdf(0.975) - 1.959_964).abs() < 1e-6);
        assert!((inverse_normal_cdf(0.001) + 3.090_232).abs() < 1e-5);
    }

    #[test]
    fn one_hand_of_sample_hands_is_sample() {
        use crate::sampler::{FrameSampler, SamplerConfig};
        let sampler =
            FrameSampler::new(SamplerConfig::new(kinehand_depth::Intrinsics::NYU)).unwrap();
        let o = BackgroundOptions::default();
        let mut bodies = 0;
        for i in 0..40 {
            let h = sampler.sample(3, i % 5, 8, u64::from(i));
            let j = sampler.model().fkine(&h.params);
            let w = j[Joint::W.index()];
            // Forearm ends both away from and toward the camera.
            let end = Some(w + Vector3::new(30.0, -20.0, if i % 3 == 0 { -80.0 } else { 150.0 }));
            for e in [end, None] {
                let a = Background::sample(&o, &j, e, &mut SynthRng::seed_from_u64(i.into()));
                let b =
                    Background::sample_hands(&o, [(&j, e)], &mut SynthRng::seed_from_u64(i.into()));
                assert_eq!(a, b, "hand {i}");
                bodies += usize::from(a.body.is_some());
            }
        }
        assert!(bodies > 10);
    }

    #[test]
    fn invalid_options_are_rejected() {
        let o = NoiseOptions {
            edge_dropout_prob: 1.5,
            ..NoiseOptions::default()
        };
        assert!(SensorNoise::new(o).is_err());
        let o = NoiseOptions {
            background: Some(BackgroundOptions {
                body_radii_mm: [0.0, 1.0, 1.0],
                ..BackgroundOptions::default()
            }),
            ..NoiseOptions::default()
        };
        assert!(o.validate().is_err());
        assert!(NoiseOptions::default().validate().is_ok());
    }
}
