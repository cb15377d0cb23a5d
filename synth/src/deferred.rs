//! Deferred frames: the noisy frame of a hand in front of a background, computed only at the
//! pixels a consumer reads.
//!
//! With a background every pixel of a 640×480 frame is measured, and compositing the wall and
//! body and running the sensor noise over all of them is most of a frame's cost; a training
//! sample reads only the crop around the hand. A deferred frame draws everything that decides
//! the frame up front (the background, the noise's per-pixel stream, the holes) and computes
//! the pixels of a rectangle when asked ([`crate::Synthesizer::complete`]): every completed
//! pixel is the value [`crate::SensorNoise::apply`] gives it on the composited image, bit for
//! bit, and every other pixel is 0.
//!
//! How the per-pixel values stay the same: [`crate::SensorNoise::apply`] takes 32 random bits
//! per pixel from one stream, row after row, in chunks of [`CHUNK`] pixels; a background makes
//! every row's span the whole row, so pixel (u, v)'s bits are at a fixed place of the stream.
//! The deferred frame keeps the stream's state at the start of every chunk and starts there.
//! The composite and the noise of a pixel run through the same functions as the full frame's
//! ([`BackgroundRaster::fill`], [`nearer`], [`PixelNoise::run`]). The holes are placed when
//! the frame is made, as `apply` places them (their centres must lie on measured pixels, which
//! are evaluated one by one), and punched into every pixel completed later.

use crate::noise::{
    neighbours, normal_table, Background, BackgroundRaster, NoiseOptions, PixelNoise, CHUNK,
    NORMAL_TABLE_BITS,
};
use crate::render::{nearer, prepare_frame, DepthImage, PixelRect};
use crate::rng::SynthRng;
use kinehand_depth::DepthFrame;
use rand::{Rng, RngCore};
use rand_distr::{Distribution, Poisson};

/// The state of the last deferred frame of a [`crate::Synthesizer`].
#[derive(Debug, Clone, Default)]
pub(crate) struct DeferredFrame {
    /// Whether a deferred frame is pending (else [`Self::complete`] does nothing).
    active: bool,
    width: usize,
    height: usize,
    noise: Option<PixelNoise>,
    raster: BackgroundRaster,
    /// The pixel stream's state before chunk c of row v, at `v · chunks_per_row + c`.
    chunk_states: Vec<[u64; 4]>,
    chunks_per_row: usize,
    /// Hole centres and radii, in the order `apply` punches them.
    holes: Vec<(usize, usize, f64)>,
    /// The composited clean image where `clean_span` says it is computed.
    clean: Vec<f32>,
    clean_span: Vec<[usize; 2]>,
    /// The columns of each row whose final value is in the frame.
    done_span: Vec<[usize; 2]>,
    /// A row of the scene's depths.
    scene: Vec<f32>,
}

impl DeferredFrame {
    /// No deferred frame pending: the last frame was computed in full.
    pub(crate) fn clear(&mut self) {
        self.active = false;
    }

    /// Makes `out` the deferred frame of `image` (the rendered hand) in front of `background`
    /// (not empty) through the noise `options`, its draws from `rng` as
    /// [`crate::SensorNoise::apply`] draws them: all 0 until completed.
    pub(crate) fn begin<R: Rng + ?Sized>(
        &mut self,
        options: &NoiseOptions,
        image: &DepthImage,
        background: &Background,
        rng: &mut R,
        out: &mut DepthFrame,
    ) {
        let k = *image.intrinsics();
        let (w, h) = (image.width(), image.height());
        prepare_frame(&k, out);
        self.active = true;
        self.width = w;
        self.height = h;
        self.noise = Some(PixelNoise::new(options));
        self.raster = BackgroundRaster::new(background, &k);
        // The per-pixel stream: every row's span is the whole row (the background covers the
        // image), in chunks of CHUNK pixels, each taking half as many u64 (rounded up).
        let pixel_rng = SynthRng::seed_from_u64(rng.next_u64());
        self.chunks_per_row = w.div_ceil(CHUNK);
        chunk_states(pixel_rng.state(), w, h, &mut self.chunk_states);
        self.clean.resize(w * h, 0.0);
        self.clean_span.clear();
        self.clean_span.resize(h, [0, 0]);
        self.done_span.clear();
        self.done_span.resize(h, [0, 0]);
        self.scene.resize(w, f32::INFINITY);
        // The holes, drawn as `apply` draws them: a centre on a measured pixel of the image
        // with the holes before it punched.
        self.holes.clear();
        if options.holes_per_frame > 0.0 {
            let count = Poisson::new(options.holes_per_frame)
                .map(|p| p.sample(rng))
                .unwrap_or(0.0) as usize;
            for _ in 0..count {
                let (r0, r1) = options.hole_radius_px;
                let radius = if r1 > r0 {
                    rng.random_range(r0..r1)
                } else {
                    r0
                };
                for _ in 0..16 {
                    let u = rng.random_range(0..w);
                    let v = rng.random_range(0..h);
                    if self.value_at(image, u, v) != 0 {
                        self.holes.push((u, v, radius));
                        break;
                    }
                }
            }
        }
    }

