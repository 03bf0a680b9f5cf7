"""
How the AntMaze generator's ``action_scale`` changes its data: for each env and scale, generate ``--steps``
transitions with the same seed and count the episodes that end in a flip, the target cells reached, the distance the
ant walked and the free cells its trajectories visit.

    OMP_NUM_THREADS=1 python benchmarks/antmaze_data.py --envs AntMaze_Medium-v5 AntMaze_Ultra-v5 --scales 1.0 0.6 0.5
    python benchmarks/antmaze_data.py --table        # the markdown table of docs/datasets.md from the result file

Without the contact forces (27-D observations), as the YAML and the dataset survey use.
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

from sb3_diffsubgoal.datasets.generators.antmaze import SUPPORTED_ENV_IDS, generate_antmaze
from sb3_diffsubgoal.envs.mazes import require_maze_layout


def data_statistics(env_id: str, n_steps: int, seed: int, action_scale: float) -> dict:
    """
    Generate one dataset and measure it.

    :param env_id: AntMaze env id.
    :param n_steps: Transitions.
    :param seed: Generator seed.
    :param action_scale: The generator's ``action_scale``.
    :return: Counts and shares (see the module docstring), with the generation time.
    """
    start = time.perf_counter()
    dataset = generate_antmaze(env_id, n_steps, seed=seed, action_scale=action_scale, progress_bar=False)
    seconds = time.perf_counter() - start
    lengths = dataset.episode_lengths - 1  # transitions per episode
    goals = dataset.achieved_goal
    steps = np.linalg.norm(np.diff(goals, axis=0), axis=1)
    steps[dataset.episode_starts[1:] - 1] = 0.0  # no step across an episode boundary
    layout = require_maze_layout(env_id)
    visited = {layout.xy_to_cell(x, y) for x, y in goals}
    free_cells = int(layout.free.sum())
    return {
        "env": env_id,
        "action_scale": action_scale,
        "steps": n_steps,
        "seed": seed,
        "episodes": int(dataset.n_episodes),
        "flipped_episodes": int(dataset.metadata["flipped_episodes"]),
        "flipped_share": dataset.metadata["flipped_episodes"] / dataset.n_episodes,
        "mean_episode_length": float(lengths.mean()),
        "full_length_episodes": int((lengths == dataset.metadata["episode_length"]).sum()),
        "targets_reached": int(dataset.metadata["targets_reached"]),
        "metres_walked_per_1000_steps": float(steps.sum() / n_steps * 1000),
        "free_cells_visited": sum(layout.free[cell] for cell in visited) / free_cells,
        "generation_seconds": seconds,
    }


def markdown_table(results: list[dict]) -> str:
    """:return: One row per (env, scale)."""
    lines = [
        "| env | action_scale | transitions (episodes) | episodes ended by a flip | mean episode length | target cells reached"
        " | metres walked per 1000 steps | free cells visited |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in sorted(results, key=lambda r: (SUPPORTED_ENV_IDS.index(r["env"]), -r["action_scale"])):
        lines.append(
            f"| {r['env']} | {r['action_scale']:g} | {r['steps']:,} ({r['episodes']}) | {r['flipped_episodes']}"
            f" ({100 * r['flipped_share']:.0f} %) | {r['mean_episode_length']:.0f} | {r['targets_reached']}"
            f" | {r['metres_walked_per_1000_steps']:.0f} | {100 * r['free_cells_visited']:.0f} % |"
        )
    commits = sorted({r["provenance"]["commit"][:7] for r in results if r["provenance"].get("commit")})
    lines.append(f"\nProvenance: {', '.join(commits)}; other load: {results[0]['provenance']['other_load']}")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--envs", nargs="+", default=list(SUPPORTED_ENV_IDS), choices=SUPPORTED_ENV_IDS)
    parser.add_argument("--scales", nargs="+", type=float, default=[1.0, 0.6])
    parser.add_argument("--steps", type=int, default=100_000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--output", default="benchmarks/results/antmaze_action_scale.json")
    parser.add_argument("--table", action="store_true", help="only print the markdown table of --output")
    add_provenance_argument(parser)
    args = parser.parse_args()
    th.set_num_threads(1)
    output = Path(args.output)
    results = json.loads(output.read_text()) if output.exists() else {}  # by "<env> action_scale=<scale>"
    if args.table:
        print(markdown_table(list(results.values())))
        return
    for env_id in args.envs:
        for scale in args.scales:
            result = data_statistics(env_id, args.steps, args.seed, scale)
            result["provenance"] = provenance(sys.orig_argv, other_load=args.other_load)
            print(json.dumps({k: v for k, v in result.items() if k != "provenance"}), flush=True)
            results[f"{env_id} action_scale={scale:g} steps={args.steps} seed={args.seed}"] = result
            output.parent.mkdir(parents=True, exist_ok=True)
            output.write_text(json.dumps(results, indent=1))


if __name__ == "__main__":
    main()
