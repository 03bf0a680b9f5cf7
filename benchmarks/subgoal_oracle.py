"""
Which level of a trained DiffSubgoal limits it in a maze? Its low-level policy is evaluated on the same episodes with
other high levels in place of the learned one: the env goal itself (no subgoals), and an oracle that proposes the
centre of the cell ``n`` cells ahead on the shortest path to the goal (the maze's BFS, as the data generators plan).
If the oracle lifts success far above the learned subgoals, the high level is what holds the agent back; if not, the
low level is. Also measured: how well V ranks state-goal pairs by their maze distance (Spearman correlation of
``V(s, g)`` with minus the BFS cell distance, over dataset states and random goals, and over the near pairs).

    python benchmarks/subgoal_oracle.py --model <checkpoints>/PointMaze_Large-v3_diffsubgoal_seed1/model.zip \
        --dataset <results>/datasets/PointMaze_Large-v3_200000_seed1001.npz --env PointMaze_Large-v3 --seed 1
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable

import numpy as np
import torch as th
from provenance import add_provenance_argument, provenance, write_json
from scipy.stats import spearmanr
from subgoal_validity import load_pretrained, sha256
from train import goal_cell_kwargs

from sb3_diffsubgoal import DiffSubgoal
from sb3_diffsubgoal.common.wrappers import make_goal_env
from sb3_diffsubgoal.datasets import load_dataset
from sb3_diffsubgoal.datasets.generators.maze_planner import MazePlanner
from sb3_diffsubgoal.diffsubgoal.subgoal_tracking import advance_subgoals, as_goal_batch, with_subgoals

Propose = Callable[[dict[str, np.ndarray], bool], np.ndarray]


def oracle_subgoals(planner: MazePlanner, cells_ahead: int) -> Propose:
    """Proposes the centre of the cell ``cells_ahead`` cells along the BFS path to the goal (the goal once closer)."""

    def propose(observation: dict[str, np.ndarray], _deterministic: bool) -> np.ndarray:
        subgoals = []
        for position, goal in zip(observation["achieved_goal"], observation["desired_goal"], strict=True):
            goal_cell, point = planner.cell_of(*goal), position
            for _ in range(cells_ahead):
                point = planner.waypoint(point, goal, goal_cell)  # the next cell's centre, or the goal in its cell
                if planner.cell_of(*point) == goal_cell:
                    point = goal
                    break
            subgoals.append(point)
        return np.asarray(subgoals, dtype=np.float32)

    return propose


def run_episodes(model: DiffSubgoal, env, propose: Propose, n_episodes: int, seed: int, planner: MazePlanner) -> dict:
    """
    Deterministic episodes of the model's low level with ``propose`` as the high level. The episodes are those of
    ``benchmarks/train.py``'s evaluations (one reset with ``seed``, then unseeded resets as ``evaluate_policy`` does),
    so the learned high level reproduces the success of the model's last evaluation.

    :return: The success rate, and the mean steps per cell of the successful episodes that started at least one cell
        from their goal (episode length over the BFS cell distance at the start)
    """
    goal_shape = env.observation_space["desired_goal"].shape
    successes, steps_per_cell = [], []
    env.reset(seed=seed)
    for _ in range(n_episodes):
        observation, _ = env.reset()
        goal_cell = planner.cell_of(*observation["desired_goal"])
        cells = planner.distance_field(goal_cell)[planner.cell_of(*observation["achieved_goal"])]
        state, done, info, length = None, False, {}, 0
        while not done:
            batch, _ = as_goal_batch(observation, goal_shape)
            state = advance_subgoals(batch, state, np.array([state is None]), model.subgoal_interval, propose, True)
            action, _ = model.policy.predict(with_subgoals(batch, state[0]), deterministic=True)
            observation, _, terminated, truncated, info = env.step(action[0])
            done, length = terminated or truncated, length + 1
        successes.append(bool(info["is_success"]))
        if successes[-1] and cells >= 1:
            steps_per_cell.append(length / cells)
    return {"success_rate": float(np.mean(successes)), "steps_per_cell": float(np.mean(steps_per_cell or [np.nan]))}


def value_ranking(model: DiffSubgoal, dataset, planner: MazePlanner, env, n: int, seed: int, near: int) -> dict:
    """
    How V(s, g) ranks state-goal pairs by their BFS cell distance: Spearman correlation with minus the distance over
    dataset states and random env goals, the same over pairs at most ``near`` cells apart (the range subgoals are
    chosen in; far pairs all sit on the plateau V reaches), and the mean V per distance.
    """
    rng = np.random.default_rng(seed)
    rows = rng.integers(0, dataset.n_states, size=n)
    goals = np.array([env.reset(seed=int(value))[0]["desired_goal"] for value in rng.integers(0, 2**31, size=n)])
    observation = {
        "observation": dataset.observation[rows],
        "achieved_goal": dataset.achieved_goal[rows],
        "desired_goal": goals.astype(np.float32),
    }
    values = model.predict_value(observation)
    distances = np.array(
        [
            planner.distance_field(planner.cell_of(*goal))[planner.cell_of(*state)]
            for state, goal in zip(dataset.achieved_goal[rows], goals, strict=True)
        ]
    )
    close = distances <= near
    return {
        "spearman_all_pairs": float(spearmanr(values, -distances).statistic),
        f"spearman_pairs_within_{near}_cells": float(spearmanr(values[close], -distances[close]).statistic),
        "pairs_within_near": int(close.sum()),
        "mean_value_by_cell_distance": {int(d): float(values[distances == d].mean()) for d in np.unique(distances)},
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--model", required=True, help="a trained DiffSubgoal (e.g. a benchmark cell's checkpoint)")
    parser.add_argument("--dataset", required=True, help="its offline dataset (for the V check)")
    parser.add_argument("--env", required=True, help="a PointMaze or AntMaze env id")
    parser.add_argument("--seed", type=int, default=0, help="the cell's seed: episodes are reset from 10_000 + seed")
    parser.add_argument("--episodes", type=int, default=50)
    parser.add_argument(
        "--cells-ahead", type=int, nargs="*", default=[1, 2, 3], help="the oracles' lookahead (>= 1), none for no oracle"
    )
    parser.add_argument("--goal-cell", type=int, nargs=2, default=None, metavar=("ROW", "COL"),
                        help="the cell's --goal-cell, if it was trained with one")  # fmt: skip
    parser.add_argument("--value-pairs", type=int, default=4000)
    parser.add_argument("--near", type=int, default=5, help="cells: the V ranking is also measured within this distance")
    parser.add_argument("--output", default=None, help="default: benchmarks/results/subgoal_oracle_<env>_seed<seed>.json")
    add_provenance_argument(parser)
    args = parser.parse_args()
    if any(n < 1 for n in args.cells_ahead):
        parser.error(f"--cells-ahead must be >= 1 (0 would propose the agent's own position), got {args.cells_ahead}")
    th.set_num_threads(1)
    run_provenance = provenance(sys.orig_argv, other_load=args.other_load)
    env = make_goal_env(args.env, continuing_task=False, **goal_cell_kwargs(args))
    model = load_pretrained(args.model, device="cpu")
    planner = MazePlanner(env.unwrapped.maze)
    high_levels: dict[str, Propose] = {
        "learned": model.predict_subgoal,
        "env_goal": lambda observation, _deterministic: observation["desired_goal"].astype(np.float32),
        **{f"oracle_{n}_cells": oracle_subgoals(planner, n) for n in args.cells_ahead},
    }
    episodes = {
        name: run_episodes(model, env, propose, args.episodes, 10_000 + args.seed, planner)
        for name, propose in high_levels.items()
    }
    for name, outcome in episodes.items():
        print(f"{name}: {outcome['success_rate']:.2f} ({outcome['steps_per_cell']:.1f} steps per cell)", flush=True)
    dataset = load_dataset(args.dataset, env=env)
    result = {
        "env": args.env,
        "seed": args.seed,
        "model_steps": int(model.num_timesteps),
        "pretrain_steps": int(model.pretrain_steps),
        "episodes": args.episodes,
        "success": {name: outcome["success_rate"] for name, outcome in episodes.items()},
        "steps_per_cell": {name: outcome["steps_per_cell"] for name, outcome in episodes.items()},
        "value_ranking": value_ranking(model, dataset, planner, env, args.value_pairs, args.seed, args.near),
        "args": vars(args),
        "model_sha256": sha256(args.model),
        "dataset_sha256": sha256(args.dataset),
        "provenance": run_provenance,
    }
    print(json.dumps({key: result[key] for key in ("success", "value_ranking")}))
    write_json(args.output or f"benchmarks/results/subgoal_oracle_{args.env}_seed{args.seed}.json", result)


if __name__ == "__main__":
    main()