    /// Computes the frame's pixels inside `rect` (clipped to the image) that are not yet
    /// computed; `image` must be the image the frame began with.
    pub(crate) fn complete(&mut self, image: &DepthImage, rect: PixelRect, out: &mut DepthFrame) {
        if !self.active {
            return;
        }
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU has AVX2, checked just above.
            unsafe { self.complete_avx2(image, rect, out) };
            return;
        }
        self.complete_rows(image, rect, out);
    }

    /// [`Self::complete_rows`] compiled for AVX2: the same operations on wider registers
    /// (no fused multiply-add), so the same values.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn complete_avx2(&mut self, image: &DepthImage, rect: PixelRect, out: &mut DepthFrame) {
        self.complete_rows(image, rect, out);
    }

    #[inline(always)]
    fn complete_rows(&mut self, image: &DepthImage, rect: PixelRect, out: &mut DepthFrame) {
        let (w, h) = (self.width, self.height);
        let (u0, u1) = (rect.u0.min(w), rect.u1.min(w));
        let (v0, v1) = (rect.v0.min(h), rect.v1.min(h));
        if u0 >= u1 {
            return;
        }
        for v in v0..v1 {
            let [da, db] = self.done_span[v];
            if da < db {
                if da <= u0 && u1 <= db {
                    continue;
                }
                // The row's computed columns stay one run: the gap to the new ones is filled.
                let (a, b) = (u0.min(da), u1.max(db));
                if a < da {
                    self.row(image, v, a, da, out);
                }
                if db < b {
                    self.row(image, v, db, b, out);
                }
                self.done_span[v] = [a, b];
            } else {
                self.row(image, v, u0, u1, out);
                self.done_span[v] = [u0, u1];
            }
        }
    }

    /// The final values of columns `p..q` of row `v`.
    #[inline(always)]
    fn row(&mut self, image: &DepthImage, v: usize, p: usize, q: usize, out: &mut DepthFrame) {
        let (w, h) = (self.width, self.height);
        // The edge test reads the clean 4-neighbourhood.
        let (lo, hi) = (p.saturating_sub(1), (q + 1).min(w));
        for vv in v.saturating_sub(1)..(v + 2).min(h) {
            self.ensure_clean(image, vv, lo, hi);
        }
        let noise = self.noise.as_ref().expect("a deferred frame has its noise");
        let table: &[f32; 1 << NORMAL_TABLE_BITS] = normal_table()
            .try_into()
            .expect("the table has 2^bits entries");
        let row = &self.clean[v * w..(v + 1) * w];
        // Outside the image a neighbour counts as equal (no edge).
        let up = if v > 0 {
            &self.clean[(v - 1) * w..v * w]
        } else {
            row
        };
        let down = if v + 1 < h {
            &self.clean[(v + 1) * w..(v + 2) * w]
        } else {
            row
        };
        // Pixel u of the row takes half of the row's u64 number u / 2 (the low half for even
        // u): chunks start at even columns and take whole pairs.
        let mut stream =
            SynthRng::from_state(self.chunk_states[v * self.chunks_per_row + p / CHUNK]);
        for _ in 0..(p % CHUNK) / 2 {
            stream.next_u64();
        }
        // The pair of the column before an odd column.
        let mut pair = if p % 2 == 1 { stream.next_u64() } else { 0 };
        let mut rnd = [0u32; CHUNK];
        let mut nrm = [0f32; CHUNK];
        let (mut lbuf, mut rbuf) = ([0f32; CHUNK], [0f32; CHUNK]);
        let dst_row = &mut out.pixels[v * w..(v + 1) * w];
        let mut u = p;
        while u < q {
            let n = (q - u).min(CHUNK);
            let mut i = 0;
            if u % 2 == 1 {
                rnd[0] = (pair >> 32) as u32;
                i = 1;
            }
            while i + 1 < n {
                let r = stream.next_u64();
                rnd[i] = r as u32;
                rnd[i + 1] = (r >> 32) as u32;
                i += 2;
            }
            if i < n {
                pair = stream.next_u64();
                rnd[i] = pair as u32;
            }
            for (g, &r) in nrm[..n].iter_mut().zip(&rnd[..n]) {
                *g = table[(r >> (32 - NORMAL_TABLE_BITS)) as usize];
            }
            let c = &row[u..u + n];
            let l = neighbours(row, u, n, -1, &mut lbuf);
            let r = neighbours(row, u, n, 1, &mut rbuf);
            noise.run(
                &mut dst_row[u..u + n],
                c,
                [l, r, &up[u..u + n], &down[u..u + n]],
                &rnd[..n],
                &nrm[..n],
            );
            u += n;
        }
        for &(hu, hv, radius) in &self.holes {
            let r = radius.ceil() as usize;
            if v + r < hv || v > hv + r {
                continue;
            }
            let (a, b) = (p.max(hu.saturating_sub(r)), q.min(hu + r + 1));
            if a < b {
                for (u, d) in (a..b).zip(&mut dst_row[a..b]) {
                    if in_hole(hu, hv, radius, u, v) {
                        *d = 0;
                    }
                }
            }
        }
    }

    /// Makes the clean (composited) values of columns `lo..hi` of row `v` available.
    #[inline(always)]
    fn ensure_clean(&mut self, image: &DepthImage, v: usize, lo: usize, hi: usize) {
        let [a, b] = self.clean_span[v];
        if a < b {
            if a <= lo && hi <= b {
                return;
            }
            let (na, nb) = (lo.min(a), hi.max(b));
            if na < a {
                self.clean_range(image, v, na, a);
            }
            if b < nb {
                self.clean_range(image, v, b, nb);
            }
            self.clean_span[v] = [na, nb];
        } else {
            self.clean_range(image, v, lo, hi);
            self.clean_span[v] = [lo, hi];
        }
    }

    #[inline(always)]
    fn clean_range(&mut self, image: &DepthImage, v: usize, lo: usize, hi: usize) {
        let w = self.width;
        self.scene[lo..hi].fill(f32::INFINITY);
        self.raster
            .fill(v, image.ray_y(v), image.ray_x32(), lo..hi, &mut self.scene);
        let hand = &image.depth_mm()[v * w + lo..v * w + hi];
        let clean = &mut self.clean[v * w + lo..v * w + hi];
        for (c, (&d, &z)) in clean.iter_mut().zip(hand.iter().zip(&self.scene[lo..hi])) {
            *c = nearer(d, z);
        }
    }

    /// The clean (composited) value at (u, v), computed on its own.
    fn clean_at(&mut self, image: &DepthImage, u: usize, v: usize) -> f32 {
        self.scene[u] = f32::INFINITY;
        self.raster.fill(
            v,
            image.ray_y(v),
            image.ray_x32(),
            u..u + 1,
            &mut self.scene,
        );
        nearer(image.at(u, v), self.scene[u])
    }

    /// The frame's value at (u, v) with the holes placed so far punched.
    fn value_at(&mut self, image: &DepthImage, u: usize, v: usize) -> u16 {
        if self
            .holes
            .iter()
            .any(|&(hu, hv, radius)| in_hole(hu, hv, radius, u, v))
        {
            return 0;
        }
        let (w, h) = (self.width, self.height);
        let c = self.clean_at(image, u, v);
        // At the image's border the pixel itself stands in for the missing neighbour.
        let l = if u > 0 {
            self.clean_at(image, u - 1, v)
        } else {
            c
        };
        let r = if u + 1 < w {
            self.clean_at(image, u + 1, v)
        } else {
            c
        };
        let up = if v > 0 {
            self.clean_at(image, u, v - 1)
        } else {
            c
        };
        let down = if v + 1 < h {
            self.clean_at(image, u, v + 1)
        } else {
            c
        };
        let mut stream =
            SynthRng::from_state(self.chunk_states[v * self.chunks_per_row + u / CHUNK]);
        for _ in 0..(u % CHUNK) / 2 {
            stream.next_u64();
        }
        let pair = stream.next_u64();
        let rnd = if u % 2 == 0 {
            pair as u32
        } else {
            (pair >> 32) as u32
        };
        let nrm = normal_table()[(rnd >> (32 - NORMAL_TABLE_BITS)) as usize];
        let mut dst = [0u16];
        let noise = self.noise.as_ref().expect("a deferred frame has its noise");
        noise.run(&mut dst, &[c], [&[l], &[r], &[up], &[down]], &[rnd], &[nrm]);
        dst[0]
    }
}

