//! The paper's pre-processing (Sec. III-A, DESIGN.md §3): R_CAM from the hand centre (COM), a fixed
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

#[cfg(target_arch = "x86_64")]
mod avx2;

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

/// An inclusive box of camera pixels.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PixelWindow {
    pub u0: usize,
    pub v0: usize,
    pub u1: usize,
    pub v1: usize,
}

impl PixelWindow {
    /// The box of `points` (camera mm, in front of the camera) in `k`'s image, grown by
    /// `margin_mm` at each point's depth, clipped to the image; `None` when no point is in
    /// front of the camera.
    pub fn around(
        points: &[Vector3<f64>],
        k: &crate::camera::Intrinsics,
        margin_mm: f64,
    ) -> Option<PixelWindow> {
        let (mut umin, mut umax, mut vmin, mut vmax) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
        for p in points
            .iter()
            .filter(|p| p.z > 1.0 && p.iter().all(|v| v.is_finite()))
        {
            let q = k.xyz_to_uvd(p);
            let mu = margin_mm * k.fx.abs() / p.z;
            let mv = margin_mm * k.fy.abs() / p.z;
            umin = umin.min(q.x - mu);
            umax = umax.max(q.x + mu);
            vmin = vmin.min(q.y - mv);
            vmax = vmax.max(q.y + mv);
        }
        if umin > umax {
            return None;
        }
        let (w, h) = (k.width as f64, k.height as f64);
        if umax < 0.0 || vmax < 0.0 || umin > w - 1.0 || vmin > h - 1.0 {
            return None;
        }
        Some(PixelWindow {
            u0: umin.floor().clamp(0.0, w - 1.0) as usize,
            u1: umax.ceil().clamp(0.0, w - 1.0) as usize,
            v0: vmin.floor().clamp(0.0, h - 1.0) as usize,
            v1: vmax.ceil().clamp(0.0, h - 1.0) as usize,
        })
    }
}

/// Pre-processing with reusable buffers: nothing is allocated per frame after the first.
#[derive(Debug, Clone, Default)]
pub struct Preprocessor {
    pub cube: CubeConfig,
    zbuf: ZBuffer,
    median: MedianScratch,
    /// Per window column u: (u − cx)/fx times R_CAM's first column, one array per
    /// coordinate (scratch).
    ray_x: [Vec<f64>; 3],
    /// Tests: run the portable scan even where the AVX2 kernel could.
    #[cfg(test)]
    scalar_only: bool,
}

impl Preprocessor {
    pub fn new(cube: CubeConfig) -> Self {
        Preprocessor {
            cube,
            zbuf: ZBuffer::default(),
            median: MedianScratch::default(),
            ray_x: Default::default(),
            #[cfg(test)]
            scalar_only: false,
        }
    }

