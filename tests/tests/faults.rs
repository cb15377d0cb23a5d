//! The service's faults as real processes over real shared memory (docs/RELIABILITY.md): a
//! producer killed mid-stream and one killed holding a loan, frames overwritten while the
//! service is stopped, a slow consumer, SIGTERM with frames in flight, models that fail at run
//! time, a panic after inference, odd frames, huge frames against the frame memory budget,
//! and a second results publisher.
//!
//! Every test uses its own iceoryx2 prefix, bounds every wait (no test sleeps its way to a
//! pass: each waits for a line, a result or a count, with a limit), and kills its children
//! when it ends, passing or failing.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;
use std::time::{Duration, Instant};

use kinehand_client::prelude::*;
use kinehand_client::transport::{self, qos, ResultSender};
use kinehand_tests::process::Proc;

mod common;
use common::*;

/// Not a test: a producer process of stream 0 that sends a frame every 2 ms from sequence
/// `KINEHAND_HELPER_FIRST` and prints `sent SEQ` after each send; with
/// `KINEHAND_HELPER_LOAN_AFTER=N` it stops after N frames, loans one more, prints `loaned`
/// and waits (holding the loan) to be killed.
#[test]
#[ignore = "helper process, started by the tests"]
fn helper_streaming_producer() {
    let Ok(prefix) = std::env::var("KINEHAND_HELPER_PREFIX") else {
        return;
    };
    let first: u64 = std::env::var("KINEHAND_HELPER_FIRST")
        .map(|v| v.parse().unwrap())
        .unwrap_or(0);
    let loan_after: Option<u64> = std::env::var("KINEHAND_HELPER_LOAN_AFTER")
        .ok()
        .map(|v| v.parse().unwrap());
    let mut p = producer(&prefix, 0);
    println!();
    let end = Instant::now() + Duration::from_secs(300);
    let mut i = 0u64;
    while Instant::now() < end {
        if loan_after == Some(i) {
            let frame = p.loan(W, H).expect("loan");
            println!("loaned");
            std::thread::sleep(Duration::from_secs(300));
            drop(frame);
            return;
        }
        let mut frame = p.loan(W, H).expect("loan");
        render(frame.pixels_mut(), first + i);
        let h = frame.raw_header_mut();
        h.sequence = first + i;
        h.user_tag = first + i;
        // Said before the send: a kill between the two then leaves a frame announced but
        // never sent (counted lost), never one sent but unannounced (the next producer would
        // reuse its sequence).
        println!("sending {}", first + i);
        p.send(frame).expect("send");
        i += 1;
        std::thread::sleep(Duration::from_millis(2));
    }
}

/// Sends frame `seq` (its sequence and tag set to `seq`).
fn send_seq(p: &mut Producer, seq: u64) -> u64 {
    let mut frame = p.loan(W, H).expect("loan");
    render(frame.pixels_mut(), seq);
    let h = frame.raw_header_mut();
    h.sequence = seq;
    h.user_tag = seq;
    p.send(frame).expect("send")
}

/// Takes results until one of sequence `last` (or later) arrives; panics after `RESULT_WAIT`
/// without progress.
fn results_until(consumer: &Consumer, last: u64) -> Vec<PoseResult> {
    let mut got = Vec::new();
    let mut progress = Instant::now();
    loop {
        match consumer
            .next(Duration::from_millis(200))
            .expect("receive")
            .result()
        {
            Some(r) => {
                let done = r.sequence >= last;
                got.push(r);
                progress = Instant::now();
                if done {
                    return got;
                }
            }
            None => assert!(
                progress.elapsed() < RESULT_WAIT,
                "no result for {RESULT_WAIT:?}; {} so far, waiting for sequence {last}",
                got.len()
            ),
        }
    }
}

