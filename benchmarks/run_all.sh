#!/usr/bin/env bash
# Regenerate every number of benchmark.md: DiffSubgoal and SB3 SAC+HER side by side (same env, nets 256x256,
# batch 256, learning_starts 1000, seeds, budgets), two runs at a time (one per core), then the tables and plots.
#   bash benchmarks/run_all.sh            (about 80 min on a 2-core CPU)
set -euo pipefail
cd "$(dirname "$0")/.."
RESULTS=${RESULTS:-benchmarks/results}
mkdir -p "$RESULTS"
export OMP_NUM_THREADS=1
{
  for seed in 0 1; do
    echo "--algo diffsubgoal --env PointMaze_Medium-v3 --steps 50000 --eval-freq 10000 --seed $seed"
  done
  for seed in 0 1; do
    echo "--algo diffsubgoal --env PointMaze_UMaze-v3 --steps 30000 --eval-freq 5000 --seed $seed"
    echo "--algo sac_her --env PointMaze_UMaze-v3 --steps 30000 --eval-freq 5000 --seed $seed"
    echo "--algo sac_her --env PointMaze_Medium-v3 --steps 50000 --eval-freq 10000 --seed $seed"
  done
} | xargs -P 2 -I {} sh -c "python benchmarks/pointmaze.py {} --out-dir $RESULTS >> $RESULTS/log.txt 2>&1"
python benchmarks/report.py --results "$RESULTS" --out benchmarks/figures > benchmarks/tables.md
cat benchmarks/tables.md
