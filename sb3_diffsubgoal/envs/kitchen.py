"""
FrankaKitchen with Box goals (the package's stand-in for CALVIN, which is not on PyPI).

gymnasium-robotics' ``FrankaKitchen-v1`` has dict-valued goals and a ``compute_reward`` that is not vectorised and
mutates the env (it records task completions), so HER cannot use it. :class:`FrankaKitchenGoalEnv` concatenates the
object joint positions of the chosen tasks into one ``achieved_goal`` vector, uses the fixed task targets as
``desired_goal`` and counts completed tasks in a vectorised, side-effect-free ``compute_reward`` (1 per task within
0.3, like CALVIN's 1 per subtask).
"""

from __future__ import annotations

from typing import Any, cast

import gymnasium as gym
import numpy as np
from gymnasium import spaces

KITCHEN_GOAL_ID = "FrankaKitchenGoal-v1"
KITCHEN_EPISODE_STEPS = 280
DEFAULT_TASKS = ("microwave", "kettle", "light switch", "slide cabinet")  # the D4RL kitchen-mixed tasks
TASK_THRESHOLD = 0.3  # gymnasium-robotics BONUS_THRESH: a task is done when its elements are within 0.3 (L2)
# FrankaKitchen-v1 observation: robot qpos 9, robot qvel 9, object qpos 21, object qvel 20; the task element
# indices of gymnasium-robotics index the full qpos, whose object part starts at 9 while the observation's starts at 18.
_OBJECT_QPOS_OFFSET_IN_OBS = 18 - 9


def task_elements() -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """
    gymnasium-robotics' per-task qpos indices and target values.

    :return: ``(indices, goals)`` keyed by task name.
    """
    from gymnasium_robotics.envs.franka_kitchen.kitchen_env import OBS_ELEMENT_GOALS, OBS_ELEMENT_INDICES

    return OBS_ELEMENT_INDICES, OBS_ELEMENT_GOALS


def goal_slices(tasks: tuple[str, ...]) -> list[slice]:
    """
    Where each task's elements lie in the concatenated goal vector.

    :param tasks: Task names, in goal order.
    :return: One slice per task.
    """
    indices, _ = task_elements()
    slices, start = [], 0
    for task in tasks:
        slices.append(slice(start, start + len(indices[task])))
        start += len(indices[task])
    return slices


def goal_dim_names(tasks: tuple[str, ...] = DEFAULT_TASKS) -> list[str]:
    """
    A name for each coordinate of the goal vector: the task's object (``"microwave"``), indexed when it has several
    joint values (``"kettle[0]"`` ... ``"kettle[6]"``).

    :param tasks: Task names, in goal order.
    :return: One name per goal coordinate.
    """
    names = []
    for task, part in zip(tasks, goal_slices(tasks), strict=True):
        size = part.stop - part.start
        names += [task] if size == 1 else [f"{task}[{index}]" for index in range(size)]
    return names


def achieved_goal_from_observation(observation: np.ndarray, tasks: tuple[str, ...] = DEFAULT_TASKS) -> np.ndarray:
    """
    The achieved goal of FrankaKitchen observations (φ: the tasks' object joint positions, observation noise included).

    :param observation: (..., 59) FrankaKitchen-v1 observations.
    :param tasks: Task names, in goal order.
    :return: (..., goal_dim) achieved goals.
    """
    indices, _ = task_elements()
    columns = np.concatenate([np.asarray(indices[task]) + _OBJECT_QPOS_OFFSET_IN_OBS for task in tasks])
    return np.asarray(observation)[..., columns]


