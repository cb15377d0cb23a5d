//! Hand localization: the hand centre (COM, camera mm) of a depth frame from
//! - ground-truth joints (training, as the paper: the bounding box of the projected joints,
//!   its centre in the image, depth by clustering the depths inside it),
//! - a hint the frame carries (a COM in uvd, or a bounding box),
//! - the previous frame's pose (tracking: the joints' box, as for ground truth),
//! - nothing (automatic: the hand as the closest object — the nearest valid depth, a depth band
//!   behind it, the connected region there, and the centre of that region's points near it).
//!
//! Buffers live in a [`Localizer`], so nothing is allocated per frame once they have grown.
//! The automatic search visits at most [`MAX_SEARCH_POINTS`] points (every few pixels of a
//! larger frame), so its buffers stay within a few MiB whatever frame arrives.

use crate::depth::DepthFrame;
use nalgebra::Vector3;
use thiserror::Error;

#[derive(Debug, Error, PartialEq)]
#[non_exhaustive]
pub enum LocalizeError {
    #[error("no valid depth inside the box ({u0}, {v0})–({u1}, {v1})")]
    EmptyBox {
        u0: usize,
        v0: usize,
        u1: usize,
        v1: usize,
    },
    #[error("the frame has no valid depth")]
    EmptyFrame,
    #[error("the nearest object is {near_mm:.0} mm away, beyond the {max_mm:.0} mm hand range")]
    BeyondRange { near_mm: f64, max_mm: f64 },
    #[error("the joints or hint are not finite or behind the camera")]
    BadInput,
    #[error("the frame is empty ({width}x{height})")]
    ZeroSize { width: usize, height: usize },
    #[error(
        "the frame is {width}x{height}: the automatic search takes at most 65536 pixels a side"
    )]
    TooWide { width: usize, height: usize },
}

pub type Result<T> = std::result::Result<T, LocalizeError>;

/// A pixel box, inclusive.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PixelBox {
    pub u0: f64,
    pub v0: f64,
    pub u1: f64,
    pub v1: f64,
}

/// Settings of localization.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LocalizeConfig {
    /// Depths further apart than this start a new cluster, mm.
    pub cluster_gap_mm: f64,
    /// Margin around the joints' box, pixels.
    pub box_margin_px: f64,
    /// Automatic: the depth band behind the nearest valid depth, mm.
    pub band_mm: f64,
    /// Automatic: pixels that must lie within 10 mm of a depth for it to count as the nearest
    /// (flying pixels and noise do not).
    pub min_support_px: usize,
    /// Automatic: radius around the centre that counts as the hand, mm.
    pub hand_radius_mm: f64,
    /// Automatic: a nearest object further than this is not taken for a hand, mm (hands
    /// are tracked within reach of the sensor: the datasets' hands lie within about 1 m; a
    /// bare wall or room behind is "no hand", not a pose).
    pub max_hand_depth_mm: f64,
    /// [`Localizer::automatic_beside`] (the periodic search for another hand) visits every
    /// `search_step`-th pixel of every `search_step`-th row: 2 costs a quarter, and the
    /// centre it finds moves by about a pixel (tracking refines it from the next frame).
    pub search_step: usize,
}

impl Default for LocalizeConfig {
    fn default() -> Self {
        LocalizeConfig {
            cluster_gap_mm: 30.0,
            box_margin_px: 4.0,
            band_mm: 150.0,
            min_support_px: 30,
            hand_radius_mm: 110.0,
            max_hand_depth_mm: 2000.0,
            search_step: 2,
        }
    }
}

/// The most image points the automatic search and [`Localizer::mark_connected`] visit
/// (1024×1024, the largest depth cameras' frames): a larger frame is searched on every
/// `step`-th pixel of every `step`-th row, so the search's buffers (a few bytes a point)
/// stay bounded whatever frame arrives, and a camera's frame is searched at full resolution.
pub const MAX_SEARCH_POINTS: usize = 1 << 20;

/// The image points a search visits: every `step`-th pixel of every `step`-th row, each
/// standing for the `step`×`step` block of pixels it starts.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
struct SearchGrid {
    w: usize,
    h: usize,
    step: usize,
    frame_w: usize,
    frame_h: usize,
}

impl SearchGrid {
    /// The grid of `frame`: every `min_step`-th pixel, or coarser to stay within
    /// [`MAX_SEARCH_POINTS`].
    fn of(frame: &DepthFrame, min_step: usize) -> Result<Self> {
        let (frame_w, frame_h) = image_size(frame)?;
        // Points are packed as two 16-bit coordinates.
        if frame_w > 1 << 16 || frame_h > 1 << 16 {
            return Err(LocalizeError::TooWide {
                width: frame_w,
                height: frame_h,
            });
        }
        let mut step = min_step.max(1);
        while frame_w.div_ceil(step) * frame_h.div_ceil(step) > MAX_SEARCH_POINTS {
            step += 1;
        }
        Ok(SearchGrid {
            w: frame_w.div_ceil(step),
            h: frame_h.div_ceil(step),
            step,
            frame_w,
            frame_h,
        })
    }

    fn len(&self) -> usize {
        self.w * self.h
    }

    /// Grid point (gu, gv)'s index in the frame's pixels.
    fn pixel(&self, gu: usize, gv: usize) -> usize {
        gv * self.step * self.frame_w + gu * self.step
    }

