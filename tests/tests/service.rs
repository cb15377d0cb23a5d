//! The service as a real process over real shared memory, with a real (untrained) exported
//! cascade: every frame answered once and in order, several consumers of one stream, a burst
//! from a producer that exits at once, malformed frames, a bad model, two streams, a killed
//! consumer, overload under a small budget, a newest-first stream, a smoothed stream, a killed
//! and restarted service, the search for another hand on its idle-priority thread.
//!
//! Every test uses its own iceoryx2 prefix, bounds every wait, and kills its children when it
//! ends, passing or failing ([`Proc`]). The tests take turns (one service at a time), so the
//! loaded 2-core machine runs one libtorch process of ours at once. Nothing here asserts a
//! time: the budget logic of the overload test is checked from the results' own timestamps.

use std::path::Path;
use std::process::{Command, ExitStatus};
use std::time::{Duration, Instant};

use kinehand_client::prelude::*;
use kinehand_client::transport::qos;
use kinehand_tests::process::Proc;

mod common;
use common::*;

#[test]
fn every_frame_is_answered_exactly_once_in_order() {
    let _turn = serial();
    let prefix = unique_prefix("svc-order");
    // A budget no scheduling hiccup reaches: every frame gets a pose.
    let mut svc = service(
        &prefix,
        &["--latency-budget-ms", "30000", "--stats-interval-ms", "200"],
    );
    let consumer = Consumer::new(&prefix, 0).expect("consumer");
    let stats = StatsConsumer::new(&prefix).expect("stats consumer");
    let mut p = producer(&prefix, 0);
    const N: u64 = 100;
    let results = exchange(&consumer, N, 8, |i| send_frame(&mut p, i, HandHint::none()));
    assert_in_order(&results, 0);
    for r in &results {
        assert_eq!(
            r.status,
            Status::OK,
            "#{}: {} {}",
            r.sequence,
            r.reason,
            r.reason_text()
        );
        let joints = r.pose().expect("a pose");
        assert!(joints.iter().flatten().all(|v| v.is_finite()));
        assert!(
            r.com[2] > 400.0 && r.com[2] < 600.0,
            "the blob's centre: {:?}",
            r.com
        );
        assert!(r.batch_size >= 1);
        assert!(r.timings.inference_ns > 0 && r.timings.total_ns > 0);
    }
    assert!(
        consumer
            .next(Duration::from_millis(500))
            .expect("receive")
            .result()
            .is_none(),
        "exactly once: nothing more"
    );

    // The stats service counts them.
    let deadline = Instant::now() + RESULT_WAIT;
    let last = loop {
        assert!(Instant::now() < deadline, "no stats counting {N} frames");
        if let Some(s) = stats.next(Duration::from_secs(1)).expect("stats").result() {
            if s.frames_out_total() >= N {
                break s;
            }
        }
    };
    assert_eq!(last.frames_in, N);
    assert_eq!(last.out(Status::OK), N);
    // Two workers: the default.
    assert_eq!((last.streams, last.workers, last.frames_gap), (1, 2, 0));
    assert_eq!(last.cumulative.end_to_end.count, N);
    assert!(last.cumulative.inference.p50_ns > 0 && last.batches > 0);

    // SIGTERM: a clean stop with the summary.
    svc.signal("TERM");
    let status = svc.wait(STARTUP);
    assert!(status.success(), "clean exit: {status:?}");
    svc.expect("kinehand-service summary", Duration::from_secs(10));
    let mut ok_line = None;
    while let Some(l) = svc.line(Duration::from_secs(2)) {
        if l.starts_with("ok ") {
            ok_line = Some(l);
        }
    }
    let ok_line = ok_line.expect("a status row for ok");
    assert!(
        ok_line.split_whitespace().nth(1) == Some("100"),
        "{ok_line}"
    );
    // Frames without a hint: the first found automatically, the following by tracking.
    let stderr = svc.stderr_text();
    let tracked = logged_count(&stderr, "tracking ");
    assert!(tracked > 0, "tracking seeded localization: {stderr}");
}

#[test]
fn several_consumers_of_one_stream_each_see_every_result_in_order() {
    let _turn = serial();
    let prefix = unique_prefix("svc-fanout");
    let _svc = service(&prefix, &["--latency-budget-ms", "30000"]);
    // Two consumers here (each with its own node, as separate applications have) and one in
    // a process of its own, all there before the first frame.
    let here = [
        Consumer::new(&prefix, 0).expect("consumer a"),
        Consumer::new(&prefix, 0).expect("consumer b"),
    ];
    let mut there = consumer_process(&prefix);
    let mut p = producer(&prefix, 0);
    const N: u64 = 60;
    let first = exchange(&here[0], N, 8, |i| send_frame(&mut p, i, HandHint::none()));
    assert_in_order(&first, 0);
    // The second one was not read meanwhile: its buffer (256) holds all N.
    let mut second = Vec::new();
    while (second.len() as u64) < N {
        match here[1].next(RESULT_WAIT).expect("receive").result() {
            Some(r) => second.push(r),
            None => panic!("consumer b got {} of {N}", second.len()),
        }
    }
    assert_eq!(first, second, "the same results, in the same order");
    assert_eq!(
        results_of(&mut there, N as usize),
        (0..N).collect::<Vec<_>>(),
        "the consumer process got every result in order"
    );
    for c in &here {
        assert_eq!(c.try_next().expect("receive"), None, "exactly once");
    }
}

