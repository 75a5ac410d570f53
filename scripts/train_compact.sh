#!/usr/bin/env bash
# Reproduce the compact agent's shipped checkpoint (src/agrivln/agents/checkpoints/compact-v1.*)
# and its measurements. Needs agrivln[train]. DATA and RUN default to folders under /tmp.
#   bash scripts/train_compact.sh            # data, training, copy into the package
#   BENCH=1 bash scripts/train_compact.sh    # also the held-out benchmark (benchmarks/compact.py)
# Seeds: 101 train, 102 validation, 303 held-out test; the demo uses seed 0. None overlap.
set -euo pipefail
cd "$(dirname "$0")/.."
export MUJOCO_GL=${MUJOCO_GL:-egl}
DATA=${DATA:-/tmp/compact-data}
RUN=${RUN:-/tmp/compact-run}
EPOCHS=${EPOCHS:-15}

agrivln world generate --out "$DATA/train" --episodes 360 --seed 101 --size 256x144 --workers 1 --no-progress
agrivln world generate --out "$DATA/val" --episodes 60 --seed 102 --size 256x144 --workers 1 --no-progress
agrivln train --dataset "$DATA/train" --val "$DATA/val" --out "$RUN" --epochs "$EPOCHS" --seed 0 --threads 1
cp "$RUN/policy.onnx" src/agrivln/agents/checkpoints/compact-v1.onnx
cp "$RUN/policy.json" src/agrivln/agents/checkpoints/compact-v1.json

if [ "${BENCH:-0}" = 1 ]; then
  agrivln world generate --out "$DATA/test" --episodes 60 --seed 303 --size 640x360 --workers 1 --no-progress
  python3 benchmarks/compact.py --test "$DATA/test" --out "${BENCH_OUT:-/tmp/compact-bench}"
fi
