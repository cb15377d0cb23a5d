//! The live tools end to end, with real processes: `bench`, `demo`, `camera synth` and
//! `camera replay` against a running service with `watch`, and argument errors. Each test
//! uses its own iceoryx2 prefix, runs under a time limit and kills what it started, also when
//! an assertion fails. The service is this package's `kinehand` binary started as
//! `kinehand-service` (what `demo` and `bench` do too). Nothing here asserts a time or speed.

mod common;

use std::process::Command;
use std::time::Duration;

use common::live::{model, serial, start_service, KINEHAND, LIMIT};
use kinehand_tests::process::{Finished, Proc};

fn prefix(tag: &str) -> String {
    kinehand_proto::unique_prefix(tag)
}

fn kinehand(args: &[&str]) -> Command {
    let mut c = Command::new(KINEHAND);
    c.args(args);
    c
}

/// Runs `kinehand ARGS` to the end within [`LIMIT`]: (success, stdout, stderr).
fn run(args: &[&str]) -> (bool, String, String) {
    let name = format!("kinehand {}", args.join(" "));
    outcome(Proc::spawn(&name, kinehand(args)).finish(LIMIT))
}

fn outcome(f: Finished) -> (bool, String, String) {
    (f.status.success(), f.stdout, f.stderr)
}

/// SIGTERM to the service; it drains and prints its summary.
fn stop(service: Proc) -> (bool, String, String) {
    outcome(service.terminate(Duration::from_secs(60)))
}

fn number_after(text: &str, key: &str) -> Option<f64> {
    let rest = &text[text.find(key)? + key.len()..];
    let end = rest
        .find(|c: char| !(c.is_ascii_digit() || c == '.'))
        .unwrap_or(rest.len());
    rest[..end].parse().ok()
}

#[test]
fn bench_at_a_modest_rate_ends_with_the_line_and_loses_no_frame() {
    let _serial = serial();
    let (ok, out, err) = run(&[
        "bench",
        "--rate",
        "200",
        "--seconds",
        "2",
        "--warmup-seconds",
        "0.5",
        "--loop-frames",
        "60",
        "--model",
        model().to_str().unwrap(),
    ]);
    assert!(ok, "bench failed\nstdout:\n{out}\nstderr:\n{err}");
    let last = out.lines().last().unwrap_or_default();
    assert!(
        last.starts_with("sustained ") && last.contains(" FPS, p50 ") && last.contains(" ms, p99 "),
        "last line: {last}\n{out}"
    );
    assert!(
        last.contains(", lost 0, late "),
        "a frame was lost: {last}\n{out}"
    );
    let sustained = number_after(last, "sustained ").expect("a number");
    assert!(sustained > 0.0, "{last}");
    assert!(out.contains("warm-up"), "says it warms up:\n{out}");
    assert!(
        out.contains("serving streams"),
        "shows the service's settings:\n{out}"
    );
}

#[test]
fn fuzz_answers_ten_thousand_mutated_frames_and_the_service_survives() {
    let _serial = serial();
    let (ok, out, err) = run(&[
        "fuzz",
        "--frames",
        "10000",
        "--seed",
        "7",
        "--model",
        model().to_str().unwrap(),
    ]);
    assert!(ok, "fuzz failed\nstdout:\n{out}\nstderr:\n{err}");
    let last = out.lines().last().unwrap_or_default();
    assert!(
        last.starts_with("fuzz: 10000 sent, 10000 answered (ok "),
        "last line: {last}\n{out}"
    );
    assert!(
        last.contains(", lost 0, panics 0, service alive, "),
        "{last}"
    );
    // The mutations reach the validation and the estimator alike.
    for status in ["ok", "bad-frame"] {
        let n = number_after(last, &format!("{status} ")).expect("a count");
        assert!(n > 0.0, "no {status} answers: {last}");
    }
}

#[test]
fn a_one_minute_soak_loses_nothing_and_holds_memory_fds_and_shared_memory() {
    let _serial = serial();
    let (ok, out, err) = run(&[
        "soak",
        "--minutes",
        "1",
        "--settle-seconds",
        "20",
        "--rate",
        "200",
        "--loop-frames",
        "60",
        "--model",
        model().to_str().unwrap(),
    ]);
    assert!(ok, "soak failed\nstdout:\n{out}\nstderr:\n{err}");
    let last = out.lines().last().unwrap_or_default();
    assert!(
        last.starts_with("soak: 1 min, "),
        "last line: {last}\n{out}"
    );
    assert!(last.contains(", lost 0, service rss start "), "{last}");
    let start = number_after(last, "rss start ").expect("start");
    let end = number_after(last, " end ").expect("end");
    // Loose: 40 s on a shared CI machine, where a scheduling hiccup may grow the frame-buffer
    // pool by a few buffers (docs/RELIABILITY.md, "Soak"): this catches gross leaks only.
    assert!(
        end - start < 16.0,
        "rss grew {:.1} MiB: {last}",
        end - start
    );
    let pair = |key: &str| {
        let rest = &last[last.find(key).expect(key) + key.len()..];
        let mut it = rest
            .split(|c: char| !c.is_ascii_digit())
            .filter(|t| !t.is_empty());
        (it.next().unwrap().to_owned(), it.next().unwrap().to_owned())
    };
    let (fd0, fd1) = pair("fds ");
    assert_eq!(fd0, fd1, "file descriptors leaked: {last}");
    let (shm0, shm1) = pair("shm ");
    assert_eq!(shm0, shm1, "shared-memory segments leaked: {last}");
}

