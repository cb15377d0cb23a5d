#!/usr/bin/env bash
# Every test: formatting, lints, the Rust workspace, the Python side. Sets up what is missing.
set -euo pipefail
source "$(dirname "$0")/env.sh"
source "$(dirname "$0")/camera_deps.sh"
source "$(dirname "$0")/viewer_deps.sh"
cd "$KINEHAND_ROOT"
# The public hand data the tests read in place (KINEHAND_DATA, scripts/env.sh's default
# ../shared/data): required, so that no test that needs it runs without it.
if [ ! -f "$KINEHAND_DATA/nyu/test_labels_uvd.txt" ]; then
    echo "test.sh: KINEHAND_DATA ($KINEHAND_DATA) has no nyu/test_labels_uvd.txt: point it at the folder of the public hand data" >&2
    exit 1
fi
cargo fmt --all --check
# Built once with the camera features (the tests run through them), and the default build
# of the two crates that have features linted too.
cargo clippy --workspace --all-targets --locked --features "$KINEHAND_CAMERA_FEATURES" -- -D warnings
cargo clippy -p kinehand -p kinehand-camera --all-targets --locked -- -D warnings
# The tests add the live 3D view (the rerun SDK, a large build): built once, in the test
# profile only; its code is linted with `cargo clippy -p kinehand --features rerun` by hand.
cargo test --workspace --locked --features "${KINEHAND_CAMERA_FEATURES:+$KINEHAND_CAMERA_FEATURES,}kinehand/rerun"
ruff check training scripts
ruff format --check training scripts
# The Python tests run the renderer's stream and the trainer's native windows: release builds
# (what training uses), required here so that none of those tests is skipped.
cargo build --release --locked -p kinehand -p kinehand-datagen -p kinehand-train-kernels
(cd training && KINEHAND_REQUIRE_BINARIES=1 python -m pytest -q)
