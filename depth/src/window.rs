//! The cascade's input planes: the crop pooled by 2 and by 4 ([`pool_depth2`]) and the
//! normalization windows sampled from them ([`sample_window`]), here instead of inside the
//! TorchScript graph (the estimator's "stages" models), and the same sampling for any affine
//! map ([`sample_affine`], the trainer's augmented windows, `training/kernels`).
//!
//! A window is the normalized frame `q = R_z(−α)(p − t)/s` seen through `px × px` pixels over
//! `window_mm`: output pixel (i, j) (row, column) samples the source image at the cube point
//! `p = s·R_z(α)·q + t`, bilinearly, over measured pixels only (normalized convolution:
//! depth × mask and the mask are interpolated separately and divided), and its depth becomes
//! `(z − t_z/h)/s` clipped to [−1, 1] (h = half the cube edge), background +1 where less than
//! half of what it interpolates was measured. This is
//! `training/kinehand_training/geometry.py`'s `normalize_window` — `affine_grid` as its
//! broadcast sum, then `grid_sample(bilinear, zeros, align_corners=False)` — written with the
//! same `f32` operations in the same order, so the two agree to the last bits or close to them
//! (`tests/estimator.rs` compares the whole staged cascade with the graph's).
//!
//! The output is cut into `patch × patch` patches on the way, in `pixel_unshuffle`'s layout:
//! channel `(row % patch)·patch + (column % patch)`, then rows and columns of patches.

/// Side of the input crops, pixels (DESIGN.md §3).
pub const INPUT_PX: usize = 176;
/// Values per input crop.
pub const INPUT_LEN: usize = INPUT_PX * INPUT_PX;
/// The crop pooled by 2: the ParamNet window's source.
pub const HALF_PX: usize = INPUT_PX / 2;
/// The crop pooled by 4: BoxNet's input and the Rot/ScaleNet windows' source.
pub const QUARTER_PX: usize = INPUT_PX / 4;

/// A value below this is a measured depth; background is +1 (the cascade's own threshold,
/// training/kinehand_training/geometry.py `pool_depth`).
pub const MEASURED_BELOW: f32 = (1.0f64 - 1e-3) as f32;

/// Average-pools an `n`×`n` depth image by 2 over measured pixels only, exactly as the
/// cascade's `pool_depth(x, 2)` (same sums in the same order, so the same bits): a 2×2 block
/// with fewer than 2 measured pixels is background (+1), else the mean of its measured ones.
/// Non-finite pixels count as not measured. `dst` holds (n/2)² values.
pub fn pool_depth2(src: &[f32], n: usize, dst: &mut [f32]) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has AVX2, checked just above.
        return unsafe { pool_depth2_avx2(src, n, dst) };
    }
    pool_depth2_body(src, n, dst)
}

/// [`pool_depth2`] built for AVX2 (eight `f32` lanes per register; the same operations, so the same bits).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn pool_depth2_avx2(src: &[f32], n: usize, dst: &mut [f32]) {
    pool_depth2_body(src, n, dst)
}

#[inline(always)]
fn pool_depth2_body(src: &[f32], n: usize, dst: &mut [f32]) {
    let m = n / 2;
    debug_assert!(src.len() >= n * n && dst.len() >= m * m);
    // Eight outputs at a time in plain arrays, so the compiler vectorizes the sums and the
    // division; the remainder one by one, with the same operations.
    const L: usize = 8;
    #[inline(always)]
    fn take(v: f32) -> (f32, f32) {
        // Written as "measured" so that NaN is not.
        if v < MEASURED_BELOW {
            (v, 1.0)
        } else {
            (0.0, 0.0)
        }
    }
    #[inline(always)]
    fn pool(top: &[f32], bottom: &[f32], i: usize) -> f32 {
        let (a, wa) = take(top[2 * i]);
        let (b, wb) = take(top[2 * i + 1]);
        let (c, wc) = take(bottom[2 * i]);
        let (d, wd) = take(bottom[2 * i + 1]);
        // (columns first, then rows: the graph's order of the strided sums)
        let depth = (a + b) + (c + d);
        let weight = (wa + wb) + (wc + wd);
        if weight < 2.0 {
            1.0
        } else {
            depth / weight
        }
    }
    for (j, out_row) in dst[..m * m].chunks_exact_mut(m).enumerate() {
        let top = &src[2 * j * n..2 * j * n + n];
        let bottom = &src[(2 * j + 1) * n..(2 * j + 1) * n + n];
        let full = m / L * L;
        for (g, out) in out_row[..full].chunks_exact_mut(L).enumerate() {
            let (t, b) = (
                &top[2 * L * g..2 * L * (g + 1)],
                &bottom[2 * L * g..2 * L * (g + 1)],
            );
            let v: [f32; L] = std::array::from_fn(|l| pool(t, b, l));
            out.copy_from_slice(&v);
        }
        for (i, out) in out_row.iter_mut().enumerate().skip(full) {
            *out = pool(top, bottom, i);
        }
    }
}