#[test]
fn a_burst_from_a_producer_that_exits_at_once_is_answered_in_full() {
    let _turn = serial();
    let prefix = unique_prefix("svc-burst");
    let svc = service(&prefix, &["--latency-budget-ms", "30000"]);
    let consumer = Consumer::new(&prefix, 0).expect("consumer");
    // A burst the service's frames buffer holds, from a process that ends right after
    // sending. The service is stopped meanwhile, so it certainly has not connected to the
    // new producer's shared memory before the producer is done: what was a race under load
    // (the frames removed with the exiting producer) happens every time here.
    let burst = qos::FRAMES_SUBSCRIBER_BUFFER as u64;
    svc.stop();
    let mut producer = helper_process(
        "helper_producer",
        &prefix,
        &[
            ("KINEHAND_HELPER_FRAMES", burst.to_string()),
            ("KINEHAND_HELPER_LINGER_S", "120".into()),
        ],
    );
    producer.expect(&format!("sent {burst}"), STARTUP);
    let early_exit = producer.wait_timeout(Duration::from_secs(1));
    svc.signal("CONT");
    assert!(
        early_exit.is_none(),
        "the producer left ({early_exit:?}) before the service could answer its frames"
    );
    let status = producer.wait(STARTUP);
    assert!(status.success(), "{status:?}");
    let mut results = Vec::new();
    while (results.len() as u64) < burst {
        match consumer.next(RESULT_WAIT).expect("receive").result() {
            Some(r) => results.push(r),
            None => panic!("{} of {burst} burst frames answered", results.len()),
        }
    }
    assert_in_order(&results, 0);
    assert_eq!(consumer.try_next().expect("receive"), None, "exactly once");
}

#[test]
fn malformed_frames_get_bad_frame_with_the_reason_and_serving_goes_on() {
    let _turn = serial();
    let prefix = unique_prefix("svc-bad");
    // Busy-polling here (the other tests wait on the WaitSet).
    let mut svc = service(&prefix, &["--latency-budget-ms", "30000", "--spin"]);
    let consumer = Consumer::new(&prefix, 0).expect("consumer");
    let mut p = producer(&prefix, 0);

    type Spoil = fn(&mut FrameHeader);
    let cases: &[(&str, Spoil, Reason)] = &[
        ("length", |h| h.width += 1, Reason::LENGTH_MISMATCH),
        ("zero size", |h| h.width = 0, Reason::ZERO_SIZE),
        (
            "huge size",
            |h| {
                h.width = 100_000;
                h.height = 100_000
            },
            Reason::TOO_LARGE,
        ),
        ("all-zero depth", |_| {}, Reason::ALL_ZERO_DEPTH),
        (
            "wire version",
            |h| h.wire_version = 99,
            Reason::WIRE_VERSION,
        ),
        (
            "NaN intrinsics",
            |h| h.fx = f64::NAN,
            Reason::BAD_INTRINSICS,
        ),
        ("unknown hint", |h| h.hint.kind.0 = 7, Reason::BAD_HINT),
        ("wrong stream", |h| h.stream = 9, Reason::STREAM_MISMATCH),
        (
            "bad depth unit",
            |h| h.depth_unit_mm = -1.0,
            Reason::BAD_DEPTH_UNIT,
        ),
        // Finite but absurd values that once reached the localizer and panicked there.
        (
            "tiny depth unit",
            |h| h.depth_unit_mm = 1e-20,
            Reason::BAD_DEPTH_UNIT,
        ),
        (
            "absurd intrinsics",
            |h| h.fx = 1e-300,
            Reason::BAD_INTRINSICS,
        ),
        (
            "a box beside the image",
            |h| h.hint = HandHint::bounding_box(5000.0, 20.0, 6000.0, 140.0),
            Reason::BAD_HINT,
        ),
    ];
    // Bad and good frames alternate: each bad one is answered and the next good one served.
    let total = 2 * cases.len() as u64;
    let results = exchange(&consumer, total, 4, |i| {
        let mut frame = p.loan(W, H).expect("loan");
        let case = &cases[(i / 2) as usize];
        if i % 2 == 1 || case.2 != Reason::ALL_ZERO_DEPTH {
            render(frame.pixels_mut(), i);
        }
        frame.raw_header_mut().user_tag = i;
        if i % 2 == 0 {
            (case.1)(frame.raw_header_mut());
        }
        p.send(frame).expect("send")
    });
    assert_eq!(results.len() as u64, total);
    for (i, r) in results.iter().enumerate() {
        assert_eq!(r.sequence, i as u64, "in order");
        let case = &cases[i / 2];
        if i % 2 == 0 {
            assert_eq!(
                r.status,
                Status::BAD_FRAME,
                "{}: {:?}",
                case.0,
                r.reason_text()
            );
            assert_eq!(r.reason, case.2, "{}: {}", case.0, r.reason_text());
            assert!(!r.reason_text().is_empty(), "{}: a reason text", case.0);
            assert!(r.pose().is_none());
        } else {
            assert_eq!(
                r.status,
                Status::OK,
                "the frame after {}: {} {}",
                case.0,
                r.reason,
                r.reason_text()
            );
        }
    }
    assert!(svc.is_running());
}

