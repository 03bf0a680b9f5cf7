"""Argument checks of DiffSubgoal: hyperparameters, replay buffer class, env type, dataset file and dims, VecNormalize."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from helpers import TINY, make_env, make_model
from stable_baselines3.common.buffers import DictReplayBuffer
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

from sb3_diffsubgoal.common.buffers import DiffSubgoalHerReplayBuffer
from sb3_diffsubgoal.datasets import DatasetError, ObservationDataset
from sb3_diffsubgoal.diffsubgoal import DiffSubgoal


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        (dict(subgoal_steps=0), "subgoal_steps"),
        (dict(subgoal_steps=-3), "subgoal_steps"),
        (dict(subgoal_steps=2.5), "subgoal_steps"),
        (dict(subgoal_interval=0), "subgoal_interval"),
        (dict(n_subgoal_samples=0), "n_subgoal_samples"),
        (dict(n_diffusion_steps=0), "n_diffusion_steps"),
        (dict(pretrain_batch_size=0), "pretrain_batch_size"),
        (dict(expectile=1.0), "expectile"),
        (dict(expectile=0.0), "expectile"),
        (dict(rnd_coef=-1), "rnd_coef"),
        (dict(pretrain_steps=-1), "pretrain_steps"),
        (dict(subgoal_pretrain_steps=0), "subgoal_pretrain_steps"),
        (dict(subgoal_pretrain_steps=2.5), "subgoal_pretrain_steps"),
        (dict(guidance_coef_start=float("nan")), "guidance_coef_start"),
        (dict(subgoal_learning_rate=0.0), "subgoal_learning_rate"),
        (dict(goal_threshold=0), "goal_threshold"),
        (dict(replay_buffer_class=DictReplayBuffer), "replay_buffer_class"),
        (dict(failure_terminations=True, replay_buffer_kwargs=dict(relabel_reward="env")), "failure_terminations"),
    ],
)
def test_bad_hyperparameters(env, kwargs, name):
    with pytest.raises(ValueError, match=name):
        make_model(env, **kwargs)


def test_buffer_subclass_accepted_and_kwargs_override(env):
    class MyBuffer(DiffSubgoalHerReplayBuffer):
        pass

    model = make_model(env, replay_buffer_class=MyBuffer, replay_buffer_kwargs=dict(n_sampled_goal=2), subgoal_steps=7)
    assert model.replay_buffer_kwargs["n_sampled_goal"] == 2
    assert model.replay_buffer_kwargs["future_offset_scale"] == 7.0
    assert model.replay_buffer_kwargs["relabel_reward"] == "goal_reached"
    assert type(model.replay_buffer) is MyBuffer and model.replay_buffer.n_sampled_goal == 2


def test_non_goal_env_rejected():
    with pytest.raises(ValueError, match="goal env"):
        DiffSubgoal("MultiInputPolicy", gym.make("Pendulum-v1"), **TINY)


def test_missing_dataset_file(env, tmp_path):
    with pytest.raises(FileNotFoundError, match="offline_dataset"):
        make_model(env, offline_dataset=tmp_path / "missing.npz")


def wrong_dim_dataset() -> ObservationDataset:
    rng = np.random.default_rng(0)
    observation = rng.normal(size=(20, 3)).astype(np.float32)
    return ObservationDataset(observation, observation[:, :2].copy(), np.array([10, 10]))


def test_wrong_dataset_dims_object(env):
    with pytest.raises(DatasetError, match="observation"):
        make_model(env, offline_dataset=wrong_dim_dataset())


def test_wrong_dataset_dims_path(tmp_path):
    path = wrong_dim_dataset().save(tmp_path / "bad.npz")
    model = make_model(make_env(), offline_dataset=path)
    with pytest.raises(DatasetError, match="observation"):
        model.learn(10)
    assert not model._pretrained


def test_vec_normalize_rejected():
    vec_env = VecNormalize(DummyVecEnv([make_env]))
    model = make_model(vec_env)
    with pytest.raises(ValueError, match="VecNormalize"):
        model.learn(10)
    vec_env.close()
