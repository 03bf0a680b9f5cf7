"""DiffSubgoal save / load: every model, normaliser, statistic and optimizer state survives, with or without env."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch as th
from helpers import ENV_ID, assert_same, make_env, tiny
from stable_baselines3.common.callbacks import CallbackList, CheckpointCallback

from sb3_diffsubgoal.common.checkpoints import latest_pretrain_checkpoint, list_checkpoints
from sb3_diffsubgoal.datasets import generate_dataset
from sb3_diffsubgoal.diffsubgoal import DiffSubgoal

SETTINGS = tiny(learning_starts=60, subgoal_interval=3, rnd_coef=0.1)
EXPECTED_PARAMETERS = {
    "policy",
    "actor.optimizer",
    "critic.optimizer",
    "guidance_critic.optimizer",
    "value_net",
    "value_net_target",
    "value_optimizer",
    "subgoal_policy",
    "subgoal_optimizer",
    "rnd",
    "rnd.optimizer",
    "ent_coef_optimizer",
}


def count_pretrain_calls(monkeypatch) -> list[int]:
    """Count DiffSubgoal.pretrain calls (patched on the class, so saved models hold no test function)."""
    calls: list[int] = []
    original = DiffSubgoal.pretrain

    def counted(self, *args, **kwargs):
        calls.append(self.num_timesteps)
        return original(self, *args, **kwargs)

    monkeypatch.setattr(DiffSubgoal, "pretrain", counted)
    return calls


def rollout(model: DiffSubgoal, n_steps: int = 10, seed: int = 5):
    """Deterministic actions and subgoal states of a rollout carrying the state, on a fresh env."""
    env = make_env()
    obs, _ = env.reset(seed=seed)
    state, episode_start = None, np.array([True])
    actions, subgoals, observations = [], [], []
    for _ in range(n_steps):
        observations.append(obs)
        action, state = model.predict(obs, state=state, episode_start=episode_start, deterministic=True)
        actions.append(action)
        subgoals.append(state[0].copy())
        obs, _, terminated, truncated, _ = env.step(action)
        episode_start = np.array([terminated or truncated])
    env.close()
    return np.array(actions), np.array(subgoals), observations


@pytest.fixture(scope="module")
def saved(tmp_path_factory):
    dataset = generate_dataset(ENV_ID, n_steps=2000, seed=0, progress_bar=False)
    model = DiffSubgoal("MultiInputPolicy", make_env(), offline_dataset=dataset, **SETTINGS)
    model.learn(150)
    path = tmp_path_factory.mktemp("model") / "diffsubgoal.zip"
    model.save(path)
    return model, path


def test_parameters_cover_every_model(saved):
    model, _ = saved
    parameters = model.get_parameters()
    assert EXPECTED_PARAMETERS <= set(parameters)
    assert any(key.startswith("guidance_critic.") for key in parameters["policy"])
    assert {"state_normalizer.mean", "goal_normalizer.low", "goal_normalizer.high", "alpha_bars"} <= set(
        parameters["subgoal_policy"]
    )
    assert {"input_mean", "input_var", "error_mean", "error_count"} <= set(parameters["rnd"])
    assert parameters["rnd"]["input_count"].item() > 1  # the bonus ran: non-trivial statistics to restore
    assert parameters["guidance_critic.optimizer"]["state"]  # Adam moments exist


@pytest.mark.parametrize("with_env", [True, False])
def test_load_restores_everything(saved, with_env):
    model, path = saved
    loaded = DiffSubgoal.load(path, env=make_env() if with_env else None)
    assert loaded._pretrained
    assert loaded.subgoal_interval == 3 and loaded.n_subgoal_samples == 4 and loaded.rnd_coef == 0.1
    assert (loaded.env is None) is (not with_env)
    assert_same(loaded.get_parameters(), model.get_parameters())
    # policy.guidance_critic and the alias are the same module after loading
    assert loaded.guidance_critic is loaded.policy.guidance_critic

    actions, subgoals, observations = rollout(model)
    loaded_actions, loaded_subgoals, loaded_observations = rollout(loaded)
    np.testing.assert_array_equal(loaded_actions, actions)
    np.testing.assert_array_equal(loaded_subgoals, subgoals)
    for obs, loaded_obs in zip(observations, loaded_observations, strict=True):
        np.testing.assert_array_equal(loaded_obs["observation"], obs["observation"])
    batch = {key: np.stack([obs[key] for obs in observations]) for key in observations[0]}
    np.testing.assert_array_equal(loaded.predict_subgoal(batch), model.predict_subgoal(batch))
    # real subgoals (the trained policy), not the env goal passed through
    assert not np.allclose(subgoals[:, 0], batch["desired_goal"])


def test_load_without_env_then_set_env_and_learn(saved, monkeypatch):
    model, path = saved
    loaded = DiffSubgoal.load(path)
    assert loaded.env is None and loaded.replay_buffer is None
    calls = count_pretrain_calls(monkeypatch)
    loaded.set_env(make_env())
    actor_before = [p.clone() for p in loaded.actor.parameters()]
    loaded.learn(100)
    assert calls == [] and loaded._pretrained
    assert loaded.num_timesteps == 100
    assert loaded.replay_buffer.pos == 100
    assert any(not th.equal(a, b) for a, b in zip(actor_before, loaded.actor.parameters(), strict=True))
    # pretrained models stay untouched without online subgoal training
    assert_same(loaded.subgoal_policy.state_dict(), model.subgoal_policy.state_dict())


def test_load_with_env_continues_learning(saved, tmp_path, monkeypatch):
    model, path = saved
    loaded = DiffSubgoal.load(path, env=make_env())
    calls = count_pretrain_calls(monkeypatch)
    assert loaded.num_timesteps == 150
    n_updates = loaded._n_updates
    assert n_updates == model._n_updates > 0
    loaded.learn(100, reset_num_timesteps=False)
    assert calls == []
    # a fresh buffer: HER trains only once its first 50-step episode has finished (steps 200..250)
    assert loaded.num_timesteps == 250 and loaded._n_updates == n_updates + 51
    # and it saves / loads again after more training
    loaded.save(tmp_path / "again.zip")
    again = DiffSubgoal.load(tmp_path / "again.zip")
    assert_same(again.get_parameters(), loaded.get_parameters())
    assert again._pretrained and again.num_timesteps == 250


def test_model_and_buffer_saved_by_0_1_0_load_and_train_on():
    """
    A model and replay buffer saved at commit fd9f8a5 (0.1.0, before the speed work: separate Adam kernels, no
    stored intrinsic rewards, no sampling caches), with tiny nets and RND: they load, act as they did, and train on.
    """
    data = Path(__file__).parent / "data"
    model = DiffSubgoal.load(data / "diffsubgoal_fd9f8a5.zip", env=make_env(), device="cpu")
    model.load_replay_buffer(data / "diffsubgoal_fd9f8a5_buffer.pkl")
    assert model._pretrained and model._n_pretrain_updates == model.pretrain_steps  # saved before the count: complete
    observation, _ = make_env().reset(seed=3)
    action, _ = model.predict(observation, deterministic=True)
    np.testing.assert_allclose(action, np.load(data / "diffsubgoal_fd9f8a5_action.npy"), atol=1e-6)
    assert model.replay_buffer.has_finished_episode()
    assert np.isnan(model.replay_buffer.intrinsic_rewards).all()  # none stored by 0.1.0: computed from V instead
    model.learn(120, reset_num_timesteps=False)
    assert model.num_timesteps == 350
    assert not np.isnan(model.replay_buffer.intrinsic_rewards[model.replay_buffer.pos - 1]).any()  # new rows: stored


def offline_parameters(model: DiffSubgoal) -> th.Tensor:
    """V, its target and the subgoal policy: weights and buffers (the input statistics among them)."""
    modules = (model.value_net, model.value_net_target, model.subgoal_policy)
    return th.cat([tensor.detach().flatten().float() for module in modules for tensor in module.state_dict().values()])


@pytest.fixture(scope="module")
def small_dataset():
    return generate_dataset(ENV_ID, n_steps=500, seed=0, progress_bar=False)


# V 6 steps, the subgoal policy its 4 last ones: a split loop must keep both schedules
SPLIT_SETTINGS = tiny(pretrain_steps=6, subgoal_pretrain_steps=4, pretrain_batch_size=16, seed=1)


def test_offline_phase_split_over_calls_trains_as_one_call(small_dataset):
    """``pretrain(max_updates=...)`` continues where the last call stopped: the same models as one call gives."""
    whole = DiffSubgoal("MultiInputPolicy", make_env(), offline_dataset=small_dataset, **SPLIT_SETTINGS)
    whole.pretrain()  # direct call before learn: loads the offline data itself
    split = DiffSubgoal("MultiInputPolicy", make_env(), offline_dataset=small_dataset, **SPLIT_SETTINGS)
    for max_updates, done in ((2, 2), (3, 5)):
        split.pretrain(max_updates=max_updates)
        assert split.pretrain_progress == (done, 6) and not split.pretrained
    split.pretrain()
    assert split.pretrain_progress == (6, 6) and split.pretrained and whole.pretrained
    assert th.equal(offline_parameters(split), offline_parameters(whole))
    assert split.pretrain() == {} and th.equal(offline_parameters(split), offline_parameters(whole))  # nothing left
    with pytest.raises(ValueError, match="max_updates must be >= 1 or None, got 0"):
        split.pretrain(max_updates=0)


def test_model_saved_mid_offline_phase_continues_it_after_loading(small_dataset, tmp_path, monkeypatch):
    path = small_dataset.save(tmp_path / "offline.npz")
    model = DiffSubgoal("MultiInputPolicy", make_env(), offline_dataset=path, **SPLIT_SETTINGS)
    model.pretrain(max_updates=2)
    model.save(tmp_path / "partial.zip")
    loaded = DiffSubgoal.load(tmp_path / "partial.zip", env=make_env())
    assert loaded.pretrain_progress == (2, 6) and not loaded.pretrained
    assert th.equal(offline_parameters(loaded), offline_parameters(model))
    calls = []
    original = loaded._subgoal_trainer.pretrain

    def recording(*args, **kwargs):
        calls.append((kwargs["steps_done"], kwargs["max_steps"]))
        return original(*args, **kwargs)

    monkeypatch.setattr(loaded._subgoal_trainer, "pretrain", recording)
    loaded.learn(0)  # learn runs the 4 steps that remain, once
    loaded.learn(60)
    assert calls == [(2, 4)] and loaded._pretrained and loaded._n_pretrain_updates == 6
    assert not th.equal(offline_parameters(loaded), offline_parameters(model))
    # raising pretrain_steps of a pretrained model trains it further, from where it stopped
    loaded.pretrain_steps = 8
    loaded.pretrain()
    assert calls[-1] == (6, 2) and loaded.pretrain_progress == (8, 8)


def test_checkpoint_callback_saves_the_offline_phase_and_a_checkpoint_resumes_it(small_dataset, tmp_path):
    """
    Every ``CheckpointCallback`` passed to ``learn`` (rl-zoo3's ``--save-freq``) saves the model every ``save_freq``
    offline updates and at the phase's end; the middle checkpoint holds the models of a phase cut there, and ``learn``
    from it runs only the rest. Catches: no save, saves at the wrong counts,
    a checkpoint saved before its updates.
    """
    path = small_dataset.save(tmp_path / "offline.npz")
    model = DiffSubgoal("MultiInputPolicy", make_env(), offline_dataset=path, **SPLIT_SETTINGS)
    callbacks = [CheckpointCallback(4, str(tmp_path / "a"), name_prefix="m"), CheckpointCallback(5, str(tmp_path / "b"))]
    model.learn(1, callback=CallbackList(callbacks))
    assert sorted(file.name for file in (tmp_path / "a").iterdir()) == ["m_pretrain_4_updates.zip", "m_pretrain_6_updates.zip"]
    assert sorted(file.name for file in (tmp_path / "b").iterdir()) == ["rl_model_pretrain_6_updates.zip"]
    assert latest_pretrain_checkpoint(tmp_path / "a", "m") == str(tmp_path / "a" / "m_pretrain_6_updates.zip")  # not 4
    assert latest_pretrain_checkpoint(tmp_path / "a") is None and latest_pretrain_checkpoint(tmp_path / "none") is None
    assert list_checkpoints(tmp_path / "a", "m") == []  # the online checkpoints' helpers do not take them for steps
    cut = DiffSubgoal("MultiInputPolicy", make_env(), offline_dataset=path, **SPLIT_SETTINGS)
    cut.pretrain(max_updates=4)
    middle = DiffSubgoal.load(tmp_path / "a" / "m_pretrain_4_updates.zip", env=make_env())
    assert middle.pretrain_progress == (4, 6) and th.equal(offline_parameters(middle), offline_parameters(cut))
    middle.learn(1)  # the 2 updates left (their batches are another random draw than the uninterrupted run's)
    assert middle.pretrain_progress == (6, 6) and not th.equal(offline_parameters(middle), offline_parameters(cut))


def test_offline_phase_cut_short_without_its_data_is_refused(small_dataset, tmp_path):
    """An in-memory dataset is not saved with the model: learn says so instead of going online with half a V."""
    model = DiffSubgoal("MultiInputPolicy", make_env(), offline_dataset=small_dataset, **SPLIT_SETTINGS)
    model.pretrain(max_updates=2)
    model.save(tmp_path / "partial.zip")
    with pytest.raises(ValueError, match="stopped at 2 of 6 updates and the model has no offline dataset"):
        DiffSubgoal.load(tmp_path / "partial.zip", env=make_env()).learn(10)
    given = DiffSubgoal.load(tmp_path / "partial.zip", env=make_env(), offline_dataset=small_dataset)
    given.learn(0)
    assert given._pretrained and given._n_pretrain_updates == 6


def test_a_continued_offline_phase_keeps_its_input_statistics(small_dataset):
    """The normalizers are fitted when the phase starts, not again when it goes on (here on a store with more data)."""
    model = DiffSubgoal("MultiInputPolicy", make_env(), offline_dataset=small_dataset, **SPLIT_SETTINGS)
    model.pretrain(max_updates=2)
    statistics = {key: value.clone() for key, value in model.value_net.state_normalizer.state_dict().items()}
    model.replay_buffer.add_trajectories(generate_dataset(ENV_ID, n_steps=300, seed=7, progress_bar=False))
    model.pretrain(max_updates=2)
    for key, value in model.value_net.state_normalizer.state_dict().items():
        assert th.equal(value, statistics[key]), key


def test_pretrained_flag_follows_the_count(small_dataset):
    model = DiffSubgoal("MultiInputPolicy", make_env(), offline_dataset=small_dataset, **SPLIT_SETTINGS)
    model.pretrain(max_updates=4)
    model.pretrain_steps = 4  # lowered to the count done (the policy's 4 steps came last: 2 of them ran)
    assert model.pretrain() == {} and model.pretrained
    model.pretrain_steps = 8  # trained further in part: still a usable high level meanwhile
    model.pretrain(max_updates=1)
    assert model.pretrained and model.pretrain_progress == (5, 8)
    untouched = DiffSubgoal("MultiInputPolicy", make_env(), offline_dataset=small_dataset, **tiny(pretrain_steps=0))
    assert untouched.pretrain() == {} and not untouched.pretrained  # nothing trained: the env goal stays the subgoal
