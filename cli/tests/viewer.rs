//! The live 3D view (cargo feature `rerun`), with real processes: `watch --rerun --save` beside
//! the service while a synthetic camera sends, then the `.rrd` read back by the pinned Rerun SDK
//! (`scripts/check_rrd.py` in `$KINEHAND_VIEWER_PYTHON`, from scripts/viewer_deps.sh), which
//! must find every result and image watch says it logged. Without the feature, `--rerun` is
//! refused in one clear line.

mod common;

use std::process::Command;

use common::live::{KINEHAND, LIMIT};
use kinehand_tests::process::Proc;

fn kinehand(args: &[&str]) -> Command {
    let mut c = Command::new(KINEHAND);
    c.args(args);
    c
}

#[cfg(not(feature = "rerun"))]
#[test]
fn without_the_feature_rerun_is_refused_clearly() {
    let f = Proc::spawn(
        "kinehand watch --rerun",
        kinehand(&["watch", "--rerun", "--prefix", "kinehand-viewer-none"]),
    )
    .finish(LIMIT);
    assert!(!f.status.success());
    assert!(
        f.stderr
            .contains("--rerun needs a kinehand built with the cargo feature `rerun`"),
        "{}",
        f.stderr
    );
}

#[cfg(feature = "rerun")]
#[test]
fn a_live_run_logged_to_an_rrd_is_read_back_by_the_pinned_viewer_package() {
    use common::live::{ok, serial, start_service};
    let _serial = serial();
    let python = std::env::var_os("KINEHAND_VIEWER_PYTHON").expect(
        "KINEHAND_VIEWER_PYTHON: the Rerun SDK's Python (source scripts/viewer_deps.sh, as \
         scripts/test.sh does)",
    );
    let dir = tempfile::tempdir().unwrap();
    let rrd = dir.path().join("view.rrd");
    let p = kinehand_proto::unique_prefix("viewer");
    let service = start_service(&p);
    let mut watch = Proc::spawn(
        "kinehand watch --rerun",
        kinehand(&[
            "watch",
            "--prefix",
            &p,
            "--rerun",
            "--save",
            rrd.to_str().unwrap(),
            "--image-fps",
            "1000",
        ]),
    );
    watch.expect("watching prefix", LIMIT);
    let camera = Proc::spawn(
        "kinehand camera synth",
        kinehand(&[
            "camera",
            "synth",
            "--prefix",
            &p,
            "--frames",
            "30",
            "--rate",
            "50",
            "--loop-frames",
            "10",
            "--key-poses",
            "3",
            "--motion-fps",
            "0",
            "--background",
        ]),
    )
    .finish(LIMIT);
    ok(&camera, "camera synth");
    // Every frame was answered before the camera returned; give watch a moment to log the last.
    std::thread::sleep(std::time::Duration::from_millis(500));
    let watched = watch.terminate(LIMIT);
    ok(&watched, "watch --rerun");
    ok(&service.terminate(LIMIT), "service");
    assert!(
        watched.stdout.contains("summary: 30 results"),
        "{}",
        watched.stdout
    );
    // Images at 1000 per second at most: every frame of a 50 FPS camera gets its images.
    let logged = format!(
        "rerun: 30 results and 30 images logged into {}",
        rrd.display()
    );
    assert!(watched.stdout.contains(&logged), "{}", watched.stdout);
    let watch_error: f64 = watched
        .stdout
        .lines()
        .find_map(|l| l.trim().strip_prefix("mean joint error vs ground truth: "))
        .and_then(|l| l.split(' ').next())
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| panic!("no error line in\n{}", watched.stdout));

    let mut check = Command::new(python);
    check
        .arg(kinehand_tests::workspace_root().join("scripts/check_rrd.py"))
        .arg(&rrd);
    let checked = Proc::spawn("check_rrd.py", check).finish(LIMIT);
    ok(&checked, "check_rrd.py");
    let out = &checked.stdout;
    for (entity, rows) in [
        ("/world/camera/depth", 30),
        ("/crop", 30),
        ("/world/hands/0/joints", 30),
        ("/world/hands/0/bones", 30),
        ("/series/latency_ms", 30),
        ("/series/confidence", 30),
        ("/series/error_mm", 30),
        ("/world/camera", 1),
    ] {
        assert!(
            out.contains(&format!("entity {entity} rows {rows}\n")),
            "{entity}: {rows} rows expected\n{out}"
        );
    }
    assert!(out.contains("depth images 640x480, crops 176x176"), "{out}");
    let last = out.lines().last().unwrap();
    assert_eq!(
        last,
        format!("rrd: 30 results, 30 images, mean error {watch_error:.1} mm, entities ok"),
        "the file's errors average to what watch printed\n{out}"
    );
}
