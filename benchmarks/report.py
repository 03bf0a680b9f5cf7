"""
Gather the JSON results of ``benchmarks/pointmaze.py`` into tables and learning-curve PNGs.

    python benchmarks/report.py --results benchmarks/results --out benchmarks/figures > benchmarks/tables.md
"""

from __future__ import annotations

import argparse
import glob
import json
import os
from collections import defaultdict

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

LABELS = {"diffsubgoal": "DiffSubgoal", "sac_her": "SB3 SAC+HER"}


def load_results(folder: str) -> dict[str, dict[str, list[dict]]]:
    """Results grouped as ``{env: {algo: [run, ...]}}``."""
    grouped: dict[str, dict[str, list[dict]]] = defaultdict(lambda: defaultdict(list))
    for path in sorted(glob.glob(os.path.join(folder, "*.json"))):
        with open(path) as handle:
            run = json.load(handle)
        if "algo" in run and "env" in run:  # other JSON files here (dataset survey, ablations) are not training runs
            grouped[run["env"]][run["algo"]].append(run)
    return grouped


def curve_matrix(runs: list[dict]) -> tuple[np.ndarray, np.ndarray]:
    """Steps (n_points,) and success rates (n_seeds, n_points), truncated to the shortest run."""
    length = min(len(run["curve"]) for run in runs)
    steps = np.array([point["steps"] for point in runs[0]["curve"][:length]])
    success = np.array([[point["success_rate"] for point in run["curve"][:length]] for run in runs])
    return steps, success


def plot_env(env: str, algos: dict[str, list[dict]], path: str) -> str:
    figure = Figure(figsize=(6, 4))
    FigureCanvasAgg(figure)
    axis = figure.add_subplot()
    for algo, runs in sorted(algos.items()):
        steps, success = curve_matrix(runs)
        mean = success.mean(axis=0)
        axis.plot(steps, mean, marker="o", label=f"{LABELS.get(algo, algo)} ({len(runs)} seeds)")
        axis.fill_between(steps, success.min(axis=0), success.max(axis=0), alpha=0.2)
    axis.set_xlabel("online env steps")
    axis.set_ylabel("success rate (50 eval episodes)")
    axis.set_ylim(-0.02, 1.02)
    axis.set_title(f"{env} (lines: mean, shaded: min-max over seeds)", fontsize=10)
    axis.grid(alpha=0.3)
    axis.legend(loc="lower right")
    figure.tight_layout()
    figure.savefig(path, dpi=110)
    return path


def table_env(env: str, algos: dict[str, list[dict]]) -> str:
    lines = [
        f"### {env}",
        "",
        "| algorithm | seeds | success at each eval (mean over seeds) | final success per seed | "
        "online time per env step | pretraining s |",
        "|---|---|---|---|---|---|",
    ]
    for algo, runs in sorted(algos.items()):
        steps, success = curve_matrix(runs)
        by_step = ", ".join(f"{step // 1000}k: {value:.2f}" for step, value in zip(steps, success.mean(axis=0), strict=True))
        finals = ", ".join(f"{run['curve'][-1]['success_rate']:.2f}" for run in runs)
        per_step = np.mean([run["seconds_per_step_online"] for run in runs])
        pretrain = np.mean([run["pretrain_seconds"] for run in runs])
        lines.append(
            f"| {LABELS.get(algo, algo)} | {len(runs)} | {by_step} | {finals} | {per_step * 1000:.1f} ms | {pretrain:.0f} |"
        )
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--results", default="benchmarks/results")
    parser.add_argument("--out", default="benchmarks/figures")
    args = parser.parse_args()
    os.makedirs(args.out, exist_ok=True)
    for env, algos in sorted(load_results(args.results).items()):
        picture = plot_env(env, algos, os.path.join(args.out, f"{env}.png"))
        print(table_env(env, algos))
        print(f"\n![{env} learning curves]({picture})\n")


if __name__ == "__main__":
    main()
