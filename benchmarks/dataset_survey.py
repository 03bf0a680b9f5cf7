"""
Per-env survey of the dataset generators: generation speed, a coverage picture, and whether DiffSubgoal pretrained
on the data proposes reachable subgoals.

For each env: generate ``--steps`` transitions (timed), write ``docs/figures/coverage_<env>.png``, pretrain
DiffSubgoal (V and the diffusion subgoal policy, 2x256 nets, ``--pretrain-steps``) and propose subgoals for 500
(state, goal) pairs, the state a random dataset state and the goal the achieved goal of another random dataset state.
Reachability is checked two ways:

* on the data: the distance from each subgoal to the nearest achieved goal of the dataset, against the env's
  success radius (a subgoal near a visited state is a state the agent can be in);
* in mazes, also in the world: the fraction of subgoals inside free cells (not in walls).

It also reports how often the subgoal is closer to the goal than the state is (the subgoal leads somewhere).

    OMP_NUM_THREADS=1 python benchmarks/dataset_survey.py --envs PointMaze_UMaze-v3 SawyerReach-v0 \
        --output benchmarks/results/dataset_survey.json
    python benchmarks/dataset_survey.py --table benchmarks/results/dataset_survey.json   # markdown table
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch as th
from provenance import add_provenance_argument, provenance

from sb3_diffsubgoal import DiffSubgoal
from sb3_diffsubgoal.common.wrappers import make_goal_env
from sb3_diffsubgoal.datasets import generate_dataset
from sb3_diffsubgoal.datasets.generators.maze_planner import MazePlanner
from sb3_diffsubgoal.envs.mazes import is_wall
from sb3_diffsubgoal.viz import plot_dataset_coverage

# env id: (transitions, subgoal_steps k per ALGORITHM.md, success radius, env kwargs)
SURVEY = {
    "PointMaze_UMaze-v3": (100_000, 25, 0.45, {"continuing_task": False}),
    "PointMaze_Medium-v3": (200_000, 25, 0.45, {"continuing_task": False}),
    "PointMaze_Large-v3": (200_000, 25, 0.45, {"continuing_task": False}),
    "PointMaze_Ultra-v3": (300_000, 25, 0.45, {"continuing_task": False}),
    "AntMaze_UMaze-v5": (100_000, 25, 0.45, {"continuing_task": False}),
    "AntMaze_Medium-v5": (200_000, 25, 0.45, {"continuing_task": False}),
    "AntMaze_Large-v5": (200_000, 25, 0.45, {"continuing_task": False}),
    "AntMaze_Ultra-v5": (300_000, 50, 0.45, {"continuing_task": False}),
    "FetchReach-v4": (50_000, 15, 0.05, {}),
    "FetchPickAndPlace-v4": (100_000, 15, 0.05, {}),
    "SawyerReach-v0": (50_000, 15, 0.05, {}),
    "FrankaKitchenGoal-v1": (30_000, 25, 0.3, {}),
}


def nearest_distances(points: np.ndarray, reference: np.ndarray, chunk: int = 256) -> np.ndarray:
    """
    Distance from each point to its nearest reference point.

    :param points: (N, G) points.
    :param reference: (M, G) reference points.
    :param chunk: Points per distance-matrix block.
    :return: (N,) distances.
    """
    ref = th.as_tensor(reference, dtype=th.float32)
    out = [
        th.cdist(th.as_tensor(block, dtype=th.float32), ref).min(dim=1).values
        for block in np.array_split(points, max(1, len(points) // chunk))
    ]
    return th.cat(out).numpy()


def survey_env(
    env_id: str,
    steps: int | None,
    pretrain_steps: int,
    figures: Path,
    seed: int,
    n_subgoal_samples: int = 32,
    n_pairs: int = 500,
) -> dict:
    default_steps, subgoal_steps, radius, env_kwargs = SURVEY[env_id]
    steps = steps or default_steps
    start = time.perf_counter()
    dataset = generate_dataset(env_id, n_steps=steps, seed=seed, progress_bar=False)
    generation_seconds = time.perf_counter() - start
    figure = plot_dataset_coverage(dataset, env_id, figures / f"coverage_{env_id}.png")
    env = make_goal_env(env_id, **env_kwargs)
    model = DiffSubgoal(
        "MultiInputPolicy",
        env,
        offline_dataset=dataset,
        subgoal_steps=subgoal_steps,
        pretrain_steps=pretrain_steps,
        pretrain_batch_size=256,
        value_net_arch=[256, 256],
        subgoal_net_arch=[256, 256],
        buffer_size=10_000,
        n_subgoal_samples=n_subgoal_samples,
        seed=seed,
    )
    start = time.perf_counter()
    model.learn(0)  # loads the dataset into the trajectory store and pretrains
    pretrain_seconds = time.perf_counter() - start
    rng = np.random.default_rng(seed)
    rows = rng.integers(0, dataset.n_states, size=n_pairs)
    goal_rows = rng.integers(0, dataset.n_states, size=n_pairs)
    observation = {
        "observation": dataset.observation[rows],
        "achieved_goal": dataset.achieved_goal[rows],
        "desired_goal": dataset.achieved_goal[goal_rows],
    }
    subgoals = model.predict_subgoal(observation)
    reference = dataset.achieved_goal[rng.choice(dataset.n_states, size=min(dataset.n_states, 50_000), replace=False)]
    to_data = nearest_distances(subgoals, reference)
    state, goal = dataset.achieved_goal[rows], dataset.achieved_goal[goal_rows]
    leads = np.linalg.norm(subgoals - goal, axis=1) < np.linalg.norm(state - goal, axis=1)
    result = {
        "env": env_id,
        "transitions": steps,
        "episodes": dataset.n_episodes,
        "generation_steps_per_s": steps / generation_seconds,
        "pretrain_steps": pretrain_steps,
        "pretrain_seconds": pretrain_seconds,
        "n_subgoal_samples": n_subgoal_samples,
        "subgoal_steps": subgoal_steps,
        "success_radius": radius,
        "subgoal_to_data_median": float(np.median(to_data)),
        "subgoal_to_data_p95": float(np.percentile(to_data, 95)),
        "subgoals_within_radius_of_data": float(np.mean(to_data <= radius)),
        "subgoal_closer_to_goal_than_state": float(np.mean(leads)),
        "coverage_png": figure,
        "metadata": {key: value for key, value in dataset.metadata.items() if key != "maze_map"},
    }
    if hasattr(env.unwrapped, "tasks_done"):  # kitchen: share of episodes in which each task gets done
        done = env.unwrapped.tasks_done(dataset.achieved_goal, env.unwrapped.goal)
        starts = np.concatenate(([0], np.cumsum(dataset.episode_lengths)[:-1]))
        per_episode = np.logical_or.reduceat(done, starts, axis=0)
        result["episodes_completing_task"] = dict(zip(env.unwrapped.tasks, per_episode.mean(axis=0).tolist(), strict=True))
    maze = getattr(env.unwrapped, "maze", None)
    if maze is not None:
        cells = [maze.cell_xy_to_rowcol(xy) for xy in subgoals]
        inside = [0 <= i < maze.map_length and 0 <= j < maze.map_width for i, j in cells]
        free = [ok and not is_wall(maze.maze_map[i][j]) for ok, (i, j) in zip(inside, cells, strict=True)]
        result["subgoals_in_free_cells"] = float(np.mean(free))
        # Straight-line progress misleads in mazes (paths bend away from the goal): compare maze (BFS) distances
        planner = MazePlanner(maze)
        to_goal = [planner.distance_field(planner.cell_of(*xy)) for xy in goal]
        state_cells = [planner.cell_of(*xy) for xy in state]
        subgoal_cells = [planner.cell_of(*xy) for xy in subgoals]
        not_farther = [field[sub] <= field[cell] for field, sub, cell in zip(to_goal, subgoal_cells, state_cells, strict=True)]
        result["subgoal_not_farther_in_maze"] = float(np.mean(not_farther))
    env.close()
    return result


def _percent(value: float | None) -> str:
    return "n/a" if value is None else f"{value:.1%}"


def markdown_table(results: dict) -> str:
    """
    The survey as a markdown table (one row per env).

    :param results: Survey results keyed by env id.
    :return: The table.
    """
    rows = [
        "| env | transitions (episodes) | generation steps/s | pretrain steps | subgoals within radius of data |"
        " median distance to data | subgoals in free cells | subgoal closer to goal (straight line) |"
        " subgoal not farther from goal (maze path) | coverage |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for key, result in results.items():
        free = result.get("subgoals_in_free_cells")
        env_id = result["env"]
        rows.append(
            f"| {key} | {result['transitions']:,} ({result['episodes']}) | {result['generation_steps_per_s']:,.0f} |"
            f" {result['pretrain_steps']:,} |"
            f" {result['subgoals_within_radius_of_data']:.1%} (r = {result['success_radius']}) |"
            f" {result['subgoal_to_data_median']:.3f} | {_percent(free)} |"
            f" {result['subgoal_closer_to_goal_than_state']:.1%} | {_percent(result.get('subgoal_not_farther_in_maze'))} |"
            f" [png](figures/coverage_{env_id}.png) |"
        )
    return "\n".join(rows)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--envs", nargs="+", default=list(SURVEY), choices=list(SURVEY))
    parser.add_argument("--steps", type=int, default=None, help="transitions per env (default: per-env sizes)")
    parser.add_argument("--pretrain-steps", type=int, default=3000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--n-subgoal-samples", type=int, default=32, help="samples averaged per subgoal (paper: 32)")
    parser.add_argument("--figures", default="docs/figures")
    parser.add_argument("--output", default="benchmarks/results/dataset_survey.json")
    parser.add_argument("--table", nargs="+", metavar="JSON", help="only print one markdown table of these result files")
    parser.add_argument("--tag", default=None, help="store results as '<env> [<tag>]' (variants next to the defaults)")
    add_provenance_argument(parser)
    args = parser.parse_args()
    th.set_num_threads(1)
    output = Path(args.output)
    results = json.loads(output.read_text()) if output.exists() else {}
    if args.table:
        print(markdown_table({key: value for path in args.table for key, value in json.loads(Path(path).read_text()).items()}))
        return
    for env_id in args.envs:
        run_provenance = provenance(sys.orig_argv, other_load=args.other_load)  # per entry: entries come from several runs
        result = survey_env(env_id, args.steps, args.pretrain_steps, Path(args.figures), args.seed, args.n_subgoal_samples)
        result["provenance"] = run_provenance
        print(json.dumps(result, indent=1))
        results[env_id if args.tag is None else f"{env_id} [{args.tag}]"] = result
        output.parent.mkdir(parents=True, exist_ok=True)
        output.write_text(json.dumps(results, indent=1))


if __name__ == "__main__":
    main()
