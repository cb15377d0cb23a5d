//! What the CLI test files share: running `kinehand` to the end and reading its output.
// Each test file is its own crate and uses only some of these.
#![allow(dead_code)]

pub mod live;

use std::path::Path;
use std::process::{Command, Output};

/// Runs `kinehand ARGS` to the end.
pub fn kinehand(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_kinehand"))
        .args(args)
        .output()
        .expect("run kinehand")
}

/// Runs `kinehand ARGS` in `cwd` to the end.
pub fn kinehand_in(args: &[&str], cwd: &Path) -> Output {
    Command::new(env!("CARGO_BIN_EXE_kinehand"))
        .args(args)
        .current_dir(cwd)
        .output()
        .expect("run kinehand")
}

/// The stdout of a run that must have succeeded.
pub fn stdout(o: &Output) -> String {
    assert!(
        o.status.success(),
        "kinehand failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    String::from_utf8_lossy(&o.stdout).to_string()
}

/// The last line of a successful run's stdout (the commands' summary line).
pub fn last_line(o: &Output) -> String {
    stdout(o).lines().last().unwrap_or_default().to_string()
}

/// The stderr of a run that must have failed.
pub fn failure(o: &Output) -> String {
    assert!(!o.status.success(), "expected a failure");
    String::from_utf8_lossy(&o.stderr).to_string()
}
