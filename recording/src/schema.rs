//! The schemas a recording declares: the byte layout of each message, written from the wire
//! types' real offsets, so that a reader in any language can decode the messages and a
//! recording made with another layout is told apart (`recording check` compares them).

use std::fmt::Write;
use std::mem::{offset_of, size_of};

use kinehand_proto::{FrameHeader, PoseResult, NUM_JOINTS, NUM_PARAMS, REASON_TEXT_LEN};

/// Schema name of the frames channels.
pub const FRAME_SCHEMA: &str = "kinehand.Frame";
/// Schema name of the results channels.
pub const RESULT_SCHEMA: &str = "kinehand.PoseResult";
/// The encoding of both schemas' data: the text this module writes (one field per line).
pub const SCHEMA_ENCODING: &str = "kinehand.c-layout";
/// The message encoding of both channels: the `#[repr(C)]` wire bytes, little-endian.
pub const MESSAGE_ENCODING: &str = "kinehand.wire";

fn push(text: &mut String, offset: usize, ty: &str, name: &str) {
    let _ = writeln!(text, "{offset} {ty} {name}");
}

/// The frame message: a [`FrameHeader`], then its `u16` depth pixels row-major (the payload
/// as the producer sent it; normally `width × height` of them).
pub fn frame_layout() -> String {
    let mut t = format!(
        "# kinehand.Frame, wire version {}: FrameHeader ({} bytes, little-endian, offset type name), then u16 depth pixels row-major to the end of the message\n",
        kinehand_proto::WIRE_VERSION,
        size_of::<FrameHeader>()
    );
    let joints = format!("f32[{NUM_JOINTS}][3]");
    for (off, ty, name) in [
        (offset_of!(FrameHeader, wire_version), "u32", "wire_version"),
        (offset_of!(FrameHeader, stream), "u32", "stream"),
        (offset_of!(FrameHeader, sequence), "u64", "sequence"),
        (offset_of!(FrameHeader, capture_ns), "u64", "capture_ns"),
        (offset_of!(FrameHeader, user_tag), "u64", "user_tag"),
        (offset_of!(FrameHeader, width), "u32", "width"),
        (offset_of!(FrameHeader, height), "u32", "height"),
        (offset_of!(FrameHeader, fx), "f64", "fx"),
        (offset_of!(FrameHeader, fy), "f64", "fy"),
        (offset_of!(FrameHeader, cx), "f64", "cx"),
        (offset_of!(FrameHeader, cy), "f64", "cy"),
        (
            offset_of!(FrameHeader, depth_unit_mm),
            "f32",
            "depth_unit_mm",
        ),
        (offset_of!(FrameHeader, handedness), "u32", "handedness"),
        (offset_of!(FrameHeader, hint.kind), "u32", "hint.kind"),
        (
            offset_of!(FrameHeader, hint.values),
            "f32[4]",
            "hint.values",
        ),
        (
            offset_of!(FrameHeader, ground_truth.present),
            "u32",
            "ground_truth.present",
        ),
        (
            offset_of!(FrameHeader, ground_truth.handedness),
            "u32",
            "ground_truth.handedness",
        ),
        (
            offset_of!(FrameHeader, ground_truth.joints),
            joints.as_str(),
            "ground_truth.joints",
        ),
    ] {
        push(&mut t, off, ty, name);
    }
    push(&mut t, size_of::<FrameHeader>(), "u16[]", "pixels");
    t
}