    /// Puts a camera pixel that covers several grid cells (far or low-resolution sensors) into
    /// the z-buffer over its whole footprint (`footprint` cells wide, centred on the cube
    /// point (x, y) mm), so the crop has no holes. Returns the box of cells it covered.
    fn splat_wide(&mut self, x: f64, y: f64, z: f32, footprint: f64) -> CellBox {
        let n = self.cube.size_px;
        let half = self.cube.half_mm();
        let ps_inv = 1.0 / self.cube.pixel_mm();
        let gx = (x + half) * ps_inv;
        let gy = (y + half) * ps_inv;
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
                self.zbuf.put(i, j, z);
            }
        }
        if i0 < i1 && j0 < j1 {
            CellBox {
                i0,
                i1: i1 - 1,
                j0,
                j1: j1 - 1,
            }
        } else {
            CellBox::EMPTY
        }
    }

    /// Pre-process `frame` around `com_mm` into `out` (its buffer is reused).
    pub fn run(&mut self, frame: &DepthFrame, com_mm: &Vector3<f64>, out: &mut Crop) -> Result<()> {
        self.run_within(frame, com_mm, None, out)
    }

    /// [`Preprocessor::run`] on the camera pixels inside `window` only (inclusive pixel box;
    /// `None`: the whole image of the cube). A tracker that knows where the hand is passes the
    /// hand's box: the crop is then the same inside the window and background outside it,
    /// and the pixels of the body or the scene around the hand cost nothing.
    pub fn run_within(
        &mut self,
        frame: &DepthFrame,
        com_mm: &Vector3<f64>,
        window: Option<&PixelWindow>,
        out: &mut Crop,
    ) -> Result<()> {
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
        self.zbuf.clear(n);

        // Only pixels inside the image of the cube: the bounding box of its projected corners
        // (the cube lies in front of the camera, so its image is their convex hull). The
        // corners' camera depths bound the depth of any point inside the cube (it is their
        // convex hull too).
        let k = &frame.intrinsics;
        let rt = geo.r_cam.inverse();
        let (mut umin, mut umax, mut vmin, mut vmax) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
        let (mut zmin, mut zmax) = (f64::MAX, f64::MIN);
        for corner in 0..8 {
            let c = Vector3::new(
                if corner & 1 == 0 { -half } else { half },
                if corner & 2 == 0 { -half } else { half },
                if corner & 4 == 0 { -half } else { half },
            );
            let mut p = rt * c + com_mm;
            zmin = zmin.min(p.z);
            zmax = zmax.max(p.z);
            p.z = p.z.max(1.0);
            let q = k.xyz_to_uvd(&p);
            umin = umin.min(q.x);
            umax = umax.max(q.x);
            vmin = vmin.min(q.y);
            vmax = vmax.max(q.y);
        }
        let clamp = |x: f64, n: usize| x.clamp(0.0, n as f64 - 1.0) as usize;
        let (mut u0, mut u1, mut v0, mut v1) = (
            clamp(umin.floor(), w),
            clamp(umax.ceil(), w),
            clamp(vmin.floor(), h),
            clamp(vmax.ceil(), h),
        );
        if let Some(win) = window {
            u0 = u0.max(win.u0);
            u1 = u1.min(win.u1);
            v0 = v0.max(win.v0);
            v1 = v1.min(win.v1);
            if u0 > u1 || v0 > v1 {
                return Err(PreprocessError::EmptyCube);
            }
        }
        // Depths that can lie in the cube at all, in raw units: a cheap first test. The
        // corners' depth range with 1 mm to spare for rounding (the exact test below decides),
        // inside the sphere around the cube.
        let reach = half * 3f64.sqrt();
        let unit_inv = 1.0 / frame.depth_unit_mm;
        let (z_lo, z_hi) = (
            (com_mm.z - reach).max(zmin - 1.0),
            (com_mm.z + reach).min(zmax + 1.0),
        );
        let raw_lo = (z_lo * unit_inv).floor().max(1.0) as u16;
        let raw_hi = ((z_hi * unit_inv).ceil().min(f64::from(u16::MAX)) as u16).max(raw_lo);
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
        // x_u·r₀ per window column, one array per coordinate (LANES of slack at the end).
        let columns = u1 - u0 + 1;
        for a in &mut self.ray_x {
            a.clear();
            a.resize(columns + LANES, 0.0);
        }
        for (du, u) in (u0..=u1).enumerate() {
            let x = r0 * ((u as f64 - k.cx) * fx_inv);
            for (a, v) in self.ray_x.iter_mut().zip([x.x, x.y, x.z]) {
                a[du] = v;
            }
        }
        // A hand close to the camera covers several camera pixels per grid cell even at the
        // cube's far side: then every `stride`-th pixel in each direction still puts a sample
        // into every cell, and the rest add nothing the z-buffer needs.
        let cells_px = ps * k.fx.min(k.fy.abs()) / (com_mm.z + half);
        let scan = Scan {
            pixels: &frame.pixels,
            width: w,
            u0,
            u1,
            v0,
            v1,
            stride: (cells_px.floor() as usize).max(1),
            raw_lo,
            band: raw_hi - raw_lo,
            unit,
            cy: k.cy,
            fy_inv,
            r1,
            r2,
            r_com,
            half,
            ps_inv,
            n,
            footprint_per_mm: fx_inv * ps_inv,
        };
        let any = self.scan(&scan);
        if !any {
            return Err(PreprocessError::EmptyCube);
        }
        out.geometry = geo;
        // (median3x3 sets every value)
        out.image.resize(n * n, 1.0);
        let scale = 1.0 / half as f32;
        median3x3(&self.zbuf, &mut out.image, scale, &mut self.median);
        Ok(())
    }

    /// Puts every pixel of the scan that lies inside the cube into the z-buffer and finds the
    /// rows' spans; whether any pixel did. On x86-64 with AVX2 (runtime-detected) the
    /// intrinsics kernel of [`avx2`] runs, else [`Preprocessor::scan_pixels`]: the same `f64`
    /// operations per pixel, no fused multiply-add, so the same z-buffer to the bit (a test
    /// compares them).
    fn scan(&mut self, s: &Scan) -> bool {
        #[cfg(not(test))]
        let kernel = true;
        #[cfg(test)]
        let kernel = !self.scalar_only;
        #[cfg(target_arch = "x86_64")]
        let bbox = if kernel && std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU has AVX2, checked just above.
            unsafe { avx2::scan_pixels(self, s) }
        } else {
            self.scan_pixels(s)
        };
        #[cfg(not(target_arch = "x86_64"))]
        let bbox = {
            let _ = kernel;
            self.scan_pixels(s)
        };
        if bbox.is_empty() {
            return false;
        }
        self.zbuf.find_spans(bbox);
        true
    }

    /// The pixel scan one pixel at a time (the portable build, and the reference of the AVX2
    /// kernel): every pixel of the scan box in the depth band whose cube point lies inside the
    /// cube goes into the z-buffer. Returns the box of the cells written (or covered by an
    /// inside pixel).
    fn scan_pixels(&mut self, s: &Scan) -> CellBox {
        let mut bbox = CellBox::EMPTY;
        let in_band = |raw: u16| raw.wrapping_sub(s.raw_lo) <= s.band;
        let last = s.n - 1;
        for v in (s.v0..=s.v1).step_by(s.stride) {
            let row = &s.pixels[v * s.width + s.u0..=v * s.width + s.u1];
            let row_dir = s.r1 * ((v as f64 - s.cy) * s.fy_inv) + s.r2;
            for (du, &raw) in row.iter().enumerate() {
                if !in_band(raw) || (s.stride > 1 && du % s.stride != 0) {
                    continue;
                }
                let d = f64::from(raw) * s.unit;
                let cx = (self.ray_x[0][du] + row_dir.x) * d - s.r_com.x;
                let cy = (self.ray_x[1][du] + row_dir.y) * d - s.r_com.y;
                let cz = (self.ray_x[2][du] + row_dir.z) * d - s.r_com.z;
                // Written as "inside" so that a NaN point is outside.
                if !((cx.abs() < s.half) & (cy.abs() < s.half) & (cz.abs() < s.half)) {
                    continue;
                }
                // Inside the cube gx, gy lie in [0, n]; a point a rounding error below `half`
                // may land on n.
                let cell = |c: f64| (((c + s.half) * s.ps_inv) as usize).min(last);
                let (gi, gj) = (cell(cx), cell(cy));
                bbox.add(gi, gj);
                let footprint = d * s.footprint_per_mm;
                if footprint > 1.0 {
                    bbox = bbox.union(self.splat_wide(cx, cy, cz as f32, footprint));
                } else {
                    self.zbuf.put(gi, gj, cz as f32);
                }
            }
        }
        bbox
    }
}

