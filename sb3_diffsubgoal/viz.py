"""
Pictures of mazes, dataset coverage, subgoal chains and learned values.

Figures are built with the object-oriented matplotlib API on an Agg canvas, so nothing touches pyplot's global state
or opens a window.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import LineCollection
from matplotlib.colors import LogNorm
from matplotlib.figure import Figure
from matplotlib.patches import Rectangle

from sb3_diffsubgoal.datasets.format import ObservationDataset
from sb3_diffsubgoal.envs.kitchen import KITCHEN_GOAL_ID
from sb3_diffsubgoal.envs.kitchen import goal_dim_names as kitchen_goal_names
from sb3_diffsubgoal.envs.mazes import MazeLayout, is_wall, maze_layout, require_maze_layout

WALL_COLOR = "0.55"


def draw_maze(ax: Axes, maze_map: list[list], scaling: float = 1.0) -> None:
    """
    Draw the walls of a maze as grey squares in the gymnasium-robotics frame (cells centred as
    :meth:`~sb3_diffsubgoal.envs.mazes.MazeLayout.cell_to_xy` says).

    :param ax: Axes to draw on.
    :param maze_map: Maze layout, a list of rows (1 = wall).
    :param scaling: Cell size ``s`` (``maze_size_scaling``).
    """
    layout = MazeLayout(maze_map, scaling)
    for i, row in enumerate(maze_map):
        for j, cell in enumerate(row):
            if is_wall(cell):
                x, y = layout.cell_to_xy(i, j) - scaling / 2
                wall = Rectangle((float(x), float(y)), scaling, scaling, facecolor=WALL_COLOR, edgecolor="0.4", linewidth=0.5)
                ax.add_patch(wall)
    ax.set_xlim(-layout.x_center, layout.x_center)
    ax.set_ylim(-layout.y_center, layout.y_center)
    ax.set_aspect("equal")


def _new_figure(size: tuple[float, float]) -> tuple[Figure, Axes]:
    """
    Create a figure with one axes on an Agg canvas.

    :param size: Figure size in inches.
    :return: The figure and its axes.
    """
    figure = Figure(figsize=size)
    FigureCanvasAgg(figure)
    return figure, figure.add_subplot(1, 1, 1)


def _figure_size(maze_map: list[list], base: float = 6.0) -> tuple[float, float]:
    """
    Figure size keeping the maze aspect ratio (plus room for a colour bar).

    :param maze_map: Maze layout.
    :param base: Size of the longer side in inches.
    :return: ``(width, height)`` in inches.
    """
    n_rows, n_cols = len(maze_map), len(maze_map[0])
    scale = base / max(n_rows, n_cols)
    return n_cols * scale + 1.5, n_rows * scale + 0.8


def save_figure(figure: Figure, path: str | os.PathLike) -> str:
    """
    Save a figure as PNG, creating the parent folder when needed.

    :param figure: The figure.
    :param path: Destination file.
    :return: The path as a string.
    """
    path = os.fspath(path)
    parent = os.path.dirname(path)
    if parent:
        os.makedirs(parent, exist_ok=True)
    figure.savefig(path, dpi=120, bbox_inches="tight")
    return path


def plot_dataset_coverage(
    dataset: ObservationDataset, env_id: str, path: str | os.PathLike, max_marks: int = 200, seed: int = 0
) -> str:
    """
    Coverage picture of a dataset: for maze envs, the density of achieved-goal xy over the walls (log colour scale,
    every state counted) with the start and end of the episodes marked; goal-space histograms otherwise.

    :param dataset: The dataset.
    :param env_id: Env id (mazes are drawn from it).
    :param path: PNG file to write.
    :param max_marks: Mark the start and end of at most this many (randomly chosen) episodes.
    :param seed: Seed of that choice.
    :return: The path of the PNG.
    """
    layout = maze_layout(env_id)
    if layout is None:
        return plot_goal_histograms(dataset, env_id, path)
    xy = dataset.achieved_goal[:, :2]
    rng = np.random.default_rng(seed)
    figure, ax = _new_figure(_figure_size(layout.maze_map))
    bins_per_cell = 8
    counts, x_edges, y_edges = np.histogram2d(
        xy[:, 0],
        xy[:, 1],
        bins=(layout.n_cols * bins_per_cell, layout.n_rows * bins_per_cell),
        range=((-layout.x_center, layout.x_center), (-layout.y_center, layout.y_center)),
    )
    density = np.ma.masked_equal(counts.T, 0)  # unvisited bins stay white
    image = ax.pcolormesh(x_edges, y_edges, density, cmap="viridis", norm=LogNorm(vmin=1, vmax=max(counts.max(), 2)))
    figure.colorbar(
        image,
        ax=ax,
        fraction=0.046,
        pad=0.04,
        label=f"states per bin ({bins_per_cell} x {bins_per_cell} bins per cell, log scale)",
    )
    draw_maze(ax, layout.maze_map, layout.scaling)
    starts = dataset.episode_starts
    ends = starts + dataset.episode_lengths - 1
    shown = rng.choice(len(starts), size=min(len(starts), max_marks), replace=False)
    start_xy, end_xy = xy[starts[shown]], xy[ends[shown]]
    # hollow circles: an episode's end often sits on the next one's start
    ax.scatter(
        start_xy[:, 0], start_xy[:, 1], s=36, facecolors="none", edgecolors="tab:green", label="episode start", zorder=4
    )
    ax.scatter(end_xy[:, 0], end_xy[:, 1], s=12, color="tab:red", marker="x", linewidths=0.8, label="episode end", zorder=4)
    ax.legend(loc="upper right", fontsize=7, framealpha=0.8)
    marks = "" if len(shown) == len(starts) else f"; starts and ends of {len(shown)} random episodes"
    ax.set_title(f"{env_id}: {dataset.n_episodes} episodes, {dataset.n_states} states{marks}", fontsize=9)
    ax.set_xlabel("x")
    ax.set_ylabel("y")
    return save_figure(figure, path)


def goal_dim_names(env_id: str, goal_dim: int) -> list[str]:
    """
    Axis names of an env's goal coordinates: the kitchen's task objects, ``x, y, z`` for 3-D goals (a gripper, hand or
    cube position), ``goal[i]`` otherwise.

    :param env_id: Env id.
    :param goal_dim: Size of the goal vector.
    :return: One name per coordinate.
    """
    if env_id == KITCHEN_GOAL_ID and len(names := kitchen_goal_names()) == goal_dim:
        return names
    return list("xyz") if goal_dim == 3 else [f"goal[{dim}]" for dim in range(goal_dim)]


def plot_goal_histograms(dataset: ObservationDataset, env_id: str, path: str | os.PathLike, bins: int = 60) -> str:
    """
    Goal-space coverage for non-maze envs: 2-D histograms of the three axis pairs of a 3-D achieved goal (e.g. a
    gripper or cube position), or one 1-D histogram per dimension for other goal sizes.

    :param dataset: The dataset.
    :param env_id: Env id (for the title).
    :param path: PNG file to write.
    :param bins: Histogram bins per axis.
    :return: The path of the PNG.
    """
    goals = dataset.achieved_goal
    title = f"{env_id}: {dataset.n_episodes} episodes, {dataset.n_states} states (achieved goals)"
    if dataset.goal_dim == 3:
        figure = Figure(figsize=(12, 4))
        FigureCanvasAgg(figure)
        for index, (a, b) in enumerate(((0, 1), (0, 2), (1, 2))):
            ax = figure.add_subplot(1, 3, index + 1)
            counts, x_edges, y_edges = np.histogram2d(goals[:, a], goals[:, b], bins=bins)
            image = ax.pcolormesh(x_edges, y_edges, np.log1p(counts.T), cmap="viridis")
            ax.set_xlabel("xyz"[a])
            ax.set_ylabel("xyz"[b])
            ax.set_aspect("equal")
            figure.colorbar(image, ax=ax, label="log(1 + count)", shrink=0.8)
    else:
        names = goal_dim_names(env_id, dataset.goal_dim)
        n_cols = min(4, dataset.goal_dim)
        n_rows = -(-dataset.goal_dim // n_cols)
        figure = Figure(figsize=(3 * n_cols, 2.4 * n_rows))
        FigureCanvasAgg(figure)
        for dim in range(dataset.goal_dim):
            ax = figure.add_subplot(n_rows, n_cols, dim + 1)
            ax.hist(goals[:, dim], bins=bins, color="tab:blue", log=True)
            ax.set_title(names[dim], fontsize=8)
            ax.set_ylabel("states (log)", fontsize=7)
    figure.suptitle(title, fontsize=10)
    figure.tight_layout()
    return save_figure(figure, path)


def plot_subgoal_chain(
    env_id: str,
    achieved_goals: np.ndarray,
    subgoals: np.ndarray,
    desired_goal: np.ndarray,
    path: str | os.PathLike,
    title: str = "",
) -> str:
    """
    Draw an agent path and the subgoals proposed along it.

    :param env_id: Maze env id, used to draw the walls.
    :param achieved_goals: (T, 2) agent positions.
    :param subgoals: (T, 2) subgoal proposed at each position.
    :param desired_goal: (2,) final goal.
    :param path: PNG file to write.
    :param title: Figure title.
    :return: The path of the PNG.
    """
    achieved_goals = np.asarray(achieved_goals, dtype=np.float64)[:, :2]
    subgoals = np.asarray(subgoals, dtype=np.float64)[:, :2]
    desired_goal = np.asarray(desired_goal, dtype=np.float64).reshape(-1)[:2]
    if len(achieved_goals) != len(subgoals):
        raise ValueError(f"achieved_goals has {len(achieved_goals)} rows but subgoals has {len(subgoals)}")
    layout = require_maze_layout(env_id)
    figure, ax = _new_figure(_figure_size(layout.maze_map))
    draw_maze(ax, layout.maze_map, layout.scaling)
    _draw_chain(figure, ax, achieved_goals, subgoals)
    ax.plot(*achieved_goals[0], marker="o", markersize=9, color="tab:green", markeredgecolor="k", label="start", zorder=5)
    ax.plot(*desired_goal, marker="*", markersize=16, color="gold", markeredgecolor="k", label="goal", zorder=5)
    ax.legend(loc="upper right", fontsize=7, framealpha=0.8)
    ax.set_title(title or env_id, fontsize=9)
    return save_figure(figure, path)


def _draw_chain(figure: Figure, ax: Axes, achieved_goals: np.ndarray, subgoals: np.ndarray) -> None:
    """
    Draw the agent path, the subgoals coloured by time and faint links from each subgoal to where it was proposed.

    :param figure: Figure (for the colour bar).
    :param ax: Axes to draw on.
    :param achieved_goals: (T, 2) agent positions.
    :param subgoals: (T, 2) subgoals.
    """
    times = np.arange(len(subgoals))
    links = np.stack([achieved_goals, subgoals], axis=1)
    # matplotlib takes a (N, 2, 2) array of segments; its stub asks for a sequence of them
    ax.add_collection(LineCollection(links, colors="0.3", linewidths=0.5, alpha=0.25, zorder=2))  # type: ignore[arg-type]
    ax.plot(achieved_goals[:, 0], achieved_goals[:, 1], color="k", linewidth=1.2, label="agent path", zorder=3)
    points = ax.scatter(subgoals[:, 0], subgoals[:, 1], c=times, cmap="viridis", s=14, label="subgoals", zorder=4)
    figure.colorbar(points, ax=ax, fraction=0.046, pad=0.04, label="time step")


def maze_states_at(reference_observation: dict[str, np.ndarray], points: np.ndarray) -> dict[str, np.ndarray]:
    """
    Goal observations of the agent placed at each of ``points``, the rest of its state as in ``reference_observation``
    (a reset observation: at rest). The achieved goal becomes the point; so do the observation's leading entries when
    they hold the position (PointMaze's ``[x, y, vx, vy]``; AntMaze's observation leaves the torso xy out).

    :param reference_observation: One goal observation dict (``observation``, ``achieved_goal``, ``desired_goal``).
    :param points: (N, goal_dim) positions.
    :return: The batched goal observation, N rows.
    """
    points = np.asarray(points, dtype=np.float32)
    batch = {
        key: np.repeat(np.asarray(value, dtype=np.float32)[None], len(points), axis=0)
        for key, value in reference_observation.items()
    }
    goal_dim = batch["achieved_goal"].shape[1]
    if np.allclose(batch["observation"][0, :goal_dim], batch["achieved_goal"][0]):
        batch["observation"][:, :goal_dim] = points
    batch["achieved_goal"] = points.copy()
    return batch


def plot_value_map(
    env_id: str,
    value_fn: Callable[[dict[str, np.ndarray], np.ndarray], np.ndarray],
    reference_observation: dict[str, np.ndarray],
    goal: np.ndarray,
    path: str | os.PathLike,
    points_per_cell: int = 12,
    title: str = "",
) -> str:
    """
    Draw a learned value V(s, g) over the free cells of a maze, for one goal g.

    :param env_id: Maze env id (walls and cell size).
    :param value_fn: ``(observations, goal) -> values``, e.g. :meth:`DiffSubgoal.predict_value`.
    :param reference_observation: Observation whose non-position state every point keeps (see :func:`maze_states_at`).
    :param goal: (goal_dim,) goal g.
    :param path: PNG file to write.
    :param points_per_cell: Grid points per cell side.
    :param title: Figure title.
    :return: The path of the PNG.
    """
    layout = require_maze_layout(env_id)
    goal = np.asarray(goal, dtype=np.float32).reshape(-1)
    n = points_per_cell
    xs = (np.arange(layout.n_cols * n) + 0.5) / n * layout.scaling - layout.x_center
    ys = layout.y_center - (np.arange(layout.n_rows * n) + 0.5) / n * layout.scaling
    grid_x, grid_y = np.meshgrid(xs, ys)
    free = np.repeat(np.repeat(layout.free, n, axis=0), n, axis=1)
    points = np.stack([grid_x[free], grid_y[free]], axis=1)
    values = np.full(free.shape, np.nan)
    values[free] = np.asarray(value_fn(maze_states_at(reference_observation, points), goal), dtype=np.float64)

    figure, ax = _new_figure(_figure_size(layout.maze_map))
    extent = (-layout.x_center, layout.x_center, -layout.y_center, layout.y_center)
    image = ax.imshow(values, extent=extent, origin="upper", cmap="viridis", interpolation="nearest", zorder=1)
    figure.colorbar(image, ax=ax, fraction=0.046, pad=0.04, label="V(s, g)  (higher: fewer steps to g)")
    draw_maze(ax, layout.maze_map, layout.scaling)
    ax.plot(*goal[:2], marker="*", markersize=16, color="gold", markeredgecolor="k", label="goal g", zorder=5)
    ax.legend(loc="upper right", fontsize=7, framealpha=0.8)
    ax.set_title(title or f"{env_id}: V(s, g) with the agent at rest at each point", fontsize=9)
    return save_figure(figure, path)


def plot_goal_trajectory(
    achieved_goals: np.ndarray,
    subgoals: np.ndarray,
    desired_goal: np.ndarray,
    path: str | os.PathLike,
    dim_names: Sequence[str] | None = None,
    title: str = "",
) -> str:
    """
    Draw, for any goal env, each goal coordinate along one episode: the achieved goal, the subgoal followed at each
    step and the desired goal (one panel per coordinate; mazes have :func:`plot_subgoal_chain`).

    :param achieved_goals: (T, G) achieved goal before each step.
    :param subgoals: (T, G) subgoal followed at each step.
    :param desired_goal: (G,) desired goal.
    :param path: PNG file to write.
    :param dim_names: Name of each coordinate (default ``goal[i]``).
    :param title: Figure title.
    :return: The path of the PNG.
    """
    achieved_goals = np.asarray(achieved_goals, dtype=np.float64).reshape(len(achieved_goals), -1)
    subgoals = np.asarray(subgoals, dtype=np.float64).reshape(len(subgoals), -1)
    desired_goal = np.asarray(desired_goal, dtype=np.float64).reshape(-1)
    if achieved_goals.shape != subgoals.shape or achieved_goals.shape[1] != len(desired_goal):
        raise ValueError(
            f"shapes differ: achieved_goals {achieved_goals.shape}, subgoals {subgoals.shape}, "
            f"desired_goal {desired_goal.shape}"
        )
    n_dims = len(desired_goal)
    names = list(dim_names) if dim_names is not None else [f"goal[{dim}]" for dim in range(n_dims)]
    n_cols = min(n_dims, 3)
    n_rows = -(-n_dims // n_cols)
    figure = Figure(figsize=(3.4 * n_cols, 2.4 * n_rows + 0.6), layout="constrained")
    FigureCanvasAgg(figure)
    steps = np.arange(len(subgoals))
    for dim in range(n_dims):
        ax = figure.add_subplot(n_rows, n_cols, dim + 1)
        ax.plot(steps, achieved_goals[:, dim], color="k", linewidth=1.2, label="achieved goal")
        ax.scatter(steps, subgoals[:, dim], c=steps, cmap="viridis", s=8, label="subgoal followed")
        ax.axhline(desired_goal[dim], color="goldenrod", linestyle="--", label="desired goal")
        ax.set_title(names[dim], fontsize=8)
        ax.set_xlabel("time step", fontsize=8)
        ax.grid(alpha=0.3)
        if dim == 0:
            figure.legend(loc="outside lower center", ncols=3, fontsize=8)
    figure.suptitle(title, fontsize=10)
    return save_figure(figure, path)
