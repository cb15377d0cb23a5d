//! The paper's pre-processing (Sec. III-A, SPEC §4): R_CAM from the hand centre (COM), a fixed
//! cube around the COM, an orthographic re-projection to 176×176, a 3×3 median filter and
//! depths normalized to [−1, 1] with background +1 — and the exact inverse of every step.
//!
//! R_CAM: α_y = atan2(COM_x, COM_z), C̃OM = R_y(−α_y)·COM, α_x = atan2(C̃OM_y, C̃OM_z), applied
//! in that order (R_CAM = R_x(α_x)·R_y(−α_y)), so R_CAM·COM = (0, 0, |COM|): the COM lies on
//! the optical axis. The cube frame is R_CAM·(p − COM): x right, y down, z away from the camera,
//! mm, COM at the origin. Grid pixel (i, j) covers cube x ∈ [−e/2 + i·e/N, −e/2 + (i+1)·e/N),
//! likewise y with j (e the cube edge, N the grid size); its value is z/(e/2) ∈ [−1, 1].

use crate::depth::DepthFrame;
use nalgebra::{Rotation3, Vector3};
use thiserror::Error;

#[derive(Debug, Error, PartialEq)]
#[non_exhaustive]
pub enum PreprocessError {
    #[error("the hand centre {com_mm:?} is not finite or not in front of the camera")]
    BadCentre { com_mm: [f64; 3] },
    #[error("frame buffer holds {got} pixels, {width}×{height} needs {expected}")]
    FrameSize {
        width: usize,
        height: usize,
        expected: usize,
        got: usize,
    },
    #[error("the cube around the hand centre holds no depth measurement")]
    EmptyCube,
    #[error("the frame is empty ({width}x{height})")]
    ZeroSize { width: usize, height: usize },
}

pub type Result<T> = std::result::Result<T, PreprocessError>;

/// The cube and grid. 300 mm leaves room for BoxNet's re-centring: a 128-pixel crop (218 mm)
/// anywhere within ±41 mm of the COM stays inside.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CubeConfig {
    pub edge_mm: f64,
    pub size_px: usize,
}

impl Default for CubeConfig {
    fn default() -> Self {
        CubeConfig {
            edge_mm: 300.0,
            size_px: 176,
        }
    }
}

impl CubeConfig {
    /// Millimetres per grid pixel.
    pub fn pixel_mm(&self) -> f64 {
        self.edge_mm / self.size_px as f64
    }

    pub fn half_mm(&self) -> f64 {
        0.5 * self.edge_mm
    }
}

/// R_CAM of a hand centre (eqs. 1–4).
pub fn r_cam(com_mm: &Vector3<f64>) -> Rotation3<f64> {
    let alpha_y = com_mm.x.atan2(com_mm.z);
    let ry = Rotation3::from_axis_angle(&Vector3::y_axis(), -alpha_y);
    let c = ry * com_mm;
    let alpha_x = c.y.atan2(c.z);
    // Standard R_x(α) maps (y, z) to (y cos α − z sin α, …): with α = atan2(y, z) this zeroes
    // y, as eq. 3 intends.
    let rx = Rotation3::from_axis_angle(&Vector3::x_axis(), alpha_x);
    rx * ry
}

/// The geometry of one pre-processed frame: enough to go from the crop back to the camera.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CubeFrame {
    pub com_mm: Vector3<f64>,
    pub r_cam: Rotation3<f64>,
    pub cube: CubeConfig,
}

impl CubeFrame {
    pub fn new(com_mm: Vector3<f64>, cube: CubeConfig) -> Result<Self> {
        if !com_mm.iter().all(|v| v.is_finite()) || com_mm.z <= 0.0 {
            return Err(PreprocessError::BadCentre {
                com_mm: [com_mm.x, com_mm.y, com_mm.z],
            });
        }
        Ok(CubeFrame {
            com_mm,
            r_cam: r_cam(&com_mm),
            cube,
        })
    }