/// An inclusive box of grid cells, i0..=i1 × j0..=j1 (empty while i0 > i1).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct CellBox {
    i0: usize,
    i1: usize,
    j0: usize,
    j1: usize,
}

impl CellBox {
    const EMPTY: CellBox = CellBox {
        i0: usize::MAX,
        i1: 0,
        j0: usize::MAX,
        j1: 0,
    };

    fn is_empty(&self) -> bool {
        self.i0 > self.i1 || self.j0 > self.j1
    }

    fn add(&mut self, i: usize, j: usize) {
        *self = self.union(CellBox {
            i0: i,
            i1: i,
            j0: j,
            j1: j,
        });
    }

    fn union(self, o: CellBox) -> CellBox {
        CellBox {
            i0: self.i0.min(o.i0),
            i1: self.i1.max(o.i1),
            j0: self.j0.min(o.j0),
            j1: self.j1.max(o.j1),
        }
    }
}

/// What the pixel scan of one frame needs, worked out once per frame by
/// [`Preprocessor::run_within`].
struct Scan<'a> {
    pixels: &'a [u16],
    width: usize,
    /// The inclusive box of camera pixels scanned.
    u0: usize,
    u1: usize,
    v0: usize,
    v1: usize,
    /// Every `stride`-th pixel in each direction.
    stride: usize,
    /// Raw depths in [raw_lo, raw_lo + band] can lie in the cube.
    raw_lo: u16,
    band: u16,
    unit: f64,
    cy: f64,
    fy_inv: f64,
    /// R_CAM's second and third columns and R_CAM·COM.
    r1: Vector3<f64>,
    r2: Vector3<f64>,
    r_com: Vector3<f64>,
    half: f64,
    ps_inv: f64,
    n: usize,
    footprint_per_mm: f64,
}

