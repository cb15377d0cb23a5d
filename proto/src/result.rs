use iceoryx2::prelude::ZeroCopySend;

use crate::{
    BadFrameReason, FrameHeader, Handedness, Reason, Status, WireJoints, NUM_PARAMS, WIRE_VERSION,
};

/// Bytes of [`PoseResult::reason_text`]: UTF-8, NUL-padded, at most 63 bytes of text so a C
/// reader always finds a terminating NUL.
pub const REASON_TEXT_LEN: usize = 64;

/// Time spent per stage on one frame, nanoseconds. Stages that did not run are 0.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, ZeroCopySend)]
#[type_name("kinehand::StageTimings")]
pub struct StageTimings {
    /// Received by the service → a worker started on it.
    pub queue_ns: u64,
    /// Localization and pre-processing (DESIGN.md §3).
    pub preprocess_ns: u64,
    /// The cascade's wall time for the batch this frame was in (shared, not divided).
    pub inference_ns: u64,
    /// FKINE, back-transform, result assembly.
    pub postprocess_ns: u64,
    /// Received → published, i.e. the service's whole share.
    pub total_ns: u64,
}

/// Largest number of hands in one result: [`PoseResult`]'s own pose fields (the first hand)
/// and [`PoseResult::second`].
pub const MAX_HANDS: usize = 2;

/// Where a hand's [`Handedness`] came from; a `u32` newtype.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, ZeroCopySend)]
#[type_name("kinehand::HandednessSource")]
pub struct HandednessSource(pub u32);

impl HandednessSource {
    /// No handedness (no pose).
    pub const NONE: HandednessSource = HandednessSource(0);
    /// The stream's configuration (`handedness` in the service's config).
    pub const CONFIG: HandednessSource = HandednessSource(1);
    /// The frame's [`FrameHeader::handedness`].
    pub const HINT: HandednessSource = HandednessSource(2);
    /// The service's estimate: the right-hand model run on the crop as it is and mirrored,
    /// the better fit to the depth wins, votes collected over the hand's first frames
    /// (docs/DESIGN.md §5, "Two hands"); the confidence says how sure.
    pub const ESTIMATED: HandednessSource = HandednessSource(3);

    /// "config", "hint", "estimated" or "none".
    pub fn name(self) -> &'static str {
        match self {
            HandednessSource::CONFIG => "config",
            HandednessSource::HINT => "hint",
            HandednessSource::ESTIMATED => "estimated",
            _ => "none",
        }
    }
}

/// The second hand of a frame ([`PoseResult::second`]): the same pose fields as the first
/// hand's in [`PoseResult`], with the same meaning.
///
/// Size 564 bytes, alignment 4 (pinned by `tests/layout.rs`).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("kinehand::HandPose")]
pub struct HandPose {
    /// The hand's id on its stream: stable while the service tracks it ([`PoseResult::hand_id`]).
    pub hand_id: u32,
    /// Left or right ([`PoseResult::handedness`]).
    pub handedness: Handedness,
    /// Where `handedness` came from.
    pub handedness_source: HandednessSource,
    /// How sure, in [0, 1] (1 for config and hint).
    pub handedness_confidence: f32,
    /// 1 when the pose fields hold a pose.
    pub has_pose: u32,
    /// 1 when `params` holds Λ.
    pub has_params: u32,
    /// 1 when `gt_error_mm` holds an error against ground truth of this hand.
    pub has_gt_error: u32,
    /// Mean joint error against the ground truth, mm.
    pub gt_error_mm: f32,
    /// Agreement of the pose with the depth, [0, 1] ([`PoseResult::confidence`]).
    pub confidence: f32,
    /// The cascade's in-plane angle, radians.
    pub alpha_z: f32,
    /// The cascade's hand scale.
    pub scale: f32,
    /// The cascade's translation, mm.
    pub t: [f32; 3],
    /// The hand centre used for pre-processing, camera mm.
    pub com: [f32; 3],
    /// The 21 joints in camera mm.
    pub joints: WireJoints,
    /// Λ ([`PoseResult::params`]).
    pub params: [f32; NUM_PARAMS],
}

