#!/usr/bin/env bash
# The inference and training benchmarks on a CUDA GPU, at quickstart and paper size.
#   bash benchmarks/gpu.sh            # writes JSON rows to ${OUT:-benchmarks/out}/
# Exits 0 with a message when no CUDA device is visible. PYTHON picks the interpreter.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python}
OUT=${OUT:-benchmarks/out}
if ! "$PY" -c "import torch" 2>/dev/null; then
  echo "gpu.sh: $PY cannot import torch; set PYTHON to the project's interpreter" >&2
  exit 1
fi
if ! "$PY" -c "import sys, torch; sys.exit(0 if torch.cuda.is_available() else 1)"; then
  echo "gpu.sh: no CUDA device visible; run the CPU benchmarks (see benchmarks/README.md)"
  exit 0
fi
mkdir -p "$OUT"
"$PY" -c "import torch; print('device:', torch.cuda.get_device_name(0), '| torch', torch.__version__)"
# Table 5 budgets (M = 2560 / 5120 / 10240), 20 fragments per object, the recipes' sampler steps.
"$PY" benchmarks/bench_inference.py --device cuda --configs quickstart,sare_gen --queries 2560,5120,10240 \
  --objects 4 --parts 20 --reps 3 --json "$OUT/inference_cuda.json"
"$PY" benchmarks/bench_train.py --device cuda --synthetic --parts 20 --steps 20 --json "$OUT/train_cuda_quickstart.json"
# paper size: M = 5120, random ShapeVAE weights; batch 8 per step (the paper's 32 is 4 of these)
"$PY" benchmarks/bench_train.py --device cuda --synthetic --parts 20 --steps 10 --recipe recipes/sare_gen.yaml \
  model.encoder.checkpoint=null train.batch_size=8 --json "$OUT/train_cuda_sare_gen.json"
