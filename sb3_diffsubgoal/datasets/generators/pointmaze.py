"""
Non-expert PointMaze data in the style of D4RL maze2d.

The real gymnasium-robotics env is driven by a BFS waypoint planner over the maze grid and a noisy PD controller
toward randomly chosen target cells; one long stream (no resets) is cut into fixed-length episodes.
"""

from __future__ import annotations

import math
from collections import deque
from typing import Any

import gymnasium as gym
import numpy as np
from tqdm.auto import tqdm

from sb3_diffsubgoal.datasets.format import ObservationDataset
from sb3_diffsubgoal.datasets.generators.common import provenance
from sb3_diffsubgoal.envs import register_robotics_envs

SUPPORTED_ENV_IDS = (
    *(f"PointMaze_{maze}{reward}-v3" for maze in ("UMaze", "Medium", "Large") for reward in ("", "Dense")),
    "PointMaze_Ultra-v3",
)
GENERATOR_NAME = "pointmaze_waypoint_pd"
DEFAULT_NOISE = 0.5
KP = 10.0
KD = 1.0
ARRIVAL_RADIUS = 0.45
TARGET_JITTER = 0.25
_NEIGHBOURS = ((-1, 0), (1, 0), (0, -1), (0, 1))
_PROGRESS_CHUNK = 1000


def is_wall(cell: Any) -> bool:
    """
    Whether a maze map entry is a wall.

    :param cell: An entry of ``maze_map`` (1 is a wall; 0, "r", "g", "c" are free).
    :return: True for a wall.
    """
    return not isinstance(cell, str) and cell == 1


class MazePlanner:
    """
    Waypoint planner over a gymnasium-robotics maze grid.

    For each target cell a BFS distance field is computed (and cached); the waypoint from a cell is the centre of a
    4-neighbour cell that is one step closer to the target, or the target itself inside the target cell.

    :param maze: The ``env.unwrapped.maze`` object of a gymnasium-robotics maze env.
    """

    def __init__(self, maze: Any) -> None:
        self.maze_map = maze.maze_map
        self.n_rows = int(maze.map_length)
        self.n_cols = int(maze.map_width)
        self.scaling = float(maze.maze_size_scaling)
        self.x_center = float(maze.x_map_center)
        self.y_center = float(maze.y_map_center)
        self.free = np.array([[not is_wall(cell) for cell in row] for row in self.maze_map], dtype=bool)
        self.centres = np.array(
            [[maze.cell_rowcol_to_xy(np.array([i, j])) for j in range(self.n_cols)] for i in range(self.n_rows)],
            dtype=np.float64,
        )
        self._waypoints: dict[tuple[int, int], np.ndarray] = {}

    @property
    def free_cells(self) -> np.ndarray:
        """(K, 2) row/column indices of the free cells."""
        return np.argwhere(self.free)

    def cell_of(self, x: float, y: float) -> tuple[int, int]:
        """
        Row/column of the cell containing a point (clamped to the grid).

        :param x: x coordinate.
        :param y: y coordinate.
        :return: ``(row, column)``.
        """
        i = math.floor((self.y_center - y) / self.scaling)
        j = math.floor((x + self.x_center) / self.scaling)
        return min(max(i, 0), self.n_rows - 1), min(max(j, 0), self.n_cols - 1)

    def distance_field(self, target: tuple[int, int]) -> np.ndarray:
        """
        BFS distance (in cells) from every free cell to the target cell.

        :param target: ``(row, column)`` of the target cell.
        :return: (rows, cols) float array, ``inf`` for walls and unreachable cells.
        """
        distance = np.full((self.n_rows, self.n_cols), np.inf)
        distance[target] = 0.0
        queue = deque([target])
        while queue:
            i, j = queue.popleft()
            for di, dj in _NEIGHBOURS:
                ni, nj = i + di, j + dj
                if 0 <= ni < self.n_rows and 0 <= nj < self.n_cols and self.free[ni, nj] and np.isinf(distance[ni, nj]):
                    distance[ni, nj] = distance[i, j] + 1.0
                    queue.append((ni, nj))
        return distance

    def waypoint_table(self, target: tuple[int, int]) -> np.ndarray:
        """
        Waypoint xy for every cell when heading to the target cell (cached).

        :param target: ``(row, column)`` of the target cell.
        :return: (rows, cols, 2) array; NaN where the waypoint is the target itself
            (the target cell, walls, unreachable cells).
        """
        if target not in self._waypoints:
            self._waypoints[target] = self._build_waypoint_table(target)
        return self._waypoints[target]

    def _build_waypoint_table(self, target: tuple[int, int]) -> np.ndarray:
        """
        Compute the waypoint table of :meth:`waypoint_table`.

        :param target: ``(row, column)`` of the target cell.
        :return: (rows, cols, 2) array of waypoints.
        """
        distance = self.distance_field(target)
        table = np.full((self.n_rows, self.n_cols, 2), np.nan)
        for i, j in self.free_cells:
            if distance[i, j] in (0.0, np.inf):
                continue
            for di, dj in _NEIGHBOURS:
                ni, nj = i + di, j + dj
                if 0 <= ni < self.n_rows and 0 <= nj < self.n_cols and distance[ni, nj] < distance[i, j]:
                    table[i, j] = self.centres[ni, nj]
                    break
        return table

    def waypoint(self, xy: np.ndarray, target_xy: np.ndarray, target_cell: tuple[int, int]) -> np.ndarray:
        """
        Next point to steer toward.

        :param xy: Current position.
        :param target_xy: Target position.
        :param target_cell: Cell of the target.
        :return: The waypoint xy.
        """
        waypoint = self.waypoint_table(target_cell)[self.cell_of(xy[0], xy[1])]
        return target_xy if np.isnan(waypoint[0]) else waypoint


