//! Recordings end to end, with real processes: a live synthetic run recorded beside the
//! service, read back by `recording check`, replayed into a second service and recorded again
//! (the frames come out bit-identical), `demo --record`, a dataset converted, and bad files.
//! Each test uses its own iceoryx2 prefixes, runs under a time limit and kills what it started.

mod common;

use std::path::Path;
use std::process::Command;

use common::live::{model, ok, serial, start_service, KINEHAND, LIMIT};
use kinehand_proto::FrameHeader;
use kinehand_recording::{Entry, RecordingReader, META_MODEL, META_SERVICE};
use kinehand_tests::process::{Finished, Proc};

fn kinehand(args: &[&str]) -> Command {
    let mut c = Command::new(KINEHAND);
    c.args(args);
    c
}

fn run(args: &[&str]) -> Finished {
    let name = format!("kinehand {}", args.join(" "));
    Proc::spawn(&name, kinehand(args)).finish(LIMIT)
}

/// `kinehand record` beside the service of `prefix`, once subscribed.
fn start_recorder(prefix: &str, out: &Path) -> Proc {
    let mut p = Proc::spawn(
        "kinehand record",
        kinehand(&[
            "record",
            "--prefix",
            prefix,
            "--out",
            out.to_str().unwrap(),
            "--model",
            model().to_str().unwrap(),
        ]),
    );
    p.expect("recording prefix", LIMIT);
    p
}

fn frames_of(path: &Path) -> (Vec<(FrameHeader, Vec<u16>)>, u64) {
    let mut frames = Vec::new();
    let mut results = 0;
    for e in RecordingReader::open(path).unwrap() {
        match e.unwrap() {
            Entry::Frame { header, pixels, .. } => frames.push((header, pixels)),
            Entry::Result { .. } => results += 1,
        }
    }
    (frames, results)
}

#[test]
fn a_live_run_recorded_and_replayed_gives_bit_identical_frames() {
    let _serial = serial();
    let dir = tempfile::tempdir().unwrap();
    let (a, b) = (dir.path().join("a.mcap"), dir.path().join("b.mcap"));

    // Record a synthetic camera's stream beside the service.
    let p = kinehand_proto::unique_prefix("rec-a");
    let service = start_service(&p);
    let recorder = start_recorder(&p, &a);
    let camera = run(&[
        "camera",
        "synth",
        "--prefix",
        &p,
        "--frames",
        "40",
        "--rate",
        "100",
        "--loop-frames",
        "12",
        "--key-poses",
        "3",
        "--motion-fps",
        "0",
        "--background",
    ]);
    ok(&camera, "camera synth");
    let recorded = recorder.terminate(LIMIT);
    ok(&recorded, "record");
    assert!(
        recorded
            .stdout
            .contains("recorded 40 frames and 40 results"),
        "{}",
        recorded.stdout
    );
    ok(&service.terminate(LIMIT), "service");

    let check = run(&["recording", "check", a.to_str().unwrap()]);
    ok(&check, "recording check");
    assert_eq!(
        check.stdout.lines().last().unwrap(),
        "recording: 40 frames, 40 results, schemas ok",
        "{}",
        check.stdout
    );
    assert!(check
        .stdout
        .contains("metadata kinehand.model: manifest.json="));

    // Replay it into another service, recording again.
    let q = kinehand_proto::unique_prefix("rec-b");
    let service = start_service(&q);
    let recorder = start_recorder(&q, &b);
    let replay = run(&[
        "camera",
        "replay",
        "--prefix",
        &q,
        "--recording",
        a.to_str().unwrap(),
        "--rate",
        "100",
    ]);
    ok(&replay, "camera replay");
    assert!(
        replay.stdout.contains("replay: 40 frames of stream 0"),
        "{}",
        replay.stdout
    );
    let recorded = recorder.terminate(LIMIT);
    ok(&recorded, "record");
    ok(&service.terminate(LIMIT), "service");

    let (first, first_results) = frames_of(&a);
    let (second, second_results) = frames_of(&b);
    assert_eq!((first_results, second_results), (40, 40));
    assert_eq!(first.len(), 40);
    assert_eq!(second.len(), first.len());
    for (i, ((h1, p1), (h2, p2))) in first.iter().zip(&second).enumerate() {
        assert_eq!(p1, p2, "frame {i}: pixels differ");
        // Sequence numbers and capture times are the new sender's; everything else is as sent.
        let mut h2 = *h2;
        h2.sequence = h1.sequence;
        h2.capture_ns = h1.capture_ns;
        assert_eq!(*h1, h2, "frame {i}: header differs");
        assert!(
            h1.ground_truth.get().is_some(),
            "frame {i}: ground truth kept"
        );
    }
}

