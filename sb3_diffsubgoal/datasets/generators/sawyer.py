"""Non-expert SawyerReach data: a noisy proportional reacher that wanders between random points and often stops short."""

from __future__ import annotations

import importlib.metadata

import numpy as np

from sb3_diffsubgoal.datasets.format import ObservationDataset
from sb3_diffsubgoal.datasets.generators.common import generate_scripted
from sb3_diffsubgoal.envs.sawyer import SAWYER_REACH_ID, SAWYER_REACH_V1_ID

SUPPORTED_ENV_IDS = (SAWYER_REACH_ID, SAWYER_REACH_V1_ID)
DEFAULT_NOISE = 0.3
GAIN = 10.0
# Random targets cover the reach goal box of v0 (x [-0.1, 0.1], y [0.8, 0.9], z [0.05, 0.3]) and the space between it
# and the start position (0, 0.6, 0.15), with a margin; v1's box (x [-0.2, 0.2], y [0.55, 0.75], z [0.05, 0.3]) lies
# inside, and v1 keeps the hand in its box.
TARGET_LOW = np.array([-0.25, 0.45, 0.05])
TARGET_HIGH = np.array([0.25, 0.95, 0.35])


class WanderingReacher:
    """
    Move toward a target with noisy proportional control; the target is the env goal (probability ``p_env_goal``)
    or a random point, and is replaced by a random point after arrival or after ``patience`` steps.

    :param rng: Random generator.
    :param goal: The episode's env goal.
    :param p_env_goal: Probability that the first target is the env goal.
    :param patience: Steps before a new target is drawn anyway.
    """

    def __init__(self, rng: np.random.Generator, goal: np.ndarray, p_env_goal: float = 0.5, patience: int = 40) -> None:
        self.rng, self.patience = rng, patience
        self.target = goal.copy() if rng.random() < p_env_goal else self._random_target()
        self.steps_on_target = 0

    def _random_target(self) -> np.ndarray:
        return self.rng.uniform(TARGET_LOW, TARGET_HIGH)

    def act(self, observation: np.ndarray, noise: np.ndarray) -> np.ndarray:
        self.steps_on_target += 1
        if np.linalg.norm(self.target - observation) < 0.02 or self.steps_on_target > self.patience:
            self.target, self.steps_on_target = self._random_target(), 0
        return np.clip(GAIN * (self.target - observation) + noise, -1.0, 1.0)


def generate_sawyer(
    env_id: str,
    n_steps: int,
    seed: int = 0,
    noise: float = DEFAULT_NOISE,
    keep_actions: bool = False,
    progress_bar: bool = True,
    p_env_goal: float = 0.5,
) -> ObservationDataset:
    """
    Generate non-expert SawyerReach episodes (one env episode each: 100 steps for v0, 50 for v1; the last may be cut
    short).

    :param env_id: ``"SawyerReach-v0"`` or ``"SawyerReach-v1"``.
    :param n_steps: Number of transitions.
    :param seed: Seed of the env resets and of the script.
    :param noise: Standard deviation of the Gaussian action noise (before clipping).
    :param keep_actions: Whether to store the actions.
    :param progress_bar: Whether to show a progress bar.
    :param p_env_goal: Probability that an episode first heads for its env goal.
    :return: The dataset: observation = achieved_goal = tool-centre point (3).
    """
    return generate_scripted(
        env_id,
        SUPPORTED_ENV_IDS,
        lambda env, rng, obs: WanderingReacher(rng, obs["desired_goal"], p_env_goal),
        n_steps,
        seed,
        noise,
        keep_actions,
        progress_bar,
        "sawyer-wandering-reacher",
        p_env_goal=p_env_goal,
        metaworld_version=importlib.metadata.version("metaworld"),
    )