class FrankaKitchenGoalEnv(gym.Env):
    """
    ``FrankaKitchen-v1`` with Box ``achieved_goal`` / ``desired_goal`` over ``tasks`` and a count-of-tasks reward.

    The episode terminates when every task is done; ``info["success"]`` says so, ``info["tasks_completed"]`` counts.

    :param tasks: Tasks whose object states form the goal (names of gymnasium-robotics' ``OBS_ELEMENT_GOALS``).
    :param kitchen_kwargs: Passed to ``gym.make("FrankaKitchen-v1", ...)`` (e.g. ``object_noise_ratio``).
    """

    metadata: dict[str, Any] = {"render_modes": []}

    def __init__(self, tasks: tuple[str, ...] | list[str] = DEFAULT_TASKS, **kitchen_kwargs: Any) -> None:
        import gymnasium_robotics

        gym.register_envs(gymnasium_robotics)
        indices, goals = task_elements()
        unknown = [task for task in tasks if task not in indices]
        if unknown or not tasks:
            raise ValueError(f"unknown kitchen tasks {unknown} in {list(tasks)}; known: {sorted(indices)}")
        self.tasks = tuple(tasks)
        kitchen = gym.make(
            "FrankaKitchen-v1",
            tasks_to_complete=list(self.tasks),
            terminate_on_tasks_completed=False,
            max_episode_steps=np.iinfo(np.int32).max,
            **kitchen_kwargs,
        )
        self.kitchen = cast(Any, kitchen.unwrapped)  # gymnasium-robotics' KitchenEnv (an untyped package)
        self._slices = goal_slices(self.tasks)
        self.goal = np.concatenate([np.asarray(goals[task], dtype=np.float64) for task in self.tasks])
        goal_space = spaces.Box(-np.inf, np.inf, shape=self.goal.shape, dtype=np.float64)
        self.observation_space = spaces.Dict(
            {
                "observation": self.kitchen.observation_space["observation"],
                "achieved_goal": goal_space,
                "desired_goal": goal_space,
            }
        )
        self.action_space = self.kitchen.action_space

    def tasks_done(self, achieved_goal: np.ndarray, desired_goal: np.ndarray) -> np.ndarray:
        """
        Which tasks are done, vectorised.

        :param achieved_goal: (..., goal_dim) achieved goals.
        :param desired_goal: (..., goal_dim) desired goals.
        :return: (..., n_tasks) booleans.
        """
        difference = np.asarray(achieved_goal) - np.asarray(desired_goal)
        return np.stack([np.linalg.norm(difference[..., part], axis=-1) < TASK_THRESHOLD for part in self._slices], -1)

    def compute_reward(self, achieved_goal: np.ndarray, desired_goal: np.ndarray, info: Any) -> np.ndarray:
        """
        Number of tasks done (0 .. n_tasks), vectorised and without side effects.

        :param achieved_goal: (..., goal_dim) achieved goals.
        :param desired_goal: (..., goal_dim) desired goals.
        :param info: Unused.
        :return: (...) float32 rewards.
        """
        return self.tasks_done(achieved_goal, desired_goal).sum(-1).astype(np.float32)

    def _convert(self, obs: dict[str, Any]) -> dict[str, np.ndarray]:
        achieved = np.concatenate([np.asarray(obs["achieved_goal"][task], dtype=np.float64) for task in self.tasks])
        return {"observation": np.array(obs["observation"]), "achieved_goal": achieved, "desired_goal": self.goal.copy()}

    def _info(self, obs: dict[str, np.ndarray]) -> dict[str, Any]:
        done = self.tasks_done(obs["achieved_goal"], obs["desired_goal"])
        return {"success": bool(done.all()), "is_success": bool(done.all()), "tasks_completed": int(done.sum())}

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[dict, dict]:
        super().reset(seed=seed)
        obs, _ = self.kitchen.reset(seed=seed)
        obs = self._convert(obs)
        return obs, self._info(obs)

    def step(self, action: np.ndarray) -> tuple[dict, float, bool, bool, dict]:
        obs, *_ = self.kitchen.step(action)
        obs = self._convert(obs)
        info = self._info(obs)
        reward = float(self.compute_reward(obs["achieved_goal"], obs["desired_goal"], None))
        return obs, reward, info["success"], False, info

    @property
    def robot(self) -> Any:
        """The inner ``FrankaRobot`` (MuJoCo model and data), for scripted controllers."""
        return self.kitchen.robot_env

    def close(self) -> None:
        self.kitchen.close()


def register_kitchen_env() -> None:
    """Register ``FrankaKitchenGoal-v1`` (idempotent)."""
    if KITCHEN_GOAL_ID not in gym.registry:
        gym.register(
            id=KITCHEN_GOAL_ID,
            entry_point="sb3_diffsubgoal.envs.kitchen:FrankaKitchenGoalEnv",
            max_episode_steps=KITCHEN_EPISODE_STEPS,
        )
