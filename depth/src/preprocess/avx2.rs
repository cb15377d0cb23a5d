//! The pixel scan on AVX2 intrinsics: four camera pixels per register of `f64`, with no branch
//! per pixel. It does exactly the `f64` operations of [`Preprocessor::scan_pixels`] (add,
//! multiply, subtract, compare; no fused multiply-add), so the z-buffer is the same to the bit
//! (`the_avx2_scan_equals_the_scalar_scan` checks it).
//!
//! Why intrinsics: the compiler's vectorization of the lane arrays kept the float-to-integer
//! conversions and the masks scalar (Rust's saturating `as` and `bool` lanes) and spilled the
//! lanes to the stack: about 840 instructions per group of eight pixels (callgrind,
//! `examples/preprocess_tracked`).

use super::{CellBox, Preprocessor, Scan};
use std::arch::x86_64::*;

/// Pixels per register.
const LANES: usize = 4;
/// Pixels tested at once for the depth band before any lane is worked out: most of the
/// scan box is empty or far.
const BLOCK: usize = 32;

/// [`Preprocessor::scan_pixels`] on AVX2: the same result.
///
/// # Safety
/// The CPU must have AVX2.
#[target_feature(enable = "avx2")]
pub(super) unsafe fn scan_pixels(p: &mut Preprocessor, s: &Scan) -> CellBox {
    let in_band = |raw: u16| raw.wrapping_sub(s.raw_lo) <= s.band;
    let half = _mm256_set1_pd(s.half);
    let ps_inv = _mm256_set1_pd(s.ps_inv);
    let abs_bits = _mm256_castsi256_pd(_mm256_set1_epi64x(i64::MAX));
    let unit = _mm256_set1_pd(s.unit);
    let footprint_per_mm = _mm256_set1_pd(s.footprint_per_mm);
    let one = _mm256_set1_pd(1.0);
    let zero = _mm256_setzero_pd();
    let last = _mm256_set1_pd((s.n - 1) as f64);
    let infinity = _mm256_set1_pd(f64::INFINITY);
    let raw_lo = _mm_set1_epi16(s.raw_lo as i16);
    let band = _mm_set1_epi16(s.band as i16);
    let row_cells = _mm_set1_epi32((s.n + 2) as i32);
    let ones = _mm_set1_epi32(1);
    let all_bits = _mm_set1_epi32(-1);
    // The even 32-bit halves: a 64-bit lane mask as four 32-bit ones.
    let evens = _mm256_setr_epi32(0, 2, 4, 6, 0, 0, 0, 0);
    let (rcx, rcy, rcz) = (
        _mm256_set1_pd(s.r_com.x),
        _mm256_set1_pd(s.r_com.y),
        _mm256_set1_pd(s.r_com.z),
    );
    // The box of the inside lanes' cells, per lane (unsigned min and max; folded at the end).
    let (mut lo_i, mut hi_i) = (all_bits, _mm_setzero_si128());
    let (mut lo_j, mut hi_j) = (all_bits, _mm_setzero_si128());
    let mut splats = CellBox::EMPTY;
    for v in (s.v0..=s.v1).step_by(s.stride) {
        let row = &s.pixels[v * s.width + s.u0..=v * s.width + s.u1];
        let row_dir = s.r1 * ((v as f64 - s.cy) * s.fy_inv) + s.r2;
        let (dx, dy, dz) = (
            _mm256_set1_pd(row_dir.x),
            _mm256_set1_pd(row_dir.y),
            _mm256_set1_pd(row_dir.z),
        );
        for (b, block) in row.chunks(BLOCK).enumerate() {
            if !block.iter().fold(false, |acc, &raw| acc | in_band(raw)) {
                continue;
            }
            for (g, group) in block.chunks(LANES).enumerate() {
                let base = b * BLOCK + g * LANES;
                let raw = if let Ok(four) = <&[u16; LANES]>::try_from(group) {
                    _mm_loadl_epi64(four.as_ptr().cast())
                } else {
                    // The row's last pixels: the lanes past its end hold raw 0, below the band.
                    let mut four = [0u16; LANES];
                    four[..group.len()].copy_from_slice(group);
                    _mm_loadl_epi64(four.as_ptr().cast())
                };
                // In the band: raw − lo ≤ band, unsigned 16-bit.
                let t = _mm_sub_epi16(raw, raw_lo);
                let band16 = _mm_cmpeq_epi16(_mm_min_epu16(t, band), t);
                if _mm_movemask_epi8(band16) & 0xff == 0 {
                    continue;
                }
                let d = _mm256_mul_pd(_mm256_cvtepi32_pd(_mm_cvtepu16_epi32(raw)), unit);
                let coordinate = |ray: &[f64], dir: __m256d, rc: __m256d| {
                    let a = _mm256_loadu_pd(ray[base..base + LANES].as_ptr());
                    _mm256_sub_pd(_mm256_mul_pd(_mm256_add_pd(a, dir), d), rc)
                };
                let cx = coordinate(&p.ray_x[0], dx, rcx);
                let cy = coordinate(&p.ray_x[1], dy, rcy);
                let cz = coordinate(&p.ray_x[2], dz, rcz);
                // |c| < half, ordered: a NaN point is outside.
                let within =
                    |c: __m256d| _mm256_cmp_pd::<_CMP_LT_OQ>(_mm256_and_pd(c, abs_bits), half);
                let mut inside = _mm256_and_pd(
                    _mm256_castsi256_pd(_mm256_cvtepi16_epi64(band16)),
                    _mm256_and_pd(within(cx), _mm256_and_pd(within(cy), within(cz))),
                );
                if s.stride > 1 {
                    let keep: [i64; LANES] =
                        std::array::from_fn(|l| -i64::from((base + l) % s.stride == 0));
                    inside = _mm256_and_pd(inside, _mm256_loadu_pd(keep.as_ptr().cast()));
                }
                if _mm256_movemask_pd(inside) == 0 {
                    continue;
                }
                let footprint = _mm256_mul_pd(d, footprint_per_mm);
                let wide = _mm256_and_pd(inside, _mm256_cmp_pd::<_CMP_GT_OQ>(footprint, one));
                let narrow = _mm256_andnot_pd(wide, inside);
                // +∞ outside the lanes that store one cell: it leaves any cell as it was.
                let z = _mm256_cvtpd_ps(_mm256_blendv_pd(infinity, cz, narrow));
                // Grid cells; clamped to the grid first (an outside lane lands anywhere, a
                // NaN on 0), which changes nothing for the inside lanes, whose (c + half)·ps_inv
                // lies in [0, n] and whose cell is min(⌊g⌋, n − 1) either way.
                let cell = |c: __m256d| {
                    let g = _mm256_mul_pd(_mm256_add_pd(c, half), ps_inv);
                    _mm256_cvttpd_epi32(_mm256_min_pd(_mm256_max_pd(g, zero), last))
                };
                let (gi, gj) = (cell(cx), cell(cy));
                let at = _mm_add_epi32(
                    _mm_mullo_epi32(_mm_add_epi32(gj, ones), row_cells),
                    _mm_add_epi32(gi, ones),
                );
                let mut at4 = [0u32; LANES];
                let mut z4 = [0f32; LANES];
                _mm_storeu_si128(at4.as_mut_ptr().cast(), at);
                _mm_storeu_ps(z4.as_mut_ptr(), z);
                let cells = &mut p.zbuf.cells;
                for l in 0..LANES {
                    let c = &mut cells[at4[l] as usize];
                    *c = if z4[l] < *c { z4[l] } else { *c };
                }
                let inside32 = _mm256_castsi256_si128(_mm256_permutevar8x32_epi32(
                    _mm256_castpd_si256(inside),
                    evens,
                ));
                lo_i = _mm_min_epu32(lo_i, _mm_blendv_epi8(all_bits, gi, inside32));
                hi_i = _mm_max_epu32(hi_i, _mm_and_si128(gi, inside32));
                lo_j = _mm_min_epu32(lo_j, _mm_blendv_epi8(all_bits, gj, inside32));
                hi_j = _mm_max_epu32(hi_j, _mm_and_si128(gj, inside32));
                let wide_lanes = _mm256_movemask_pd(wide);
                if wide_lanes != 0 {
                    let lanes = |c: __m256d| {
                        let mut a = [0f64; LANES];
                        _mm256_storeu_pd(a.as_mut_ptr(), c);
                        a
                    };
                    let (x, y, zz, f) = (lanes(cx), lanes(cy), lanes(cz), lanes(footprint));
                    for l in (0..LANES).filter(|l| wide_lanes & (1 << l) != 0) {
                        splats = splats.union(p.splat_wide(x[l], y[l], zz[l] as f32, f[l]));
                    }
                }
            }
        }
    }
    // A lane that saw no inside pixel holds (u32::MAX, 0, …): an empty box, neutral in the union.
    let per_lane = |v: __m128i| {
        let mut a = [0u32; LANES];
        _mm_storeu_si128(a.as_mut_ptr().cast(), v);
        a.map(|x| x as usize)
    };
    let (lo_i, hi_i, lo_j, hi_j) = (
        per_lane(lo_i),
        per_lane(hi_i),
        per_lane(lo_j),
        per_lane(hi_j),
    );
    (0..LANES)
        .map(|l| CellBox {
            i0: lo_i[l],
            i1: hi_i[l],
            j0: lo_j[l],
            j1: hi_j[l],
        })
        .fold(splats, CellBox::union)
}

