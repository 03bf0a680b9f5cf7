"""
benchmark.md's tables, generated from the result files in ``benchmarks/results``: never typed by hand.

Each generated table sits in benchmark.md between ``<!-- table:NAME -->`` and ``<!-- /table -->``; ``--write``
replaces what is between the markers, ``--check`` fails when it differs (``tests/test_benchmark_tables.py`` does the
same in CI). Sections:

* ``runs``: one row per training result file (``benchmarks/train.py``), with its seed, curve and provenance;
* ``commands``: the command of each training result file (recorded, or rebuilt from its ``args`` for old files);
* one per env of the training results, e.g. ``pointmaze_umaze`` (mean over seeds, per-step time, pretraining);
* ``timing``, ``rnd_ablation``, ``quickstart``, ``subgoal_validity``: only when their result file exists.

    python benchmarks/report.py                       # print every section
    python benchmarks/report.py --write               # rewrite the sections of benchmark.md
    python benchmarks/report.py --check               # exit 1 if benchmark.md's tables are not the generated ones
    python benchmarks/report.py --figures benchmarks/figures   # also draw the learning curves
"""

from __future__ import annotations

import argparse
import difflib
import glob
import json
import os
import re
import shlex
import sys
from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sb3_diffsubgoal.learning_curves import mean_and_t_interval

LABELS = {
    "diffsubgoal": "DiffSubgoal",
    "diffsubgoal_no_dataset": "DiffSubgoal, no dataset",
    "gcsl": "GCSL",
    "sac": "SB3 SAC",
    "sac_rnd": "SB3 SAC+RND",
    "sac_her": "SB3 SAC+HER",
    "sac_her_rnd": "SB3 SAC+HER+RND",
    "sac_her_zoo_recipe": "SB3 SAC+HER, rl-zoo3's recipe (its train CLI)",
    "sac_her_zoo_recipe_net256": "SB3 SAC+HER, rl-zoo3's recipe, 2x256 networks",
    "sac_her_zoo_recipe_no_normalize": "SB3 SAC+HER, rl-zoo3's recipe without VecNormalize",
    "sac_her_zoo_recipe_normalized": "SB3 SAC+HER, rl-zoo3's FetchReach recipe (VecNormalize, 2x256)",
    "sac_her_zoo_vecnormalize": "SB3 SAC+HER with VecNormalize (rl-zoo3's train)",
    "ris": "RIS",
    "explore": "ExPLORe",
    "awac": "AWAC (d3rlpy)",
    "iql": "IQL (d3rlpy)",
    "cql": "CQL (d3rlpy)",
    "calql": "Cal-QL (d3rlpy)",
    # object_motion.py's name for DiffSubgoal trained on GripperInGoal's goals (train.py --gripper-in-goal)
    "diffsubgoal_gripper_in_goal": "DiffSubgoal, gripper in the goal",
}
# What each algorithm learns from besides its own online experience
INPUTS = {
    "diffsubgoal": "observation-only dataset ({dataset_steps} transitions; no actions, no rewards)",
    "diffsubgoal_no_dataset": "none (V and subgoal policy from its own episodes)",
    "gcsl": "none",
    "sac": "none",
    "sac_rnd": "none",
    "sac_her": "none",
    "sac_her_rnd": "none",
    **{algo: "none" for algo in LABELS if algo.startswith("sac_her_zoo_")},  # the rl-zoo3 runs of benchmarks/zoo
    "ris": "none",
    "explore": "dataset with actions ({dataset_steps} transitions; rewards from hindsight goals + RND bonus)",
    **dict.fromkeys(
        ("awac", "iql", "cql", "calql"),
        "dataset with actions and hindsight rewards ({dataset_steps} transitions), {pretrain_steps} offline updates",
    ),
}
MARKER = re.compile(r"<!-- table:(?P<name>[\w.-]+) -->\n(?P<body>.*?)<!-- /table -->", re.DOTALL)
REPO = Path(__file__).resolve().parent.parent


def load_results(folder: str) -> dict[str, dict[str, list[dict]]]:
    """Training results grouped as ``{env: {algo: [run, ...]}}``, runs sorted by seed; each run knows its ``_file``."""
    grouped: dict[str, dict[str, list[dict]]] = defaultdict(lambda: defaultdict(list))
    for path in sorted(glob.glob(os.path.join(folder, "*.json"))):
        with open(path) as handle:
            run = json.load(handle)
        if "algo" in run and "env" in run:  # other JSON files here (dataset survey, ablations) are not training runs
            run["_file"] = os.path.basename(path)
            grouped[run["env"]][run["algo"]].append(run)
    for algos in grouped.values():
        for runs in algos.values():
            runs.sort(key=lambda run: (run["seed"], run["_file"]))
    return grouped


# One colour per algorithm of LABELS (matplotlib's ten, then named ones), so no two share one
COLORS = (
    *(f"C{index}" for index in range(10)),
    "black",
    "lime",
    "navy",
    "gold",
    "teal",
    "maroon",
    "olive",
    "magenta",
    "sienna",
)


def run_label(run: dict) -> str:
    """An algorithm's label, with the run's tag when it has one (``DiffSubgoal (no_subgoals)``)."""
    tag = run.get("args", {}).get("tag", "").strip("_")
    return LABELS.get(run["algo"], run["algo"]) + (f" ({tag})" if tag else "")


def label_order(name: str) -> tuple[int, str]:
    """Sort key of an algorithm or variant: LABELS' order first, then the rest by name."""
    return (list(LABELS).index(name), name) if name in LABELS else (len(LABELS), name)


# Numbers besides the success rate that train.py's evaluations average where the env reports them (its
# EVALUATION_INFO_KEYS), with what they count
CURVE_METRICS = {"tasks_completed": ("tasks done at the episode's end (of 4)", 4.0)}  # description, largest value


def curve_matrix(runs: list[dict], key: str = "success_rate") -> tuple[np.ndarray, np.ndarray]:
    """Steps (n_points,) and the curves' ``key`` (success rates: (n_seeds, n_points)), truncated to the shortest run."""
    length = min(len(run["curve"]) for run in runs)
    steps = np.array([point["steps"] for point in runs[0]["curve"][:length]])
    success = np.array([[point[key] for point in run["curve"][:length]] for run in runs])
    return steps, success


