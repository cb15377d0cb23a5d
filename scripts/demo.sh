#!/usr/bin/env bash
# The main job. For now the hand-model demo: random hands through FKINE and back through IK.
set -euo pipefail
source "$(dirname "$0")/env.sh"
cd "$KINEHAND_ROOT"
cargo run --release --locked -q -p kinehand -- demo "$@"
