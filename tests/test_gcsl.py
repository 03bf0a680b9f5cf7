"""
GCSL: every sampled transition is relabelled with a later achieved goal of its episode, the loss pulls the policy's
mean to the stored actions, acting samples the fixed-variance Gaussian, save/load, a clear error for non-goal envs,
and learning FetchReach.
"""

from __future__ import annotations

import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_diffsubgoal import GCSL
from sb3_diffsubgoal.common.evaluation import evaluate_success
from sb3_diffsubgoal.common.wrappers import make_goal_env
from sb3_diffsubgoal.gcsl import HindsightReplayBuffer
from sb3_diffsubgoal.gcsl.gcsl import relabelled_action_loss

EPISODE_STEPS = 8


class CountingGoalEnv(gym.Env):
    """A goal env whose achieved goal is (episode number, time step): a sample tells where its goal came from."""

    def __init__(self) -> None:
        box = spaces.Box(-np.inf, np.inf, (2,), np.float32)
        self.observation_space = spaces.Dict({"observation": box, "achieved_goal": box, "desired_goal": box})
        self.action_space = spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.episode, self.t = -1, 0

    def _obs(self) -> dict[str, np.ndarray]:
        position = np.array([self.episode, self.t], dtype=np.float32)
        return {"observation": position, "achieved_goal": position.copy(), "desired_goal": np.array([-1, -1], np.float32)}

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.episode, self.t = self.episode + 1, 0
        return self._obs(), {}

    def step(self, action):
        self.t += 1
        return self._obs(), -1.0, False, self.t == EPISODE_STEPS, {}

    def compute_reward(self, achieved_goal, desired_goal, info):
        return -(np.linalg.norm(achieved_goal - desired_goal, axis=-1) > 0).astype(np.float32)


def test_every_sample_is_relabelled_with_a_later_goal_of_its_episode():
    venv = DummyVecEnv([CountingGoalEnv])
    buffer = HindsightReplayBuffer(1000, venv.observation_space, venv.action_space, env=venv)
    obs = venv.reset()
    for _ in range(10 * EPISODE_STEPS):
        next_obs, rewards, dones, infos = venv.step(np.zeros((1, 2), np.float32))
        stored_next = {key: value.copy() for key, value in next_obs.items()}
        if dones[0]:  # the episode's last observation, not the next episode's first (as SB3 stores it)
            for key in stored_next:
                stored_next[key][0] = infos[0]["terminal_observation"][key]
        buffer.add(obs, stored_next, np.zeros((1, 2)), rewards, dones, infos)
        obs = next_obs
    data = buffer.sample(5000)
    episode, t = data.observations["observation"].numpy().T
    goal_episode, goal_t = data.observations["desired_goal"].numpy().T
    assert np.all(goal_episode == episode)  # never the commanded (-1, -1), never another episode
    assert np.all((goal_t >= t + 1) & (goal_t <= EPISODE_STEPS))  # an achieved goal after the transition
    assert set(goal_t[t == 0]) == set(range(1, EPISODE_STEPS + 1))  # "future": any later step, the last included
    assert np.all(data.observations["achieved_goal"].numpy() == data.observations["observation"].numpy())


@pytest.fixture(scope="module")
def trained():
    env = make_goal_env("FetchReach-v4")
    model = GCSL("MultiInputPolicy", env, policy_kwargs=dict(net_arch=[32]), learning_starts=100, batch_size=64, seed=0)
    return model.learn(300)


class OneStepReachEnv(gym.Env):
    """A point at a random start moves by 0.1 x action in one step: the action that reached g from s is 10 (g - s)."""

    def __init__(self) -> None:
        box = spaces.Box(-2.0, 2.0, (2,), np.float32)
        self.observation_space = spaces.Dict({"observation": box, "achieved_goal": box, "desired_goal": box})
        self.action_space = spaces.Box(-1.0, 1.0, (2,), np.float32)

    def _obs(self) -> dict[str, np.ndarray]:
        return {"observation": self.position.copy(), "achieved_goal": self.position.copy(), "desired_goal": self.goal}

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.position = self.np_random.uniform(-0.5, 0.5, 2).astype(np.float32)
        self.goal = self.np_random.uniform(-0.5, 0.5, 2).astype(np.float32)
        return self._obs(), {}

    def step(self, action):
        self.position = (self.position + 0.1 * np.clip(action, -1, 1)).astype(np.float32)
        return self._obs(), 0.0, False, True, {}

    def compute_reward(self, achieved_goal, desired_goal, info):
        return np.zeros(np.shape(achieved_goal)[:-1], dtype=np.float32)


