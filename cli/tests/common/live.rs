//! What the live test files share: the service on the default model as a child process,
//! a time limit, and one service-running test at a time.

use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::Mutex;
use std::time::Duration;

use kinehand_tests::process::{Finished, Proc};

pub const KINEHAND: &str = env!("CARGO_BIN_EXE_kinehand");
/// Generous: debug builds, two cores, maybe a training run beside the tests.
pub const LIMIT: Duration = Duration::from_secs(240);

/// One service-running test at a time: they would only slow each other down on a small
/// machine.
static SERIAL: Mutex<()> = Mutex::new(());

pub fn serial() -> std::sync::MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(|p| p.into_inner())
}

pub fn model() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../models/default")
}

/// The service on the default model under `prefix` (this package's binary started as
/// `kinehand-service`), once it printed `ready`.
pub fn start_service(prefix: &str) -> Proc {
    let mut command = Command::new(KINEHAND);
    command.arg0("kinehand-service").args([
        "--model-dir",
        model().to_str().unwrap(),
        "--prefix",
        prefix,
    ]);
    let mut service = Proc::spawn("kinehand-service", command);
    service.expect("ready", LIMIT);
    service
}

/// Asserts that a finished process succeeded, with its output in the message.
pub fn ok(f: &Finished, what: &str) {
    assert!(
        f.status.success(),
        "{what} failed\nstdout:\n{}\nstderr:\n{}",
        f.stdout,
        f.stderr
    );
}
