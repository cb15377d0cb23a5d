//! Golden layout of every wire type. A failure here means the bytes on the wire changed:
//! bump `WIRE_VERSION`, update these numbers, and tell every peer (C readers included).

use std::mem::{align_of, offset_of, size_of};

use iceoryx2::prelude::ZeroCopySend;
use kinehand_proto::*;

/// Every field's offset, and that the fields tile the struct without implicit padding.
macro_rules! pin {
    ($ty:ty, size $size:expr, align $align:expr, [$($field:tt : $fty:ty => $off:expr),+ $(,)?]) => {{
        assert_eq!(size_of::<$ty>(), $size, "size_of {}", stringify!($ty));
        assert_eq!(align_of::<$ty>(), $align, "align_of {}", stringify!($ty));
        $(
            assert_eq!(
                offset_of!($ty, $field),
                $off,
                "offset_of {}.{}",
                stringify!($ty),
                stringify!($field)
            );
        )+
        let covered = 0 $(+ size_of::<$fty>())+;
        assert_eq!(covered, $size, "{} has implicit padding", stringify!($ty));
    }};
}

#[test]
fn wire_version_is_pinned() {
    assert_eq!(WIRE_VERSION, 6);
    assert_eq!(MAX_HANDS, 2);
    assert_eq!(NUM_JOINTS, 21);
    assert_eq!(NUM_PARAMS, 61);
    assert_eq!(REASON_TEXT_LEN, 64);
    assert_eq!(STATS_STATUS_SLOTS, 8);
    assert_eq!(STATS_STREAM_SLOTS, 64);
    assert_eq!(
        (MAX_WIDTH, MAX_HEIGHT, MAX_PIXELS),
        (4096, 4096, 4096 * 4096)
    );
}

#[test]
fn newtypes_are_u32() {
    pin!(Status, size 4, align 4, [0: u32 => 0]);
    pin!(Reason, size 4, align 4, [0: u32 => 0]);
    pin!(HintKind, size 4, align 4, [0: u32 => 0]);
    pin!(Handedness, size 4, align 4, [0: u32 => 0]);
    pin!(HandednessSource, size 4, align 4, [0: u32 => 0]);
    assert_eq!(
        [
            Handedness::UNKNOWN.0,
            Handedness::LEFT.0,
            Handedness::RIGHT.0
        ],
        [0, 1, 2]
    );
    assert_eq!(
        [
            HandednessSource::NONE.0,
            HandednessSource::CONFIG.0,
            HandednessSource::HINT.0,
            HandednessSource::ESTIMATED.0
        ],
        [0, 1, 2, 3]
    );
}

#[test]
fn hand_hint_layout() {
    pin!(HandHint, size 20, align 4, [
        kind: HintKind => 0,
        values: [f32; 4] => 4,
    ]);
}

#[test]
fn ground_truth_layout() {
    pin!(GroundTruth, size 260, align 4, [
        present: u32 => 0,
        handedness: Handedness => 4,
        joints: [[f32; 3]; 21] => 8,
    ]);
}

#[test]
fn frame_header_layout() {
    pin!(FrameHeader, size 360, align 8, [
        wire_version: u32 => 0,
        stream: u32 => 4,
        sequence: u64 => 8,
        capture_ns: u64 => 16,
        user_tag: u64 => 24,
        width: u32 => 32,
        height: u32 => 36,
        fx: f64 => 40,
        fy: f64 => 48,
        cx: f64 => 56,
        cy: f64 => 64,
        depth_unit_mm: f32 => 72,
        handedness: Handedness => 76,
        hint: HandHint => 80,
        ground_truth: GroundTruth => 100,
    ]);
}

#[test]
fn stage_timings_layout() {
    pin!(StageTimings, size 40, align 8, [
        queue_ns: u64 => 0,
        preprocess_ns: u64 => 8,
        inference_ns: u64 => 16,
        postprocess_ns: u64 => 24,
        total_ns: u64 => 32,
    ]);
}

#[test]
fn pose_result_layout() {
    pin!(PoseResult, size 1320, align 8, [
        wire_version: u32 => 0,
        stream: u32 => 4,
        sequence: u64 => 8,
        user_tag: u64 => 16,
        capture_ns: u64 => 24,
        received_ns: u64 => 32,
        published_ns: u64 => 40,
        answer_index: u64 => 48,
        frames_lost: u64 => 56,
        status: Status => 64,
        reason: Reason => 68,
        has_pose: u32 => 72,
        batch_size: u32 => 76,
        timings: StageTimings => 80,
        joints: [[f32; 3]; 21] => 120,
        params: [f32; 61] => 372,
        t: [f32; 3] => 616,
        alpha_z: f32 => 628,
        scale: f32 => 632,
        com: [f32; 3] => 636,
        has_gt_error: u32 => 648,
        gt_error_mm: f32 => 652,
        confidence: f32 => 656,
        has_params: u32 => 660,
        hand_id: u32 => 664,
        handedness: Handedness => 668,
        handedness_source: HandednessSource => 672,
        handedness_confidence: f32 => 676,
        hands: u32 => 680,
        reserved: u32 => 684,
        second: HandPose => 688,
        reason_text: [u8; 64] => 1252,
        reserved_end: u32 => 1316,
    ]);
}

