//! The validation error paths the service relies on, and the status / reason codes.

use kinehand_proto::*;

fn good_header(width: u32, height: u32) -> FrameHeader {
    let mut h = FrameHeader {
        width,
        height,
        ..FrameHeader::default()
    };
    h.set_intrinsics(475.065948, 475.065857, 315.944855, 245.287079);
    h
}

fn reason_of(h: &FrameHeader, len: usize) -> Reason {
    h.validate(len).expect_err("should be rejected").reason()
}

#[test]
fn a_good_frame_passes() {
    let h = good_header(640, 480);
    let mut pixels = vec![0u16; 640 * 480];
    pixels[1234] = 700;
    assert_eq!(h.validate_frame(&pixels), Ok(()));
}

#[test]
fn wire_version_is_checked_first() {
    let mut h = good_header(0, 0);
    h.wire_version = WIRE_VERSION + 1;
    assert_eq!(
        h.validate(0),
        Err(BadFrameReason::WireVersion {
            found: WIRE_VERSION + 1
        })
    );
    assert_eq!(reason_of(&h, 0), Reason::WIRE_VERSION);
}

#[test]
fn zero_sizes_are_rejected() {
    for (w, h) in [(0, 480), (640, 0), (0, 0)] {
        assert_eq!(reason_of(&good_header(w, h), 0), Reason::ZERO_SIZE);
    }
}

#[test]
fn huge_sizes_are_rejected_before_the_length() {
    let h = good_header(MAX_WIDTH + 1, 10);
    assert_eq!(reason_of(&h, 10), Reason::TOO_LARGE);
    let h = good_header(10, u32::MAX);
    assert_eq!(reason_of(&h, 10), Reason::TOO_LARGE);
    // The maximum itself is fine.
    let h = good_header(MAX_WIDTH, MAX_HEIGHT);
    assert_eq!(h.validate(MAX_PIXELS), Ok(()));
}

#[test]
fn length_must_be_width_times_height() {
    let h = good_header(640, 480);
    assert_eq!(
        h.validate(640 * 480 - 1),
        Err(BadFrameReason::LengthMismatch {
            expected: 640 * 480,
            actual: 640 * 480 - 1
        })
    );
    assert_eq!(reason_of(&h, 640 * 480 + 1), Reason::LENGTH_MISMATCH);
    assert_eq!(reason_of(&h, 0), Reason::LENGTH_MISMATCH);
}

#[test]
fn intrinsics_must_be_finite_and_focal_lengths_positive() {
    let cases: [fn(&mut FrameHeader); 11] = [
        |h| h.fx = f64::NAN,
        |h| h.fy = f64::INFINITY,
        |h| h.fx = 0.0,
        |h| h.fy = -587.07,
        |h| h.cx = f64::NAN,
        |h| h.cy = f64::NEG_INFINITY,
        |h| h.set_intrinsics(0.0, 0.0, 0.0, 0.0),
        // Finite but absurd: back-projection would divide by ~0 or lose all precision.
        |h| h.fx = 1e-300,
        |h| h.fy = 1e6,
        |h| h.cx = 3e38,
        |h| h.cy = -(MAX_PRINCIPAL_PX + 1.0),
    ];
    for set in cases {
        let mut h = good_header(4, 4);
        set(&mut h);
        assert_eq!(reason_of(&h, 16), Reason::BAD_INTRINSICS, "{h:?}");
    }
    // Unset intrinsics (the default) are rejected, not silently used.
    let h = FrameHeader {
        width: 4,
        height: 4,
        ..FrameHeader::default()
    };
    assert_eq!(reason_of(&h, 16), Reason::BAD_INTRINSICS);
}

