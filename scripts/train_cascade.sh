#!/usr/bin/env bash
# Train and export one cascade variant on the synthetic training set (evaluate it with
# `kinehand eval`).
#   scripts/train_cascade.sh NAME --kind K --stages S [--from RUN] [more train.py options]
# Runs land in target/models/NAME (checkpoint, log, export); rerunning resumes.
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/env.sh
name=$1; shift
out=target/models/$name
mkdir -p "$out"
cd training
python -m kinehand_training.train --data ../target/data/train --out "../$out" \
    --lr 1e-3 --lr-decay cosine --threads 1 "$@"