    /// The grid point whose block holds frame pixel (u, v), as its index.
    fn point_of(&self, u: usize, v: usize) -> usize {
        (v / self.step) * self.w + u / self.step
    }

    /// `f(g, raw depth)` for every grid point, in order.
    fn for_each(&self, frame: &DepthFrame, mut f: impl FnMut(usize, u16)) {
        if self.step == 1 {
            for (g, &p) in frame.pixels.iter().enumerate() {
                f(g, p);
            }
            return;
        }
        let mut g = 0;
        for gv in 0..self.h {
            let row = gv * self.step * self.frame_w;
            for &p in frame.pixels[row..row + self.frame_w]
                .iter()
                .step_by(self.step)
            {
                f(g, p);
                g += 1;
            }
        }
    }
}

/// Two coordinates below 65536 in one u32 (the floods' stacks and regions: 4 bytes a point,
/// and no division to find a point's neighbours).
fn pack(u: usize, v: usize) -> u32 {
    (v << 16 | u) as u32
}

fn unpack(q: u32) -> (usize, usize) {
    ((q & 0xffff) as usize, (q >> 16) as usize)
}

/// Frame pixel `q` (packed) in camera mm.
fn pixel_xyz(frame: &DepthFrame, q: u32) -> Vector3<f64> {
    let (u, v) = unpack(q);
    let d = f64::from(frame.pixels[v * frame.width() + u]) * frame.depth_unit_mm;
    frame.intrinsics.uvd_to_xyz(u as f64, v as f64, d)
}

/// The automatic search keeps the camera points of a region of at most this many points
/// (6 MiB; a hand with its forearm has tens of thousands), a larger one's are computed
/// each time they are needed.
const MAX_CACHED_POINTS: usize = 1 << 18;

/// Localization with reusable buffers.
#[derive(Debug, Clone, Default)]
pub struct Localizer {
    pub config: LocalizeConfig,
    histogram: Vec<u32>,
    /// The automatic search's grid points: in the band, seeds, visited.
    mask: Vec<u8>,
    stack: Vec<u32>,
    seeds: Vec<u32>,
    /// The region being flooded and the largest one so far, as packed frame pixels (swapped,
    /// never reallocated), and the largest one's camera points when it is at most
    /// [`MAX_CACHED_POINTS`].
    points: Vec<u32>,
    best: Vec<u32>,
    best_xyz: Vec<Vector3<f64>>,
    /// The grid of the last automatic search.
    best_grid: SearchGrid,
    /// [`Localizer::automatic_beside`]: 1 for the grid points of the hands already found.
    taken: Vec<u8>,
    /// The grid of the last [`Localizer::mark_connected`].
    taken_grid: SearchGrid,
}

/// The grid point at a joint's projection when its measured depth lies within 60 mm in front
/// of to 20 mm behind the joint (a joint sits behind the hand's surface).
fn seed_point(frame: &DepthFrame, grid: &SearchGrid, j: &Vector3<f64>) -> Option<usize> {
    if !(j.iter().all(|v| v.is_finite()) && j.z > 1.0) {
        return None;
    }
    let (w, h) = (frame.width(), frame.height());
    let q = frame.intrinsics.xyz_to_uvd(j);
    let (u, v) = (q.x.round(), q.y.round());
    if u < 0.0 || v < 0.0 || u >= w as f64 || v >= h as f64 {
        return None;
    }
    let g = grid.point_of(u as usize, v as usize);
    let p = *frame.pixels.get(grid.pixel(g % grid.w, g / grid.w))?;
    let d = f64::from(p) * frame.depth_unit_mm;
    (p != 0 && d >= j.z - 60.0 && d <= j.z + 20.0).then_some(g)
}

/// The frame's width and height; an empty image is an error (clamping into it would panic).
fn image_size(frame: &DepthFrame) -> Result<(usize, usize)> {
    let (width, height) = (frame.width(), frame.height());
    if width == 0 || height == 0 {
        return Err(LocalizeError::ZeroSize { width, height });
    }
    Ok((width, height))
}

impl Localizer {
    pub fn new(config: LocalizeConfig) -> Self {
        Localizer {
            config,
            ..Default::default()
        }
    }

    /// From 3D joints (ground truth or the previous frame's pose).
    pub fn centre_from_joints(
        &mut self,
        frame: &DepthFrame,
        joints: &[Vector3<f64>],
    ) -> Result<Vector3<f64>> {
        if joints.is_empty()
            || joints
                .iter()
                .any(|j| !j.iter().all(|v| v.is_finite()) || j.z <= 0.0)
        {
            return Err(LocalizeError::BadInput);
        }
        let k = &frame.intrinsics;
        let mut b = PixelBox {
            u0: f64::INFINITY,
            v0: f64::INFINITY,
            u1: f64::NEG_INFINITY,
            v1: f64::NEG_INFINITY,
        };
        let (mut zmin, mut zmax) = (f64::INFINITY, f64::NEG_INFINITY);
        for j in joints {
            let p = k.xyz_to_uvd(j);
            b.u0 = b.u0.min(p.x);
            b.u1 = b.u1.max(p.x);
            b.v0 = b.v0.min(p.y);
            b.v1 = b.v1.max(p.y);
            zmin = zmin.min(j.z);
            zmax = zmax.max(j.z);
        }
        let m = self.config.box_margin_px;
        b = PixelBox {
            u0: b.u0 - m,
            v0: b.v0 - m,
            u1: b.u1 + m,
            v1: b.v1 + m,
        };
        self.centre_in_box(frame, &b, Some((zmin, zmax)))
    }