/// The stats message whose stream-0 counters satisfy `ok`, waiting up to `RESULT_WAIT`.
fn stats_where(stats: &StatsConsumer, ok: impl Fn(&Stats) -> bool) -> Stats {
    let deadline = Instant::now() + RESULT_WAIT;
    let mut last = None;
    while Instant::now() < deadline {
        if let Some(s) = stats
            .next(Duration::from_millis(200))
            .expect("stats")
            .result()
        {
            if ok(&s) {
                return s;
            }
            last = Some(s);
        }
    }
    panic!(
        "no stats message as expected within {RESULT_WAIT:?}; last stream 0: {:?}",
        last.and_then(|s| s.stream(0).copied())
    );
}

/// Sequences answered exactly once, in order, with consecutive answer indices.
fn assert_once_in_order(results: &[PoseResult]) {
    for w in results.windows(2) {
        assert!(w[0].sequence < w[1].sequence, "in order, none twice: {w:?}");
        assert_eq!(w[1].answer_index, w[0].answer_index + 1, "none missed");
    }
}

#[test]
fn a_killed_producer_leaves_the_service_serving_and_every_sequence_is_answered_or_counted() {
    let _turn = serial();
    let prefix = unique_prefix("flt-kill");
    let mut svc = service(
        &prefix,
        &["--latency-budget-ms", "30000", "--stats-interval-ms", "100"],
    );
    let consumer = Consumer::new(&prefix, 0).expect("consumer");
    let stats = StatsConsumer::new(&prefix).expect("stats");

    // A producer killed mid-stream, once the service has answered some of its frames.
    let mut a = helper_process("helper_streaming_producer", &prefix, &[]);
    let seen = results_until(&consumer, 20);
    a.kill();
    let mut last_sent = None;
    while let Some(l) = a.line(Duration::from_millis(100)) {
        if let Some(seq) = l.strip_prefix("sending ") {
            last_sent = Some(seq.parse::<u64>().unwrap());
        }
    }
    let last_sent = last_sent.expect("the killed producer sent frames");

    // One killed while it holds a loan.
    let mut b = helper_process(
        "helper_streaming_producer",
        &prefix,
        &[
            ("KINEHAND_HELPER_FIRST", (last_sent + 1).to_string()),
            ("KINEHAND_HELPER_LOAN_AFTER", "5".into()),
        ],
    );
    b.expect("loaned", STARTUP);
    b.kill();

    // A new producer on the stream works. It continues the numbering past frames that never
    // came (the dead ones' last frames, and ten never sent), so the service must count them.
    let first = last_sent + 1 + 5 + 10;
    let mut c = producer(&prefix, 0);
    let mut results = seen;
    for k in 0..20 {
        send_seq(&mut c, first + k);
        results.extend(results_until(&consumer, first + k));
    }
    assert!(svc.is_running(), "the service survived both");
    assert_once_in_order(&results);
    assert!(
        results.iter().all(|r| r.status == Status::OK),
        "{}",
        status_counts(&results)
    );

    // Every sequence up to the last is answered or counted as never received.
    let total = first + 20;
    let answered: BTreeSet<u64> = results.iter().map(|r| r.sequence).collect();
    let last = results.last().unwrap();
    assert_eq!(
        answered.len() as u64 + last.frames_lost,
        total,
        "{answered:?}"
    );
    assert!(last.frames_lost >= 10, "the ten never sent are counted");
    assert_eq!(consumer.frames_lost(), last.frames_lost);
    let s = stats_where(&stats, |s| {
        s.stream(0)
            .is_some_and(|c| c.frames_in == answered.len() as u64)
    });
    let c0 = s.stream(0).unwrap();
    assert_eq!(c0.frames_lost, last.frames_lost, "in the stats too");
    assert_eq!(s.frames_gap, c0.frames_lost);
    assert_eq!(s.publish_errors, 0);
}

