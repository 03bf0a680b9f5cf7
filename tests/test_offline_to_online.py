"""
d3rlpy's offline-to-online baselines on goal envs: hindsight segments (goal, rewards, terminations, actions), the
flattened env, and each algorithm pretraining, fine-tuning and acting like an SB3 model.
"""

from __future__ import annotations

import numpy as np
import pytest
from helpers import make_env

from sb3_diffsubgoal.datasets import generate_dataset
from sb3_diffsubgoal.datasets.format import DatasetError, ObservationDataset
from sb3_diffsubgoal.offline_to_online import ALGORITHMS, FlatGoalEnv, OfflineToOnline, goal_reached_test, hindsight_segments

pytest.importorskip("d3rlpy")


def counting_dataset(lengths=(6, 9, 4)) -> ObservationDataset:
    """Achieved goal (episode, t), observation (episode, t, 1); the action of step t is (t, episode)."""
    episodes = []
    for index, length in enumerate(lengths):
        t = np.arange(length + 1, dtype=np.float32)
        goals = np.stack([np.full_like(t, index), t], axis=1)
        episodes.append({"observation": np.concatenate([goals, np.ones_like(t)[:, None]], axis=1), "achieved_goal": goals,
                         "actions": np.stack([t[:-1], np.full_like(t[:-1], index)], axis=1)})  # fmt: skip
    return ObservationDataset.from_episodes(episodes, source="counting.npz")


def within(radius: float):
    return lambda achieved, desired: np.linalg.norm(achieved - desired, axis=-1) <= radius


def split_segments(rows):
    ends = np.flatnonzero(rows.terminals) + 1
    return [slice(start, end) for start, end in zip(np.concatenate(([0], ends[:-1])), ends, strict=True)]


@pytest.mark.parametrize("radius", [0.0, 1.0])
def test_hindsight_segments_end_where_their_goal_is_first_reached(radius):
    rows = hindsight_segments(counting_dataset(), within(radius), n_transitions=3000, seed=0)
    assert len(rows.rewards) >= 3000 and rows.terminals[-1] == 1
    observation, achieved, desired = rows.observations[:, :3], rows.observations[:, 3:5], rows.observations[:, 5:]
    np.testing.assert_array_equal(observation[:, :2], achieved)
    np.testing.assert_array_equal(rows.actions, np.stack([achieved[:, 1], achieved[:, 0]], axis=1))  # each row's own action
    for segment in split_segments(rows):
        goal = desired[segment]
        assert np.all(goal == goal[0]) and np.all(goal[0, 0] == achieved[segment, 0])  # one goal, of its own trajectory
        t = achieved[segment, 1]
        np.testing.assert_array_equal(np.diff(t), 1.0)  # consecutive states
        assert goal[0, 1] > t[0]  # a later state's achieved goal
        assert t[-1] + 1 == max(t[0] + 1, goal[0, 1] - radius)  # the first next state within reach of the goal
        np.testing.assert_array_equal(rows.rewards[segment], np.r_[-np.ones(len(t) - 1), 0.0])


def test_segments_need_actions():
    dataset = counting_dataset()
    dataset.actions = None
    with pytest.raises(DatasetError, match=r"counting\.npz: offline-to-online learners need the actions.*keep_actions=True"):
        hindsight_segments(dataset, within(0.0))


def test_flat_goal_env_rewards_and_ends_at_the_goal():
    env = FlatGoalEnv(make_env())
    observation, _ = env.reset(seed=0)
    assert observation.shape == env.observation_space.shape == (8,) and observation.dtype == np.float32
    _, reward, terminated, _, _ = env.step(np.zeros(2, np.float32))
    assert reward == -1.0 and not terminated
    maze = env.unwrapped
    maze.goal = maze.data.qpos[:2].copy()  # put the goal where the ball is: the next step reaches it
    _, reward, terminated, _, _ = env.step(np.zeros(2, np.float32))
    assert reward == 0.0 and terminated
    test = goal_reached_test(make_env())
    assert test(np.zeros((2, 2)), np.array([[0.0, 0.1], [3.0, 0.0]])).tolist() == [True, False]  # PointMaze: within 0.45


@pytest.fixture(scope="module")
def prior_data():
    return generate_dataset("PointMaze_UMaze-v3", 2000, seed=1, keep_actions=True, progress_bar=False)


@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_pretrain_finetune_and_predict(algorithm, prior_data):
    env = make_env()
    model = OfflineToOnline(algorithm, env, prior_data, net_arch=(16,), batch_size=32, n_transitions=1000)
    n_offline = model.buffer.transition_count
    model.pretrain(20)
    steps = []
    model.finetune(env, 60, callback=steps.append)
    assert steps == list(range(1, 61)) and model.online_steps == 60 and model.offline_steps == 20
    # the offline segments stay and the online steps are added (d3rlpy counts T - 1 transitions of an unterminated episode)
    assert n_offline + 58 <= model.buffer.transition_count <= n_offline + 60
    assert model.buffer.episodes[: len(model.offline_data.episodes)] == list(model.offline_data.episodes)
    observation, _ = env.reset(seed=2)
    action, state = model.predict(observation)
    assert action.shape == (2,) and state is None and np.all(np.abs(action) <= 1.0)
    batch = {key: np.stack([value] * 3) for key, value in observation.items()}
    np.testing.assert_allclose(model.predict(batch)[0], np.stack([action] * 3), atol=1e-6)


def test_unknown_algorithm(prior_data):
    with pytest.raises(ValueError, match=r"algorithm must be one of \('awac', 'iql', 'cql', 'calql'\), got 'td3'"):
        OfflineToOnline("td3", make_env(), prior_data)


def test_episodes_cut_short_get_the_return_of_never_reaching(prior_data):
    """Cal-QL's Monte-Carlo bound: a truncated episode that never reached its goal is worth -1 / (1 - gamma)."""
    model = OfflineToOnline("calql", make_env(), prior_data, net_arch=(16,), batch_size=32, n_transitions=500)
    model.finetune(make_env(), 30)  # 30 steps of a 50-step episode, cut by the end of the call
    online = model.buffer.episodes[-1]
    assert not online.terminated and np.all(online.rewards == -1.0)
    picked = model.buffer.transition_picker(online, 0)
    np.testing.assert_allclose(picked.rewards_to_go, [[-100.0]])
    offline = model.offline_data.episodes[0]  # ends at its goal: its own rewards
    np.testing.assert_array_equal(model.buffer.transition_picker(offline, 0).rewards_to_go, offline.rewards)


def test_save_and_load_continue_where_the_learner_was(prior_data, tmp_path):
    env = make_env()
    model = OfflineToOnline("iql", env, prior_data, net_arch=(16,), batch_size=32, n_transitions=500)
    model.pretrain(20)
    model.finetune(env, 70)
    model.save(tmp_path / "learner.d3")
    model.save_online_data(tmp_path / "online.pkl")
    resumed = OfflineToOnline("iql", env, prior_data, net_arch=(16,), batch_size=32, n_transitions=500)
    resumed.load(tmp_path / "learner.d3")
    resumed.load_online_data(tmp_path / "online.pkl")
    observation, _ = env.reset(seed=3)
    np.testing.assert_array_equal(resumed.predict(observation)[0], model.predict(observation)[0])
    assert resumed.buffer.transition_count == model.buffer.transition_count
    assert (resumed.offline_steps, resumed.online_steps) == (20, 70)
    resumed.finetune(env, 10)
    assert resumed.online_steps == 80
