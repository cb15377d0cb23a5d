//! # kinehand-train-kernels: the trainer's windows, natively
//!
//! The trainer samples every network input of a batch from the un-augmented pooled crops,
//! the augmentation composed into each window's affine map
//! (`training/kinehand_training/geometry.py`, `augmented_window`). In PyTorch that is a
//! `grid_sample` and a dozen whole-batch element-wise passes per window, several times the
//! cost of the networks it feeds. This library does the same sampling in one pass per
//! window with the code the service samples its own windows with
//! ([`kinehand_depth::window::sample_affine`]), and `kinehand_training/kernels.py` calls it
//! through ctypes:
//!
//! ```text
//! int kh_train_sample(const float *src, size_t batch, size_t n,
//!                     const float *theta, const float *offset, const float *gain,
//!                     size_t px, float *out);
//! ```
//!
//! `src`: `batch` images of `n × n` (values z/h, +1 background), `theta`: 6 numbers per image
//! (`affine_grid`'s θ, rows first), `offset`, `gain`: one each (the depth becomes
//! `(v − offset)/gain`), `out`: `batch` windows of `px × px`. Returns 0, or −1 for arguments
//! it cannot take (a null pointer, `n` or `px` = 0, `px` above 256), or −2 if
//! it panicked (nothing crosses the boundary).

use kinehand_depth::window::{sample_affine, Affine, SourcePlanes, MAX_PX};
use std::panic::{catch_unwind, AssertUnwindSafe};

/// Why [`sample_batch`] refused its arguments.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SampleError {
    /// `n` or `px` is 0, or `px` is above [`MAX_PX`].
    Size,
    /// A slice is shorter than `batch` images, maps or windows need.
    Length,
}

/// Samples window b of `out` (`px²` values) from image b of `src` (`n²` values) through
/// `maps[b]`, for every b.
pub fn sample_batch(
    src: &[f32],
    n: usize,
    maps: &[Affine],
    px: usize,
    out: &mut [f32],
) -> Result<(), SampleError> {
    if n == 0 || px == 0 || px > MAX_PX {
        return Err(SampleError::Size);
    }
    let batch = maps.len();
    if src.len() < batch * n * n || out.len() < batch * px * px {
        return Err(SampleError::Length);
    }
    let mut planes = SourcePlanes::default();
    for ((image, map), window) in src
        .chunks_exact(n * n)
        .zip(maps)
        .zip(out.chunks_exact_mut(px * px))
    {
        planes.fill(image, n);
        sample_affine(&planes, map, px, 1, window);
    }
    Ok(())
}

/// The C entry point (see the crate documentation).
///
/// # Safety
/// Each non-null pointer must point to as many valid `f32`s as the documentation says, and
/// `out` must not overlap the inputs.
#[no_mangle]
pub unsafe extern "C" fn kh_train_sample(
    src: *const f32,
    batch: usize,
    n: usize,
    theta: *const f32,
    offset: *const f32,
    gain: *const f32,
    px: usize,
    out: *mut f32,
) -> i32 {
    if src.is_null() || theta.is_null() || offset.is_null() || gain.is_null() || out.is_null() {
        return -1;
    }
    if n == 0 || px == 0 || px > MAX_PX {
        return -1;
    }
    let run = AssertUnwindSafe(|| {
        // SAFETY: the caller gives arrays of these lengths (the function's contract).
        let (src, theta, offset, gain, out) = unsafe {
            (
                std::slice::from_raw_parts(src, batch * n * n),
                std::slice::from_raw_parts(theta, batch * 6),
                std::slice::from_raw_parts(offset, batch),
                std::slice::from_raw_parts(gain, batch),
                std::slice::from_raw_parts_mut(out, batch * px * px),
            )
        };
        let maps: Vec<Affine> = (0..batch)
            .map(|b| Affine {
                theta: std::array::from_fn(|k| theta[6 * b + k]),
                offset: offset[b],
                gain: gain[b],
            })
            .collect();
        sample_batch(src, n, &maps, px, out)
    });
    match catch_unwind(run) {
        Ok(Ok(())) => 0,
        Ok(Err(_)) => -1,
        Err(_) => -2,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use kinehand_depth::window::{sample_window, WindowPose, WindowShape};

    #[test]
    fn a_pose_s_affine_map_gives_the_service_s_window_bit_for_bit() {
        let n = 44;
        let src: Vec<f32> = (0..n * n)
            .map(|i| {
                if i % 7 == 0 {
                    1.0
                } else {
                    ((i % 13) as f32 - 6.0) / 10.0
                }
            })
            .collect();
        let shape = WindowShape {
            px: 32,
            patch: 1,
            half_mm: 150.0,
            window_mm: 218.18,
        };
        let pose = WindowPose {
            t_mm: [12.0, -7.0, 20.0],
            alpha_rad: 0.7,
            scale: 1.1,
        };
        let mut planes = SourcePlanes::default();
        planes.fill(&src, n);
        let mut want = vec![0.0; 32 * 32];
        sample_window(&planes, &pose, &shape, &mut want);
        let mut got = vec![0.0; 2 * 32 * 32];
        let map = Affine::of_pose(&pose, &shape);
        let two: Vec<f32> = src.iter().chain(&src).copied().collect();
        sample_batch(&two, n, &[map, map], 32, &mut got).unwrap();
        assert_eq!(&got[..1024], &want[..]);
        assert_eq!(&got[1024..], &want[..]);
    }

    #[test]
    fn bad_sizes_and_null_pointers_are_refused() {
        let src = vec![0.0f32; 16];
        let mut out = vec![0.0f32; 64];
        let id = Affine {
            theta: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0],
            offset: 0.0,
            gain: 1.0,
        };
        assert_eq!(
            sample_batch(&src, 4, &[id], 300, &mut out),
            Err(SampleError::Size)
        );
        assert_eq!(
            sample_batch(&src, 4, &[id, id], 8, &mut out),
            Err(SampleError::Length)
        );
        let theta = [1.0f32, 0.0, 0.0, 0.0, 1.0, 0.0];
        let (o, g) = (0.0f32, 1.0f32);
        // SAFETY: the pointers are valid or null, as the test intends.
        unsafe {
            let null = std::ptr::null();
            assert_eq!(
                kh_train_sample(null, 1, 4, theta.as_ptr(), &o, &g, 8, out.as_mut_ptr()),
                -1
            );
            assert_eq!(
                kh_train_sample(
                    src.as_ptr(),
                    1,
                    4,
                    theta.as_ptr(),
                    &o,
                    &g,
                    8,
                    out.as_mut_ptr()
                ),
                0
            );
            assert_eq!(
                kh_train_sample(
                    src.as_ptr(),
                    1,
                    4,
                    theta.as_ptr(),
                    &o,
                    &g,
                    0,
                    out.as_mut_ptr()
                ),
                -1
            );
        }
    }
}