#[test]
fn frames_overwritten_while_the_service_is_stopped_are_counted_and_visible() {
    let _turn = serial();
    let prefix = unique_prefix("flt-stop");
    let mut svc = service(
        &prefix,
        &["--latency-budget-ms", "30000", "--stats-interval-ms", "100"],
    );
    let consumer = Consumer::new(&prefix, 0).expect("consumer");
    let stats = StatsConsumer::new(&prefix).expect("stats");
    let mut p = producer(&prefix, 0);
    let warm = exchange(&consumer, 5, 1, |i| send_seq(&mut p, i));
    assert_eq!(warm.len(), 5);

    // Stopped, the service cannot take frames: its subscriber buffer keeps the newest 128.
    svc.stop();
    let n = 3 * qos::FRAMES_SUBSCRIBER_BUFFER as u64;
    for i in 5..5 + n {
        send_seq(&mut p, i);
    }
    svc.signal("CONT");
    let rest = results_until(&consumer, 5 + n - 1);
    let answered = rest.len() as u64;
    assert_once_in_order(&[warm.clone(), rest.clone()].concat());
    assert!(
        answered <= qos::FRAMES_SUBSCRIBER_BUFFER as u64,
        "{answered}"
    );
    let lost = n - answered;
    assert!(lost >= n - qos::FRAMES_SUBSCRIBER_BUFFER as u64);
    let last = rest.last().unwrap();
    assert_eq!(last.frames_lost, lost, "every overwritten frame counted");
    assert_eq!(consumer.frames_lost(), lost, "visible to the consumer");
    let s = stats_where(&stats, |s| {
        s.stream(0).is_some_and(|c| c.frames_in == 5 + answered)
    });
    assert_eq!(s.stream(0).unwrap().frames_lost, lost, "and in the stats");
    assert_eq!(consumer.missed(), 0, "the consumer itself missed nothing");
    assert!(svc.is_running());
}

#[test]
fn a_slow_consumer_is_told_how_many_results_it_missed() {
    let _turn = serial();
    let prefix = unique_prefix("flt-slow");
    let _svc = service(&prefix, &["--latency-budget-ms", "30000"]);
    let pacer = Consumer::new(&prefix, 0).expect("consumer");
    let slow = Consumer::new(&prefix, 0).expect("slow consumer");
    let mut p = producer(&prefix, 0);
    // One result taken, then the slow consumer looks away for more than its buffer holds.
    exchange(&pacer, 1, 1, |i| send_seq(&mut p, i));
    assert!(slow.next(RESULT_WAIT).expect("receive").result().is_some());
    let n = qos::RESULTS_SUBSCRIBER_BUFFER as u64 + 60;
    let all = exchange(&pacer, n, 8, |i| send_seq(&mut p, i + 1));
    assert_eq!(all.len() as u64, n);
    let mut got = 0u64;
    while slow.try_next().expect("receive").is_some() {
        got += 1;
    }
    assert_eq!(
        got,
        qos::RESULTS_SUBSCRIBER_BUFFER as u64,
        "the buffer's worth"
    );
    assert_eq!(
        slow.missed(),
        n - got,
        "and the rest is reported, not silent"
    );
    assert_eq!(pacer.missed(), 0);
}

#[test]
fn sigterm_with_frames_in_flight_answers_every_frame_taken() {
    let _turn = serial();
    let prefix = unique_prefix("flt-term");
    let svc = service(&prefix, &["--latency-budget-ms", "30000", "--workers", "1"]);
    let consumer = Consumer::new(&prefix, 0).expect("consumer");
    let mut p = producer(&prefix, 0);
    exchange(&consumer, 1, 1, |i| send_seq(&mut p, i));
    // A burst the single worker needs a while for, then SIGTERM at once.
    let n = 30u64;
    for i in 1..=n {
        send_seq(&mut p, i);
    }
    let finished = svc.terminate(STARTUP);
    assert!(finished.status.success(), "{}", finished.stderr);
    let frames_in: u64 = finished
        .stdout
        .lines()
        .find_map(|l| {
            let rest = l.strip_prefix("kinehand-service summary: ")?;
            let (_, after) = rest.split_once(" s, ")?;
            after.split(' ').next()?.parse().ok()
        })
        .unwrap_or_else(|| panic!("no summary line in {:?}", finished.stdout));
    let mut results = Vec::new();
    while let Some(r) = consumer.try_next().expect("receive") {
        results.push(r);
    }
    assert_eq!(
        results.len() as u64 + 1,
        frames_in,
        "one answer per frame taken"
    );
    assert_once_in_order(&results);
    for r in &results {
        let shutting_down = r.status == Status::LATE && r.reason == Reason::SHUTTING_DOWN;
        assert!(r.status == Status::OK || shutting_down, "{r:?}");
    }
}