#[test]
fn bench_over_several_rates_prints_a_table_then_the_line() {
    let _serial = serial();
    let (ok, out, err) = run(&[
        "bench",
        "--rates",
        "100,0",
        "--seconds",
        "1",
        "--warmup-seconds",
        "0.3",
        "--loop-frames",
        "40",
        "--max-batch",
        "8",
        "--model",
        model().to_str().unwrap(),
    ]);
    assert!(ok, "bench failed\nstdout:\n{out}\nstderr:\n{err}");
    assert!(
        out.contains("offered") && out.contains("sustained"),
        "{out}"
    );
    assert!(
        out.contains("max batch 8"),
        "the option reached the service:\n{out}"
    );
    let rows = out
        .lines()
        .filter(|l| l.trim_start().starts_with("100 ") || l.trim_start().starts_with("max "))
        .count();
    assert_eq!(rows, 2, "one table row per rate:\n{out}");
    assert!(
        out.lines()
            .last()
            .unwrap_or_default()
            .starts_with("sustained "),
        "{out}"
    );
}

#[test]
fn demo_prints_its_summary_and_writes_snapshots() {
    let _serial = serial();
    let dir = tempfile::tempdir().unwrap();
    let out_dir = dir.path().join("demo");
    let (ok, out, err) = run(&[
        "demo",
        "--seconds",
        "3",
        "--rate",
        "100",
        "--loop-frames",
        "60",
        "--snapshots",
        "2",
        "--out",
        out_dir.to_str().unwrap(),
        "--model",
        model().to_str().unwrap(),
    ]);
    assert!(ok, "demo failed\nstdout:\n{out}\nstderr:\n{err}");
    assert!(out.contains("kinehand demo summary"), "{out}");
    assert!(out.contains("latency (capture → received"), "{out}");
    let error = number_after(&out, "mean joint error vs ground truth: ")
        .unwrap_or_else(|| panic!("no error against ground truth:\n{out}"));
    assert!(error.is_finite() && error > 0.0, "{out}");
    assert!(out.contains("service exit: exit status: 0"), "{out}");
    for n in 1..=2 {
        let png = out_dir.join(format!("snapshot-{n}.png"));
        let img = image::open(&png).unwrap_or_else(|e| panic!("{}: {e}\n{out}", png.display()));
        assert!(img.width() > 0 && img.height() > 0);
    }
}

#[test]
fn demo_with_two_hands_tracks_each_with_its_side_and_ends_with_the_hands_line() {
    let _serial = serial();
    let dir = tempfile::tempdir().unwrap();
    // 240 loop frames at 60 per second of motion: the 4 s run goes through all three layouts
    // (apart, near, one hand in front of the other).
    let (ok, out, err) = run(&[
        "demo",
        "--hands",
        "2",
        "--seconds",
        "4",
        "--rate",
        "60",
        "--loop-frames",
        "240",
        "--motion-fps",
        "60",
        "--snapshots",
        "1",
        "--out",
        dir.path().to_str().unwrap(),
        "--model",
        model().to_str().unwrap(),
    ]);
    assert!(ok, "demo failed\nstdout:\n{out}\nstderr:\n{err}");
    let last = out.lines().last().unwrap_or_default();
    assert!(last.starts_with("hands: "), "last line: {last}\n{out}");
    let tracked = number_after(last, "hands: ").expect("hands tracked");
    let switches = number_after(last, "id switches ").expect("id switches");
    let correct = number_after(last, "handedness correct ").expect("handedness");
    let left = number_after(last, "left error ").expect("left error");
    let right = number_after(last, "right error ").expect("right error");
    assert_eq!(tracked, 2.0, "{last}");
    // Handedness wrong would run each hand through the model unmirrored: its error then
    // comes out near 40 mm (measured with the left hand declared right), not near 13.
    assert!(correct >= 90.0, "{last}");
    assert!(left < 25.0 && right < 25.0, "{last}");
    assert!(switches <= 2.0, "{last}");
}

