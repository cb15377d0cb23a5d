//! The crate docs' two-process example (`examples/pipeline.rs`) run as real processes: the
//! echo service, the example's consumer, then its producer; the consumer must print one `ok`
//! line per frame, in order.

use std::path::PathBuf;
use std::process::Command;
use std::time::Duration;

use kinehand_test_process::Proc;

const LIMIT: Duration = Duration::from_secs(30);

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
    let spawn = |name: &str, program: PathBuf, args: &[&str]| {
        let mut c = Command::new(program);
        c.args(args).env("KINEHAND_PREFIX", &prefix);
        Proc::spawn(name, c)
    };
    let mut echo = spawn(
        "kinehand-echo",
        PathBuf::from(env!("CARGO_BIN_EXE_kinehand-echo")),
        &["serve", "--prefix", &prefix, "--max-seconds", "120"],
    );
    echo.expect("ready", LIMIT);
    let mut consumer = spawn("consumer", example("pipeline"), &["consumer"]);
    consumer.expect("waiting for results", LIMIT);
    let producer = spawn("producer", example("pipeline"), &["producer"]);
    let produced = producer.finish(LIMIT);
    assert!(produced.status.success(), "producer: {}", produced.stderr);
    let mut expected = 0u64;
    loop {
        let line = consumer
            .line(LIMIT)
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
    assert!(consumer.finish(LIMIT).status.success());
}
