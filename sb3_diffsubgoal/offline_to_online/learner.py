"""
Offline-to-online baselines from d3rlpy (AWAC, IQL, CQL, Cal-QL) on goal envs: trained offline on hindsight-relabelled,
action- and reward-labelled segments of a dataset (:mod:`.relabel`), then fine-tuned online in the env with its goals
concatenated to the observations (:class:`FlatGoalEnv`), the offline data kept in the replay buffer. d3rlpy does the
learning; this module only turns goal envs and observation datasets into what it takes.
"""

from __future__ import annotations

import logging
import os
import pickle
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from sb3_diffsubgoal.common.utils import flat_dim, goal_reached_by_reward
from sb3_diffsubgoal.datasets.format import ObservationDataset
from sb3_diffsubgoal.offline_to_online.relabel import GoalReachedTest, goal_observation_rows, hindsight_segments

ALGORITHMS = ("awac", "iql", "cql", "calql")


def goal_reached_test(env: gym.Env) -> GoalReachedTest:
    """
    The env's success test on goals, from its ``compute_reward``: an achieved goal reaches a desired goal when its
    reward equals the reward of the goal itself (as the package's HER buffer decides).

    :param env: A goal env
    :return: ``test(achieved (B, G), desired (B, G)) -> (B,) bool``
    """
    compute_reward = env.unwrapped.compute_reward  # type: ignore[attr-defined]

    def test(achieved: np.ndarray, desired: np.ndarray) -> np.ndarray:
        return goal_reached_by_reward(compute_reward, achieved, desired, [{} for _ in range(len(achieved))])

    return test


class FlatGoalEnv(gym.Wrapper):
    """
    A goal env as the offline-to-online learners see it: the observation ``[observation, achieved_goal,
    desired_goal]``, the reward 0 on reaching the goal and -1 otherwise, and termination on reaching it (the relabelled
    data's convention); the env's own termination and truncation are kept.

    :param env: A goal env (Dict observations with ``observation``, ``achieved_goal``, ``desired_goal``)
    """

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        space = env.observation_space
        assert isinstance(space, spaces.Dict)
        size = sum(flat_dim(space[key]) for key in ("observation", "achieved_goal", "desired_goal"))
        self.observation_space = spaces.Box(-np.inf, np.inf, (size,), np.float32)
        self._goal_reached = goal_reached_test(env)

    @staticmethod
    def flatten(observation: dict[str, np.ndarray]) -> np.ndarray:
        """:return: ``[observation, achieved_goal, desired_goal]`` of one goal observation."""
        return goal_observation_rows(observation["observation"], observation["achieved_goal"], observation["desired_goal"])

    def reset(self, **kwargs: Any) -> tuple[np.ndarray, dict]:
        observation, info = self.env.reset(**kwargs)
        return self.flatten(observation), info

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        observation, _, terminated, truncated, info = self.env.step(action)
        reached = bool(self._goal_reached(observation["achieved_goal"][None], observation["desired_goal"][None])[0])
        return self.flatten(observation), 0.0 if reached else -1.0, terminated or reached, truncated, info


