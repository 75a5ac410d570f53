#!/usr/bin/env bash
# Reproduce the compact agent's shipped checkpoints compact-v2 and compact-nolang
# (--method compact-nolang) in src/agrivln/agents/checkpoints/. Needs agrivln[train].
# DATA and RUN default to folders under /tmp.
#   bash scripts/train_compact.sh            # world, both trainings (in parallel), copy into the package
#   BENCH=1 bash scripts/train_compact.sh    # then the grounding benchmark (benchmarks/grounding.py)
# Seeds: TRAIN_SEEDS train (one chunk of CHUNK episodes each: a MuJoCo error in one chunk
# costs that chunk, not the whole set), VAL_SEED chooses the epoch; none is a held-out seed of
# the grounding benchmark (benchmarks/grounding.py refuses a checkpoint trained on one), the
# blind timer's 404 or the demo's 0. Deterministic for its seeds: each training runs on one
# thread, and the epochs and closed-loop rounds of one uninterrupted command give the weights
# of a run resumed between them.
# The shipped checkpoints were made with these defaults on 2026-12-21 (world generator 2.0.0
# at commit 8a78906): the 12 epochs of behaviour cloning in one call, the two closed-loop
# rounds (DAgger, 40 episodes and 2 epochs each, labelled by the world's expert of commit
# f1c3342) by the same command resumed with --dagger-rounds 2, which gives the weights of one
# uninterrupted call; docs/compact-checkpoints.md has the curves, the times and the load.
set -euo pipefail
cd "$(dirname "$0")/.."
export MUJOCO_GL=${MUJOCO_GL:-egl}
DATA=${DATA:-/tmp/compact-data}
RUN=${RUN:-/tmp/compact-run}
TRAIN_SEEDS=${TRAIN_SEEDS:-111 121 131 141}
CHUNK=${CHUNK:-100}
VAL_SEED=${VAL_SEED:-112}
VAL_EPISODES=${VAL_EPISODES:-40}
EPOCHS=${EPOCHS:-12}
BATCH=${BATCH:-4}
ROUNDS=${ROUNDS:-2}
DAGGER_EPISODES=${DAGGER_EPISODES:-40}
DAGGER_EPOCHS=${DAGGER_EPOCHS:-2}
WORLD=(--goals-per-layout 2 --size 256x144 --workers 2 --no-progress)

DATASETS=()
for seed in $TRAIN_SEEDS; do
  agrivln world generate --out "$DATA/train-$seed" --episodes "$CHUNK" --seed "$seed" "${WORLD[@]}"
  DATASETS+=(--dataset "$DATA/train-$seed")
done
agrivln world generate --out "$DATA/val" --episodes "$VAL_EPISODES" --seed "$VAL_SEED" "${WORLD[@]}"

TRAIN=("${DATASETS[@]}" --val "$DATA/val" --epochs "$EPOCHS" --batch-episodes "$BATCH"
  --dagger-rounds "$ROUNDS" --dagger-episodes "$DAGGER_EPISODES" --dagger-epochs "$DAGGER_EPOCHS"
  --rename-share 0.25 --seed 0 --threads 1 --no-progress)
mkdir -p "$RUN"
agrivln train "${TRAIN[@]}" --out "$RUN/v2" --name compact-v2 >"$RUN/v2.log" 2>&1 &
v2=$!
agrivln train "${TRAIN[@]}" --out "$RUN/nolang" --name compact-nolang --no-language \
  >"$RUN/nolang.log" 2>&1 &
nolang=$!
wait "$v2" || { tail "$RUN/v2.log"; exit 1; }
wait "$nolang" || { tail "$RUN/nolang.log"; exit 1; }

for name in v2 nolang; do
  cp "$RUN/$name/policy.onnx" "src/agrivln/agents/checkpoints/compact-$name.onnx"
  cp "$RUN/$name/policy.json" "src/agrivln/agents/checkpoints/compact-$name.json"
  cp "$RUN/$name/curve.png" "docs/images/compact-$name-curve.png"
done

if [ "${BENCH:-0}" = 1 ]; then
  python3 benchmarks/grounding.py --out "${BENCH_OUT:-/tmp/grounding-bench}" \
    --checkpoint compact-v2=src/agrivln/agents/checkpoints/compact-v2.onnx --method compact-nolang
fi