    /// From a bounding-box hint: its centre in the image, depth of the nearest substantial
    /// cluster inside it.
    pub fn centre_from_box(&mut self, frame: &DepthFrame, b: &PixelBox) -> Result<Vector3<f64>> {
        if ![b.u0, b.v0, b.u1, b.v1].iter().all(|v| v.is_finite()) {
            return Err(LocalizeError::BadInput);
        }
        self.centre_in_box(frame, b, None)
    }

    /// From a COM hint in (u, v, d).
    pub fn centre_from_uvd(frame: &DepthFrame, uvd: &Vector3<f64>) -> Result<Vector3<f64>> {
        if !uvd.iter().all(|v| v.is_finite()) || uvd.z <= 0.0 {
            return Err(LocalizeError::BadInput);
        }
        Ok(frame.intrinsics.uvd_to_xyz(uvd.x, uvd.y, uvd.z))
    }

    fn centre_in_box(
        &mut self,
        frame: &DepthFrame,
        b: &PixelBox,
        depth_range: Option<(f64, f64)>,
    ) -> Result<Vector3<f64>> {
        let (w, h) = image_size(frame)?;
        let clip = |x: f64, n: usize| x.round().clamp(0.0, n as f64 - 1.0) as usize;
        let (u0, u1, v0, v1) = (clip(b.u0, w), clip(b.u1, w), clip(b.v0, h), clip(b.v1, h));
        // A histogram of the raw depths in the box: walking its bins in order is walking the
        // sorted depths, without sorting.
        self.histogram.resize(1 << 16, 0);
        let (mut rmin, mut rmax, mut total, mut all_sum) = (usize::MAX, 0usize, 0u64, 0u64);
        for v in v0..=v1 {
            for &p in &frame.pixels[v * w + u0..=v * w + u1] {
                if p != 0 {
                    self.histogram[p as usize] += 1;
                    rmin = rmin.min(p as usize);
                    rmax = rmax.max(p as usize);
                    total += 1;
                    all_sum += u64::from(p);
                }
            }
        }
        if total == 0 {
            return Err(LocalizeError::EmptyBox { u0, v0, u1, v1 });
        }
        let unit = frame.depth_unit_mm;
        let gap = self.config.cluster_gap_mm;
        // Clusters: runs of measured values with no gap wider than `gap` between neighbours.
        // Each is (count, sum of raw values, lowest, highest).
        let mut best: Option<(u64, u64)> = None;
        // With the joints' depths: the substantial cluster whose mean lies nearest theirs (a
        // hand in front of the tracked one, bigger in the box, must not take its place).
        let mut nearest: Option<(f64, u64, u64)> = None;
        let mid = depth_range.map(|(zmin, zmax)| 0.5 * (zmin + zmax));
        let mut cluster = (0u64, 0u64, rmin, rmin);
        let mut prev = rmin;
        for r in rmin..=rmax + 1 {
            let c = if r <= rmax { self.histogram[r] } else { 0 };
            let end = r == rmax + 1;
            if c == 0 && !end {
                continue;
            }
            if end || (r - prev) as f64 * unit > gap {
                let (size, sum, lo, hi) = cluster;
                let (lo_mm, hi_mm) = (lo as f64 * unit, hi as f64 * unit);
                let better = match depth_range {
                    // The biggest cluster that overlaps the joints' depths.
                    Some((zmin, zmax)) => {
                        hi_mm >= zmin - gap
                            && lo_mm <= zmax + gap
                            && best.is_none_or(|(n, _)| size > n)
                    }
                    // The nearest cluster holding at least a tenth of the box.
                    None => best.is_none() && size * 10 >= total,
                };
                if better {
                    best = Some((size, sum));
                }
                if let (Some(mid), true) = (mid, size > 0 && size * 10 >= total) {
                    let mean = sum as f64 / size as f64 * unit;
                    let off = (mean - mid).abs();
                    if hi_mm >= mid - 2.0 * gap - 60.0
                        && lo_mm <= mid + 2.0 * gap + 60.0
                        && nearest.is_none_or(|(o, _, _)| off < o)
                    {
                        nearest = Some((off, size, sum));
                    }
                }
                cluster = (0, 0, r, r);
            }
            if !end {
                cluster.0 += u64::from(c);
                cluster.1 += u64::from(c) * r as u64;
                cluster.3 = r;
                prev = r;
            }
        }
        self.histogram[rmin..=rmax].fill(0);
        // No cluster qualified: the mean of everything in the box.
        let (n, sum) = nearest
            .map(|(_, n, sum)| (n, sum))
            .or(best)
            .unwrap_or((total, all_sum));
        let depth = sum as f64 / n as f64 * unit;
        let (uc, vc) = (0.5 * (b.u0 + b.u1), 0.5 * (b.v0 + b.v1));
        Ok(frame.intrinsics.uvd_to_xyz(uc, vc, depth))
    }

