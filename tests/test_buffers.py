"""DiffSubgoalHerReplayBuffer: HER part (with plain SAC), trajectory store part, pickling, the samplers' laws."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import EPISODE_STEPS, make_env, tiny_sac
from scipy import stats
from stable_baselines3 import SAC
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_diffsubgoal.common.buffers import DiffSubgoalHerReplayBuffer
from sb3_diffsubgoal.common.trajectories import TrajectoryStore


def make_sac(env, n_steps: int = 200, **buffer_kwargs) -> SAC:
    model = SAC(
        "MultiInputPolicy",
        env,
        **tiny_sac(replay_buffer_class=DiffSubgoalHerReplayBuffer, replay_buffer_kwargs=buffer_kwargs),
    )
    return model.learn(n_steps)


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


def add_episode(buffer: DiffSubgoalHerReplayBuffer, start: float, n_steps: int, last_info: dict) -> None:
    """An episode of ``n_steps`` transitions walking +1 in x from ``start`` toward an unreachable goal."""
    goal = np.array([[100.0, 100.0]], dtype=np.float32)
    for step in range(n_steps):
        position = np.array([[start + step, 0.0]], dtype=np.float32)
        obs = {"observation": np.zeros((1, 4)), "achieved_goal": position, "desired_goal": goal}
        next_obs = {**obs, "achieved_goal": position + np.array([[1.0, 0.0]], dtype=np.float32)}
        last = step == n_steps - 1
        buffer.add(obs, next_obs, np.zeros((1, 2)), np.zeros(1), np.array([last]), [last_info if last else {}])


def test_failures_mark_unsuccessful_terminations(vec_env):
    """
    ``failures`` flags the transitions where the env terminated the episode without success, unless the sampled
    (relabelled) goal is reached there; truncations, successes and other steps are no failures. Catches: a
    truncation or success counted as a failure, failures on the wrong row, a reached relabelled goal still failed.
    """
    buffer = empty_buffer(vec_env, relabel_reward="goal_reached", future_offset_scale=2.0)
    add_episode(buffer, 0.0, 4, {"is_success": False})  # failure at x = 3 -> 4
    add_episode(buffer, 10.0, 4, {"TimeLimit.truncated": True, "is_success": False})
    add_episode(buffer, 20.0, 4, {"is_success": True})  # success, whatever the stored goal says
    add_episode(buffer, 30.0, 4, {})  # terminated, no success reported: a failure at x = 33 -> 34
    np.testing.assert_array_equal(np.flatnonzero(buffer.failed_terminations[:16, 0]), [3, 15])
    samples = buffer.sample(2000)
    failures = samples.failures.numpy().ravel()
    x = samples.observations["achieved_goal"].numpy()[:, 0]
    reached = samples.rewards.numpy().ravel() == 0
    at_failure = np.isin(x, [3.0, 33.0])
    np.testing.assert_array_equal(failures, (at_failure & ~reached).astype(np.float32))
    assert failures.sum() > 0 and (at_failure & reached).any()  # both cases drawn
    np.testing.assert_array_equal(samples.dones.numpy().ravel(), reached.astype(np.float32))  # dones: reaching alone


@pytest.mark.parametrize("n_envs, buffer_size", [(1, 10_000), (2, 10_000), (1, 120)])
def test_goal_reached_sampling_draws_hers_batch(n_envs, buffer_size):
    """
    The one-pass sampler of relabel_reward="goal_reached" returns the batch HerReplayBuffer.sample gives for the same
    random state, field by field (two envs; a buffer that wrapped and forgot an episode). Catches real and relabelled
    rows in the other order, goals relabelled in the wrong rows, a stale list of sampleable rows.
    """
    env = make_vec_env(make_env, n_envs=n_envs, seed=0)
    kwargs = dict(relabel_reward="goal_reached", future_offset_scale=5.0)
    model = SAC(
        "MultiInputPolicy",
        env,
        **tiny_sac(buffer_size=buffer_size, replay_buffer_class=DiffSubgoalHerReplayBuffer, replay_buffer_kwargs=kwargs),
    ).learn(300)
    buffer = model.replay_buffer
    for seed in range(3):
        np.random.seed(seed)
        fast = buffer.sample(64)
        np.random.seed(seed)
        reference = buffer._sample_through_her(64)
        for name in ("actions", "dones", "rewards", "pursued_goals", "intrinsic_rewards", "failures"):
            np.testing.assert_array_equal(getattr(fast, name).numpy(), getattr(reference, name).numpy(), err_msg=name)
        for part in ("observations", "next_observations"):
            for key, value in getattr(reference, part).items():
                np.testing.assert_array_equal(getattr(fast, part)[key].numpy(), value.numpy(), err_msg=f"{part}[{key}]")
                assert getattr(fast, part)[key].dtype == value.dtype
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
    # the law of the goals is tested in test_value_goal_law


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
    # the law of goals and targets is tested in test_subgoal_target_law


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

    other = SAC("MultiInputPolicy", make_env(), **tiny_sac(replay_buffer_class=DiffSubgoalHerReplayBuffer, seed=1))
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
            **tiny_sac(
                buffer_size=buffer_size,
                replay_buffer_class=DiffSubgoalHerReplayBuffer,
                replay_buffer_kwargs=dict(store_online_trajectories=True),
                learning_starts=1000,
            ),
        )
        return model.learn(200).replay_buffer.trajectories

    reference, wrapped = run(1000), run(120)  # the third episode (rows 100..149) wraps at 120
    assert wrapped.n_trajectories == reference.n_trajectories == 4
    np.testing.assert_array_equal(wrapped.observations, reference.observations)
    np.testing.assert_array_equal(wrapped.achieved_goals, reference.achieved_goals)


# ---------------------------------------------------------------- the samplers' laws (goodness of fit)
# Each sampler is drawn N_DRAWS times through the package's own code on a hand-made layout where every state is
# [trajectory, t], so the offsets can be read off the samples. The draws are binned and compared, with a chi-square
# test (chi_square_p), to the exact law of ALGORITHM.md given the sampled states, clipping at the episode end
# included. The correct law must give p > ALPHA (seeded; over 40 other seeds the package's p-values were uniform).
# Each "negative control" simulates a wrong law with numpy, for the same sampled states and the same sample size,
# and the same check must reject it (p < ALPHA): the alternatives issue 14 found the old tests accepting, and a few.
ALPHA = 1e-3
N_DRAWS = 20_000
LAYOUT = (40, 15, 6)  # trajectory lengths (states); the 6-state one clips most offsets at its end
STARTS = np.cumsum((0, *LAYOUT[:-1]))
ENDS = STARTS + np.array(LAYOUT) - 1
N_STATES = sum(LAYOUT)


def law_moments(contexts: np.ndarray, law) -> tuple[np.ndarray, np.ndarray]:
    """
    Mean and covariance of the bin counts of independent draws, draw i with the law ``law(contexts[i])`` (a
    probability vector over the bins): E = sum_i p_i, Cov = sum_i (diag(p_i) - p_i p_i^T).
    """
    values, counts = np.unique(contexts, return_counts=True)
    laws = np.stack([law(int(value)) for value in values])
    expected = counts @ laws
    return expected, np.diag(expected) - (laws * counts[:, None]).T @ laws


def chi_square_p(bins: np.ndarray, moments: tuple[np.ndarray, np.ndarray]) -> float:
    """
    Chi-square goodness-of-fit p-value of the observed bin ids against the exact law given by ``law_moments``.

    The statistic is r^T Cov^+ r for the residuals r = observed - expected counts, chi-square distributed with
    rank(Cov) degrees of freedom for large samples. With one law for all draws (a multinomial) it is exactly
    Pearson's statistic; here each draw's law depends on its sampled state, and using the true covariance keeps
    the test calibrated (Pearson's would be conservative). Bins expected below 5 are pooled into one; an observed
    outcome the law forbids (expected count 0, or beyond the bins) gives p = 0.
    """
    expected, covariance = moments
    observed = np.bincount(bins, minlength=len(expected)).astype(np.float64)
    if len(observed) > len(expected) or np.any(observed[expected == 0] > 0):
        return 0.0
    keep, small = expected >= 5, (expected > 0) & (expected < 5)
    pooling = np.eye(len(expected))[keep]
    if small.any():
        pooling = np.vstack([pooling, small.astype(np.float64)])
    residual = pooling @ (observed - expected)
    pooled_covariance = pooling @ covariance @ pooling.T
    statistic = residual @ np.linalg.pinv(pooled_covariance, hermitian=True) @ residual
    return float(stats.chi2.sf(statistic, np.linalg.matrix_rank(pooled_covariance, hermitian=True)))


def test_chi_square_p_is_pearson_for_one_law_and_flags_forbidden_outcomes():
    law = np.array([0.5, 0.3, 0.1, 0.05, 0.03, 0.02, 0.0])
    bins = np.random.default_rng(0).choice(len(law), size=100, p=law)
    moments = law_moments(np.zeros(100), lambda _: law)
    np.testing.assert_allclose(moments[0], 100 * law)
    observed = np.bincount(bins, minlength=len(law))
    pearson = stats.chisquare([*observed[:4], observed[4] + observed[5]], [50, 30, 10, 5, 5]).pvalue
    assert chi_square_p(bins, moments) == pytest.approx(pearson)  # bins 4 and 5 (expected 3 and 2) pooled
    assert chi_square_p(np.append(bins[1:], 6), moments) == 0.0  # bin 6 is impossible under the law
    assert chi_square_p(np.append(bins[1:], 9), moments) == 0.0  # beyond the law's support
    assert chi_square_p(np.repeat([0, 1], [80, 20]), moments) < ALPHA


# ----- HER relabelling (DiffSubgoalHerReplayBuffer.sample): 80 % relabelled, offset ~ floor(Exp(k)), 30 % zeros
HER_SCALE, HER_ZERO = 5.0, 0.3  # k = 5


def her_bins(offset: np.ndarray, room: np.ndarray) -> np.ndarray:
    """Bin 2 d for an offset d before the episode end, 2 d + 1 for d == room (the atom of the clipping)."""
    return 2 * offset + (offset == room)


def her_law(room: int, scale: float = HER_SCALE, zero: float = HER_ZERO) -> np.ndarray:
    """
    Law of the relabelling offset d (goal = achieved goal after transition t + d) of a transition with ``room``
    transitions after it: d = min(floor(Exp(scale)), room), forced to 0 with probability ``zero``. The integer
    offset is the buffer's floor of the exponential (ALGORITHM.md only says Exponential(scale=k)).
    """
    law = np.zeros(2 * max(LAYOUT))
    d = np.arange(room)
    law[2 * d] = (1 - zero) * (np.exp(-d / scale) - np.exp(-(d + 1) / scale)) + zero * (d == 0)
    law[2 * room + 1] = (1 - zero) * np.exp(-room / scale) + zero * (room == 0)
    return law


@pytest.fixture(scope="module")
def her_draws(vec_env):
    """N_DRAWS samples of the buffer on LAYOUT episodes; stored goals are (-1, -1). Returns (offsets, rooms, n_stored)."""
    buffer = empty_buffer(vec_env, future_offset_scale=HER_SCALE, zero_offset_prob=HER_ZERO)

    def obs(episode: int, t: int) -> dict[str, np.ndarray]:
        goal = np.array([[episode, t]], dtype=np.float32)
        return {"observation": np.pad(goal, ((0, 0), (0, 2))), "achieved_goal": goal, "desired_goal": -np.ones_like(goal)}

    for episode, length in enumerate(LAYOUT):
        for t in range(length - 1):
            done = np.array([t == length - 2])
            buffer.add(obs(episode, t), obs(episode, t + 1), np.zeros((1, 2)), np.zeros(1), done, [{}])
    np.random.seed(0)
    samples = buffer.sample(N_DRAWS)
    episode, t = samples.observations["achieved_goal"].numpy().astype(np.int64).T
    goal = samples.observations["desired_goal"].numpy().astype(np.int64)
    relabelled = goal[:, 0] >= 0
    np.testing.assert_array_equal(goal[relabelled, 0], episode[relabelled])  # a goal of the same episode
    offsets = goal[relabelled, 1] - (t[relabelled] + 1)
    rooms = np.array(LAYOUT)[episode[relabelled]] - 2 - t[relabelled]  # transitions after t in its episode
    return offsets, rooms, int(np.sum(~relabelled))


def test_her_relabel_share_and_offset_law(her_draws):
    """
    Accepts: exactly int(0.8 n) relabelled goals (n_sampled_goal=4), offsets min(floor(Exp(k=5)), episode end)
    with 30 % forced to 0 (chi-square on (offset, clipped) bins, p > 1e-3).
    Rejects (see test_her_offset_law_rejects): SB3's uniform offsets with 30 % zeros, scales 2, 10, 20, zero
    shares 0.2 and 0.
    """
    offsets, rooms, n_stored = her_draws
    assert n_stored == N_DRAWS - int(0.8 * N_DRAWS)  # SB3 splits the batch deterministically
    assert chi_square_p(her_bins(offsets, rooms), law_moments(rooms, her_law)) > ALPHA


def her_alternative(rooms, rng, scale=HER_SCALE, zero=HER_ZERO, uniform=False):
    offsets = rng.integers(0, rooms + 1) if uniform else np.floor(rng.exponential(scale, len(rooms))).astype(np.int64)
    offsets[rng.random(len(rooms)) < zero] = 0
    return np.minimum(offsets, rooms)


@pytest.mark.parametrize(
    "alternative",
    [
        pytest.param(dict(uniform=True), id="uniform-offsets-30%-zeros"),
        pytest.param(dict(scale=2.0), id="scale-2"),
        pytest.param(dict(scale=10.0), id="scale-10"),
        pytest.param(dict(scale=20.0), id="scale-20"),
        pytest.param(dict(zero=0.2), id="zero-share-0.2"),
        pytest.param(dict(zero=0.0), id="no-zero-share"),
    ],
)
def test_her_offset_law_rejects(her_draws, alternative):
    """Negative control: the check of test_her_relabel_share_and_offset_law rejects this wrong offset law."""
    _, rooms, _ = her_draws
    offsets = her_alternative(rooms, np.random.default_rng(1), **alternative)
    assert chi_square_p(her_bins(offsets, rooms), law_moments(rooms, her_law)) < ALPHA


# ----- value goals (TrajectoryStore.sample_value_goals): current 0.2, future Geom(1 - gamma) 0.5, random 0.3
GAMMA = 0.9


def value_bins(index: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """0: other trajectory, 1: earlier in the trajectory, 2 + 2 d: offset d >= 0, 2 + 2 d + 1: d at the end."""
    trajectory = np.searchsorted(STARTS, index, side="right") - 1
    start, end = STARTS[trajectory], ENDS[trajectory]
    offset = goal - index
    bins = 2 + 2 * offset + (goal == end)
    return np.where((goal < start) | (goal > end), 0, np.where(offset < 0, 1, bins))


def value_law(index: int, gamma: float = GAMMA, p_current: float = 0.2, p_future: float = 0.5) -> np.ndarray:
    """Exact law of the value_bins of the goal of state ``index`` (with a successor)."""
    trajectory = np.searchsorted(STARTS, index, side="right") - 1
    start, end = STARTS[trajectory], ENDS[trajectory]
    room = end - index
    law = np.zeros(2 + 2 * max(LAYOUT))
    p_random = 1 - p_current - p_future
    # random state of the store: each state 1 / N
    law[0] += p_random * (N_STATES - LAYOUT[trajectory]) / N_STATES
    law[1] += p_random * (index - start) / N_STATES
    d = np.arange(room + 1)
    law[2 + 2 * d + (d == room)] += p_random / N_STATES
    law[2] += p_current
    # future: Geom(1 - gamma) on 1, 2, ..., capped at the end
    d = np.arange(1, room)
    law[2 + 2 * d] += p_future * gamma ** (d - 1) * (1 - gamma)
    law[2 + 2 * room + 1] += p_future * gamma ** (room - 1)
    return law


def flat_indices(points: np.ndarray) -> np.ndarray:
    """Store rows of [trajectory, t] points of the LAYOUT store."""
    trajectory, t = points[:, :2].astype(np.int64).T
    return STARTS[trajectory] + t


def layout_buffer(vec_env) -> DiffSubgoalHerReplayBuffer:
    buffer = empty_buffer(vec_env)
    buffer.add_trajectories(*synthetic_trajectories(LAYOUT))
    return buffer


@pytest.fixture(scope="module")
def value_draws(vec_env):
    """(state rows, goal rows) of N_DRAWS value-batch samples on the LAYOUT store."""
    np.random.seed(0)
    batch = layout_buffer(vec_env).sample_value_batch(N_DRAWS, gamma=GAMMA)
    return flat_indices(batch["state"]), flat_indices(batch["goal"])


def test_transition_indices_uniform(value_draws):
    """
    Accepts: sampled states uniform over the states that have a successor (chi-square over the rows, p > 1e-3).
    Rejects: any draw of a trajectory's last state (a forbidden bin: p = 0).
    """
    indices, _ = value_draws
    uniform = np.full(N_STATES, 1 / (N_STATES - len(LAYOUT)))
    uniform[ENDS] = 0
    assert chi_square_p(indices, law_moments(np.zeros(N_DRAWS), lambda _: uniform)) > ALPHA


def test_value_goal_law(value_draws):
    """
    Accepts: goal = current state (0.2), min(t + Geom(1 - gamma), T) (0.5), a uniform store state (0.3), with
    gamma = 0.9 (chi-square on (other trajectory, earlier, offset, at end) bins, p > 1e-3).
    Rejects (see test_value_goal_law_rejects): shares 0.15 / 0.3 / 0.55 and 0.4 / 0.55 / 0.05, uniform future
    offsets, gamma ignored (0.99 used instead of 0.9).
    """
    indices, goals = value_draws
    assert chi_square_p(value_bins(indices, goals), law_moments(indices, value_law)) > ALPHA


def value_alternative(indices, rng, gamma=GAMMA, p_current=0.2, p_future=0.5, uniform=False):
    end = ENDS[np.searchsorted(STARTS, indices, side="right") - 1]
    offsets = rng.integers(1, end - indices + 1) if uniform else rng.geometric(1 - gamma, len(indices))
    choice = rng.random(len(indices))
    random_goals = rng.integers(0, N_STATES, len(indices))
    goals = np.where(choice < p_current + p_future, np.minimum(indices + offsets, end), random_goals)
    return np.where(choice < p_current, indices, goals)


@pytest.mark.parametrize(
    "alternative",
    [
        pytest.param(dict(p_current=0.15, p_future=0.3), id="shares-0.15-0.3-0.55"),
        pytest.param(dict(p_current=0.4, p_future=0.55), id="shares-0.4-0.55-0.05"),
        pytest.param(dict(uniform=True), id="uniform-future-offsets"),
        pytest.param(dict(gamma=0.99), id="gamma-ignored"),
    ],
)
def test_value_goal_law_rejects(value_draws, alternative):
    """Negative control: the check of test_value_goal_law rejects this wrong goal law."""
    indices, _ = value_draws
    goals = value_alternative(indices, np.random.default_rng(1), **alternative)
    assert chi_square_p(value_bins(indices, goals), law_moments(indices, value_law)) < ALPHA


# ----- subgoal targets (TrajectoryStore.sample_subgoal_targets): 0.7 later goal / s_min(t+k, t_g), 0.3 random
SUBGOAL_STEPS = 5


def subgoal_bins(index: np.ndarray, goal: np.ndarray, subgoal: np.ndarray, k: int = SUBGOAL_STEPS) -> np.ndarray:
    """
    (goal class, target offset) bins: goal class 0 not later in the trajectory, 1 the target itself, 2 later than the
    target, 3 between the state and the target; target offset 1..k. A target outside (t, min(t + k, T)] is forbidden.
    """
    trajectory = np.searchsorted(STARTS, index, side="right") - 1
    end = ENDS[trajectory]
    later = (goal > index) & (goal <= end)
    goal_class = np.select([~later, goal == subgoal, goal > subgoal], [0, 1, 2], 3)
    offset = subgoal - index
    valid = (offset >= 1) & (offset <= k) & (subgoal <= end)
    return np.where(valid, goal_class * (k + 1) + offset, 4 * (k + 1))


def subgoal_law(index: int, p_future: float = 0.7, k: int = SUBGOAL_STEPS) -> np.ndarray:
    """Exact law of the subgoal_bins of a state ``index`` (with a successor)."""
    end = ENDS[np.searchsorted(STARTS, index, side="right") - 1]
    room = end - index
    law = np.zeros(4 * (k + 1))
    # later goal t_g = t + j, j uniform on 1..room; target min(t + k, t_g)
    for j in range(1, room + 1):
        law[(1 if j <= k else 2) * (k + 1) + min(j, k)] += p_future / room
    # random goal of the store; target min(t + k, T)
    horizon = min(k, room)
    law[0 * (k + 1) + horizon] += (1 - p_future) * (N_STATES - room) / N_STATES
    for j in range(1, room + 1):
        goal_class = 1 if j == horizon else (3 if j < horizon else 2)
        law[goal_class * (k + 1) + horizon] += (1 - p_future) / N_STATES
    return law


@pytest.fixture(scope="module")
def subgoal_draws(vec_env):
    """(state rows, goal rows, target rows) of N_DRAWS subgoal-batch samples on the LAYOUT store."""
    np.random.seed(0)
    batch = layout_buffer(vec_env).sample_subgoal_batch(N_DRAWS, SUBGOAL_STEPS)
    return flat_indices(batch["state"]), flat_indices(batch["goal"]), flat_indices(batch["subgoal"])


def test_subgoal_target_law(subgoal_draws):
    """
    Accepts: with p = 0.7 a goal uniform among the later states and the target s_min(t+k, t_g), otherwise a
    uniform store state and the target s_min(t+k, T), k = 5 (chi-square on (goal class, target offset), p > 1e-3).
    Rejects (see test_subgoal_target_law_rejects): p = 0.55 instead of 0.7, and the target s_min(t+k, T) always.
    """
    indices, goals, subgoals = subgoal_draws
    assert chi_square_p(subgoal_bins(indices, goals, subgoals), law_moments(indices, subgoal_law)) > ALPHA


def subgoal_alternative(indices, rng, p_future=0.7, target_ignores_goal=False, k=SUBGOAL_STEPS):
    end = ENDS[np.searchsorted(STARTS, indices, side="right") - 1]
    later = rng.integers(indices + 1, end + 1)
    same = rng.random(len(indices)) < p_future
    goals = np.where(same, later, rng.integers(0, N_STATES, len(indices)))
    horizon = end if target_ignores_goal else np.where(same, later, end)
    return goals, np.minimum(indices + k, horizon)


@pytest.mark.parametrize(
    "alternative",
    [
        pytest.param(dict(p_future=0.55), id="p-future-0.55"),
        pytest.param(dict(target_ignores_goal=True), id="target-ignores-goal"),
    ],
)
def test_subgoal_target_law_rejects(subgoal_draws, alternative):
    """Negative control: the check of test_subgoal_target_law rejects this wrong law of goals and targets."""
    indices, _, _ = subgoal_draws
    goals, subgoals = subgoal_alternative(indices, np.random.default_rng(1), **alternative)
    assert chi_square_p(subgoal_bins(indices, goals, subgoals), law_moments(indices, subgoal_law)) < ALPHA