def _success_figure(ylabel: str = "success rate (50 eval episodes)", top: float = 1.0):
    """A figure of the learning-curve size with one axis of success rate in [0, 1] (or ``ylabel`` in [0, ``top``])."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    figure = Figure(figsize=(6, 4.6), layout="constrained")
    FigureCanvasAgg(figure)
    axis = figure.add_subplot()
    axis.set_ylabel(ylabel)
    axis.set_ylim(-0.02 * top, 1.02 * top)
    axis.grid(alpha=0.3)
    return figure, axis


def _seeds(n: int) -> str:
    return f"{n} seed{'s' if n > 1 else ''}"


def plot_env(env: str, algos: dict[str, list[dict]], path: str, sort: bool = True, key: str = "success_rate") -> str:
    """
    Learning curves: success at each evaluation, mean over seeds with a 95 % t-interval band.

    :param env: Env id (the title).
    :param algos: Runs by curve label (an algorithm of ``LABELS`` gets its fixed colour and label).
    :param path: PNG to write.
    :param sort: Curves in ``LABELS``' order (else in ``algos``' order).
    :param key: What to draw: the success rate, or one of :data:`CURVE_METRICS`.
    :return: ``path``.
    """
    if key == "success_rate":
        figure, axis = _success_figure()
        top = 1.0
    else:
        described, top = CURVE_METRICS[key]
        figure, axis = _success_figure(f"{described}\n(50 eval episodes)", top)  # two lines: one is taller than the axis
    curves = sorted(algos.items(), key=lambda item: label_order(item[0])) if sort else algos.items()
    fixed = {COLORS[label_order(algo)[0] % len(COLORS)] for algo in algos if algo in LABELS}
    spare = iter([color for color in COLORS if color not in fixed])  # for the curves of other labels
    for algo, runs in curves:
        steps, success = curve_matrix(runs, key)
        mean, half_width = np.array([mean_and_ci(success[:, index]) for index in range(len(steps))]).T
        seeds = _seeds(len(runs))
        color = COLORS[label_order(algo)[0] % len(COLORS)] if algo in LABELS else next(spare, None)  # LABELS': fixed
        (line,) = axis.plot(steps, mean, marker="o", color=color, label=f"{LABELS.get(algo, algo)} ({seeds})")
        color = line.get_color()  # the band in its curve's colour, also where the colour cycle chose it
        low, high = np.clip(mean - half_width, 0, top), np.clip(mean + half_width, 0, top)
        axis.fill_between(steps, low, high, color=color, alpha=0.2)
    axis.set_xlabel("online env steps")
    axis.set_title(f"{env} (mean over seeds, shaded: 95 % t-interval)", fontsize=10)
    widest = max(len(label) for label in axis.get_legend_handles_labels()[1])
    # below the axes, so it never covers a curve; one column when two of the labels would not fit side by side
    figure.legend(loc="outside lower center", ncols=2 if widest <= 34 else 1, fontsize=9)
    figure.savefig(path, dpi=110)
    return path


SUBGOAL_STEP_TAG = re.compile(r"_k(\d+)")  # the tags of the k-ablation's cells (benchmarks/grid.py ablations_medium)


def subgoal_step_runs(variants: dict[str, list[dict]], reference: str | None = None) -> dict[int, list[dict]]:
    """
    The k-ablation's runs of a study keyed by result tag (``Study.key == "tag"``).

    :param variants: Runs by result tag; those tagged ``_k<N>`` are the k-ablation's, the others are left out.
    :param reference: A tag without ``_k<N>`` whose runs belong to the k-ablation too, at the ``subgoal_steps`` they
        ran with (a reference cell of another grid, such as a copied one).
    :return: The runs by their ``subgoal_steps`` k, sorted by k.
    :raises ValueError: When a ``_k<N>`` run's ``subgoal_steps`` is not N, or the reference's runs have more than
        one ``subgoal_steps``.
    """
    by_k = {}
    for tag, runs in variants.items():
        match = SUBGOAL_STEP_TAG.fullmatch(tag)
        if tag == reference:
            ks = {run["args"]["subgoal_steps"] for run in runs}
            if len(ks) != 1:
                raise ValueError(f"the reference tag {tag!r} has runs with several subgoal_steps: {sorted(ks)}")
            k = ks.pop()
        elif match is None:
            continue
        else:
            k = int(match.group(1))
        wrong = [run["_file"] for run in runs if run["args"]["subgoal_steps"] != k]
        if wrong:
            raise ValueError(f"tag {tag!r} names subgoal_steps={k}, but these results have another: {wrong}")
        if k in by_k:
            raise ValueError(f"two tags of the k-ablation have subgoal_steps={k} (one is {tag!r})")
        by_k[k] = runs
    return dict(sorted(by_k.items()))


def plot_subgoal_steps(env: str, by_k: dict[int, list[dict]], path: str) -> str:
    """
    Success against the subgoal step k (the paper's Fig. 9): one line per evaluation budget, mean over seeds with its
    95 % t-interval as error bars, and every seed's value as a dot.

    :param env: Env id (the title).
    :param by_k: Runs by k, as :func:`subgoal_step_runs` gives them.
    :param path: PNG to write.
    :return: ``path``.
    """
    figure, axis = _success_figure()
    ks = np.array(list(by_k))
    curves = {k: curve_matrix(runs) for k, runs in by_k.items()}
    budgets = sorted(set.intersection(*(set(steps.tolist()) for steps, _ in curves.values())))
    for index, budget in enumerate(budgets):
        per_k = [success[:, list(steps).index(budget)] for steps, success in curves.values()]
        mean, half_width = np.array([mean_and_ci(values) for values in per_k]).T
        color = f"C{index}"
        shifted = ks * 1.06 ** (index - (len(budgets) - 1) / 2)  # the budgets side by side at each k, not on top
        errors = [mean - np.clip(mean - half_width, 0, 1), np.clip(mean + half_width, 0, 1) - mean]  # within [0, 1]
        label = f"after {_steps(budget)} steps"
        axis.errorbar(shifted, mean, yerr=errors, marker="o", capsize=4, color=color, label=label)
        for k, values in zip(shifted, per_k, strict=True):
            axis.scatter(np.full(len(values), k), values, color=color, s=10, alpha=0.5)
    seeds = sorted({len(runs) for runs in by_k.values()})
    axis.set_xscale("log")
    axis.set_xticks(ks, [str(k) for k in ks])
    axis.minorticks_off()
    axis.set_xlabel("subgoal step k (env steps between state and subgoal)")
    counts = _seeds(seeds[0]) if len(seeds) == 1 else f"{seeds[0]}-{seeds[-1]} seeds per k"
    bars = "; bars: 95 % t-interval" if seeds[-1] > 1 else ""  # one seed everywhere: no interval to draw
    axis.set_title(f"{env}: success vs k ({counts}{bars})", fontsize=10)
    figure.legend(loc="outside lower center", ncols=min(len(budgets), 3), fontsize=9)
    figure.savefig(path, dpi=110)
    return path


def table_env(env: str, algos: dict[str, list[dict]]) -> str:
    lines = [
        "| algorithm | seeds | success at each eval (mean over seeds) | final success per seed | "
        "online time per env step | pretraining s |",
        "|---|---|---|---|---|---|",
    ]
    for algo, runs in sorted(algos.items()):
        steps, success = curve_matrix(runs)
        by_step = ", ".join(f"{step // 1000}k: {value:.2f}" for step, value in zip(steps, success.mean(axis=0), strict=True))
        finals = ", ".join(f"{run['curve'][-1]['success_rate']:.2f}" for run in runs)
        per_step = np.mean([run["seconds_per_step_online"] for run in runs])
        pretrain = np.mean([offline_seconds(run) for run in runs])
        lines.append(
            f"| {LABELS.get(algo, algo)} | {len(runs)} | {by_step} | {finals} | {per_step * 1000:.1f} ms | {pretrain:.0f} |"
        )
    return "\n".join(lines)


def mean_and_ci(values: np.ndarray) -> tuple[float, float]:
    """Mean over seeds and the half-width of its 95 % Student-t confidence interval (0 for one seed)."""
    mean, half_width = mean_and_t_interval(np.asarray(values, dtype=float)[:, None])
    return float(mean[0]), float(half_width[0])


def evaluation_cells(steps: np.ndarray, values: np.ndarray) -> list[str]:
    """``"<steps>: mean ± half-width"`` per evaluation of ``values`` (n_seeds, n_points); no interval from one seed."""
    cells = []
    for index, step in enumerate(steps):
        mean, half_width = mean_and_ci(values[:, index])
        interval = f" ± {half_width:.2f}" if len(values) > 1 else ""
        cells.append(f"{_steps(int(step))}: {mean:.2f}{interval}")
    return cells


def offline_seconds(run: dict) -> float:
    """
    A run's "pretraining s": its offline phase plus generating its dataset when the cache did not hold it. ``train.py``
    records the generation apart (``dataset_seconds``); result files made before that counted it in
    ``pretrain_seconds``.
    """
    return run["pretrain_seconds"] + (run.get("dataset_seconds") or 0.0)


def steps_to(steps: np.ndarray, success: np.ndarray, threshold: float) -> str:
    """First evaluation at which the seed-mean success reaches ``threshold``, or "> budget"."""
    first = first_step_reaching(steps, success, threshold)
    return _steps(first) if first is not None else f"> {_steps(int(steps[-1]))}"


def first_step_reaching(steps: np.ndarray, success: np.ndarray, threshold: float) -> int | None:
    """
    Steps of the first evaluation whose seed-mean success is >= threshold (0.8 from (0.4 + 1 + 1) / 3 counts: no
    float miss), or None.
    """
    reached = np.flatnonzero(success.mean(axis=0) >= threshold - 1e-9)
    return int(steps[reached[0]]) if len(reached) else None


def ratio_to_reference(
    steps: np.ndarray, success: np.ndarray, reference: tuple[np.ndarray, np.ndarray], threshold: float
) -> str:
    """
    Steps to ``threshold`` divided by the reference's (benchmark protocol): "< x" when only this one reaches it within
    its budget (x = its steps / the reference's budget), "> x" when only the reference does, "n/a" when neither.
    """
    ours, theirs = first_step_reaching(steps, success, threshold), first_step_reaching(*reference, threshold)
    if ours is not None and theirs is not None:
        return f"{ours / theirs:.2f}"
    if ours is not None:
        return f"< {ours / int(reference[0][-1]):.2f}"
    if theirs is not None:
        return f"> {int(steps[-1]) / theirs:.2f}"
    return "n/a"


def split_by_tag(algos: dict[str, list[dict]]) -> dict[str, list[dict]]:
    """
    Runs by algorithm, where an algorithm's runs carry more than one result tag split into one entry per tag, keyed
    by its label (``DiffSubgoal (gripper_in_goal)``), so that two variants of one algorithm are not averaged together.
    """
    split: dict[str, list[dict]] = {}
    for algo, runs in algos.items():
        if len({run.get("args", {}).get("tag", "") for run in runs}) == 1:
            split[algo] = runs
        else:
            for run in runs:
                split.setdefault(run_label(run), []).append(run)
    return split


def table_comparison(env: str, algos: dict[str, list[dict]]) -> str:
    """
    Every algorithm on one env: success at each evaluation (mean ± 95 % t-interval over seeds), online steps to 50 %
    and 80 % of the seed-mean success and their ratio to SB3 SAC+HER, time per online step, pretraining time, and
    what the algorithm learns from besides its online experience.
    """
    lines = [
        "| algorithm | seeds | success at each eval: mean ± 95 % CI (t, over seeds) | steps to 50 % (ratio to SAC+HER) | "
        "steps to 80 % (ratio) | ms per online step | pretraining s | learns also from |",
        "|---|---|---|---|---|---|---|---|",
    ]
    algos = split_by_tag(algos)
    reference = curve_matrix(algos["sac_her"]) if "sac_her" in algos else None
    planned_seeds = sorted({run["seed"] for runs in algos.values() for run in runs})  # a cell not run is listed
    for _label, runs in sorted(algos.items(), key=lambda item: (label_order(item[1][0]["algo"]), item[0])):
        algo = runs[0]["algo"]
        steps, success = curve_matrix(runs)
        missing = sorted(set(planned_seeds) - {run["seed"] for run in runs})
        named = f"seed{'s' if len(missing) > 1 else ''} {', '.join(map(str, missing))}"
        seeds = f"{len(runs)}" + (f" ({named} missing)" if missing else "")
        cells = evaluation_cells(steps, success)
        to = {}
        for threshold in (0.5, 0.8):
            ratio = ratio_to_reference(steps, success, reference, threshold) if reference and algo != "sac_her" else "ref."
            to[threshold] = (
                f"{steps_to(steps, success, threshold)} ({ratio})" if reference else steps_to(steps, success, threshold)
            )
        per_step = np.mean([run["seconds_per_step_online"] for run in runs]) * 1000
        pretrain = np.mean([offline_seconds(run) for run in runs])
        inputs = INPUTS.get(algo, "?").format(**runs[0]["args"])
        lines.append(
            f"| {run_label(runs[0])} | {seeds} | {'; '.join(cells)} | {to[0.5]} | {to[0.8]} | {per_step:.1f} |"
            f" {pretrain:.0f} | {inputs} |"
        )
    return "\n".join(lines)


def success_by_step(run: dict) -> dict[int, float]:
    """A run's success rate at each of its evaluations, by online steps."""
    return {point["steps"]: point["success_rate"] for point in run["curve"]}


def success_at(runs: list[dict], step: int) -> tuple[float, float, int] | None:
    """
    :return: The mean success of ``runs`` at evaluation ``step``, the half-width of its 95 % t-interval and the
        number of seeds, or None when a run has no evaluation there.
    """
    values = [success_by_step(run).get(step) for run in runs]
    if any(value is None for value in values):
        return None
    mean, half_width = mean_and_ci(np.array(values))
    return mean, half_width, len(values)


def overview_row(results: str, env: str, algos: dict[str, list[dict]]) -> str | None:
    """
    One env of one results folder at the largest budget that a DiffSubgoal row and an SB3 SAC+HER row (any variant
    of either, HER without RND) both reached, or that the one of them the folder has reached: the best row of each
    there, and the best of every other method (rows by label: each result tag its own; a row without an evaluation at
    that budget is left out). None without either.
    """
    by_label: dict[str, list[dict]] = defaultdict(list)
    for runs in algos.values():
        for run in runs:
            by_label[run_label(run)].append(run)

    def kind(runs: list[dict]) -> str:
        algo = runs[0]["algo"]
        if algo.startswith("diffsubgoal"):
            return "diffsubgoal"
        return "sac_her" if algo.startswith("sac_her") and not algo.startswith("sac_her_rnd") else "other"

    kinds = {label: kind(runs) for label, runs in by_label.items()}
    # a row's budget: the last evaluation every one of its seeds has; a kind's: its rows' largest
    common = {label: set.intersection(*(set(success_by_step(run)) for run in runs)) for label, runs in by_label.items()}
    reached = {
        name: max((max(steps, default=0) for label, steps in common.items() if kinds[label] == name), default=0)
        for name in ("diffsubgoal", "sac_her")
    }
    if not any(reached.values()):
        return None
    step = min(value for value in reached.values() if value)
    scored = {label: score for label, runs in by_label.items() if (score := success_at(runs, step)) is not None}

    def first_80(label: str) -> int | None:
        steps, success = curve_matrix(by_label[label])
        return first_step_reaching(steps[steps <= step], success[:, steps <= step], 0.8)

    to_80 = {label: first_80(label) for label in scored}

    def rank(label: str) -> tuple:  # higher success at the budget (to 2 places), then 80 % sooner, then more seeds
        first = to_80[label]
        return round(scored[label][0], 2), -(first if first is not None else np.inf), scored[label][2], -len(label)

    def best(name: str) -> str:
        labels = [label for label in scored if kinds[label] == name]
        if not labels:
            return "-"
        label = max(labels, key=rank)
        mean, half_width, seeds = scored[label]
        interval = f" ± {half_width:.2f}" if seeds > 1 else ""
        first = to_80[label]
        reached_80 = _steps(first) if first is not None else f"> {_steps(step)}"
        return f"{label}: {mean:.2f}{interval} ({seeds} seed{'s' if seeds > 1 else ''}; 80 % at {reached_80})"

    return f"| {env} | `{results}` | {_steps(step)} | {best('diffsubgoal')} | {best('sac_her')} | {best('other')} |"


def table_overview(folder: str) -> str:
    """
    Where DiffSubgoal stands against SB3 SAC+HER on every env of the main results folder and of the comparisons
    (:data:`COMPARISONS`): success at the largest budget both reached, mean ± 95 % t-interval over seeds.
    """
    lines = [
        "| env | results | online steps | best DiffSubgoal row | best SB3 SAC+HER row | best other method |",
        "|---|---|---|---|---|---|",
    ]
    rows = []
    for subfolder in ("", *COMPARISONS.values(), *OVERVIEW_STUDY_FOLDERS):
        for env, algos in load_results(os.path.join(folder, subfolder)).items():
            if row := overview_row(f"benchmarks/results/{subfolder}" if subfolder else "benchmarks/results", env, algos):
                rows.append((env, subfolder, row))
    return "\n".join(lines + [row for *_, row in sorted(rows)])


def recording(algos: dict[str, list[dict]], key: str) -> dict[str, list[dict]]:
    """The algorithms (labels, as :func:`split_by_tag` gives them) whose every evaluation of every run recorded ``key``."""
    split = split_by_tag(algos)
    return {label: runs for label, runs in split.items() if all(key in point for run in runs for point in run["curve"])}


def table_curve_metric(recorded: dict[str, list[dict]], key: str) -> str:
    """
    One of :data:`CURVE_METRICS` at each evaluation, per algorithm (mean ± 95 % t-interval over seeds), for the
    algorithms that recorded it (``recorded``, as :func:`recording` gives them).
    """
    lines = [f"| algorithm | seeds | {CURVE_METRICS[key][0]} at each eval: mean ± 95 % CI (t, over seeds) |", "|---|---|---|"]
    for _label, runs in sorted(recorded.items(), key=lambda item: (label_order(item[1][0]["algo"]), item[0])):
        steps, values = curve_matrix(runs, key)
        lines.append(f"| {run_label(runs[0])} | {len(runs)} | {'; '.join(evaluation_cells(steps, values))} |")
    return "\n".join(lines)


def load_variant_results(
    folders: list[str], key: str, algo: str | None = None, value_before_it_existed: object = None
) -> dict[str, dict[str, list[dict]]]:
    """
    Runs of a study's folders (of one algorithm, if given) grouped as ``{env: {value of args[key]: [run, ...]}}``;
    a run without ``key`` in its args counts as ``value_before_it_existed`` where that is given.
    """
    grouped: dict[str, dict[str, list[dict]]] = defaultdict(lambda: defaultdict(list))
    for folder in folders:
        for env, algos in load_results(folder).items():
            for name, runs in algos.items():
                for run in runs if algo in (None, name) else []:
                    absent = value_before_it_existed is not None and key not in run["args"]
                    grouped[env][value_before_it_existed if absent else run["args"][key]].append(run)
    return grouped


def by_algorithm(grouped: dict[str, dict[str, list[dict]]]) -> dict[str, dict[str, list[dict]]]:
    """A study's runs regrouped as :func:`load_results` groups them, ``{env: {algo: [run, ...]}}``."""
    regrouped: dict[str, dict[str, list[dict]]] = defaultdict(lambda: defaultdict(list))
    for env, variants in grouped.items():
        for runs in variants.values():
            for run in runs:
                regrouped[env][run["algo"]].append(run)
    for algos in regrouped.values():
        for runs in algos.values():
            runs.sort(key=lambda run: (run["seed"], run["_file"]))
    return regrouped


def natural_order(value) -> tuple:
    """Sort key with the numbers in a string read as numbers (``_k5`` before ``_k15``); numbers sort as themselves."""
    if not isinstance(value, str):
        return (value,)
    return tuple((0, int(part), "") if part.isdigit() else (1, 0, part) for part in re.split(r"(\d+)", value) if part)


def table_variants(grouped: dict[str, dict[str, list[dict]]], key: str, planned: dict[str, int] | None = None) -> str:
    """
    Success of each variant at each evaluation: mean ± 95 % t-interval over seeds, per-seed finals, steps to 80 %.

    :param grouped: Runs by env and value of ``key``.
    :param key: The argument the variants differ in.
    :param planned: The variants a grid plans, with its number of seeds: the seeds column says how many of them ran,
        and a planned variant without runs gets a row saying so (per env of ``grouped``).
    :return: The markdown table.
    """
    lines = [
        f"| env | `{key}` | seeds | success at each eval: mean ± 95 % CI (t, over seeds) | final per seed | steps to 80 % |",
        "|---|---|---|---|---|---|",
    ]
    planned = planned or {}
    for env, variants in sorted(grouped.items()):
        for variant in sorted(variants.keys() | planned.keys(), key=natural_order):
            runs = variants.get(variant, [])
            shown = f"`{variant}`" if variant else "(no tag)"
            of_planned = f" of {planned[variant]}" if variant in planned else ""
            if not runs:
                lines.append(f"| {env} | {shown} | 0{of_planned} | not run | - | - |")
                continue
            steps, success = curve_matrix(runs)
            cells = evaluation_cells(steps, success)
            finals = ", ".join(f"{run['curve'][-1]['success_rate']:.2f} (seed {run['seed']})" for run in runs)
            lines.append(
                f"| {env} | {shown} | {len(runs)}{of_planned} | {'; '.join(cells)} | {finals} |"
                f" {steps_to(steps, success, 0.8)} |"
            )
    return "\n".join(lines)


def paired_differences(runs: list[dict], reference: list[dict]) -> tuple[list[int], np.ndarray, np.ndarray]:
    """
    A variant's success minus its reference's, seed by seed, at the evaluations both have.

    :param runs: The variant's runs (one per seed).
    :param reference: The reference variant's runs.
    :return: The seeds both have, the shared evaluation steps (n_points,), the differences (n_seeds, n_points).
    """
    by_seed = {}
    for name, group in (("variant", runs), ("reference", reference)):
        seeds = [run["seed"] for run in group]
        if len(set(seeds)) != len(seeds):
            files = ", ".join(sorted(run["_file"] for run in group))
            raise ValueError(f"the {name} has several runs of one seed ({files}): pair them by hand")
        by_seed[name] = {run["seed"]: success_by_step(run) for run in group}
    seeds = sorted(by_seed["variant"].keys() & by_seed["reference"].keys())
    shared = [set(by_seed[name][seed]) for seed in seeds for name in by_seed]
    steps = np.array(sorted(set.intersection(*shared))) if shared else np.array([], dtype=int)
    differences = np.array(
        [[by_seed["variant"][seed][step] - by_seed["reference"][seed][step] for step in steps] for seed in seeds]
    )
    return seeds, steps, differences.reshape(len(seeds), len(steps))


def table_paired_differences(
    grouped: dict[str, dict[str, list[dict]]], key: str, reference: object, paired_with: dict[object, object | None]
) -> str:
    """
    Each variant against its reference on the same seeds: the mean paired difference in success at each evaluation
    both have, with its 95 % t-interval over the paired seeds (``*`` where the interval leaves out 0, from 3 seeds:
    two seeds that differ by the same amount give an interval of width 0), and each seed's difference at the last one.

    :param grouped: Runs by env and value of ``key``.
    :param key: The argument the variants differ in.
    :param reference: The value of ``key`` the variants are compared with.
    :param paired_with: Variants compared with another value instead (None: with none, no row).
    :return: The markdown table.
    """
    lines = [
        f"| env | `{key}` | reference | paired seeds | success minus the reference's at each eval: mean ± 95 % CI (t, over the"
        " paired seeds; * where it leaves out 0, from 3 seeds) | per seed at the last shared eval |",
        "|---|---|---|---|---|---|",
    ]
    for env, variants in sorted(grouped.items()):
        for variant in sorted(variants, key=natural_order):
            against = paired_with.get(variant, reference)
            if variant == reference or against is None or against not in variants:
                continue
            seeds, steps, differences = paired_differences(variants[variant], variants[against])
            first = f"| {env} | `{variant}` | `{against}` | {len(seeds)} |"
            if not seeds or not len(steps):
                lines.append(f"{first} no seed and evaluation shared | - |")
                continue
            cells = []
            for index, step in enumerate(steps):
                mean, half_width = mean_and_ci(differences[:, index])
                interval = (
                    f" ± {half_width:.2f}{'*' if len(seeds) > 2 and abs(mean) > half_width else ''}" if len(seeds) > 1 else ""
                )
                cells.append(f"{_steps(int(step))}: {round(mean, 2) or 0.0:+.2f}{interval}")  # no "-0.00"
            last = ", ".join(
                f"{round(difference, 2) or 0.0:+.2f} (seed {seed})"
                for seed, difference in zip(seeds, differences[:, -1], strict=True)
            )
            lines.append(f"{first} {'; '.join(cells)} | {last} |")
    return "\n".join(lines)


def table_rerun(reruns: dict[str, dict[str, list[dict]]], earlier: dict[str, dict[str, list[dict]]]) -> str:
    """Each re-run next to the committed run of the same env, algorithm and seed, at the evaluations both have."""
    lines = [
        "| env | seed | evaluation | this run | earlier run | this run's commit | earlier run's file |",
        "|---|---|---|---|---|---|---|",
    ]
    for env, algos in sorted(reruns.items()):
        for algo, runs in sorted(algos.items()):
            for run in runs:
                before = [old for old in earlier.get(env, {}).get(algo, []) if old["seed"] == run["seed"]]
                old_curve = success_by_step(before[0]) if before else {}
                old_file = f"`{before[0]['_file']}`" if before else "none"
                commit = short_commit(run.get("provenance"))
                for point in run["curve"]:
                    old = old_curve.get(point["steps"])
                    old_cell = f"{old:.2f}" if old is not None else "-"
                    lines.append(
                        f"| {env} | {run['seed']} | {_steps(point['steps'])} | {point['success_rate']:.2f} | {old_cell} |"
                        f" {commit} | {old_file} |"
                    )
    return "\n".join(lines)


def _steps(value: int) -> str:
    return f"{value // 1000}k" if value % 1000 == 0 else str(value)


def short_commit(block: dict | None) -> str:
    """The 7-character commit of a provenance block ("unknown" without one)."""
    return ((block or {}).get("commit") or "unknown")[:7]


def package_elsewhere(block: dict) -> str | None:
    """
    Where a run's ``sb3_diffsubgoal`` came from when that was not the checkout of its script (None when it was, or unknown).

    The block's commit is the script's checkout's: such a run's package code is not that commit's. Runs from before
    ``provenance`` refused this case record it only through ``sb3_diffsubgoal_imported_from``, ``command`` and ``cwd``.
    """
    imported_from, cwd, command = block.get("sb3_diffsubgoal_imported_from"), block.get("cwd"), block.get("command")
    scripts = [word for word in shlex.split(command or "") if word.endswith(".py")]
    if imported_from is None or cwd is None or not scripts:
        return None
    script_checkout = (Path(cwd) / scripts[0]).parent.parent  # benchmarks/<script>.py
    return None if Path(imported_from).parent == script_checkout else imported_from


def provenance_cell(block: dict | None) -> str:
    """A result's provenance in a few words: short commit, dirty flag, date or how it was reconstructed."""
    if not block:
        return "**none**"
    commit = short_commit(block)
    if block.get("recorded") == "at run time":
        dirty = " (dirty tree)" if block.get("dirty") else ""
        package = package_elsewhere(block)
        other_package = f" (scripts only: package imported from {package}, its commit not recorded)" if package else ""
        date, cpus, load = block.get("date_utc"), block.get("cpu_count"), block.get("other_load")
        return f"{commit}{dirty}{other_package}, {date}, {cpus} CPUs, other load: {load}"
    return f"{commit}, {block.get('recorded')}"


def run_provenance_cell(run: dict) -> str:
    """A training result's provenance cell; for a resumed run, also the commits of the processes before each resume."""
    cell = provenance_cell(run.get("provenance"))
    resumed_at = run.get("resumed_at") or []
    if not resumed_at:
        return cell
    earlier = run.get("earlier_provenance") or [None] * len(resumed_at)
    starts = [0, *resumed_at[:-1]]
    parts = [f"{_steps(start)}-{_steps(end)}: {short_commit(block) if block else 'not recorded'}"
             for start, end, block in zip(starts, resumed_at, earlier, strict=True)]  # fmt: skip
    return f"{cell}; from {_steps(resumed_at[-1])} (before that, {', '.join(parts)})"


def table_runs(grouped: dict[str, dict[str, list[dict]]]) -> str:
    lines = [
        "| result file | env | algorithm | seed | online steps (eval every) | success at each eval | provenance |",
        "|---|---|---|---|---|---|---|",
    ]
    for env, algos in sorted(grouped.items()):
        for algo, runs in sorted(algos.items()):
            for run in runs:
                curve = " ".join(f"{point['success_rate']:.2f}" for point in run["curve"])
                budget = f"{_steps(run['args']['steps'])} ({_steps(run['args']['eval_freq'])})"
                lines.append(
                    f"| `{run['_file']}` | {env} | {LABELS.get(algo, algo)} | {run['seed']} | {budget} | {curve} |"
                    f" {run_provenance_cell(run)} |"
                )
    return "\n".join(lines)


def table_commands(grouped: dict[str, dict[str, list[dict]]]) -> str:
    lines = ["```bash"]
    for _env, algos in sorted(grouped.items()):
        for _algo, runs in sorted(algos.items()):
            for run in runs:
                block = run.get("provenance") or {}
                if block.get("command"):
                    lines += [f"# {run['_file']}: recorded command", block["command"]]
                elif block.get("equivalent_command"):
                    note = f"# {run['_file']}: not recorded; equivalent command rebuilt from its args"
                    lines += [note, block["equivalent_command"]]
                else:
                    lines += [f"# {run['_file']}: no command recorded"]
    lines.append("```")
    return "\n".join(lines)


def table_timing(result: dict) -> str:
    lines = ["| | ms per online env step (median) | all repeats |", "|---|---|---|"]
    for name in ("sac_her", "diffsubgoal"):
        runs = ", ".join(f"{value:.1f}" for value in result[name]["all_ms"])
        lines.append(f"| {LABELS[name]} | {result[name]['ms_per_step']:.1f} | {runs} |")
    lines.append(f"| ratio | {result['ratio_diffsubgoal_over_sac_her']:.2f}x | |")
    if all("profile" in result[name] for name in ("sac_her", "diffsubgoal")):
        profiles = {name: result[name]["profile"] for name in ("sac_her", "diffsubgoal")}
        parts = sorted({part for profile in profiles.values() for part in profile["parts_ms"]})
        lines += ["", "| part of an env step (instrumented run) | SB3 SAC+HER (ms) | DiffSubgoal (ms) |", "|---|---|---|"]
        for part in sorted(parts, key=lambda part: -profiles["diffsubgoal"]["parts_ms"].get(part, 0.0)):
            cells = [
                f"{profiles[name]['parts_ms'][part]:.2f}" if part in profiles[name]["parts_ms"] else "-" for name in profiles
            ]
            lines.append(f"| {part} | {cells[0]} | {cells[1]} |")
        totals = [f"**{profile['instrumented_ms_per_step']:.1f}**" for profile in profiles.values()]
        lines.append(f"| **instrumented step** | {totals[0]} | {totals[1]} |")
    lines.append(f"\nProvenance: {provenance_cell(result.get('provenance'))}")
    return "\n".join(lines)


def table_pretrain_timing(result: dict) -> str:
    sizes = result["config"]["sizes"]
    lines = [
        "| code | size | median ms per pretraining update | repeats (medians, ms) | speed-up vs the baseline |",
        "|---|---|---|---|---|",
    ]
    for name, by_size in result["results"].items():
        for size, row in by_size.items():
            speedups = ", ".join(f"{value:.2f}x" for key, value in row.items() if key.startswith("speedup_vs"))
            repeats = ", ".join(f"{value:.1f}" for value in row["repeats_ms"])
            label = f"{size} (V {'x'.join(map(str, sizes[size]['value_net_arch']))}, batch {sizes[size]['batch_size']})"
            lines.append(f"| {name} | {label} | {row['median_ms_per_update']:.1f} | {repeats} | {speedups or '-'} |")
    lines.append(f"\nProvenance: {provenance_cell(result.get('provenance'))}")
    return "\n".join(lines)


def table_readme_example(result: dict) -> str:
    minutes, seconds = divmod(round(result["wall_seconds"]), 60)
    return "\n".join(
        [
            "| env | wall time of the example | success rate (deterministic) | episodes | provenance |",
            "|---|---|---|---|---|",
            f"| {result['env_id']} | {minutes} min {seconds} s | {result['success_rate']:.2f} | {result['eval_episodes']} |"
            f" {provenance_cell(result.get('provenance'))} |",
        ]
    )


def table_rnd_ablation(result: dict) -> str:
    steps = [point["steps"] for point in result["runs"][0]["curve"]]
    header = " | ".join(f"{_steps(step)} steps" for step in steps)
    lines = [f"| rnd_coef | seed | {header} |", "|---|---|" + "---|" * len(steps)]
    by_coef: dict[float, list[list[float]]] = defaultdict(list)
    for run in result["runs"]:
        values = [point["success_rate"] for point in run["curve"]]
        by_coef[run["rnd_coef"]].append(values)
        lines.append(f"| {run['rnd_coef']} | {run['seed']} | " + " | ".join(f"{value:.2f}" for value in values) + " |")
    for coef, curves in by_coef.items():
        length = min(len(curve) for curve in curves)
        mean = np.mean([curve[:length] for curve in curves], axis=0)
        lines.append(f"| **mean {coef}** | {len(curves)} seeds | " + " | ".join(f"{value:.2f}" for value in mean) + " |")
    return "\n".join(lines)


def table_quickstart(result: dict) -> str:
    minutes, seconds = divmod(round(result["wall_seconds"]), 60)
    args = result["quickstart_args"]
    return "\n".join(
        [
            "| env | dataset steps | pretraining steps | online steps | success rate | episodes | wall time | provenance |",
            "|---|---|---|---|---|---|---|---|",
            f"| {args['env']} | {args['dataset_steps']:,} | {args['pretrain_steps']:,} | {args['steps']:,} |"
            f" {result['success_rate']:.2f} | {args['eval_episodes']} | {minutes} min {seconds} s |"
            f" {provenance_cell(result.get('provenance'))} |",
        ]
    )


def table_subgoal_validity(results: list[dict]) -> str:
    """
    :param results: Result files of ``benchmarks/subgoal_validity.py``.
    :return: One row per checked model, named by its file and the folder it is in; where the subgoals lead (BFS
        cells to the goal, against the state's) for the files that measured it.
    """

    def leads(shares: dict | None) -> str:
        if shares is None:
            return "not measured"
        return " / ".join(f"{shares[f'subgoals_{kind}']:.0%}" for kind in ("nearer", "as_near", "farther", "in_walls"))

    lines = [
        "| model | env | (state, goal) pairs | subgoals in free cells | median distance state to subgoal |"
        " median distance state to goal | subgoal's cell nearer / as near / farther / wall | the same for the data's"
        " state k steps on |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for result in results:
        model = "/".join(Path(result["args"]["model"]).parts[-2:])
        measured = "subgoals_nearer" in result
        lines.append(
            f"| `{model}` | {result['env']} | {result['n']} | {result['subgoals_in_free_cells']:.1%} |"
            f" {result['median_distance_state_to_subgoal']:.2f} | {result['median_distance_state_to_goal']:.2f} |"
            f" {leads(result if measured else None)} | {leads(result.get('data_k_steps_ahead'))} |"
        )
    return "\n".join(lines)


def table_subgoal_oracle(results: list[dict]) -> str:
    """
    One row per (env, seed): the low level's success under each high level (with, in brackets, the steps per cell of
    its successful episodes; "n/a" where a run did not try that high level), and how V ranks maze distances.
    """
    high_levels = list(dict.fromkeys(name for result in results for name in result["success"]))
    near = next(key for key in results[0]["value_ranking"] if key.startswith("spearman_pairs_within"))
    near_label = near.removeprefix("spearman_pairs_").replace("_", " ")
    lines = [
        "| model | env | seed | pretraining updates | online steps | episodes | "
        + " | ".join(high_levels)
        + " | V Spearman, all pairs |"
        f" V Spearman, {near_label} | V plateau (mean V, 5 farthest) | provenance |",
        "|---|---|---|---|---|---|" + "---|" * len(high_levels) + "---|---|---|---|",
    ]
    for result in results:
        ranking = result["value_ranking"]
        by_distance = ranking["mean_value_by_cell_distance"]
        plateau = np.mean([by_distance[key] for key in sorted(by_distance, key=int)[-5:]])
        steps = result.get("steps_per_cell", {})
        success = " | ".join(
            f"{result['success'][name]:.2f}" + (f" ({steps[name]:.0f})" if name in steps else "")
            if name in result["success"]
            else "n/a"
            for name in high_levels
        )
        model = "/".join(Path(result["args"]["model"]).parts[-2:])
        lines.append(
            f"| `{model}` | {result['env']} | {result['seed']} | {result.get('pretrain_steps', 'not recorded')} |"
            f" {result['model_steps']:,} |"
            f" {result['episodes']} | {success} |"
            f" {ranking['spearman_all_pairs']:.2f} | {ranking[near]:.2f} | {plateau:.1f} |"
            f" {provenance_cell(result.get('provenance'))} |"
        )
    return "\n".join(lines)


def flip_rate(counts: dict) -> str:
    """An ``ant_flips.py`` flip rate per 1000 upright steps, or "-" where the file is from before it was counted."""
    rate = counts.get("flips_per_1000_upright_steps")
    return "-" if rate is None else f"{rate:.1f}"


def ant_flips_model_cells(result: dict) -> str:
    """An ``ant_flips.py`` file's model (the last three parts of its path) and action scale, as two table cells."""
    return f"`{'/'.join(Path(result['args']['model']).parts[-3:])}` | {result.get('action_scale', 1.0):g}"


def table_ant_flips(results: list[dict]) -> str:
    """One row per ``benchmarks/ant_flips.py`` file: how often the model's ant flipped in its evaluation episodes."""
    lines = [
        "| model | action scale | algorithm | env | seed | online steps | episodes | success | episodes with a flip |"
        " flipped at the end | median first flip (step) | steps flipped | mean \\|action\\| (agent's) |"
        " median metres from start | training steps ending flipped | flips per 1000 upright steps: evaluation / training |"
        " provenance |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for result in results:
        first_flip, algo, training = result["median_first_flip_step"], result["model_algo"], result.get("training_steps")
        trained = (
            "not measured" if training is None else f"{training['share_flipped']:.2f} of {training['online_transitions']:,}"
        )
        lines.append(
            f"| {ant_flips_model_cells(result)} | {LABELS.get(algo, algo)} | {result['env']} | {result['seed']}"
            f" | {result['model_steps']:,} | {len(result['episodes'])} |"
            f" {result['success_rate']:.2f} | {result['episodes_with_a_flip']:.2f} | {result['episodes_flipped_at_end']:.2f} |"
            f" {'none' if first_flip is None else f'{first_flip:.0f}'} | {result['share_of_steps_flipped']:.2f} |"
            f" {result['mean_abs_action']:.2f} | {result['median_metres_from_start']:.1f} | {trained} |"
            f" {flip_rate(result)} / {flip_rate(training or {})} | {provenance_cell(result.get('provenance'))} |"
        )
    return "\n".join(lines)


def table_guidance_around_flips(results: list[dict]) -> str:
    """One row per ``ant_flips.py`` file whose replay buffer held DiffSubgoal's guidance rewards: their means."""
    lines = [
        "| model | action scale | online steps | guidance reward r_i: upright steps | flips | 10 steps before a flip |"
        " flipped steps | transitions with r_i |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for result in results:
        paid = (result.get("training_steps") or {}).get("guidance_reward")
        if paid is None:
            continue
        means = [paid[key] for key in ("upright_steps", "flips", "10_steps_before_a_flip", "flipped_steps")]
        lines.append(
            f"| {ant_flips_model_cells(result)} | {result['model_steps']:,} | "
            + " | ".join("-" if mean is None else f"{mean:+.3f}" for mean in means)
            + f" | {paid['rows_with_a_reward']:,} |"
        )
    return "\n".join(lines)


def table_object_motion(results: list[dict]) -> str:
    """One row per ``benchmarks/object_motion.py`` file: did the Fetch agent move the object in its evaluation episodes."""
    lines = [
        "| algorithm | env | seed | online steps | episodes | success | goal met at the reset | object moved > 2 cm |"
        " object lifted > 2 cm | median closest gripper-object distance (cm) | steps whose subgoal was met already |"
        " median subgoal distance from the achieved goal (cm) | steps whose subgoal puts the gripper nearer the object |"
        " provenance |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for result in sorted(results, key=lambda result: (label_order(result["model_algo"]), result["seed"])):
        algo, met, distance = result["model_algo"], result["share_of_steps_subgoal_met"], result["median_subgoal_distance"]
        nearer = result.get("share_of_steps_subgoal_gripper_nearer")  # GripperInGoal's subgoals only
        lines.append(
            f"| {LABELS.get(algo, algo)} | {result['env']} | {result['seed']} | {result['model_steps']:,} |"
            f" {len(result['episodes'])} | {result['success_rate']:.2f} | {result['met_at_reset']:.2f} |"
            f" {result['episodes_object_moved']:.2f} | {result['episodes_object_lifted']:.2f} |"
            f" {100 * result['median_closest_gripper_to_object']:.1f} | {'-' if met is None else f'{met:.2f}'} |"
            f" {'-' if distance is None else f'{100 * distance:.1f}'} | {'-' if nearer is None else f'{nearer:.2f}'} |"
            f" {provenance_cell(result.get('provenance'))} |"
        )
    return "\n".join(lines)


def kitchen_file_order(result: dict) -> tuple:
    """``kitchen_tasks.py`` files by algorithm, seed, subgoal step k and goal-reached radius (DiffSubgoal's), online steps."""
    algo, seed, k = label_order(result["model_algo"]), result["seed"], result.get("subgoal_steps") or 0
    return algo, seed, k, result.get("goal_threshold") or 0.0, result.get("model_steps", 0)


def subgoal_settings(result: dict) -> str:
    """
    A ``kitchen_tasks.py`` file's k, with its model's goal-reached radius where it has one and whether its goals hold
    the end effector (its recorded command has ``--gripper-in-goal``); "-" without subgoals.
    """
    k, threshold = result.get("subgoal_steps"), result.get("goal_threshold")
    settings = "-" if not k else str(k) if threshold is None else f"{k}, reached: L2 <= {threshold}"
    return f"{settings}, end effector in goal" if k and end_effector_goal(result) else settings


def end_effector_goal(result: dict) -> bool:
    """Whether a ``kitchen_tasks.py`` file's model has the end effector in its goals (its command's ``--gripper-in-goal``)."""
    return "--gripper-in-goal" in ((result.get("provenance") or {}).get("command") or "").split()


def table_kitchen_tasks(results: list[dict]) -> str:
    """
    One row per ``benchmarks/kitchen_tasks.py`` file, and one for its prior data (once per seed's data): per kitchen
    task, the share of the episodes that did it at the end / at any step / moved its object.
    """
    tasks = list(results[0]["per_task"])
    lines = [
        "| episodes of | seed | k | online steps | episodes | mean tasks done at the end | median arm joint travel (rad) | "
        + " | ".join(f"{task}: done at end / at any step / object moved" for task in tasks)
        + " | provenance |",
        "|---|---|---|---|---|---|---|" + "---|" * len(tasks) + "---|",
    ]

    def row(name: str, seed: int, k: object, steps: str, episodes: int, counts: dict, provenance: str) -> str:
        shares = [counts["per_task"][task] for task in tasks]
        cells = " | ".join(
            f"{share['episodes_done_at_end']:.2f} / {share['episodes_done_at_any_step']:.2f} /"
            f" {share['episodes_object_moved']:.2f}"
            for share in shares
        )
        return (
            f"| {name} | {seed} | {k} | {steps} | {episodes} | {counts['mean_tasks_done_at_end']:.2f} |"
            f" {counts['median_largest_arm_joint_travel']:.2f} | {cells} | {provenance} |"
        )

    data_shown = set()
    for result in sorted(results, key=kitchen_file_order):
        algo, provenance = result["model_algo"], provenance_cell(result.get("provenance"))
        steps, k = f"{result['model_steps']:,}", subgoal_settings(result)
        lines.append(row(LABELS.get(algo, algo), result["seed"], k, steps, len(result["episodes"]), result, provenance))
        data = result.get("dataset")
        same_data = data and (result["seed"], json.dumps(data["per_task"], sort_keys=True))
        if data and same_data not in data_shown:
            data_shown.add(same_data)
            lines.append(row("its prior data", result["seed"], "-", "-", data["episodes"], data, provenance))
    return "\n".join(lines)


def table_kitchen_subgoals(results: list[dict]) -> str:
    """
    One row per ``benchmarks/kitchen_tasks.py`` file of a model that pursues subgoals, and one for the targets its
    prior data give its high level (the state k steps ahead; once per seed, k and goal-reached test): the share of
    steps whose subgoal the state meets already (the env's test, and the model's own L2 radius where it has one), the
    share whose subgoal is the env's goal, and per task the share whose subgoal moves that task's object.
    """
    rows = [result for result in results if result.get("subgoals")]
    tasks = list(rows[0]["subgoals"]["share_asks_to_move"]) if rows else []
    lines = [
        "| subgoals of | seed | k | goal-reached test | online steps | steps whose subgoal is met already |"
        " met already by the model's test | steps whose subgoal is the env's goal | "
        + " | ".join(f"steps whose subgoal moves the {task}" for task in tasks)
        + " |",
        "|---|---|---|---|---|---|---|---|" + "---|" * len(tasks),
    ]

    def row(name: str, seed: int, k: object, test: str, steps: str, shares: dict) -> str:
        moves = " | ".join(f"{shares['share_asks_to_move'][task]:.3f}" for task in tasks)
        at_goal = f"{shares['share_at_goal']:.3f}" if "share_at_goal" in shares else "-"
        by_model = f"{shares['share_met_by_goal_threshold']:.3f}" if "share_met_by_goal_threshold" in shares else "-"
        met = shares["share_met_already"]
        return f"| {name} | {seed} | {k} | {test} | {steps} | {met:.3f} | {by_model} | {at_goal} | {moves} |"

    data_shown = set()
    for result in sorted(rows, key=kitchen_file_order):
        algo, data, k = result["model_algo"], result.get("dataset") or {}, result.get("subgoal_steps", "-")
        threshold = result.get("goal_threshold")
        test = ("env's" if threshold is None else f"L2 <= {threshold}") + (
            ", end effector in goal" if end_effector_goal(result) else ""
        )
        steps = f"{result['model_steps']:,}"
        lines.append(row(LABELS.get(algo, algo), result["seed"], k, test, steps, result["subgoals"]))
        if data.get("subgoals") and (result["seed"], k, test) not in data_shown:  # once per seed's data, k, test
            data_shown.add((result["seed"], k, test))
            lines.append(row("its prior data, the state k steps ahead", result["seed"], k, test, "-", data["subgoals"]))
    return "\n".join(lines)


def table_kitchen_values(results: list[dict]) -> str:
    """
    One row per ``benchmarks/kitchen_tasks.py`` file with V over its prior data (files of one seed and k with the same
    numbers once): mean V(s, g) by tasks done, and the high level's mean advantage V(s_{t+k}, g) - V(s_t, g) by how
    the tasks done change over the k steps.
    """
    rows = [result for result in results if (result.get("dataset") or {}).get("values")]
    lines = [
        "| V of | seed | k | mean V(s, g) at 0 / 1 / 2 / 3 / 4 tasks done (states) |"
        " mean V(s_{t+k}, g) - V(s_t, g) when the tasks done fall / stay / rise (pairs) |",
        "|---|---|---|---|---|",
    ]

    def means(entries: dict, keys: list[str], count_name: str) -> str:
        return " / ".join(
            f"{entries[key]['mean']:+.2f} ({entries[key][count_name]:,})" if key in entries else "-" for key in keys
        )

    shown = set()
    for result in sorted(rows, key=kitchen_file_order):
        values = result["dataset"]["values"]
        same = (result["seed"], subgoal_settings(result), json.dumps(values, sort_keys=True))
        if same in shown:  # another model of the seed and k with the same V (V is not trained online by default)
            continue
        shown.add(same)
        by_done = means(values["value_by_tasks_done"], [str(count) for count in range(5)], "states")
        by_change = means(values["advantage_by_change"], ["fall", "stay", "rise"], "pairs")
        label = LABELS.get(result["model_algo"], result["model_algo"])
        lines.append(f"| {label} | {result['seed']} | {subgoal_settings(result)} | {by_done} | {by_change} |")
    return "\n".join(lines)


def table_guidance_and_approach(results: list[dict]) -> str:
    """One row per ``object_motion.py --replay-buffer`` file: what DiffSubgoal's guidance reward paid for approaching."""
    rows = [result for result in results if result.get("training_steps")]
    bands = list(rows[0]["training_steps"]["correlation_with_distance_closed"]) if rows else []
    lines = [
        "| algorithm | seed | online transitions | subgoal met already | mean r_i: subgoal met / not met |"
        " mean r_i, subgoal not met: gripper approaching / moving away |"
        + "".join(f" corr(r_i, distance closed), gripper {band} away (transitions) |" for band in bands),
        "|---|---|---|---|---|---|" + "---|" * len(bands),
    ]

    def signed(value: float | None) -> str:
        return "-" if value is None else f"{value:+.4f}"

    def correlation_cell(entry: dict) -> str:
        correlation = entry["correlation"]
        return f"{'-' if correlation is None else f'{correlation:+.2f}'} ({entry['transitions']:,})"

    for result in sorted(rows, key=lambda result: result["seed"]):
        paid = result["training_steps"]
        correlations = paid["correlation_with_distance_closed"]
        lines.append(
            f"| {LABELS.get(result['model_algo'], result['model_algo'])} | {result['seed']} | {paid['online_transitions']:,} |"
            f" {paid['share_subgoal_met']:.2f} | {signed(paid['mean_reward']['subgoal_met'])} /"
            f" {signed(paid['mean_reward']['subgoal_not_met'])} | {signed(paid['mean_reward_when_not_met']['approaching'])} /"
            f" {signed(paid['mean_reward_when_not_met']['moving_away'])} |"
            + "".join(f" {correlation_cell(correlations[band])} |" for band in bands)
        )
    return "\n".join(lines)


# section name: (result file glob, renderer) for results that are not training runs
OTHER_SECTIONS = {
    "timing": ("timing_*.json", table_timing),
    "pretrain_timing": ("pretrain_timing.json", table_pretrain_timing),
    "readme_example": ("readme_example.json", table_readme_example),
    "rnd_ablation": ("rnd_ablation.json", table_rnd_ablation),
    "quickstart": ("quickstart.json", table_quickstart),
}
# section name: (result file glob, renderer of all its files in one table)
OTHER_TABLES = {
    "subgoal_oracle": ("subgoal_oracle_*.json", table_subgoal_oracle),
    "subgoal_validity": ("subgoal_validity_*.json", table_subgoal_validity),
    # the high level of the 10k- and 40k-update Large models (benchmarks/subgoal_validity.py on their checkpoints)
    "subgoal_validity_pretrain": ("pointmaze_large_pretrain/subgoal_validity_*.json", table_subgoal_validity),
    # the high level of the Ultra cells (k = 50 and k = 25)
    "subgoal_validity_ultra": ("pointmaze_ultra*/subgoal_validity_*.json", table_subgoal_validity),
    # the seed-0 Ultra model's high level trained on offline, low level frozen (benchmarks/pretrain_more.py)
    "subgoal_oracle_ultra_pretrain_more": ("pointmaze_ultra_pretrain_more*/subgoal_oracle_*.json", table_subgoal_oracle),
    # the high level of the k-ablation's trained cells (files named subgoal_validity_k<k, 3 digits>_seed<seed>.json)
    "subgoal_validity_k": ("ablations_medium/subgoal_validity_*.json", table_subgoal_validity),
    # the high level of the AntMaze cells (benchmarks/subgoal_validity.py on their checkpoints)
    "subgoal_validity_antmaze": ("antmaze*/subgoal_validity_*.json", table_subgoal_validity),
    # how often AntMaze agents' ants flip in their evaluation episodes (benchmarks/ant_flips.py on cell checkpoints)
    "ant_flips": ("antmaze*/ant_flips_*.json", table_ant_flips),
    # what DiffSubgoal's stored guidance rewards paid around its ants' flips (ant_flips.py --replay-buffer)
    "ant_flips_guidance": ("antmaze*/ant_flips_*.json", table_guidance_around_flips),
    # whether FetchPickAndPlace agents touched the object (benchmarks/object_motion.py on the cells' final models)
    "object_motion": ("fetchpickandplace/object_motion_*.json", table_object_motion),
    # what DiffSubgoal's guidance reward paid its low level for approaching the object (object_motion.py --replay-buffer)
    "object_motion_guidance": ("fetchpickandplace/object_motion_*.json", table_guidance_and_approach),
    "kitchen_tasks": ("kitchen/kitchen_tasks_*.json", table_kitchen_tasks),
    # what the DiffSubgoal models' subgoals asked of the kitchen's objects, beside their data's k-step targets
    "kitchen_subgoals": ("kitchen/kitchen_tasks_*.json", table_kitchen_subgoals),
    # what their V says of their data's states and of the high level's k-step targets
    "kitchen_values": ("kitchen/kitchen_tasks_*.json", table_kitchen_values),
}


# Studies of one DiffSubgoal option: section name -> (results subfolder, the argument that differs between runs)
@dataclass(frozen=True)
class Study:
    """Runs that differ in one argument: where they are, the argument, and the algorithm (None: every one)."""

    folders: tuple[str, ...]
    key: str
    algo: str | None = None
    # (figure name, values of ``key`` in the order drawn), one figure each; none: one figure of every value
    figures: tuple[tuple[str, tuple], ...] = ()
    # the benchmarks/grid.py grid that plans these runs (``key`` "tag"): its table lists every variant of the grid
    grid: str | None = None
    # the envs it is about (its folders may hold others); none: every env of its folders
    envs: tuple[str, ...] = ()
    # a tag without _k<N> whose runs join the success-against-k figure at their subgoal_steps (a copied reference)
    k_reference: str | None = None
    # the value of ``key`` in runs recorded before train.py had the argument (none: every run must have it)
    value_before_it_existed: object = None
    # the value of ``key`` the others are paired with, seed by seed, in a table of differences (none: no such table),
    # and the values paired with another one instead (or, as None, with none)
    reference: object = None
    paired_with: tuple[tuple[object, object | None], ...] = ()

    def load(self, results: str) -> dict[str, dict[str, list[dict]]]:
        folders = [os.path.join(results, folder) for folder in self.folders]
        grouped = load_variant_results(folders, self.key, self.algo, self.value_before_it_existed)
        return {env: variants for env, variants in grouped.items() if not self.envs or env in self.envs}

    def planned(self) -> dict[str, int]:
        """
        :return: The variants of the grid that plans these runs, by tag, with its number of seeds; none without
            ``grid``.
        """
        if self.grid is None:
            return {}
        here = str(Path(__file__).resolve().parent)  # grid.py (and the train.py it imports) are scripts beside this one
        sys.path.insert(0, here)
        try:
            from grid import GRIDS  # here, not at the top: it imports train.py and Optuna, which only this table needs
        finally:
            sys.path.remove(here)

        grid = GRIDS[self.grid]
        return {f"_{name}": len(grid.seeds) for name, _ in grid.variants}

    def label(self, value) -> str:
        """A curve's label: the tag without its underscore (``k5``; ``default`` for no tag), else ``key=value``."""
        return (value.lstrip("_") or "default") if self.key == "tag" else f"{self.key}={value}"

    def figure_groups(self, variants: dict[str, list[dict]]) -> dict[str, dict[str, list[dict]]]:
        """
        :param variants: One env's runs by value of ``key``.
        :return: The runs of each figure by curve label, in the figure's order; a figure with fewer than two of its
            values in ``variants`` is left out. Without ``figures``: one figure, named ``""``, of every value.
        """
        if not self.figures:
            return {"": {self.label(value): runs for value, runs in variants.items()}}
        groups = {}
        for name, values in self.figures:
            present = {self.label(value): variants[value] for value in values if value in variants}
            if len(present) > 1:
                groups[name] = present
        return groups


STUDIES = {
    "guidance_goal": Study(("guidance_goal",), "guidance_goal"),
    # DiffSubgoal's pretraining budget on Large: the 10k-update cells of the comparison and the 40k-update ones
    "pretrain_large": Study(("pointmaze_large", "pointmaze_large_pretrain"), "pretrain_steps", "diffsubgoal"),
    # DiffSubgoal's subgoal step on Ultra: the comparison's k = 50 cells and grid pointmaze_ultra_k25's k = 25 ones
    "ultra_subgoal_steps": Study(("pointmaze_ultra", "pointmaze_ultra_k25"), "subgoal_steps", "diffsubgoal"),
    # DiffSubgoal's pretraining budget on Ultra: the comparison's 40k-update cells and grid pointmaze_ultra_pretrain's 100k
    "ultra_pretrain_steps": Study(("pointmaze_ultra", "pointmaze_ultra_pretrain"), "pretrain_steps", "diffsubgoal"),
    # The ablations grid (benchmarks/grid.py ablations_medium, run with --results benchmarks/results/ablations_medium):
    # one row and curve per variant, named by its result tag; the grid's variants that did not run get a row too
    "ablations_medium": Study(
        ("ablations_medium",),
        "tag",
        "diffsubgoal",
        grid="ablations_medium",
        reference="_k25",
        paired_with=(("_goal_6_6", None), ("_unsuccess_6_6", "_goal_6_6")),  # both on the one goal cell (6, 6)
        figures=(  # the reference is k = 25 (the default); the k-ablation has its own figure (plot_subgoal_steps)
            ("switches", ("_k25", "_no_subgoals", "_no_guidance", "_neither")),  # the paper's Fig. 10
            ("data", ("_k25", "_mini", "_incomplete", "_noisy")),
            ("unsuccess", ("_goal_6_6", "_unsuccess_6_6")),  # both on the one goal cell (6, 6)
            ("rnd", ("_k25", "_rnd_0.1")),
        ),
    ),
    # The same method ablations on FetchReach (grid ablations_fetchreach, --results
    # benchmarks/results/ablations_fetchreach): the reference is k = 15, FetchReach's setting in the paper-envs grid
    "ablations_fetchreach": Study(
        ("ablations_fetchreach",),
        "tag",
        "diffsubgoal",
        grid="ablations_fetchreach",
        reference="_k15",
        figures=(("switches", ("_k15", "_no_subgoals", "_no_guidance", "_neither")),),
    ),
    # The same ablations on the shipped FetchReach settings (grid ablations_fetchreach_tuned, --results
    # benchmarks/results/ablations_fetchreach_tuned), whose folder also holds copies of its reference cells from
    # fetchreach_normalized: k = 15 (normalized_gamma095_lr1e-3) and neither (neither_normalized_gamma095_lr1e-3)
    "ablations_fetchreach_tuned": Study(
        ("ablations_fetchreach_tuned",),
        "tag",
        "diffsubgoal",
        grid="ablations_fetchreach_tuned",
        k_reference="_normalized_gamma095_lr1e-3",
        reference="_normalized_gamma095_lr1e-3",
        figures=(
            ("subgoal_steps", ("_k5", "_normalized_gamma095_lr1e-3", "_k50")),
            (
                "switches",
                ("_normalized_gamma095_lr1e-3", "_no_subgoals", "_no_guidance", "_neither_normalized_gamma095_lr1e-3"),
            ),
        ),
    ),
    # The data-quality and RND ablations on FetchReach at the shipped settings (grid ablations_fetchreach_data, --results
    # benchmarks/results/ablations_fetchreach_data), whose folder also holds copies of the reference cells, the
    # shipped settings' k = 15 (fetchreach_normalized's normalized_gamma095_lr1e-3)
    "ablations_fetchreach_data": Study(
        ("ablations_fetchreach_data",),
        "tag",
        "diffsubgoal",
        grid="ablations_fetchreach_data",
        reference="_normalized_gamma095_lr1e-3",
        figures=(
            ("data", ("_normalized_gamma095_lr1e-3", "_mini", "_incomplete", "_noisy")),
            ("rnd", ("_normalized_gamma095_lr1e-3", "_rnd_0.1")),
        ),
    ),
    # The low level's input normalisation on FetchReach (grid fetchreach_normalized, --results
    # benchmarks/results/fetchreach_normalized) against the paper-envs DiffSubgoal cells (no tag: "default")
    "normalize_low_level": Study(
        ("paper_envs", "fetchreach_normalized"), "tag", "diffsubgoal", grid="fetchreach_normalized", envs=("FetchReach-v4",)
    ),
    # The same on SawyerReach (grid sawyerreach_tuned, --results benchmarks/results/sawyerreach_tuned)
    "normalize_low_level_sawyerreach": Study(
        ("paper_envs", "sawyerreach_tuned"), "tag", "diffsubgoal", grid="sawyerreach_tuned", envs=("SawyerReach-v1",)
    ),
    # AntMaze UMaze's ant at full and at 0.6 of its torque (benchmarks/train.py --action-scale), per algorithm; DiffSubgoal by
    # tag, which also says how its training episodes ended at a flip
    "antmaze_scale_sac_her": Study(("antmaze_scale",), "action_scale", "sac_her", value_before_it_existed=1.0),
    "antmaze_scale_diffsubgoal": Study(("antmaze_scale",), "tag", "diffsubgoal"),  # _scale0.6, _scale0.6_terminate
    # V's and the subgoal policy's pretraining counts apart on Large (grid pointmaze_large_split_pretrain, run with
    # --results benchmarks/results/pointmaze_large_split_pretrain); its references are the pretrain_large study's
    "split_pretrain_large": Study(
        ("pointmaze_large_split_pretrain",), "tag", "diffsubgoal", grid="pointmaze_large_split_pretrain"
    ),
}


# Side-by-side comparisons of algorithms, one table and figure per env: section prefix -> results subfolder
COMPARISONS = {
    "paper_envs": "paper_envs",
    "no_dataset": "no_dataset",
    "sac_her_zoo": "fetchreach_sac_her_zoo",
    # SB3 SAC+HER with VecNormalize through rl-zoo3's train (benchmarks/zoo: its FetchReach recipe on SawyerReach, the
    # harness's settings plus VecNormalize on PointMaze Medium) beside copies of the harness's cells
    "zoo_recipe": "zoo_recipes",
    "no_subgoals": "fetchreach_no_subgoals",
    "maze": "pointmaze_large",
    "ultra": "pointmaze_ultra",
    "pick_and_place": "fetchpickandplace",
    "kitchen": "kitchen",
}

# Study folders whose DiffSubgoal rows are the shipped settings (FetchReach, SawyerReach) or a larger pretraining
# budget (Large), for the overview beside the comparisons
OVERVIEW_STUDY_FOLDERS = ("fetchreach_normalized", "sawyerreach_tuned", "pointmaze_large_pretrain")

# Re-runs of committed runs with newer code: section name -> results subfolder
RERUNS = {"learning_unchanged": "unchanged"}


def env_section(env: str, envs: Sequence[str] = ()) -> str:
    """
    Section name of an env's table: ``PointMaze_UMaze-v3`` -> ``pointmaze_umaze``; with the version
    (``sawyerreach_v1``) when another env of ``envs`` has the same name in another version.
    """

    def base(name: str) -> str:
        return re.sub(r"[^a-z0-9]+", "_", re.sub(r"-v\d+$", "", name).lower()).strip("_")

    if sum(base(other) == base(env) for other in envs) > 1:
        return re.sub(r"[^a-z0-9]+", "_", env.lower()).strip("_")
    return base(env)


def study_tables(name: str, study: Study, folder: str) -> dict[str, str]:
    """
    A study's tables: its variants with their runs, and (with a reference) the paired differences, as ``{name}`` and
    ``{name}_paired``; none without runs.
    """
    variants = study.load(folder)
    if not variants:
        return {}
    tables = {name: table_variants(variants, study.key, study.planned()) + "\n\n" + table_runs(by_algorithm(variants))}
    if study.reference is not None:
        paired = table_paired_differences(variants, study.key, study.reference, dict(study.paired_with))
        tables[f"{name}_paired"] = paired
    return tables


def sections(folder: str) -> dict[str, str]:
    """
    Every table that the result files in ``folder`` give, by section name.

    :param folder: The results folder.
    :return: ``{section name: markdown}``
    """
    grouped = load_results(folder)
    out = {"runs": table_runs(grouped), "commands": table_commands(grouped), "overview": table_overview(folder)}
    for env, algos in sorted(grouped.items()):
        out[env_section(env, sorted(grouped))] = table_env(env, algos)
    for name, study in STUDIES.items():
        out.update(study_tables(name, study, folder))
    for prefix, subfolder in COMPARISONS.items():
        compared = load_results(os.path.join(folder, subfolder))
        for env, algos in sorted(compared.items()):
            out[f"{prefix}_{env_section(env)}"] = table_comparison(env, algos)
            for key in CURVE_METRICS:
                if recorded := recording(algos, key):
                    out[f"{prefix}_{env_section(env)}_{key}"] = table_curve_metric(recorded, key)
        if compared:
            out[f"{prefix}_runs"] = table_runs(compared) + "\n\n" + table_commands(compared)
    for name, subfolder in RERUNS.items():
        reruns = load_results(os.path.join(folder, subfolder))
        if reruns:
            out[name] = table_rerun(reruns, grouped) + "\n\n" + table_runs(reruns)
    for name, (pattern, render) in OTHER_SECTIONS.items():
        paths = sorted(glob.glob(os.path.join(folder, pattern)))
        if paths:
            out[name] = "\n\n".join(render(json.loads(Path(path).read_text())) for path in paths)
    for name, (pattern, render_all) in OTHER_TABLES.items():
        paths = sorted(glob.glob(os.path.join(folder, pattern)))
        if paths:
            out[name] = render_all([json.loads(Path(path).read_text()) for path in paths])
    return out


def render(markdown: str, generated: dict[str, str]) -> tuple[str, list[str]]:
    """
    ``markdown`` with every marked section replaced by its generated table.

    :param markdown: The document (benchmark.md).
    :param generated: Tables by section name, as :func:`sections` gives them.
    :return: The new document, and the problems: markers without a generated table, tables without a marker.
    """
    problems, seen = [], set()

    def replace(match: re.Match) -> str:
        name = match.group("name")
        seen.add(name)
        if name not in generated:
            problems.append(f"marker table:{name} has no result files behind it")
            return match.group(0)
        return f"<!-- table:{name} -->\n{generated[name]}\n<!-- /table -->"

    text = MARKER.sub(replace, markdown)
    missing = [name for name in generated if name not in seen]
    problems += [f"table {name} from the result files has no marker <!-- table:{name} -->" for name in missing]
    return text, problems


def draw_figures(results: str, figures: str) -> list[str]:
    """
    Every learning-curve figure the result files give: per env, per comparison, per study (and the k-ablation).

    :param results: The results folder.
    :param figures: Folder of the PNGs.
    :return: The paths drawn.
    """
    os.makedirs(figures, exist_ok=True)
    drawn = [plot_env(env, algos, os.path.join(figures, f"{env}.png")) for env, algos in sorted(load_results(results).items())]
    for prefix, subfolder in COMPARISONS.items():
        for env, algos in sorted(load_results(os.path.join(results, subfolder)).items()):
            drawn.append(plot_env(env, split_by_tag(algos), os.path.join(figures, f"{env}_{prefix}.png")))
            for key in CURVE_METRICS:
                if recorded := recording(algos, key):
                    drawn.append(plot_env(env, recorded, os.path.join(figures, f"{env}_{prefix}_{key}.png"), key=key))
    for name, study in STUDIES.items():
        for env, variants in sorted(study.load(results).items()):
            for group, labelled in study.figure_groups(variants).items():
                path = os.path.join(figures, f"{env}_{name}{'_' + group if group else ''}.png")
                drawn.append(plot_env(env, labelled, path, sort=not study.figures))
            by_k = subgoal_step_runs(variants, study.k_reference) if study.key == "tag" else {}
            if len(by_k) > 1:
                drawn.append(plot_subgoal_steps(env, by_k, os.path.join(figures, f"{env}_{name}_k.png")))
    return drawn


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--results", default=str(REPO / "benchmarks" / "results"))
    parser.add_argument("--write", nargs="?", const=str(REPO / "benchmark.md"), help="rewrite the tables of this file")
    parser.add_argument("--check", nargs="?", const=str(REPO / "benchmark.md"), help="fail if this file's tables differ")
    parser.add_argument("--figures", default=None, help="also draw the learning curves into this folder")
    args = parser.parse_args()
    generated = sections(args.results)
    if args.figures:
        for path in draw_figures(args.results, args.figures):
            print(f"drew {path}")
    target = args.write or args.check
    if target is None:
        for name, table in generated.items():
            print(f"<!-- table:{name} -->\n{table}\n<!-- /table -->\n")
        return
    current = Path(target).read_text()
    text, problems = render(current, generated)
    for problem in problems:
        print(f"{target}: {problem}", file=sys.stderr)
    if args.check:
        if text != current:
            sys.stdout.writelines(difflib.unified_diff(current.splitlines(True), text.splitlines(True), target, "generated"))
            print(f"{target}: tables differ from the result files; run python benchmarks/report.py --write", file=sys.stderr)
            sys.exit(1)
    elif text != current:
        Path(target).write_text(text)
        print(f"rewrote the tables of {target}")
    if problems:
        sys.exit(1)


if __name__ == "__main__":
    main()