/// The one `kinehand-service: …` error line of a process that failed to start.
fn failed_start(args: &[&str], path: &Path) -> (ExitStatus, String) {
    let mut command = Command::new(SERVICE);
    command
        .arg("--model-dir")
        .arg(path)
        .args([
            "--prefix",
            &unique_prefix("svc-model"),
            "--run-seconds",
            "60",
        ])
        .args(args);
    let mut p = Proc::spawn("service", command);
    // Returns once both pipes are closed, so all of stdout and stderr is in.
    let status = p.wait(STARTUP);
    while let Some(l) = p.line(Duration::ZERO) {
        assert_ne!(l, "ready", "a service that cannot start is never ready");
    }
    let stderr = p.stderr_text();
    let line = stderr
        .lines()
        .find(|l| l.starts_with("kinehand-service: "))
        .unwrap_or_else(|| panic!("no error line in:\n{stderr}"))
        .to_owned();
    (status, line)
}

#[test]
fn a_missing_or_corrupt_model_fails_at_start_with_a_clear_message() {
    let _turn = serial();
    let tmp = Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!(
        "service-bad-models-{}-{}",
        std::process::id(),
        monotonic_ns()
    ));
    std::fs::create_dir_all(&tmp).unwrap();

    let missing = tmp.join("no-such-model");
    let (status, line) = failed_start(&[], &missing);
    assert_eq!(status.code(), Some(2), "{line}");
    assert!(
        line.contains(&*missing.to_string_lossy()),
        "names the path: {line}"
    );
    assert!(line.contains("manifest.json"), "names the file: {line}");

    let corrupt = tmp.join("corrupt");
    std::fs::create_dir_all(&corrupt).unwrap();
    for f in ["manifest.json", "cascade.pt"] {
        std::fs::copy(model().join(f), corrupt.join(f)).unwrap();
    }
    std::fs::write(
        corrupt.join("cascade.pt"),
        b"this is not a TorchScript archive",
    )
    .unwrap();
    let (status, line) = failed_start(&[], &corrupt);
    assert_eq!(status.code(), Some(2), "{line}");
    assert!(line.contains("cascade.pt"), "names the file: {line}");
    assert!(line.contains("corrupt"), "says why: {line}");

    let mismatched = tmp.join("mismatched");
    std::fs::create_dir_all(&mismatched).unwrap();
    std::fs::copy(model().join("cascade.pt"), mismatched.join("cascade.pt")).unwrap();
    let manifest = std::fs::read_to_string(model().join("manifest.json")).unwrap();
    let manifest = manifest.replace("\"input_px\": 176", "\"input_px\": 128");
    assert!(
        manifest.contains("\"input_px\": 128"),
        "test set-up: {manifest}"
    );
    std::fs::write(mismatched.join("manifest.json"), manifest).unwrap();
    let (status, line) = failed_start(&[], &mismatched);
    assert_eq!(status.code(), Some(2), "{line}");
    assert!(line.contains("input_px"), "says what: {line}");

    // A bad configuration fails the same way, before loading anything.
    let (status, line) = failed_start(&["--workers", "0"], model());
    assert_eq!(status.code(), Some(2), "{line}");
    assert!(line.contains("workers"), "{line}");
    std::fs::remove_dir_all(&tmp).unwrap();
}

#[test]
fn two_streams_each_consumer_sees_only_its_stream_in_order() {
    let _turn = serial();
    let prefix = unique_prefix("svc-two");
    let _svc = service(
        &prefix,
        &[
            "--streams",
            "0,1",
            "--latency-budget-ms",
            "30000",
            "--workers",
            "2",
        ],
    );
    let c0 = Consumer::new(&prefix, 0).expect("consumer 0");
    let c1 = Consumer::new(&prefix, 1).expect("consumer 1");
    let mut p0 = producer(&prefix, 0);
    let mut p1 = producer(&prefix, 1);
    const N: u64 = 40;
    // Stream 0 carries a COM hint, stream 1 a box; frames of both interleave.
    let (mut r0, mut r1) = (Vec::new(), Vec::new());
    let deadline = Instant::now() + STARTUP;
    let (mut s0, mut s1) = (0u64, 0u64);
    while (r0.len() as u64) < N || (r1.len() as u64) < N {
        assert!(
            Instant::now() < deadline,
            "{} + {} results",
            r0.len(),
            r1.len()
        );
        if s0 < N && s0 - (r0.len() as u64) < 4 {
            send_frame(&mut p0, s0, HandHint::com_uvd(300.0, 240.0, 455.0));
            s0 += 1;
        }
        if s1 < N && s1 - (r1.len() as u64) < 4 {
            send_frame(
                &mut p1,
                s1,
                HandHint::bounding_box(250.0, 130.0, 350.0, 290.0),
            );
            s1 += 1;
        }
        while let Some(r) = c0
            .next(Duration::from_millis(20))
            .expect("receive")
            .result()
        {
            r0.push(r);
        }
        while let Some(r) = c1
            .next(Duration::from_millis(20))
            .expect("receive")
            .result()
        {
            r1.push(r);
        }
    }
    assert_in_order(&r0, 0);
    assert_in_order(&r1, 1);
    for r in r0.iter().chain(&r1) {
        assert_eq!(r.status, Status::OK, "{} {}", r.reason, r.reason_text());
    }
    // The COM hint is the centre (back-projected).
    assert!((r0[0].com[2] - 455.0).abs() < 1e-3, "{:?}", r0[0].com);
    assert_eq!(c0.try_next().unwrap(), None);
    assert_eq!(c1.try_next().unwrap(), None);
}

/// A consumer process of stream 0, its port open (`ready` seen).
fn consumer_process(prefix: &str) -> Proc {
    let mut p = helper_process("helper_consumer", prefix, &[]);
    p.expect("ready", STARTUP);
    p
}