/// Where a window lies and how its depths are mapped: the cascade's estimates so far.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WindowPose {
    /// t (cube frame, mm): the window's centre and depth reference.
    pub t_mm: [f32; 3],
    /// α_z, rad: the window is rotated by it.
    pub alpha_rad: f32,
    /// s: the window's size and depth scale are multiplied by it.
    pub scale: f32,
}

impl WindowPose {
    /// No normalization yet: t = 0, α = 0, s = 1.
    pub const IDENTITY: WindowPose = WindowPose {
        t_mm: [0.0; 3],
        alpha_rad: 0.0,
        scale: 1.0,
    };
}

/// The fixed geometry of a window.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WindowShape {
    /// Output side, pixels.
    pub px: usize,
    /// Patch side the output is cut into (1: plain rows).
    pub patch: usize,
    /// Half the cube edge, mm (the source image spans ±half_mm).
    pub half_mm: f32,
    /// The window's edge at s = 1, mm.
    pub window_mm: f32,
}

/// A source image split for sampling: per pixel (depth × measured, measured) — the two
/// channels `grid_sample` interpolates — inside a border of one zero pixel, so that the four
/// corners of any sample whose top-left corner lies in [−1, n − 1]² are read without bounds
/// tests (`zeros` padding). Built once per image, read by its windows.
#[derive(Debug, Clone, Default)]
pub struct SourcePlanes {
    n: usize,
    /// (n + 2)² pairs, row-major, pixel (x, y) at (y + 1)·(n + 2) + x + 1.
    cells: Vec<[f32; 2]>,
}

impl SourcePlanes {
    /// Splits the `n × n` image `src` (values z/h, +1 background; non-finite values count as
    /// not measured), reusing the buffer.
    pub fn fill(&mut self, src: &[f32], n: usize) {
        let w = n + 2;
        self.n = n;
        // Every cell is written below (the border zero, the inside from `src`), so the
        // buffer is not cleared first: a memset of the whole grid was an eighth of a fill and
        // a 64-pixel window's instructions (callgrind, depth's `windows` example).
        self.cells.resize(w * w, [0.0; 2]);
        self.cells[..w].fill([0.0; 2]);
        self.cells[(w - 1) * w..].fill([0.0; 2]);
        for (row, dst) in src[..n * n]
            .chunks_exact(n)
            .zip(self.cells[w..].chunks_exact_mut(w))
        {
            dst[0] = [0.0; 2];
            dst[w - 1] = [0.0; 2];
            for (&v, d) in row.iter().zip(&mut dst[1..=n]) {
                // Written as "measured" so that NaN is not.
                let m = v < MEASURED_BELOW;
                *d = if m { [v, 1.0] } else { [0.0, 0.0] };
            }
        }
    }
}

/// `floor` for the sampling coordinates, without a libm call on targets without SSE4.1:
/// truncation, one down for negative non-integers. The coordinate is first clamped to
/// ±2²⁰ (far outside every image: such samples read nothing either way), which also lets the
/// compiler drop the saturation of `as i32`.
#[inline(always)]
fn floor(x: f32) -> (f32, i32) {
    const FAR: f32 = 1_048_576.0;
    let x = x.clamp(-FAR, FAR);
    let t = x as i32;
    let f = t as f32;
    if f > x {
        (f - 1.0, t - 1)
    } else {
        (f, t)
    }
}

