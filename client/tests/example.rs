//! The crate docs' two-process example (`examples/pipeline.rs`) run as real processes: the
//! echo service, the example's consumer, then its producer; the consumer must print one `ok`
//! line per frame, in order.

use std::io::{BufRead, BufReader};
use std::path::PathBuf;
use std::process::{Child, ChildStdout, Command, Stdio};
use std::sync::mpsc;
use std::time::Duration;

/// Kills the child when the test ends, passing or failing.
struct Killed(Child);

impl Drop for Killed {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// The lines of a child's stdout, read on a thread (so every wait has a timeout).
fn lines(out: ChildStdout) -> mpsc::Receiver<String> {
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(out).lines().map_while(Result::ok) {
            if tx.send(line).is_err() {
                break;
            }
        }
    });
    rx
}

fn wait_for(rx: &mpsc::Receiver<String>, what: &str) {
    loop {
        match rx.recv_timeout(Duration::from_secs(30)) {
            Ok(l) if l.contains(what) => return,
            Ok(_) => {}
            Err(e) => panic!("no {what:?} line: {e}"),
        }
    }
}

/// `cargo test` builds the package's examples next to the test binaries' folder.
fn example(name: &str) -> PathBuf {
    let exe = std::env::current_exe().unwrap();
    let path = exe
        .parent()
        .unwrap()
        .parent()
        .unwrap()
        .join("examples")
        .join(name);
    assert!(
        path.exists(),
        "{} is not built: `cargo test` builds examples, `cargo test --test example` alone does not",
        path.display()
    );
    path
}

#[test]
fn the_two_process_example_of_the_docs_runs() {
    let prefix = format!("kinehand-example-{}", std::process::id());
    let spawn = |program: PathBuf, args: &[&str]| {
        let mut c = Command::new(program);
        c.args(args)
            .env("KINEHAND_PREFIX", &prefix)
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit());
        let mut child = c.spawn().expect("spawn");
        let out = lines(child.stdout.take().unwrap());
        (Killed(child), out)
    };
    let (_echo, echo_out) = spawn(
        PathBuf::from(env!("CARGO_BIN_EXE_kinehand-echo")),
        &["serve", "--prefix", &prefix, "--max-seconds", "120"],
    );
    wait_for(&echo_out, "ready");
    let (mut consumer, consumer_out) = spawn(example("pipeline"), &["consumer"]);
    wait_for(&consumer_out, "waiting for results");
    let (mut producer, _producer_out) = spawn(example("pipeline"), &["producer"]);
    let status = producer.0.wait().expect("producer");
    assert!(status.success(), "producer: {status:?}");
    let mut expected = 0u64;
    loop {
        let line = consumer_out
            .recv_timeout(Duration::from_secs(30))
            .expect("the consumer ends with its 'done' line");
        if line.contains("done") {
            break;
        }
        assert!(
            line.starts_with(&format!("#{expected:<5} ok")),
            "result {expected}: {line}"
        );
        expected += 1;
    }
    assert_eq!(expected, 300, "one result per frame");
    assert!(consumer.0.wait().expect("consumer").success());
}