    /// The share of the last automatic search's region (its points in the depth band around
    /// the nearest object) that lies further than twice the hand radius from `centre`: near 0
    /// for a hand on its own, near 1 for a wall or a body (what a search for another hand must
    /// not take for one). `frame` is the frame that search ran on.
    pub fn spread_beyond_hand(&self, frame: &DepthFrame, centre: &Vector3<f64>) -> f64 {
        let g = &self.best_grid;
        if self.best.is_empty() || (frame.width(), frame.height()) != (g.frame_w, g.frame_h) {
            return 1.0;
        }
        let r2 = (2.0 * self.config.hand_radius_mm).powi(2);
        let beyond = |p: Vector3<f64>| (p - centre).norm_squared() > r2;
        let far = if self.best_xyz.len() == self.best.len() {
            self.best_xyz.iter().filter(|&&p| beyond(p)).count()
        } else {
            self.best
                .iter()
                .filter(|&&q| beyond(pixel_xyz(frame, q)))
                .count()
        };
        far as f64 / self.best.len() as f64
    }

    /// Automatic: the hand as the closest object.
    pub fn automatic(&mut self, frame: &DepthFrame) -> Result<Vector3<f64>> {
        let grid = SearchGrid::of(frame, 1)?;
        self.automatic_masked(frame, &grid, None)
    }

    /// Automatic, beside the hands already found: every pixel connected to one of `hands`
    /// (each the joints of a hand, camera mm) is left out, then the nearest object of the
    /// rest is taken. Connected: 4-neighbours whose depths differ by at most `step_mm` per
    /// pixel (on the search's grid, `search_step` times that), grown from the measured pixels
    /// at the joints' projections that lie within 60 mm in front of to 20 mm behind the
    /// joint, so a hand's forearm and the body it joins go with it, and another hand apart
    /// from it, or in front of or behind it by more than a step, stays.
    pub fn automatic_beside(
        &mut self,
        frame: &DepthFrame,
        hands: &[&[Vector3<f64>]],
        step_mm: f64,
    ) -> Result<Vector3<f64>> {
        let grid = SearchGrid::of(frame, self.config.search_step)?;
        // Neighbours `step` pixels apart: the same slope joins them.
        self.mark_on(frame, grid, hands, step_mm * grid.step as f64);
        let taken = std::mem::take(&mut self.taken);
        let found = self.automatic_masked(frame, &grid, Some(&taken));
        self.taken = taken;
        found
    }

    /// Marks the pixels connected to `hands` as [`Localizer::automatic_beside`] describes
    /// (on the search grid: a frame of more than [`MAX_SEARCH_POINTS`] pixels is marked on
    /// every few pixels); [`Localizer::marked_runs`] reads them.
    pub fn mark_connected(
        &mut self,
        frame: &DepthFrame,
        hands: &[&[Vector3<f64>]],
        step_mm: f64,
    ) -> Result<()> {
        let grid = SearchGrid::of(frame, 1)?;
        self.mark_on(frame, grid, hands, step_mm);
        Ok(())
    }

    /// [`Localizer::mark_connected`] on `grid`.
    fn mark_on(
        &mut self,
        frame: &DepthFrame,
        grid: SearchGrid,
        hands: &[&[Vector3<f64>]],
        step_mm: f64,
    ) {
        let (w, h) = (grid.w, grid.h);
        let unit = frame.depth_unit_mm;
        let mut taken = std::mem::take(&mut self.taken);
        taken.clear();
        taken.resize(grid.len(), 0);
        self.taken_grid = grid;
        self.stack.clear();
        for joints in hands {
            for j in joints.iter() {
                let Some(g) = seed_point(frame, &grid, j) else {
                    continue;
                };
                if taken[g] == 0 {
                    taken[g] = 1;
                    // The stack holds packed grid coordinates.
                    self.stack.push(pack(g % w, g / w));
                }
            }
        }
        let (dx, dy) = (grid.step, grid.step * grid.frame_w);
        while let Some(q) = self.stack.pop() {
            let (u, v) = unpack(q);
            let (i, pi) = (v * w + u, grid.pixel(u, v));
            let d = f64::from(frame.pixels[pi]) * unit;
            let mut visit = |j: usize, pj: usize, q: u32| {
                let p = frame.pixels[pj];
                if taken[j] == 0 && p != 0 && (f64::from(p) * unit - d).abs() <= step_mm {
                    taken[j] = 1;
                    self.stack.push(q);
                }
            };
            if u > 0 {
                visit(i - 1, pi - dx, q - 1);
            }
            if u + 1 < w {
                visit(i + 1, pi + dx, q + 1);
            }
            if v > 0 {
                visit(i - w, pi - dy, q - (1 << 16));
            }
            if v + 1 < h {
                visit(i + w, pi + dy, q + (1 << 16));
            }
        }
        self.taken = taken;
    }

    /// The pixels the last mark covers (each marked grid point's block), as runs of pixel
    /// indices `f(start, end)`, row by row.
    pub fn marked_runs(&self, mut f: impl FnMut(usize, usize)) {
        let g = &self.taken_grid;
        for gv in 0..g.h {
            let row = &self.taken[gv * g.w..(gv + 1) * g.w];
            let mut gu = 0;
            while gu < g.w {
                if row[gu] == 0 {
                    gu += 1;
                    continue;
                }
                let first = gu;
                while gu < g.w && row[gu] != 0 {
                    gu += 1;
                }
                let (u0, u1) = (first * g.step, (gu * g.step).min(g.frame_w));
                for v in gv * g.step..((gv + 1) * g.step).min(g.frame_h) {
                    f(v * g.frame_w + u0, v * g.frame_w + u1);
                }
            }
        }
    }

