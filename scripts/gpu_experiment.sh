#!/usr/bin/env bash
# Paper scale on a CUDA GPU, in about 12 minutes of wall time: train the `paper` preset
# (128×128 frames, LSTM and embedding 2048) on live episodes for a fixed number of updates,
# evaluate every camera policy on the test split, and time the renderer on the GPU's own
# Vulkan / EGL driver. Writes $OUT (default results/gpu): the evaluation's outputs (eval/),
# train_summary.json, render_bench.txt and environment.txt.
#
#   scripts/gpu_experiment.sh                       # on a machine with a GPU and the .venv
#   UPDATES=2 EPISODES=16 DEVICE=cpu RESOLUTION=32 NUM_ENVS=4 BENCH=0 scripts/gpu_experiment.sh   # CPU check
#
# DESIGN=ours (default) trains the paper's sizes with this project's enumerate and Q heads:
# every head and on/off choice of the `small` preset and its reward streams, read from it
# (train.design_flags; the direction head with 5-frame sweep twins), and peek targets.
# DESIGN=paper trains the paper's own design (LSTM decoder with Hungarian matching,
# Monte-Carlo Q targets). The budget is a number of updates, with
# MAX_MINUTES as a safety cap that ends training (with a checkpoint) if the GPU is slower.
set -euo pipefail
cd "$(dirname "$0")/.."

PY=${PY:-.venv/bin/python}
OUT=${OUT:-results/gpu}
DEVICE=${DEVICE:-cuda}
DESIGN=${DESIGN:-ours}
UPDATES=${UPDATES:-1500}
MAX_MINUTES=${MAX_MINUTES:-8}
NUM_ENVS=${NUM_ENVS:-32}
RESOLUTION=${RESOLUTION:-128}
EPISODES=${EPISODES:-512}
SETUP=${SETUP:-occluder}
BENCH=${BENCH:-1}
RUN=gpu__${DESIGN}__${SETUP}
mkdir -p "$OUT"
export PYTHONUNBUFFERED=1

{
  date -u
  nvidia-smi --query-gpu=name,driver_version,memory.total --format=csv 2>/dev/null || echo "no nvidia-smi"
  "$PY" -c 'import torch, circumspect as cs; print("torch", torch.__version__, "cuda", torch.cuda.is_available()); print(cs.Renderer().adapter_info)'
} | tee "$OUT/environment.txt"

case "$DESIGN" in
  ours) preset_design=small; q_target=peek ;;
  paper) preset_design=paper; q_target=mc ;;
  *) echo "DESIGN must be ours or paper, got $DESIGN" >&2; exit 2 ;;
esac
# every on/off choice of the network, its enumerate head and reward streams, as that preset sets them
flags=$("$PY" -c "from circumspect_train.train import design_flags; print(*design_flags('$preset_design'))")
read -ra design <<< "$flags"
design+=(--q-target "$q_target")

"$PY" -m circumspect_train.train --preset paper --setup "$SETUP" --resolution "$RESOLUTION" \
  --num-envs "$NUM_ENVS" --updates "$UPDATES" --max-minutes "$MAX_MINUTES" --device "$DEVICE" \
  --eps-decay "$("$PY" -c "print(0.1 ** (1 / $UPDATES))")" --checkpoint-every 250 \
  --runs-dir "$OUT/runs" --run-name "$RUN" --no-progress "${design[@]}"
cp "$OUT/runs/$RUN/train_summary.json" "$OUT/train_summary.json"

"$PY" -m circumspect_train.evaluate --checkpoint "$OUT/runs/$RUN/checkpoint.pt" --out "$OUT/eval" \
  --episodes "$EPISODES" --device "$DEVICE" --no-progress | tee "$OUT/eval_table.txt"

if [ "$BENCH" = 1 ]; then
  cargo bench --bench render 2>&1 | tee "$OUT/render_bench.txt"
fi
echo "done: $OUT"
