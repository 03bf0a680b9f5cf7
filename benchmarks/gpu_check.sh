#!/usr/bin/env bash
# Issue 9's GPU check, at most ~8 minutes on one GPU: paper-size offline pretraining updates/s (V 3x512, batch 1024)
# and online steps/s of DiffSubgoal and SB3 SAC+HER (3x512 networks, batch 1024, as the paper's SAC), both in fp32
# and with TF32 matmuls (torch.set_float32_matmul_precision("high")). Results: benchmarks/results/gpu_*.json, with
# the card's name in their provenance (torch.cuda.get_device_name). DEVICE=cpu STEPS=30 UPDATES=3 smoke-tests it.
#   bash benchmarks/gpu_check.sh
set -euo pipefail
cd "$(dirname "$0")/.."
DEVICE=${DEVICE:-cuda}
STEPS=${STEPS:-300}
UPDATES=${UPDATES:-50}
OUT=${OUT:-benchmarks/results}
export OMP_NUM_THREADS=1
python -c "import torch; print('device:', torch.cuda.get_device_name() if torch.cuda.is_available() else 'no CUDA device')"
python benchmarks/pretrain_timing.py --device "$DEVICE" --sizes paper --updates "$UPDATES" --repeats 2 \
  --matmul-precision high --output "$OUT/gpu_pretrain_timing.json"
for precision in highest high; do
  python benchmarks/timing.py --device "$DEVICE" --net-width 512 --net-depth 3 --batch-size 1024 --steps "$STEPS" \
    --repeats 2 --matmul-precision "$precision" --output "$OUT/gpu_timing_${precision}.json"
done
