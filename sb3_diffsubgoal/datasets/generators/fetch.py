"""Non-expert Fetch data: scripted noisy controllers that wander, fumble grasps and often fail."""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from sb3_diffsubgoal.datasets.format import ObservationDataset
from sb3_diffsubgoal.datasets.generators.common import generate_scripted

REACH_ENV_IDS = ("FetchReach-v4",)
PICK_AND_PLACE_ENV_IDS = ("FetchPickAndPlace-v4",)
SUPPORTED_ENV_IDS = REACH_ENV_IDS + PICK_AND_PLACE_ENV_IDS
DEFAULT_NOISE = 0.3
TARGET_RANGE = 0.15  # env goals lie within +-0.15 m of the initial gripper position
GAIN = 10.0
OPEN, CLOSE = 1.0, -1.0


def _p_control(target: np.ndarray, position: np.ndarray, gripper: float, noise: np.ndarray) -> np.ndarray:
    """xyz proportional control toward ``target`` plus Gaussian noise, then the gripper command; clipped to [-1, 1]."""
    return np.clip(np.append(GAIN * (target - position) + noise[:3], gripper + noise[3]), -1.0, 1.0)


class ReachScript:
    """Move toward a random workspace point, a new one every ``retarget_every`` steps, with a random gripper."""

    def __init__(self, rng: np.random.Generator, center: np.ndarray, retarget_every: int = 15) -> None:
        self.rng, self.center, self.retarget_every = rng, center, retarget_every
        self.t = 0
        self.target = center

    def act(self, observation: np.ndarray, noise: np.ndarray) -> np.ndarray:
        if self.t % self.retarget_every == 0:
            self.target = self.center + self.rng.uniform(-TARGET_RANGE, TARGET_RANGE, size=3)
        self.t += 1
        return _p_control(self.target, observation[:3], float(self.rng.uniform(-1, 1)), noise)


class PickAndPlaceScript:
    """
    Go 5 cm above the cube with the gripper open, descend, close for 2-5 steps (a "fumble" cuts it to 0-1 steps),
    then carry toward the env goal (probability ``p_env_goal``) or a random point.
    """

    def __init__(self, rng: np.random.Generator, goal: np.ndarray, fumble_prob: float = 0.3, p_env_goal: float = 0.5) -> None:
        self.rng = rng
        self.phase = "approach"
        self.close_steps = int(rng.integers(0, 2)) if rng.random() < fumble_prob else int(rng.integers(2, 6))
        random_target = goal + np.append(rng.uniform(-TARGET_RANGE, TARGET_RANGE, size=2), rng.uniform(0.0, 0.3))
        self.carry_target = goal if rng.random() < p_env_goal else random_target

    def act(self, observation: np.ndarray, noise: np.ndarray) -> np.ndarray:
        gripper_position, cube = observation[:3], observation[3:6]
        if self.phase == "approach":
            above = cube + np.array([0.0, 0.0, 0.05])
            if np.linalg.norm(above - gripper_position) < 0.02:
                self.phase = "descend"
            return _p_control(above, gripper_position, OPEN, noise)
        if self.phase == "descend":
            if np.linalg.norm(cube - gripper_position) < 0.01:
                self.phase = "close"
            return _p_control(cube, gripper_position, OPEN, noise)
        if self.phase == "close":
            self.close_steps -= 1
            if self.close_steps <= 0:
                self.phase = "carry"
            return _p_control(gripper_position, gripper_position, CLOSE, noise)
        return _p_control(self.carry_target, gripper_position, CLOSE, noise)


def generate_fetch(
    env_id: str,
    n_steps: int,
    seed: int = 0,
    noise: float = DEFAULT_NOISE,
    keep_actions: bool = False,
    progress_bar: bool = True,
    fumble_prob: float = 0.3,
) -> ObservationDataset:
    """
    Generate non-expert Fetch episodes (one env episode of 50 steps each; the last may be cut short).

    :param env_id: "FetchReach-v4" or "FetchPickAndPlace-v4"
    :param n_steps: Number of transitions
    :param seed: Seed of the env resets and of the scripts
    :param noise: Standard deviation of the Gaussian action noise (before clipping)
    :param keep_actions: Whether to store the actions
    :param progress_bar: Whether to show a progress bar
    :param fumble_prob: PickAndPlace: probability that a grasp is cut short
    :return: The dataset: observation (10 or 25 dims), achieved_goal (3: gripper or cube position)
    """

    def new_script(env: gym.Env, rng: np.random.Generator, obs: dict[str, np.ndarray]) -> ReachScript | PickAndPlaceScript:
        if env_id in REACH_ENV_IDS:
            return ReachScript(rng, obs["achieved_goal"].copy())
        return PickAndPlaceScript(rng, obs["desired_goal"].copy(), fumble_prob)

    return generate_scripted(
        env_id,
        SUPPORTED_ENV_IDS,
        new_script,
        n_steps,
        seed,
        noise,
        keep_actions,
        progress_bar,
        "fetch-scripted-noisy",
        fumble_prob=fumble_prob,
    )