/// The sequence numbers of `n` `result SEQ STATUS` lines of a consumer process, each line's
/// status `ok`.
fn results_of(consumer: &mut Proc, n: usize) -> Vec<u64> {
    (0..n)
        .map(|_| {
            let line = consumer.expect("result ", RESULT_WAIT);
            let rest = &line["result ".len()..];
            assert!(rest.ends_with(" ok"), "{line}");
            rest.split(' ').next().unwrap().parse().unwrap()
        })
        .collect()
}

/// Not a test: the body of the consumer process of `consumer_process`; prints
/// `result SEQ STATUS` per result.
#[test]
#[ignore = "helper process, started by the tests"]
fn helper_consumer() {
    let Ok(prefix) = std::env::var("KINEHAND_HELPER_PREFIX") else {
        return;
    };
    let consumer = Consumer::new(&prefix, 0).expect("consumer");
    // On a line of its own: libtest has written "test helper_consumer ... " without a newline.
    println!("\nready");
    let end = Instant::now() + Duration::from_secs(300);
    while Instant::now() < end {
        if let Some(r) = consumer
            .next(Duration::from_millis(200))
            .expect("receive")
            .result()
        {
            println!("result {} {}", r.sequence, r.status);
        }
    }
}

/// Not a test: a producer process that sends `KINEHAND_HELPER_FRAMES` frames of stream 0 at
/// once, prints `sent N` and ends — its `Producer` lingering on drop (at most
/// `KINEHAND_HELPER_LINGER_S`) until the last frame is answered.
#[test]
#[ignore = "helper process, started by the tests"]
fn helper_producer() {
    let Ok(prefix) = std::env::var("KINEHAND_HELPER_PREFIX") else {
        return;
    };
    let var = |k: &str| std::env::var(k).unwrap_or_else(|_| panic!("{k} not set"));
    let frames: u64 = var("KINEHAND_HELPER_FRAMES").parse().unwrap();
    let linger: f64 = var("KINEHAND_HELPER_LINGER_S").parse().unwrap();
    let mut p = producer(&prefix, 0);
    p.set_linger(Duration::from_secs_f64(linger));
    for i in 0..frames {
        send_frame(&mut p, i, HandHint::none());
    }
    println!("\nsent {frames}");
}

#[test]
fn a_consumer_killed_mid_stream_leaves_the_service_serving() {
    let _turn = serial();
    let prefix = unique_prefix("svc-kill");
    let mut svc = service(&prefix, &["--latency-budget-ms", "30000"]);
    let watcher = Consumer::new(&prefix, 0).expect("consumer");
    let mut p = producer(&prefix, 0);
    let mut i = 0u64;

    let mut victim = consumer_process(&prefix);
    let mut seen = 0;
    let deadline = Instant::now() + STARTUP;
    while seen < 5 {
        assert!(Instant::now() < deadline, "victim saw {seen} results");
        exchange(&watcher, 1, 1, |_| send_frame(&mut p, i, HandHint::none()));
        i += 1;
        while let Some(l) = victim.line(Duration::from_millis(10)) {
            seen += usize::from(l.starts_with("result"));
        }
    }
    victim.kill();

    // More results than a dead subscriber's buffer holds; the other consumer gets them all.
    let n = 2 * qos::RESULTS_SUBSCRIBER_BUFFER as u64;
    let first = i;
    let results = exchange(&watcher, n, 8, |_| {
        let s = send_frame(&mut p, i, HandHint::none());
        i += 1;
        s
    });
    let seqs: Vec<u64> = results.iter().map(|r| r.sequence).collect();
    assert_eq!(seqs, (first..first + n).collect::<Vec<_>>(), "none lost");
    assert!(results.iter().all(|r| r.status == Status::OK));
    assert!(svc.is_running(), "the service survived the killed consumer");

    // A new consumer process attaches and sees the frames sent after it is ready.
    let mut fresh = consumer_process(&prefix);
    let first = i;
    exchange(&watcher, 10, 4, |_| {
        let s = send_frame(&mut p, i, HandHint::none());
        i += 1;
        s
    });
    let seqs = results_of(&mut fresh, 10);
    assert_eq!(seqs, (first..first + 10).collect::<Vec<_>>(), "in order");
    assert!(svc.is_running());
}

#[test]
fn overload_answers_every_frame_and_the_excess_late() {
    let _turn = serial();
    let prefix = unique_prefix("svc-overload");
    const BUDGET_MS: f64 = 5.0;
    // One worker, batches of one, no window: a queue of 4 frames in front of it.
    let mut svc = service(
        &prefix,
        &[
            "--latency-budget-ms",
            "5",
            "--max-batch",
            "1",
            "--batch-window-us",
            "0",
        ],
    );
    let consumer = Consumer::new(&prefix, 0).expect("consumer");
    let mut p = producer(&prefix, 0);
    const N: u64 = 300;
    // Bursts of up to 14 unanswered frames: far more than one worker takes at once.
    let mut results = exchange(&consumer, N, 14, |i| {
        send_frame(&mut p, i, HandHint::none())
    });
    let count =
        |results: &[PoseResult], s: Status| results.iter().filter(|r| r.status == s).count() as u64;
    let late = count(&results, Status::LATE);
    // Then calm: one frame at a time, until one is served (each finds an idle worker).
    for i in N..N + 50 {
        if results.iter().any(|r| r.status == Status::OK) {
            break;
        }
        results.extend(exchange(&consumer, 1, 1, |_| {
            send_frame(&mut p, i, HandHint::none())
        }));
    }
    assert_in_order(&results, 0);
    let n = results.len() as u64;
    let ok = count(&results, Status::OK);
    eprintln!("overload: {}", status_counts(&results));
    assert_eq!(
        ok + count(&results, Status::LATE),
        n,
        "only ok and late: {}",
        status_counts(&results)
    );
    assert!(late > 0, "the excess is late: {}", status_counts(&results));
    assert!(ok > 0, "frames are served: {}", status_counts(&results));
    let budget_ns = (BUDGET_MS * 1e6) as u64;
    for r in &results {
        // The age when the worker started on it, from the result's own stamps.
        let age_at_start = r.received_ns - r.capture_ns + r.timings.queue_ns;
        match r.status {
            Status::OK => {
                assert!(
                    age_at_start <= budget_ns,
                    "an ok frame started at {age_at_start} ns, over the {budget_ns} ns budget"
                );
            }
            _ => {
                assert!(
                    r.reason == Reason::OVER_BUDGET || r.reason == Reason::QUEUE_FULL,
                    "{} {}",
                    r.reason,
                    r.reason_text()
                );
                if r.reason == Reason::OVER_BUDGET {
                    assert!(age_at_start > budget_ns, "late at {age_at_start} ns");
                }
                assert!(r.pose().is_none());
            }
        }
    }
    assert!(svc.is_running());
}

