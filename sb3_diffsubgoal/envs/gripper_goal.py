"""
A position the task is about as part of a goal env's goal: the gripper's for a Fetch object task (FetchPickAndPlace,
FetchPush, FetchSlide); the kitchen's end effector in :mod:`sb3_diffsubgoal.envs.kitchen_arm_goal`.

A Fetch object task's goal is the object's position alone. A subgoal in that space cannot say where the gripper should
go while the object lies still: on FetchPickAndPlace, DiffSubgoal's subgoals 15 steps ahead were met already on
44-71 % of its training steps, so the low level learnt nothing about approaching the object (benchmark.md,
FetchPickAndPlace). :class:`GripperInGoal` extends the goal to ``[gripper xyz, object xyz]``, the paper's idea of
subgoals in a richer space than the env's goals (ALGORITHM.md, section 2.2: the reference predicts raw states), kept
to the two positions the task is about. :class:`PositionInGoal` is what such wrappers share.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from sb3_diffsubgoal.datasets.format import ObservationDataset

GRIPPER_POSITION = slice(0, 3)  # Fetch observations start with the gripper's xyz (``grip_pos``)
POSITION_DIM = 3  # a position-in-goal wrapper's goals start with an xyz, then the env's own goal


def gripper_in_goal(observation: np.ndarray, achieved_goal: np.ndarray) -> np.ndarray:
    """
    ``[gripper xyz, object xyz]`` of Fetch object-task states.

    :param observation: Fetch observations, shape ``(..., D)`` (the gripper's xyz first)
    :param achieved_goal: Their achieved goals (the object's xyz), shape ``(..., 3)``
    :return: Shape ``(..., 3 + 3)``
    """
    return np.concatenate([observation[..., GRIPPER_POSITION], achieved_goal], axis=-1)


class PositionInGoal(gym.ObservationWrapper, gym.utils.RecordConstructorArgs):
    """
    A goal env whose goals also hold a position the task is about: ``achieved_goal = [position xyz, env's achieved
    goal]`` and ``desired_goal = [position target, env's desired goal]``. The task itself is unchanged:
    ``compute_reward``, the reward and ``info["is_success"]`` are the env's, on the env's part of the goal alone, so a
    model trained on the wrapped env is evaluated on the same success as one trained without it. What changes is what
    a goal-conditioned agent is told: a subgoal in this space says where the position (a gripper, an end effector)
    should go, and a goal-reached test on the whole vector (DiffSubgoal's ``goal_threshold``) rewards its approach.
    Subclasses say which position (:meth:`position`) and where it should end (:meth:`position_target`).

    :param env: A goal env with Box goals
    """

    def __init__(self, env: gym.Env) -> None:
        gym.utils.RecordConstructorArgs.__init__(self)
        gym.ObservationWrapper.__init__(self, env)
        space = env.observation_space
        assert isinstance(space, spaces.Dict), f"a goal env has Dict observations, got {space}"
        env_goal = space["achieved_goal"]
        assert isinstance(env_goal, spaces.Box), f"{type(self).__name__} needs Box goals, got {env_goal}"
        goal_space = spaces.Box(-np.inf, np.inf, (POSITION_DIM + env_goal.shape[0],), env_goal.dtype)
        self.observation_space = spaces.Dict(
            {"observation": space["observation"], "achieved_goal": goal_space, "desired_goal": goal_space}
        )

    def position(self, observation: np.ndarray) -> np.ndarray:
        """The position of the env's observation ``(D,)``, shape ``(3,)``."""
        raise NotImplementedError

    def position_target(self, desired_goal: np.ndarray) -> np.ndarray:
        """Where the position should be when the env's desired goal ``(G,)`` is met, shape ``(3,)``."""
        raise NotImplementedError

    def observation(self, observation: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        target = observation["desired_goal"]
        position = self.position(observation["observation"])
        return {
            "observation": observation["observation"],
            "achieved_goal": np.concatenate([position, observation["achieved_goal"]], axis=-1),
            "desired_goal": np.concatenate([self.position_target(target), target], axis=-1),
        }

    def compute_reward(self, achieved_goal: np.ndarray, desired_goal: np.ndarray, info: Any) -> np.ndarray:
        """The env's reward of the env's part of the goals (batched or single), as HER calls it."""
        env_part = slice(POSITION_DIM, None)
        compute_reward = self.env.get_wrapper_attr("compute_reward")
        return compute_reward(achieved_goal[..., env_part], desired_goal[..., env_part], info)


class GripperInGoal(PositionInGoal):
    """
    A Fetch object task whose goals hold the gripper's position: ``achieved_goal = [gripper xyz, object xyz]`` and
    ``desired_goal = [target, target]`` (the gripper at the object's target, where a pick-and-place ends with the
    object held); reward and success stay the env's (:class:`PositionInGoal`). Offline data get the same goals
    through :func:`with_gripper_in_goal`.

    :param env: A Fetch env with an object (``env.unwrapped.has_object``): FetchPickAndPlace, FetchPush, FetchSlide
    """

    def __init__(self, env: gym.Env) -> None:
        if not getattr(env.unwrapped, "has_object", False):
            raise ValueError(
                f"GripperInGoal needs a Fetch env with an object (FetchPickAndPlace, FetchPush, FetchSlide), got "
                f"{env.spec.id if env.spec else type(env.unwrapped).__name__}: its goal is no object's position"
            )
        super().__init__(env)

    def position(self, observation: np.ndarray) -> np.ndarray:
        return observation[..., GRIPPER_POSITION]

    def position_target(self, desired_goal: np.ndarray) -> np.ndarray:
        return desired_goal


def with_position_in_goal(dataset: ObservationDataset, positions: np.ndarray, goal_space: str) -> ObservationDataset:
    """
    A dataset whose achieved goals are ``[position, achieved goal]`` (a :class:`PositionInGoal` wrapper's);
    observations, episodes and actions are kept.

    :param dataset: Data of the unwrapped env
    :param positions: One position per state, shape ``(N, 3)``
    :param goal_space: The wrapper's name for the new goals, kept as the metadata's ``goal_space``
    :return: A new dataset
    """
    return ObservationDataset(
        dataset.observation,
        np.concatenate([positions, dataset.achieved_goal], axis=-1),
        dataset.episode_lengths,
        actions=dataset.actions,
        metadata={**dataset.metadata, "goal_space": goal_space},
        source=dataset.source,
    )


def with_gripper_in_goal(dataset: ObservationDataset) -> ObservationDataset:
    """
    The dataset of a Fetch object task with the goals of :class:`GripperInGoal`: each state's achieved goal becomes
    ``[gripper xyz, object xyz]``; observations, episodes and actions are kept.

    :param dataset: Data of the unwrapped env (achieved goals: the object's xyz)
    :return: A new dataset (its metadata say ``goal_space: "gripper_in_goal"``)
    """
    if dataset.goal_dim != 3 or dataset.observation_dim < GRIPPER_POSITION.stop + 3:
        raise ValueError(
            f"{dataset.source}: with_gripper_in_goal needs a Fetch object task's data (3-D achieved goals, the "
            f"gripper's xyz first in the observation), got goal dim {dataset.goal_dim} and observation dim "
            f"{dataset.observation_dim}"
        )
    return with_position_in_goal(dataset, dataset.observation[:, GRIPPER_POSITION], "gripper_in_goal")