    /// Whether the last [`Localizer::mark_connected`] marked pixel (u, v) (its grid point).
    pub fn marked_at(&self, u: usize, v: usize) -> bool {
        let g = &self.taken_grid;
        u < g.frame_w && self.taken.get(g.point_of(u, v)).is_some_and(|&m| m != 0)
    }

    /// Whether any of `joints` seeds a pixel the last [`Localizer::mark_connected`] marked
    /// (the hands marked and these joints' hand are one region: they touch).
    pub fn marked_reaches(&self, frame: &DepthFrame, joints: &[Vector3<f64>]) -> bool {
        (frame.width(), frame.height()) == (self.taken_grid.frame_w, self.taken_grid.frame_h)
            && joints
                .iter()
                .filter_map(|j| seed_point(frame, &self.taken_grid, j))
                .any(|g| self.taken.get(g).is_some_and(|&m| m != 0))
    }

    /// Automatic, with the grid points where `skip` is non-zero left out.
    fn automatic_masked(
        &mut self,
        frame: &DepthFrame,
        grid: &SearchGrid,
        skip: Option<&[u8]>,
    ) -> Result<Vector3<f64>> {
        let (w, h) = (grid.w, grid.h);
        let unit = frame.depth_unit_mm;
        let out = |g: usize| skip.is_some_and(|m| m[g] != 0);
        // The nearest depth with support: the smallest raw value d with `min_support_px`
        // pixels in [d, d + 10 mm], from a histogram of the raw values (no sort).
        // The histogram is all zero between calls (each user clears what it filled).
        self.histogram.resize(1 << 16, 0);
        let mut valid = 0usize;
        let histogram = &mut self.histogram;
        grid.for_each(frame, |g, p| {
            if p != 0 && !out(g) {
                histogram[p as usize] += 1;
                valid += 1;
            }
        });
        if valid == 0 {
            return Err(LocalizeError::EmptyFrame);
        }
        // Each grid point stands for step² pixels.
        let need = self
            .config
            .min_support_px
            .div_ceil(grid.step * grid.step)
            .min(valid) as u32;
        // At most the whole histogram, whatever the unit (a tiny unit would overflow the sum).
        let window = ((10.0 / unit).round().min(65536.0) as usize).max(1);
        let first = self
            .histogram
            .iter()
            .position(|&c| c > 0)
            .expect("valid > 0");
        let mut in_window: u32 = self.histogram[first..first.saturating_add(window).min(1 << 16)]
            .iter()
            .sum();
        let mut d = first;
        while in_window < need && d + window < (1 << 16) {
            in_window = in_window - self.histogram[d] + self.histogram[d + window];
            d += 1;
        }
        let near_raw = if in_window < need {
            first
        } else {
            // The window's nearest measured value.
            (d..d + window)
                .find(|&i| self.histogram[i] > 0)
                .unwrap_or(d)
        };
        self.histogram.fill(0);
        let near = near_raw as f64 * unit;
        if near > self.config.max_hand_depth_mm {
            return Err(LocalizeError::BeyondRange {
                near_mm: near,
                max_mm: self.config.max_hand_depth_mm,
            });
        }
        let far = near + self.config.band_mm;
        // The band [near, far] and the seeds' [near, near + 10 mm] in raw values: the
        // largest raw value whose depth is within (the depth grows with the raw value).
        let last_within = |mm: f64| {
            let within = |r: u32| f64::from(r) * unit <= mm;
            let mut r = (mm / unit).floor().clamp(0.0, 65535.0) as u32;
            while r < 65535 && within(r + 1) {
                r += 1;
            }
            while r > 0 && !within(r) {
                r -= 1;
            }
            r as u16
        };
        let (band_hi, seed_hi) = (last_within(far), last_within(near + 10.0));
        let band_lo = near_raw.max(1) as u16;

        // Region: 4-connected points inside the band, grown from the points at the nearest
        // depth (all seeds, so a noisy hand stays one region).
        self.mask.clear();
        self.mask.resize(grid.len(), 0);
        self.seeds.clear();
        let (mask, seeds) = (&mut self.mask, &mut self.seeds);
        grid.for_each(frame, |g, p| {
            if p >= band_lo && p <= band_hi && !out(g) {
                mask[g] = 1;
                if p <= seed_hi {
                    mask[g] = 2;
                    seeds.push(g as u32);
                }
            }
        });
        // Keep the largest seeded component: flood from each seed not yet visited. The
        // buffers are moved out and back (with their capacity), not reallocated.
        let mut best_points = std::mem::take(&mut self.best);
        best_points.clear();
        self.best_grid = *grid;
        let seeds = std::mem::take(&mut self.seeds);
        for &seed in &seeds {
            if self.mask[seed as usize] == 3 {
                continue;
            }
            self.points.clear();
            self.stack.clear();
            let seed = seed as usize;
            // Grid coordinates on the stack, the frame pixel's in the region.
            self.stack.push(pack(seed % w, seed / w));
            self.mask[seed] = 3;
            while let Some(q) = self.stack.pop() {
                let (u, v) = unpack(q);
                let i = v * w + u;
                self.points.push(pack(u * grid.step, v * grid.step));
                let visit = |j: usize, q: u32, stack: &mut Vec<u32>, mask: &mut Vec<u8>| {
                    if mask[j] == 1 || mask[j] == 2 {
                        mask[j] = 3;
                        stack.push(q);
                    }
                };
                if u > 0 {
                    visit(i - 1, q - 1, &mut self.stack, &mut self.mask);
                }
                if u + 1 < w {
                    visit(i + 1, q + 1, &mut self.stack, &mut self.mask);
                }
                if v > 0 {
                    visit(i - w, q - (1 << 16), &mut self.stack, &mut self.mask);
                }
                if v + 1 < h {
                    visit(i + w, q + (1 << 16), &mut self.stack, &mut self.mask);
                }
            }
            if self.points.len() > best_points.len() {
                std::mem::swap(&mut best_points, &mut self.points);
            }
        }
        self.seeds = seeds;
        self.best_xyz.clear();
        if best_points.is_empty() {
            self.best = best_points;
            return Err(LocalizeError::EmptyFrame);
        }
        if best_points.len() <= MAX_CACHED_POINTS {
            self.best_xyz
                .extend(best_points.iter().map(|&q| pixel_xyz(frame, q)));
        }
        let c = if self.best_xyz.is_empty() {
            self.centre_of(|| best_points.iter().map(|&q| pixel_xyz(frame, q)))
        } else {
            self.centre_of(|| self.best_xyz.iter().copied())
        };
        self.best = best_points;
        Ok(c)
    }