#[test]
fn a_newest_first_stream_answers_overtaken_frames_superseded_and_serves_the_newest() {
    let _turn = serial();
    let prefix = unique_prefix("svc-newest");
    // One worker, a budget no frame reaches: only superseding makes a frame late.
    let mut svc = service(
        &prefix,
        &[
            "--workers",
            "1",
            "--latency-budget-ms",
            "30000",
            "--newest-first",
            "0",
        ],
    );
    let consumer = Consumer::new(&prefix, 0).expect("consumer");
    let mut p = producer(&prefix, 0);
    // A burst of 30 (below the 40-frame subscriber buffer): while the worker runs the first,
    // the others queue up, and it takes them together.
    const N: u64 = 30;
    for round in 0..3u64 {
        let base = round * N;
        for i in base..base + N {
            send_frame(&mut p, i, HandHint::none());
        }
        let mut results = Vec::new();
        while (results.len() as u64) < N {
            match consumer.next(RESULT_WAIT).expect("receive").result() {
                Some(r) => results.push(r),
                None => panic!("no result for {RESULT_WAIT:?}: {} of {N}", results.len()),
            }
        }
        for (k, r) in results.iter().enumerate() {
            assert_eq!(
                r.sequence,
                base + k as u64,
                "in order, none lost, none twice"
            );
            let superseded = r.status == Status::LATE && r.reason == Reason::SUPERSEDED;
            assert!(
                r.status == Status::OK || superseded,
                "only ok and superseded: {}",
                status_counts(&results)
            );
            if superseded {
                assert!(r.pose().is_none());
            }
        }
        // The newest frame of a burst is never overtaken.
        assert_eq!(results.last().unwrap().status, Status::OK);
        let superseded = results.iter().filter(|r| r.status == Status::LATE).count();
        eprintln!("newest-first burst {round}: {}", status_counts(&results));
        if superseded > 0 {
            assert!(svc.is_running());
            return;
        }
    }
    panic!("three bursts of {N} frames on one worker and no frame was superseded");
}

#[test]
fn a_smoothed_stream_publishes_the_one_euro_filter_of_the_raw_joints() {
    let _turn = serial();
    let prefix = unique_prefix("svc-smooth");
    // One worker at batch 1: both streams' identical frames give identical raw estimates.
    let _svc = service(
        &prefix,
        &[
            "--streams",
            "0,1",
            "--smooth",
            "1",
            "--workers",
            "1",
            "--max-batch",
            "1",
            "--latency-budget-ms",
            "30000",
        ],
    );
    let (c0, c1) = (
        Consumer::new(&prefix, 0).expect("consumer 0"),
        Consumer::new(&prefix, 1).expect("consumer 1"),
    );
    let (mut p0, mut p1) = (producer(&prefix, 0), producer(&prefix, 1));
    const N: u64 = 30;
    let hint = HandHint::com_uvd(300.0, 240.0, 455.0);
    let raw = exchange(&c0, N, 1, |i| send_frame(&mut p0, i, hint));
    let smooth = exchange(&c1, N, 1, |i| send_frame(&mut p1, i, hint));
    assert_in_order(&raw, 0);
    assert_in_order(&smooth, 1);
    let mut filter = kinehand_client::smoothing::JointFilter::new(Default::default());
    let mut moved = 0.0f64;
    for (r, s) in raw.iter().zip(&smooth) {
        assert_eq!((r.status, s.status), (Status::OK, Status::OK));
        assert_eq!(
            r.params, s.params,
            "frame {}: the same raw estimate, Λ unfiltered",
            r.sequence
        );
        let expect = filter.filter(s.capture_ns, &r.joints);
        for (j, (e, got)) in expect.iter().zip(&s.joints).enumerate() {
            for c in 0..3 {
                assert!(
                    (e[c] - got[c]).abs() < 1e-3,
                    "frame {} joint {j}: {} published, {} expected",
                    s.sequence,
                    got[c],
                    e[c]
                );
                moved += f64::from((got[c] - r.joints[j][c]).abs());
            }
        }
    }
    // The frames change every time, so the filter must have moved the joints.
    assert!(
        moved > 1.0,
        "smoothing changed the joints by {moved} mm in all"
    );
}