/// [`super::median3x3`] on AVX2 intrinsics: eight cells per register, the same min/max
/// network (exact for values that are finite or +∞), so the same output to the bit
/// (`the_median_filter_equals_a_naive_one` checks both builds).
///
/// # Safety
/// The CPU must have AVX2.
#[target_feature(enable = "avx2")]
pub(super) unsafe fn median3x3(
    zb: &super::ZBuffer,
    out: &mut [f32],
    scale: f32,
    scratch: &mut super::MedianScratch,
) {
    const L: usize = 8;
    let n = zb.n;
    let w = n + 2;
    out[..n * n].fill(1.0);
    let infinity = _mm256_set1_ps(f32::INFINITY);
    let one = _mm256_set1_ps(1.0);
    let minus_one = _mm256_set1_ps(-1.0);
    let five = _mm256_set1_ps(5.0);
    let scale = _mm256_set1_ps(scale);
    for j in 0..n {
        // As in `median3x3_body`: outputs i0..=end, whole lanes over the +∞ border and slack.
        let Some((i0, end)) = zb.median_outputs(j) else {
            continue;
        };
        let groups = (end + 1 - i0).div_ceil(L);
        let columns = groups * L + 2;
        let sorted = groups * L + L;
        for v in [
            &mut scratch.low,
            &mut scratch.mid,
            &mut scratch.high,
            &mut scratch.count,
        ] {
            if v.len() < sorted {
                v.resize(sorted, 0.0);
            }
        }
        let (r0, r1, r2) = (j * w + i0, (j + 1) * w + i0, (j + 2) * w + i0);
        let measured = |v: __m256| _mm256_and_ps(_mm256_cmp_ps::<_CMP_LT_OQ>(v, infinity), one);
        // Sort each column: `columns` values, in whole registers (the last one may read up to
        // L − 1 cells past them: the next row's, or on the last row the z-buffer's slack; those
        // lanes are never used).
        for k in (0..columns).step_by(L) {
            let load = |s: &[f32]| {
                let lanes: &[f32; L] = s[k..k + L].try_into().expect("L cells");
                _mm256_loadu_ps(lanes.as_ptr())
            };
            let (x, y, z) = (
                load(&zb.cells[r0..]),
                load(&zb.cells[r1..]),
                load(&zb.cells[r2..]),
            );
            let (p, q) = (_mm256_min_ps(x, y), _mm256_max_ps(x, y));
            let low = _mm256_min_ps(p, z);
            let r = _mm256_max_ps(p, z);
            let store = |v: &mut [f32], x: __m256| {
                let lanes: &mut [f32; L] = (&mut v[k..k + L]).try_into().expect("L values");
                _mm256_storeu_ps(lanes.as_mut_ptr(), x);
            };
            store(&mut scratch.low, low);
            store(&mut scratch.mid, _mm256_min_ps(q, r));
            store(&mut scratch.high, _mm256_max_ps(q, r));
            store(
                &mut scratch.count,
                _mm256_add_ps(_mm256_add_ps(measured(x), measured(y)), measured(z)),
            );
        }
        for g in 0..groups {
            let k = g * L;
            let lane = |v: &[f32], d: usize| {
                let lanes: &[f32; L] = v[k + d..k + d + L].try_into().expect("L values");
                _mm256_loadu_ps(lanes.as_ptr())
            };
            let med3 = |a: __m256, b: __m256, c: __m256| {
                _mm256_max_ps(_mm256_min_ps(a, b), _mm256_min_ps(_mm256_max_ps(a, b), c))
            };
            let (lw, md, hg, ct) = (&scratch.low, &scratch.mid, &scratch.high, &scratch.count);
            let low = _mm256_max_ps(_mm256_max_ps(lane(lw, 0), lane(lw, 1)), lane(lw, 2));
            let mid = med3(lane(md, 0), lane(md, 1), lane(md, 2));
            let high = _mm256_min_ps(_mm256_min_ps(lane(hg, 0), lane(hg, 1)), lane(hg, 2));
            let median = med3(low, mid, high);
            let filled = _mm256_add_ps(_mm256_add_ps(lane(ct, 0), lane(ct, 1)), lane(ct, 2));
            // clamp(median·scale, −1, 1) where five or more cells are measured, else
            // background (+1).
            let value = _mm256_max_ps(_mm256_min_ps(_mm256_mul_ps(median, scale), one), minus_one);
            let value = _mm256_blendv_ps(one, value, _mm256_cmp_ps::<_CMP_GE_OQ>(filled, five));
            let i = i0 + k;
            let lanes = (end + 1 - i).min(L);
            let row = &mut out[j * n + i..j * n + i + lanes];
            if let Ok(whole) = <&mut [f32; L]>::try_from(&mut *row) {
                _mm256_storeu_ps(whole.as_mut_ptr(), value);
            } else {
                let mut v = [0f32; L];
                _mm256_storeu_ps(v.as_mut_ptr(), value);
                row.copy_from_slice(&v[..lanes]);
            }
        }
    }
}