/// Streams advanced side by side by [`chunk_states`].
const LANES: usize = 8;

/// The stream's state before every chunk of every row of a `w` × `h` image whose rows all
/// span the whole width, from `start` (row-major, `w.div_ceil(CHUNK)` a row). The rows are
/// cut into [`LANES`] bands, each band's first state found by a jump ([`crate::rng::jump`]),
/// and the bands' streams stepped side by side (vectorized): the states a single stream
/// stepped through the whole image passes.
fn chunk_states(start: [u64; 4], w: usize, h: usize, out: &mut Vec<[u64; 4]>) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has AVX2, checked just above.
        unsafe { chunk_states_avx2(start, w, h, out) };
        return;
    }
    chunk_states_lanes(start, w, h, out);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn chunk_states_avx2(start: [u64; 4], w: usize, h: usize, out: &mut Vec<[u64; 4]>) {
    chunk_states_lanes(start, w, h, out);
}

// The lanes are indexed by number on purpose: one array per state word, stepped lane by lane,
// is what vectorizes.
#[allow(clippy::needless_range_loop)]
#[inline(always)]
fn chunk_states_lanes(start: [u64; 4], w: usize, h: usize, out: &mut Vec<[u64; 4]>) {
    let chunks = w.div_ceil(CHUNK);
    out.clear();
    out.resize(chunks * h, [0; 4]);
    let band = h.div_ceil(LANES);
    // Each row takes w.div_ceil(2) numbers (whole pairs per chunk, the last rounded up).
    let jump = crate::rng::jump((band * w.div_ceil(2)) as u64);
    // Lane g's state, one array per word (so that the steps vectorize across the lanes).
    let mut s = [[0u64; LANES]; 4];
    let mut band_start = start;
    for g in 0..LANES {
        if g > 0 {
            band_start = jump.apply(&band_start);
        }
        for (word, lane) in s.iter_mut().zip(band_start) {
            word[g] = lane;
        }
    }
    for r in 0..band {
        for c in 0..chunks {
            for g in 0..LANES {
                let v = g * band + r;
                if v < h {
                    out[v * chunks + c] = [s[0][g], s[1][g], s[2][g], s[3][g]];
                }
            }
            for _ in 0..(w - c * CHUNK).min(CHUNK).div_ceil(2) {
                // SynthRng's state update, lane by lane.
                for g in 0..LANES {
                    let t = s[1][g] << 17;
                    s[2][g] ^= s[0][g];
                    s[3][g] ^= s[1][g];
                    s[1][g] ^= s[2][g];
                    s[0][g] ^= s[3][g];
                    s[2][g] ^= t;
                    s[3][g] = s[3][g].rotate_left(45);
                }
            }
        }
    }
}

