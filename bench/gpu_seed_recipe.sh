#!/usr/bin/env bash
# The paper's recipe at the seed's scale on one GPU: render the seed-size dataset on the CPUs with the
# reference renderer, train ResNet-50 on 512 px pairs, batch 12, Adam 1e-3, theta target, for as many
# epochs as fit in ~12 minutes (--time-limit), then evaluate on the test split.  Prints the machine.
#
#   bash bench/gpu_seed_recipe.sh [OUT] [PRESET]      # OUT default bench_out/gpu_seed, PRESET default
#
# Not run yet: no device machine was lent to the session that wrote it (issue 14).
set -euo pipefail
OUT=${1:-bench_out/gpu_seed}
PRESET=${2:-default}
MINUTES=${MINUTES:-12}
WORKERS=${WORKERS:-$(nproc)}
mkdir -p "$OUT"
{
  echo "command: bash bench/gpu_seed_recipe.sh $OUT $PRESET (MINUTES=$MINUTES WORKERS=$WORKERS)"
  echo "machine: $(uname -srm), $(nproc) CPUs, $(python -c 'import platform; print("Python", platform.python_version())')"
  nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader || echo "no nvidia-smi"
  python -c 'import torch; print("torch", torch.__version__, "cuda", torch.version.cuda, torch.cuda.get_device_name(0) if torch.cuda.is_available() else "NO CUDA")'
} | tee "$OUT/machine.txt"
t0=$(date +%s)
# 10,000 pairs as the seed (7,000 train / 1,500 val / 1,500 test by the index hash), 512 px, reference engine
python -m starnav gen --preset "$PRESET" --resolution 512 --n 10000 --workers "$WORKERS" --out "$OUT/data" --quiet
echo "rendered in $(( $(date +%s) - t0 )) s" | tee -a "$OUT/machine.txt"
python -m starnav data check "$OUT/data" --expect 10000
# the paper's recipe, unchanged: resnet50 stem, theta target, batch 12, Adam 1e-3, no schedule
python -m trainer "$OUT/data" --out "$OUT/paper" --arch resnet50 --target theta --batch-size 12 --lr 1e-3 \
  --epochs 50 --time-limit "$MINUTES" --device cuda --workers 8 --no-progress | tee "$OUT/paper_train.log"
python -m starnav eval "$OUT/paper" "$OUT/data" --split test --device cuda | tee "$OUT/paper_eval.txt"
python -m starnav observe --preset "$PRESET" --resolution 512 --poses 50 --json "$OUT/observe.json" | tail -3
echo "total $(( $(date +%s) - t0 )) s" | tee -a "$OUT/machine.txt"
