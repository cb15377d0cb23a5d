use iceoryx2::prelude::ZeroCopySend;

use crate::{Reason, WireJoints, NUM_JOINTS, WIRE_VERSION};

/// Largest accepted frame width. Far above every depth sensor in use (≤ 1280) yet small
/// enough that a header claiming it cannot make the service allocate gigabytes.
pub const MAX_WIDTH: u32 = 4096;
/// Largest accepted frame height (see [`MAX_WIDTH`]).
pub const MAX_HEIGHT: u32 = 4096;
/// `MAX_WIDTH × MAX_HEIGHT`: the largest pixel payload a frame may carry (32 MiB of `u16`).
pub const MAX_PIXELS: usize = (MAX_WIDTH as usize) * (MAX_HEIGHT as usize);

/// Accepted depth units, mm per unit. Sensors use 0.1–1 mm; the bounds keep every depth the
/// service derives from a `u16` finite and its histogram windows small.
pub const DEPTH_UNIT_MM_RANGE: std::ops::RangeInclusive<f32> = 1e-3..=1e3;
/// Accepted focal lengths, pixels (sensors: a few hundred to a few thousand).
pub const FOCAL_PX_RANGE: std::ops::RangeInclusive<f64> = 1.0..=1e5;
/// Accepted depths of a centre hint, mm: from 1 mm (nothing is closer to a lens) to 100 m
/// (beyond every depth sensor), so an absurd hint (1e-30 or 1e9 mm) is a bad hint rather than
/// a cube of no or astronomical size.
pub const HINT_DEPTH_MM_RANGE: std::ops::RangeInclusive<f32> = 1.0..=1e5;
/// How far a capture time may lie ahead of the service's receive time, ns (clock reads of
/// two processes a few µs apart); more is a producer clock other than `CLOCK_MONOTONIC`.
pub const FUTURE_CAPTURE_TOLERANCE_NS: u64 = 1_000_000;
/// Largest accepted |cx|, |cy|, pixels: the principal point may lie off the image (a crop of a
/// larger sensor), but not so far that the back-projection loses all precision.
pub const MAX_PRINCIPAL_PX: f64 = 4.0 * MAX_WIDTH as f64;

/// The kind of a [`HandHint`]; a `u32` newtype so unknown kinds from newer peers are data,
/// not undefined behaviour.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, ZeroCopySend)]
#[type_name("kinehand::HintKind")]
pub struct HintKind(pub u32);

impl HintKind {
    /// No hint: the service tracks from the previous pose or localizes automatically.
    pub const NONE: HintKind = HintKind(0);
    /// Hand centre in image coordinates: `values = [u, v, depth_mm, 0]`.
    pub const COM_UVD: HintKind = HintKind(1);
    /// Bounding box in pixels: `values = [u0, v0, u1, v1]`, `u0 < u1`, `v0 < v1`.
    pub const BOX: HintKind = HintKind(2);
}

/// Which hand: a `u32` newtype (unknown values from newer peers are data, rejected by
/// [`FrameHeader::validate`]). The hand model is a right hand; a left hand is its mirror
/// image through the camera's x (docs/DESIGN.md §5, "Two hands").
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, ZeroCopySend)]
#[type_name("kinehand::Handedness")]
pub struct Handedness(pub u32);

impl Handedness {
    /// Not known (not given, or not estimated yet).
    pub const UNKNOWN: Handedness = Handedness(0);
    /// The user's left hand.
    pub const LEFT: Handedness = Handedness(1);
    /// The user's right hand.
    pub const RIGHT: Handedness = Handedness(2);

    /// A value this version knows.
    pub fn is_known_value(self) -> bool {
        self.0 <= 2
    }

    /// The other hand (unknown stays unknown).
    pub fn other(self) -> Handedness {
        match self {
            Handedness::LEFT => Handedness::RIGHT,
            Handedness::RIGHT => Handedness::LEFT,
            h => h,
        }
    }

