//! The camera commands without hardware, through the real libraries where they allow it:
//! a fakenect dump written from the NYU frame replayed by `camera freenect` through
//! libfreenect's own replay library, end to end to poses; OpenNI2 with no device; and the
//! builds without the features. Real processes, own prefixes, time limits.

#![cfg_attr(not(any(feature = "freenect", feature = "openni")), allow(unused))]

mod common;

use std::process::Command;

use common::live::{start_service, KINEHAND, LIMIT};
use kinehand_tests::process::{Finished, Proc};

/// Where Debian's libfreenect puts fakenect (libfreenect0.5).
const FAKENECT_LIB: &str = "/usr/lib/x86_64-linux-gnu/fakenect";

fn run(args: &[&str], env: &[(&str, &str)]) -> Finished {
    let mut c = Command::new(KINEHAND);
    c.args(args);
    for (k, v) in env {
        c.env(k, v);
    }
    Proc::spawn(&format!("kinehand {}", args.join(" ")), c).finish(LIMIT)
}

#[cfg(feature = "freenect")]
#[test]
fn a_fakenect_dump_of_the_nyu_frame_gives_poses_through_libfreenect() {
    let nyu = kinehand_data::require_data("nyu");
    let dir = tempfile::tempdir().unwrap();
    let dump = dir.path().join("dump");
    let written = run(
        &[
            "data",
            "fakenect-dump",
            "--format",
            "nyu",
            "--root",
            nyu.to_str().unwrap(),
            "--frames",
            "0..1",
            "--repeat",
            "20",
            "--out",
            dump.to_str().unwrap(),
        ],
        &[],
    );
    assert!(written.status.success(), "{}", written.stderr);
    assert!(
        written.stdout.contains("fakenect dump: 20 frames"),
        "{}",
        written.stdout
    );

    let prefix = kinehand_proto::unique_prefix("fakenect");
    let service = start_service(&prefix);
    let mut watch = Command::new(KINEHAND);
    watch.args(["watch", "--prefix", &prefix, "--seconds", "8"]);
    let mut watch = Proc::spawn("kinehand watch", watch);
    watch.expect("watching", LIMIT);
    // NYU's own intrinsics: the frame was taken by NYU's Kinect, whose calibration is known.
    let camera = run(
        &[
            "camera",
            "freenect",
            "--prefix",
            &prefix,
            "--intrinsics",
            "588.036865,587.075073,320,240",
        ],
        &[
            ("LD_LIBRARY_PATH", FAKENECT_LIB),
            ("FAKENECT_PATH", dump.to_str().unwrap()),
        ],
    );
    assert!(
        camera.status.success(),
        "camera freenect failed\nstdout:\n{}\nstderr:\n{}",
        camera.stdout,
        camera.stderr
    );
    assert!(
        camera.stdout.contains("(fakenect dump)"),
        "{}",
        camera.stdout
    );
    assert!(
        camera.stdout.contains("sent 20 frames"),
        "{}",
        camera.stdout
    );
    assert!(
        camera.stdout.contains("no more frames"),
        "{}",
        camera.stdout
    );
    let watched = watch.finish(LIMIT);
    let ok_line = watched
        .stdout
        .lines()
        .find(|l| l.trim_start().starts_with("ok "))
        .unwrap_or_else(|| panic!("{}", watched.stdout))
        .to_string();
    let ok: u64 = ok_line.split_whitespace().nth(1).unwrap().parse().unwrap();
    assert!(ok >= 15, "{}", watched.stdout);
    assert!(service.terminate(LIMIT).status.success());
}

#[cfg(feature = "freenect")]
#[test]
fn freenect_without_a_kinect_says_so_in_one_line() {
    let f = run(&["camera", "freenect", "--seconds", "1"], &[]);
    assert!(!f.status.success());
    assert!(f.stderr.contains("no Kinect found"), "{}", f.stderr);
    // A fakenect path without a dump is named, not left to fakenect's exit.
    let f = run(
        &["camera", "freenect", "--seconds", "1"],
        &[
            ("LD_LIBRARY_PATH", FAKENECT_LIB),
            ("FAKENECT_PATH", "/nonexistent"),
        ],
    );
    assert!(!f.status.success());
    assert!(f.stderr.contains("holds no INDEX.txt"), "{}", f.stderr);
}

#[cfg(feature = "openni")]
#[test]
fn openni_without_a_device_says_so_in_one_line() {
    for args in [
        &["camera", "openni", "--list"][..],
        &["camera", "openni", "--seconds", "1"][..],
        &["demo", "--camera", "openni", "--seconds", "1"][..],
    ] {
        let f = run(args, &[]);
        assert!(!f.status.success(), "{args:?}: {}", f.stdout);
        assert!(
            f.stderr.contains("no depth camera found"),
            "{args:?}: {}",
            f.stderr
        );
        assert!(!f.stderr.contains("panicked"), "{}", f.stderr);
    }
}

#[cfg(not(feature = "openni"))]
#[test]
fn a_build_without_openni_says_how_to_get_it() {
    let f = run(&["camera", "openni"], &[]);
    assert!(!f.status.success());
    assert!(f.stderr.contains("--features openni"), "{}", f.stderr);
}
