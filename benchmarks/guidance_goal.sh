#!/usr/bin/env bash
# Issue 15: DiffSubgoal's exploration guidance on the subgoal the agent pursued (the paper's, guidance_goal=
# "pursued_subgoal") vs on the batch's HER-relabelled goal ("relabelled_goal", the package's earlier variant), same
# seeds, nets 256x256, batch 256, learning_starts 1000, 10k pretraining steps shared by both variants of a seed
# (--pretrained-dir), 50 evaluation episodes every EVAL_FREQ steps. Two runs at a time (one per core). Resumable:
# run it again after a stop and every run continues from its newest checkpoint.
#   STEPS=15000 SEEDS="0 1 2" ENVS="PointMaze_Medium-v3" bash benchmarks/guidance_goal.sh
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${OUT:-benchmarks/results/guidance_goal}
STEPS=${STEPS:-15000}
EVAL_FREQ=${EVAL_FREQ:-5000}
SEEDS=${SEEDS:-"0 1 2"}
ENVS=${ENVS:-"PointMaze_Medium-v3"}
mkdir -p "$OUT"
export OMP_NUM_THREADS=1
export BENCHMARK_OTHER_LOAD=${BENCHMARK_OTHER_LOAD:-"guidance_goal.sh: two train.py runs at a time on this machine"}
{
  for env in $ENVS; do
    for variant in pursued_subgoal relabelled_goal; do
      for seed in $SEEDS; do
        echo "--algo diffsubgoal --env $env --guidance-goal $variant --tag _$variant --seed $seed"
      done
    done
  done
} | xargs -P 2 -I {} sh -c "python benchmarks/train.py {} --steps $STEPS --eval-freq $EVAL_FREQ \
  --out-dir $OUT --pretrained-dir $OUT/pretrained --checkpoint-dir $OUT/checkpoints --resume >> $OUT/log.txt 2>&1"