#[test]
fn depth_unit_must_be_finite_and_positive() {
    // 1e-20 once made the automatic localizer's histogram window overflow.
    for unit in [0.0, -1.0, f32::NAN, f32::INFINITY, 1e-20, 5e-4, 2e3] {
        let mut h = good_header(4, 4);
        h.depth_unit_mm = unit;
        assert_eq!(reason_of(&h, 16), Reason::BAD_DEPTH_UNIT, "unit {unit}");
    }
    for unit in [
        0.125,
        1.0,
        *DEPTH_UNIT_MM_RANGE.start(),
        *DEPTH_UNIT_MM_RANGE.end(),
    ] {
        let mut h = good_header(4, 4);
        h.depth_unit_mm = unit;
        assert_eq!(h.validate(16), Ok(()), "unit {unit}");
    }
    // Off-image principal points of a crop are fine.
    let mut h = good_header(4, 4);
    h.cx = -MAX_PRINCIPAL_PX;
    assert_eq!(h.validate(16), Ok(()));
}

#[test]
fn hints_are_checked() {
    let good = [
        HandHint::none(),
        HandHint::com_uvd(320.0, 240.0, 450.0),
        HandHint::bounding_box(10.0, 20.0, 110.0, 140.0),
    ];
    for hint in good {
        let mut h = good_header(640, 480);
        h.hint = hint;
        assert_eq!(h.validate(640 * 480), Ok(()), "{hint:?}");
    }
    // A box that only touches the image partly is fine; one beside it is not.
    let partly = HandHint::bounding_box(-50.0, 400.0, 30.0, 600.0);
    let beside = [
        HandHint::bounding_box(5000.0, 20.0, 6000.0, 140.0),
        HandHint::bounding_box(10.0, 480.0, 110.0, 600.0),
        HandHint::bounding_box(-100.0, 20.0, 0.0, 140.0),
        HandHint::bounding_box(10.0, -90.0, 110.0, -10.0),
    ];
    let mut h = good_header(640, 480);
    h.hint = partly;
    assert_eq!(h.validate(640 * 480), Ok(()));
    for hint in beside {
        h.hint = hint;
        assert_eq!(reason_of(&h, 640 * 480), Reason::BAD_HINT, "{hint:?}");
    }
    let bad = [
        HandHint {
            kind: HintKind(7),
            values: [0.0; 4],
        },
        HandHint::com_uvd(f32::NAN, 240.0, 450.0),
        HandHint::com_uvd(320.0, 240.0, 0.0),
        // Absurd depths: no cube of that size or distance means anything.
        HandHint::com_uvd(320.0, 240.0, 1e-30),
        HandHint::com_uvd(320.0, 240.0, 0.5),
        HandHint::com_uvd(320.0, 240.0, 1e9),
        HandHint::com_uvd(320.0, 240.0, f32::MAX),
        HandHint::bounding_box(10.0, 20.0, 10.0, 140.0),
        HandHint::bounding_box(10.0, 200.0, 110.0, 140.0),
        HandHint::bounding_box(10.0, 20.0, f32::INFINITY, 140.0),
    ];
    for hint in bad {
        let mut h = good_header(4, 4);
        h.hint = hint;
        assert_eq!(reason_of(&h, 16), Reason::BAD_HINT, "{hint:?}");
    }
    assert_eq!(
        HandHint::com_uvd(1.0, 2.0, 3.0).get(),
        Ok(Some(Hint::ComUvd {
            u: 1.0,
            v: 2.0,
            depth_mm: 3.0
        }))
    );
}

#[test]
fn hint_depths_at_the_ends_of_the_range_pass() {
    for depth in [*HINT_DEPTH_MM_RANGE.start(), *HINT_DEPTH_MM_RANGE.end()] {
        let mut h = good_header(4, 4);
        h.hint = HandHint::com_uvd(1.0, 1.0, depth);
        assert_eq!(h.validate(16), Ok(()), "{depth}");
    }
}