impl Default for HandPose {
    fn default() -> Self {
        Self {
            hand_id: 0,
            handedness: Handedness::UNKNOWN,
            handedness_source: HandednessSource::NONE,
            handedness_confidence: 0.0,
            has_pose: 0,
            has_params: 0,
            has_gt_error: 0,
            gt_error_mm: 0.0,
            confidence: 0.0,
            alpha_z: 0.0,
            scale: 0.0,
            t: [0.0; 3],
            com: [0.0; 3],
            joints: [[0.0; 3]; crate::NUM_JOINTS],
            params: [0.0; NUM_PARAMS],
        }
    }
}

/// One hand of a result, the same view for the first and the second
/// ([`PoseResult::hands`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HandView<'a> {
    pub hand_id: u32,
    pub handedness: Handedness,
    pub handedness_source: HandednessSource,
    pub handedness_confidence: f32,
    /// The 21 joints, camera mm.
    pub joints: &'a WireJoints,
    /// Λ when the network regressed it. For a left hand Λ is that of its mirror image
    /// (x → −x in the camera frame): FKINE(Λ) with x negated gives `joints`.
    pub params: Option<&'a [f32; NUM_PARAMS]>,
    pub confidence: f32,
    pub gt_error_mm: Option<f32>,
    pub com: [f32; 3],
}

/// The payload of a result sample: the service's one answer to one frame (DESIGN.md §5).
///
/// Size 1320 bytes, alignment 8 (pinned by `tests/layout.rs`). Pose fields (`joints` …
/// `com`, `hand_id` … `handedness_confidence`) are the frame's first hand and are meaningful
/// only when [`PoseResult::has_pose`] is 1; they are zero otherwise. A frame with two hands
/// carries the other in [`PoseResult::second`] (`hands` is 2); hands are in the order of
/// their ids, so a hand keeps its place while both stay tracked.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("kinehand::PoseResult")]
pub struct PoseResult {
    /// [`WIRE_VERSION`] of the writer.
    pub wire_version: u32,
    /// Stream of the frame.
    pub stream: u32,
    /// Sequence of the frame answered.
    pub sequence: u64,
    /// The frame's `user_tag`, echoed.
    pub user_tag: u64,
    /// The frame's capture time, `CLOCK_MONOTONIC` ns.
    pub capture_ns: u64,
    /// When the service took the frame from shared memory.
    pub received_ns: u64,
    /// When the service published this result.
    pub published_ns: u64,
    /// Results this service run produced for this stream before this one. Consecutive, so
    /// a jump is results this consumer missed (its buffer overflowed, or a publish failed:
    /// docs/RELIABILITY.md); it starts again at 0 when the service restarts.
    pub answer_index: u64,
    /// Frames of this stream the service never received, counted since it started: the
    /// producers' sequence numbers it skipped (overwritten in a full subscriber buffer while
    /// the service was stalled, or lost on the producer's side). Cumulative, so a consumer
    /// that missed results still sees the total.
    pub frames_lost: u64,
    /// What became of the frame.
    pub status: Status,
    /// Why (a code of the status's family; [`Reason::NONE`] for ok).
    pub reason: Reason,
    /// 1 when the pose fields hold a pose, else 0. A `u32`, not `bool`: any bit pattern from a
    /// peer is a valid value.
    pub has_pose: u32,
    /// Crops in the inference batch this frame was part of (0 when none ran): one per hand of
    /// each frame, two for a hand whose side is being estimated (docs/DESIGN.md §5).
    pub batch_size: u32,
    /// Per-stage timings.
    pub timings: StageTimings,
    /// The 21 joints in camera mm (DESIGN.md §1 order).
    pub joints: WireJoints,
    /// Hand parameters Λ (DESIGN.md §2 order).
    pub params: [f32; NUM_PARAMS],
    /// The cascade's translation t (MMCP − COM), mm.
    pub t: [f32; 3],
    /// The cascade's in-plane angle α_z, radians.
    pub alpha_z: f32,
    /// The cascade's hand scale s.
    pub scale: f32,
    /// The hand centre used for pre-processing, camera mm.
    pub com: [f32; 3],
    /// 1 when `gt_error_mm` holds the error against the frame's ground truth (the result has
    /// a pose and the frame carried [`GroundTruth`](crate::GroundTruth)), else 0.
    pub has_gt_error: u32,
    /// Mean 3D distance of the 21 estimated joints to the frame's ground-truth joints
    /// (both camera mm, DESIGN.md §1 order), mm; 0 when `has_gt_error` is 0.
    pub gt_error_mm: f32,
    /// How well the pose agrees with the frame's depth, in [0, 1] (1: every joint lies on the
    /// hand's silhouette just behind its surface; docs/DESIGN.md §5); 0 without a pose. It
    /// ranks frames (a higher value has the smaller error on average), it is not a probability.
    pub confidence: f32,
    /// 1 when `params` holds the hand parameters Λ of the pose (a hand-model network), 0
    /// when not (no pose, or a network that regresses joints directly; DESIGN.md §5).
    pub has_params: u32,
    /// The first hand's id on its stream: the same while the service tracks the hand, and
    /// kept for a hand that leaves the view and comes back within 0.5 s (docs/DESIGN.md §5).
    pub hand_id: u32,
    /// The first hand's side.
    pub handedness: Handedness,
    /// Where `handedness` came from.
    pub handedness_source: HandednessSource,
    /// How sure `handedness` is, [0, 1] (1 for config and hint; for an estimate the share of
    /// the hand's votes that agree).
    pub handedness_confidence: f32,
    /// Hands with a pose in this result: 0, 1 or 2 ([`MAX_HANDS`]).
    pub hands: u32,
    /// Written as 0.
    pub reserved: u32,
    /// The second hand when `hands` is 2 (all zero otherwise).
    pub second: HandPose,
    /// Human-readable reason, UTF-8, NUL-padded ([`PoseResult::reason_text`]).
    pub reason_text: [u8; REASON_TEXT_LEN],
    /// Written as 0 (keeps the size a multiple of 8 without implicit padding).
    pub reserved_end: u32,
}

