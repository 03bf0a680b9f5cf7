"""DiffSubgoalHerReplayBuffer: HER part (with plain SAC), trajectory store part, pickling."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import ENV_ID, EPISODE_STEPS, make_env
from stable_baselines3 import SAC
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_diffsubgoal.common.buffers import DiffSubgoalHerReplayBuffer
from sb3_diffsubgoal.common.trajectories import TrajectoryStore
from sb3_diffsubgoal.datasets import generate_dataset


def make_sac(env, n_steps: int = 200, **buffer_kwargs) -> SAC:
    model = SAC(
        "MultiInputPolicy",
        env,
        buffer_size=10_000,
        replay_buffer_class=DiffSubgoalHerReplayBuffer,
        replay_buffer_kwargs=buffer_kwargs,
        policy_kwargs=dict(net_arch=[16]),
        batch_size=32,
        learning_starts=100,
        seed=0,
    )
    return model.learn(n_steps)


@pytest.fixture(scope="module")
def dataset():
    return generate_dataset(ENV_ID, n_steps=2000, seed=0, progress_bar=False)


@pytest.fixture(scope="module")
def sac_model():
    # 200 steps = 4 finished episodes of 50 steps
    return make_sac(
        make_env(),
        relabel_reward="goal_reached",
        future_offset_scale=5.0,
        zero_offset_prob=0.3,
        store_online_trajectories=True,
    )


@pytest.fixture(scope="module")
def vec_env():
    env = DummyVecEnv([make_env])
    yield env
    env.close()


def empty_buffer(vec_env, **kwargs) -> DiffSubgoalHerReplayBuffer:
    return DiffSubgoalHerReplayBuffer(1000, vec_env.observation_space, vec_env.action_space, env=vec_env, **kwargs)


def split_trajectories(store: TrajectoryStore) -> list[tuple[np.ndarray, np.ndarray]]:
    starts = np.unique(store._trajectory_start[: store.n_states])
    ends = np.append(starts[1:], store.n_states)
    return [(store.observations[a:b], store.achieved_goals[a:b]) for a, b in zip(starts, ends, strict=True)]


# ---------------------------------------------------------------- online HER part
def test_goal_reached_rewards_and_dones(sac_model):
    buffer = sac_model.replay_buffer
    assert isinstance(buffer, DiffSubgoalHerReplayBuffer)
    samples = buffer.sample(512)
    rewards = samples.rewards.numpy().ravel()
    dones = samples.dones.numpy().ravel()
    assert set(np.unique(rewards)) <= {-1.0, 0.0}
    assert (rewards == 0).any() and (rewards == -1).any()  # offset-0 relabels reach, others mostly do not
    np.testing.assert_array_equal(dones, (rewards == 0).astype(np.float32))
    # PointMaze counts a goal reached within 0.45
    distance = np.linalg.norm(
        samples.next_observations["achieved_goal"].numpy() - samples.observations["desired_goal"].numpy(), axis=-1
    )
    np.testing.assert_array_equal(rewards == 0, distance <= 0.45)


def test_env_rewards_mode_keeps_her_rewards(vec_env):
    model = make_sac(vec_env, n_steps=120)
    samples = model.replay_buffer.sample(256)
    # PointMaze's sparse reward is 1 at the goal, 0 otherwise; env terminations are not rewritten
    assert set(np.unique(samples.rewards.numpy())) <= {0.0, 1.0}
    assert model.replay_buffer.relabel_reward == "env"
    assert model.replay_buffer.trajectories.n_states == 0  # store_online_trajectories defaults to False


def test_future_offsets_stay_in_episode(sac_model):
    buffer = sac_model.replay_buffer
    np.random.seed(0)
    n = 2000
    batch_indices = np.random.randint(0, buffer.pos, size=n)
    env_indices = np.zeros(n, dtype=np.int64)
    goals = buffer._sample_goals(batch_indices, env_indices)
    achieved = buffer.next_observations["achieved_goal"][:, 0]
    starts = buffer.ep_start[batch_indices, 0]
    lengths = buffer.ep_length[batch_indices, 0]
    offsets = []
    for goal, index, start, length in zip(goals, batch_indices, starts, lengths, strict=True):
        candidates = np.flatnonzero(np.all(achieved[index : start + length] == goal, axis=-1))
        assert len(candidates) > 0, "relabelled goal is not a later achieved goal of the same episode"
        offsets.append(candidates[0])
    offsets = np.array(offsets)
    # exponential offsets of scale 5 with 30 % forced zeros: mostly short, some long
    assert np.mean(offsets == 0) > 0.3
    assert np.mean(offsets) < 10
    assert offsets.max() > 5

    buffer.zero_offset_prob = 1.0
    try:
        np.testing.assert_array_equal(buffer._sample_goals(batch_indices, env_indices), achieved[batch_indices])
    finally:
        buffer.zero_offset_prob = 0.3


def test_online_episodes_copied_to_store(sac_model):
    buffer = sac_model.replay_buffer
    store = buffer.trajectories
    n_episodes = 200 // EPISODE_STEPS
    assert store.n_trajectories == store.n_online_trajectories == n_episodes
    assert store.n_states == n_episodes * EPISODE_STEPS + n_episodes
    for episode, (observation, achieved_goal) in enumerate(split_trajectories(store)):
        rows = slice(episode * EPISODE_STEPS, (episode + 1) * EPISODE_STEPS)
        assert len(observation) == EPISODE_STEPS + 1
        np.testing.assert_allclose(observation[:-1], buffer.observations["observation"][rows, 0], atol=1e-6)
        np.testing.assert_allclose(observation[1:], buffer.next_observations["observation"][rows, 0], atol=1e-6)
        np.testing.assert_allclose(achieved_goal[:-1], buffer.observations["achieved_goal"][rows, 0], atol=1e-6)
        np.testing.assert_allclose(achieved_goal[-1], buffer.next_observations["achieved_goal"][rows.stop - 1, 0], atol=1e-6)
    np.testing.assert_allclose(store.achieved_goals, store.observations[:, :2], atol=1e-6)


def test_two_envs():
    env = make_vec_env(make_env, n_envs=2, seed=0)
    model = make_sac(env, n_steps=200, relabel_reward="goal_reached", future_offset_scale=5.0, store_online_trajectories=True)
    buffer = model.replay_buffer
    store = buffer.trajectories
    # 100 steps per env: 2 episodes each
    assert store.n_online_trajectories == 4 and store.n_states == 4 * (EPISODE_STEPS + 1)
    stored = split_trajectories(store)
    for env_idx in range(2):
        for episode in range(2):
            rows = slice(episode * EPISODE_STEPS, (episode + 1) * EPISODE_STEPS)
            expected = np.concatenate(
                [
                    buffer.observations["observation"][rows, env_idx],
                    buffer.next_observations["observation"][rows.stop - 1 : rows.stop, env_idx],
                ]
            )
            assert any(np.allclose(expected, observation, atol=1e-6) for observation, _ in stored)  # store is float32
    samples = buffer.sample(64)
    assert samples.observations["observation"].shape == (64, 4)
    np.testing.assert_array_equal(samples.dones.numpy(), (samples.rewards.numpy() == 0).astype(np.float32))
    env.close()


# ---------------------------------------------------------------- trajectory store part
def synthetic_trajectories(lengths=(30, 12, 5)):
    """observation = [trajectory, t, 0, 0], achieved goal = [trajectory, t]: integer points, 1 apart."""
    observations, achieved_goals = [], []
    for trajectory, length in enumerate(lengths):
        steps = np.arange(length, dtype=np.float32)
        observation = np.stack([np.full(length, trajectory, np.float32), steps, np.zeros(length), np.zeros(length)], axis=1)
        observations.append(observation.astype(np.float32))
        achieved_goals.append(observation[:, :2].copy())
    return observations, achieved_goals


def test_add_trajectories_from_dataset(vec_env, dataset):
    buffer = empty_buffer(vec_env)
    buffer.add_trajectories(dataset)
    store = buffer.trajectories
    assert store.n_states == dataset.n_states
    assert store.n_trajectories == dataset.n_episodes and store.n_online_trajectories == 0
    np.testing.assert_array_equal(store.observations, dataset.observation)
    np.testing.assert_array_equal(store.achieved_goals, dataset.achieved_goal)
    batch = buffer.sample_value_batch(64, 0.99)
    step = np.linalg.norm(batch["next_state"][:, :2] - batch["state"][:, :2], axis=-1)
    assert step.max() < 0.5  # successors are consecutive states, not random ones


def test_add_trajectories_from_lists(vec_env):
    buffer = empty_buffer(vec_env)
    observations, achieved_goals = synthetic_trajectories()
    buffer.add_trajectories(observations, achieved_goals)
    store = buffer.trajectories
    assert (store.n_trajectories, store.n_states) == (3, 47)
    np.testing.assert_array_equal(store._trajectory_start[:47], [0] * 30 + [30] * 12 + [42] * 5)
    np.testing.assert_array_equal(store._trajectory_end[:47], [29] * 30 + [41] * 12 + [46] * 5)
    with pytest.raises(ValueError):
        buffer.add_trajectories(observations, achieved_goals[:2])


def test_sample_value_batch(vec_env):
    buffer = empty_buffer(vec_env)
    buffer.add_trajectories(*synthetic_trajectories())
    np.random.seed(0)
    batch = buffer.sample_value_batch(400, gamma=0.9)
    assert batch["state"].shape == (400, 6) and batch["next_state"].shape == (400, 6)  # observation 4 + goal 2
    np.testing.assert_array_equal(batch["state"][:, 4:], batch["state"][:, :2])  # the achieved goal is appended
    assert batch["goal"].shape == (400, 2)
    assert batch["reward"].shape == (400,) and batch["mask"].shape == (400,)
    np.testing.assert_array_equal(batch["reward"], -batch["mask"])  # r = reached - 1, m = 1 - reached
    assert set(np.unique(batch["reward"])) == {-1.0, 0.0}
    # successor in the same trajectory
    np.testing.assert_array_equal(batch["next_state"][:, 0], batch["state"][:, 0])
    np.testing.assert_array_equal(batch["next_state"][:, 1], batch["state"][:, 1] + 1)
    # reached (reward 0) exactly when the goal is the current state's achieved goal
    np.testing.assert_array_equal(batch["reward"] == 0, np.all(batch["goal"] == batch["state"][:, :2], axis=-1))
    # goals: current state, future of the same trajectory, or random states
    same = batch["goal"][:, 0] == batch["state"][:, 0]
    assert np.mean(same & (batch["goal"][:, 1] > batch["state"][:, 1])) > 0.3
    assert np.mean(batch["reward"] == 0) > 0.1
    assert (~same).any()


def test_sample_subgoal_batch(vec_env):
    buffer = empty_buffer(vec_env)
    buffer.add_trajectories(*synthetic_trajectories())
    k = 4
    ends = {0: 29, 1: 11, 2: 4}
    np.random.seed(1)
    batch = buffer.sample_subgoal_batch(400, k)
    assert {key: value.shape for key, value in batch.items()} == {
        "state": (400, 6),
        "goal": (400, 2),
        "subgoal": (400, 2),
        "subgoal_state": (400, 6),
    }
    np.testing.assert_array_equal(batch["subgoal"], batch["subgoal_state"][:, :2])
    trajectory, t_now = batch["state"][:, 0], batch["state"][:, 1]
    np.testing.assert_array_equal(batch["subgoal"][:, 0], trajectory)  # same trajectory
    end = np.array([ends[int(i)] for i in trajectory])
    assert np.all(t_now < end)  # every sampled state has a successor
    subgoal_t = batch["subgoal"][:, 1]
    goal_in_future = (batch["goal"][:, 0] == trajectory) & (batch["goal"][:, 1] > t_now)
    to_end = subgoal_t == np.minimum(t_now + k, end)
    to_goal = goal_in_future & (subgoal_t == np.minimum(t_now + k, batch["goal"][:, 1]))
    assert np.all(to_end | to_goal)
    assert np.all(subgoal_t > t_now) and np.all(subgoal_t <= t_now + k)
    assert np.mean(goal_in_future) > 0.6


def test_trajectory_store_rejects_bad_trajectories():
    store = TrajectoryStore(4, 2)
    with pytest.raises(ValueError, match="at least 2 states"):
        store.add_trajectory(np.zeros((1, 4)), np.zeros((1, 2)))
    with pytest.raises(ValueError, match="at least 2 states"):
        store.add_trajectory(np.zeros((3, 4)), np.zeros((2, 2)))
    with pytest.raises(RuntimeError, match="empty"):
        store.sample_transition_indices(4)
    assert store.n_states == store.n_trajectories == 0
    # growing past the initial capacity keeps earlier rows
    first = np.random.default_rng(0).normal(size=(700, 4)).astype(np.float32)
    store.add_trajectory(first, first[:, :2])
    store.add_trajectory(first[::-1].copy(), first[::-1, :2].copy())
    assert store.n_states == 1400
    np.testing.assert_array_equal(store.observations[:700], first)
    np.testing.assert_array_equal(store._trajectory_end[[0, 699, 700, 1399]], [699, 699, 1399, 1399])


def test_goal_reached(vec_env):
    achieved = np.array([[0.0, 0.0], [0.3, 0.0], [0.0, 0.44], [0.5, 0.0], [3.0, 4.0]])
    desired = np.zeros_like(achieved)
    # from the env's compute_reward: PointMaze reaches within 0.45
    np.testing.assert_array_equal(empty_buffer(vec_env).goal_reached(achieved, desired), [True, True, True, False, False])
    # with a threshold: distance <= threshold (5 is reached at threshold 5)
    np.testing.assert_array_equal(
        empty_buffer(vec_env, goal_threshold=5.0).goal_reached(achieved, desired), [True, True, True, True, True]
    )
    np.testing.assert_array_equal(
        empty_buffer(vec_env, goal_threshold=0.35).goal_reached(achieved, desired), [True, True, False, False, False]
    )


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        (dict(relabel_reward="x"), "relabel_reward"),
        (dict(future_offset_scale=0), "future_offset_scale"),
        (dict(future_offset_scale=-1.0), "future_offset_scale"),
        (dict(zero_offset_prob=1.5), "zero_offset_prob"),
    ],
)
def test_bad_kwargs(vec_env, kwargs, match):
    with pytest.raises(ValueError, match=match):
        empty_buffer(vec_env, **kwargs)


# ---------------------------------------------------------------- pickling
def test_save_load_replay_buffer_round_trip(sac_model, dataset, tmp_path):
    buffer = sac_model.replay_buffer
    n_online = buffer.trajectories.n_states
    buffer.add_trajectories(dataset)  # offline rows after the online ones
    path = tmp_path / "buffer.pkl"
    sac_model.save_replay_buffer(path)

    other = SAC(
        "MultiInputPolicy",
        make_env(),
        buffer_size=10_000,
        replay_buffer_class=DiffSubgoalHerReplayBuffer,
        policy_kwargs=dict(net_arch=[16]),
        seed=1,
    )
    other.load_replay_buffer(path)
    loaded = other.replay_buffer
    assert isinstance(loaded, DiffSubgoalHerReplayBuffer)
    assert loaded is not buffer
    for key in buffer.observations:
        np.testing.assert_array_equal(loaded.observations[key], buffer.observations[key])
        np.testing.assert_array_equal(loaded.next_observations[key], buffer.next_observations[key])
    for name in ("actions", "rewards", "dones", "timeouts", "ep_length", "ep_start"):
        np.testing.assert_array_equal(getattr(loaded, name), getattr(buffer, name))
    assert (loaded.pos, loaded.full) == (buffer.pos, buffer.full)
    assert (loaded.relabel_reward, loaded.future_offset_scale) == ("goal_reached", 5.0)
    assert loaded.store_online_trajectories

    store, loaded_store = buffer.trajectories, loaded.trajectories
    assert loaded_store.n_states == store.n_states == n_online + dataset.n_states
    assert (loaded_store.n_trajectories, loaded_store.n_online_trajectories) == (store.n_trajectories, 4)
    np.testing.assert_array_equal(loaded_store.observations, store.observations)
    np.testing.assert_array_equal(loaded_store.achieved_goals, store.achieved_goals)
    n = store.n_states
    np.testing.assert_array_equal(loaded_store._trajectory_start[:n], store._trajectory_start[:n])
    np.testing.assert_array_equal(loaded_store._trajectory_end[:n], store._trajectory_end[:n])

    # the loaded buffer has its env again: it samples, tests goals and keeps growing
    assert loaded.env is other.env
    samples = loaded.sample(32)
    np.testing.assert_array_equal(samples.dones.numpy(), (samples.rewards.numpy() == 0).astype(np.float32))
    assert loaded.sample_value_batch(16, 0.99)["goal"].shape == (16, 2)
    other.learn(60, reset_num_timesteps=False)
    assert loaded_store.n_online_trajectories >= 5


def test_online_copy_across_buffer_wraparound():
    # no training (learning_starts > steps): seeded random actions, so both runs see the same 4 episodes
    def run(buffer_size: int) -> TrajectoryStore:
        model = SAC(
            "MultiInputPolicy",
            make_env(),
            buffer_size=buffer_size,
            replay_buffer_class=DiffSubgoalHerReplayBuffer,
            replay_buffer_kwargs=dict(store_online_trajectories=True),
            policy_kwargs=dict(net_arch=[16]),
            learning_starts=1000,
            seed=0,
        )
        return model.learn(200).replay_buffer.trajectories

    reference, wrapped = run(1000), run(120)  # the third episode (rows 100..149) wraps at 120
    assert wrapped.n_trajectories == reference.n_trajectories == 4
    np.testing.assert_array_equal(wrapped.observations, reference.observations)
    np.testing.assert_array_equal(wrapped.achieved_goals, reference.achieved_goals)