/// The z-buffer: the nearest depth (cube z, mm) per grid cell, +∞ where nothing landed. It
/// sits inside a border of empty cells (and slack for the median's last lanes), so every 3×3
/// window of the median reads plain slices; and it keeps, per row, the span of cells written,
/// since the median of a window outside the spans of its three rows is background.
#[derive(Debug, Clone, Default)]
struct ZBuffer {
    n: usize,
    /// (n + 2)² + SLACK cells, grid cell (i, j) at (j + 1)·(n + 2) + i + 1.
    cells: Vec<f32>,
    /// Per grid row: the first and last column written, or (usize::MAX, 0).
    spans: Vec<(usize, usize)>,
}

impl ZBuffer {
    fn clear(&mut self, n: usize) {
        let w = n + 2;
        if self.n == n && self.cells.len() == w * w + SLACK && self.spans.len() == n {
            // Only what the last frame wrote (its spans): a hand covers a small part of the
            // grid, and a whole-buffer fill is 127 KB per frame.
            for (j, span) in self.spans.iter_mut().enumerate() {
                if span.0 <= span.1 {
                    let row = (j + 1) * w + 1;
                    self.cells[row + span.0..=row + span.1].fill(f32::INFINITY);
                }
                *span = (usize::MAX, 0);
            }
            return;
        }
        self.n = n;
        self.cells.clear();
        self.cells.resize(w * w + SLACK, f32::INFINITY);
        self.spans.clear();
        self.spans.resize(n, (usize::MAX, 0));
    }

    /// Keeps `z` in grid cell (i, j) if it is nearer than what is there (i, j < n). (The
    /// spans are found after the scan, [`ZBuffer::find_spans`].)
    #[inline(always)]
    fn put(&mut self, i: usize, j: usize, z: f32) {
        let cell = &mut self.cells[(j + 1) * (self.n + 2) + i + 1];
        // Branch-free (a min instruction): several camera pixels land in one cell, in no
        // predictable order. `z` is finite, so this is `if z < cell { cell = z }`.
        *cell = if z < *cell { z } else { *cell };
    }

    /// The grid columns i0..=end of row `j` whose 3×3 median can differ from background: the
    /// spans of rows j − 1..=j + 1, grown by one; `None` when all three are empty.
    fn median_outputs(&self, j: usize) -> Option<(usize, usize)> {
        let n = self.n;
        let (mut lo, mut hi) = (usize::MAX, 0);
        for &(a, b) in &self.spans[j.saturating_sub(1)..=(j + 1).min(n - 1)] {
            lo = lo.min(a);
            hi = hi.max(b);
        }
        (lo <= hi).then(|| (lo.saturating_sub(1), (hi + 1).min(n - 1)))
    }

