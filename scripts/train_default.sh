#!/usr/bin/env bash
# The default model (models/default/), from nothing: every network trained on fresh frames from
# the renderer, then the int8 export, the handedness classifier, the evaluation, and the files
# copied beside each other. Every step resumes or is skipped when its output exists.
#
#   scripts/train_default.sh                 # the whole run (hours on one core: docs/TRAINING.md)
#   STOP_AFTER=20000 scripts/train_default.sh  # at most that many steps now, then pack the run
#
# 1. target/models/default-r3: Box/Rot/ScaleNet and the ParamNet, one run on the stream
#    (`--data stream:`: every frame a hand of its own, each seen twice; backgrounds, hands of
#    every size, the wide pose prior) at batch 128: box 8000, rot 12 000, scale 6000 and
#    param 80 000 steps (10.2M ParamNet samples, 20x round 2's). A run that stops (STOP_AFTER,
#    or a lost machine) is packed into training/runs/default-r3 (at most 20 MB,
#    `kinehand_training.runs`), which a later call on any machine resumes from.
# 2. target/models/default-int8: its cascade with the hidden fully connected layers in int8
#    (activation scales calibrated on 1000 frames of the training distribution).
# 3. The handedness classifier beside it (right hands and their mirror images of 100
#    subjects of every size, wide views; 8000 steps).
# Test: the round-1 sets (seed 1 and seed 2, frame seed 1), ten fresh subjects (seed 1613),
# none a training hand (the stream's ids start at 100 000 000).
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/env.sh
cargo build --release --locked -p kinehand -p kinehand-train-kernels
bin=target/release/kinehand
data=target/data
name=default-r3
run=target/models/$name
carried=training/runs/$name
synth() { # NAME [data synth options]
    local n=$1
    shift
    if [ ! -f "$data/$n/synth.json" ]; then
        rm -rf "${data:?}/$n"
        "$bin" data synth "$@" --out "$data/$n"
    fi
}
synth test_seen --seed 1 --subjects 5 --frames-per-subject 400 --frame-seed 1 --poses shared --background
synth test_unseen --seed 2 --subjects 5 --frames-per-subject 400 --frame-seed 1 --poses shared --background
synth fresh1613 --seed 1613 --subjects 10 --frames-per-subject 200
synth calib --seed 3 --subjects 100 --frames-per-subject 10 --frame-seed 0 --poses distinct --background \
    --population all --prior wide
synth train-all-wide --seed 13 --subjects 100 --frames-per-subject 400 --frame-seed 0 --poses distinct \
    --background --population all --max-tilt-deg 75
if [ -f "$carried/checkpoint.pt" ]; then
    (cd training && python -m kinehand_training.runs unpack "../$carried" "../$run")
fi
STEPS=${STEPS:-box=8000,rot=12000,scale=6000,param=80000}
stop=()
if [ -n "${STOP_AFTER:-}" ]; then
    stop=(--stop-after "$STOP_AFTER")
fi
(cd training && python -m kinehand_training.train \
    --data "stream:--background --population all --prior wide" --out "../$run" \
    --kind variable --stages box,rot,scale --steps "$STEPS" \
    --net pcnn --param-pcnn "1|16k3/2,32/2,64/2|512" --aux-net pcnn --aux-pcnn "1|8k3/2,16/2|128" \
    --batch 128 --lr 4e-3 --lr-warmup 200 --lr-decay cosine --threads 1 --stream-threads 1 \
    "${stop[@]}")
if [ ! -f "$run/cascade.pt" ]; then
    (cd training && python -m kinehand_training.runs pack "../$run" "../$carried")
    echo "stopped: $carried holds the run; commit it and call this script again to go on"
    exit 0
fi
int8=target/models/default-int8
(cd training && python -m kinehand_training.quantize "../$run" --calib ../target/data/calib --out "../$int8")
if [ ! -f "$int8/handedness.pt" ]; then
    (cd training && python -m kinehand_training.handedness --data ../target/data/train-all-wide \
        --model "../$int8" --steps 8000 --lr 2e-3 --threads 1 \
        --eval ../target/data/test_seen ../target/data/test_unseen)
fi
"$bin" eval --model "$int8" --data "$data/test_seen" --data "$data/test_unseen" --out "$int8/eval"
"$bin" eval --model "$int8" --data "$data/fresh1613" --out "$int8/eval/fresh1613"
mkdir -p models/default
cp "$int8/cascade.pt" "$int8/manifest.json" "$run/log.jsonl" "$int8/handedness.pt" \
    "$int8/handedness.json" models/default/
rm -rf models/default/eval && cp -r "$int8/eval" models/default/eval
rm -rf "$carried"
echo "models/default: $(du -sh models/default | cut -f1) (remove and commit $carried's deletion)"