    /// Camera mm → cube frame mm.
    pub fn camera_to_cube(&self, p: &Vector3<f64>) -> Vector3<f64> {
        self.r_cam * (p - self.com_mm)
    }

    /// Cube frame mm → camera mm.
    pub fn cube_to_camera(&self, c: &Vector3<f64>) -> Vector3<f64> {
        self.r_cam.inverse() * c + self.com_mm
    }

    /// Cube frame mm → continuous grid coordinates (x px, y px, normalized depth).
    pub fn cube_to_grid(&self, c: &Vector3<f64>) -> Vector3<f64> {
        let h = self.cube.half_mm();
        let ps = self.cube.pixel_mm();
        Vector3::new((c.x + h) / ps, (c.y + h) / ps, c.z / h)
    }

    /// Continuous grid coordinates → cube frame mm (inverse of [`CubeFrame::cube_to_grid`]).
    pub fn grid_to_cube(&self, g: &Vector3<f64>) -> Vector3<f64> {
        let h = self.cube.half_mm();
        let ps = self.cube.pixel_mm();
        Vector3::new(g.x * ps - h, g.y * ps - h, g.z * h)
    }
}

/// A pre-processed crop: the normalized image and its geometry.
#[derive(Debug, Clone, PartialEq)]
pub struct Crop {
    pub geometry: CubeFrame,
    /// `size_px²` values, row-major, in [−1, 1]; +1 is background.
    pub image: Vec<f32>,
}

impl Crop {
    /// An empty crop for [`Preprocessor::run`] to fill (its geometry is a placeholder until
    /// then: a centre 500 mm ahead).
    pub fn new(cube: CubeConfig) -> Self {
        Crop {
            geometry: CubeFrame {
                com_mm: Vector3::new(0.0, 0.0, 500.0),
                r_cam: Rotation3::identity(),
                cube,
            },
            image: Vec::new(),
        }
    }
}

/// Pre-processing with reusable buffers: nothing is allocated per frame after the first.
#[derive(Debug, Clone, Default)]
pub struct Preprocessor {
    pub cube: CubeConfig,
    zbuf: Vec<f32>,
    median: MedianScratch,
    /// Per window column u: (u − cx)/fx times R_CAM's first column (scratch).
    ray_x: Vec<Vector3<f64>>,
}

impl Preprocessor {
    pub fn new(cube: CubeConfig) -> Self {
        Preprocessor {
            cube,
            zbuf: Vec::new(),
            median: MedianScratch::default(),
            ray_x: Vec::new(),
        }
    }