/// A fault model (`nan` or `batch`) exported once per test run.
fn faulty_model(fault: &str) -> PathBuf {
    static NAN: OnceLock<PathBuf> = OnceLock::new();
    static BATCH: OnceLock<PathBuf> = OnceLock::new();
    let cell = if fault == "nan" { &NAN } else { &BATCH };
    cell.get_or_init(|| {
        let dir = Path::new(env!("CARGO_TARGET_TMPDIR"))
            .join(format!("fault-model-{fault}-{}", std::process::id()));
        kinehand_tests::export_faulty_test_model(&dir, fault);
        dir
    })
    .clone()
}

#[test]
fn a_model_that_returns_nan_gives_model_error_and_serving_goes_on() {
    let _turn = serial();
    let prefix = unique_prefix("flt-nan");
    let mut svc = service_with(
        &prefix,
        &faulty_model("nan"),
        &["--latency-budget-ms", "30000"],
        &[],
    );
    let consumer = Consumer::new(&prefix, 0).expect("consumer");
    let mut p = producer(&prefix, 0);
    let results = exchange(&consumer, 12, 4, |i| send_seq(&mut p, i));
    assert_once_in_order(&results);
    for r in &results {
        assert_eq!(r.status, Status::MODEL_ERROR, "{r:?}");
        assert_eq!(r.reason, Reason::NON_FINITE_OUTPUT, "{}", r.reason_text());
        assert_eq!(r.pose(), None);
    }
    assert!(svc.is_running());
}

#[test]
fn a_model_that_fails_at_batch_above_one_fails_only_those_batches() {
    let _turn = serial();
    let prefix = unique_prefix("flt-batch");
    let mut svc = service_with(
        &prefix,
        &faulty_model("batch"),
        // One crop per frame (a declared right hand, no handedness estimate, one hand): the
        // batch sizes are the frames'.
        &[
            "--latency-budget-ms",
            "30000",
            "--workers",
            "1",
            "--right-hands",
            "0",
        ],
        &[],
    );
    let consumer = Consumer::new(&prefix, 0).expect("consumer");
    let mut p = producer(&prefix, 0);
    // Bursts while the one worker is busy: its next batch takes what queued meanwhile.
    let mut results = Vec::new();
    let mut next = 0u64;
    for _ in 0..3 {
        for _ in 0..12 {
            send_seq(&mut p, next);
            next += 1;
        }
        results.extend(results_until(&consumer, next - 1));
    }
    assert_once_in_order(&results);
    assert_eq!(results.len() as u64, next);
    let batched: Vec<_> = results.iter().filter(|r| r.batch_size > 1).collect();
    assert!(!batched.is_empty(), "no batch above 1 formed");
    for r in &results {
        if r.batch_size > 1 {
            assert_eq!(r.status, Status::MODEL_ERROR, "{r:?}");
            assert_eq!(r.reason, Reason::INFERENCE_FAILED);
        } else {
            assert_eq!(r.status, Status::OK, "{}", r.reason_text());
        }
    }
    // One frame at a time afterwards: served.
    let more = exchange(&consumer, 5, 1, |i| send_seq(&mut p, next + i));
    assert!(more.iter().all(|r| r.status == Status::OK));
    assert!(svc.is_running());
}

