#!/usr/bin/env bash
# The default model (models/default/), from nothing: synthetic data, stage-wise training,
# evaluation, and the files copied beside each other. Every step resumes or is skipped when
# its output exists, so an interrupted run goes on where it stopped.
#
#   scripts/train_default.sh            # about 75 min on the 2-core dev machine
#
# Two runs:
# 1. target/models/default-cascade: Box/Rot/ScaleNet and a first ParamNet on five subjects
#    (seed 1, frame seed 0, 8000 frames each, with background).
# 2. target/models/default-100: a ParamNet on 100 more subjects (seed 3, 400 frames each, with
#    background) on run 1's Box/Rot/ScaleNet; more subjects pay off on unseen hands
#    (docs/VARIANTS.md, "Generalization to unseen hands").
# 3. target/models/default-int8: run 2's cascade with its hidden fully connected layers in int8
#    (activation scales calibrated on 1000 frames of run 2's training subjects), the export
#    shipped (docs/TRAINING.md, "The int8 export").
# 4. The handedness classifier beside it (training/kinehand_training/handedness.py): right
#    hands and their mirror images of 100 subjects of every size (seed 13, wide views), 8000
#    steps (about 25 min of one core).
# Test: seed 1's five subjects with frame seed 1 (400 each) and five unseen subjects (seed 2,
# frame seed 1, 400 each); seed 1's subjects are unseen by run 2's ParamNet.
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/env.sh
cargo build --release --locked -p kinehand
bin=target/release/kinehand
data=target/data
synth() { # NAME SEED FRAME_SEED SUBJECTS FRAMES POSES
    if [ ! -f "$data/$1/synth.json" ]; then
        rm -rf "${data:?}/$1"
        "$bin" data synth --seed "$2" --subjects "$4" --frames-per-subject "$5" \
            --frame-seed "$3" --poses "$6" --background --out "$data/$1"
    fi
}
# (round 1's sets keep their shared poses, so the test set stays the same 4000 frames)
synth train 1 0 5 8000 shared
synth train-100 3 0 100 400 distinct
synth test_seen 1 1 5 400 shared
synth test_unseen 2 1 5 400 shared
synth calib 3 0 100 10 distinct
if [ ! -f "$data/train-all-wide/synth.json" ]; then
    rm -rf "${data:?}/train-all-wide"
    "$bin" data synth --seed 13 --subjects 100 --frames-per-subject 400 --frame-seed 0 \
        --poses distinct --background --population all --max-tilt-deg 75 \
        --out "$data/train-all-wide"
fi
STEPS=${STEPS:-box=4000,rot=6000,scale=3000,param=16000}
PARAM_STEPS=${PARAM_STEPS:-16000}
pcnn=(--net pcnn --param-pcnn "1|8k3/2,16/2,32/2|512")
scripts/train_cascade.sh default-cascade --kind variable --stages box,rot,scale \
    --steps "$STEPS" "${pcnn[@]}" --aux-net pcnn --aux-pcnn "1|8k3/2,16/2|128"
scripts/train_cascade.sh default-100 --data ../target/data/train-100 --kind variable \
    --stages box,rot,scale --from ../target/models/default-cascade \
    --steps "param=$PARAM_STEPS" "${pcnn[@]}"
(cd training && python -m kinehand_training.quantize ../target/models/default-100 \
    --calib ../target/data/calib --out ../target/models/default-int8)
run=target/models/default-int8
if [ ! -f "$run/handedness.pt" ]; then
    (cd training && python -m kinehand_training.handedness --data ../target/data/train-all-wide \
        --model "../$run" --steps 8000 --lr 2e-3 --threads 1 \
        --eval ../target/data/test_seen ../target/data/test_unseen)
fi
"$bin" eval --model "$run" --data "$data/test_seen" --data "$data/test_unseen" --out "$run/eval"
mkdir -p models/default
cp "$run/cascade.pt" "$run/manifest.json" "$run/log.jsonl" "$run/handedness.pt" \
    "$run/handedness.json" models/default/
rm -rf models/default/eval && cp -r "$run/eval" models/default/eval
echo "models/default: $(du -sh models/default | cut -f1)"