#[test]
fn a_capture_time_ahead_of_the_receive_time_is_rejected_past_the_tolerance() {
    let mut h = good_header(4, 4);
    h.capture_ns = 5_000_000_000;
    assert_eq!(h.check_capture_time(5_000_000_000), Ok(()));
    assert_eq!(h.check_capture_time(9_000_000_000), Ok(()), "in the past");
    let edge = 5_000_000_000 - FUTURE_CAPTURE_TOLERANCE_NS;
    assert_eq!(h.check_capture_time(edge), Ok(()), "within the tolerance");
    let why = h.check_capture_time(edge - 1).unwrap_err();
    assert_eq!(why.reason(), Reason::CAPTURE_IN_FUTURE);
    assert_eq!(why.reason().status(), Some(Status::BAD_FRAME));
    h.capture_ns = u64::MAX;
    assert_eq!(
        h.check_capture_time(0),
        Err(BadFrameReason::CaptureInFuture {
            ahead_us: u64::MAX / 1000
        })
    );
}

#[test]
fn ground_truth_is_checked() {
    let mut h = good_header(4, 4);
    h.ground_truth = GroundTruth::new([[1.0, 2.0, 300.0]; 21]);
    assert_eq!(h.validate(16), Ok(()));
    assert_eq!(h.ground_truth().map(|j| j[0]), Some([1.0, 2.0, 300.0]));

    h.ground_truth.joints[20][2] = f32::NAN;
    assert_eq!(reason_of(&h, 16), Reason::BAD_GROUND_TRUTH);

    let mut h = good_header(4, 4);
    h.ground_truth.present = 2;
    assert_eq!(reason_of(&h, 16), Reason::BAD_GROUND_TRUTH);
    assert_eq!(h.ground_truth(), None);
}

#[test]
fn all_zero_depth_is_its_own_check() {
    let h = good_header(4, 4);
    let zeros = [0u16; 16];
    assert_eq!(h.validate(zeros.len()), Ok(()), "the header alone is fine");
    assert_eq!(h.validate_frame(&zeros), Err(BadFrameReason::AllZeroDepth));
    assert_eq!(
        FrameHeader::check_depth(&zeros).map_err(|e| e.reason()),
        Err(Reason::ALL_ZERO_DEPTH)
    );
    let mut one = zeros;
    one[15] = 1;
    assert_eq!(h.validate_frame(&one), Ok(()));
}

#[test]
fn every_rejection_text_fits_the_wire_field_uncut() {
    let extremes = [
        BadFrameReason::WireVersion { found: u32::MAX },
        BadFrameReason::ZeroSize {
            width: u32::MAX,
            height: 0,
        },
        BadFrameReason::TooLarge {
            width: u32::MAX,
            height: u32::MAX,
        },
        BadFrameReason::LengthMismatch {
            expected: u64::MAX,
            actual: usize::MAX,
        },
        BadFrameReason::BadIntrinsics {
            fx: -f32::MAX,
            fy: f32::MIN_POSITIVE,
            cx: f32::NAN,
            cy: f32::NEG_INFINITY,
        },
        BadFrameReason::BadDepthUnit { value: -f32::MAX },
        BadFrameReason::BadHint { kind: u32::MAX },
        BadFrameReason::BadGroundTruth { present: u32::MAX },
        BadFrameReason::BadHandedness { value: u32::MAX },
        BadFrameReason::AllZeroDepth,
        BadFrameReason::CaptureInFuture { ahead_us: u64::MAX },
    ];
    for why in extremes {
        let text = why.to_string();
        assert!(
            text.len() < REASON_TEXT_LEN,
            "{text:?} is {} bytes",
            text.len()
        );
        let r = PoseResult::bad_frame(&FrameHeader::default(), 5, &why);
        assert_eq!(r.reason_text(), text);
        assert_eq!(r.reason, why.reason());
        assert_eq!(r.status, Status::BAD_FRAME);
        assert_eq!(why.reason().status(), Some(Status::BAD_FRAME));
    }
}

