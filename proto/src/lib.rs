//! The wire types of kinehand: what producers, the service and consumers exchange over
//! iceoryx2 shared memory (DESIGN.md §5).
//!
//! - [`FrameHeader`]: the iceoryx2 *user header* of a frame sample whose payload is the `[u16]`
//!   depth pixels, row-major, `width × height` of them.
//! - [`PoseResult`]: the fixed-size payload of a result sample; one per frame, same sequence,
//!   with every hand of the frame (up to [`MAX_HANDS`]).
//! - [`Stats`]: the service's counters and latency percentiles, published once a second.
//! - Service names per stream ([`frames_service`], [`results_service`], [`stats_service`]).
//!
//! Every type is `#[repr(C)]`, holds no pointers and no `bool` or Rust `enum` (a byte written
//! by a newer or broken peer must never be undefined behaviour to read): flags are `u32`,
//! enumerations are `u32` newtypes with constants ([`Status`], [`Reason`], [`HintKind`]).
//! There is no implicit padding either; reserved fields are explicit and written as zero. The
//! layout is pinned by `tests/layout.rs`: a change there is a wire change and must bump
//! [`WIRE_VERSION`].
//!
//! iceoryx2 checks the type name, size and alignment of payload and user header when a port
//! opens a service, so peers with a different layout fail at start (`IncompatibleTypes`).
//! [`FrameHeader::wire_version`] covers what that check cannot see: the same layout with a
//! different meaning, answered per frame with [`Status::BAD_FRAME`] / [`Reason::WIRE_VERSION`].
//!
//! Conventions (DESIGN.md §1): camera frame x right, y down, z forward, millimetres; timestamps are
//! `CLOCK_MONOTONIC` nanoseconds ([`monotonic_ns`]); joints in the HANDS 2017 order
//! ([`JOINT_NAMES`]).
//!
//! ```
//! use kinehand_proto::*;
//!
//! let mut header = FrameHeader::default();
//! header.width = 4;
//! header.height = 2;
//! header.set_intrinsics(475.065948, 475.065857, 315.944855, 245.287079);
//! header.hint = HandHint::com_uvd(2.0, 1.0, 450.0);
//! let pixels = [600u16; 8];
//! assert!(header.validate_frame(&pixels).is_ok());
//! assert_eq!(
//!     header.validate(7).unwrap_err().reason(),
//!     Reason::LENGTH_MISMATCH
//! );
//!
//! let result = PoseResult::bad_frame(&header, monotonic_ns(), &BadFrameReason::AllZeroDepth);
//! assert_eq!(result.status, Status::BAD_FRAME);
//! assert_eq!(result.reason_text(), "all pixels are zero (no depth)");
//! ```

pub mod bytes;
mod frame;
mod names;
mod result;
mod stats;
mod status;
mod time;

pub use frame::{
    BadFrameReason, FrameHeader, GroundTruth, HandHint, Handedness, Hint, HintKind,
    DEPTH_UNIT_MM_RANGE, FOCAL_PX_RANGE, FUTURE_CAPTURE_TOLERANCE_NS, HINT_DEPTH_MM_RANGE,
    MAX_HEIGHT, MAX_PIXELS, MAX_PRINCIPAL_PX, MAX_WIDTH,
};
pub use names::{frames_service, results_service, stats_service, unique_prefix, DEFAULT_PREFIX};
pub use result::{
    HandPose, HandView, HandednessSource, PoseResult, StageTimings, MAX_HANDS, REASON_TEXT_LEN,
};
pub use stats::{
    LatencySummary, StageLatencies, Stats, StreamCounters, STATS_STATUS_SLOTS, STATS_STREAM_SLOTS,
};
pub use status::{Reason, Status};
pub use time::monotonic_ns;

/// The wire version this crate writes and accepts. Bump it with any change of layout or
/// meaning of a wire type (the layout tests fail on layout changes). Version 2 added
/// [`PoseResult::has_gt_error`] / [`PoseResult::gt_error_mm`]; version 3 added the loss
/// counters ([`PoseResult::answer_index`], [`PoseResult::frames_lost`], [`Stats::per_stream`],
/// [`Stats::publish_errors`]); version 4 added [`PoseResult::confidence`]; version 5
/// [`PoseResult::has_params`] (where 4 had a reserved zero); version 6 two hands: the hand's
/// id and [`Handedness`] in [`PoseResult`], [`PoseResult::second`], and the handedness of a
/// frame and of its ground truth (where 5 had reserved zeros).
pub const WIRE_VERSION: u32 = 6;

/// Number of hand joints (HANDS 2017 order, [`JOINT_NAMES`]).
pub const NUM_JOINTS: usize = 21;

/// Number of hand-model parameters Λ (DESIGN.md §2).
pub const NUM_PARAMS: usize = 61;

/// The 21 joints in the HANDS 2017 order of DESIGN.md §1 (T thumb, I index, M middle, R ring,
/// P pinky). Mirrors `kinehand_hand::joints`; this crate does not depend on the hand model so
/// that applications link only iceoryx2 and these types.
pub const JOINT_NAMES: [&str; NUM_JOINTS] = [
    "W", "TMCP", "IMCP", "MMCP", "RMCP", "PMCP", "TPIP", "TDIP", "TTIP", "IPIP", "IDIP", "ITIP",
    "MPIP", "MDIP", "MTIP", "RPIP", "RDIP", "RTIP", "PPIP", "PDIP", "PTIP",
];

/// 21 joints in camera millimetres, `[x, y, z]` each, as they go over the wire (the hand
/// model's own `Joints` are `f64` vectors).
pub type WireJoints = [[f32; 3]; NUM_JOINTS];

/// The mean Euclidean distance of two joint sets, joint by joint, mm: the error of a pose
/// against its ground truth.
pub fn mean_joint_distance(a: &WireJoints, b: &WireJoints) -> f32 {
    let sum: f32 = a
        .iter()
        .zip(b)
        .map(|(p, q)| {
            let d = [p[0] - q[0], p[1] - q[1], p[2] - q[2]];
            (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt()
        })
        .sum();
    sum / NUM_JOINTS as f32
}
