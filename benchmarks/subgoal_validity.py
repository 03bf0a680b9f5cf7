"""
Check that a trained DiffSubgoal model proposes reachable subgoals in a maze: the fraction of subgoals that fall in
free cells (not walls), how far ahead of the state they are, and whether they lead towards the goal (the maze's BFS
distance in cells from the subgoal's cell to the goal's against the state's), over states of a dataset and random env
goals. The same shares for the dataset's own state k steps later (k = the model's ``subgoal_steps``, the episode's last
state if it ends sooner) tell how much the learned weighting steers the subgoals towards the goal beyond what the data
do: a high level that ignores its goal proposes about those shares.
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
from sb3_diffsubgoal.datasets.generators.maze_planner import MazePlanner


def sha256(path: str) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def load_pretrained(path: str, **kwargs) -> DiffSubgoal:
    """
    ``DiffSubgoal.load`` of a model whose offline phase is complete (not a checkpoint taken within it, whose subgoal
    policy is half-trained and whose low level is untrained).

    :param path: The model zip
    :param kwargs: Passed to ``DiffSubgoal.load``
    :return: The model
    """
    model = DiffSubgoal.load(path, **kwargs)
    if not model.pretrained:
        done, planned = model.pretrain_progress
        raise ValueError(
            f"{path}: its offline phase stopped at {done} of {planned} updates "
            "(a checkpoint taken within it); check a model that finished it"
        )
    return model


# BFS cells from the state's cell to the goal's: the pairs are also split by these ranges (first, last)
CELL_RANGES = ((1, 3), (4, 7), (8, 15), (16, None))
KINDS = ("nearer", "as_near", "farther", "in_walls")


def subgoal_progress(planner: MazePlanner, states: np.ndarray, goals: np.ndarray, subgoals: np.ndarray) -> dict:
    """
    Where the subgoals lead, over the pairs whose state is at least one cell from its goal's cell: the share whose
    subgoal lies in a wall, and the shares in a free cell nearer the goal (fewer BFS cells), as near, or farther than
    the state's (the four add up to 1); with the mean number of cells gained over the subgoals in free cells; and the
    four shares again per range of the state's distance to the goal (``by_cells_to_goal``, keys ``"1-3"``, ..., ``"16+"``).
    """
    outcomes, starts, gained = [], [], []
    for state, goal, subgoal in zip(states, goals, subgoals, strict=True):
        distance = planner.distance_field(planner.cell_of(*goal))
        start, end = distance[planner.cell_of(*state)], distance[planner.cell_of(*subgoal)]
        if not np.isfinite(start) or start < 1:
            continue
        starts.append(start)
        if not np.isfinite(end):
            outcomes.append("in_walls")
            continue
        outcomes.append("nearer" if end < start else "as_near" if end == start else "farther")
        gained.append(start - end)

    def shares(kept: list[str]) -> dict[str, float]:
        return {f"subgoals_{kind}": kept.count(kind) / max(len(kept), 1) for kind in KINDS}

    by_range = {}
    for first, last in CELL_RANGES:
        kept = [kind for kind, start in zip(outcomes, starts, strict=True) if first <= start <= (last or np.inf)]
        by_range[f"{first}-{last}" if last else f"{first}+"] = {"pairs": len(kept), **shares(kept)}
    return {
        "pairs_off_the_goal_cell": len(outcomes),
        **shares(outcomes),
        "mean_cells_gained": float(np.mean(gained)) if gained else float("nan"),
        "by_cells_to_goal": by_range,
    }


def rows_ahead(dataset, rows: np.ndarray, k: int) -> np.ndarray:
    """The row ``k`` states after each of ``rows`` in its episode, or the episode's last row if it ends sooner."""
    episode = np.searchsorted(dataset.episode_starts, rows, side="right") - 1
    last = dataset.episode_starts[episode] + dataset.episode_lengths[episode] - 1
    return np.minimum(rows + k, last)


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
    model = load_pretrained(args.model)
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
    planner = MazePlanner(env.unwrapped.maze)
    in_free_cell = [planner.free[planner.cell_of(*xy)] for xy in subgoals]
    data_ahead = dataset.achieved_goal[rows_ahead(dataset, rows, model.subgoal_steps)]
    ahead = np.linalg.norm(subgoals - dataset.achieved_goal[rows], axis=1)
    to_goal = np.linalg.norm(goals - dataset.achieved_goal[rows], axis=1)
    result = {
        "env": args.env,
        "n": args.n,
        "subgoals_in_free_cells": float(np.mean(in_free_cell)),
        "median_distance_state_to_subgoal": float(np.median(ahead)),
        "median_distance_state_to_goal": float(np.median(to_goal)),
        **subgoal_progress(planner, dataset.achieved_goal[rows], goals, subgoals),
        "data_k_steps_ahead": subgoal_progress(planner, dataset.achieved_goal[rows], goals, data_ahead),
        "args": vars(args),
        "model_sha256": sha256(args.model),
        "dataset_sha256": sha256(args.dataset),
        "provenance": run_provenance,
    }
    print(json.dumps(result, indent=1))
    write_json(args.output or f"benchmarks/results/subgoal_validity_{args.env}.json", result)


if __name__ == "__main__":
    main()
