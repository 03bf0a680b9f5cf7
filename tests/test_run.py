"""DiffSubgoal learns on a tiny PointMaze set-up: with and without a dataset, two envs, each option briefly."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th
from helpers import EPISODE_STEPS, column, count_pretrain_calls, make_env, make_model, read_csv
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.logger import configure
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv


def test_learn_with_dataset_pretrains_once(trained, dataset):
    model, calls, log_dir, value_before = trained
    assert calls == [0] and model._pretrained
    assert not model.online_subgoal_training
    store = model.replay_buffer.trajectories
    assert (store.n_trajectories, store.n_online_trajectories, store.n_states) == (dataset.n_episodes, 0, dataset.n_states)
    assert any(not th.equal(a, b) for a, b in zip(value_before, model.value_net.parameters(), strict=True))
    # normalisers fitted on the dataset; V and pi_h see [observation, achieved_goal]
    np.testing.assert_allclose(model.subgoal_policy.goal_normalizer.low.numpy(), dataset.achieved_goal.min(axis=0), atol=1e-6)
    states = np.concatenate([dataset.observation, dataset.achieved_goal], axis=1)
    np.testing.assert_allclose(model.value_net.state_normalizer.mean.numpy(), states.mean(axis=0), atol=1e-5)
    rows = read_csv(log_dir / "progress.csv")
    assert column(rows, "pretrain/steps")[-1] == 100
    assert np.isfinite(column(rows, "pretrain/value_loss")).all() and column(rows, "pretrain/denoising_loss")
    # pretrained subgoals are used at once: the guidance critic is trained
    assert column(rows, "train/guidance_loss") and column(rows, "train/guidance_coef")[-1] > 0

    model.learn(60, reset_num_timesteps=False)
    assert calls == [0]  # no second pretraining
    assert model.replay_buffer.trajectories.n_trajectories == dataset.n_episodes  # dataset not added twice
    assert model._n_subgoal_updates == 0  # no online subgoal training with a dataset by default


def test_subgoal_pretrain_steps_trains_the_subgoal_policy_alone_when_v_has_none(dataset, tmp_path):
    """``pretrain_steps=0, subgoal_pretrain_steps=30``: an offline phase of 30 steps that leaves V as it was."""
    model = make_model(make_env(), offline_dataset=dataset, pretrain_steps=0, subgoal_pretrain_steps=30)
    model.set_logger(configure(str(tmp_path), ["csv"]))
    value_before = [p.clone() for p in model.value_net.parameters()]
    policy_before = [p.clone() for p in model.subgoal_policy.parameters()]
    model.learn(1)
    assert model._pretrained and column(read_csv(tmp_path / "progress.csv"), "pretrain/steps")[-1] == 30
    assert all(th.equal(a, b) for a, b in zip(value_before, model.value_net.parameters(), strict=True))
    assert any(not th.equal(a, b) for a, b in zip(policy_before, model.subgoal_policy.parameters(), strict=True))


@pytest.fixture(scope="module")
def online_model():
    """A model without dataset learned 200 steps (4 episodes), training from step 60."""
    model = make_model(make_env(), learning_starts=60)
    calls = count_pretrain_calls(model)
    value_before = [p.clone() for p in model.value_net.parameters()]
    model.learn(200)
    return model, calls, value_before


def test_learn_without_dataset(online_model, env):
    model, calls, value_before = online_model
    assert model.online_subgoal_training and model.offline_dataset is None
    store = model.replay_buffer.trajectories
    assert store.n_online_trajectories == store.n_trajectories == 4
    assert store.n_states == 4 * (EPISODE_STEPS + 1)
    assert model._n_subgoal_updates == model._n_updates == 200 - 60
    assert calls == [] and not model._pretrained
    assert any(not th.equal(a, b) for a, b in zip(value_before, model.value_net.parameters(), strict=True))
    # fewer updates than min_online_subgoal_updates: the subgoal is the env goal itself
    obs, _ = env.reset(seed=1)
    np.testing.assert_array_equal(model.predict_subgoal(obs), obs["desired_goal"].astype(np.float32))
    _, (subgoals, _) = model.predict(obs, deterministic=True)
    np.testing.assert_array_equal(subgoals[0], obs["desired_goal"].astype(np.float32))


def test_second_learn_without_dataset_does_not_pretrain(online_model):
    # ``pretrain_steps`` runs "once at the first learn": a later learn must not start an offline phase on the
    # online episodes (it would skip min_online_subgoal_updates, so learn(a); learn(b) would differ from learn(a + b))
    model, calls, _ = online_model
    n_subgoal_updates = model._n_subgoal_updates
    model.learn(50, reset_num_timesteps=False)
    assert calls == [] and not model._pretrained
    assert model._n_subgoal_updates == n_subgoal_updates + 50


@pytest.mark.parametrize("vec_env_cls", [DummyVecEnv, SubprocVecEnv])
def test_two_envs(dataset, vec_env_cls):
    vec_env = make_vec_env(make_env, n_envs=2, seed=0, vec_env_cls=vec_env_cls)
    model = make_model(vec_env, offline_dataset=dataset)
    model.learn(200)
    assert model.n_envs == 2 and model.num_timesteps == 200
    assert model._pretrained and len(model.ep_success_buffer) == 4
    obs = vec_env.reset()
    actions, (subgoals, age) = model.predict(obs, deterministic=True)
    assert actions.shape == (2, 2) and subgoals.shape == (2, 2)
    np.testing.assert_array_equal(age, [1, 1])
    np.testing.assert_allclose(subgoals, model.predict_subgoal(obs), atol=1e-6)
    vec_env.close()


def test_rnd_bonus(tmp_path):
    model = make_model(make_env(), learning_starts=60, rnd_coef=0.5)
    model.set_logger(configure(str(tmp_path), ["csv"]))
    predictor_before = [p.clone() for p in model.rnd.parameters()]
    model.learn(150, log_interval=1)
    rows = read_csv(tmp_path / "progress.csv")
    assert column(rows, "train/rnd_loss") and np.isfinite(column(rows, "train/rnd_loss")).all()
    assert column(rows, "train/rnd_bonus")
    assert model.rnd.input_count.item() > 1
    assert any(not th.equal(a, b) for a, b in zip(predictor_before, model.rnd.parameters(), strict=True))


def test_rnd_off_leaves_rnd_untouched(trained):
    model, _, log_dir, _ = trained
    assert model.rnd.input_count.item() < 1
    assert not column(read_csv(log_dir / "progress.csv"), "train/rnd_loss")


def test_guidance_coefficient_schedule(trained):
    model = trained[0]
    assert (model.guidance_decay_steps, model.guidance_coef_start, model.guidance_coef_end) == (70_000, 1.0, 0.3)
    # 1 -> 0.3 linearly over 70k updates, then constant
    assert [model.guidance_coef(step) for step in (0, 35_000, 70_000, 10**6)] == pytest.approx([1.0, 0.65, 0.3, 0.3])


def test_fps_counts_online_steps_and_pretraining_has_its_own_clock(dataset, tmp_path, monkeypatch):
    """time/time_elapsed starts after pretraining; pretrain/time_elapsed measures pretraining."""
    import time

    import sb3_diffsubgoal.subgoals.trainer as trainer

    model = make_model(make_env(), offline_dataset=dataset)
    model.set_logger(configure(str(tmp_path), ["csv"]))
    original = trainer.SubgoalTrainer.train_step

    def slow_step(self, source, batch_size, **stepping):
        time.sleep(0.02)  # 100 pretraining steps take >= 2 s
        return original(self, source, batch_size, **stepping)

    monkeypatch.setattr(trainer.SubgoalTrainer, "train_step", slow_step)
    model.learn(150, log_interval=1)
    rows = read_csv(tmp_path / "progress.csv")
    assert column(rows, "pretrain/time_elapsed")[-1] >= 2
    online_elapsed = column(rows, "time/time_elapsed")
    assert len(online_elapsed) and online_elapsed[0] < 2
