#!/usr/bin/env bash
# The main job: the live service demo. `kinehand demo` starts the service (this same binary,
# run as kinehand-service) on models/default, sends it 10 s of smooth synthetic hand motion
# with ground truth, watches the results, and prints a summary (rate, latency percentiles,
# statuses, error against the ground truth) with PNG snapshots in target/demo.
# Options go to `kinehand demo` (e.g. --seconds 20 --rate 500); see `kinehand demo --help`.
set -euo pipefail
source "$(dirname "$0")/env.sh"
cd "$KINEHAND_ROOT"
cargo run --release --locked -q -p kinehand -- demo "$@"
