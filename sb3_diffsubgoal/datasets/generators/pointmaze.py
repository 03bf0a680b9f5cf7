"""
Non-expert PointMaze data in the style of D4RL maze2d.

The real gymnasium-robotics env is driven by a BFS waypoint planner over the maze grid and a noisy PD controller
toward randomly chosen target cells; one long stream (no resets) is cut into fixed-length episodes.
"""

from __future__ import annotations

from typing import Any, cast

import gymnasium as gym
import numpy as np

from sb3_diffsubgoal.common.progress import make_progress_bar
from sb3_diffsubgoal.datasets.format import ObservationDataset
from sb3_diffsubgoal.datasets.generators.common import provenance
from sb3_diffsubgoal.datasets.generators.maze_planner import MazePlanner, sample_target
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
_PROGRESS_CHUNK = 1000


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
    planner = MazePlanner(cast(Any, env.unwrapped).maze)  # gymnasium-robotics' MazeEnv (an untyped package)
    rng = np.random.default_rng(seed)
    obs, _ = env.reset(seed=seed)
    observations = np.empty((n_steps + 1, *obs["observation"].shape))
    achieved_goals = np.empty((n_steps + 1, *obs["achieved_goal"].shape))
    assert env.action_space.shape is not None
    actions = np.empty((n_steps, *env.action_space.shape))
    observations[0], achieved_goals[0] = obs["observation"], obs["achieved_goal"]
    action_noise = noise * rng.standard_normal(actions.shape)
    xy = obs["observation"][:2]
    target_xy, target_cell = sample_target(planner, rng, planner.cell_of(xy[0], xy[1]))
    with make_progress_bar(total=n_steps, disable=not progress_bar, desc="PointMaze data", unit="step") as progress:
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