def test_train_fits_the_action_that_reached_the_relabelled_goal():
    model = GCSL("MultiInputPolicy", OneStepReachEnv(), policy_kwargs=dict(net_arch=[64, 64]), learning_starts=300, seed=0)
    model.learn(2000)
    data = model.replay_buffer.sample(2048)
    observations = data.observations
    with th.no_grad():
        loss = relabelled_action_loss(model.policy.actor(observations), data.actions).item()
    constant = relabelled_action_loss(data.actions.mean(dim=0).expand_as(data.actions), data.actions).item()
    # The relabelled goal is where the action took the point, so the action is 10 (g - s): the mean learns it
    np.testing.assert_allclose(data.actions, 10 * (observations["desired_goal"] - observations["observation"]), atol=1e-4)
    assert loss < 0.05 * constant
    assert relabelled_action_loss(th.zeros(4, 3), th.ones(4, 3)).item() == pytest.approx(1.0)


def test_acting_samples_the_gaussian_and_deterministic_is_the_mean(trained):
    obs, _ = trained.env.envs[0].reset(seed=3)
    mean, _ = trained.predict(obs, deterministic=True)
    with th.no_grad():
        expected = trained.policy.actor(trained.policy.obs_to_tensor(obs)[0]).numpy()[0]
    np.testing.assert_allclose(trained.policy.scale_action(mean), expected, rtol=1e-5)
    samples = np.array([trained.policy.scale_action(trained.predict(obs)[0]) for _ in range(2000)])
    inside = np.all(np.abs(expected) < 0.4)  # far from the clip at +-1, the spread is the policy's std
    if inside:
        np.testing.assert_allclose(samples.std(axis=0), 0.2, rtol=0.1)
    np.testing.assert_allclose(samples.mean(axis=0), np.clip(expected, -1, 1), atol=0.05 if inside else 0.3)


def test_save_load_keeps_the_policy(tmp_path, trained):
    trained.save(tmp_path / "gcsl")
    loaded = GCSL.load(tmp_path / "gcsl")
    obs, _ = trained.env.envs[0].reset(seed=4)
    np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0], trained.predict(obs, deterministic=True)[0])
    assert loaded.policy.action_std == 0.2
    assert loaded.replay_buffer is None  # without env: built by the first learn after set_env
    trained.save_replay_buffer(tmp_path / "buffer")
    resumed = GCSL.load(tmp_path / "gcsl", env=make_goal_env("FetchReach-v4"))
    resumed.load_replay_buffer(tmp_path / "buffer")
    assert isinstance(resumed.replay_buffer, HindsightReplayBuffer) and resumed.replay_buffer.her_ratio == 1.0
    assert resumed.replay_buffer.size() == trained.replay_buffer.size()
    resumed.learn(60, reset_num_timesteps=False)
    assert resumed.num_timesteps == trained.num_timesteps + 60


def test_needs_a_goal_env():
    with pytest.raises(ValueError, match="GCSL needs a goal env"):
        GCSL("MultiInputPolicy", "Pendulum-v1")
    with pytest.raises(ValueError, match="action_std must be > 0"):
        GCSL("MultiInputPolicy", make_goal_env("FetchReach-v4"), policy_kwargs=dict(action_std=0.0))


@pytest.mark.slow
def test_learns_fetch_reach():
    model = GCSL("MultiInputPolicy", make_goal_env("FetchReach-v4"), seed=0).learn(2000)
    eval_env = Monitor(make_goal_env("FetchReach-v4"))
    eval_env.reset(seed=10_000)
    assert evaluate_success(model, eval_env, 20) >= 0.7  # random actions: about 0.05


def test_env_ids_of_gymnasium_robotics_work_without_registering_first():
    # A fresh interpreter: nothing has registered gymnasium-robotics' envs before the constructor runs
    code = (
        "from sb3_diffsubgoal import GCSL, DiffSubgoal\n"
        "GCSL('MultiInputPolicy', 'FetchReach-v4')\n"
        "DiffSubgoal('MultiInputPolicy', 'PointMaze_UMaze-v3', pretrain_steps=0)\n"
        "print('built')"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0 and "built" in done.stdout, done.stderr[-1500:]
    assert "continuing_task=True" in done.stderr  # the PointMaze id still warns about its defaults
