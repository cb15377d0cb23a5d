//! The client library between real processes over real shared memory: `kinehand-echo`
//! stands in for the service (the service itself: `service.rs`).
//!
//! Every test uses its own iceoryx2 prefix, bounds every wait, and kills its children when it
//! ends, passing or failing ([`Proc`]). Nothing here asserts a time.

use std::process::Command;
use std::time::{Duration, Instant};

use kinehand_client::prelude::*;
use kinehand_client::transport;
use kinehand_tests::process::Proc;

const ECHO: &str = env!("CARGO_BIN_EXE_kinehand-test-echo");
const STARTUP: Duration = Duration::from_secs(30);

/// `kinehand-echo ARGS` as a child process.
fn echo_process(name: &str, args: &[&str]) -> Proc {
    let mut command = Command::new(ECHO);
    command.args(args);
    Proc::spawn(name, command)
}

fn serve(prefix: &str) -> Proc {
    let mut server = echo_process(
        "echo",
        &["serve", "--prefix", prefix, "--max-seconds", "300"],
    );
    server.expect("ready", STARTUP);
    server
}

/// A frame the echo answers `ok`.
fn send_frame(producer: &mut Producer) -> u64 {
    let mut frame = producer.loan(64, 48).expect("loan");
    frame.pixels_mut()[64 * 24 + 32] = 650;
    frame.set_hint(HandHint::com_uvd(32.0, 24.0, 650.0));
    producer.send(frame).expect("producer survives")
}

#[test]
fn every_frame_answered_once_in_order_across_three_processes() {
    let prefix = unique_prefix("order");
    let _echo = serve(&prefix);
    // This process is the consumer; it exists before the first frame is sent.
    let consumer = Consumer::new(&prefix, 0).expect("consumer");

    // Lockstep: the producer waits for each result, so no buffer can overflow however the
    // machine schedules the three processes; it reports the round-trip times.
    const N: u64 = 200;
    let mut producer = echo_process(
        "producer",
        &[
            "produce",
            "--prefix",
            &prefix,
            "--frames",
            "200",
            "--lockstep",
        ],
    );
    for expected in 0..N {
        let r = consumer
            .next(Duration::from_secs(20))
            .expect("receive")
            .result()
            .unwrap_or_else(|| panic!("no result for frame {expected}"));
        assert_eq!(r.sequence, expected, "in order, none lost, none twice");
        assert_eq!(r.user_tag, expected);
        assert_eq!(r.status, Status::OK, "{}", r.reason_text());
        assert!(r.pose().is_some());
        assert!(r.capture_ns <= r.received_ns && r.received_ns <= r.published_ns);
    }
    let rtt = producer.expect("rtt", STARTUP);
    eprintln!("640x480 round trip producer → echo → producer: {rtt}");
    producer.expect("sent 200", STARTUP);
    assert!(producer.wait(STARTUP).success());
    assert_eq!(consumer.try_next().expect("receive"), None, "exactly once");
}

#[test]
fn a_new_producer_that_sends_a_burst_and_exits_at_once_loses_no_frame() {
    let prefix = unique_prefix("burst");
    let server = serve(&prefix);
    let consumer = Consumer::new(&prefix, 0).expect("consumer");
    // The echo is stopped while the burst goes out, so the producer is done before the echo
    // can have connected to its shared memory: the race that lost frames under load (they
    // went with the exiting producer's memory) happens every time here. The producer must
    // stay until the echo has answered.
    let burst = transport::qos::FRAMES_SUBSCRIBER_BUFFER.to_string();
    server.stop();
    let mut producer = echo_process(
        "burst",
        &[
            "produce",
            "--prefix",
            &prefix,
            "--frames",
            &burst,
            "--width",
            "320",
            "--height",
            "240",
            "--linger-s",
            "120",
        ],
    );
    producer.expect(&format!("sent {burst}"), STARTUP);
    let early_exit = producer.wait_timeout(Duration::from_secs(1));
    server.signal("CONT");
    assert!(
        early_exit.is_none(),
        "the producer left ({early_exit:?}) before its frames were answered"
    );
    assert!(producer.wait(STARTUP).success());
    for expected in 0..transport::qos::FRAMES_SUBSCRIBER_BUFFER as u64 {
        let r = consumer
            .next(Duration::from_secs(20))
            .expect("receive")
            .result()
            .unwrap_or_else(|| panic!("no result for burst frame {expected}"));
        assert_eq!(r.sequence, expected, "in order, none lost");
        assert_eq!(r.status, Status::OK, "{}", r.reason_text());
    }
    assert_eq!(consumer.try_next().expect("receive"), None, "exactly once");
}