    /// 0 for the left hand, 1 for the right one (per-side tables), `None` when unknown.
    pub fn index(self) -> Option<usize> {
        match self {
            Handedness::LEFT => Some(0),
            Handedness::RIGHT => Some(1),
            _ => None,
        }
    }

    /// "left", "right" or "unknown".
    pub fn name(self) -> &'static str {
        match self {
            Handedness::LEFT => "left",
            Handedness::RIGHT => "right",
            _ => "unknown",
        }
    }
}

/// Where the producer believes the hand is (DESIGN.md §3 step 1), tagged by [`HintKind`].
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("kinehand::HandHint")]
pub struct HandHint {
    /// Which of the hint forms `values` holds.
    pub kind: HintKind,
    /// The hint's numbers; meaning by `kind`, unused entries 0.
    pub values: [f32; 4],
}

/// A decoded, checked [`HandHint`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Hint {
    /// Hand centre: pixel `(u, v)` and depth in mm.
    ComUvd {
        /// Column, pixels.
        u: f32,
        /// Row, pixels.
        v: f32,
        /// Depth, mm.
        depth_mm: f32,
    },
    /// Bounding box of the hand in pixels, `u0 < u1`, `v0 < v1`.
    Box {
        /// Left column.
        u0: f32,
        /// Top row.
        v0: f32,
        /// Right column (exclusive).
        u1: f32,
        /// Bottom row (exclusive).
        v1: f32,
    },
}

impl HandHint {
    /// No hint.
    pub fn none() -> Self {
        Self::default()
    }

    /// A hand centre in uvd (pixels, pixels, mm).
    pub fn com_uvd(u: f32, v: f32, depth_mm: f32) -> Self {
        Self {
            kind: HintKind::COM_UVD,
            values: [u, v, depth_mm, 0.0],
        }
    }

    /// A bounding box in pixels.
    pub fn bounding_box(u0: f32, v0: f32, u1: f32, v1: f32) -> Self {
        Self {
            kind: HintKind::BOX,
            values: [u0, v0, u1, v1],
        }
    }

    /// The hint, checked: `Ok(None)` for no hint, an error for an unknown kind, non-finite
    /// values, a depth outside [`HINT_DEPTH_MM_RANGE`] or an empty box.
    pub fn get(&self) -> Result<Option<Hint>, BadFrameReason> {
        let bad = || BadFrameReason::BadHint { kind: self.kind.0 };
        let [a, b, c, d] = self.values;
        match self.kind {
            HintKind::NONE => Ok(None),
            HintKind::COM_UVD => {
                if [a, b, c].iter().all(|x| x.is_finite()) && HINT_DEPTH_MM_RANGE.contains(&c) {
                    Ok(Some(Hint::ComUvd {
                        u: a,
                        v: b,
                        depth_mm: c,
                    }))
                } else {
                    Err(bad())
                }
            }
            HintKind::BOX => {
                if self.values.iter().all(|x| x.is_finite()) && a < c && b < d {
                    Ok(Some(Hint::Box {
                        u0: a,
                        v0: b,
                        u1: c,
                        v1: d,
                    }))
                } else {
                    Err(bad())
                }
            }
            _ => Err(bad()),
        }
    }
}

/// Optional ground truth carried by synthetic and replayed frames, for live error reports.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("kinehand::GroundTruth")]
pub struct GroundTruth {
    /// 1 when `joints` holds ground truth, 0 when not; other values are malformed.
    pub present: u32,
    /// Which hand `joints` label ([`Handedness::UNKNOWN`]: the frame's only hand, or its
    /// first). With two hands in a frame the service scores the hand of this side.
    pub handedness: Handedness,
    /// The 21 joints in camera mm, HANDS 2017 order (DESIGN.md §1).
    pub joints: WireJoints,
}

impl GroundTruth {
    /// Ground truth present with these joints.
    pub fn new(joints: WireJoints) -> Self {
        Self {
            present: 1,
            handedness: Handedness::UNKNOWN,
            joints,
        }
    }

    /// Ground truth of the hand of `side`.
    pub fn of_hand(joints: WireJoints, side: Handedness) -> Self {
        Self {
            handedness: side,
            ..Self::new(joints)
        }
    }