/// Lanes of a window row computed together (the arithmetic vectorizes; the four corner reads
/// per sample stay scalar).
const LANES: usize = 8;

/// An affine sampling: output pixel (i, j), at normalized coordinates (x_j, y_i) ∈ [−1, 1]²
/// (pixel centres), samples the source at `(θ₀₀x + θ₀₁y + θ₀₂, θ₁₀x + θ₁₁y + θ₁₂)` in the
/// source's normalized coordinates (`affine_grid`'s θ), and its depth v becomes
/// `(v − offset)/gain` clipped to [−1, 1].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Affine {
    /// `affine_grid`'s θ, rows first.
    pub theta: [f32; 6],
    pub offset: f32,
    pub gain: f32,
}

impl Affine {
    /// The window of `pose`: θ = [R_z(α)·k | t_xy/h] with k = s·(window/2)/h
    /// (`normalize_theta`), depths re-centred on t_z/h and divided by s.
    pub fn of_pose(pose: &WindowPose, shape: &WindowShape) -> Affine {
        let (c, sn) = (pose.alpha_rad.cos(), pose.alpha_rad.sin());
        let k = pose.scale * (0.5 * shape.window_mm) / shape.half_mm;
        Affine {
            theta: [
                c * k,
                -sn * k,
                pose.t_mm[0] / shape.half_mm,
                sn * k,
                c * k,
                pose.t_mm[1] / shape.half_mm,
            ],
            offset: pose.t_mm[2] / shape.half_mm,
            gain: pose.scale,
        }
    }
}

/// Samples the window of `pose` from `src` (the planes of an image in the cube image's
/// conventions: values z/h in [−1, 1], +1 background) into `out` (`px²` values in patch
/// layout).
pub fn sample_window(src: &SourcePlanes, pose: &WindowPose, shape: &WindowShape, out: &mut [f32]) {
    sample_affine(
        src,
        &Affine::of_pose(pose, shape),
        shape.px,
        shape.patch,
        out,
    )
}

/// Samples `src` through `map` into `out` (`px²` values, cut into `patch × patch` patches;
/// `px` a multiple of `patch`, at most [`MAX_PX`]). A map with a non-finite number
/// gives background.
pub fn sample_affine(src: &SourcePlanes, map: &Affine, px: usize, patch: usize, out: &mut [f32]) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has AVX2, checked just above.
        return unsafe { sample_affine_avx2(src, map, px, patch, out) };
    }
    sample_affine_body(src, map, px, patch, out)
}

/// [`sample_affine`] built for AVX2 (eight `f32` lanes per register; the same operations, so the same bits).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn sample_affine_avx2(src: &SourcePlanes, map: &Affine, px: usize, patch: usize, out: &mut [f32]) {
    sample_affine_body(src, map, px, patch, out)
}