#[test]
fn a_killed_and_restarted_service_needs_no_clean_up() {
    let _turn = serial();
    let prefix = unique_prefix("svc-restart");
    let mut first = service(&prefix, &["--latency-budget-ms", "30000"]);
    let consumer = Consumer::new(&prefix, 0).expect("consumer");
    let mut p = producer(&prefix, 0);
    let mut i = 0u64;
    // One frame, its result (others skipped), within `wait`.
    let mut round_trip = |p: &mut Producer, wait: Duration| -> Option<Status> {
        let seq = send_frame(p, i, HandHint::none());
        i += 1;
        let end = Instant::now() + wait;
        while Instant::now() < end {
            if let Some(r) = consumer
                .next(Duration::from_millis(100))
                .expect("receive")
                .result()
            {
                if r.sequence == seq {
                    return Some(r.status);
                }
            }
        }
        None
    };
    for _ in 0..5 {
        assert_eq!(round_trip(&mut p, RESULT_WAIT), Some(Status::OK));
    }

    first.kill();
    // No service: frames go nowhere, but neither side fails.
    for _ in 0..5 {
        send_frame(&mut p, 0, HandHint::none());
    }

    let _second = service(&prefix, &["--latency-budget-ms", "30000"]);
    let deadline = Instant::now() + STARTUP;
    while round_trip(&mut p, Duration::from_secs(2)).is_none() {
        assert!(Instant::now() < deadline, "no result after the restart");
    }
    for _ in 0..5 {
        assert_eq!(round_trip(&mut p, RESULT_WAIT), Some(Status::OK));
    }
}

/// Per thread of `pid`: its name and scheduling policy (`/proc/PID/task/TID/stat` field 41).
fn threads_of(pid: u32) -> Vec<(String, u32)> {
    let mut out = Vec::new();
    for t in std::fs::read_dir(format!("/proc/{pid}/task")).expect("the service's threads") {
        let dir = t.expect("a thread").path();
        let (Ok(comm), Ok(stat)) = (
            std::fs::read_to_string(dir.join("comm")),
            std::fs::read_to_string(dir.join("stat")),
        ) else {
            continue; // ended meanwhile
        };
        // Fields after the name's closing parenthesis start at field 3.
        let after = &stat[stat.rfind(')').expect("stat has a name") + 1..];
        let policy = after
            .split_whitespace()
            .nth(41 - 3)
            .and_then(|f| f.parse().ok())
            .expect("a policy field");
        out.push((comm.trim().to_string(), policy));
    }
    out
}

/// The number after `key` in the service's summary log line.
fn logged_count(stderr: &str, key: &str) -> u64 {
    stderr
        .split(key)
        .nth(1)
        .and_then(|s| {
            s.split(|c: char| !c.is_ascii_digit())
                .find(|w| !w.is_empty())
        })
        .and_then(|w| w.parse().ok())
        .unwrap_or_else(|| panic!("no {key:?} in:\n{stderr}"))
}

#[test]
fn the_search_for_another_hand_runs_on_a_thread_of_idle_priority_and_the_frames_go_on() {
    const SCHED_OTHER: u32 = 0;
    const SCHED_IDLE: u32 = 5;
    let _turn = serial();
    let prefix = unique_prefix("svc-search");
    // Room for a second hand, and a search on every tracked frame.
    let mut svc = service(
        &prefix,
        &["--latency-budget-ms", "30000", "--detect-interval-ms", "0"],
    );
    let threads = threads_of(svc.pid());
    let policy = |name: &str| {
        let found: Vec<u32> = threads
            .iter()
            .filter(|(n, _)| n.starts_with(name))
            .map(|(_, p)| *p)
            .collect();
        assert!(!found.is_empty(), "no thread {name}: {threads:?}");
        found
    };
    assert_eq!(policy("kh-search"), [SCHED_IDLE], "{threads:?}");
    assert_eq!(policy("kh-worker-"), [SCHED_OTHER; 2], "{threads:?}");
    assert_eq!(policy("kh-publisher"), [SCHED_OTHER], "{threads:?}");

    let consumer = Consumer::new(&prefix, 0).expect("consumer");
    let mut p = producer(&prefix, 0);
    const N: u64 = 40;
    let results = exchange(&consumer, N, 4, |i| send_frame(&mut p, i, HandHint::none()));
    assert_in_order(&results, 0);
    assert!(
        results.iter().all(|r| r.status == Status::OK),
        "{}",
        status_counts(&results)
    );
    svc.signal("TERM");
    assert!(svc.wait(STARTUP).success());
    let stderr = svc.stderr_text();
    // Every frame localized by tracking searches beside its hand (one blob: nothing found),
    // on the searcher or, while its queue is full, skipped; a frame found automatically
    // does not (the untrained model loses the blob now and then).
    let tracked = logged_count(&stderr, "tracking ");
    let searched = logged_count(&stderr, "searches for another hand ");
    let skipped = logged_count(&stderr, "searches skipped (searcher busy) ");
    assert!(tracked > 0, "{stderr}");
    assert_eq!(searched + skipped, tracked, "{stderr}");
    assert!(searched > 0, "{stderr}");
    assert_eq!(logged_count(&stderr, "hands found "), 0, "{stderr}");

    // One hand at most: no room for another, no searcher.
    let prefix = unique_prefix("svc-nosearch");
    let svc = service(&prefix, &["--max-hands", "1"]);
    let threads = threads_of(svc.pid());
    assert!(threads.iter().all(|(n, _)| n != "kh-search"), "{threads:?}");
    assert!(
        threads.iter().any(|(n, _)| n == "kh-worker-0"),
        "{threads:?}"
    );
}

