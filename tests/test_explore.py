"""
ExPLORe: prior transitions get hindsight goals of their own trajectory and actions in the buffer's units, bad prior
data fail with errors naming what is wrong, batches are half online and half prior with the optimistic reward, the
RND predictor learns from every online transition, and save / load keeps every part.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from helpers import make_env

from sb3_diffsubgoal.datasets import generate_dataset
from sb3_diffsubgoal.datasets.format import DatasetError, ObservationDataset
from sb3_diffsubgoal.explore import ExPLORe, PriorTransitions
from sb3_diffsubgoal.explore.buffers import rnd_input

TINY_EXPLORE = dict(
    buffer_size=5000,
    learning_starts=60,
    batch_size=32,
    policy_kwargs=dict(net_arch=[16]),
    rnd_kwargs=dict(net_arch=[16], output_dim=8),
    seed=0,
    device="cpu",
)


def counting_dataset(lengths=(5, 8, 3)) -> ObservationDataset:
    """Achieved goal (episode, t) and observation (episode, t, 0, 0); the action of step t is (t / 10, -t / 10)."""
    episodes = []
    for index, length in enumerate(lengths):
        t = np.arange(length + 1, dtype=np.float32)
        goals = np.stack([np.full_like(t, index), t], axis=1)
        actions = np.stack([t[:-1] / 10, -t[:-1] / 10], axis=1)
        episodes.append({"observation": np.concatenate([goals, np.zeros_like(goals)], axis=1), "achieved_goal": goals,
                         "actions": actions})  # fmt: skip
    return ObservationDataset.from_episodes(episodes, source="counting.npz")


ACTIONS = spaces.Box(-2.0, 2.0, (2,), np.float32)


def test_prior_transitions_take_hindsight_goals_of_their_own_trajectory():
    prior = PriorTransitions(counting_dataset(), ACTIONS)
    assert len(prior) == 5 + 8 + 3
    np.random.seed(0)
    observations, actions, next_observations = prior.sample(20_000)
    episode, t = observations["achieved_goal"].T
    goal_episode, goal_t = observations["desired_goal"].T
    assert np.all(goal_episode == episode) and np.all(next_observations["achieved_goal"][:, 1] == t + 1)
    lengths = np.array([5, 8, 3])[episode.astype(int)]
    assert np.all((goal_t >= t + 1) & (goal_t <= lengths))  # a later state, the next one included, never past the end
    assert set(goal_t[(episode == 1) & (t == 0)]) == set(range(1, 9))
    np.testing.assert_allclose(actions, np.stack([t / 20, -t / 20], axis=1), atol=1e-6)  # t/10 in [-2, 2] -> [-1, 1]
    np.testing.assert_array_equal(next_observations["desired_goal"], observations["desired_goal"])


def test_bad_prior_data_are_named():
    dataset = counting_dataset()
    with pytest.raises(DatasetError, match=r"counting\.npz: action row 4 \(\[0\.4.*outside the env's action bounds"):
        PriorTransitions(dataset, spaces.Box(-0.35, 0.35, (2,), np.float32))
    with pytest.raises(DatasetError, match=r"counting\.npz: actions have shape \(2,\) .* action space has shape \(3,\)"):
        PriorTransitions(dataset, spaces.Box(-1, 1, (3,), np.float32))
    dataset.actions = None
    with pytest.raises(DatasetError, match=r"ExPLORe needs the actions of its prior data.*keep_actions=True"):
        PriorTransitions(dataset, ACTIONS)
    three_dims = counting_dataset()
    three_dims.observation = three_dims.observation[:, :3]
    with pytest.raises(DatasetError, match=r"counting\.npz: key 'observation' has dim 3 in the dataset .* shape \(4,\)"):
        ExPLORe("MultiInputPolicy", make_env(), prior_dataset=three_dims, **TINY_EXPLORE)


@pytest.fixture(scope="module")
def prior_data():
    return generate_dataset("PointMaze_UMaze-v3", 1500, seed=1, keep_actions=True, progress_bar=False)


@pytest.fixture(scope="module")
def trained(prior_data):
    return ExPLORe("MultiInputPolicy", make_env(), prior_dataset=prior_data, **TINY_EXPLORE).learn(150)


def test_batches_are_half_prior_with_the_optimistic_reward(trained):
    buffer = trained.replay_buffer
    np.random.seed(3)
    data = buffer.sample(31)
    n_prior = round(0.5 * 31)
    prior_rows = slice(31 - n_prior, None)
    observations = {key: value[prior_rows] for key, value in data.observations.items()}
    reached = buffer.goal_reached(data.next_observations["achieved_goal"][prior_rows].numpy(),
                                  observations["desired_goal"].numpy())  # fmt: skip
    bonus = trained.rnd.bonus(rnd_input(observations, data.actions[prior_rows]))
    expected = th.as_tensor(reached, dtype=th.float32) - 1 + buffer.rnd_coef * bonus
    np.testing.assert_allclose(data.rewards[prior_rows, 0].numpy(), expected.numpy(), rtol=1e-5)
    assert th.all(bonus > 0) and buffer.rnd_coef == 0.1
    online = data.rewards[: 31 - n_prior, 0]
    assert set(online.tolist()) <= {-1.0, 0.0}  # HER's goal-reached rewards, no bonus
    np.testing.assert_array_equal(data.dones[prior_rows, 0].numpy(), reached.astype(np.float32))
    assert data.actions.abs().max() <= 1.0  # prior actions in the buffer's [-1, 1] units, as the online ones


def test_rnd_learns_from_every_online_transition(prior_data):
    model = ExPLORe("MultiInputPolicy", make_env(), prior_dataset=prior_data, **TINY_EXPLORE)
    model.learn(120)
    assert model.rnd.input_count.item() == pytest.approx(120, abs=1e-3)  # one update of one row per env step
    obs = model.replay_buffer.sample(64).observations
    assert obs["observation"].shape == (64, 4)


def test_save_load_keeps_the_rnd_and_needs_the_prior_data_again(trained, prior_data, tmp_path):
    trained.save(tmp_path / "explore")
    trained.save_replay_buffer(tmp_path / "buffer")
    loaded = ExPLORe.load(tmp_path / "explore", env=make_env())
    for name, tensor in trained.rnd.state_dict().items():
        assert th.equal(tensor, loaded.rnd.state_dict()[name]), name
    obs, _ = make_env().reset(seed=1)
    np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0], trained.predict(obs, deterministic=True)[0])
    with pytest.raises(ValueError, match="ExPLORe needs prior data to learn: pass prior_dataset="):
        loaded.learn(10)
    resumed = ExPLORe.load(tmp_path / "explore", env=make_env(), prior_dataset=prior_data)
    resumed.load_replay_buffer(tmp_path / "buffer")
    assert resumed.replay_buffer.rnd is resumed.rnd and resumed.replay_buffer.size() == trained.replay_buffer.size()
    assert resumed.replay_buffer.prior is resumed._prior  # not from the pickle, which leaves the prior data out
    import pickle

    assert pickle.loads(pickle.dumps(trained.replay_buffer)).prior is None
    resumed.learn(40, reset_num_timesteps=False)
    assert resumed.num_timesteps == trained.num_timesteps + 40


def test_needs_a_goal_env():
    with pytest.raises(ValueError, match="ExPLORe needs a goal env"):
        ExPLORe("MultiInputPolicy", "Pendulum-v1")