#[test]
fn status_round_trips_and_unknown_codes_are_data() {
    for (i, s) in Status::ALL.iter().enumerate() {
        assert_eq!(s.0, i as u32, "codes are dense");
        assert!(s.is_known());
        assert_eq!(Status::from_name(s.name()), Some(*s));
        assert_eq!(Status(s.0), *s);
        assert_eq!(s.to_string(), s.name());
    }
    let future = Status(99);
    assert!(!future.is_known());
    assert_eq!(future.name(), "unknown");
    assert_eq!(future.to_string(), "unknown(99)");
    assert_eq!(Status::from_name("unknown"), None);
}

#[test]
fn reasons_round_trip_and_belong_to_one_status() {
    let mut seen = std::collections::HashSet::new();
    for r in Reason::ALL {
        assert!(seen.insert(r.0), "duplicate code {}", r.0);
        assert!(r.is_known());
        assert_eq!(Reason::from_name(r.name()), Some(r));
        assert!(r.status().is_some(), "{r} has no family");
    }
    assert_eq!(Reason::NONE.status(), Some(Status::OK));
    assert_eq!(Reason::OVER_BUDGET.status(), Some(Status::LATE));
    assert_eq!(Reason::NOTHING_IN_RANGE.status(), Some(Status::NO_HAND));
    assert_eq!(
        Reason::NON_FINITE_OUTPUT.status(),
        Some(Status::MODEL_ERROR)
    );
    // A newer peer's code still tells its family.
    assert_eq!(Reason(177).status(), Some(Status::BAD_FRAME));
    assert!(!Reason(177).is_known());
    assert_eq!(Reason(177).to_string(), "unknown(177)");
    assert_eq!(Reason(9000).status(), None);
}

#[test]
fn results_carry_status_and_reason_across_a_byte_copy() {
    // What a peer reads is the bytes: copy through a byte buffer as shared memory would.
    let mut r = PoseResult::for_frame(&good_header(4, 4), 42);
    r.set_status(
        Status::LATE,
        Reason::OVER_BUDGET,
        "age 31.2 ms > budget 30 ms",
    );
    let bytes: [u8; std::mem::size_of::<PoseResult>()] =
        // SAFETY: PoseResult is repr(C), Copy and has no padding (tests/layout.rs).
        unsafe { std::mem::transmute(r) };
    // SAFETY: every bit pattern is a valid PoseResult: only integers, floats and u8 arrays.
    let back: PoseResult = unsafe { std::mem::transmute(bytes) };
    assert_eq!(back.status, Status::LATE);
    assert_eq!(back.reason, Reason::OVER_BUDGET);
    assert_eq!(back.reason_text(), "age 31.2 ms > budget 30 ms");
    assert_eq!(back.received_ns, 42);
}

#[test]
fn reason_text_is_cut_at_a_char_boundary_and_survives_garbage() {
    let mut r = PoseResult::default();
    let long = "é".repeat(40); // 80 bytes
    r.set_reason_text(&long);
    assert_eq!(r.reason_text(), "é".repeat(31)); // 62 bytes: 63 would split a char
    assert_eq!(r.reason_text[63], 0, "always NUL-terminated");

    r.reason_text = [b'a'; REASON_TEXT_LEN];
    assert_eq!(
        r.reason_text().len(),
        REASON_TEXT_LEN,
        "a peer may fill all 64"
    );
    r.reason_text[3] = 0xFF;
    assert_eq!(r.reason_text(), "aaa", "invalid UTF-8 ends the text");
}

#[test]
fn a_status_other_than_ok_clears_the_pose() {
    let mut r = PoseResult {
        has_pose: 1,
        ..PoseResult::default()
    };
    assert!(r.pose().is_some());
    r.set_status(
        Status::MODEL_ERROR,
        Reason::NON_FINITE_OUTPUT,
        "NaN in ParamNet",
    );
    assert_eq!(r.has_pose, 0);
    assert!(r.pose().is_none());
    assert_eq!(r.age_ns(10), 10);
}

#[test]
fn stats_count_by_status_with_an_overflow_slot() {
    let mut s = Stats::default();
    s.count_out(Status::OK);
    s.count_out(Status::OK);
    s.count_out(Status::LATE);
    s.count_out(Status(12));
    assert_eq!(s.out(Status::OK), 2);
    assert_eq!(s.out(Status::LATE), 1);
    assert_eq!(s.frames_out[STATS_STATUS_SLOTS - 1], 1);
    assert_eq!(s.frames_out_total(), 4);
}