#[test]
fn demo_estimates_the_side_of_a_lone_right_hand_and_of_a_lone_left_hand() {
    let _serial = serial();
    // The service's defaults: the side of a hand is estimated (no stream or frame says it).
    // At 30 FPS the ten voting frames cover a third of a second of motion, where the
    // depth agreement's votes took the right hand for a left one in most runs.
    let model = model();
    for left in [false, true] {
        let dir = tempfile::tempdir().unwrap();
        let mut args = vec![
            "demo",
            "--seconds",
            "4",
            "--rate",
            "30",
            "--snapshots",
            "0",
            "--out",
            dir.path().to_str().unwrap(),
            "--model",
            model.to_str().unwrap(),
        ];
        if left {
            args.push("--left");
        }
        let (ok, out, err) = run(&args);
        assert!(ok, "demo failed\nstdout:\n{out}\nstderr:\n{err}");
        let line = out
            .lines()
            .map(str::trim)
            .find(|l| l.starts_with("hands: "))
            .unwrap_or_else(|| panic!("no hands line\n{out}"));
        let correct = number_after(line, "handedness correct ").expect("handedness");
        let (side, other) = if left {
            ("left error ", "right error ")
        } else {
            ("right error ", "left error ")
        };
        let error = number_after(line, side).unwrap_or_else(|| panic!("{line}"));
        assert!(correct >= 90.0, "left {left}: {line}");
        // The hand run on the wrong side comes out 35-150 mm off; the right side near 13.
        assert!(error < 25.0, "left {left}: {line}");
        assert!(line.contains(&format!("{other}n/a")), "left {left}: {line}");
    }
}

#[test]
fn watch_sees_the_results_of_a_synthetic_camera_with_their_ground_truth_error() {
    let _serial = serial();
    let p = prefix("watch");
    let service = start_service(&p);
    let watch = Proc::spawn(
        "kinehand watch",
        kinehand(&["watch", "--prefix", &p, "--seconds", "5"]),
    );
    std::thread::sleep(Duration::from_millis(500));
    let (ok, out, err) = run(&[
        "camera",
        "synth",
        "--prefix",
        &p,
        "--rate",
        "100",
        "--seconds",
        "2",
        "--loop-frames",
        "60",
    ]);
    assert!(ok, "camera failed\nstdout:\n{out}\nstderr:\n{err}");
    let sent = number_after(&out, "sent ").unwrap_or_else(|| panic!("{out}"));
    assert!(sent > 0.0, "{out}");
    let (ok, watched, err) = outcome(watch.finish(LIMIT));
    assert!(ok, "watch failed\nstdout:\n{watched}\nstderr:\n{err}");
    assert!(watched.contains("results/s"), "{watched}");
    assert!(
        watched.contains("gt error"),
        "per-second lines carry the error:\n{watched}"
    );
    let results = number_after(&watched, "summary: ").unwrap_or_else(|| panic!("{watched}"));
    assert!(results > 0.0, "{watched}");
    assert!(
        watched.contains("mean joint error vs ground truth: "),
        "{watched}"
    );
    let (ok, _, err) = stop(service);
    assert!(ok, "the service did not stop cleanly:\n{err}");
}

#[test]
fn replay_sends_nyu_frames_with_their_labels_as_ground_truth() {
    let nyu = kinehand_data::require_data("nyu");
    assert!(
        nyu.join("test_labels_uvd.txt").is_file(),
        "the NYU test folder is expected at {} (KINEHAND_DATA)",
        nyu.display()
    );
    let _serial = serial();
    let p = prefix("replay");
    let service = start_service(&p);
    let watch = Proc::spawn(
        "kinehand watch",
        kinehand(&["watch", "--prefix", &p, "--seconds", "4"]),
    );
    std::thread::sleep(Duration::from_millis(500));
    // The shared folder holds the image of frame 0 only: 1 and 2 are skipped and counted.
    let (ok, out, err) = run(&[
        "camera",
        "replay",
        "--prefix",
        &p,
        "--format",
        "nyu",
        "--root",
        nyu.to_str().unwrap(),
        "--frames",
        "0..3",
        "--rate",
        "20",
        "--loop",
        "--seconds",
        "1.5",
    ]);
    assert!(ok, "replay failed\nstdout:\n{out}\nstderr:\n{err}");
    assert!(out.contains("replay: 1 nyu frames of 0..3"), "{out}");
    assert!(out.contains("skipped 2 without an image"), "{out}");
    assert!(out.contains("ground truth: the hand model fitted"), "{out}");
    let (ok, watched, err) = outcome(watch.finish(LIMIT));
    assert!(ok, "watch failed\nstdout:\n{watched}\nstderr:\n{err}");
    let results = number_after(&watched, "summary: ").unwrap_or_else(|| panic!("{watched}"));
    assert!(results > 0.0, "{watched}");
    let (ok, _, err) = stop(service);
    assert!(ok, "the service did not stop cleanly:\n{err}");
}