    /// Pre-process `frame` around `com_mm` into `out` (its buffer is reused).
    pub fn run(&mut self, frame: &DepthFrame, com_mm: &Vector3<f64>, out: &mut Crop) -> Result<()> {
        let (w, h) = (frame.width(), frame.height());
        if w == 0 || h == 0 {
            return Err(PreprocessError::ZeroSize {
                width: w,
                height: h,
            });
        }
        if frame.pixels.len() != w * h {
            return Err(PreprocessError::FrameSize {
                width: w,
                height: h,
                expected: w * h,
                got: frame.pixels.len(),
            });
        }
        let geo = CubeFrame::new(*com_mm, self.cube)?;
        let n = self.cube.size_px;
        let half = self.cube.half_mm();
        let ps = self.cube.pixel_mm();
        self.zbuf.clear();
        self.zbuf.resize(n * n, f32::INFINITY);

        // Only pixels inside the image of the cube: the bounding box of its projected corners
        // (the cube lies in front of the camera, so its image is their convex hull).
        let k = &frame.intrinsics;
        let rt = geo.r_cam.inverse();
        let (mut umin, mut umax, mut vmin, mut vmax) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
        for corner in 0..8 {
            let c = Vector3::new(
                if corner & 1 == 0 { -half } else { half },
                if corner & 2 == 0 { -half } else { half },
                if corner & 4 == 0 { -half } else { half },
            );
            let mut p = rt * c + com_mm;
            p.z = p.z.max(1.0);
            let q = k.xyz_to_uvd(&p);
            umin = umin.min(q.x);
            umax = umax.max(q.x);
            vmin = vmin.min(q.y);
            vmax = vmax.max(q.y);
        }
        let clamp = |x: f64, n: usize| x.clamp(0.0, n as f64 - 1.0) as usize;
        let (u0, u1, v0, v1) = (
            clamp(umin.floor(), w),
            clamp(umax.ceil(), w),
            clamp(vmin.floor(), h),
            clamp(vmax.ceil(), h),
        );
        // Depths that can lie in the cube at all, in raw units: a cheap first test.
        let reach = half * 3f64.sqrt();
        let unit_inv = 1.0 / frame.depth_unit_mm;
        let raw_lo = ((com_mm.z - reach) * unit_inv).floor().max(1.0) as u16;
        let raw_hi = ((com_mm.z + reach) * unit_inv)
            .ceil()
            .min(f64::from(u16::MAX)) as u16;
        let r = geo.r_cam.matrix();
        let unit = frame.depth_unit_mm;
        // The cube point of pixel (u, v) at depth d is r·(d·ray(u, v) − COM) =
        // d·(x_u·r₀ + (y_v·r₁ + r₂)) − r·COM with x_u = (u − cx)/fx, y_v = (v − cy)/fy and r_i
        // the columns of r: per pixel three multiply-adds, no division.
        let (fx_inv, fy_inv, ps_inv) = (1.0 / k.fx, 1.0 / k.fy, 1.0 / ps);
        let (r0, r1, r2) = (
            r.column(0).into_owned(),
            r.column(1).into_owned(),
            r.column(2).into_owned(),
        );
        let r_com = r * com_mm;
        self.ray_x.clear();
        self.ray_x
            .extend((u0..=u1).map(|u| r0 * ((u as f64 - k.cx) * fx_inv)));
        let footprint_per_mm = fx_inv * ps_inv;
        let mut any = false; // A hand close to the camera covers several camera pixels per grid cell even at the
                             // cube's far side: then every `stride`-th pixel in each direction still puts a
                             // sample into every cell, and the rest add nothing the z-buffer needs.
        let cells_px = ps * k.fx.min(k.fy.abs()) / (com_mm.z + half);
        let stride = (cells_px.floor() as usize).max(1);
        let band = raw_hi - raw_lo;
        // One unsigned compare for the depth band (0, no measurement, falls below it).
        let in_band = |raw: u16| raw.wrapping_sub(raw_lo) <= band;
        const BLOCK: usize = 32;
        for v in (v0..=v1).step_by(stride) {
            let row = &frame.pixels[v * w + u0..=v * w + u1];
            let row_dir = r1 * ((v as f64 - k.cy) * fy_inv) + r2;
            for (b, block) in row.chunks(BLOCK).enumerate() {
                // Most of the window is empty or far: test a block at once (vectorized).
                if !block.iter().fold(false, |acc, &raw| acc | in_band(raw)) {
                    continue;
                }
                for (bi, &raw) in block.iter().enumerate() {
                    let du = b * BLOCK + bi;
                    // (`stride` is 1 for all but close hands: skip the division then)
                    if !in_band(raw) || (stride > 1 && du % stride != 0) {
                        continue;
                    }
                    let d = f64::from(raw) * unit;
                    let c = (self.ray_x[du] + row_dir) * d - r_com;
                    // Written as "not inside" so that a NaN point is outside.
                    if !(c.x.abs() < half && c.y.abs() < half && c.z.abs() < half) {
                        continue;
                    }
                    // A camera pixel may cover several grid cells (far or low-resolution sensors):
                    // splat it over its footprint so the crop has no holes.
                    let footprint = d * footprint_per_mm;
                    let gx = (c.x + half) * ps_inv;
                    let gy = (c.y + half) * ps_inv;
                    let z = c.z as f32;
                    if footprint <= 1.0 {
                        // A point a rounding error below `half` may land on `n`.
                        let i = (gx as usize).min(n - 1);
                        let j = (gy as usize).min(n - 1);
                        let cell = &mut self.zbuf[j * n + i];
                        if z < *cell {
                            *cell = z;
                        }
                    } else {
                        let hf = 0.5 * footprint;
                        let (i0, i1) = (
                            (gx - hf).floor().max(0.0) as usize,
                            ((gx + hf).ceil() as usize).min(n),
                        );
                        let (j0, j1) = (
                            (gy - hf).floor().max(0.0) as usize,
                            ((gy + hf).ceil() as usize).min(n),
                        );
                        for j in j0..j1 {
                            for i in i0..i1 {
                                let cell = &mut self.zbuf[j * n + i];
                                if z < *cell {
                                    *cell = z;
                                }
                            }
                        }
                    }
                    any = true;
                }
            }
        }
        if !any {
            return Err(PreprocessError::EmptyCube);
        }
        out.geometry = geo;
        out.image.clear();
        out.image.resize(n * n, 1.0);
        let scale = 1.0 / half as f32;
        median3x3(&self.zbuf, n, &mut out.image, scale, &mut self.median);
        Ok(())
    }
}

