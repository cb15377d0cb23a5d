//! The wire types as bytes: what a recording stores (`kinehand-recording`) and what a reader in
//! another language maps onto the same `#[repr(C)]` layout. Native byte order: little-endian on
//! every platform kinehand runs on.

use std::mem::size_of;

use crate::{FrameHeader, PoseResult, Stats};

/// A wire type whose bytes are its value.
///
/// # Safety
/// Only for `#[repr(C)]` types with no padding (`tests/layout.rs` pins every offset and that
/// the fields tile the struct) whose fields are integers, floats, `u32` newtypes and arrays of
/// them, so that every byte is initialized and every bit pattern is a valid value.
pub unsafe trait WireBytes: Copy + 'static {}

// SAFETY: see the trait; tests/layout.rs pins the three layouts.
unsafe impl WireBytes for FrameHeader {}
// SAFETY: as above.
unsafe impl WireBytes for PoseResult {}
// SAFETY: as above.
unsafe impl WireBytes for Stats {}

/// The bytes of a wire value.
pub fn as_bytes<T: WireBytes>(value: &T) -> &[u8] {
    // SAFETY: `T` has no padding (every byte initialized) and the slice borrows `value`.
    unsafe { std::slice::from_raw_parts((value as *const T).cast::<u8>(), size_of::<T>()) }
}

/// A wire value from exactly `size_of::<T>()` bytes (any alignment); `None` for another length.
pub fn from_bytes<T: WireBytes>(bytes: &[u8]) -> Option<T> {
    (bytes.len() == size_of::<T>())
        // SAFETY: the length matches and every bit pattern is a valid `T`.
        .then(|| unsafe { std::ptr::read_unaligned(bytes.as_ptr().cast::<T>()) })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{GroundTruth, HandHint, Reason, Status};

    #[test]
    fn a_header_survives_its_bytes() {
        let mut h = FrameHeader {
            stream: 3,
            width: 640,
            height: 480,
            ..FrameHeader::default()
        };
        h.set_intrinsics(475.0, 475.5, 320.0, 240.0);
        h.sequence = 77;
        h.capture_ns = 123_456_789;
        h.user_tag = u64::MAX - 1;
        h.hint = HandHint::com_uvd(320.5, 240.25, 612.0);
        h.ground_truth = GroundTruth::new([[1.0, -2.0, 3.5]; 21]);
        let bytes = as_bytes(&h);
        assert_eq!(bytes.len(), size_of::<FrameHeader>());
        assert_eq!(&bytes[..4], &crate::WIRE_VERSION.to_le_bytes());
        assert_eq!(from_bytes::<FrameHeader>(bytes), Some(h));
        // Unaligned input reads the same value.
        let mut shifted = vec![0u8; bytes.len() + 1];
        shifted[1..].copy_from_slice(bytes);
        assert_eq!(from_bytes::<FrameHeader>(&shifted[1..]), Some(h));
    }

    #[test]
    fn a_result_survives_its_bytes_and_wrong_lengths_are_refused() {
        let h = FrameHeader {
            stream: 1,
            width: 64,
            height: 48,
            ..FrameHeader::default()
        };
        let mut r = PoseResult::for_frame(&h, 99);
        r.set_status(Status::BAD_FRAME, Reason::STREAM_MISMATCH, "why");
        let bytes = as_bytes(&r).to_vec();
        assert_eq!(from_bytes::<PoseResult>(&bytes), Some(r));
        assert_eq!(from_bytes::<PoseResult>(&bytes[1..]), None);
        assert_eq!(
            from_bytes::<PoseResult>(&[bytes.clone(), vec![0]].concat()),
            None
        );
        assert_eq!(from_bytes::<FrameHeader>(&bytes), None);
    }
}