    /// The centre of a region (its camera points, `points()` each time): start at its nearest
    /// point and move to the mean of its points within the hand radius, a few times (the
    /// forearm behind stays out).
    fn centre_of<I: Iterator<Item = Vector3<f64>>>(&self, points: impl Fn() -> I) -> Vector3<f64> {
        let nearest = points()
            .min_by(|a, b| a.z.total_cmp(&b.z))
            .expect("non-empty");
        let r2 = self.config.hand_radius_mm.powi(2);
        let mut c = nearest;
        for _ in 0..10 {
            let (mut sum, mut n) = (Vector3::zeros(), 0usize);
            for p in points() {
                if (p - c).norm_squared() <= r2 {
                    sum += p;
                    n += 1;
                }
            }
            let next = sum / n.max(1) as f64;
            let moved = (next - c).norm();
            c = next;
            if moved < 0.5 {
                break;
            }
        }
        c
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::Intrinsics;

    /// A frame with a square "hand" at 600–610 mm in front of a wall at 1000 mm.
    fn hand_and_wall() -> DepthFrame {
        let mut f = DepthFrame::empty(Intrinsics::ICVL, 1.0);
        f.pixels.fill(1000);
        for v in 100..140 {
            for u in 140..180 {
                f.pixels[v * 320 + u] = 600 + ((u + v) % 11) as u16;
            }
        }
        f
    }

    #[test]
    fn a_wall_spreads_beyond_a_hand_and_a_hand_does_not() {
        let mut wall = DepthFrame::empty(Intrinsics::ICVL, 1.0);
        wall.pixels.fill(800);
        let mut loc = Localizer::new(LocalizeConfig::default());
        let c = loc.automatic(&wall).unwrap();
        assert!(
            loc.spread_beyond_hand(&wall, &c) > 0.5,
            "{}",
            loc.spread_beyond_hand(&wall, &c)
        );
        let hand = hand_and_wall();
        let c = loc.automatic(&hand).unwrap();
        assert_eq!(loc.spread_beyond_hand(&hand, &c), 0.0);
    }

    #[test]
    fn a_box_takes_the_depth_cluster_of_the_hand_not_the_wall() {
        let f = hand_and_wall();
        let mut loc = Localizer::new(LocalizeConfig::default());
        // The box holds more wall than hand.
        let b = PixelBox {
            u0: 120.0,
            v0: 80.0,
            u1: 200.0,
            v1: 160.0,
        };
        let com = loc.centre_from_box(&f, &b).unwrap();
        let mean_hand: f64 = (100..140)
            .flat_map(|v| (140..180).map(move |u| 600.0 + ((u + v) % 11) as f64))
            .sum::<f64>()
            / 1600.0;
        assert!((com.z - mean_hand).abs() < 1e-9, "{}", com.z);
        let c = f.intrinsics.xyz_to_uvd(&com);
        assert!((c.x - 160.0).abs() < 1e-9 && (c.y - 120.0).abs() < 1e-9);
        // Joints at the wall's depth pick the wall's cluster instead.
        let joints = [
            f.intrinsics.uvd_to_xyz(130.0, 90.0, 990.0),
            f.intrinsics.uvd_to_xyz(190.0, 150.0, 1000.0),
        ];
        let com = loc.centre_from_joints(&f, &joints).unwrap();
        assert_eq!(com.z, 1000.0);
        // An empty box is an error, not a panic.
        let empty = DepthFrame::empty(Intrinsics::ICVL, 1.0);
        assert!(matches!(
            loc.centre_from_box(&empty, &b),
            Err(LocalizeError::EmptyBox { .. })
        ));
    }

    #[test]
    fn one_localizer_gives_the_same_answers_in_any_order() {
        let f = hand_and_wall();
        let joints = [
            f.intrinsics.uvd_to_xyz(150.0, 110.0, 605.0),
            f.intrinsics.uvd_to_xyz(170.0, 130.0, 610.0),
        ];
        let b = PixelBox {
            u0: 120.0,
            v0: 80.0,
            u1: 200.0,
            v1: 160.0,
        };
        let fresh_joints = Localizer::default()
            .centre_from_joints(&f, &joints)
            .unwrap();
        let fresh_box = Localizer::default().centre_from_box(&f, &b).unwrap();
        let fresh_auto = Localizer::default().automatic(&f).unwrap();
        let mut loc = Localizer::default();
        for _ in 0..2 {
            assert_eq!(loc.automatic(&f).unwrap(), fresh_auto);
            assert_eq!(loc.centre_from_joints(&f, &joints).unwrap(), fresh_joints);
            assert_eq!(loc.centre_from_box(&f, &b).unwrap(), fresh_box);
        }
    }

    #[test]
    fn automatic_finds_the_nearest_object() {
        let f = hand_and_wall();
        let com = Localizer::new(LocalizeConfig::default())
            .automatic(&f)
            .unwrap();
        let c = f.intrinsics.xyz_to_uvd(&com);
        assert!(
            (c.x - 159.5).abs() < 1.0 && (c.y - 119.5).abs() < 1.0,
            "{c:?}"
        );
        assert!(com.z > 600.0 && com.z < 611.0);
        assert_eq!(
            Localizer::default().automatic(&DepthFrame::empty(Intrinsics::ICVL, 1.0)),
            Err(LocalizeError::EmptyFrame)
        );
    }

    #[test]
    fn nothing_within_hand_range_is_no_hand_not_a_pose() {
        let mut f = hand_and_wall();
        f.pixels.iter_mut().for_each(|p| *p = 2500);
        assert_eq!(
            Localizer::default().automatic(&f),
            Err(LocalizeError::BeyondRange {
                near_mm: 2500.0,
                max_mm: 2000.0
            })
        );
        f.pixels.iter_mut().for_each(|p| *p = 2000);
        assert!(
            Localizer::default().automatic(&f).is_ok(),
            "the edge is in range"
        );
    }

    #[test]
    fn an_empty_image_is_an_error_not_a_panic() {
        let k = Intrinsics {
            width: 0,
            height: 0,
            ..Intrinsics::ICVL
        };
        let f = DepthFrame::empty(k, 1.0);
        let zero = Err(LocalizeError::ZeroSize {
            width: 0,
            height: 0,
        });
        let mut loc = Localizer::default();
        assert_eq!(loc.automatic(&f), zero);
        let b = PixelBox {
            u0: 0.0,
            v0: 0.0,
            u1: 10.0,
            v1: 10.0,
        };
        assert_eq!(loc.centre_from_box(&f, &b), zero);
    }

    #[test]
    fn a_tiny_depth_unit_does_not_overflow_the_support_window() {
        let mut f = hand_and_wall();
        f.depth_unit_mm = 1e-20;
        // Every depth is then within nanometres of the camera: one region, a finite centre.
        let c = Localizer::default().automatic(&f).unwrap();
        assert!(c.iter().all(|x| x.is_finite()), "{c:?}");
    }

    #[test]
    fn automatic_keeps_its_buffers_between_frames() {
        let f = hand_and_wall();
        let mut loc = Localizer::default();
        // Two frames to warm up: the flood and best-region buffers swap, so each grows once.
        let first = loc.automatic(&f).unwrap();
        assert_eq!(loc.automatic(&f).unwrap(), first);
        let buffers = |l: &Localizer| {
            let mut regions = [
                (l.points.as_ptr() as usize, l.points.capacity()),
                (l.best.as_ptr() as usize, l.best.capacity()),
            ];
            regions.sort();
            (
                (l.stack.as_ptr() as usize, l.stack.capacity()),
                (l.seeds.as_ptr() as usize, l.seeds.capacity()),
                regions,
            )
        };
        let warm = buffers(&loc);
        assert!(warm.1 .1 > 0 && warm.2.iter().all(|r| r.1 > 0), "{warm:?}");
        for _ in 0..3 {
            assert_eq!(loc.automatic(&f).unwrap(), first);
            assert_eq!(buffers(&loc), warm, "a buffer grew or was replaced");
        }
    }

    #[test]
    fn a_frame_above_the_search_size_is_searched_on_a_grid_in_bounded_buffers() {
        // 4096×4096 (16 times the search's points): a wall at 900 mm and a 400×400 px square
        // "hand" at 500–506 mm.
        let k = Intrinsics {
            fx: 2000.0,
            fy: 2000.0,
            cx: 2048.0,
            cy: 2048.0,
            width: 4096,
            height: 4096,
        };
        let mut f = DepthFrame::empty(k, 1.0);
        f.pixels.fill(900);
        for v in 2000..2400 {
            for u in 1000..1400 {
                f.pixels[v * 4096 + u] = 500 + ((u + v) % 7) as u16;
            }
        }
        let mut loc = Localizer::default();
        let c = k.xyz_to_uvd(&loc.automatic(&f).unwrap());
        // Every 4th pixel of every 4th row: the square's points start at 1000 and 2000, so
        // their mean is 1.5 px before the square's centre.
        assert!(
            (c.x - 1198.0).abs() < 0.01 && (c.y - 2198.0).abs() < 0.01,
            "{c:?}"
        );
        assert!((c.z - 503.0).abs() < 0.5, "{c:?}");
        let bounded = |l: &Localizer| {
            [
                l.mask.capacity(),
                l.taken.capacity(),
                l.stack.capacity(),
                l.seeds.capacity(),
                l.points.capacity(),
                l.best.capacity(),
            ]
            .into_iter()
            .all(|n| n <= MAX_SEARCH_POINTS)
        };
        assert!(bounded(&loc));
        // Beside the hand: the whole wall, on the grid too, and it is no hand.
        let joints = [k.uvd_to_xyz(1200.0, 2200.0, 510.0)];
        let wall = loc.automatic_beside(&f, &[&joints], 15.0).unwrap();
        assert!((wall.z - 900.0).abs() < 1e-9, "{wall:?}");
        assert!(loc.spread_beyond_hand(&f, &wall) > 0.5);
        assert!(bounded(&loc));
        // Marked on the grid: each pixel answers by its grid point.
        assert!(loc.marked_at(1000, 2000) && loc.marked_at(1399, 2399));
        assert!(!loc.marked_at(999, 2000) && !loc.marked_at(1400, 2000) && !loc.marked_at(10, 10));
        assert!(loc.marked_reaches(&f, &joints));
        // A frame of the search's size is marked pixel by pixel.
        let small = hand_and_wall();
        let hand = [small.intrinsics.uvd_to_xyz(160.0, 120.0, 610.0)];
        loc.mark_connected(&small, &[&hand], 15.0).unwrap();
        assert_eq!(marked_pixels(&loc), square(140..180, 100..140, 320));
        // The huge frame's marks cover each marked point's 4×4 block: the square exactly.
        loc.mark_connected(&f, &[&joints], 15.0).unwrap();
        assert_eq!(marked_pixels(&loc), square(1000..1400, 2000..2400, 4096));
    }

    /// The pixels [`Localizer::marked_runs`] covers, sorted.
    fn marked_pixels(loc: &Localizer) -> Vec<usize> {
        let mut px = Vec::new();
        loc.marked_runs(|a, b| px.extend(a..b));
        px.sort_unstable();
        px
    }

    fn square(u: std::ops::Range<usize>, v: std::ops::Range<usize>, w: usize) -> Vec<usize> {
        v.flat_map(|v| u.clone().map(move |u| v * w + u)).collect()
    }

    #[test]
    fn a_search_beside_a_hand_skips_it_and_what_joins_it_but_finds_another() {
        // A near "hand" at 500 mm with an "arm" sloping away to 560 mm below it, and another
        // hand at 600 mm on the right; a wall at 1000 mm behind everything.
        let mut f = DepthFrame::empty(Intrinsics::ICVL, 1.0);
        f.pixels.fill(1000);
        for v in 60..100 {
            for u in 40..80 {
                f.pixels[v * 320 + u] = 500;
            }
        }
        for v in 100..220 {
            for u in 50..70 {
                f.pixels[v * 320 + u] = 500 + ((v - 100) / 2) as u16;
            }
        }
        for v in 100..140 {
            for u in 220..260 {
                f.pixels[v * 320 + u] = 600;
            }
        }
        let mut loc = Localizer::new(LocalizeConfig::default());
        let near = loc.automatic(&f).unwrap();
        assert!((near.z - 500.0).abs() < 30.0, "{near:?}");
        // The tracked hand: a few "joints" on the near square, 10 mm behind its surface.
        let k = f.intrinsics;
        let joints: Vec<Vector3<f64>> = [(50.0, 70.0), (70.0, 90.0), (60.0, 80.0)]
            .iter()
            .map(|&(u, v)| k.uvd_to_xyz(u, v, 510.0))
            .collect();
        let other = loc.automatic_beside(&f, &[&joints], 15.0).unwrap();
        assert!(
            (other.z - 600.0).abs() < 1e-9,
            "the arm went with the hand: {other:?}"
        );
        let c = k.xyz_to_uvd(&other);
        assert!((c.x - 239.5).abs() < 0.6, "{c:?}");
        assert_eq!(
            loc.spread_beyond_hand(&f, &other),
            0.0,
            "a hand-sized region"
        );
        // Both hands taken: the wall is what is left, and it spreads far beyond a hand.
        let right: Vec<Vector3<f64>> = vec![k.uvd_to_xyz(240.0, 120.0, 610.0)];
        let wall = loc.automatic_beside(&f, &[&joints, &right], 15.0).unwrap();
        assert!((wall.z - 1000.0).abs() < 1.0, "{wall:?}");
        assert!(loc.spread_beyond_hand(&f, &wall) > 0.5);
        // Joints that land on no measured pixel take nothing: the near hand again.
        let nowhere = vec![k.uvd_to_xyz(300.0, 10.0, 300.0)];
        let again = loc.automatic_beside(&f, &[&nowhere], 15.0).unwrap();
        assert!((again - near).norm() < 2.0, "{again:?} {near:?}");
        // The search visits every second pixel of every second row; on every pixel it finds
        // what the automatic localization finds.
        assert_eq!(loc.config.search_step, 2);
        loc.config.search_step = 1;
        assert_eq!(loc.automatic_beside(&f, &[&nowhere], 15.0).unwrap(), near);
        let every_pixel = loc.automatic_beside(&f, &[&joints], 15.0).unwrap();
        // Within a pixel (2.5 mm at 600 mm): the grid's points start half a block early.
        assert!(
            (every_pixel - other).norm() < 2.5,
            "{every_pixel:?} {other:?}"
        );
    }
}