    /// Sets each row's span (first and last finite cell) within `bbox`, the box of every cell
    /// written since the last clear; rows outside it keep their empty span. (Finding them
    /// afterwards is cheaper than a span update per pixel, which made each pixel wait for
    /// the last one's store.)
    fn find_spans(&mut self, bbox: CellBox) {
        let CellBox { i0, i1, j0, j1 } = bbox;
        let w = self.n + 2;
        for j in j0..=j1 {
            let row = &self.cells[(j + 1) * w + 1 + i0..=(j + 1) * w + 1 + i1];
            let first = row.iter().position(|&z| z < f32::INFINITY);
            if let Some(a) = first {
                let b = row.iter().rposition(|&z| z < f32::INFINITY).unwrap_or(a);
                self.spans[j] = (i0 + a, i0 + b);
            }
        }
    }
}

/// Scratch of [`median3x3`]: one row of sorted columns.
#[derive(Debug, Clone, Default)]
struct MedianScratch {
    /// Per padded column of the row's three z-buffer rows: its lowest, middle and highest
    /// value and how many of the three are measured.
    low: Vec<f32>,
    mid: Vec<f32>,
    high: Vec<f32>,
    count: Vec<f32>,
}

/// Lanes of the median: eight neighbouring cells at once (one AVX2 register of f32).
const LANES: usize = 8;

/// +∞ cells past the padded grid: the median's last lanes of a row read up to 2·LANES − 3
/// cells beyond its last column.
const SLACK: usize = 2 * LANES;

type Lanes = [f32; LANES];

// The values are finite or +∞, never NaN, so a compare-and-select is an exact min / max.
#[inline(always)]
fn min(a: f32, b: f32) -> f32 {
    if a < b {
        a
    } else {
        b
    }
}

#[inline(always)]
fn max(a: f32, b: f32) -> f32 {
    if a < b {
        b
    } else {
        a
    }
}

/// The median of three.
#[inline(always)]
fn median3(a: f32, b: f32, c: f32) -> f32 {
    max(min(a, b), min(max(a, b), c))
}

/// 3×3 median of the z-buffer (empty cells count as background), normalized by `scale`;
/// background and empty cells become +1.
///
/// By columns: each column of a row's three z-buffer rows is sorted once (low, mid, high),
/// and the median of a window is the median of (the highest of its three lows, the median of
/// its three mids, the lowest of its three highs) — exactly the median of the nine, for any
/// values — so a sorted column serves the three windows that contain it.
fn median3x3(zb: &ZBuffer, out: &mut [f32], scale: f32, scratch: &mut MedianScratch) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has AVX2, checked just above.
        return unsafe { avx2::median3x3(zb, out, scale, scratch) };
    }
    median3x3_body(zb, out, scale, scratch)
}