#[inline(always)]
fn sample_affine_body(src: &SourcePlanes, map: &Affine, px: usize, patch: usize, out: &mut [f32]) {
    let n = src.n;
    debug_assert!(out.len() >= px * px && px % patch == 0 && px <= MAX_PX);
    let [t00, t01, t02, t10, t11, t12] = map.theta;
    let (offset, gain) = (map.offset, map.gain);
    if ![t00, t01, t02, t10, t11, t12, offset, gain]
        .iter()
        .all(|v| v.is_finite())
    {
        // Nothing to sample: background (the estimator reports the non-finite estimate).
        out[..px * px].fill(1.0);
        return;
    }
    // grid_sample's unnormalize for align_corners=False: (g + 1)·(n/2) − 0.5.
    let half_n = n as f32 / 2.0;
    let layout = PatchLayout::new(px, patch);
    // affine_grid's base coordinates: pixel centres in [−1, 1].
    let mut xs = [0f32; MAX_PX];
    for (i, x) in xs[..px].iter_mut().enumerate() {
        *x = (i as f32 * 2.0 + 1.0) / px as f32 - 1.0;
    }
    for i in 0..px {
        let (row_x, row_y) = (xs[i] * t01 + t02, xs[i] * t11 + t12);
        let row = layout.row(i);
        for j0 in (0..px).step_by(LANES) {
            let mut z = [0f32; LANES];
            let mut w = [0f32; LANES];
            let mut nn = [0f32; LANES];
            let mut ix = [0i32; LANES];
            let mut iy = [0i32; LANES];
            for l in 0..LANES {
                let gx = row_x + xs[j0 + l] * t00;
                let gy = row_y + xs[j0 + l] * t10;
                let x = (gx + 1.0) * half_n - 0.5;
                let y = (gy + 1.0) * half_n - 0.5;
                let (x0, xi) = floor(x);
                let (y0, yi) = floor(y);
                w[l] = x - x0;
                nn[l] = y - y0;
                ix[l] = xi;
                iy[l] = yi;
            }
            let mut depth = [0f32; LANES];
            let mut weight = [0f32; LANES];
            let stride = n + 2;
            for l in 0..LANES {
                // Corners beyond the border: all four outside the image, nothing sampled.
                if (ix[l] + 1) as u32 as usize > n || (iy[l] + 1) as u32 as usize > n {
                    continue;
                }
                let (e, s) = (1.0 - w[l], 1.0 - nn[l]);
                let (nw, ne, sw, se) = (s * e, s * w[l], nn[l] * e, nn[l] * w[l]);
                let k = (iy[l] + 1) as usize * stride + (ix[l] + 1) as usize;
                // One bounds test for the four corners (the slice's length is known).
                let c4 = &src.cells[k..k + stride + 2];
                let ([a, ma], [b, mb]) = (c4[0], c4[1]);
                let ([cc, mc], [d, md]) = (c4[stride], c4[stride + 1]);
                depth[l] = a * nw + b * ne + cc * sw + d * se;
                weight[l] = ma * nw + mb * ne + mc * sw + md * se;
            }
            for l in 0..LANES {
                let v = depth[l] / weight[l].max(1e-6);
                let zz = (v - offset) / gain;
                z[l] = if weight[l] < 0.5 {
                    1.0
                } else {
                    zz.clamp(-1.0, 1.0)
                };
            }
            // (the last group of a side that is not a multiple of LANES: its lanes beyond the
            // side sampled harmlessly, not written)
            for (l, &v) in z.iter().enumerate().take(px - j0) {
                out[row + layout.column(j0 + l)] = v;
            }
        }
    }
}

/// Largest window side [`sample_window`] takes (the manifest check keeps to it).
pub const MAX_PX: usize = 256;

/// Where pixel (i, j) of a `px × px` image goes when cut into `patch × patch` patches
/// (`pixel_unshuffle`): `((i % p)·p + j % p)·side² + (i / p)·side + j / p` with side = px/p,
/// split into a row part and a column part so that no division runs per pixel.
struct PatchLayout {
    patch: usize,
    side: usize,
    columns: [u32; MAX_PX],
}

impl PatchLayout {
    fn new(px: usize, patch: usize) -> Self {
        let side = px / patch;
        let mut columns = [0u32; MAX_PX];
        for (j, c) in columns[..px].iter_mut().enumerate() {
            *c = ((j % patch) * side * side + j / patch) as u32;
        }
        PatchLayout {
            patch,
            side,
            columns,
        }
    }

    #[inline(always)]
    fn row(&self, i: usize) -> usize {
        (i % self.patch) * self.patch * self.side * self.side + (i / self.patch) * self.side
    }

    #[inline(always)]
    fn column(&self, j: usize) -> usize {
        self.columns[j] as usize
    }
}

