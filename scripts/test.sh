#!/usr/bin/env bash
# Every test: formatting, lints, the Rust workspace, the Python side. Sets up what is missing.
set -euo pipefail
source "$(dirname "$0")/env.sh"
cd "$KINEHAND_ROOT"
cargo fmt --all --check
cargo clippy --workspace --all-targets --locked -- -D warnings
cargo test --workspace --locked
ruff check training
ruff format --check training
(cd training && python -m pytest -q)
