#!/usr/bin/env bash
# Every test: formatting, lints, the Rust workspace, the Python side. Sets up what is missing.
set -euo pipefail
source "$(dirname "$0")/env.sh"
source "$(dirname "$0")/camera_deps.sh"
cd "$KINEHAND_ROOT"
cargo fmt --all --check
# Built once with the camera features (the tests run through them), and the default build
# of the two crates that have features linted too.
cargo clippy --workspace --all-targets --locked --features "$KINEHAND_CAMERA_FEATURES" -- -D warnings
cargo clippy -p kinehand -p kinehand-camera --all-targets --locked -- -D warnings
cargo test --workspace --locked --features "$KINEHAND_CAMERA_FEATURES"
ruff check training
ruff format --check training
(cd training && python -m pytest -q)
