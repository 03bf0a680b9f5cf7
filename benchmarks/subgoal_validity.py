"""
Check that a trained DiffSubgoal model proposes reachable subgoals in a maze: the fraction of subgoals that fall in
free cells (not walls), and how far ahead of the state they are, over states of a dataset and random env goals.
The numbers, the SHA-256 of the model and dataset files and the provenance go to ``--output`` (default
``benchmarks/results/subgoal_validity_<env>.json``).

    python benchmarks/subgoal_validity.py --model diffsubgoal_quickstart/diffsubgoal_model.zip \
        --dataset diffsubgoal_quickstart/PointMaze_UMaze-v3_dataset.npz --env PointMaze_UMaze-v3
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys

import numpy as np
import torch as th
from provenance import add_provenance_argument, provenance, write_json

from sb3_diffsubgoal import DiffSubgoal
from sb3_diffsubgoal.common.wrappers import make_goal_env
from sb3_diffsubgoal.datasets import load_dataset


def sha256(path: str) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--model", required=True)
    parser.add_argument("--dataset", required=True)
    parser.add_argument("--env", required=True)
    parser.add_argument("--n", type=int, default=500)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--output", default=None, help="result file (default: benchmarks/results/subgoal_validity_<env>.json)")
    add_provenance_argument(parser)
    args = parser.parse_args()
    th.set_num_threads(1)
    run_provenance = provenance(sys.orig_argv, other_load=args.other_load)
    env = make_goal_env(args.env, continuing_task=False)
    model = DiffSubgoal.load(args.model)
    dataset = load_dataset(args.dataset, env=env)
    rng = np.random.default_rng(args.seed)
    rows = rng.integers(0, dataset.n_states, size=args.n)
    goals = np.array([env.reset(seed=int(seed))[0]["desired_goal"] for seed in rng.integers(0, 2**31, size=args.n)])
    observation = {
        "observation": dataset.observation[rows],
        "achieved_goal": dataset.achieved_goal[rows],
        "desired_goal": goals.astype(np.float32),
    }
    subgoals = model.predict_subgoal(observation)
    maze = env.unwrapped.maze
    in_free_cell = [maze.maze_map[i][j] == 0 for i, j in (maze.cell_xy_to_rowcol(xy) for xy in subgoals)]
    ahead = np.linalg.norm(subgoals - dataset.achieved_goal[rows], axis=1)
    to_goal = np.linalg.norm(goals - dataset.achieved_goal[rows], axis=1)
    result = {
        "env": args.env,
        "n": args.n,
        "subgoals_in_free_cells": float(np.mean(in_free_cell)),
        "median_distance_state_to_subgoal": float(np.median(ahead)),
        "median_distance_state_to_goal": float(np.median(to_goal)),
        "args": vars(args),
        "model_sha256": sha256(args.model),
        "dataset_sha256": sha256(args.dataset),
        "provenance": run_provenance,
    }
    print(json.dumps(result, indent=1))
    write_json(args.output or f"benchmarks/results/subgoal_validity_{args.env}.json", result)


if __name__ == "__main__":
    main()
