#!/usr/bin/env bash
# Every evaluation set of docs/TRAINING.md ("The evaluation sets"), made when missing, and
# `kinehand eval` of each model on each set on its own: one Markdown row per model.
#
#   scripts/eval_sets.sh [MODEL_DIR ...]      # default: models/default
#
# Sets (none is a training set of any shipped model):
#   test        the round-1 test set: seed 1 (frame seed 1) and seed 2, 4000 frames
#   validation  five unseen adults (seed 4, frame seed 2), palm or back to the camera
#   wide        ten unseen hands of every size (seed 4, frame seed 2, population all), views
#               tilted up to 75°: side-on hands and fingers toward the camera
#   sizes       the study's 24 unseen subjects spread from a 3-year-old's hand to a large
#               adult's (seed 12, frame seed 1, children-to-adults)
#   nyu-poses   the 8252 NYU test poses and fitted shapes, synthetic appearance
#               (scripts/nyu_poses.sh)
# Reports land in target/eval/sets/MODEL/SET.
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/env.sh
cargo build --release --locked -p kinehand
bin=target/release/kinehand
data=target/data
synth() { # NAME [data synth options]
    local name=$1
    shift
    if [ ! -f "$data/$name/synth.json" ]; then
        rm -rf "${data:?}/$name"
        "$bin" data synth "$@" --background --out "$data/$name"
    fi
}
synth test_seen --seed 1 --subjects 5 --frames-per-subject 400 --frame-seed 1 --poses shared
synth test_unseen --seed 2 --subjects 5 --frames-per-subject 400 --frame-seed 1 --poses shared
synth validation --seed 4 --subjects 5 --frames-per-subject 400 --frame-seed 2
synth validation-wide --seed 4 --subjects 10 --frames-per-subject 200 --frame-seed 2 \
    --population all --max-tilt-deg 75
synth study-test-unseen --seed 12 --subjects 24 --frames-per-subject 150 --frame-seed 1 \
    --population children-to-adults --spread
if [ ! -f "$data/nyu-poses/synth.json" ]; then
    scripts/nyu_poses.sh
fi
mean() { # MODEL NAME DATA...
    local model=$1 name=$2
    shift 2
    local args=()
    for d in "$@"; do
        args+=(--data "$data/$d")
    done
    local out
    out=target/eval/sets/$(basename "$model")/$name
    "$bin" eval --model "$model" "${args[@]}" --out "$out" >"$out.log" 2>&1 ||
        { cat "$out.log" >&2; return 1; }
    grep '^mean error' "$out.log" | awk '{print $3}'
}
echo "| model | test (4000) | validation | wide | sizes | nyu-poses |"
echo "|---|---|---|---|---|---|"
for m in "${@:-models/default}"; do
    mkdir -p "target/eval/sets/$(basename "$m")"
    echo "| $m | $(mean "$m" test test_seen test_unseen) | $(mean "$m" validation validation) |" \
        "$(mean "$m" wide validation-wide) | $(mean "$m" sizes study-test-unseen) |" \
        "$(mean "$m" nyu-poses nyu-poses) |"
done
