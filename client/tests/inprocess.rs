//! Both sides in one process: the API contracts of Producer, Consumer and the service-side
//! ports, including malformed frames and frames larger than preallocated.

use std::time::Duration;

use kinehand_client::prelude::*;
use kinehand_client::transport::{self, FrameReceiver, ResultSender, StatsSender};

const WAIT: Duration = Duration::from_secs(10);

fn producer(prefix: &str, max_w: u32, max_h: u32) -> Producer {
    Producer::builder(prefix)
        .max_size(max_w, max_h)
        .intrinsics(Intrinsics::NYU)
        .create()
        .expect("producer")
}

#[test]
fn loans_are_prefilled_and_sequences_continue() {
    let prefix = unique_prefix("loan");
    let node = transport::node("test").expect("node");
    let frames = FrameReceiver::new(&node, &prefix, 0).expect("frames");
    let mut p = producer(&prefix, 64, 48);

    let loan = p.loan(64, 48).expect("loan");
    let h = *loan.header();
    assert_eq!(
        (h.wire_version, h.stream, h.width, h.height),
        (WIRE_VERSION, 0, 64, 48)
    );
    assert_eq!((h.sequence, h.capture_ns), (0, 0));
    assert_eq!((h.fx, h.fy, h.cx, h.cy), (588.03, 587.07, 320.0, 240.0));
    assert!(loan.pixels().iter().all(|&p| p == 0));
    let before = monotonic_ns();
    assert_eq!(p.send(loan).expect("send"), 0);

    // A hand-set sequence re-bases the counter; a hand-set capture time is kept.
    let mut loan = p.loan(64, 48).expect("loan");
    assert_eq!(loan.header().sequence, 1);
    loan.raw_header_mut().sequence = 100;
    loan.set_capture_ns(7);
    assert_eq!(p.send(loan).expect("send"), 100);
    assert_eq!(p.next_sequence(), 101);

    let first = frames.receive(WAIT).expect("receive").expect("frame 0");
    assert_eq!(first.user_header().sequence, 0);
    assert!(first.user_header().capture_ns >= before, "stamped at send");
    assert_eq!(first.payload().len(), 64 * 48);
    let second = frames.receive(WAIT).expect("receive").expect("frame 100");
    assert_eq!(
        (
            second.user_header().sequence,
            second.user_header().capture_ns
        ),
        (100, 7)
    );
}

#[test]
fn the_builder_and_the_typed_setters_write_exactly_what_they_say() {
    let prefix = unique_prefix("setters");
    let node = transport::node("test").expect("node");
    let frames = FrameReceiver::new(&node, &prefix, 3).expect("frames");
    let mut p = Producer::builder(&prefix)
        .stream(3)
        .max_size(32, 24)
        .intrinsics(Intrinsics::new(100.0, 101.0, 15.5, 11.5))
        .depth_unit_mm(0.25)
        .linger(Duration::from_millis(7))
        .create()
        .expect("producer");
    assert_eq!((p.stream(), p.linger()), (3, Duration::from_millis(7)));
    let mut truth = [[0.0f32; 3]; NUM_JOINTS];
    truth[20] = [1.0, -2.0, 650.0];

    let mut loan = p.loan(32, 24).expect("loan");
    loan.set_hint(HandHint::com_uvd(16.0, 12.0, 650.0))
        .set_ground_truth(&truth)
        .set_tag(77)
        .set_capture_ns(12_345);
    p.send(loan).expect("send");
    // Per-frame intrinsics and depth unit override the producer's for that frame only.
    let mut loan = p.loan(32, 24).expect("loan");
    loan.set_intrinsics(Intrinsics::new(200.0, 201.0, 16.0, 12.0))
        .set_depth_unit_mm(1.0);
    p.send(loan).expect("send");

    let got = frames.receive(WAIT).expect("receive").expect("frame 0");
    let h = *got.user_header();
    assert_eq!((h.stream, h.width, h.height), (3, 32, 24));
    assert_eq!((h.fx, h.fy, h.cx, h.cy), (100.0, 101.0, 15.5, 11.5));
    assert_eq!(h.depth_unit_mm, 0.25);
    assert_eq!(h.hint, HandHint::com_uvd(16.0, 12.0, 650.0));
    assert_eq!(h.ground_truth(), Some(&truth));
    assert_eq!((h.user_tag, h.capture_ns), (77, 12_345));
    let got = frames.receive(WAIT).expect("receive").expect("frame 1");
    let h = *got.user_header();
    assert_eq!((h.fx, h.fy, h.cx, h.cy), (200.0, 201.0, 16.0, 12.0));
    assert_eq!(h.depth_unit_mm, 1.0);
    assert_eq!(
        (h.hint, h.ground_truth(), h.user_tag),
        (HandHint::none(), None, 0)
    );
}