    /// The joints when present (no validity check; see [`FrameHeader::validate`]).
    pub fn get(&self) -> Option<&WireJoints> {
        (self.present == 1).then_some(&self.joints)
    }
}

/// The iceoryx2 user header of a frame sample; the payload is `width × height` `u16` depth
/// values, row-major, 0 = no measurement, `depth_unit_mm` millimetres per unit.
///
/// Size 360 bytes, alignment 8 (pinned by `tests/layout.rs`).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("kinehand::FrameHeader")]
pub struct FrameHeader {
    /// [`WIRE_VERSION`] of the writer.
    pub wire_version: u32,
    /// Stream id; must match the stream of the service the frame is sent on.
    pub stream: u32,
    /// Per-stream sequence number, increasing by one per frame; gaps mean lost frames.
    pub sequence: u64,
    /// Capture time, `CLOCK_MONOTONIC` ns ([`crate::monotonic_ns`]).
    pub capture_ns: u64,
    /// Opaque to the service and echoed in the result (e.g. a dataset frame index).
    pub user_tag: u64,
    /// Image width, pixels.
    pub width: u32,
    /// Image height, pixels.
    pub height: u32,
    /// Focal length x, pixels.
    pub fx: f64,
    /// Focal length y, pixels (positive: y points down, DESIGN.md §1).
    pub fy: f64,
    /// Principal point x, pixels.
    pub cx: f64,
    /// Principal point y, pixels.
    pub cy: f64,
    /// Millimetres per depth unit (1.0 for NYU, ICVL, BigHand).
    pub depth_unit_mm: f32,
    /// The producer's word on which hand the frame shows (the hinted hand, or the frame's
    /// only hand); [`Handedness::UNKNOWN`] leaves it to the stream's configuration or the
    /// service's estimate (docs/DESIGN.md §5, "Two hands").
    pub handedness: Handedness,
    /// Optional hand hint.
    pub hint: HandHint,
    /// Optional ground truth.
    pub ground_truth: GroundTruth,
}

impl Default for FrameHeader {
    /// The current wire version, depth unit 1 mm, everything else zero — so intrinsics left
    /// unset are rejected ([`Reason::BAD_INTRINSICS`]) rather than silently wrong.
    fn default() -> Self {
        Self {
            wire_version: WIRE_VERSION,
            stream: 0,
            sequence: 0,
            capture_ns: 0,
            user_tag: 0,
            width: 0,
            height: 0,
            fx: 0.0,
            fy: 0.0,
            cx: 0.0,
            cy: 0.0,
            depth_unit_mm: 1.0,
            handedness: Handedness::UNKNOWN,
            hint: HandHint::none(),
            ground_truth: GroundTruth::default(),
        }
    }
}

