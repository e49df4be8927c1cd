#!/usr/bin/env bash
# The GPU check of issue #35, to run as it is on a machine with a CUDA GPU and vtp's environment (make install):
# vision_prop on data/x4 (make data-x4; DATA=... for another folder) for a fixed number of steps, trained by
# `vtp fit` and by the plain torch loop in turns (benchmarks/bench_train.py --accelerator gpu), with the
# samples/s of each, their ratio, and the time one epoch of data/x4's 160k training samples takes. Then the same
# with bf16 autocast and with torch.compile. Results: docs/results/benchmarks.md, "Training on a GPU".
#
#   bash benchmarks/gpu_check.sh                     # DATA=data/x4 STEPS=400 BATCH=256 EPOCHS=3
set -euo pipefail
cd "$(dirname "$0")/.."
DATA=${DATA:-data/x4}
STEPS=${STEPS:-400}          # training batches per epoch, each epoch followed by a pass of the plain loop
BATCH=${BATCH:-256}
EPOCHS=${EPOCHS:-3}
PY=${PY:-.venv/bin/python}
test -f "$DATA/dataset.json" || { echo "gpu_check: $DATA has no dataset.json: run make data-x4 (or set DATA)" >&2; exit 2; }
"$PY" -c 'import torch, sys; sys.exit(0 if torch.cuda.is_available() else "gpu_check: torch sees no CUDA device")'
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader || true
"$PY" -c 'import torch; print("torch", torch.__version__, "cuda", torch.version.cuda)'
PYTHONUNBUFFERED=1 "$PY" benchmarks/bench_train.py --data "$DATA" --configs vision_prop --accelerator gpu \
  --batches "$STEPS" --epochs "$EPOCHS" --threads 4 --variant plain bf16 compile \
  --set "data.init_args.batch_size=$BATCH" --epoch_samples 160000