#[inline(always)]
fn median3x3_body(zb: &ZBuffer, out: &mut [f32], scale: f32, scratch: &mut MedianScratch) {
    let n = zb.n;
    let w = n + 2;
    out[..n * n].fill(1.0);
    for j in 0..n {
        let Some((i0, end)) = zb.median_outputs(j) else {
            continue;
        };
        // Window i covers padded columns i..=i+2 of padded rows j..=j+2 (grid rows
        // j − 1..=j + 1). Whole lanes: the border and slack are +∞.
        let outputs = end + 1 - i0;
        let groups = outputs.div_ceil(LANES);
        let columns = groups * LANES + 2;
        let (r0, r1, r2) = (j * w + i0, (j + 1) * w + i0, (j + 2) * w + i0);
        let (a, b, c) = (
            &zb.cells[r0..r0 + columns],
            &zb.cells[r1..r1 + columns],
            &zb.cells[r2..r2 + columns],
        );
        // (every column is written below before it is read: grow only)
        for v in [
            &mut scratch.low,
            &mut scratch.mid,
            &mut scratch.high,
            &mut scratch.count,
        ] {
            if v.len() < columns {
                v.resize(columns, 0.0);
            }
        }
        // Sort each column (zipped slices, so the compiler vectorizes the pass).
        let measured = |v: f32| if v < f32::INFINITY { 1.0 } else { 0.0 };
        for (((((&x, &y), &z), low), (mid, high)), count) in a
            .iter()
            .zip(b)
            .zip(c)
            .zip(scratch.low.iter_mut())
            .zip(scratch.mid.iter_mut().zip(scratch.high.iter_mut()))
            .zip(scratch.count.iter_mut())
        {
            let (p, q) = (min(x, y), max(x, y));
            *low = min(p, z);
            let r = max(p, z);
            *mid = min(q, r);
            *high = max(q, r);
            *count = measured(x) + measured(y) + measured(z);
        }
        for g in 0..groups {
            let k = g * LANES;
            // (one bounds check per slice, then a vector load)
            let lane = |v: &[f32], d: usize| -> Lanes {
                v[k + d..k + d + LANES].try_into().expect("LANES values")
            };
            let (l0, l1, l2) = (
                lane(&scratch.low, 0),
                lane(&scratch.low, 1),
                lane(&scratch.low, 2),
            );
            let (m0, m1, m2) = (
                lane(&scratch.mid, 0),
                lane(&scratch.mid, 1),
                lane(&scratch.mid, 2),
            );
            let (h0, h1, h2) = (
                lane(&scratch.high, 0),
                lane(&scratch.high, 1),
                lane(&scratch.high, 2),
            );
            let (c0, c1, c2) = (
                lane(&scratch.count, 0),
                lane(&scratch.count, 1),
                lane(&scratch.count, 2),
            );
            let median: Lanes = std::array::from_fn(|l| {
                median3(
                    max(max(l0[l], l1[l]), l2[l]),
                    median3(m0[l], m1[l], m2[l]),
                    min(min(h0[l], h1[l]), h2[l]),
                )
            });
            let filled: Lanes = std::array::from_fn(|l| c0[l] + c1[l] + c2[l]);
            let i = i0 + k;
            let lanes = (end + 1 - i).min(LANES);
            for (l, o) in out[j * n + i..j * n + i + lanes].iter_mut().enumerate() {
                // Fewer than five measured cells: the median is empty, i.e. background.
                if filled[l] >= 5.0 {
                    *o = (median[l] * scale).clamp(-1.0, 1.0);
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::Intrinsics;
    use approx::assert_relative_eq;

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
        let mut zb = ZBuffer::default();
        zb.clear(n);
        for j in 0..n {
            for i in 0..n {
                if zbuf[j * n + i].is_finite() {
                    zb.put(i, j, zbuf[j * n + i]);
                }
            }
        }
        zb.find_spans(CellBox {
            i0: 0,
            i1: n - 1,
            j0: 0,
            j1: n - 1,
        });
        let mut out = vec![0.0; n * n];
        median3x3(&zb, &mut out, 1.0 / 500.0, &mut MedianScratch::default());
        // The portable build gives the same (where `median3x3` ran the AVX2 one).
        let mut portable = vec![0.0; n * n];
        median3x3_body(
            &zb,
            &mut portable,
            1.0 / 500.0,
            &mut MedianScratch::default(),
        );
        let bits = |z: &[f32]| z.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&out), bits(&portable));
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

    /// A depth image of blobs around `com` (mm) over a far background (even seeds) or a
    /// slanted wall through `com` (odd seeds), with dropouts and noise, from a seeded
    /// generator.
    fn blob_frame(k: Intrinsics, com: &Vector3<f64>, seed: u32) -> DepthFrame {
        let mut state = seed.wrapping_mul(2_654_435_761).wrapping_add(1);
        let mut next = move || {
            state = state.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
            state >> 8
        };
        let mut f = DepthFrame::empty(k, 1.0);
        let blobs: Vec<(f64, f64, f64, f64)> = (0..6)
            .map(|_| {
                let u = k.cx + k.fx * com.x / com.z + (next() % 200) as f64 - 100.0;
                let v = k.cy + k.fy * com.y / com.z + (next() % 200) as f64 - 100.0;
                let r = 8.0 + (next() % 60) as f64;
                let z = com.z + (next() % 300) as f64 - 150.0;
                (u, v, r, z)
            })
            .collect();
        let w = k.width as usize;
        let (uc, vc) = (k.cx + k.fx * com.x / com.z, k.cy + k.fy * com.y / com.z);
        for (i, p) in f.pixels.iter_mut().enumerate() {
            let (u, v) = ((i % w) as f64, (i / w) as f64);
            let noise = (next() % 7) as f64 - 3.0;
            // Odd seeds: a slanted wall through the centre, across the whole cube.
            let mut z = if seed % 2 == 0 {
                1500.0
            } else {
                com.z + 0.4 * (u - uc) + 0.2 * (v - vc)
            } + noise;
            for &(bu, bv, r, bz) in &blobs {
                let q = ((u - bu).powi(2) + (v - bv).powi(2)) / (r * r);
                if q < 1.0 {
                    z = z.min(bz - 40.0 * (1.0 - q) + noise);
                }
            }
            *p = if next() % 17 == 0 {
                0
            } else {
                z.max(1.0) as u16
            };
        }
        f
    }

    #[test]
    fn the_avx2_scan_equals_the_scalar_scan() {
        // Three cameras (one coarse, where a pixel covers several cells), centres near
        // (every other pixel scanned), mid and far, on and off the optical axis, and a
        // window: the kernel's z-buffer, spans and crop equal the portable scan's, bit for bit.
        let coarse = Intrinsics {
            fx: 120.0,
            fy: 120.0,
            cx: 80.0,
            cy: 60.0,
            width: 160,
            height: 120,
        };
        let cases = [
            (Intrinsics::NYU, Vector3::new(0.0, 0.0, 600.0), None),
            (Intrinsics::NYU, Vector3::new(150.0, -90.0, 480.0), None),
            (Intrinsics::NYU, Vector3::new(-40.0, 30.0, 220.0), None),
            (Intrinsics::HANDS17, Vector3::new(60.0, 20.0, 900.0), None),
            (coarse, Vector3::new(30.0, -10.0, 700.0), None),
            (
                Intrinsics::NYU,
                Vector3::new(20.0, 10.0, 520.0),
                Some(PixelWindow {
                    u0: 250,
                    u1: 401,
                    v0: 180,
                    v1: 333,
                }),
            ),
        ];
        let mut strides = std::collections::BTreeSet::new();
        let mut wide = false;
        for (seed, (k, com, window)) in cases.into_iter().enumerate() {
            let f = blob_frame(k, &com, seed as u32);
            let (mut fast, mut plain) = (
                Preprocessor::new(CubeConfig::default()),
                Preprocessor::new(CubeConfig::default()),
            );
            plain.scalar_only = true;
            let (mut a, mut b) = (
                Crop::new(CubeConfig::default()),
                Crop::new(CubeConfig::default()),
            );
            // Twice: the second frame starts from the z-buffer the first one left.
            for _ in 0..2 {
                let ra = fast.run_within(&f, &com, window.as_ref(), &mut a);
                let rb = plain.run_within(&f, &com, window.as_ref(), &mut b);
                assert_eq!(ra, rb, "case {seed}");
                assert!(ra.is_ok(), "case {seed}: {ra:?}");
                let bits = |z: &[f32]| z.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
                assert_eq!(
                    bits(&fast.zbuf.cells),
                    bits(&plain.zbuf.cells),
                    "case {seed}"
                );
                assert_eq!(fast.zbuf.spans, plain.zbuf.spans, "case {seed}");
                assert_eq!(bits(&a.image), bits(&b.image), "case {seed}");
            }
            let written = plain.zbuf.cells.iter().filter(|z| z.is_finite()).count();
            assert!(written > 500, "case {seed}: only {written} cells written");
            let cells_px = plain.cube.pixel_mm() * k.fx / (com.z + plain.cube.half_mm());
            strides.insert((cells_px.floor() as usize).max(1));
            wide |= k.fx / (com.z - plain.cube.half_mm()) * plain.cube.pixel_mm() < 1.0;
        }
        // The cases reach the kernel's every path: several strides and a wide footprint.
        assert!(strides.len() >= 2, "{strides:?}");
        assert!(wide);
    }
}