/// The results of `n` frames of the rendered hand (one at a time) from a service started
/// with `args` (one worker at batch 1, so the same frames give the same raw estimates).
fn run_frames(tag: &str, n: u64, args: &[&str]) -> Vec<PoseResult> {
    let prefix = unique_prefix(tag);
    let mut all = vec![
        "--workers",
        "1",
        "--max-batch",
        "1",
        "--latency-budget-ms",
        "30000",
    ];
    all.extend_from_slice(args);
    let _svc = service(&prefix, &all);
    let consumer = Consumer::new(&prefix, 0).expect("consumer");
    let mut p = producer(&prefix, 0);
    let hint = HandHint::com_uvd(300.0, 240.0, 455.0);
    let results = exchange(&consumer, n, 1, |i| send_frame(&mut p, i, hint));
    assert_in_order(&results, 0);
    for r in &results {
        assert_eq!(
            (r.status, r.has_params),
            (Status::OK, 1),
            "frame {}: {}",
            r.sequence,
            r.reason_text()
        );
    }
    results
}

fn shape_of(r: &PoseResult) -> [f32; 30] {
    r.params[6..36].try_into().expect("30 shape values")
}

fn mean_distance(a: &PoseResult, b: &PoseResult) -> f64 {
    a.joints
        .iter()
        .zip(&b.joints)
        .map(|(p, q)| {
            (0..3)
                .map(|c| f64::from(p[c] - q[c]).powi(2))
                .sum::<f64>()
                .sqrt()
        })
        .sum::<f64>()
        / NUM_JOINTS as f64
}

/// FKINE of a result's Λ against its joints, largest distance, mm.
fn fkine_gap(r: &PoseResult) -> f64 {
    let mut p = kinehand_hand::params::HandParams::default();
    for (d, &s) in p.0.iter_mut().zip(&r.params) {
        *d = f64::from(s);
    }
    let fk = kinehand_hand::fkine::HandModel::default().fkine(&p);
    fk.iter()
        .zip(&r.joints)
        .map(|(f, j)| {
            (0..3)
                .map(|c| (f[c] - f64::from(j[c])).powi(2))
                .sum::<f64>()
                .sqrt()
        })
        .fold(0.0, f64::max)
}

/// The per-parameter median of `shapes` (an odd count).
fn median(shapes: &[[f32; 30]]) -> [f32; 30] {
    let mut m = [0.0f32; 30];
    for (i, v) in m.iter_mut().enumerate() {
        let mut col: Vec<f32> = shapes.iter().map(|s| s[i]).collect();
        col.sort_by(f32::total_cmp);
        *v = col[col.len() / 2];
    }
    m
}

#[test]
fn a_locked_shape_is_the_median_of_the_first_frames_and_reposes_every_later_frame() {
    let _turn = serial();
    const N: u64 = 12;
    const K: usize = 5;
    let lock = ["--lock-shape-after", "5", "--lock-shape-confidence", "0"];
    let raw = run_frames("svc-lock-off", N, &["--lock-shape-after", "0"]);
    let fkine = run_frames(
        "svc-lock-fkine",
        N,
        &[&lock[..], &["--lock-shape-refine", "fkine"]].concat(),
    );
    let ik = run_frames(
        "svc-lock-ik",
        N,
        &[&lock[..], &["--lock-shape-refine", "ik"]].concat(),
    );
    // Before the lock: the cascade's own estimate, in every run.
    for k in 0..K {
        assert_eq!(fkine[k].params, raw[k].params, "frame {k} before the lock");
        assert_eq!(fkine[k].joints, raw[k].joints);
        assert_eq!(ik[k].params, raw[k].params);
    }
    // fkine: the median of the first K regressed shapes, with each frame's regressed pose.
    let regressed: Vec<[f32; 30]> = raw[..K].iter().map(shape_of).collect();
    let locked = median(&regressed);
    // ik: the median of the shapes measured from the first K frames' joints.
    let measured: Vec<[f32; 30]> = raw[..K]
        .iter()
        .map(|r| {
            let joints = r
                .joints
                .map(|j| nalgebra::Vector3::new(f64::from(j[0]), f64::from(j[1]), f64::from(j[2])));
            let m = kinehand_hand::shape::shape_from_joints(&joints).expect("a measurable hand");
            m.shape.0.map(|v| v as f32)
        })
        .collect();
    let locked_ik = median(&measured);
    for k in K..N as usize {
        assert_eq!(shape_of(&fkine[k]), locked, "frame {k}: the locked shape");
        assert_eq!(
            fkine[k].params[..6],
            raw[k].params[..6],
            "the frame's own pose"
        );
        assert_eq!(fkine[k].params[36..], raw[k].params[36..]);
        assert_eq!(shape_of(&ik[k]), shape_of(&ik[K]), "frame {k}: one shape");
        for (i, (a, b)) in shape_of(&ik[k]).iter().zip(&locked_ik).enumerate() {
            assert!(
                (a - b).abs() < 0.05,
                "frame {k} shape value {i}: {a} vs {b}"
            );
        }
        for r in [&fkine[k], &ik[k]] {
            let gap = fkine_gap(r);
            assert!(gap < 0.05, "frame {k}: joints {gap} mm from FKINE of Λ");
        }
        // The IK pose follows the cascade's joints with the measured shape.
        let d = mean_distance(&ik[k], &raw[k]);
        assert!(d < 10.0, "frame {k}: {d} mm from the cascade's joints");
    }
}