/// Runs `kinehand ARGS`, expects failure, returns stderr.
fn fails(args: &[&str]) -> String {
    let (ok, out, err) = run(args);
    assert!(!ok, "kinehand {args:?} succeeded:\n{out}");
    err
}

#[test]
fn bad_arguments_give_clear_errors() {
    let m = model();
    let m = m.to_str().unwrap();
    let cases: &[(&[&str], &str)] = &[
        (&["bench", "--rate=-5"], "rate -5 must be 0"),
        (
            &["bench", "--rate", "100", "--rates", "1,2"],
            "cannot be used with",
        ),
        (
            &["bench", "--seconds", "0"],
            "--seconds 0 must be a positive",
        ),
        (
            &["bench", "--attach", "--workers", "2"],
            "with --attach the running service keeps its own",
        ),
        (&["bench", "--prefix", "x"], "--attach"),
        (&["demo", "--seconds", "nan"], "must be a positive"),
        (
            &["demo", "--model", "/nonexistent/model"],
            "no exported model at /nonexistent/model",
        ),
        (
            &["camera", "synth", "--key-poses", "1"],
            "--key-poses must be 2",
        ),
        (&["camera", "synth", "--rate", "inf"], "must be 0"),
        (
            &[
                "camera",
                "replay",
                "--format",
                "nyu",
                "--root",
                "/nonexistent/nyu",
            ],
            "cannot open the nyu dataset at /nonexistent/nyu",
        ),
        (&["watch", "--seconds=-1"], "must be a positive"),
        // The service's own validation, reported through the tool.
        (
            &[
                "bench",
                "--rate",
                "10",
                "--seconds",
                "1",
                "--workers",
                "0",
                "--model",
                m,
            ],
            "workers",
        ),
    ];
    for (args, expected) in cases {
        let err = fails(args);
        assert!(
            err.contains(expected),
            "kinehand {args:?}: expected {expected:?} in:\n{err}"
        );
    }
}

/// `cargo test` builds the package's examples next to the test binaries' folder.
fn example(name: &str) -> std::path::PathBuf {
    let exe = std::env::current_exe().expect("test binary");
    let dir = exe
        .parent()
        .and_then(|d| d.parent())
        .expect("target/<profile>");
    let path = dir.join("examples").join(name);
    assert!(
        path.exists(),
        "{} is not built: `cargo test` builds examples, `cargo test --test live` alone does not",
        path.display()
    );
    path
}

#[test]
fn the_ar_pinch_example_sees_each_hand_pinch_against_the_real_service() {
    let _serial = serial();
    let p = prefix("pinch");
    let service = start_service(&p);
    // Both hands go from open to pinched and back twice per 4 s loop (4 key poses, open and
    // pinch in turn, 240 frames at 60 per second); the app watches 8 s of it.
    let mut app = Command::new(example("ar_pinch"));
    app.arg("9").env("KINEHAND_PREFIX", &p);
    let app = Proc::spawn("ar_pinch", app);
    let camera = Proc::spawn(
        "kinehand camera synth",
        kinehand(&[
            "camera",
            "synth",
            "--prefix",
            &p,
            "--hands",
            "2",
            "--pinch",
            "--key-poses",
            "4",
            "--loop-frames",
            "240",
            "--motion-fps",
            "60",
            "--rate",
            "60",
            "--seconds",
            "8",
        ]),
    );
    let cam = camera.finish(LIMIT);
    common::live::ok(&cam, "camera synth");
    let app = app.finish(LIMIT);
    common::live::ok(&app, "ar_pinch");
    let (ok, _, err) = stop(service);
    assert!(ok, "service: {err}");
    let out = &app.stdout;
    let last = out.lines().last().unwrap_or_default();
    let left = number_after(last, "left ").expect("left count");
    let right = number_after(last, "right ").expect("right count");
    // 8 s of a loop with two pinches per 4 s: about four per hand (the first and last may
    // be cut by the start and the end).
    assert!((2.0..=6.0).contains(&left), "{out}");
    assert!((2.0..=6.0).contains(&right), "{out}");
    // Per hand id, events alternate start, end, start…
    let mut pinched = std::collections::HashMap::new();
    for line in out.lines() {
        for (what, is_start) in [("pinch start: hand ", true), ("pinch end: hand ", false)] {
            if let Some(rest) = line.strip_prefix(what) {
                let id: u32 = rest.split(' ').next().unwrap().parse().unwrap();
                let was = pinched.insert(id, is_start).unwrap_or(false);
                assert_ne!(was, is_start, "two {what:?} in a row for hand {id}:\n{out}");
                assert!(!rest.contains("(unknown)"), "{line}");
            }
        }
    }
}