def pd_action(waypoint: np.ndarray, xy: np.ndarray, velocity: np.ndarray, noise: np.ndarray) -> np.ndarray:
    """
    Noisy PD control toward a waypoint: ``clip(KP * (waypoint - xy) - KD * velocity + noise, -1, 1)``.

    :param waypoint: Point to steer toward.
    :param xy: Current position.
    :param velocity: Current velocity.
    :param noise: Additive action noise (already scaled).
    :return: The action.
    """
    return np.clip(KP * (waypoint - xy) - KD * velocity + noise, -1.0, 1.0)


def sample_target(
    planner: MazePlanner, rng: np.random.Generator, current: tuple[int, int]
) -> tuple[np.ndarray, tuple[int, int]]:
    """
    Draw a random free target cell (different from the current one when possible) and a jittered point in it.

    :param planner: The maze planner.
    :param rng: Random number generator.
    :param current: Cell the point is in now.
    :return: Target xy and target cell.
    """
    cells = planner.free_cells
    if len(cells) > 1:
        cells = cells[np.any(cells != np.array(current), axis=1)]
    i, j = (int(v) for v in cells[rng.integers(len(cells))])
    jitter = rng.uniform(-TARGET_JITTER, TARGET_JITTER, size=2) * planner.scaling
    return planner.centres[i, j] + jitter, (i, j)


def make_pointmaze_env(env_id: str, n_steps: int, maze_map: list[list] | None = None) -> gym.Env:
    """
    Create a continuing PointMaze env whose time limit outlasts the stream.

    :param env_id: A gymnasium-robotics PointMaze id.
    :param n_steps: Number of steps that will be taken.
    :param maze_map: Optional custom maze layout.
    :return: The env.
    """
    register_robotics_envs()
    kwargs: dict[str, Any] = {"continuing_task": True, "reset_target": False, "max_episode_steps": n_steps + 10}
    if maze_map is not None:
        kwargs["maze_map"] = maze_map
    env = gym.make(env_id, **kwargs)
    if not hasattr(env.unwrapped, "maze"):
        env.close()
        raise ValueError(f"{env_id} is not a gymnasium-robotics maze env (no `unwrapped.maze`)")
    return env


