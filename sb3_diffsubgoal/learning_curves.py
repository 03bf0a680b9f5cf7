"""
Success-rate learning curves from the files SB3 and rl-zoo3 write: ``evaluations.npz`` of an ``EvalCallback`` (with
its ``successes``) or the Monitor files of training (their ``is_success`` column), one run per file or folder, runs
with the same label averaged with a 95 % Student-t band over runs.

A folder is a run when it holds ``evaluations.npz`` (preferred: deterministic evaluation episodes) or Monitor files;
otherwise each of its sub-folders that is a run counts, labelled by its name without rl-zoo3's ``_<n>`` suffix, so
``logs/diffsubgoal`` plots one curve per env with one run per experiment number.
"""

from __future__ import annotations

import os
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from stable_baselines3.common.monitor import get_monitor_files, load_results
from stable_baselines3.common.results_plotter import window_func

EVALUATIONS = "evaluations.npz"


@dataclass(frozen=True)
class SuccessCurve:
    """
    Success rate of one run along training.

    :param steps: (n,) online env steps at each point
    :param success: (n,) success rate at each point
    :param source: The file or folder it was read from
    :param kind: ``"evaluation"`` (EvalCallback episodes) or ``"training"`` (rolling mean over training episodes)
    """

    steps: np.ndarray
    success: np.ndarray
    source: str
    kind: str


def _is_run(folder: Path) -> bool:
    return (folder / EVALUATIONS).exists() or bool(get_monitor_files(str(folder)))


def find_runs(path: str | os.PathLike) -> dict[str, list[Path]]:
    """
    The runs under a path, by default label.

    :param path: An ``evaluations.npz`` or Monitor file, a run folder, or a folder of run folders (rl-zoo3's
        ``logs/<algo>``)
    :return: ``{label: [run path, ...]}``
    :raises FileNotFoundError: When the path holds no run.
    """
    path = Path(path)
    if path.is_file() or _is_run(path):
        return {path.stem if path.is_file() else path.name: [path]}
    runs: dict[str, list[Path]] = {}
    if path.is_dir():
        for child in sorted(path.iterdir()):
            if child.is_dir() and _is_run(child):
                runs.setdefault(re.sub(r"_\d+$", "", child.name), []).append(child)
    if not runs:
        raise FileNotFoundError(f"{path}: no {EVALUATIONS} or *monitor.csv file here or in its sub-folders")
    return runs


def load_success_curve(path: str | os.PathLike, window: int = 100) -> SuccessCurve:
    """
    The success curve of one run.

    :param path: ``evaluations.npz``, a Monitor file, or a run folder (``evaluations.npz`` is used when present)
    :param window: For Monitor files: episodes in the rolling mean
    :return: The curve
    :raises ValueError: When the file records no success (an ``EvalCallback`` on an env without ``is_success``, or
        Monitor files written without ``info_keywords=("is_success",)``)
    """
    path = Path(path)
    if path.is_dir():
        path = path / EVALUATIONS if (path / EVALUATIONS).exists() else path
    if path.name == EVALUATIONS:
        with np.load(path, allow_pickle=False) as data:
            if "successes" not in data or data["successes"].size == 0:
                raise ValueError(f"{path} has no 'successes': the EvalCallback's env reported no info['is_success']")
            return SuccessCurve(data["timesteps"], data["successes"].mean(axis=1), str(path), "evaluation")
    frame = load_monitor_file(path) if path.is_file() else load_results(str(path))  # a folder: all its Monitor files
    if "is_success" not in frame.columns:
        raise ValueError(f"{path}: the Monitor files have no is_success column (Monitor(..., info_keywords=('is_success',)))")
    if len(frame) < window:
        raise ValueError(f"{path}: {len(frame)} episodes, fewer than the rolling window of {window}")
    steps, success = window_func(np.cumsum(frame["l"].to_numpy()), frame["is_success"].to_numpy(dtype=float), window, np.mean)
    return SuccessCurve(steps, success, str(path), "training")


def load_monitor_file(path: Path):
    """One Monitor file (SB3's ``load_results`` reads every Monitor file of a folder)."""
    import pandas

    with open(path) as handle:
        handle.readline()  # the JSON header
        return pandas.read_csv(handle, index_col=None)


def mean_curve(curves: Sequence[SuccessCurve], n_points: int = 50) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """
    Mean over runs and the half-width of its 95 % Student-t interval (0 for one run), at the evaluation steps when
    every run evaluated at the same steps (``evaluations.npz``), else on ``n_points`` steps where all runs have data
    (rolling training means, or evaluations at other steps), each run linearly interpolated.

    :return: ``(steps, mean, half_width)``
    """
    length = min(len(curve.steps) for curve in curves)
    same_steps = all(np.array_equal(curve.steps[:length], curves[0].steps[:length]) for curve in curves)
    if all(curve.kind == "evaluation" for curve in curves) and same_steps:
        steps = curves[0].steps[:length]
        values = np.array([curve.success[:length] for curve in curves])
    else:  # rolling training means, or evaluations at other steps: interpolated where all runs have data
        start = max(curve.steps[0] for curve in curves)
        steps = np.linspace(start, min(curve.steps[-1] for curve in curves), n_points)
        values = np.array([np.interp(steps, curve.steps, curve.success) for curve in curves])
    return (steps, *mean_and_t_interval(values))


def mean_and_t_interval(values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """
    Mean over runs and the half-width of its 95 % Student-t confidence interval, per column.

    :param values: (n_runs, n_points)
    :return: ``(mean, half_width)``, each (n_points,); the half-width is 0 for one run
    """
    from scipy import stats

    mean = values.mean(axis=0)
    if len(values) < 2:
        return mean, np.zeros_like(mean)
    return mean, stats.t.ppf(0.975, len(values) - 1) * values.std(axis=0, ddof=1) / np.sqrt(len(values))


def plot_learning_curves(
    runs: dict[str, list[SuccessCurve]], path: str | os.PathLike, title: str = "Success rate during training"
) -> str:
    """
    Draw one curve per label and source (evaluation episodes or training episodes): the mean success over its runs,
    shaded with the 95 % t-interval.

    :param runs: ``{label: [curve of each run]}``
    :param path: PNG file to write
    :param title: Figure title
    :return: The path of the PNG
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from sb3_diffsubgoal.viz import save_figure

    figure = Figure(figsize=(6.4, 4.6), layout="constrained")
    FigureCanvasAgg(figure)
    axis = figure.add_subplot()
    sources = {"evaluation": "evaluation episodes", "training": "training episodes, rolling mean"}
    for label, curves in runs.items():
        for kind in sorted({curve.kind for curve in curves}):  # evaluation and training curves are never averaged
            of_kind = [curve for curve in curves if curve.kind == kind]
            steps, mean, half_width = mean_curve(of_kind)
            legend = f"{label} ({len(of_kind)} run{'s' * (len(of_kind) > 1)}, {sources[kind]})"
            line = axis.plot(steps, mean, marker="o" if len(steps) <= 30 else None, label=legend)
            band = (np.clip(mean - half_width, 0, 1), np.clip(mean + half_width, 0, 1))
            axis.fill_between(steps, *band, color=line[0].get_color(), alpha=0.2)
    axis.set_xlabel("online env steps")
    axis.set_ylabel("success rate")
    axis.set_ylim(-0.02, 1.02)
    axis.grid(alpha=0.3)
    axis.set_title(f"{title} (mean over runs, shaded: 95 % t-interval)", fontsize=9)
    figure.legend(loc="outside lower center", ncols=1, fontsize=8)
    return save_figure(figure, path)
