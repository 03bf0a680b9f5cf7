"""EndEffectorInGoal: the kitchen's goals with the end effector's position, the env's tasks themselves unchanged."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import assert_diffsubgoal_learns_on_widened_goals, widened_dataset
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_diffsubgoal.common.wrappers import make_goal_env
from sb3_diffsubgoal.envs.kitchen_arm_goal import EndEffectorInGoal, with_end_effector_in_goal

ENV_ID = "FrankaKitchenGoal-v1"


def _end_effector(env) -> np.ndarray:
    robot = env.unwrapped.robot
    return robot.data.site("end_effector").xpos.copy()


def test_goals_hold_the_end_effector_and_the_reward_and_success_stay_the_envs() -> None:
    """Achieved goal = [end-effector site, object joints] (the site from the observed joint angles, within their
    noise), desired = [home, task targets]; the same actions give the bare env's rewards and successes, and
    ``compute_reward`` (as HER calls it, through a monitored VecEnv) reads the objects' part only."""
    bare, wrapped = make_goal_env(ENV_ID), EndEffectorInGoal(make_goal_env(ENV_ID))
    observation, _ = bare.reset(seed=3)
    wrapped_observation, _ = wrapped.reset(seed=3)
    home = wrapped_observation["desired_goal"][:3]
    assert np.linalg.norm(wrapped_observation["achieved_goal"][:3] - home) < 0.01  # a reset puts the arm at home
    rng = np.random.default_rng(0)
    for _ in range(20):
        assert wrapped.observation_space.contains(wrapped_observation)
        assert np.linalg.norm(wrapped_observation["achieved_goal"][:3] - _end_effector(wrapped)) < 0.005
        assert np.allclose(wrapped_observation["achieved_goal"][3:], observation["achieved_goal"], atol=0.01)
        assert np.array_equal(wrapped_observation["desired_goal"], np.concatenate([home, observation["desired_goal"]]))
        action = rng.uniform(-1, 1, bare.action_space.shape)
        observation, reward, _, _, info = bare.step(action)
        wrapped_observation, wrapped_reward, _, _, wrapped_info = wrapped.step(action)
        assert wrapped_reward == reward and wrapped_info["is_success"] == info["is_success"]
    assert np.linalg.norm(wrapped_observation["achieved_goal"][:3] - home) > 0.05  # random actions moved the arm

    goal = wrapped_observation["desired_goal"]
    tasks_done_arm_away = np.concatenate([goal[:3] + 0.5, goal[3:]])
    venv = DummyVecEnv([lambda: Monitor(EndEffectorInGoal(make_goal_env(ENV_ID)))])
    rewards = venv.env_method(
        "compute_reward", np.stack([tasks_done_arm_away, wrapped_observation["achieved_goal"]]), np.stack([goal, goal]),
        [{}, {}], indices=[0],
    )[0]  # fmt: skip
    assert rewards[0] == 4.0 and rewards[1] == bare.unwrapped.compute_reward(observation["achieved_goal"], goal[3:], None)


def test_an_env_other_than_the_kitchen_is_refused() -> None:
    with pytest.raises(ValueError, match=r"EndEffectorInGoal needs FrankaKitchenGoal-v1, got FetchReach-v4"):
        EndEffectorInGoal(make_goal_env("FetchReach-v4"))


def test_data_get_the_wrapped_envs_goals_and_diffsubgoal_learns_on_them() -> None:
    """``with_end_effector_in_goal`` gives the data the wrapped env's goals (each episode starts with the arm at
    home), refuses other envs' data, and DiffSubgoal trains on them with 14-D subgoals, its goal-reached test reading
    the end effector too."""
    env = EndEffectorInGoal(make_goal_env(ENV_ID))
    data, goals = widened_dataset(env, ENV_ID, 400, with_end_effector_in_goal)
    assert (
        np.array_equal(goals.achieved_goal[:, 3:], data.achieved_goal)
        and goals.metadata["goal_space"] == "end_effector_in_goal"
    )
    starts = np.concatenate([[0], np.cumsum(data.episode_lengths)[:-1]])
    home = env.kinematics.home
    assert np.linalg.norm(goals.achieved_goal[starts, :3] - home, axis=1).max() < 0.01
    assert np.median(np.linalg.norm(goals.achieved_goal[:, :3] - home, axis=1)) > 0.1  # the scripted arm travels
    for model_env in (None, env):  # widened data are refused, whether the kitchen's model comes bare or wrapped
        with pytest.raises(ValueError, match=r"11-D goals.*goal dim 14"):
            with_end_effector_in_goal(goals, model_env)
    assert np.array_equal(with_end_effector_in_goal(data, env).achieved_goal, goals.achieved_goal)

    assert_diffsubgoal_learns_on_widened_goals(env, goals, goal_dim=14)


def test_a_generated_source_gives_the_data_the_wrapped_envs_goals(tmp_path, monkeypatch) -> None:
    """``&goals=end_effector_in_goal`` (rl-zoo3's route to the wrapper): a source whose goals disagree with the env's
    is refused before anything is generated, naming the parameter; the loaded data hold the end effector's position
    from their own joint angles and the cached data keep the generator's 11-D goals."""
    from sb3_diffsubgoal.datasets import DatasetError, cached_dataset_path, check_dataset_source, load_dataset
    from sb3_diffsubgoal.datasets.cache import CACHE_ENV_VAR
    from sb3_diffsubgoal.datasets.sources import load_dataset_source
    from sb3_diffsubgoal.envs.kitchen_arm_goal import EndEffectorKinematics

    monkeypatch.setenv(CACHE_ENV_VAR, str(tmp_path))
    plain_source = f"generated:{ENV_ID}?n_steps=120&seed=1"
    source = plain_source + "&goals=end_effector_in_goal"
    wrapped, plain = EndEffectorInGoal(make_goal_env(ENV_ID)), make_goal_env(ENV_ID)
    for env, wrong, shape in ((wrapped, plain_source, 11), (plain, source, 14)):
        with pytest.raises(DatasetError, match=rf"'achieved_goal' has shape \({shape},\).*'&goals=end_effector_in_goal'"):
            check_dataset_source(wrong, env.observation_space, ENV_ID)
    assert not (tmp_path / "datasets").exists()  # refused before anything was generated

    checked = check_dataset_source(source, wrapped.observation_space, ENV_ID)
    data = load_dataset_source(checked, wrapped.observation_space, env_id=ENV_ID)
    cached = load_dataset(cached_dataset_path(ENV_ID, 120, seed=1))
    kinematics = EndEffectorKinematics(wrapped.unwrapped.robot)
    assert data.goal_dim == 14 and cached.goal_dim == 11 and np.array_equal(data.achieved_goal[:, 3:], cached.achieved_goal)
    assert np.allclose(data.achieved_goal[:, :3], kinematics.positions(cached.observation))
    assert np.ptp(data.achieved_goal[:, :3], axis=0).max() > 0.05  # the scripted arm moved: the positions are not home
