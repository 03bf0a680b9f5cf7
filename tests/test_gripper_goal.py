"""GripperInGoal: a Fetch object task's goals with the gripper's position, the env's task itself unchanged."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import assert_diffsubgoal_learns_on_widened_goals, widened_dataset
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_diffsubgoal.common.wrappers import make_goal_env
from sb3_diffsubgoal.envs.gripper_goal import GripperInGoal, with_gripper_in_goal

ENV_ID = "FetchPickAndPlace-v4"


def _gripper_position(env) -> np.ndarray:
    fetch = env.unwrapped
    return fetch._utils.get_site_xpos(fetch.model, fetch.data, "robot0:grip")


def test_goals_hold_the_gripper_and_the_reward_and_success_stay_the_envs() -> None:
    """Achieved goal = [gripper site, object], desired = [target, target]; the same actions give the same rewards and
    successes as the bare env, and ``compute_reward`` (as HER calls it, through a monitored VecEnv) reads the
    object's part only."""
    bare, wrapped = make_goal_env(ENV_ID), GripperInGoal(make_goal_env(ENV_ID))
    observation, _ = bare.reset(seed=3)
    wrapped_observation, _ = wrapped.reset(seed=3)
    rng = np.random.default_rng(0)
    for _ in range(6):
        assert wrapped.observation_space.contains(wrapped_observation)
        assert np.allclose(wrapped_observation["achieved_goal"][:3], _gripper_position(wrapped))
        assert np.allclose(wrapped_observation["achieved_goal"][3:], observation["achieved_goal"])
        assert np.allclose(wrapped_observation["desired_goal"], np.tile(observation["desired_goal"], 2))
        assert np.array_equal(wrapped_observation["observation"], observation["observation"])
        action = rng.uniform(-1, 1, 4)
        observation, reward, _, _, info = bare.step(action)
        wrapped_observation, wrapped_reward, _, _, wrapped_info = wrapped.step(action)
        assert wrapped_reward == reward and wrapped_info["is_success"] == info["is_success"]

    goal = wrapped_observation["desired_goal"]
    object_at_target_gripper_away = np.concatenate([goal[:3] + 0.5, goal[3:]])
    object_away = np.concatenate([goal[:3], goal[3:] + 0.1])
    venv = DummyVecEnv([lambda: Monitor(GripperInGoal(make_goal_env(ENV_ID)))])
    rewards = venv.env_method(
        "compute_reward", np.stack([object_at_target_gripper_away, object_away]), np.stack([goal, goal]), [{}, {}], indices=[0]
    )[0]
    assert rewards.tolist() == [0.0, -1.0]


def test_an_env_without_an_object_is_refused() -> None:
    with pytest.raises(ValueError, match=r"GripperInGoal needs a Fetch env with an object.*FetchReach-v4"):
        GripperInGoal(make_goal_env("FetchReach-v4"))


def test_data_get_the_wrapped_envs_goals_and_diffsubgoal_learns_on_them() -> None:
    """``with_gripper_in_goal`` gives the data the wrapped env's goals (the bare data no longer fit the env), and
    DiffSubgoal trains on them with 6-D subgoals; its goal-reached test (``goal_threshold``) reads the whole vector, so
    a subgoal whose object part is met and whose gripper part is not is not reached."""
    env = GripperInGoal(make_goal_env(ENV_ID))
    data, goals = widened_dataset(env, ENV_ID, 300, with_gripper_in_goal)
    assert np.array_equal(goals.achieved_goal[:, :3], data.observation[:, :3])
    assert np.array_equal(goals.achieved_goal[:, 3:], data.achieved_goal)
    assert np.array_equal(goals.episode_lengths, data.episode_lengths) and goals.metadata["goal_space"] == "gripper_in_goal"
    with pytest.raises(ValueError, match="goal dim 6"):
        with_gripper_in_goal(goals)

    assert_diffsubgoal_learns_on_widened_goals(env, goals, goal_dim=6)