#[test]
fn a_panic_while_assembling_a_result_is_answered_and_serving_goes_on() {
    let _turn = serial();
    let prefix = unique_prefix("flt-panic");
    let mut svc = service_with(
        &prefix,
        model(),
        &["--latency-budget-ms", "30000"],
        &[("KINEHAND_FAULTS", "panic-after-inference=3")],
    );
    let consumer = Consumer::new(&prefix, 0).expect("consumer");
    let mut p = producer(&prefix, 0);
    let results = exchange(&consumer, 10, 1, |i| send_seq(&mut p, i));
    assert_once_in_order(&results);
    for r in &results {
        if r.sequence == 3 {
            assert_eq!(r.status, Status::MODEL_ERROR);
            assert_eq!(r.reason_text(), "result assembly panicked");
        } else {
            assert_eq!(r.status, Status::OK, "{r:?}");
        }
    }
    assert!(svc.is_running());
}

#[test]
fn a_failed_publish_is_counted_as_a_failure_and_shows_as_a_missed_result() {
    let _turn = serial();
    let prefix = unique_prefix("flt-publish");
    let svc = service_with(
        &prefix,
        model(),
        &["--latency-budget-ms", "30000", "--stats-interval-ms", "100"],
        &[("KINEHAND_FAULTS", "fail-publish=4")],
    );
    let consumer = Consumer::new(&prefix, 0).expect("consumer");
    let stats = StatsConsumer::new(&prefix).expect("stats");
    let mut p = producer(&prefix, 0);
    let mut results = Vec::new();
    for i in 0..10 {
        send_seq(&mut p, i);
        if i != 4 {
            results.extend(results_until(&consumer, i));
        }
    }
    let seqs: Vec<u64> = results.iter().map(|r| r.sequence).collect();
    assert_eq!(seqs, [0, 1, 2, 3, 5, 6, 7, 8, 9], "4 never came out");
    assert_eq!(consumer.missed(), 1, "the consumer sees the gap");
    let s = stats_where(&stats, |s| s.frames_out_total() == 9);
    assert_eq!(s.publish_errors, 1, "a failure, not an answer");
    assert_eq!(s.stream(0).map(|c| c.frames_in), Some(10));
    let f = svc.terminate(STARTUP);
    assert!(f.stdout.contains(", 1 publish errors"), "{}", f.stdout);
    assert!(f.stdout.contains("9 results out"), "{}", f.stdout);
}

#[test]
fn odd_frames_get_defined_statuses() {
    let _turn = serial();
    let prefix = unique_prefix("flt-odd");
    let mut svc = service(&prefix, &["--latency-budget-ms", "30000"]);
    let consumer = Consumer::new(&prefix, 0).expect("consumer");
    let mut p = producer(&prefix, 0);
    type Odd = fn(&mut FrameLoan);
    let cases: [(&str, Odd, Status, Reason); 4] = [
        (
            "no hand: everything 5 m away",
            |f| f.pixels_mut().fill(5000),
            Status::NO_HAND,
            Reason::NOTHING_IN_RANGE,
        ),
        (
            "capture time 10 s in the future",
            |f| f.raw_header_mut().capture_ns = monotonic_ns() + 10_000_000_000,
            Status::BAD_FRAME,
            Reason::CAPTURE_IN_FUTURE,
        ),
        (
            "a centre hint at 1e-30 mm",
            |f| f.raw_header_mut().hint = HandHint::com_uvd(300.0, 240.0, 1e-30),
            Status::BAD_FRAME,
            Reason::BAD_HINT,
        ),
        (
            "a centre hint at 1e9 mm",
            |f| f.raw_header_mut().hint = HandHint::com_uvd(300.0, 240.0, 1e9),
            Status::BAD_FRAME,
            Reason::BAD_HINT,
        ),
    ];
    for (i, (what, odd, status, reason)) in cases.iter().enumerate() {
        let r = exchange(&consumer, 1, 1, |_| {
            let mut f = p.loan(W, H).expect("loan");
            render(f.pixels_mut(), i as u64);
            odd(&mut f);
            p.send(f).expect("send")
        });
        assert_eq!(
            (r[0].status, r[0].reason),
            (*status, *reason),
            "{what}: {}",
            r[0].reason_text()
        );
    }
    // And a normal frame after them.
    let r = exchange(&consumer, 1, 1, |i| send_seq(&mut p, 10 + i));
    assert_eq!(r[0].status, Status::OK);
    assert!(svc.is_running());
}

