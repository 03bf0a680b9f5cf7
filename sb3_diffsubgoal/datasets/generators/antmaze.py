"""
Non-expert AntMaze data in the style of D4RL antmaze: the maze planner (shared with the PointMaze generator) picks
random target cells and hands the next cell centre to the learned ant waypoint controller, whose actions are scaled
down (a gentler gait: the ant flips far less often) and get Gaussian noise.

AntMaze never terminates a flipped ant, so an episode ends early when the ant flips (the flipped states are kept up
to the flip, none after it) and the next one starts from a fresh reset.
"""

from __future__ import annotations

from typing import Any, cast

import gymnasium as gym
import numpy as np

from sb3_diffsubgoal.common.progress import make_progress_bar
from sb3_diffsubgoal.datasets.format import ObservationDataset
from sb3_diffsubgoal.datasets.generators.ant_controller import WEIGHTS_FILE, AntWaypointController
from sb3_diffsubgoal.datasets.generators.common import provenance
from sb3_diffsubgoal.datasets.generators.maze_planner import MazePlanner, sample_target
from sb3_diffsubgoal.envs import register_robotics_envs
from sb3_diffsubgoal.envs.ant_waypoint import is_flipped

SUPPORTED_ENV_IDS = (*(f"AntMaze_{maze}-v5" for maze in ("UMaze", "Medium", "Large")), "AntMaze_Ultra-v5")
GENERATOR_NAME = "antmaze_waypoint_controller"
DEFAULT_NOISE = 0.2  # D4RL's antmaze noise
# The controller's actions are multiplied by this before the noise is added. At full scale 79-86 % of the episodes
# ended in a flip (AntMaze-Ultra: 177 of 215 in 100k steps, noise 0.2), at 0.6 31-43 % (Ultra: 56 of 132), the ant
# walking 17-20 % less far per step (docs/datasets.md, "Fewer flips": benchmarks/antmaze_data.py)
DEFAULT_ACTION_SCALE = 0.6
ARRIVAL_RADIUS = 0.5  # metres (cells are 4 m)


def make_antmaze_env(env_id: str, include_cfrc_ext_in_observation: bool = False) -> gym.Env:
    """
    A continuing AntMaze env (no goal termination, no time limit in reach) for data generation.

    :param env_id: An AntMaze id.
    :param include_cfrc_ext_in_observation: Whether observations include the 78 contact forces (105 dims, AntMaze's
        default) or not (27 dims, the D4RL state).
    :return: The env.
    """
    register_robotics_envs()
    return gym.make(
        env_id,
        continuing_task=True,
        reset_target=False,
        max_episode_steps=np.iinfo(np.int32).max,
        include_cfrc_ext_in_observation=include_cfrc_ext_in_observation,
    )


def run_ant_episode(
    env: gym.Env,
    planner: MazePlanner,
    controller: AntWaypointController,
    rng: np.random.Generator,
    max_steps: int,
    noise: float,
    action_scale: float = DEFAULT_ACTION_SCALE,
) -> tuple[dict[str, np.ndarray], dict[str, int]]:
    """
    One episode: reset, then walk toward random target cells until ``max_steps`` or a flip.

    :param env: Env from :func:`make_antmaze_env`.
    :param planner: Planner of the env's maze.
    :param controller: Waypoint controller.
    :param rng: Random generator (reset seed, targets, noise).
    :param max_steps: Transitions at most.
    :param noise: Standard deviation of the action noise.
    :param action_scale: Factor on the controller's action, before the noise.
    :return: The episode arrays and counts (``targets_reached``, ``flipped``).
    """
    obs, _ = env.reset(seed=int(rng.integers(2**31)))
    observations, goals, actions = [obs["observation"]], [obs["achieved_goal"]], []
    xy = obs["achieved_goal"]
    target_xy, target_cell = sample_target(planner, rng, planner.cell_of(xy[0], xy[1]))
    counts = {"targets_reached": 0, "flipped": 0}
    for _ in range(max_steps):
        if np.linalg.norm(target_xy - xy) <= ARRIVAL_RADIUS:
            counts["targets_reached"] += 1
            target_xy, target_cell = sample_target(planner, rng, planner.cell_of(xy[0], xy[1]))
        waypoint = planner.waypoint(xy, target_xy, target_cell)
        action = action_scale * controller.action(obs["observation"], xy, waypoint) + noise * rng.standard_normal(8)
        action = np.clip(action, -1.0, 1.0)
        obs, *_ = env.step(action)
        xy = obs["achieved_goal"]
        observations.append(obs["observation"])
        goals.append(xy)
        actions.append(action)
        if is_flipped(obs["observation"]):
            counts["flipped"] = 1
            break
    episode = {"observation": np.array(observations), "achieved_goal": np.array(goals), "actions": np.array(actions)}
    return episode, counts


