"""
Success reporting: the rollout success rate in the logs, EvalCallback's success rates (goal env or plain gym env), and
the share of steps whose pursued subgoal was met already.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from helpers import ENV_ID, EPISODE_STEPS, column, make_env, make_model, read_csv
from stable_baselines3.common.callbacks import EvalCallback
from stable_baselines3.common.logger import configure
from stable_baselines3.common.monitor import Monitor


def test_success_rate_recorded(trained):
    model, _, log_dir, _ = trained
    assert len(model.ep_success_buffer) >= 3
    assert all(isinstance(success, bool | np.bool_) for success in model.ep_success_buffer)
    success_rates = column(read_csv(log_dir / "progress.csv"), "rollout/success_rate")
    assert success_rates and all(0.0 <= rate <= 1.0 for rate in success_rates)


def test_subgoal_met_already_is_logged_with_the_rollout_keys(trained):
    _, _, log_dir, _ = trained
    shares = column(read_csv(log_dir / "progress.csv"), "rollout/subgoal_met_already")
    assert len(shares) >= 3 and all(0.0 <= share <= 1.0 for share in shares)  # one per logged episode


@pytest.mark.parametrize(("goal_threshold", "expected"), [(1e9, 1.0), (1e-9, 0.0)])
def test_subgoal_met_already_counts_the_steps_whose_subgoal_the_state_meets(dataset, tmp_path, goal_threshold, expected):
    """With a threshold nothing is farther than, every step's subgoal is met already; with 1e-9, none is."""
    model = make_model(make_env(), offline_dataset=dataset, goal_threshold=goal_threshold)
    model.set_logger(configure(str(tmp_path), ["csv"]))
    model.learn(120, log_interval=1)
    assert column(read_csv(tmp_path / "progress.csv"), "rollout/subgoal_met_already") == [expected] * 2  # 2 episodes


def test_eval_callback_reports_success(trained, tmp_path):
    model, calls, _, _ = trained
    # EvalCallback keeps evaluations_successes only with a log_path
    callback = EvalCallback(Monitor(make_env()), eval_freq=50, n_eval_episodes=2, log_path=str(tmp_path), deterministic=True)
    model.learn(100, callback=callback, reset_num_timesteps=False)
    assert len(callback.evaluations_successes) == 2
    assert all(len(successes) == 2 for successes in callback.evaluations_successes)
    assert len(calls) == 1
    saved = np.load(tmp_path / "evaluations.npz")
    assert saved["successes"].shape == (2, 2)


def test_eval_callback_with_plain_gym_env_reports_success(trained, tmp_path):
    """A raw gym.make PointMaze eval env (info["success"] only) still gives EvalCallback success rates."""
    model, _, _, _ = trained
    raw_env = Monitor(gym.make(ENV_ID, continuing_task=False, max_episode_steps=EPISODE_STEPS))
    callback = EvalCallback(raw_env, eval_freq=50, n_eval_episodes=2, log_path=str(tmp_path), deterministic=True)
    model.learn(50, callback=callback, reset_num_timesteps=False)
    assert [len(successes) for successes in callback.evaluations_successes] == [2]


class _CountingEnv(gym.Env):
    """Episodes of two steps whose last info reports success in every second episode and a count of tasks done."""

    observation_space = gym.spaces.Box(-1.0, 1.0, (1,))
    action_space = gym.spaces.Box(-1.0, 1.0, (1,))

    def __init__(self, report_tasks: bool = True) -> None:
        self.episode, self.t, self.report_tasks = -1, 0, report_tasks

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.episode, self.t = self.episode + 1, 0
        return np.zeros(1, dtype=np.float32), {}

    def step(self, action):
        self.t += 1
        info = {"is_success": self.episode % 2 == 1}
        if self.report_tasks:
            info["tasks_completed"] = self.episode % 3  # 0, 1, 2, 0, ...
        return np.zeros(1, dtype=np.float32), 0.0, False, self.t == 2, info


class _ZeroPolicy:
    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        return np.zeros((len(observation), 1), dtype=np.float32), state


def test_evaluation_averages_the_last_steps_task_count_where_the_env_reports_it():
    from sb3_diffsubgoal.common.evaluation import evaluate_episodes, evaluate_success

    result = evaluate_episodes(_ZeroPolicy(), Monitor(_CountingEnv()), 6, info_keys=("tasks_completed", "absent"))
    assert result == {"success_rate": 0.5, "tasks_completed": 1.0}  # episodes 0-5: counts 0 1 2 0 1 2
    result = evaluate_episodes(_ZeroPolicy(), Monitor(_CountingEnv(report_tasks=False)), 4, info_keys=("tasks_completed",))
    assert result == {"success_rate": 0.5}
    assert evaluate_success(_ZeroPolicy(), Monitor(_CountingEnv()), 4) == 0.5