impl Default for PoseResult {
    fn default() -> Self {
        Self {
            wire_version: WIRE_VERSION,
            stream: 0,
            sequence: 0,
            user_tag: 0,
            capture_ns: 0,
            received_ns: 0,
            published_ns: 0,
            answer_index: 0,
            frames_lost: 0,
            status: Status::OK,
            reason: Reason::NONE,
            has_pose: 0,
            batch_size: 0,
            timings: StageTimings::default(),
            joints: [[0.0; 3]; crate::NUM_JOINTS],
            params: [0.0; NUM_PARAMS],
            t: [0.0; 3],
            alpha_z: 0.0,
            scale: 0.0,
            com: [0.0; 3],
            has_gt_error: 0,
            gt_error_mm: 0.0,
            confidence: 0.0,
            has_params: 0,
            hand_id: 0,
            handedness: Handedness::UNKNOWN,
            handedness_source: HandednessSource::NONE,
            handedness_confidence: 0.0,
            hands: 0,
            reserved: 0,
            second: HandPose::default(),
            reason_text: [0; REASON_TEXT_LEN],
            reserved_end: 0,
        }
    }
}

impl PoseResult {
    /// A result for `frame` with its identity and times filled in (status ok, no pose yet).
    /// Takes only fields that mean something whatever else the header holds, so it is safe on
    /// a malformed frame.
    pub fn for_frame(frame: &FrameHeader, received_ns: u64) -> Self {
        Self {
            stream: frame.stream,
            sequence: frame.sequence,
            user_tag: frame.user_tag,
            capture_ns: frame.capture_ns,
            received_ns,
            ..Self::default()
        }
    }

    /// The answer to a malformed frame: status bad-frame, the reason's code and text.
    pub fn bad_frame(frame: &FrameHeader, received_ns: u64, why: &BadFrameReason) -> Self {
        let mut r = Self::for_frame(frame, received_ns);
        r.set_status(Status::BAD_FRAME, why.reason(), &why.to_string());
        r
    }