def generate_antmaze(
    env_id: str,
    n_steps: int,
    seed: int = 0,
    noise: float = DEFAULT_NOISE,
    action_scale: float = DEFAULT_ACTION_SCALE,
    episode_length: int = 1000,
    keep_actions: bool = False,
    progress_bar: bool = True,
    include_cfrc_ext_in_observation: bool = False,
    controller_path: str | None = None,
) -> ObservationDataset:
    """
    Generate non-expert AntMaze trajectories with the maze planner and the learned waypoint controller.

    :param env_id: ``AntMaze_{UMaze,Medium,Large}-v5`` or ``AntMaze_Ultra-v5``.
    :param n_steps: Number of transitions.
    :param seed: Seed of the resets, targets and noise.
    :param noise: Standard deviation of the Gaussian action noise (before clipping).
    :param action_scale: Factor in (0, 1] on the controller's action, before the noise: below 1 the ant walks more
        slowly and flips far less often (1 is the controller as trained).
    :param episode_length: Transitions per episode at most (episodes also end when the ant flips).
    :param keep_actions: Whether to store the actions.
    :param progress_bar: Whether to show a progress bar.
    :param include_cfrc_ext_in_observation: Observation with contact forces (105 dims) or without (27 dims); it must
        match the env DiffSubgoal trains on (``env_kwargs`` in the YAML).
    :param controller_path: Controller weights (default: the shipped ones).
    :return: The dataset: observation (27 or 105), achieved_goal = torso xy (2).
    """
    if env_id not in SUPPORTED_ENV_IDS:
        raise ValueError(f"no AntMaze generator for {env_id!r}; supported: {SUPPORTED_ENV_IDS}")
    if noise < 0 or episode_length <= 0:
        raise ValueError(f"noise must be >= 0 and episode_length > 0, got noise={noise}, episode_length={episode_length}")
    if not 0.0 < action_scale <= 1.0:
        raise ValueError(f"action_scale must be in (0, 1], got {action_scale}")
    controller = AntWaypointController(WEIGHTS_FILE if controller_path is None else controller_path)
    env = make_antmaze_env(env_id, include_cfrc_ext_in_observation)
    planner = MazePlanner(cast(Any, env.unwrapped).maze)  # gymnasium-robotics' MazeEnv (an untyped package)
    rng = np.random.default_rng(seed)
    episodes: list[dict[str, np.ndarray]] = []
    totals = {"targets_reached": 0, "flipped": 0}
    collected = 0
    try:
        with make_progress_bar(total=n_steps, disable=not progress_bar, desc=f"{env_id} data", unit="step") as progress:
            while collected < n_steps:
                max_steps = min(episode_length, n_steps - collected)
                episode, counts = run_ant_episode(env, planner, controller, rng, max_steps, noise, action_scale)
                if not keep_actions:
                    del episode["actions"]
                episodes.append(episode)
                totals = {key: totals[key] + counts[key] for key in totals}
                collected += len(episode["observation"]) - 1
                progress.update(len(episode["observation"]) - 1)
    finally:
        env.close()
    extra: dict[str, Any] = {
        "episode_length": episode_length,
        "action_scale": action_scale,
        "include_cfrc_ext_in_observation": include_cfrc_ext_in_observation,
        "controller_training_steps": controller.metadata.get("training_steps"),
        "targets_reached": totals["targets_reached"],
        "flipped_episodes": totals["flipped"],
    }
    metadata = provenance(env_id, GENERATOR_NAME, n_steps, seed, noise, **extra)
    return ObservationDataset.from_episodes(episodes, metadata=metadata)