#[test]
fn only_the_service_publishes_results_on_a_stream() {
    let _turn = serial();
    let prefix = unique_prefix("flt-second");
    let _svc = service(&prefix, &[]);
    let node = transport::node("kinehand-impostor").expect("node");
    let err = ResultSender::new(&node, &prefix, 0).expect_err("a second results publisher");
    assert!(err.to_string().contains("results publisher"), "{err}");
}

/// The service's resident anonymous memory (heap, not the producers' shared memory it maps),
/// MiB, from /proc.
fn rss_anon_mib(pid: u32) -> f64 {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).unwrap_or_default();
    status
        .lines()
        .find_map(|l| l.strip_prefix("RssAnon:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<f64>().ok())
        .map_or(0.0, |kb| kb / 1024.0)
}

/// Peak of [`rss_anon_mib`] while `work` runs (sampled every 2 ms on a thread).
fn peak_rss_during<T>(pid: u32, work: impl FnOnce() -> T) -> (T, f64) {
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let flag = std::sync::Arc::clone(&stop);
    let sampler = std::thread::spawn(move || {
        let mut peak: f64 = 0.0;
        while !flag.load(std::sync::atomic::Ordering::Relaxed) {
            peak = peak.max(rss_anon_mib(pid));
            std::thread::sleep(Duration::from_millis(2));
        }
        peak.max(rss_anon_mib(pid))
    });
    let out = work();
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    (out, sampler.join().unwrap())
}

const HUGE: u32 = 4096;

/// Sends `n` 4096×4096 frames of stream `stream` at once: the hand-like frame in the top
/// left corner, far wall elsewhere.
fn send_huge(p: &mut Producer, first: u64, n: u64) {
    let (w, h) = (W as usize, H as usize);
    let mut small = vec![0u16; w * h];
    for k in first..first + n {
        render(&mut small, k);
        let mut f = p.loan(HUGE, HUGE).expect("loan");
        let px = f.pixels_mut();
        px.fill(900);
        for v in 0..h {
            px[v * HUGE as usize..v * HUGE as usize + w]
                .copy_from_slice(&small[v * w..(v + 1) * w]);
        }
        let hd = f.raw_header_mut();
        hd.sequence = k;
        hd.user_tag = k;
        p.send(f).expect("send");
    }
}

#[test]
fn huge_frames_are_held_to_the_frame_memory_budget_and_do_not_starve_another_stream() {
    let _turn = serial();
    let prefix = unique_prefix("flt-huge");
    const BUDGET_MIB: f64 = 128.0;
    let svc = service(
        &prefix,
        &[
            "--latency-budget-ms",
            "30000",
            "--streams",
            "0,1",
            "--frame-memory-mib",
            "128",
        ],
    );
    let c0 = Consumer::new(&prefix, 0).expect("consumer 0");
    let c1 = Consumer::new(&prefix, 1).expect("consumer 1");
    let mut huge = Producer::builder(&prefix)
        .max_size(HUGE, HUGE)
        .intrinsics(Intrinsics::new(K.0, K.1, K.2, K.3))
        .create()
        .expect("huge producer");
    let mut small = producer(&prefix, 1);
    // Warm: both streams served once, then the baseline.
    exchange(&c1, 1, 1, |i| send_seq(&mut small, i));
    send_huge(&mut huge, 0, 1);
    results_until(&c0, 0);
    let before = rss_anon_mib(svc.pid());

    let burst = 3 * qos::FRAMES_SUBSCRIBER_BUFFER as u64 / 4;
    let ((huge_results, small_results), peak) = peak_rss_during(svc.pid(), || {
        send_huge(&mut huge, 1, burst);
        // Stream 1 meanwhile, one frame at a time.
        let small_results = exchange(&c1, 10, 1, |i| send_seq(&mut small, 1 + i));
        (results_until(&c0, burst), small_results)
    });
    eprintln!(
        "service RssAnon {before:.0} MiB before, peak {peak:.0} MiB during {burst} frames of \
         4096x4096 (budget {BUDGET_MIB} MiB)"
    );
    assert_once_in_order(&huge_results);
    assert_eq!(
        huge_results.len() as u64,
        burst,
        "every huge frame answered"
    );
    let refused = huge_results
        .iter()
        .filter(|r| r.reason == Reason::MEMORY_BUDGET)
        .count();
    assert!(refused > 0, "{}", status_counts(&huge_results));
    assert!(
        small_results.iter().all(|r| r.status == Status::OK),
        "stream 1 starved: {}",
        status_counts(&small_results)
    );
    // Buffers within the budget, plus room for the workers' own crops and libtorch.
    assert!(
        peak - before < BUDGET_MIB + 64.0,
        "RssAnon grew {:.0} MiB past a {BUDGET_MIB} MiB budget",
        peak - before
    );
    drop(svc);
}

/// Not a test: run under another uid by the isolation test; tries to subscribe to stream 0's
/// frames and results and to publish its results, printing `ATTEMPT refused: WHY` or
/// `ATTEMPT opened` for each.
#[test]
#[ignore = "helper process, started by the tests"]
fn helper_impostor() {
    let Ok(prefix) = std::env::var("KINEHAND_HELPER_PREFIX") else {
        return;
    };
    iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Error);
    println!();
    let report = |what: &str, outcome: Result<(), kinehand_client::CreateError>| match outcome {
        Ok(()) => println!("{what} opened"),
        Err(e) => println!("{what} refused: {e}"),
    };
    report(
        "frames",
        transport::node("impostor")
            .and_then(|n| transport::FrameReceiver::new(&n, &prefix, 0).map(drop)),
    );
    report("results", Consumer::new(&prefix, 0).map(drop));
    report(
        "publish",
        transport::node("impostor").and_then(|n| ResultSender::new(&n, &prefix, 0).map(drop)),
    );
    println!("done");
}