/// The result message: one [`PoseResult`].
pub fn result_layout() -> String {
    let mut t = format!(
        "# kinehand.PoseResult, wire version {}: PoseResult ({} bytes, little-endian, offset type name)\n",
        kinehand_proto::WIRE_VERSION,
        size_of::<PoseResult>()
    );
    let joints = format!("f32[{NUM_JOINTS}][3]");
    let params = format!("f32[{NUM_PARAMS}]");
    let text = format!("u8[{REASON_TEXT_LEN}]");
    for (off, ty, name) in [
        (offset_of!(PoseResult, wire_version), "u32", "wire_version"),
        (offset_of!(PoseResult, stream), "u32", "stream"),
        (offset_of!(PoseResult, sequence), "u64", "sequence"),
        (offset_of!(PoseResult, user_tag), "u64", "user_tag"),
        (offset_of!(PoseResult, capture_ns), "u64", "capture_ns"),
        (offset_of!(PoseResult, received_ns), "u64", "received_ns"),
        (offset_of!(PoseResult, published_ns), "u64", "published_ns"),
        (offset_of!(PoseResult, answer_index), "u64", "answer_index"),
        (offset_of!(PoseResult, frames_lost), "u64", "frames_lost"),
        (offset_of!(PoseResult, status), "u32", "status"),
        (offset_of!(PoseResult, reason), "u32", "reason"),
        (offset_of!(PoseResult, has_pose), "u32", "has_pose"),
        (offset_of!(PoseResult, batch_size), "u32", "batch_size"),
        (
            offset_of!(PoseResult, timings.queue_ns),
            "u64",
            "timings.queue_ns",
        ),
        (
            offset_of!(PoseResult, timings.preprocess_ns),
            "u64",
            "timings.preprocess_ns",
        ),
        (
            offset_of!(PoseResult, timings.inference_ns),
            "u64",
            "timings.inference_ns",
        ),
        (
            offset_of!(PoseResult, timings.postprocess_ns),
            "u64",
            "timings.postprocess_ns",
        ),
        (
            offset_of!(PoseResult, timings.total_ns),
            "u64",
            "timings.total_ns",
        ),
        (offset_of!(PoseResult, joints), joints.as_str(), "joints"),
        (offset_of!(PoseResult, params), params.as_str(), "params"),
        (offset_of!(PoseResult, t), "f32[3]", "t"),
        (offset_of!(PoseResult, alpha_z), "f32", "alpha_z"),
        (offset_of!(PoseResult, scale), "f32", "scale"),
        (offset_of!(PoseResult, com), "f32[3]", "com"),
        (offset_of!(PoseResult, has_gt_error), "u32", "has_gt_error"),
        (offset_of!(PoseResult, gt_error_mm), "f32", "gt_error_mm"),
        (offset_of!(PoseResult, confidence), "f32", "confidence"),
        (offset_of!(PoseResult, has_params), "u32", "has_params"),
        (offset_of!(PoseResult, hand_id), "u32", "hand_id"),
        (offset_of!(PoseResult, handedness), "u32", "handedness"),
        (
            offset_of!(PoseResult, handedness_source),
            "u32",
            "handedness_source",
        ),
        (
            offset_of!(PoseResult, handedness_confidence),
            "f32",
            "handedness_confidence",
        ),
        (offset_of!(PoseResult, hands), "u32", "hands"),
        (offset_of!(PoseResult, reserved), "u32", "reserved"),
        (
            offset_of!(PoseResult, second.hand_id),
            "u32",
            "second.hand_id",
        ),
        (
            offset_of!(PoseResult, second.handedness),
            "u32",
            "second.handedness",
        ),
        (
            offset_of!(PoseResult, second.handedness_source),
            "u32",
            "second.handedness_source",
        ),
        (
            offset_of!(PoseResult, second.handedness_confidence),
            "f32",
            "second.handedness_confidence",
        ),
        (
            offset_of!(PoseResult, second.has_pose),
            "u32",
            "second.has_pose",
        ),
        (
            offset_of!(PoseResult, second.has_params),
            "u32",
            "second.has_params",
        ),
        (
            offset_of!(PoseResult, second.has_gt_error),
            "u32",
            "second.has_gt_error",
        ),
        (
            offset_of!(PoseResult, second.gt_error_mm),
            "f32",
            "second.gt_error_mm",
        ),
        (
            offset_of!(PoseResult, second.confidence),
            "f32",
            "second.confidence",
        ),
        (
            offset_of!(PoseResult, second.alpha_z),
            "f32",
            "second.alpha_z",
        ),
        (offset_of!(PoseResult, second.scale), "f32", "second.scale"),
        (offset_of!(PoseResult, second.t), "f32[3]", "second.t"),
        (offset_of!(PoseResult, second.com), "f32[3]", "second.com"),
        (
            offset_of!(PoseResult, second.joints),
            joints.as_str(),
            "second.joints",
        ),
        (
            offset_of!(PoseResult, second.params),
            params.as_str(),
            "second.params",
        ),
        (
            offset_of!(PoseResult, reason_text),
            text.as_str(),
            "reason_text",
        ),
    ] {
        push(&mut t, off, ty, name);
    }
    t
}