/// Whether pixel (u, v) lies in the hole of `radius` at (hu, hv) (the pixels
/// `noise::punch_hole` clears).
#[inline]
fn in_hole(hu: usize, hv: usize, radius: f64, u: usize, v: usize) -> bool {
    let r = radius.ceil() as isize;
    let (du, dv) = (u as isize - hu as isize, v as isize - hv as isize);
    du.abs() <= r && dv.abs() <= r && ((du * du + dv * dv) as f64) <= radius * radius
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_bands_pass_the_states_of_one_stream() {
        for (w, h) in [(640, 480), (320, 240), (100, 7), (65, 3), (1, 1), (129, 9)] {
            let mut rng = SynthRng::seed_from_u64(w as u64 * 31 + h as u64);
            let mut states = Vec::new();
            chunk_states(rng.state(), w, h, &mut states);
            let chunks = w.div_ceil(CHUNK);
            assert_eq!(states.len(), chunks * h);
            for v in 0..h {
                for c in 0..chunks {
                    assert_eq!(
                        states[v * chunks + c],
                        rng.state(),
                        "{w}×{h}: row {v} chunk {c}"
                    );
                    for _ in 0..(w - c * CHUNK).min(CHUNK).div_ceil(2) {
                        rng.next_u64();
                    }
                }
            }
        }
    }
}
