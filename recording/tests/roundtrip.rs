//! A recording reads back exactly what was written, and files that are not kinehand
//! recordings (truncated, foreign, of another layout) get a clear error, never a panic.

use std::collections::BTreeMap;
use std::path::Path;

use kinehand_proto::{FrameHeader, GroundTruth, HandHint, PoseResult, Reason, Status};
use kinehand_recording::*;

fn frame(stream: u32, sequence: u64, w: u32, h: u32) -> (FrameHeader, Vec<u16>) {
    let mut header = FrameHeader {
        stream,
        sequence,
        capture_ns: 1_000_000 + sequence * 1_111,
        user_tag: sequence * 7,
        width: w,
        height: h,
        ..FrameHeader::default()
    };
    header.set_intrinsics(475.0, 476.0, w as f64 / 2.0, h as f64 / 2.0);
    header.hint = HandHint::com_uvd(10.0, 20.0, 500.0 + sequence as f32);
    header.ground_truth = GroundTruth::new([[sequence as f32, -1.0, 2.0]; 21]);
    let pixels = (0..w * h)
        .map(|i| (i as u64 * 2_654_435_761 + sequence) as u16)
        .collect();
    (header, pixels)
}

fn write_sample(path: &Path) -> Vec<Entry> {
    let mut w = RecordingWriter::create(
        path,
        BTreeMap::from([("source".to_string(), "test".to_string())]),
    )
    .unwrap();
    w.write_metadata(
        META_SERVICE,
        BTreeMap::from([("workers".to_string(), "2".to_string())]),
    )
    .unwrap();
    let mut written = Vec::new();
    for seq in 0..20u64 {
        let stream = (seq % 2) as u32;
        let (header, pixels) = frame(stream, seq, 64 + seq as u32, 48);
        w.write_frame(&header, &pixels, 5_000 + seq).unwrap();
        written.push(Entry::Frame {
            header,
            pixels,
            log_ns: 5_000 + seq,
        });
        let mut result = PoseResult::for_frame(&header, 6_000 + seq);
        result.set_status(Status::NO_HAND, Reason::STREAM_MISMATCH, "text");
        w.write_result(&result, 7_000 + seq).unwrap();
        written.push(Entry::Result {
            result,
            log_ns: 7_000 + seq,
        });
    }
    // A payload that does not match its header is recorded as it was sent.
    let (header, mut pixels) = frame(0, 99, 8, 8);
    pixels.pop();
    w.write_frame(&header, &pixels, 9_999).unwrap();
    written.push(Entry::Frame {
        header,
        pixels,
        log_ns: 9_999,
    });
    assert_eq!(
        w.finish().unwrap(),
        Counts {
            frames: 21,
            results: 20
        }
    );
    written
}

#[test]
fn every_message_reads_back_bit_for_bit() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("a.mcap");
    let written = write_sample(&path);
    let read: Vec<Entry> = RecordingReader::open(&path)
        .unwrap()
        .collect::<Result<_>>()
        .unwrap();
    assert_eq!(read, written);
}

#[test]
fn check_counts_messages_streams_and_metadata() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("a.mcap");
    write_sample(&path);
    let report = check(&path).unwrap();
    assert_eq!(
        report.counts,
        Counts {
            frames: 21,
            results: 20
        }
    );
    assert_eq!(report.streams, vec![0, 1]);
    assert_eq!(report.odd_frames, 1);
    let rec = &report.metadata[META_RECORDING];
    assert_eq!(rec["source"], "test");
    assert_eq!(rec["format_version"], FORMAT_VERSION);
    assert_eq!(
        rec["wire_version"],
        kinehand_proto::WIRE_VERSION.to_string()
    );
    assert_eq!(report.metadata[META_SERVICE]["workers"], "2");
}

#[test]
fn a_truncated_file_is_an_mcap_error() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("a.mcap");
    write_sample(&path);
    let bytes = std::fs::read(&path).unwrap();
    for keep in [bytes.len() / 2, bytes.len() - 9, 12, 3, 0] {
        let cut = dir.path().join(format!("cut{keep}.mcap"));
        std::fs::write(&cut, &bytes[..keep]).unwrap();
        let err = check(&cut).unwrap_err();
        assert!(
            matches!(err, RecordingError::Mcap { .. }),
            "{keep} bytes: {err}"
        );
        assert!(
            err.to_string().contains("not a readable MCAP file"),
            "{err}"
        );
    }
}

