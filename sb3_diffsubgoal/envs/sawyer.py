"""
SawyerReach as a goal-conditioned env: metaworld's ``reach-v3`` with the paper's interface (3-D observation = 3-D
achieved goal = the gripper's tool-centre point, 3-D action) and a vectorised HER reward.

Two versions. ``SawyerReach-v0`` keeps metaworld's reach task (1 cm per action unit, 5 simulation frames per step so
the hand lags its mocap target, goals 0.2-0.35 m from the start, 100 steps). ``SawyerReach-v1`` takes the task
parameters of multiworld's ``SawyerReachXYZEnv`` as the goal-conditioned RL benchmarks use it (the WGCSL/GoFAR copy
of multiworld's Sawyer base, which sets them): 2 cm per action unit, 50 simulation frames per step (the hand reaches
its mocap target within the step), goals uniform in the box (-0.2, 0.55, 0.05)-(0.2, 0.75, 0.3) that also bounds
the hand, 50 steps.

metaworld (``pip install "sb3-diffsubgoal[metaworld]"``, 3.0.0: 3.1 pins an incompatible mujoco) is imported only
when the env is made.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

SAWYER_REACH_ID = "SawyerReach-v0"
SAWYER_EPISODE_STEPS = 100
SAWYER_REACH_V1_ID = "SawyerReach-v1"
SAWYER_V1_EPISODE_STEPS = 50
# multiworld's SawyerReachXYZEnv as benchmarked (WGCSL's copy of multiworld's Sawyer base): goal and hand box,
# metres per action unit, simulation frames per step
V1_GOAL_LOW = np.array([-0.2, 0.55, 0.05])
V1_GOAL_HIGH = np.array([0.2, 0.75, 0.3])
V1_ACTION_SCALE = 0.02
V1_FRAME_SKIP = 50
SUCCESS_RADIUS = 0.05  # metaworld reach-v3: success when ||tcp_center - target|| <= 0.05
GRIPPER_ACTION = -1.0  # the gripper stays open; it plays no part in reaching
# Where the tool-centre point can go (metaworld's hand space; the reach goals lie in x [-0.1, 0.1], y [0.8, 0.9],
# z [0.05, 0.3]); observations are not clipped to it, it bounds the observation space.
WORKSPACE_LOW = np.array([-0.525, 0.348, -0.0525])
WORKSPACE_HIGH = np.array([0.525, 1.025, 0.7])


def _make_reach_v3(seed: int | None) -> Any:
    """
    Create metaworld's goal-observable reach-v3 with goals drawn anew at each reset from the env's seeded RNG.

    :param seed: Seed of metaworld's RNG (None: 0).
    :return: The metaworld env.
    """
    try:
        from metaworld.env_dict import ALL_V3_ENVIRONMENTS_GOAL_OBSERVABLE
    except ImportError as error:
        raise ImportError(f"{SAWYER_REACH_ID} needs metaworld: pip install 'sb3-diffsubgoal[metaworld]'") from error
    env_class = ALL_V3_ENVIRONMENTS_GOAL_OBSERVABLE["reach-v3-goal-observable"]
    # metaworld types the values as type[SawyerXYZEnv]; its goal-observable classes do take seed=
    env = env_class(seed=0 if seed is None else seed)  # type: ignore[call-arg]
    env._freeze_rand_vec = False  # metaworld keeps one goal forever by default
    env.seeded_rand_vec = True  # ... and draws new ones from the global np.random unless told otherwise
    env.max_path_length = np.iinfo(np.int64).max  # the TimeLimit of the registration ends episodes
    return env


class SawyerReachGoalEnv(gym.Env):
    """
    metaworld ``reach-v3`` as a GoalEnv: ``observation`` and ``achieved_goal`` are the tool-centre point (the finger
    midpoint, 4.5 cm below the hand position metaworld reports), ``desired_goal`` the target. The action is a 3-D
    end-effector displacement in [-1, 1] (1 cm per unit); the gripper is held open.

    :param reward_type: ``"sparse"`` (0 within ``SUCCESS_RADIUS``, else -1) or ``"dense"`` (minus the distance).
    :param render_mode: Unused (metaworld renders through its own env).
    :param action_scale: Metres of end-effector displacement per action unit (metaworld: 0.01)
    :param frame_skip: Simulation frames per step (metaworld: 5)
    :param goal_low: With ``goal_high``: goals uniform in this box (drawn from the env's seeded RNG), which also bounds
        the tool-centre point; None keeps metaworld's reach goals
    :param goal_high: See ``goal_low``
    """

    metadata: dict[str, Any] = {"render_modes": []}

    def __init__(
        self,
        reward_type: str = "sparse",
        render_mode: str | None = None,
        action_scale: float = 0.01,
        frame_skip: int = 5,
        goal_low: Sequence[float] | None = None,
        goal_high: Sequence[float] | None = None,
    ) -> None:
        if reward_type not in ("sparse", "dense"):
            raise ValueError(f"reward_type must be 'sparse' or 'dense', got {reward_type!r}")
        if (goal_low is None) != (goal_high is None):
            raise ValueError("goal_low and goal_high are given together (a box) or not at all")
        if action_scale <= 0 or frame_skip < 1:
            raise ValueError(f"action_scale must be > 0 and frame_skip >= 1, got {action_scale} and {frame_skip}")
        self.reward_type = reward_type
        self.render_mode = render_mode
        self.goal_box = None if goal_low is None else (np.asarray(goal_low, float), np.asarray(goal_high, float))
        self.sawyer = _make_reach_v3(None)
        self.sawyer.action_scale = action_scale
        self.sawyer.frame_skip = frame_skip
        point = spaces.Box(WORKSPACE_LOW, WORKSPACE_HIGH, dtype=np.float64)
        self.observation_space = spaces.Dict({"observation": point, "achieved_goal": point, "desired_goal": point})
        self.action_space = spaces.Box(-1.0, 1.0, shape=(3,), dtype=np.float32)

    def _observation(self) -> dict[str, np.ndarray]:
        tcp = np.array(self.sawyer.tcp_center, dtype=np.float64)
        return {"observation": tcp.copy(), "achieved_goal": tcp, "desired_goal": np.array(self.sawyer._target_pos)}

    def compute_reward(self, achieved_goal: np.ndarray, desired_goal: np.ndarray, info: Any) -> np.ndarray:
        """
        HER reward, vectorised over leading dimensions and free of side effects.

        :param achieved_goal: (..., 3) achieved goals.
        :param desired_goal: (..., 3) desired goals.
        :param info: Unused.
        :return: (...) rewards.
        """
        distance = np.linalg.norm(np.asarray(achieved_goal) - np.asarray(desired_goal), axis=-1)
        if self.reward_type == "dense":
            return -distance
        return -(distance > SUCCESS_RADIUS).astype(np.float32)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[dict, dict]:
        super().reset(seed=seed)
        if seed is not None:
            self.sawyer.seed(seed)
        self.sawyer.reset()
        if self.goal_box is not None:
            low, high = self.goal_box
            self.sawyer._target_pos = self.np_random.uniform(low, high)
            # the mocap moves the hand; the box bounds the tool-centre point, a fixed offset below it
            offset = np.asarray(self.sawyer.hand_init_pos) - np.asarray(self.sawyer.tcp_center)
            self.sawyer.mocap_low, self.sawyer.mocap_high = low + offset, high + offset
        obs = self._observation()
        return obs, {"success": self._success(obs)}

    def _success(self, obs: dict[str, np.ndarray]) -> bool:
        return bool(np.linalg.norm(obs["achieved_goal"] - obs["desired_goal"]) <= SUCCESS_RADIUS)

    def step(self, action: np.ndarray) -> tuple[dict, float, bool, bool, dict]:
        action = np.clip(np.asarray(action, dtype=np.float64).reshape(3), -1.0, 1.0)
        self.sawyer.step(np.append(action, GRIPPER_ACTION))
        obs = self._observation()
        success = self._success(obs)
        reward = float(self.compute_reward(obs["achieved_goal"], obs["desired_goal"], None))
        return obs, reward, False, False, {"success": success, "is_success": success}

    def close(self) -> None:
        self.sawyer.close()


def register_sawyer_env() -> None:
    """Register ``SawyerReach-v0`` and ``-v1`` (idempotent; metaworld is imported only when the env is made)."""
    if SAWYER_REACH_ID not in gym.registry:
        gym.register(
            id=SAWYER_REACH_ID,
            entry_point="sb3_diffsubgoal.envs.sawyer:SawyerReachGoalEnv",
            max_episode_steps=SAWYER_EPISODE_STEPS,
        )
    if SAWYER_REACH_V1_ID not in gym.registry:
        gym.register(
            id=SAWYER_REACH_V1_ID,
            entry_point="sb3_diffsubgoal.envs.sawyer:SawyerReachGoalEnv",
            max_episode_steps=SAWYER_V1_EPISODE_STEPS,
            kwargs={
                "action_scale": V1_ACTION_SCALE,
                "frame_skip": V1_FRAME_SKIP,
                "goal_low": tuple(V1_GOAL_LOW),
                "goal_high": tuple(V1_GOAL_HIGH),
            },
        )
