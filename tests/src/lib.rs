//! Helpers shared by the cross-component tests in `tests/` (and the estimator and CLI tests):
//! the project's Python, an exported test model, and [`process::Proc`] for the multi-process
//! tests.

use std::path::{Path, PathBuf};
use std::process::Command;

/// The workspace root.
pub fn workspace_root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("tests/ sits in the workspace")
        .to_path_buf()
}

/// The project's Python: `$KINEHAND_PYTHON`, else the project-local venv.
pub fn python() -> PathBuf {
    match std::env::var_os("KINEHAND_PYTHON") {
        Some(p) => p.into(),
        None => workspace_root().join(".venv/bin/python"),
    }
}

/// Export an untrained cascade of `kind` with `stages` ("box,rot,scale" or "none") into `dir`,
/// exactly as training exports one (`python -m kinehand_training.export_test_model`), with
/// the shipped model's networks (patch CNNs).
pub fn export_test_model(dir: &Path, kind: &str, stages: &str) {
    export_test_model_with(dir, kind, stages, "pcnn");
}

/// [`export_test_model`] with the networks of `net` ("pcnn" or "cnn") in all four stages.
pub fn export_test_model_with(dir: &Path, kind: &str, stages: &str, net: &str) {
    run_export(
        dir,
        &["--kind", kind, "--stages", stages, "--net", net],
        &format!("a {kind} {stages} {net} test model"),
    );
}

/// [`export_test_model`] (variable, box,rot,scale) with an untrained handedness classifier
/// beside the cascade, its logits in `reference.json` (`handedness`).
pub fn export_test_model_with_handedness(dir: &Path) {
    run_export(dir, &["--handedness"], "a test model with handedness");
}

/// [`export_test_model`] (variable, box,rot,scale) with a broken ParamNet for the fault tests:
/// `fault` "nan" returns NaN, "batch" fails at batch > 1, both only on crops with a hand in
/// them, so the service's warm-up passes and the fault shows at run time.
pub fn export_faulty_test_model(dir: &Path, fault: &str) {
    run_export(dir, &["--fault", fault], &format!("a {fault} fault model"));
}

/// `python -m kinehand_training.export_test_model --out DIR ARGS…`, which must succeed.
fn run_export(dir: &Path, args: &[&str], what: &str) {
    let status = Command::new(python())
        .args(["-m", "kinehand_training.export_test_model", "--out"])
        .arg(dir)
        .args(args)
        .current_dir(workspace_root().join("training"))
        .status()
        .expect("run the project's python (scripts/env.sh makes .venv)");
    assert!(status.success(), "export of {what} failed");
}

/// [`Proc`](process::Proc), the child process of the multi-process tests.
pub use kinehand_test_process as process;