/// Why [`FrameHeader::validate`] rejected a frame. [`BadFrameReason::reason`] gives the wire
/// code; `Display` gives the text for [`PoseResult::reason_text`](crate::PoseResult), kept
/// within its 63 bytes for every value.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum BadFrameReason {
    /// The header's wire version is not ours.
    #[error("wire version {found}, expected {WIRE_VERSION}")]
    WireVersion {
        /// The version found.
        found: u32,
    },
    /// Width or height is zero.
    #[error("zero size {width}x{height}")]
    ZeroSize {
        /// Header width.
        width: u32,
        /// Header height.
        height: u32,
    },
    /// Width or height above [`MAX_WIDTH`] / [`MAX_HEIGHT`].
    #[error("size {width}x{height} exceeds {MAX_WIDTH}x{MAX_HEIGHT}")]
    TooLarge {
        /// Header width.
        width: u32,
        /// Header height.
        height: u32,
    },
    /// Pixel count is not width × height.
    #[error("{actual} pixels, header says {expected}")]
    LengthMismatch {
        /// `width × height`.
        expected: u64,
        /// Pixels in the payload.
        actual: usize,
    },
    /// fx, fy outside [`FOCAL_PX_RANGE`], or |cx|, |cy| not finite or above
    /// [`MAX_PRINCIPAL_PX`].
    #[error("intrinsics fx={fx:.2e} fy={fy:.2e} cx={cx:.2e} cy={cy:.2e}")]
    BadIntrinsics {
        /// fx
        fx: f32,
        /// fy
        fy: f32,
        /// cx
        cx: f32,
        /// cy
        cy: f32,
    },
    /// Depth unit outside [`DEPTH_UNIT_MM_RANGE`] (or not finite).
    #[error("bad depth unit {value:.3e} mm")]
    BadDepthUnit {
        /// The unit found.
        value: f32,
    },
    /// Unknown kind, non-finite values, a depth outside [`HINT_DEPTH_MM_RANGE`], an empty box or a box that does
    /// not overlap the image.
    #[error("bad hand hint (kind {kind})")]
    BadHint {
        /// The hint kind found.
        kind: u32,
    },
    /// A handedness value this version does not know (frame or ground truth).
    #[error("bad handedness {value}")]
    BadHandedness {
        /// The value found.
        value: u32,
    },
    /// Ground-truth flag not 0/1, or non-finite joints.
    #[error("bad ground truth (flag {present})")]
    BadGroundTruth {
        /// The flag found.
        present: u32,
    },
    /// Every pixel is zero.
    #[error("all pixels are zero (no depth)")]
    AllZeroDepth,
    /// The capture time is ahead of the receive time (checked by the service, which knows
    /// the receive time: [`FrameHeader::check_capture_time`]).
    #[error("capture time {ahead_us} µs in the future")]
    CaptureInFuture {
        /// How far ahead, µs (saturating).
        ahead_us: u64,
    },
}

impl BadFrameReason {
    /// The wire code of this rejection.
    pub fn reason(&self) -> Reason {
        match self {
            BadFrameReason::WireVersion { .. } => Reason::WIRE_VERSION,
            BadFrameReason::ZeroSize { .. } => Reason::ZERO_SIZE,
            BadFrameReason::TooLarge { .. } => Reason::TOO_LARGE,
            BadFrameReason::LengthMismatch { .. } => Reason::LENGTH_MISMATCH,
            BadFrameReason::BadIntrinsics { .. } => Reason::BAD_INTRINSICS,
            BadFrameReason::BadDepthUnit { .. } => Reason::BAD_DEPTH_UNIT,
            BadFrameReason::BadHint { .. } | BadFrameReason::BadHandedness { .. } => {
                Reason::BAD_HINT
            }
            BadFrameReason::BadGroundTruth { .. } => Reason::BAD_GROUND_TRUTH,
            BadFrameReason::AllZeroDepth => Reason::ALL_ZERO_DEPTH,
            BadFrameReason::CaptureInFuture { .. } => Reason::CAPTURE_IN_FUTURE,
        }
    }
}

impl FrameHeader {
    /// Sets the four intrinsics.
    pub fn set_intrinsics(&mut self, fx: f64, fy: f64, cx: f64, cy: f64) {
        self.fx = fx;
        self.fy = fy;
        self.cx = cx;
        self.cy = cy;
    }

    /// `width × height` in `u64` (cannot overflow).
    pub fn pixel_count(&self) -> u64 {
        u64::from(self.width) * u64::from(self.height)
    }

