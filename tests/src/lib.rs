//! Helpers shared by the cross-component tests in `tests/`.

use std::path::PathBuf;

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