#[test]
fn gt_error_is_the_mean_joint_distance_and_goes_with_the_pose() {
    let mut r = PoseResult {
        has_pose: 1,
        ..PoseResult::default()
    };
    assert_eq!(r.gt_error(), None, "no ground truth by default");
    let mut truth = r.joints;
    // Joint 0 is 21 mm away (a 3-4-… right triangle scaled), the others exact: mean 1 mm.
    truth[0] = [r.joints[0][0] + 12.6, r.joints[0][1] + 16.8, r.joints[0][2]];
    r.set_gt_error(&truth);
    let e = r.gt_error().expect("set");
    assert!((e - 1.0).abs() < 1e-5, "{e}");
    r.set_status(Status::LATE, Reason::OVER_BUDGET, "late");
    assert_eq!(r.gt_error(), None, "no pose, no error");
}

#[test]
fn an_unknown_handedness_of_the_frame_or_its_ground_truth_is_a_bad_hint() {
    let mut h = good_header(4, 2);
    for side in [Handedness::UNKNOWN, Handedness::LEFT, Handedness::RIGHT] {
        h.handedness = side;
        h.ground_truth.handedness = side;
        assert_eq!(h.validate(8), Ok(()));
    }
    h.handedness = Handedness(3);
    assert_eq!(
        h.validate(8),
        Err(BadFrameReason::BadHandedness { value: 3 })
    );
    assert_eq!(
        BadFrameReason::BadHandedness { value: 3 }.reason(),
        Reason::BAD_HINT
    );
    h.handedness = Handedness::LEFT;
    h.ground_truth.handedness = Handedness(7);
    assert_eq!(h.validate(8).unwrap_err().to_string(), "bad handedness 7");
}

#[test]
fn hands_lists_the_first_and_the_second_hand_only_with_a_pose() {
    let mut r = PoseResult {
        has_pose: 1,
        hands: 2,
        hand_id: 4,
        handedness: Handedness::RIGHT,
        handedness_source: HandednessSource::ESTIMATED,
        handedness_confidence: 0.75,
        confidence: 0.9,
        ..PoseResult::default()
    };
    r.joints[0] = [1.0, 2.0, 3.0];
    r.second = HandPose {
        hand_id: 7,
        handedness: Handedness::LEFT,
        has_pose: 1,
        has_gt_error: 1,
        gt_error_mm: 5.5,
        ..HandPose::default()
    };
    r.second.joints[0] = [-1.0, 2.0, 3.0];
    let hands: Vec<HandView> = r.hands().collect();
    assert_eq!(hands.len(), 2);
    assert_eq!(
        (hands[0].hand_id, hands[0].handedness, hands[0].joints[0]),
        (4, Handedness::RIGHT, [1.0, 2.0, 3.0])
    );
    assert_eq!(hands[0].handedness_source.name(), "estimated");
    assert_eq!(hands[0].params, None, "has_params is 0");
    assert_eq!(hands[0].gt_error_mm, None);
    assert_eq!(
        (hands[1].hand_id, hands[1].joints[0], hands[1].gt_error_mm),
        (7, [-1.0, 2.0, 3.0], Some(5.5))
    );
    assert_eq!(r.hand_of(Handedness::LEFT).map(|h| h.hand_id), Some(7));
    assert_eq!(r.hand_of(Handedness::UNKNOWN), None);
    // hands = 1 hides the second; a failed frame has none and clears the second.
    r.hands = 1;
    assert_eq!(r.hands().count(), 1);
    r.hands = 2;
    r.set_status(Status::LATE, Reason::OVER_BUDGET, "late");
    assert_eq!(r.hands().count(), 0);
    assert_eq!((r.hands, r.second), (0, HandPose::default()));
}