    /// Checks the header against a payload of `pixels_len` pixels, in this order: wire
    /// version (nothing else means anything if it is wrong), zero size, too large, length,
    /// intrinsics, depth unit, hint, handedness, ground truth. The pixels themselves are checked by
    /// [`FrameHeader::check_depth`]; [`FrameHeader::validate_frame`] does both.
    pub fn validate(&self, pixels_len: usize) -> Result<(), BadFrameReason> {
        if self.wire_version != WIRE_VERSION {
            return Err(BadFrameReason::WireVersion {
                found: self.wire_version,
            });
        }
        let (width, height) = (self.width, self.height);
        if width == 0 || height == 0 {
            return Err(BadFrameReason::ZeroSize { width, height });
        }
        if width > MAX_WIDTH || height > MAX_HEIGHT {
            return Err(BadFrameReason::TooLarge { width, height });
        }
        if self.pixel_count() != pixels_len as u64 {
            return Err(BadFrameReason::LengthMismatch {
                expected: self.pixel_count(),
                actual: pixels_len,
            });
        }
        let focal_ok = |f: f64| FOCAL_PX_RANGE.contains(&f);
        let centre_ok = |c: f64| c.abs() <= MAX_PRINCIPAL_PX;
        if !(focal_ok(self.fx) && focal_ok(self.fy) && centre_ok(self.cx) && centre_ok(self.cy)) {
            return Err(BadFrameReason::BadIntrinsics {
                fx: self.fx as f32,
                fy: self.fy as f32,
                cx: self.cx as f32,
                cy: self.cy as f32,
            });
        }
        if !DEPTH_UNIT_MM_RANGE.contains(&self.depth_unit_mm) {
            return Err(BadFrameReason::BadDepthUnit {
                value: self.depth_unit_mm,
            });
        }
        if let Some(Hint::Box { u0, v0, u1, v1 }) = self.hint.get()? {
            // A box beside the image would be clamped onto its edge and localize there.
            let (w, h) = (width as f32, height as f32);
            if u1 <= 0.0 || v1 <= 0.0 || u0 >= w || v0 >= h {
                return Err(BadFrameReason::BadHint {
                    kind: self.hint.kind.0,
                });
            }
        }
        for side in [self.handedness, self.ground_truth.handedness] {
            if !side.is_known_value() {
                return Err(BadFrameReason::BadHandedness { value: side.0 });
            }
        }
        let gt = &self.ground_truth;
        let gt_ok = match gt.present {
            0 => true,
            1 => gt.joints.iter().flatten().all(|x| x.is_finite()),
            _ => false,
        };
        if !gt_ok {
            return Err(BadFrameReason::BadGroundTruth {
                present: gt.present,
            });
        }
        Ok(())
    }

    /// Rejects a frame whose every pixel is 0: a covered lens or a dead sensor, not a scene
    /// without a hand. Stops at the first non-zero pixel, so normal frames cost little.
    pub fn check_depth(pixels: &[u16]) -> Result<(), BadFrameReason> {
        // OR-folded 64 pixels at a time (vector code; a hand-only frame is zero up to the
        // hand's first row, and the early exit per pixel kept the loop scalar).
        let mut chunks = pixels.chunks_exact(64);
        let any = chunks.any(|c| c.iter().fold(0u16, |a, &p| a | p) != 0)
            || chunks.remainder().iter().any(|&p| p != 0);
        if any {
            Ok(())
        } else {
            Err(BadFrameReason::AllZeroDepth)
        }
    }

    /// Rejects a capture time more than [`FUTURE_CAPTURE_TOLERANCE_NS`] after `received_ns`
    /// (both `CLOCK_MONOTONIC`): a producer on another clock, whose latencies would be
    /// meaningless.
    pub fn check_capture_time(&self, received_ns: u64) -> Result<(), BadFrameReason> {
        let ahead = self.capture_ns.saturating_sub(received_ns);
        if ahead > FUTURE_CAPTURE_TOLERANCE_NS {
            Err(BadFrameReason::CaptureInFuture {
                ahead_us: ahead / 1000,
            })
        } else {
            Ok(())
        }
    }

    /// [`FrameHeader::validate`] then [`FrameHeader::check_depth`].
    pub fn validate_frame(&self, pixels: &[u16]) -> Result<(), BadFrameReason> {
        self.validate(pixels.len())?;
        Self::check_depth(pixels)
    }

    /// The ground-truth joints when present.
    pub fn ground_truth(&self) -> Option<&WireJoints> {
        self.ground_truth.get()
    }
}

// The joints array must stay 21 × 3 floats; the layout tests pin the rest.
const _: () = assert!(std::mem::size_of::<WireJoints>() == NUM_JOINTS * 12);