/// Scratch of [`median3x3`]: the rows' measured spans and the z-buffer with a border.
#[derive(Debug, Clone, Default)]
struct MedianScratch {
    spans: Vec<(usize, usize)>,
    padded: Vec<f32>,
}

/// Lanes of the median: eight neighbouring cells at once (one AVX2 register of f32).
const LANES: usize = 8;

/// 3×3 median of the z-buffer (empty cells count as background), normalized by `scale`;
/// background and empty cells become +1.
fn median3x3(zbuf: &[f32], n: usize, out: &mut [f32], scale: f32, scratch: &mut MedianScratch) {
    // Each row's measured span: windows outside the spans of their three rows hold no
    // measurement, so their median is background. Most of the crop is, so it needs no work.
    let spans = &mut scratch.spans;
    spans.clear();
    spans.extend(zbuf.chunks_exact(n).map(|row| {
        match (
            row.iter().position(|v| v.is_finite()),
            row.iter().rposition(|v| v.is_finite()),
        ) {
            (Some(lo), Some(hi)) => (lo, hi),
            _ => (usize::MAX, 0),
        }
    }));
    // The z-buffer inside a border of empty cells (and slack for the last lanes): every
    // window reads three plain slices, no bounds tests, whatever the cell.
    let w = n + 2;
    let padded = &mut scratch.padded;
    padded.clear();
    padded.resize(w * w + LANES, f32::INFINITY);
    for (j, row) in zbuf.chunks_exact(n).enumerate() {
        padded[(j + 1) * w + 1..(j + 1) * w + 1 + n].copy_from_slice(row);
    }
    out.fill(1.0);
    for j in 0..n {
        let (mut lo, mut hi) = (usize::MAX, 0);
        for &(a, b) in &spans[j.saturating_sub(1)..=(j + 1).min(n - 1)] {
            lo = lo.min(a);
            hi = hi.max(b);
        }
        if lo > hi {
            continue;
        }
        let end = (hi + 1).min(n - 1);
        let mut i = lo.saturating_sub(1);
        while i <= end {
            // Window (j, i) covers grid rows j-1..=j+1, i.e. padded rows j..=j+2, and padded
            // columns i..=i+2; lane l is cell i + l.
            let mut v = [[0f32; LANES]; 9];
            for r in 0..3 {
                let row = &padded[(j + r) * w + i..(j + r) * w + i + LANES + 2];
                for c in 0..3 {
                    v[3 * r + c].copy_from_slice(&row[c..c + LANES]);
                }
            }
            let mut filled = [0f32; LANES];
            for cell in &v {
                filled = std::array::from_fn(|l| {
                    filled[l] + if cell[l] < f32::INFINITY { 1.0 } else { 0.0 }
                });
            }
            let median = median9_lanes(&mut v);
            let lanes = (end + 1 - i).min(LANES);
            for (l, o) in out[j * n + i..j * n + i + lanes].iter_mut().enumerate() {
                // Fewer than five measured cells: the median is empty, i.e. background.
                if filled[l] >= 5.0 {
                    *o = (median[l] * scale).clamp(-1.0, 1.0);
                }
            }
            i += LANES;
        }
    }
}