/// Copies an `n × n` image into `out` cut into `patch × patch` patches (`pixel_unshuffle`).
pub fn cut_into_patches(src: &[f32], n: usize, patch: usize, out: &mut [f32]) {
    debug_assert!(n % patch == 0 && n <= MAX_PX && src.len() >= n * n && out.len() >= n * n);
    if patch == 1 {
        out[..n * n].copy_from_slice(&src[..n * n]);
        return;
    }
    let layout = PatchLayout::new(n, patch);
    for (i, row) in src[..n * n].chunks_exact(n).enumerate() {
        let r = layout.row(i);
        for (j, &v) in row.iter().enumerate() {
            out[r + layout.column(j)] = v;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn shape(px: usize, patch: usize) -> WindowShape {
        WindowShape {
            px,
            patch,
            half_mm: 150.0,
            window_mm: 128.0 * 300.0 / 176.0,
        }
    }

    #[test]
    fn patches_follow_pixel_unshuffle() {
        // 4×4 image of its own indices, patches of 2: channel (r%2)*2 + c%2 holds the
        // pixels at that offset, in row order.
        let src: Vec<f32> = (0..16).map(|v| v as f32).collect();
        let mut out = vec![0.0; 16];
        cut_into_patches(&src, 4, 2, &mut out);
        #[rustfmt::skip]
        let want = [0., 2., 8., 10.,  1., 3., 9., 11.,  4., 6., 12., 14.,  5., 7., 13., 15.];
        assert_eq!(out, want);
    }

    fn planes(src: &[f32], n: usize) -> SourcePlanes {
        let mut p = SourcePlanes::default();
        p.fill(src, n);
        p
    }

    #[test]
    fn floor_is_floor() {
        for x in [-3.5f32, -3.0, -0.25, -0.0, 0.0, 0.75, 2.0, 7.999, -1e6, 1e6] {
            assert_eq!(floor(x).0, x.floor(), "{x}");
            assert_eq!(floor(x).1, x.floor() as i32, "{x}");
        }
    }

    #[test]
    fn a_constant_depth_is_recentred_and_rescaled() {
        // A measured plane at z/h = 0.2: the window at t_z = 30 mm (0.2 h), s = 2 sees
        // (0.2 − 0.2)/2 = 0 inside the image; sampled wholly outside it is background.
        let n = 44;
        let src = planes(&vec![0.2f32; n * n], n);
        let mut out = vec![9.0; 32 * 32];
        let pose = WindowPose {
            t_mm: [0.0, 0.0, 30.0],
            alpha_rad: 0.3,
            scale: 0.5,
        };
        sample_window(&src, &pose, &shape(32, 1), &mut out);
        assert!(out.iter().all(|&v| v.abs() < 1e-6), "{:?}", &out[..4]);
        let away = WindowPose {
            t_mm: [400.0, 0.0, 0.0],
            ..WindowPose::IDENTITY
        };
        sample_window(&src, &away, &shape(32, 4), &mut out);
        assert!(out.iter().all(|&v| v == 1.0));
    }

    #[test]
    fn planes_reused_for_another_image_sample_as_fresh_ones_do() {
        // The buffer is not cleared between fills: its border and inside must still be the
        // new image's, after a larger image and after a smaller one.
        let image = |n: usize, k: usize| -> Vec<f32> {
            (0..n * n)
                .map(|i| {
                    if (i + k) % 5 == 0 {
                        1.0
                    } else {
                        ((i * 7 + k) % 11) as f32 / 20.0 - 0.25
                    }
                })
                .collect()
        };
        let pose = WindowPose {
            t_mm: [30.0, -10.0, 5.0],
            alpha_rad: 0.4,
            scale: 1.6,
        };
        let shape = shape(32, 1);
        let mut reused = planes(&image(88, 1), 88);
        for (n, k) in [(44, 2), (88, 3), (20, 4)] {
            reused.fill(&image(n, k), n);
            let (mut a, mut b) = (vec![0.0; 32 * 32], vec![0.0; 32 * 32]);
            sample_window(&reused, &pose, &shape, &mut a);
            sample_window(&planes(&image(n, k), n), &pose, &shape, &mut b);
            assert_eq!(a, b, "{n}");
            assert!(a.contains(&1.0) && a.iter().any(|&v| v < 1.0));
        }
    }

    #[test]
    fn a_non_finite_pose_gives_background_not_a_panic() {
        let src = planes(&vec![0.1f32; 44 * 44], 44);
        let mut out = vec![0.0; 64 * 64];
        let pose = WindowPose {
            t_mm: [f32::NAN, 0.0, 0.0],
            alpha_rad: f32::INFINITY,
            scale: 1.0,
        };
        sample_window(&src, &pose, &shape(64, 4), &mut out);
        assert!(out.iter().all(|&v| v == 1.0));
    }
}