#[test]
fn hand_pose_layout() {
    pin!(HandPose, size 564, align 4, [
        hand_id: u32 => 0,
        handedness: Handedness => 4,
        handedness_source: HandednessSource => 8,
        handedness_confidence: f32 => 12,
        has_pose: u32 => 16,
        has_params: u32 => 20,
        has_gt_error: u32 => 24,
        gt_error_mm: f32 => 28,
        confidence: f32 => 32,
        alpha_z: f32 => 36,
        scale: f32 => 40,
        t: [f32; 3] => 44,
        com: [f32; 3] => 56,
        joints: [[f32; 3]; 21] => 68,
        params: [f32; 61] => 320,
    ]);
}

#[test]
fn latency_layout() {
    pin!(LatencySummary, size 48, align 8, [
        count: u64 => 0,
        mean_ns: u64 => 8,
        p50_ns: u64 => 16,
        p99_ns: u64 => 24,
        p999_ns: u64 => 32,
        max_ns: u64 => 40,
    ]);
    pin!(StageLatencies, size 288, align 8, [
        queue: LatencySummary => 0,
        preprocess: LatencySummary => 48,
        inference: LatencySummary => 96,
        postprocess: LatencySummary => 144,
        total: LatencySummary => 192,
        end_to_end: LatencySummary => 240,
    ]);
}

#[test]
fn stats_layout() {
    pin!(StreamCounters, size 32, align 8, [
        stream: u32 => 0,
        in_use: u32 => 4,
        frames_in: u64 => 8,
        frames_lost: u64 => 16,
        producer_restarts: u64 => 24,
    ]);
    pin!(Stats, size 2768, align 8, [
        wire_version: u32 => 0,
        streams: u32 => 4,
        workers: u32 => 8,
        reserved: u32 => 12,
        published_ns: u64 => 16,
        uptime_ns: u64 => 24,
        interval_ns: u64 => 32,
        frames_in: u64 => 40,
        frames_out: [u64; 8] => 48,
        frames_gap: u64 => 112,
        batches: u64 => 120,
        publish_errors: u64 => 128,
        memory_refused: u64 => 136,
        interval: StageLatencies => 144,
        cumulative: StageLatencies => 432,
        per_stream: [StreamCounters; 64] => 720,
    ]);
}

/// iceoryx2 compares these names when a port opens a service; they are part of the wire.
#[test]
fn type_names_are_pinned() {
    // SAFETY: type_name only returns the static string set by the derive attribute.
    let names = unsafe {
        [
            <FrameHeader as ZeroCopySend>::type_name(),
            <PoseResult as ZeroCopySend>::type_name(),
            <Stats as ZeroCopySend>::type_name(),
            <HandHint as ZeroCopySend>::type_name(),
            <GroundTruth as ZeroCopySend>::type_name(),
            <Status as ZeroCopySend>::type_name(),
            <Reason as ZeroCopySend>::type_name(),
            <StreamCounters as ZeroCopySend>::type_name(),
            <HandPose as ZeroCopySend>::type_name(),
            <Handedness as ZeroCopySend>::type_name(),
            <HandednessSource as ZeroCopySend>::type_name(),
        ]
    };
    assert_eq!(
        names,
        [
            "kinehand::FrameHeader",
            "kinehand::PoseResult",
            "kinehand::Stats",
            "kinehand::HandHint",
            "kinehand::GroundTruth",
            "kinehand::Status",
            "kinehand::Reason",
            "kinehand::StreamCounters",
            "kinehand::HandPose",
            "kinehand::Handedness",
            "kinehand::HandednessSource",
        ]
    );
}

#[test]
fn defaults_carry_the_wire_version() {
    assert_eq!(FrameHeader::default().wire_version, WIRE_VERSION);
    assert_eq!(PoseResult::default().wire_version, WIRE_VERSION);
    assert_eq!(Stats::default().wire_version, WIRE_VERSION);
    assert_eq!(FrameHeader::default().depth_unit_mm, 1.0);
}