class OfflineToOnline:
    """
    A d3rlpy algorithm on a goal env: :meth:`pretrain` on hindsight segments of a dataset with actions, then
    :meth:`finetune` online with the offline segments kept in its replay buffer. :meth:`predict` acts on goal
    observations like an SB3 model, so the package's evaluation works with it.

    :param algorithm: "awac", "iql", "cql" or "calql" (d3rlpy's ``AWACConfig``, ``IQLConfig``, ``CQLConfig``,
        ``CalQLConfig``, their defaults otherwise)
    :param env: The goal env (for the success test and the spaces)
    :param dataset: Trajectories with actions
    :param net_arch: Hidden layers of every network (d3rlpy's ``VectorEncoderFactory``)
    :param batch_size: Minibatch size
    :param gamma: Discount factor
    :param n_transitions: Relabelled rows to make (default: the dataset's transitions)
    :param buffer_size: Online rows kept beside the offline ones (first in, first out)
    :param seed: Seed of the relabelling and of d3rlpy
    :param device: d3rlpy's device ("cpu:0", "cuda:0", ...)
    :param config_kwargs: More arguments of the d3rlpy config (e.g. ``{"expectile": 0.9}`` for IQL); an unknown one is
        d3rlpy's error
    :param verbose: 0: d3rlpy logs warnings only (it logs through structlog, configured here for the process),
        1: d3rlpy's info messages too
    """

    def __init__(
        self,
        algorithm: str,
        env: gym.Env,
        dataset: ObservationDataset,
        net_arch: tuple[int, ...] = (256, 256),
        batch_size: int = 256,
        gamma: float = 0.99,
        n_transitions: int | None = None,
        buffer_size: int = 1_000_000,
        seed: int = 0,
        device: str = "cpu:0",
        verbose: int = 0,
        config_kwargs: dict[str, Any] | None = None,
    ) -> None:
        import d3rlpy  # an optional dependency: pip install "sb3-diffsubgoal[offline-to-online]"
        import structlog

        structlog.configure(wrapper_class=structlog.make_filtering_bound_logger(logging.INFO if verbose else logging.WARNING))

        if algorithm not in ALGORITHMS:
            raise ValueError(f"algorithm must be one of {ALGORITHMS}, got {algorithm!r}")
        assert isinstance(env.action_space, spaces.Box)
        dataset.check_compatible(env.observation_space)
        d3rlpy.seed(seed)
        encoder = d3rlpy.models.VectorEncoderFactory(hidden_units=list(net_arch))
        configs = {
            "awac": d3rlpy.algos.AWACConfig,
            "iql": d3rlpy.algos.IQLConfig,
            "cql": d3rlpy.algos.CQLConfig,
            "calql": d3rlpy.algos.CalQLConfig,
        }
        encoders: dict[str, Any] = {"actor_encoder_factory": encoder, "critic_encoder_factory": encoder}
        if algorithm == "iql":
            encoders["value_encoder_factory"] = encoder
        self.algorithm = algorithm
        self.device = device
        self.algo = configs[algorithm](batch_size=batch_size, gamma=gamma, **encoders, **(config_kwargs or {})).create(
            device=device
        )
        rows = hindsight_segments(dataset, goal_reached_test(env), n_transitions, seed)
        # Cal-QL bounds Q below by the Monte-Carlo return of the rest of the episode. An episode cut short (time limit,
        # the end of a fit_online call) without reaching the goal gets the return of never reaching it, -1 / (1 - gamma),
        # instead of its partial sum; episodes that reach the goal (all offline segments) keep their own return.
        picker = d3rlpy.dataset.SparseRewardTransitionPicker(failure_return=-1.0 / (1.0 - gamma), step_reward=-1.0)
        self.offline_data = d3rlpy.dataset.MDPDataset(
            rows.observations,
            rows.actions,
            rows.rewards,
            rows.terminals,
            action_space=d3rlpy.ActionSpace.CONTINUOUS,
            transition_picker=picker,
        )
        self.buffer = d3rlpy.dataset.ReplayBuffer(  # the offline rows stay while the online ones fit in buffer_size
            d3rlpy.dataset.FIFOBuffer(buffer_size + len(rows.rewards)), episodes=self.offline_data.episodes,
            transition_picker=picker,
        )  # fmt: skip
        self.offline_steps = 0
        self.online_steps = 0

    def pretrain(self, n_steps: int) -> None:
        """
        Offline training on the relabelled data.

        :param n_steps: Gradient steps
        """
        import d3rlpy

        if n_steps > 0:
            self.algo.fit(self.offline_data, n_steps=n_steps, n_steps_per_epoch=n_steps, show_progress=False,
                          logger_adapter=d3rlpy.logging.NoopAdapterFactory(), with_timestamp=False)  # fmt: skip
        self.offline_steps += n_steps

    def finetune(self, env: gym.Env, n_steps: int, callback: Callable[[int], None] | None = None) -> None:
        """
        Online fine-tuning: act in ``env`` (a goal env, flattened by :class:`FlatGoalEnv`), one update per env step on
        batches of the replay buffer (offline segments and online transitions).

        :param env: The goal env to act in
        :param n_steps: Env steps
        :param callback: Called with the number of online steps after each of them (e.g. to evaluate)
        """
        import d3rlpy

        start = self.online_steps

        def after_step(algo: Any, epoch: int, total_step: int) -> None:
            self.online_steps = start + total_step
            if callback is not None:
                callback(self.online_steps)

        self.algo.fit_online(FlatGoalEnv(env), self.buffer, n_steps=n_steps, n_steps_per_epoch=n_steps, show_progress=False,
                             logger_adapter=d3rlpy.logging.NoopAdapterFactory(), with_timestamp=False,
                             callback=after_step)  # fmt: skip

    def save(self, path: str | os.PathLike) -> None:
        """
        Save the d3rlpy learner (config, networks and optimizers) as a ``.d3`` file.

        :param path: File to write
        """
        self.algo.save(os.fspath(path))

    def save_online_data(self, path: str | os.PathLike) -> None:
        """
        Save what :meth:`load_online_data` needs to continue: the online episodes of the replay buffer and the step
        counts (the offline segments are made again from the dataset and the seed).

        :param path: Pickle file to write
        """
        online = list(self.buffer.episodes[len(self.offline_data.episodes) :])
        with open(path, "wb") as file:
            pickle.dump({"episodes": online, "offline_steps": self.offline_steps, "online_steps": self.online_steps}, file)

    def load(self, path: str | os.PathLike) -> None:
        """
        Take the d3rlpy learner of :meth:`save` (made with the same arguments as this one).

        :param path: The ``.d3`` file
        """
        import d3rlpy

        self.algo = d3rlpy.load_learnable(os.fspath(path), device=self.device)

    def load_online_data(self, path: str | os.PathLike) -> None:
        """
        Put back the online episodes and step counts of :meth:`save_online_data` (after this learner's offline segments,
        made again from the same dataset and seed).

        :param path: The pickle file
        """
        with open(path, "rb") as file:
            saved = pickle.load(file)
        for episode in saved["episodes"]:
            self.buffer.append_episode(episode)
        self.offline_steps, self.online_steps = saved["offline_steps"], saved["online_steps"]

    def predict(
        self, observation: dict[str, np.ndarray], state: Any = None, episode_start: Any = None, deterministic: bool = True
    ) -> tuple[np.ndarray, None]:
        """
        Act on goal observations, as an SB3 model's ``predict``.

        :param observation: One goal observation or a batch of them
        :param state: Unused (SB3's signature)
        :param episode_start: Unused (SB3's signature)
        :param deterministic: The policy's best action, or a sample
        :return: The action(s) and None
        """
        rows = FlatGoalEnv.flatten(observation)
        single = rows.ndim == 1
        batch = rows[None] if single else rows
        actions = self.algo.predict(batch) if deterministic else self.algo.sample_action(batch)
        return (actions[0] if single else actions), None