type Lanes = [f32; LANES];

/// Median of nine values by a fixed exchange network (Paeth's, 19 exchanges), on eight
/// windows at once: whole-array min / max that compile to vector instructions. The values are
/// finite or +∞, never NaN, so a compare-and-select is an exact min / max.
fn median9_lanes(v: &mut [Lanes; 9]) -> Lanes {
    #[inline(always)]
    fn lo_hi(a: Lanes, b: Lanes) -> (Lanes, Lanes) {
        (
            std::array::from_fn(|l| if a[l] < b[l] { a[l] } else { b[l] }),
            std::array::from_fn(|l| if a[l] < b[l] { b[l] } else { a[l] }),
        )
    }
    let [mut p0, mut p1, mut p2, mut p3, mut p4, mut p5, mut p6, mut p7, mut p8] = *v;
    macro_rules! s {
        ($a:ident, $b:ident) => {
            ($a, $b) = lo_hi($a, $b);
        };
    }
    s!(p1, p2);
    s!(p4, p5);
    s!(p7, p8);
    s!(p0, p1);
    s!(p3, p4);
    s!(p6, p7);
    s!(p1, p2);
    s!(p4, p5);
    s!(p7, p8);
    s!(p0, p3);
    s!(p5, p8);
    s!(p4, p7);
    s!(p3, p6);
    s!(p1, p4);
    s!(p2, p5);
    s!(p4, p7);
    s!(p4, p2);
    s!(p6, p4);
    s!(p4, p2);
    *v = [p0, p1, p2, p3, p4, p5, p6, p7, p8];
    p4
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::Intrinsics;
    use approx::assert_relative_eq;

    #[test]
    fn the_median_network_finds_the_median() {
        let mut state = 12345u32;
        for _ in 0..2000 {
            let mut v = [[0f32; LANES]; 9];
            for cell in v.iter_mut() {
                for x in cell.iter_mut() {
                    state = state.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
                    // a few empty (+∞) cells, as in the z-buffer
                    *x = if state >> 29 == 0 {
                        f32::INFINITY
                    } else {
                        (state >> 16) as f32
                    };
                }
            }
            let medians = median9_lanes(&mut v.clone());
            for (l, &m) in medians.iter().enumerate() {
                let mut sorted: Vec<f32> = v.iter().map(|cell| cell[l]).collect();
                sorted.sort_by(f32::total_cmp);
                assert_eq!(m, sorted[4]);
            }
        }
    }

    #[test]
    fn the_median_filter_equals_a_naive_one() {
        let n = 23;
        let mut state = 7u32;
        let zbuf: Vec<f32> = (0..n * n)
            .map(|_| {
                state = state.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
                if state >> 30 == 0 {
                    f32::INFINITY
                } else {
                    ((state >> 8) % 1000) as f32 - 500.0
                }
            })
            .collect();
        let mut out = vec![0.0; n * n];
        median3x3(
            &zbuf,
            n,
            &mut out,
            1.0 / 500.0,
            &mut MedianScratch::default(),
        );
        for j in 0..n {
            for i in 0..n {
                let mut w: Vec<f32> = Vec::new();
                for jj in j as i64 - 1..=j as i64 + 1 {
                    for ii in i as i64 - 1..=i as i64 + 1 {
                        let inside = jj >= 0 && ii >= 0 && (jj as usize) < n && (ii as usize) < n;
                        w.push(if inside {
                            zbuf[jj as usize * n + ii as usize]
                        } else {
                            f32::INFINITY
                        });
                    }
                }
                w.sort_by(f32::total_cmp);
                let expected = if w[4].is_finite() {
                    (w[4] * (1.0 / 500.0)).clamp(-1.0, 1.0)
                } else {
                    1.0
                };
                assert_eq!(out[j * n + i], expected, "cell {i},{j}");
            }
        }
    }

    #[test]
    fn r_cam_puts_the_centre_on_the_optical_axis() {
        for com in [
            Vector3::new(120.0, -80.0, 600.0),
            Vector3::new(-200.0, 150.0, 400.0),
            Vector3::new(0.0, 0.0, 500.0),
        ] {
            let c = r_cam(&com) * com;
            assert_relative_eq!(c, Vector3::new(0.0, 0.0, com.norm()), epsilon = 1e-9);
        }
    }

    #[test]
    fn camera_to_grid_and_back_is_exact() {
        let geo = CubeFrame::new(Vector3::new(-90.0, 40.0, 650.0), CubeConfig::default()).unwrap();
        for p in [
            Vector3::new(-100.0, 55.0, 640.0),
            Vector3::new(-30.0, -20.0, 700.0),
        ] {
            let g = geo.cube_to_grid(&geo.camera_to_cube(&p));
            let back = geo.cube_to_camera(&geo.grid_to_cube(&g));
            assert!((back - p).norm() < 1e-9);
        }
    }

    #[test]
    fn bad_centres_and_buffers_are_errors() {
        assert!(matches!(
            CubeFrame::new(Vector3::new(0.0, 0.0, -5.0), CubeConfig::default()),
            Err(PreprocessError::BadCentre { .. })
        ));
        let mut f = DepthFrame::empty(Intrinsics::NYU, 1.0);
        let mut pre = Preprocessor::new(CubeConfig::default());
        let mut out = Crop::new(CubeConfig::default());
        assert_eq!(
            pre.run(&f, &Vector3::new(0.0, 0.0, 500.0), &mut out),
            Err(PreprocessError::EmptyCube)
        );
        f.pixels.pop();
        assert!(matches!(
            pre.run(&f, &Vector3::new(0.0, 0.0, 500.0), &mut out),
            Err(PreprocessError::FrameSize { .. })
        ));
        // An empty image (its pixel count matches) is an error, not a clamp panic.
        let empty = DepthFrame::empty(
            Intrinsics {
                width: 0,
                height: 0,
                ..Intrinsics::NYU
            },
            1.0,
        );
        assert_eq!(
            pre.run(&empty, &Vector3::new(0.0, 0.0, 500.0), &mut out),
            Err(PreprocessError::ZeroSize {
                width: 0,
                height: 0
            })
        );
    }

    #[test]
    fn a_flat_wall_through_the_centre_becomes_a_zero_plane() {
        // A fronto-parallel wall at the COM depth, COM on the optical axis: every cell inside
        // the wall reads ≈ 0 (depth equal to the COM's), the median keeps it flat.
        let k = Intrinsics::NYU;
        let mut f = DepthFrame::empty(k, 1.0);
        f.pixels.fill(600);
        let mut pre = Preprocessor::new(CubeConfig::default());
        let com = Vector3::new(0.0, 0.0, 600.0);
        let mut out = Crop::new(CubeConfig::default());
        pre.run(&f, &com, &mut out).unwrap();
        assert_eq!(out.image.len(), 176 * 176);
        let centre = out.image[88 * 176 + 88];
        assert!(centre.abs() < 1e-3, "{centre}");
        // R_CAM is the identity here, so the wall is the cube's z = 0 plane everywhere.
        let corner = out.image[2 * 176 + 2];
        assert!(corner.abs() < 1e-3, "{corner}");
    }
}