#[test]
fn another_user_can_neither_read_nor_answer_a_stream() {
    use std::os::unix::fs::MetadataExt;
    use std::os::unix::process::CommandExt;
    // /proc/self belongs to the process's effective uid.
    if std::fs::metadata("/proc/self").map(|m| m.uid()).ok() != Some(0) {
        // Dropping to another uid needs root (CI runs as root); say so rather than pass.
        eprintln!("SKIPPED: another_user_can_neither_read_nor_answer_a_stream needs root");
        return;
    }
    let _turn = serial();
    let prefix = unique_prefix("flt-uid");
    let _svc = service(&prefix, &[]);
    let mut command = Command::new(std::env::current_exe().expect("test binary"));
    command
        .args(["--exact", "helper_impostor", "--ignored", "--nocapture"])
        .env("KINEHAND_HELPER_PREFIX", &prefix)
        .uid(65534)
        .gid(65534);
    let mut child = Proc::spawn("impostor", command);
    let mut lines = Vec::new();
    for what in ["frames", "results", "publish"] {
        let line = child.expect(what, STARTUP);
        assert!(line.starts_with(&format!("{what} refused")), "{line}");
        lines.push(line);
    }
    child.expect("done", STARTUP);
    eprintln!("uid 65534: {lines:?}");
    // The same attempts as the service's own user do open (frames and results), so the
    // refusals above are the permissions, not a wrong name.
    let node = transport::node("owner").expect("node");
    transport::FrameReceiver::new(&node, &prefix, 0).expect("the owner may subscribe");
    Consumer::new(&prefix, 0).expect("the owner may consume");
}