#[test]
fn wait_for_service_waits_for_the_service_side_ports() {
    let prefix = unique_prefix("wait-service");
    let p = producer(&prefix, 32, 24);
    let consumer = Consumer::new(&prefix, 0).expect("consumer");
    let short = Duration::from_millis(30);
    assert!(!p.wait_for_service(short), "nothing serves the stream");
    assert!(
        !consumer.wait_for_service(short),
        "nothing publishes results"
    );

    let node = transport::node("test").expect("node");
    let frames = FrameReceiver::new(&node, &prefix, 0).expect("frames");
    assert!(
        !p.wait_for_service(short),
        "a frames reader alone (a recorder) never answers"
    );
    let (tx, rx) = std::sync::mpsc::channel();
    let handle = std::thread::spawn(move || {
        std::thread::sleep(Duration::from_millis(50));
        let node = transport::node("late-service").expect("node");
        let sender = ResultSender::new(&node, &prefix, 0).expect("sender");
        rx.recv().expect("the test's go-ahead to leave");
        drop((sender, node));
    });
    assert!(consumer.wait_for_service(WAIT), "a publisher appeared");
    assert!(
        p.wait_for_service(WAIT),
        "frames taken and results published"
    );
    tx.send(()).expect("send");
    handle.join().expect("thread");
    drop(frames);
}

#[test]
fn frames_larger_than_preallocated_still_go_through() {
    let prefix = unique_prefix("grow");
    let node = transport::node("test").expect("node");
    let frames = FrameReceiver::new(&node, &prefix, 0).expect("frames");
    let mut p = producer(&prefix, 64, 48);
    let pixels: Vec<u16> = (0..640 * 480).map(|i| (i % 4096) as u16).collect();
    let loan = p
        .loan_copy(640, 480, &pixels)
        .expect("a bigger loan grows the segment");
    p.send(loan).expect("send");
    let got = frames.receive(WAIT).expect("receive").expect("frame");
    assert_eq!(got.payload(), &pixels[..]);
    assert_eq!(got.user_header().validate_frame(got.payload()), Ok(()));
}

#[test]
fn impossible_sizes_are_refused_at_loan() {
    let prefix = unique_prefix("size");
    let mut p = producer(&prefix, 64, 48);
    for (w, h) in [(0, 48), (64, 0), (MAX_WIDTH + 1, 1), (1, MAX_HEIGHT + 1)] {
        assert!(
            matches!(
                p.loan(w, h),
                Err(SendError::FrameSize(FrameSizeError { width, height, .. }))
                    if (width, height) == (w, h)
            ),
            "{w}x{h}"
        );
    }
    assert!(matches!(
        p.loan_copy(4, 4, &[1; 15]),
        Err(SendError::PixelCount { got: 15, .. })
    ));
    assert!(matches!(
        Producer::builder(&prefix)
            .stream(1)
            .max_size(0, 480)
            .create(),
        Err(CreateError::FrameSize(_))
    ));
    assert!(matches!(
        Consumer::new(&"x".repeat(300), 0),
        Err(CreateError::ServiceName(_))
    ));
}

use kinehand_client::proto::{MAX_HEIGHT, MAX_WIDTH};
use kinehand_client::{CreateError, FrameSizeError, ReceiveError, SendError};