#[test]
fn demo_records_its_stream_with_settings_and_model() {
    let _serial = serial();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("demo.mcap");
    let demo = run(&[
        "demo",
        "--seconds",
        "1",
        "--rate",
        "50",
        "--snapshots",
        "0",
        "--loop-frames",
        "10",
        "--out",
        dir.path().to_str().unwrap(),
        "--record",
        path.to_str().unwrap(),
    ]);
    ok(&demo, "demo --record");
    let line = demo
        .stdout
        .lines()
        .find(|l| l.contains("recorded "))
        .unwrap_or_else(|| panic!("{}", demo.stdout))
        .to_string();
    let report = kinehand_recording::check(&path).unwrap();
    assert!(report.counts.frames >= 40, "{report:?}");
    assert_eq!(report.counts.results, report.counts.frames, "{line}");
    assert!(line.contains(&format!(
        "recorded {} frames and {} results",
        report.counts.frames, report.counts.results
    )));
    assert!(report.metadata[META_SERVICE]["serving"].contains("serving streams [0]"));
    assert!(report.metadata[META_MODEL]["manifest.json"].contains("\"variant\""));
}

#[test]
fn a_dataset_folder_converts_into_a_recording() {
    let nyu = kinehand_data::require_data("nyu");
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("nyu.mcap");
    let convert = run(&[
        "record",
        "--format",
        "nyu",
        "--root",
        nyu.to_str().unwrap(),
        "--frames",
        "0..3",
        "--out",
        path.to_str().unwrap(),
    ]);
    ok(&convert, "record --format nyu");
    // The shared folder holds the image of frame 0 only.
    assert!(
        convert.stdout.contains("recorded 1 frames"),
        "{}",
        convert.stdout
    );
    let (frames, results) = frames_of(&path);
    assert_eq!((frames.len(), results), (1, 0));
    let (h, px) = &frames[0];
    assert_eq!((h.width, h.height, px.len()), (640, 480, 640 * 480));
    assert!(h.ground_truth.get().is_some());
    assert!(px.iter().any(|&d| d != 0));
}

#[test]
fn bad_recordings_give_clear_errors() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("missing.mcap");
    let junk = dir.path().join("junk.mcap");
    std::fs::write(&junk, b"\x89MCAP0\r\n truncated right after the magic").unwrap();
    for (args, expected) in [
        (
            vec!["recording", "check", missing.to_str().unwrap()],
            "No such file",
        ),
        (
            vec!["recording", "check", junk.to_str().unwrap()],
            "not a readable MCAP file",
        ),
        (
            vec![
                "camera",
                "replay",
                "--recording",
                junk.to_str().unwrap(),
                "--prefix",
                "kinehand-test-never-used",
            ],
            "not a readable MCAP file",
        ),
        (
            vec![
                "camera",
                "replay",
                "--realtime",
                "--format",
                "nyu",
                "--root",
                "/x",
            ],
            "--recording",
        ),
    ] {
        let f = run(&args);
        assert!(!f.status.success(), "{args:?} succeeded:\n{}", f.stdout);
        assert!(
            f.stderr.contains(expected),
            "{args:?}: {expected:?} not in:\n{}",
            f.stderr
        );
    }
}

#[test]
fn a_recording_whose_camera_changed_mode_is_refused_by_replay_naming_the_frame() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("modes.mcap");
    let mut w = kinehand_recording::RecordingWriter::create(&path, Default::default()).unwrap();
    for (seq, (width, height)) in [(320u32, 240u32), (320, 240), (640, 480)]
        .into_iter()
        .enumerate()
    {
        let mut h = FrameHeader {
            sequence: seq as u64,
            capture_ns: 1 + seq as u64,
            width,
            height,
            ..FrameHeader::default()
        };
        h.set_intrinsics(
            300.0,
            300.0,
            f64::from(width) / 2.0,
            f64::from(height) / 2.0,
        );
        w.write_frame(&h, &vec![700; (width * height) as usize], 1)
            .unwrap();
    }
    w.finish().unwrap();
    let f = run(&[
        "camera",
        "replay",
        "--recording",
        path.to_str().unwrap(),
        "--prefix",
        "kinehand-test-never-used",
    ]);
    assert!(!f.status.success(), "{}", f.stdout);
    assert!(
        f.stderr
            .contains("message 2 (sequence 2) is a 640×480 frame"),
        "{}",
        f.stderr
    );
    assert!(
        f.stderr.contains("replay sends one camera mode"),
        "{}",
        f.stderr
    );
}