def run_controller(
    env: gym.Env, n_steps: int, seed: int, noise: float, progress_bar: bool = True
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """
    Drive the env for one stream of ``n_steps`` steps, resetting only once at the start.

    :param env: A PointMaze env created by :func:`make_pointmaze_env`.
    :param n_steps: Number of transitions.
    :param seed: Seed of the env reset and of the controller's random generator.
    :param noise: Standard deviation of the Gaussian action noise.
    :param progress_bar: Whether to show a tqdm progress bar.
    :return: observations ``(n_steps + 1, 4)``, achieved goals ``(n_steps + 1, 2)``, actions ``(n_steps, 2)``.
    """
    planner = MazePlanner(env.unwrapped.maze)
    rng = np.random.default_rng(seed)
    obs, _ = env.reset(seed=seed)
    observations = np.empty((n_steps + 1, *obs["observation"].shape))
    achieved_goals = np.empty((n_steps + 1, *obs["achieved_goal"].shape))
    actions = np.empty((n_steps, *env.action_space.shape))
    observations[0], achieved_goals[0] = obs["observation"], obs["achieved_goal"]
    action_noise = noise * rng.standard_normal(actions.shape)
    xy = obs["observation"][:2]
    target_xy, target_cell = sample_target(planner, rng, planner.cell_of(xy[0], xy[1]))
    with tqdm(total=n_steps, disable=not progress_bar, desc="PointMaze data", unit="step") as progress:
        for t in range(n_steps):
            state = observations[t]
            xy = state[:2]
            if (xy[0] - target_xy[0]) ** 2 + (xy[1] - target_xy[1]) ** 2 <= ARRIVAL_RADIUS**2:
                target_xy, target_cell = sample_target(planner, rng, planner.cell_of(xy[0], xy[1]))
            actions[t] = pd_action(planner.waypoint(xy, target_xy, target_cell), xy, state[2:4], action_noise[t])
            obs, *_ = env.step(actions[t])
            observations[t + 1], achieved_goals[t + 1] = obs["observation"], obs["achieved_goal"]
            if (t + 1) % _PROGRESS_CHUNK == 0 or t + 1 == n_steps:
                progress.update((t + 1) - progress.n)
    return observations, achieved_goals, actions


def episode_lengths_for(n_steps: int, episode_length: int) -> np.ndarray:
    """
    Number of states of each episode when a stream of ``n_steps`` transitions is cut every ``episode_length`` steps.

    :param n_steps: Number of transitions of the stream.
    :param episode_length: Number of transitions per episode (the last one may be shorter).
    :return: (E,) number of states ``T_e + 1`` per episode.
    """
    n_full, remainder = divmod(n_steps, episode_length)
    transitions = [episode_length] * n_full + ([remainder] if remainder else [])
    return np.array(transitions, dtype=np.int64) + 1


def state_indices_for(episode_lengths: np.ndarray) -> np.ndarray:
    """
    Indices into the stream of the states of consecutive episodes (boundary states are shared).

    :param episode_lengths: Number of states per episode.
    :return: (sum(episode_lengths),) stream indices.
    """
    starts = np.concatenate(([0], np.cumsum(episode_lengths - 1)[:-1]))
    return np.concatenate([np.arange(start, start + length) for start, length in zip(starts, episode_lengths, strict=True)])


def _metadata(env_id: str, n_steps: int, seed: int, noise: float, episode_length: int, maze_map: list | None) -> dict:
    """
    Provenance information stored with a generated dataset.

    :param env_id: Env id.
    :param n_steps: Number of transitions.
    :param seed: Seed.
    :param noise: Action noise.
    :param episode_length: Transitions per episode.
    :param maze_map: Custom maze layout or None.
    :return: The metadata dict.
    """
    metadata = provenance(env_id, GENERATOR_NAME, n_steps, seed, noise, episode_length=episode_length)
    if maze_map is not None:
        metadata["maze_map"] = maze_map
    return metadata


def generate_pointmaze(
    env_id: str,
    n_steps: int,
    seed: int = 0,
    noise: float = DEFAULT_NOISE,
    episode_length: int = 1000,
    keep_actions: bool = False,
    progress_bar: bool = True,
    maze_map: list[list] | None = None,
) -> ObservationDataset:
    """
    Generate non-expert PointMaze trajectories with a BFS waypoint planner and a noisy PD controller.

    :param env_id: A PointMaze env id, e.g. ``"PointMaze_Medium-v3"``.
    :param n_steps: Number of transitions of the stream.
    :param seed: Seed of the env reset and of the controller (targets and action noise).
    :param noise: Standard deviation of the Gaussian noise added to the actions before clipping.
    :param episode_length: Number of transitions per episode (the last episode may be shorter).
    :param keep_actions: Whether to store the actions (the dataset is observation-only by default).
    :param progress_bar: Whether to show a tqdm progress bar.
    :param maze_map: Optional custom maze layout passed to the env (1 = wall).
    :return: The dataset, with observation ``(N, 4)`` and achieved_goal ``(N, 2)``.
    """
    if n_steps <= 0:
        raise ValueError(f"n_steps must be positive, got {n_steps}")
    if episode_length <= 0:
        raise ValueError(f"episode_length must be positive, got {episode_length}")
    if noise < 0:
        raise ValueError(f"noise must be non-negative, got {noise}")
    env = make_pointmaze_env(env_id, n_steps, maze_map)
    try:
        observations, achieved_goals, actions = run_controller(env, n_steps, seed, noise, progress_bar)
    finally:
        env.close()
    episode_lengths = episode_lengths_for(n_steps, episode_length)
    indices = state_indices_for(episode_lengths)
    return ObservationDataset(
        observation=observations[indices],
        achieved_goal=achieved_goals[indices],
        episode_lengths=episode_lengths,
        actions=actions if keep_actions else None,
        metadata=_metadata(env_id, n_steps, seed, noise, episode_length, maze_map),
        source=f"<generated {env_id}>",
    )