/// The service's view: a header that lies is caught by validation on the receiving side.
#[test]
fn malformed_frames_are_caught_on_the_receiving_side() {
    let prefix = unique_prefix("bad");
    let node = transport::node("test").expect("node");
    let frames = FrameReceiver::new(&node, &prefix, 0).expect("frames");
    let mut p = producer(&prefix, 64, 48);

    type Breaker = fn(&mut FrameHeader);
    let cases: [(Breaker, Reason); 5] = [
        (|h| h.width = 65, Reason::LENGTH_MISMATCH),
        (|h| h.wire_version = 99, Reason::WIRE_VERSION),
        (|h| h.fx = f64::NAN, Reason::BAD_INTRINSICS),
        (|h| h.height = 100_000, Reason::TOO_LARGE),
        (|_| {}, Reason::ALL_ZERO_DEPTH),
    ];
    for (break_it, _) in &cases {
        let mut loan = p.loan(64, 48).expect("loan");
        break_it(loan.raw_header_mut());
        p.send(loan).expect("a lying header is still sent");
    }
    for (_, reason) in cases {
        let f = frames.receive(WAIT).expect("receive").expect("frame");
        let why = f
            .user_header()
            .validate_frame(f.payload())
            .expect_err("rejected");
        assert_eq!(why.reason(), reason);
    }
}

#[test]
fn consumer_next_try_next_and_latest() {
    let prefix = unique_prefix("consumer");
    let node = transport::node("test").expect("node");
    let sender = ResultSender::new(&node, &prefix, 0).expect("sender");
    let consumer = Consumer::new(&prefix, 0).expect("consumer");

    assert_eq!(consumer.try_next().expect("try"), None);
    assert_eq!(
        consumer.next(Duration::from_millis(30)).expect("next"),
        Next::Timeout,
        "times out empty"
    );

    let mut r = PoseResult::default();
    for seq in 0..5 {
        r.sequence = seq;
        assert_eq!(sender.send(&r).expect("send"), 1, "one subscriber");
    }
    let first = consumer.next(WAIT).expect("next").result().expect("result");
    assert_eq!(first.sequence, 0);
    assert!(first.published_ns > 0, "stamped by the sender");
    assert_eq!(
        consumer.try_next().expect("try").map(|r| r.sequence),
        Some(1)
    );
    assert_eq!(
        consumer.latest().expect("latest").map(|r| r.sequence),
        Some(4)
    );
    assert_eq!(consumer.latest().expect("latest"), None, "drained");

    // A result sent from another thread wakes a blocked next().
    let handle = std::thread::spawn(move || {
        std::thread::sleep(Duration::from_millis(50));
        let r = PoseResult {
            sequence: 9,
            ..PoseResult::default()
        };
        sender.send(&r).expect("send");
        sender
    });
    let woke = consumer
        .next(WAIT)
        .expect("next")
        .result()
        .expect("woken by the event");
    assert_eq!(woke.sequence, 9);
    let _sender = handle.join().expect("thread");
}

#[test]
fn a_result_of_another_wire_version_is_refused_clearly_and_the_next_one_still_comes() {
    let prefix = unique_prefix("wire-version");
    let node = transport::node("test").expect("node");
    let sender = ResultSender::new(&node, &prefix, 0).expect("sender");
    let consumer = Consumer::new(&prefix, 0).expect("consumer");
    let old = PoseResult {
        wire_version: 3,
        sequence: 1,
        ..PoseResult::default()
    };
    sender.send(&old).expect("send");
    let good = PoseResult {
        sequence: 2,
        answer_index: 1,
        ..PoseResult::default()
    };
    sender.send(&good).expect("send");
    let err = consumer.next(WAIT).expect_err("version 3 is refused");
    assert!(
        matches!(
            err,
            ReceiveError::WireVersion {
                found: 3,
                expected: kinehand_client::proto::WIRE_VERSION
            }
        ),
        "{err:?}"
    );
    assert_eq!(
        err.to_string(),
        format!(
            "result of wire version 3, this client reads version {}: update the client or the service",
            kinehand_client::proto::WIRE_VERSION
        )
    );
    let next = consumer.next(WAIT).expect("next").result().expect("result");
    assert_eq!(next.sequence, 2);
    assert_eq!(
        consumer.missed(),
        0,
        "the refused result was taken, not missed"
    );
}