    /// Sets status, reason code and text; a status other than ok clears the pose flag.
    pub fn set_status(&mut self, status: Status, reason: Reason, text: &str) {
        self.status = status;
        self.reason = reason;
        if status != Status::OK {
            self.has_pose = 0;
            self.has_params = 0;
            self.has_gt_error = 0;
            self.hands = 0;
            self.second = HandPose::default();
        }
        self.set_reason_text(text);
    }

    /// Writes `text`, cut at a character boundary to at most 63 bytes, NUL-padded.
    pub fn set_reason_text(&mut self, text: &str) {
        let mut end = text.len().min(REASON_TEXT_LEN - 1);
        while !text.is_char_boundary(end) {
            end -= 1;
        }
        self.reason_text = [0; REASON_TEXT_LEN];
        self.reason_text[..end].copy_from_slice(&text.as_bytes()[..end]);
    }

    /// The reason text up to the first NUL. Bytes from a peer that are not UTF-8 end the text
    /// at the last valid character instead of failing.
    pub fn reason_text(&self) -> &str {
        let len = self
            .reason_text
            .iter()
            .position(|&b| b == 0)
            .unwrap_or(REASON_TEXT_LEN);
        let bytes = &self.reason_text[..len];
        match std::str::from_utf8(bytes) {
            Ok(s) => s,
            // valid_up_to is a char boundary, so this second parse cannot fail.
            Err(e) => std::str::from_utf8(&bytes[..e.valid_up_to()]).unwrap_or(""),
        }
    }

    /// The joints when the result holds a pose.
    pub fn pose(&self) -> Option<&WireJoints> {
        (self.has_pose == 1 && self.status == Status::OK).then_some(&self.joints)
    }

    /// The hand parameters Λ (camera frame, DESIGN.md §2 order) when the result holds a pose
    /// and the network regressed them.
    pub fn params(&self) -> Option<&[f32; NUM_PARAMS]> {
        (self.pose().is_some() && self.has_params == 1).then_some(&self.params)
    }

    /// Sets [`PoseResult::gt_error_mm`] to the mean distance of [`PoseResult::joints`] to
    /// `truth` (camera mm) and flags it.
    pub fn set_gt_error(&mut self, truth: &WireJoints) {
        self.gt_error_mm = crate::mean_joint_distance(&self.joints, truth);
        self.has_gt_error = 1;
    }

    /// The mean joint error against the frame's ground truth, mm, when the service could
    /// compute one.
    pub fn gt_error(&self) -> Option<f32> {
        (self.has_gt_error == 1).then_some(self.gt_error_mm)
    }

    /// Every hand with a pose, first then second (none unless the status is ok).
    pub fn hands(&self) -> impl Iterator<Item = HandView<'_>> {
        let first = self.pose().map(|joints| HandView {
            hand_id: self.hand_id,
            handedness: self.handedness,
            handedness_source: self.handedness_source,
            handedness_confidence: self.handedness_confidence,
            joints,
            params: self.params(),
            confidence: self.confidence,
            gt_error_mm: self.gt_error(),
            com: self.com,
        });
        let s = &self.second;
        let second = (first.is_some() && self.hands >= 2 && s.has_pose == 1).then(|| HandView {
            hand_id: s.hand_id,
            handedness: s.handedness,
            handedness_source: s.handedness_source,
            handedness_confidence: s.handedness_confidence,
            joints: &s.joints,
            params: (s.has_params == 1).then_some(&s.params),
            confidence: s.confidence,
            gt_error_mm: (s.has_gt_error == 1).then_some(s.gt_error_mm),
            com: s.com,
        });
        first.into_iter().chain(second)
    }

    /// The hand of `side`, when the result has one.
    pub fn hand_of(&self, side: Handedness) -> Option<HandView<'_>> {
        self.hands().find(|h| h.handedness == side)
    }

    /// Capture → `now_ns` (e.g. when a consumer received it), saturating at 0.
    pub fn age_ns(&self, now_ns: u64) -> u64 {
        now_ns.saturating_sub(self.capture_ns)
    }
}
