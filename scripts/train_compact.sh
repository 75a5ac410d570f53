#!/usr/bin/env bash
# Reproduce the compact agent's shipped modular checkpoints compact-v2 and compact-nolang
# (--method compact-nolang) in src/agrivln/agents/checkpoints/. Needs agrivln[train].
#   bash scripts/train_compact.sh            # render + label frames, train, copy into the package
#   BENCH=1 bash scripts/train_compact.sh    # then the grounding benchmark (benchmarks/grounding.py)
# What it does (agrivln.train._percept, docs/compact-training.md): renders LAYOUTS layouts of
# each TRAIN_SEED (two goals each) at POSES camera poses a layout, labels every frame from the
# world's geometry (which landmark each strip of the frame shows, its kind, colour and
# distance; the free FORWARD steps along five headings), fits the image part for EPOCHS
# epochs (the best on VAL_SEED's frames kept), then the words part twice: on the
# instructions (compact-v2) and on blank text (compact-nolang, the language-free ablation).
# No seed is a held-out seed of the grounding benchmark (303, 9292; refused), the blind
# timer's 404 or the demo's 0. Deterministic for its arguments: one thread throughout.
# The controller's thresholds are ControllerSettings' defaults (agrivln.agents._modular),
# chosen by closed loop on VAL_SEED only.
set -euo pipefail
cd "$(dirname "$0")/.."
export MUJOCO_GL=${MUJOCO_GL:-egl}
DATA=${DATA:-/tmp/compact-data}
RUN=${RUN:-/tmp/compact-run}
TRAIN_SEEDS=${TRAIN_SEEDS:-111,121,131,141}
VAL_SEED=${VAL_SEED:-112}
LAYOUTS=${LAYOUTS:-40}
POSES=${POSES:-50}
VAL_LAYOUTS=${VAL_LAYOUTS:-10}
EPOCHS=${EPOCHS:-40}
TEXT_EPOCHS=${TEXT_EPOCHS:-40}

python3 -m agrivln.train._percept --out "$RUN" --data "$DATA" --train-seeds "$TRAIN_SEEDS" \
  --val-seed "$VAL_SEED" --layouts "$LAYOUTS" --poses "$POSES" --val-layouts "$VAL_LAYOUTS" \
  --epochs "$EPOCHS" --text-epochs "$TEXT_EPOCHS" --seed 0 | tee "$RUN.log"

for name in compact-v2 compact-nolang; do
  cp "$RUN/$name.onnx" "src/agrivln/agents/checkpoints/$name.onnx"
  cp "$RUN/$name.json" "src/agrivln/agents/checkpoints/$name.json"
done

if [ "${BENCH:-0}" = 1 ]; then
  python3 benchmarks/grounding.py --out "${BENCH_OUT:-/tmp/grounding-bench}" \
    --checkpoint compact-v2=src/agrivln/agents/checkpoints/compact-v2.onnx --method compact-nolang
fi