#[test]
fn pose_at_follows_the_results_taken() {
    let prefix = unique_prefix("pose-at");
    let node = transport::node("test").expect("node");
    let sender = ResultSender::new(&node, &prefix, 0).expect("sender");
    let mut consumer = Consumer::new(&prefix, 0).expect("consumer");
    assert_eq!(consumer.pose_at(0), None, "not enabled");
    consumer.enable_pose_at(None);
    let ms = 1_000_000u64;
    let pose = |seq: u64, capture_ns: u64, x: f32| PoseResult {
        sequence: seq,
        answer_index: seq,
        capture_ns,
        has_pose: 1,
        joints: [[x, 0.0, 500.0]; NUM_JOINTS],
        ..PoseResult::default()
    };
    sender.send(&pose(0, 100 * ms, 10.0)).expect("send");
    sender.send(&pose(1, 110 * ms, 20.0)).expect("send");
    // A result without a pose leaves the poses as they were.
    let none = PoseResult {
        sequence: 2,
        answer_index: 2,
        capture_ns: 120 * ms,
        status: Status::NO_HAND,
        ..PoseResult::default()
    };
    sender.send(&none).expect("send");
    while consumer
        .next(Duration::from_millis(100))
        .expect("next")
        .result()
        .is_some()
    {}
    assert_eq!(consumer.pose_at(105 * ms).map(|j| j[0][0]), Some(15.0));
    assert_eq!(consumer.pose_at(120 * ms).map(|j| j[0][0]), Some(30.0));
}

#[test]
fn pose_at_keeps_each_hand_apart_by_its_id() {
    let prefix = unique_prefix("pose-at-hands");
    let node = transport::node("test").expect("node");
    let sender = ResultSender::new(&node, &prefix, 0).expect("sender");
    let mut consumer = Consumer::new(&prefix, 0).expect("consumer");
    consumer.enable_pose_at(None);
    let ms = 1_000_000u64;
    // Hands 4 (x 10, 20) and 9 (x -10, -30); the third result has hand 9 first and alone.
    let two = |seq: u64, t: u64, a: f32, b: f32| {
        let mut r = PoseResult {
            sequence: seq,
            answer_index: seq,
            capture_ns: t * ms,
            has_pose: 1,
            hands: 2,
            hand_id: 4,
            joints: [[a, 0.0, 500.0]; NUM_JOINTS],
            ..PoseResult::default()
        };
        r.second.hand_id = 9;
        r.second.has_pose = 1;
        r.second.joints = [[b, 0.0, 500.0]; NUM_JOINTS];
        r
    };
    sender.send(&two(0, 100, 10.0, -10.0)).expect("send");
    sender.send(&two(1, 110, 20.0, -30.0)).expect("send");
    let mut alone = two(2, 120, -50.0, 0.0);
    (alone.hands, alone.hand_id) = (1, 9);
    sender.send(&alone).expect("send");
    while consumer
        .next(Duration::from_millis(100))
        .expect("next")
        .result()
        .is_some()
    {}
    assert_eq!(
        consumer.hand_pose_at(4, 105 * ms).map(|j| j[0][0]),
        Some(15.0)
    );
    // Hand 9: -10, -30, then -50 at 120 ms; halfway between the last two is -40.
    assert_eq!(
        consumer.hand_pose_at(9, 115 * ms).map(|j| j[0][0]),
        Some(-40.0)
    );
    assert_eq!(consumer.hand_pose_at(7, 115 * ms), None, "no such hand");
    // pose_at follows the newest result's first hand: 9 now.
    assert_eq!(consumer.pose_at(115 * ms).map(|j| j[0][0]), Some(-40.0));
}

#[test]
fn stats_reach_a_watcher() {
    let prefix = unique_prefix("stats");
    let node = transport::node("test").expect("node");
    let watcher = StatsConsumer::new(&prefix).expect("watcher");
    assert_eq!(watcher.latest().expect("latest"), None);
    let sender = StatsSender::new(&node, &prefix).expect("stats sender");
    let mut stats = Stats {
        frames_in: 42,
        ..Stats::default()
    };
    stats.count_out(Status::OK);
    sender.send(&stats).expect("send");

    let got = watcher.next(WAIT).expect("next").result().expect("stats");
    assert_eq!(got.frames_in, 42);
    assert_eq!(got.out(Status::OK), 1);
}

#[test]
fn ports_are_send() {
    fn is_send<T: Send>() {}
    is_send::<Producer>();
    is_send::<Consumer>();
    is_send::<FrameLoan>();
    is_send::<FrameReceiver>();
    is_send::<ResultSender>();
    is_send::<transport::FrameSample>();
}