#[test]
fn killed_consumer_leaves_producer_and_service_running_and_a_new_one_attaches() {
    let prefix = unique_prefix("kill");
    let mut echo = serve(&prefix);
    let mut producer = Producer::builder(&prefix)
        .max_size(64, 48)
        .intrinsics(Intrinsics::new(475.065948, 475.065857, 31.5, 23.5))
        .create()
        .expect("producer");

    let mut victim = echo_process(
        "victim",
        &["consume", "--prefix", &prefix, "--timeout-s", "60"],
    );
    victim.expect("ready", STARTUP);
    // Send until the victim has provably received some results.
    let deadline = Instant::now() + STARTUP;
    let mut received = 0;
    while received < 5 {
        assert!(Instant::now() < deadline, "victim got {received} results");
        send_frame(&mut producer);
        while let Some(line) = victim.line(Duration::from_millis(5)) {
            if line.starts_with("result") {
                received += 1;
            }
        }
    }
    let victim_pid = victim.pid() as i32;
    victim.kill();

    // The producer and the echo carry on while the dead subscriber is still registered;
    // more frames than every buffer holds, so a full dead queue would show.
    for _ in 0..(2 * transport::qos::RESULTS_SUBSCRIBER_BUFFER) {
        send_frame(&mut producer);
    }
    assert!(echo.is_running(), "echo survived the killed consumer");

    // iceoryx2 sees the victim's node as dead; creating a node cleans dead nodes up, and
    // afterwards the victim's node is gone.
    let dead = transport::dead_node_pids().expect("list nodes");
    assert!(
        dead.contains(&victim_pid),
        "killed pid {victim_pid} not dead in {dead:?}"
    );
    let node = transport::node("kinehand-test").expect("node");
    let _ = transport::cleanup_dead_nodes(&node);
    let dead = transport::dead_node_pids().expect("list nodes");
    assert!(
        !dead.contains(&victim_pid),
        "node of killed pid {victim_pid} still listed dead: {dead:?}"
    );

    let mut fresh = echo_process(
        "fresh",
        &[
            "consume",
            "--prefix",
            &prefix,
            "--count",
            "10",
            "--timeout-s",
            "60",
        ],
    );
    fresh.expect("ready", STARTUP);
    let deadline = Instant::now() + STARTUP;
    let mut seqs = Vec::new();
    while seqs.len() < 10 {
        assert!(Instant::now() < deadline, "fresh consumer got {seqs:?}");
        send_frame(&mut producer);
        while let Some(line) = fresh.line(Duration::from_millis(5)) {
            if let Some(rest) = line.strip_prefix("result ") {
                let seq: u64 = rest
                    .split_whitespace()
                    .next()
                    .and_then(|s| s.parse().ok())
                    .unwrap_or_else(|| panic!("bad line {line:?}"));
                assert!(rest.ends_with(" ok"), "{line}");
                seqs.push(seq);
            }
        }
    }
    assert!(fresh.wait(STARTUP).success());
    assert!(
        seqs.windows(2).all(|w| w[1] == w[0] + 1),
        "consecutive, in order: {seqs:?}"
    );
    assert!(echo.is_running());
}

#[test]
fn a_killed_and_restarted_service_needs_no_clean_up() {
    let prefix = unique_prefix("restart");
    let mut first = serve(&prefix);
    let consumer = Consumer::new(&prefix, 0).expect("consumer");
    let mut producer = Producer::builder(&prefix)
        .max_size(64, 48)
        .intrinsics(Intrinsics::new(475.065948, 475.065857, 31.5, 23.5))
        .create()
        .expect("producer");
    let round_trip = |producer: &mut Producer| {
        let seq = send_frame(producer);
        let r = consumer
            .next(Duration::from_secs(2))
            .expect("receive")
            .result()
            .filter(|r| r.sequence == seq);
        r.map(|r| r.status)
    };
    for _ in 0..5 {
        assert_eq!(round_trip(&mut producer), Some(Status::OK));
    }

    first.kill();
    // No service: frames go nowhere, but neither side fails.
    for _ in 0..5 {
        send_frame(&mut producer);
    }
    assert_eq!(consumer.try_next().expect("receive"), None);

    // The new service's node removes the dead one's ports; producer and consumer reconnect
    // by themselves.
    let _second = serve(&prefix);
    let deadline = Instant::now() + STARTUP;
    while round_trip(&mut producer).is_none() {
        assert!(Instant::now() < deadline, "no result after the restart");
    }
    for _ in 0..5 {
        assert_eq!(round_trip(&mut producer), Some(Status::OK));
    }
}