#[test]
fn a_file_that_is_not_mcap_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("a.mcap");
    std::fs::write(&path, b"P5\n640 480\n65535\n not an mcap file at all").unwrap();
    assert!(matches!(check(&path), Err(RecordingError::Mcap { .. })));
    assert!(matches!(
        check(&dir.path().join("missing.mcap")),
        Err(RecordingError::Io { .. })
    ));
}

#[test]
fn a_foreign_mcap_is_refused_with_what_it_holds() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("ros.mcap");
    let mut w = mcap::Writer::new(std::io::BufWriter::new(
        std::fs::File::create(&path).unwrap(),
    ))
    .unwrap();
    let schema = w
        .add_schema("sensor_msgs/Image", "ros2msg", b"uint32 height")
        .unwrap();
    let channel = w
        .add_channel(schema, "/camera/depth", "cdr", &BTreeMap::new())
        .unwrap();
    w.write_to_known_channel(
        &mcap::records::MessageHeader {
            channel_id: channel,
            sequence: 0,
            log_time: 1,
            publish_time: 1,
        },
        &[0; 16],
    )
    .unwrap();
    w.finish().unwrap();
    drop(w);
    let err = check(&path).unwrap_err().to_string();
    assert!(err.contains("not a kinehand recording"), "{err}");
    // The messages themselves are refused too, by name.
    let first = RecordingReader::open(&path).unwrap().next().unwrap();
    let err = first.unwrap_err().to_string();
    assert!(err.contains("sensor_msgs/Image"), "{err}");
}

#[test]
fn a_recording_of_another_layout_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("old.mcap");
    let mut w = mcap::Writer::new(std::io::BufWriter::new(
        std::fs::File::create(&path).unwrap(),
    ))
    .unwrap();
    let old = frame_layout().replace("wire version", "wire version 2 (was)");
    let schema = w
        .add_schema(FRAME_SCHEMA, SCHEMA_ENCODING, old.as_bytes())
        .unwrap();
    let channel = w
        .add_channel(schema, &frames_topic(0), MESSAGE_ENCODING, &BTreeMap::new())
        .unwrap();
    let (header, pixels) = frame(0, 1, 4, 4);
    let mut data = kinehand_proto::bytes::as_bytes(&header).to_vec();
    data.extend(pixels.iter().flat_map(|p| p.to_le_bytes()));
    w.write_to_known_channel(
        &mcap::records::MessageHeader {
            channel_id: channel,
            sequence: 1,
            log_time: 1,
            publish_time: 1,
        },
        &data,
    )
    .unwrap();
    w.finish().unwrap();
    drop(w);
    let err = RecordingReader::open(&path)
        .unwrap()
        .next()
        .unwrap()
        .unwrap_err()
        .to_string();
    assert!(err.contains("another layout"), "{err}");
}

#[test]
fn corrupt_and_cut_files_are_errors_never_a_crash() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("a.mcap");
    write_sample(&path);
    let good = std::fs::read(&path).unwrap();
    let bad = dir.path().join("bad.mcap");
    // Junk right after the magic: its "length" must not become an allocation.
    let mut junk = good[..8].to_vec();
    junk.extend_from_slice(&[0xff; 64]);
    std::fs::write(&bad, &junk).unwrap();
    assert!(check(&bad).is_err());
    // Cut anywhere, or with bytes overwritten anywhere (a fixed pseudo-random walk).
    let mut x = 0x9e37_79b9_7f4a_7c15u64;
    let mut next = || {
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        x
    };
    for _ in 0..150 {
        let mut bytes = good.clone();
        if next() % 2 == 0 {
            bytes.truncate((next() % good.len() as u64) as usize);
        } else {
            for _ in 0..1 + next() % 8 {
                let i = (next() % bytes.len() as u64) as usize;
                bytes[i] = next() as u8;
            }
        }
        std::fs::write(&bad, &bytes).unwrap();
        // Either outcome is fine; what matters is that it returns.
        let _ = check(&bad);
        let _ = RecordingReader::open(&bad).unwrap().count();
    }
}