#[test]
fn a_stored_shape_is_used_from_the_first_frame_and_openxr_joints_follow_the_result() {
    let _turn = serial();
    let dir = std::env::temp_dir().join(format!("kinehand-stored-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let typical = kinehand_hand::params::HandShape::typical_adult();
    let file = dir.join("user.json");
    std::fs::write(&file, format!("{{\"shape\": {:?}}}", typical.0.to_vec())).unwrap();
    let arg = format!("0={}", file.display());
    let results = run_frames("svc-lock-stored", 4, &["--shape", &arg]);
    let want: Vec<f32> = typical.0.iter().map(|&v| v as f32).collect();
    for r in &results {
        assert_eq!(shape_of(r).to_vec(), want, "frame {}", r.sequence);
        assert!(fkine_gap(r) < 0.05);
        // The 21 joints are among the OpenXR joints, where the mapping puts them.
        let xr = kinehand_client::openxr::xr_joints(r).expect("a pose with Λ");
        let at = |k: usize| xr[k].position_mm;
        let close = |a: [f32; 3], b: [f32; 3]| {
            (0..3).map(|c| (a[c] - b[c]).powi(2)).sum::<f32>().sqrt() < 0.05
        };
        assert!(close(at(1), r.joints[0]), "WRIST is W");
        assert!(close(at(2), r.joints[1]), "THUMB_METACARPAL is TMCP");
        assert!(close(at(5), r.joints[8]), "THUMB_TIP is TTIP");
        assert!(close(at(7), r.joints[2]), "INDEX_PROXIMAL is IMCP");
        assert!(close(at(25), r.joints[20]), "LITTLE_TIP is PTIP");
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_left_hand_is_the_right_hand_model_on_the_mirrored_frame_mirrored_back() {
    let _turn = serial();
    let prefix = unique_prefix("svc-mirror");
    // Stream 0 declared right, stream 1 left, stream 2 neither (its frames say left); one
    // worker at batch 1, no lock-in: each frame's pose comes from the cascade alone.
    let _svc = service(
        &prefix,
        &[
            "--streams",
            "0,1,2",
            "--right-hands",
            "0",
            "--left-hands",
            "1",
            "--workers",
            "1",
            "--max-batch",
            "1",
            "--lock-shape-after",
            "0",
            "--latency-budget-ms",
            "30000",
        ],
    );
    let (c0, c1, c2) = (
        Consumer::new(&prefix, 0).expect("consumer 0"),
        Consumer::new(&prefix, 1).expect("consumer 1"),
        Consumer::new(&prefix, 2).expect("consumer 2"),
    );
    // The principal point on the middle column, so u → W−1−u is the camera's x → −x.
    let k = Intrinsics::new(K.0, K.1, (f64::from(W) - 1.0) / 2.0, K.3);
    let make = |stream| {
        Producer::builder(&prefix)
            .stream(stream)
            .max_size(W, H)
            .intrinsics(k)
            .create()
            .expect("producer")
    };
    let (mut p0, mut p1, mut p2) = (make(0), make(1), make(2));
    const N: u64 = 5;
    let send = |p: &mut Producer, i: u64, mirrored: bool, side: Handedness| {
        let mut frame = p.loan(W, H).expect("loan");
        render(frame.pixels_mut(), i);
        if mirrored {
            for row in frame.pixels_mut().chunks_exact_mut(W as usize) {
                row.reverse();
            }
        }
        frame.set_tag(i).set_handedness(side);
        p.send(frame).expect("send")
    };
    let right = exchange(&c0, N, 1, |i| send(&mut p0, i, false, Handedness::UNKNOWN));
    let left = exchange(&c1, N, 1, |i| send(&mut p1, i, true, Handedness::UNKNOWN));
    let hinted = exchange(&c2, N, 1, |i| send(&mut p2, i, true, Handedness::LEFT));
    for (l, h) in left.iter().zip(&hinted) {
        assert_eq!(
            (h.handedness, h.handedness_source, h.handedness_confidence),
            (Handedness::LEFT, HandednessSource::HINT, 1.0)
        );
        // The same mirrored run (libtorch may round the last bit differently between calls).
        let d = h
            .joints
            .iter()
            .flatten()
            .zip(l.joints.iter().flatten())
            .fold(0.0f32, |m, (a, b)| m.max((a - b).abs()));
        assert!(
            d < 1e-3,
            "the frame's word gives the declared stream's pose: {d} mm apart"
        );
    }
    let mut worst = 0.0f32;
    for (r, l) in right.iter().zip(&left) {
        assert_eq!((r.status, l.status), (Status::OK, Status::OK), "{r:?}");
        assert_eq!(r.hands().count(), 1);
        assert_eq!(
            (r.handedness, r.handedness_source),
            (Handedness::RIGHT, HandednessSource::CONFIG)
        );
        assert_eq!(
            (l.handedness, l.handedness_source, l.handedness_confidence),
            (Handedness::LEFT, HandednessSource::CONFIG, 1.0)
        );
        for (a, b) in r.joints.iter().zip(&l.joints) {
            let d = [a[0] + b[0], a[1] - b[1], a[2] - b[2]];
            worst = worst.max(d.iter().fold(0.0f32, |m, v| m.max(v.abs())));
        }
        let dp = r
            .params
            .iter()
            .zip(&l.params)
            .fold(0.0f32, |m, (a, b)| m.max((a - b).abs()));
        assert!(
            dp < 1e-3,
            "frame {}: Λ of the mirror image is the right hand's (up to {dp} apart)",
            r.sequence
        );
    }
    // The left stream's joints are the right stream's with x negated (float rounding only).
    assert!(worst < 0.05, "mirrored joints differ by up to {worst} mm");
}
