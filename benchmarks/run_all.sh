#!/usr/bin/env bash
# Rerun the PointMaze training runs of benchmark.md (DiffSubgoal and SB3 SAC+HER: same env, nets 256x256, batch 256,
# learning_starts 1000, seeds 0 and 1 for every (env, algorithm), budgets as committed), two at a time (one per core),
# then redraw the learning curves and regenerate benchmark.md's tables from the result files.
# It does not run SawyerReach, the timing, quickstart, subgoal-validity or RND measurements (see benchmark.md).
# The committed PointMaze results were not made by one invocation of this script (benchmark.md says how).
#   bash benchmarks/run_all.sh            (about 2 hours on a 2-core CPU)
#   BENCHMARK_OTHER_LOAD="..." bash benchmarks/run_all.sh   # recorded in every result file's provenance
set -euo pipefail
cd "$(dirname "$0")/.."
RESULTS=${RESULTS:-benchmarks/results}
mkdir -p "$RESULTS"
export OMP_NUM_THREADS=1
export BENCHMARK_OTHER_LOAD=${BENCHMARK_OTHER_LOAD:-"run_all.sh: two train.py runs at a time on this machine"}
{
  for seed in 0 1; do
    echo "--algo diffsubgoal --env PointMaze_Medium-v3 --steps 50000 --eval-freq 10000 --seed $seed"
  done
  for seed in 0 1; do
    echo "--algo diffsubgoal --env PointMaze_UMaze-v3 --steps 30000 --eval-freq 5000 --seed $seed"
    echo "--algo sac_her --env PointMaze_UMaze-v3 --steps 30000 --eval-freq 5000 --seed $seed"
    echo "--algo sac_her --env PointMaze_Medium-v3 --steps 50000 --eval-freq 10000 --seed $seed"
  done
} | xargs -P 2 -I {} sh -c "python benchmarks/train.py {} --out-dir $RESULTS >> $RESULTS/log.txt 2>&1"
python benchmarks/report.py --results "$RESULTS" --figures benchmarks/figures --write benchmark.md
