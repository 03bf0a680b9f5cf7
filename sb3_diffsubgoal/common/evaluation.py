"""Evaluation of trained DiffSubgoal models: success rate over deterministic episodes, and one recorded rollout."""

from __future__ import annotations

import copy
from typing import Any, TypedDict

import gymnasium as gym
import numpy as np
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.vec_env import VecEnv

from sb3_diffsubgoal.common.utils import reported_success


class RecordedEpisode(TypedDict):
    """One deterministic episode of :func:`record_episode`."""

    observations: list[dict[str, np.ndarray]]
    actions: list[np.ndarray]
    states: list[Any]
    info: dict[str, Any]


class SubgoalRollout(TypedDict):
    """One recorded episode of :func:`rollout_with_subgoals`."""

    achieved_goals: np.ndarray
    subgoals: np.ndarray
    desired_goal: np.ndarray
    success: bool


def record_episode(model: BaseAlgorithm, env: gym.Env, seed: int | None = None) -> RecordedEpisode:
    """
    Run one deterministic episode of ``model`` in ``env`` (not vectorised) and record it.

    :param model: A trained SB3 model (any; DiffSubgoal's ``predict`` state carries its subgoals)
    :param env: A gymnasium env with dict observations
    :param seed: Reset seed (None: the env's next unseeded reset)
    :return: ``observations``: the T + 1 observations from the reset's to the last step's (copies); ``actions``
        (T); ``states``: the T states ``predict`` returned with the actions (copies); ``info``: the last step's
    """
    observation, _ = env.reset(seed=seed)
    observations, actions, states = [copy.deepcopy(observation)], [], []
    state, start, done = None, np.ones(1, dtype=bool), False
    info: dict[str, Any] = {}
    while not done:
        action, state = model.predict(observation, state=state, episode_start=start, deterministic=True)
        actions.append(np.array(action))
        states.append(copy.deepcopy(state))
        observation, _, terminated, truncated, info = env.step(action)
        observations.append(copy.deepcopy(observation))
        done, start = terminated or truncated, np.zeros(1, dtype=bool)
    return {"observations": observations, "actions": actions, "states": states, "info": info}


def rollout_with_subgoals(model: BaseAlgorithm, env: gym.Env, seed: int) -> SubgoalRollout:
    """
    Run one deterministic episode and record the agent's achieved goals and the subgoals it followed.

    The subgoal is read from the state ``(subgoals, steps since proposal)`` that DiffSubgoal's ``predict`` returns.

    :param model: A trained DiffSubgoal model.
    :param env: A goal env (not vectorised) with ``achieved_goal`` and ``desired_goal`` observations.
    :param seed: Reset seed.
    :return: ``achieved_goals`` (T, G) before each step, ``subgoals`` (T, G), ``desired_goal`` (G,) and ``success``
        (what the last step's info reports, :func:`~sb3_diffsubgoal.common.utils.reported_success`).
    """
    episode = record_episode(model, env, seed)
    assert all(state is not None for state in episode["states"]), "the model's predict returns no subgoal state"
    return {
        "achieved_goals": np.array([observation["achieved_goal"] for observation in episode["observations"][:-1]]),
        "subgoals": np.array([state[0][0] for state in episode["states"]]),
        "desired_goal": episode["observations"][0]["desired_goal"],
        "success": bool(reported_success(episode["info"])),
    }


def evaluate_episodes(
    model: BaseAlgorithm, env: gym.Env | VecEnv, n_episodes: int, info_keys: tuple[str, ...] = ()
) -> dict[str, float]:
    """
    Success rate of deterministic episodes, and the means of chosen numbers the episodes' last steps report, run with
    SB3's ``evaluate_policy`` (which carries the subgoal state between steps as EvalCallback does).

    :param model: A trained model.
    :param env: The evaluation env; it must report ``info["is_success"]`` (e.g. made with
        :func:`~sb3_diffsubgoal.common.wrappers.make_goal_env`).
    :param n_episodes: Number of episodes.
    :param info_keys: Keys of the last step's info to average over the episodes, e.g. ``"tasks_completed"`` of
        :class:`~sb3_diffsubgoal.envs.kitchen.FrankaKitchenGoalEnv`; a key that some episode's last info lacks is
        left out of the result (an env that does not report it).
    :return: ``success_rate`` (the fraction of episodes whose last step reports success) and each reported key's mean.
    """
    successes: list[bool] = []
    reported: dict[str, list[float]] = {key: [] for key in info_keys}

    def record(local_vars: dict[str, Any], _globals: dict[str, Any]) -> None:
        """
        ``evaluate_policy`` callback: record the success, and the chosen info numbers, of every episode that ends.

        :param local_vars: Local variables of ``evaluate_policy`` (``done`` and ``info`` of one env).
        :param _globals: Global variables of ``evaluate_policy`` (unused).
        """
        if local_vars["done"]:
            info = local_vars["info"]
            successes.append(bool(info.get("is_success", False)))
            for key in info_keys:
                if key in info:
                    reported[key].append(float(info[key]))

    evaluate_policy(model, env, n_eval_episodes=n_episodes, deterministic=True, callback=record)
    means = {key: float(np.mean(values)) for key, values in reported.items() if len(values) == len(successes)}
    return {"success_rate": float(np.mean(successes)), **means}


def evaluate_success(model: BaseAlgorithm, env: gym.Env | VecEnv, n_episodes: int) -> float:
    """
    Success rate of deterministic episodes (:func:`evaluate_episodes` without info numbers).

    :param model: A trained model.
    :param env: The evaluation env; it must report ``info["is_success"]``.
    :param n_episodes: Number of episodes.
    :return: The fraction of episodes whose last step reports success.
    """
    return evaluate_episodes(model, env, n_episodes)["success_rate"]
