#!/usr/bin/env bash
# The whole cascade at scale on a GPU machine with 16 cores, in under 8 minutes: the frames
# rendered there on 15 threads while the GPU trains (`--data stream:`), the default's networks
# and data, the run exported beside its log.
#
#   scripts/train_device.sh [RUN_DIR]               # BUDGET=full (default) on DEVICE=cuda
#   BUDGET=tiny DEVICE=cpu scripts/train_device.sh  # the same steps, a few of each, on a CPU
#
# The GPU machine has a Python with PyTorch and no Rust, no libtorch of this project's version
# and no network: carry the two binaries built here, neither of which links libtorch
# (`cargo build --release -p kinehand-datagen -p kinehand-train-kernels`; target/release/
# kinehand-datagen and libkinehand_train_kernels.so), and name target/release in the device
# tool's carry list. The run is not evaluated there (`kinehand eval` needs libtorch): with $OUT
# set (the device tool's), the export comes back in it; evaluate it here with
# `kinehand eval --model DIR --data target/data/fresh1613` and the sets of scripts/eval_sets.sh.
#
# Budget (full): batch 512 (lr 8e-3, warm-up 300 steps, cosine), box 2000, rot 3000, scale
# 1500, param 20 000 steps: 1.0M, 1.5M, 0.77M and 10.2M samples, as scripts/train_default.sh's
# 20x budget; each frame seen twice, so 6.8M frames rendered, about 5.5 min at 20 000 frames/s.
set -euo pipefail
cd "$(dirname "$0")/.."
root=$PWD
run=${1:-target/models/device-run}
case $run in /*) ;; *) run=$root/$run ;; esac
device=${DEVICE:-cuda}
py=${PYTHON:-python3}
if [ -f .venv/bin/python ] && [ -z "${PYTHON:-}" ]; then
    py=$root/.venv/bin/python
fi
export KINEHAND_BIN=${KINEHAND_BIN:-$root/target/release/kinehand-datagen}
export KINEHAND_KERNELS=${KINEHAND_KERNELS:-$root/target/release/libkinehand_train_kernels.so}
[ -x "$KINEHAND_BIN" ] || { echo "$KINEHAND_BIN is missing: cargo build --release -p kinehand-datagen" >&2; exit 1; }
cores=$(nproc)
case ${BUDGET:-full} in
full)
    steps=box=2000,rot=3000,scale=1500,param=20000
    opts=(--batch 512 --lr 8e-3 --lr-warmup 300 --stream-block 65536 --stream-threads $((cores > 1 ? cores - 1 : 1)))
    ;;
tiny)
    steps=box=4,rot=4,scale=4,param=8
    opts=(--batch 32 --lr 1e-3 --stream-block 64 --stream-stats 64 --stream-threads 1 --log-every 4)
    ;;
*)
    echo "BUDGET must be full or tiny" >&2
    exit 1
    ;;
esac
start=$(date +%s)
(cd training && PYTHONUNBUFFERED=1 "$py" -m kinehand_training.train \
    --data "stream:--background --population all --prior wide" --out "$run" \
    --device "$device" --kind variable --stages box,rot,scale --steps "$steps" \
    --net pcnn --param-pcnn "1|16k3/2,32/2,64/2|512" --aux-net pcnn --aux-pcnn "1|8k3/2,16/2|128" \
    --lr-decay cosine --threads 1 "${opts[@]}")
echo "trained in $(($(date +%s) - start)) s on $device ($cores cores): $run"
if [ -n "${OUT:-}" ]; then
    cp "$run/cascade.pt" "$run/manifest.json" "$run/log.jsonl" "$OUT/"
fi
