//! What the multi-process service tests share: the test model, the service process, a
//! rendered hand-like frame, producers, and bounded exchanges of frames and results.
// Each test binary uses its own subset.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::{Mutex, MutexGuard, OnceLock};
use std::time::{Duration, Instant};

use kinehand_client::prelude::*;
use kinehand_tests::process::Proc;

pub const SERVICE: &str = env!("CARGO_BIN_EXE_kinehand-test-service");
/// Start-up of a service (libtorch, model load, warm-up) on a loaded machine, and other
/// generous bounds.
pub const STARTUP: Duration = Duration::from_secs(180);
pub const RESULT_WAIT: Duration = Duration::from_secs(60);

/// HANDS 2017 intrinsics, 640×480.
pub const K: (f64, f64, f64, f64) = (475.065948, 475.065857, 315.944855, 245.287079);
pub const W: u32 = 640;
pub const H: u32 = 480;

/// One service test at a time (see the module docs).
pub fn serial() -> MutexGuard<'static, ()> {
    static LOCK: Mutex<()> = Mutex::new(());
    // iceoryx2 warns that it runs without a config file; errors are still shown.
    iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Error);
    LOCK.lock().unwrap_or_else(|p| p.into_inner())
}

/// An untrained cascade exported as training exports one, once per test run, in
/// `target/tmp/service-model-PID` (older ones of dead test runs are removed).
pub fn model() -> &'static Path {
    static MODEL: OnceLock<PathBuf> = OnceLock::new();
    MODEL.get_or_init(|| {
        let tmp = Path::new(env!("CARGO_TARGET_TMPDIR"));
        if let Ok(entries) = std::fs::read_dir(tmp) {
            for e in entries.flatten() {
                let name = e.file_name().to_string_lossy().into_owned();
                if let Some(pid) = name.strip_prefix("service-model-") {
                    if !Path::new("/proc").join(pid).exists() {
                        let _ = std::fs::remove_dir_all(e.path());
                    }
                }
            }
        }
        let dir = tmp.join(format!("service-model-{}", std::process::id()));
        kinehand_tests::export_test_model(&dir, "variable", "box,rot,scale");
        dir
    })
}

/// Starts the service under `prefix` with the test model and `args`, and waits for `ready`.
/// The process caps its own life (`--run-seconds`) so an orphan never lingers.
pub fn service(prefix: &str, args: &[&str]) -> Proc {
    service_with(prefix, model(), args, &[])
}

/// [`service`] with another model folder and environment variables.
pub fn service_with(prefix: &str, model: &Path, args: &[&str], env: &[(&str, &str)]) -> Proc {
    let mut command = Command::new(SERVICE);
    command
        .arg("--model-dir")
        .arg(model)
        .args(["--prefix", prefix, "--run-seconds", "600"])
        .args(args)
        .envs(env.iter().copied());
    let mut p = Proc::spawn("service", command);
    p.expect("ready", STARTUP);
    p
}

/// Renders a hand-like blob (palm and four fingers, closest to the camera) in front of a
/// wall at 900 mm; `i` moves it a little from frame to frame.
pub fn render(pixels: &mut [u16], i: u64) {
    let (w, h) = (W as usize, H as usize);
    pixels.fill(900);
    let cx = 300.0 + 20.0 * ((i as f64) * 0.05).sin();
    let cy = 240.0 + 10.0 * ((i as f64) * 0.07).cos();
    let depth = 450.0;
    // Palm: a disc of 38 px (≈ 36 mm at 450 mm), bulging toward the camera.
    let r = 38.0;
    for v in (cy - r) as usize..=(cy + r) as usize {
        for u in (cx - r) as usize..=(cx + r) as usize {
            let d2 = ((u as f64 - cx).powi(2) + (v as f64 - cy).powi(2)) / (r * r);
            if d2 <= 1.0 && u < w && v < h {
                pixels[v * w + u] = (depth + 15.0 * d2) as u16;
            }
        }
    }
    // Fingers: four bars above the palm.
    for f in 0..4 {
        let u0 = (cx - 30.0 + 17.0 * f as f64) as usize;
        let len = [60.0, 75.0, 70.0, 55.0][f];
        for v in (cy - r - len) as usize..(cy - r + 5.0) as usize {
            for u in u0..u0 + 11 {
                if u < w && v < h {
                    pixels[v * w + u] = (depth + 10.0) as u16;
                }
            }
        }
    }
}

pub fn producer(prefix: &str, stream: u32) -> Producer {
    Producer::builder(prefix)
        .stream(stream)
        .max_size(W, H)
        .intrinsics(Intrinsics::new(K.0, K.1, K.2, K.3))
        .create()
        .expect("producer")
}

/// Sends one rendered frame, with `hint`.
pub fn send_frame(producer: &mut Producer, i: u64, hint: HandHint) -> u64 {
    let mut frame = producer.loan(W, H).expect("loan");
    render(frame.pixels_mut(), i);
    frame.set_tag(i).set_hint(hint);
    producer.send(frame).expect("send")
}

/// Sends `n` frames made by `send` while keeping at most `window` unanswered (so the
/// service's 128-frame subscriber buffer never overflows, whatever the scheduling), and
/// returns the `n` results in the order received.
pub fn exchange(
    consumer: &Consumer,
    n: u64,
    window: u64,
    mut send: impl FnMut(u64) -> u64,
) -> Vec<PoseResult> {
    let mut got = Vec::with_capacity(n as usize);
    let mut sent = 0u64;
    let mut last_progress = Instant::now();
    while (got.len() as u64) < n {
        while sent < n && sent - (got.len() as u64) < window {
            send(sent);
            sent += 1;
        }
        match consumer
            .next(Duration::from_millis(200))
            .expect("receive")
            .result()
        {
            Some(r) => {
                got.push(r);
                last_progress = Instant::now();
            }
            None => assert!(
                last_progress.elapsed() < RESULT_WAIT,
                "no result for {RESULT_WAIT:?}: {} of {n} answered, {sent} sent",
                got.len()
            ),
        }
    }
    got
}

pub fn assert_in_order(results: &[PoseResult], stream: u32) {
    for (i, r) in results.iter().enumerate() {
        assert_eq!(r.stream, stream, "result {i} of another stream");
        assert_eq!(r.sequence, i as u64, "in order, none lost, none twice");
        assert_eq!(r.user_tag, i as u64);
        assert!(
            r.capture_ns <= r.received_ns && r.received_ns <= r.published_ns,
            "times in order: {r:?}"
        );
    }
}

pub fn status_counts(results: &[PoseResult]) -> String {
    let mut s = String::new();
    for status in Status::ALL {
        let n = results.iter().filter(|r| r.status == status).count();
        s.push_str(&format!("{status} {n}; "));
    }
    s
}

/// Re-runs the calling test binary as a helper process: its ignored test `helper` (each test
/// file defines its own `helper_*` bodies) with `KINEHAND_HELPER_PREFIX` and `env` set.
pub fn helper_process(helper: &str, prefix: &str, env: &[(&str, String)]) -> Proc {
    let mut command = Command::new(std::env::current_exe().expect("test binary"));
    command
        .args([
            "--exact",
            helper,
            "--ignored",
            "--nocapture",
            "--test-threads",
            "1",
        ])
        .env("KINEHAND_HELPER_PREFIX", prefix)
        .envs(env.iter().map(|(k, v)| (k, v)));
    Proc::spawn(helper, command)
}
