"""A HER replay buffer that also holds observation-only trajectories for the offline models."""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.type_aliases import DictReplayBufferSamples
from stable_baselines3.common.vec_env import VecEnv, VecNormalize
from stable_baselines3.her.goal_selection_strategy import GoalSelectionStrategy
from stable_baselines3.her.her_replay_buffer import HerReplayBuffer

from sb3_diffsubgoal.common.trajectories import TrajectoryStore
from sb3_diffsubgoal.common.utils import flat_dim, goal_reached_by_reward, reported_success

RELABEL_REWARDS = ("env", "goal_reached")


class GoalReplayBufferSamples(NamedTuple):
    """
    SB3's ``DictReplayBufferSamples`` plus ``pursued_goals``: the ``desired_goal`` stored with each sampled
    transition, before HER relabelling (for DiffSubgoal, the subgoal the agent pursued at that step). HER replaces
    ``observations["desired_goal"]`` in the relabelled rows; ``pursued_goals`` keeps what was stored, raw (not
    normalised by a VecNormalize). ``intrinsic_rewards`` (B,) are the values stored with the rows by
    :meth:`DiffSubgoalHerReplayBuffer.store_intrinsic_rewards` (NaN where none was stored). ``failures`` (B, 1), with
    ``relabel_reward="goal_reached"``: 1 where the env terminated the episode at that transition without success
    (see :meth:`DiffSubgoalHerReplayBuffer.add`) and the (relabelled) goal was not reached, else 0; ``dones`` are
    those of reaching the goal alone. Code that reads only SB3's fields (plain SAC) sees no difference.
    """

    observations: dict[str, th.Tensor]
    actions: th.Tensor
    next_observations: dict[str, th.Tensor]
    dones: th.Tensor
    rewards: th.Tensor
    discounts: th.Tensor | None = None
    pursued_goals: th.Tensor | None = None
    intrinsic_rewards: th.Tensor | None = None
    failures: th.Tensor | None = None


class DiffSubgoalHerReplayBuffer(HerReplayBuffer):
    """
    :class:`~stable_baselines3.HerReplayBuffer` with the same signature and two additions.

    * Online transitions are kept exactly as HER keeps them, but the relabelled goal can be the achieved goal at an
      exponentially distributed offset (``future_offset_scale``, the paper's HER with scale k), and the reward can
      be the method's ``0`` on reaching / ``-1`` otherwise, with termination on reaching (``relabel_reward``).
    * A separate :class:`~sb3_diffsubgoal.common.trajectories.TrajectoryStore` (``self.trajectories``) holds
      observation-only trajectories (offline datasets, and optionally finished online episodes) with the
      trajectory-aware samplers the value function and the subgoal policy train on. Both parts are pickled by
      ``save_replay_buffer`` and restored by ``load_replay_buffer``.

    With the defaults it behaves like ``HerReplayBuffer``, so it also works as ``replay_buffer_class`` of plain SAC.

    :param buffer_size: Max number of element in the buffer
    :param observation_space: Observation space (a goal ``Dict`` space)
    :param action_space: Action space
    :param env: The training environment (needed for ``compute_reward``)
    :param device: PyTorch device
    :param n_envs: Number of parallel environments
    :param optimize_memory_usage: Not supported (as for HerReplayBuffer)
    :param handle_timeout_termination: Handle timeout termination (due to timelimit) separately
    :param n_sampled_goal: Number of virtual transitions to create per real transition
    :param goal_selection_strategy: "future", "final" or "episode"
    :param copy_info_dict: Whether to copy the info dictionary and pass it to ``compute_reward``
    :param future_offset_scale: With the "future" strategy, draw the goal offset from an exponential distribution
        of this scale (clipped to the episode) instead of uniformly; ``None`` keeps HER's uniform offsets
    :param zero_offset_prob: With ``future_offset_scale``, fraction of relabelled goals forced to offset 0
    :param relabel_reward: "env" (rewards from ``env.compute_reward``, as HER) or "goal_reached" (0 and done when
        the goal is reached, -1 otherwise; the env's stored rewards are not used, and its terminations only mark the
        samples' ``failures``, which the learner may use or ignore: DiffSubgoal's ``failure_terminations``)
    :param goal_threshold: If set, "reached" means ``||achieved - desired|| <= goal_threshold``; otherwise a goal is
        reached when ``compute_reward(achieved, desired)`` equals ``compute_reward(desired, desired)``
    :param store_online_trajectories: Also copy each finished online episode into the trajectory store
    """

    def __init__(
        self,
        buffer_size: int,
        observation_space: spaces.Dict,
        action_space: spaces.Space,
        env: VecEnv,
        device: th.device | str = "auto",
        n_envs: int = 1,
        optimize_memory_usage: bool = False,
        handle_timeout_termination: bool = True,
        n_sampled_goal: int = 4,
        goal_selection_strategy: GoalSelectionStrategy | str = "future",
        copy_info_dict: bool = False,
        *,
        future_offset_scale: float | None = None,
        zero_offset_prob: float = 0.3,
        relabel_reward: str = "env",
        goal_threshold: float | None = None,
        store_online_trajectories: bool = False,
    ) -> None:
        if relabel_reward not in RELABEL_REWARDS:
            raise ValueError(f"relabel_reward must be one of {RELABEL_REWARDS}, got {relabel_reward!r}")
        if future_offset_scale is not None and future_offset_scale <= 0:
            raise ValueError(f"future_offset_scale must be > 0 (or None for uniform offsets), got {future_offset_scale}")
        if not 0.0 <= zero_offset_prob <= 1.0:
            raise ValueError(f"zero_offset_prob must be in [0, 1], got {zero_offset_prob}")
        for key in ("observation", "achieved_goal", "desired_goal"):
            if key not in observation_space.spaces:
                raise ValueError(f"The observation space must be a goal Dict space with key {key!r}, got {observation_space}")
        super().__init__(
            buffer_size,
            observation_space,
            action_space,
            env,
            device=device,
            n_envs=n_envs,
            optimize_memory_usage=optimize_memory_usage,
            handle_timeout_termination=handle_timeout_termination,
            n_sampled_goal=n_sampled_goal,
            goal_selection_strategy=goal_selection_strategy,
            copy_info_dict=copy_info_dict,
        )
        self.future_offset_scale = future_offset_scale
        self.zero_offset_prob = zero_offset_prob
        self.relabel_reward = relabel_reward
        self.goal_threshold = goal_threshold
        self.store_online_trajectories = store_online_trajectories
        self.trajectories = TrajectoryStore(
            flat_dim(observation_space["observation"]), flat_dim(observation_space["achieved_goal"])
        )
        # A per-transition value computed when the transition was stored (DiffSubgoal: the intrinsic reward of the
        # pursued subgoal under a frozen V); NaN = none stored
        self.intrinsic_rewards = np.full((self.buffer_size, self.n_envs), np.nan, dtype=np.float32)
        # Whether the env ended the episode at the transition by a termination that was not a success (add())
        self.failed_terminations = np.zeros((self.buffer_size, self.n_envs), dtype=bool)
        self._valid_rows: np.ndarray | None = None  # flat indices HER may sample, rebuilt when an episode ends

    # ----- online part (HER layout) -----
    def add(  # type: ignore[override]
        self,
        obs: dict[str, np.ndarray],
        next_obs: dict[str, np.ndarray],
        action: np.ndarray,
        reward: np.ndarray,
        done: np.ndarray,
        infos: list[dict[str, Any]],
    ) -> None:
        """
        HER's ``add``, which also records whether each env's episode ended here by a failed termination: ``done``,
        not a truncation (``infos[i]["TimeLimit.truncated"]``) and no success reported (``is_success``, ``success`` or
        ``goal_achieved``: :func:`~sb3_diffsubgoal.common.utils.reported_success`), e.g.
        :class:`~sb3_diffsubgoal.common.wrappers.TerminateWhenFlipped`'s flipped ant.
        """
        self.intrinsic_rewards[self.pos] = np.nan  # a new transition has none yet
        self.failed_terminations[self.pos] = [
            bool(ended) and not info.get("TimeLimit.truncated", False) and not reported_success(info)
            for ended, info in zip(done, infos, strict=True)
        ]
        overwrites_episode = bool(self.ep_length[self.pos].any())  # HER then forgets that episode
        super().add(obs, next_obs, action, reward, done, infos)
        if overwrites_episode or np.any(done):
            self._valid_rows = None  # the rows HER may sample have changed
        if self.store_online_trajectories:
            for env_idx in np.flatnonzero(done):
                self._copy_episode_to_trajectories(int(env_idx))

    def _sampleable_rows(self) -> np.ndarray:
        """Flat indices of the rows of finished episodes (what HER samples), kept until an episode ends or is dropped."""
        if self._valid_rows is None:
            self._valid_rows = np.flatnonzero(self.ep_length > 0)
        return self._valid_rows

    def has_finished_episode(self) -> bool:
        """Whether HER can sample: some episode has ended (read from the cached sampleable rows, no scan per call)."""
        return len(self._sampleable_rows()) > 0

    def last_transitions(self) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
        """
        The observations and next observations of the transitions added last (one per env), as stored (the next
        observation of an env whose episode ended is its terminal observation).

        :return: ``(observations, next_observations)``, dicts of arrays (n_envs, ...)
        """
        row = (self.pos - 1) % self.buffer_size
        observations = {key: values[row] for key, values in self.observations.items()}
        return observations, {key: values[row] for key, values in self.next_observations.items()}

    def store_intrinsic_rewards(self, values: np.ndarray) -> None:
        """
        Keep a value with each of the transitions added last (one per env), returned by :meth:`sample` in
        ``intrinsic_rewards``; it is forgotten when the row is overwritten.

        :param values: Array (n_envs,)
        """
        self.intrinsic_rewards[(self.pos - 1) % self.buffer_size] = np.asarray(values, dtype=np.float32)

    def forget_intrinsic_rewards(self) -> None:
        """Forget every stored value (they were computed with a V that has changed)."""
        self.intrinsic_rewards.fill(np.nan)

    def truncate_last_trajectory(self) -> None:
        """
        HER's truncation of the open episode of each env (``load_replay_buffer`` calls it), which also copies those
        episodes into the trajectory store when ``store_online_trajectories`` (so no partial episode is lost).
        """
        open_episodes = np.flatnonzero(self._current_ep_start != self.pos)
        super().truncate_last_trajectory()
        self._valid_rows = None
        if self.store_online_trajectories:
            for env_idx in open_episodes:
                self._copy_episode_to_trajectories(int(env_idx))

    def _copy_episode_to_trajectories(self, env_idx: int) -> None:
        last = (self.pos - 1) % self.buffer_size
        length = int(self.ep_length[last, env_idx])
        rows = (self.ep_start[last, env_idx] + np.arange(length)) % self.buffer_size
        observation = np.concatenate(
            [self.observations["observation"][rows, env_idx], self.next_observations["observation"][rows[-1:], env_idx]]
        )
        achieved_goal = np.concatenate(
            [self.observations["achieved_goal"][rows, env_idx], self.next_observations["achieved_goal"][rows[-1:], env_idx]]
        )
        self.trajectories.add_trajectory(
            observation.reshape(length + 1, -1), achieved_goal.reshape(length + 1, -1), online=True
        )

    def _sample_goals(self, batch_indices: np.ndarray, env_indices: np.ndarray) -> np.ndarray:
        goals = self._sample_future_goals(batch_indices, env_indices)
        self._relabelled_goals = goals  # raw (unnormalised) goals of the virtual rows, read by sample()
        return goals

    def _sample_future_goals(self, batch_indices: np.ndarray, env_indices: np.ndarray) -> np.ndarray:
        if self.future_offset_scale is None or self.goal_selection_strategy != GoalSelectionStrategy.FUTURE:
            return super()._sample_goals(batch_indices, env_indices)
        batch_ep_start = self.ep_start[batch_indices, env_indices]
        batch_ep_length = self.ep_length[batch_indices, env_indices]
        current = (batch_indices - batch_ep_start) % self.buffer_size
        offsets = np.floor(np.random.exponential(self.future_offset_scale, size=len(batch_indices))).astype(np.int64)
        offsets[np.random.rand(len(batch_indices)) < self.zero_offset_prob] = 0
        in_episode = np.minimum(current + offsets, batch_ep_length - 1)
        transition_indices = (in_episode + batch_ep_start) % self.buffer_size
        return self.next_observations["achieved_goal"][transition_indices, env_indices]

    def _get_real_samples(
        self, batch_indices: np.ndarray, env_indices: np.ndarray, env: VecNormalize | None = None
    ) -> DictReplayBufferSamples:
        self._sampled_rows.append((batch_indices, env_indices))
        return super()._get_real_samples(batch_indices, env_indices, env)

    def _get_virtual_samples(
        self, batch_indices: np.ndarray, env_indices: np.ndarray, env: VecNormalize | None = None
    ) -> DictReplayBufferSamples:
        self._sampled_rows.append((batch_indices, env_indices))
        return super()._get_virtual_samples(batch_indices, env_indices, env)

    def __getstate__(self) -> dict[str, Any]:
        state = super().__getstate__()
        state.pop("_valid_rows", None)  # a cache, rebuilt after loading
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        super().__setstate__(state)
        self._valid_rows = None
        if "intrinsic_rewards" not in state:  # pickled by 0.1.0: no value stored with any row
            self.intrinsic_rewards = np.full((self.buffer_size, self.n_envs), np.nan, dtype=np.float32)
        if "failed_terminations" not in state:  # pickled before failures were kept: none known
            self.failed_terminations = np.zeros((self.buffer_size, self.n_envs), dtype=bool)

    def sample(self, batch_size: int, env: VecNormalize | None = None) -> GoalReplayBufferSamples:  # type: ignore[override]
        """
        HER's sample (real rows first, then relabelled ones), with the stored goal of every row in ``pursued_goals``
        and, with ``relabel_reward="goal_reached"``, the rewards and terminations of reaching the (relabelled) goal.

        :param batch_size: Number of transitions
        :param env: VecNormalize to normalise the observations with, as in SB3
        :return: The samples
        """
        if self.relabel_reward == "goal_reached" and env is None:
            return self._sample_goal_reached(batch_size)
        return self._sample_through_her(batch_size, env)

    def _sample_through_her(self, batch_size: int, env: VecNormalize | None = None) -> GoalReplayBufferSamples:
        """:meth:`sample` through ``HerReplayBuffer.sample`` (any ``relabel_reward``, with or without VecNormalize)."""
        # HerReplayBuffer.sample draws the rows and hands them to _get_real_samples, then _get_virtual_samples, and
        # concatenates the two parts in that order: the rows recorded here are the rows of the batch, in order.
        self._sampled_rows: list[tuple[np.ndarray, np.ndarray]] = []
        self._relabelled_goals = np.zeros((0, *self.obs_shape["desired_goal"]), dtype=np.float32)
        samples = super().sample(batch_size, env)
        (real_batch, real_env), (virtual_batch, virtual_env) = self._sampled_rows
        batch_indices, env_indices = np.concatenate([real_batch, virtual_batch]), np.concatenate([real_env, virtual_env])
        assert len(batch_indices) == len(samples.actions), "HerReplayBuffer.sample changed the order of its parts"
        stored_goals = self.observations["desired_goal"][batch_indices, env_indices]
        result = GoalReplayBufferSamples(
            *samples,
            pursued_goals=self.to_torch(stored_goals),
            intrinsic_rewards=self.to_torch(self.intrinsic_rewards[batch_indices, env_indices]),
        )
        if self.relabel_reward == "env":
            return result
        # Goal reaching is judged on the raw goals (as HER computes rewards), not on VecNormalize-d ones
        # (in float32, as the sampled tensors are, so that without VecNormalize the test sees the same numbers)
        raw_goals = np.concatenate([stored_goals[: len(real_batch)], self._relabelled_goals]).astype(np.float32)
        return self._with_goal_reached_rewards(result, batch_indices, env_indices, raw_goals)

    def _with_goal_reached_rewards(
        self, samples: GoalReplayBufferSamples, batch_indices: np.ndarray, env_indices: np.ndarray, raw_goals: np.ndarray
    ) -> GoalReplayBufferSamples:
        """
        The samples with 0 / -1 rewards and terminations of reaching ``raw_goals`` (relabel_reward="goal_reached"),
        and the env's failed terminations at transitions that do not reach them.
        """
        raw_next_achieved = self.next_observations["achieved_goal"][batch_indices, env_indices].astype(np.float32)
        infos = list(self.infos[batch_indices, env_indices]) if self.copy_info_dict else None
        reached = self.goal_reached(raw_next_achieved, raw_goals, infos)
        reached_tensor = self.to_torch(reached.astype(np.float32)).reshape(-1, 1)
        failed = self.failed_terminations[batch_indices, env_indices] & ~reached
        failures = self.to_torch(failed.astype(np.float32)).reshape(-1, 1)
        return samples._replace(rewards=reached_tensor - 1.0, dones=reached_tensor, failures=failures)

    def _sample_goal_reached(self, batch_size: int) -> GoalReplayBufferSamples:
        """
        The batch :meth:`sample` returns with ``relabel_reward="goal_reached"`` and no VecNormalize, drawn with the
        same random calls in the same order as through ``HerReplayBuffer.sample`` (so the same batch), but gathered
        once for all rows and without HER's ``compute_reward`` of the relabelled rows, whose rewards are replaced.
        """
        valid_rows = self._sampleable_rows()
        if len(valid_rows) == 0:
            raise RuntimeError(
                "Unable to sample before the end of the first episode: raise learning_starts above the episode length."
            )
        drawn = np.random.choice(valid_rows, size=batch_size, replace=True)
        n_virtual = int(self.her_ratio * batch_size)
        # HER relabels the first n_virtual rows drawn and puts the real ones first
        drawn = np.concatenate([drawn[n_virtual:], drawn[:n_virtual]])
        batch_indices, env_indices = np.unravel_index(drawn, self.ep_length.shape)
        n_real = batch_size - n_virtual
        observations = {key: values[batch_indices, env_indices] for key, values in self.observations.items()}
        next_observations = {key: values[batch_indices, env_indices] for key, values in self.next_observations.items()}
        stored_goals = observations["desired_goal"].copy()
        relabelled_goals = self._sample_goals(batch_indices[n_real:], env_indices[n_real:])
        observations["desired_goal"][n_real:] = relabelled_goals
        next_observations["desired_goal"][n_real:] = relabelled_goals
        samples = GoalReplayBufferSamples(
            observations={key: self.to_torch(values) for key, values in observations.items()},
            actions=self.to_torch(self.actions[batch_indices, env_indices]),
            next_observations={key: self.to_torch(values) for key, values in next_observations.items()},
            dones=th.zeros(0),  # replaced below
            rewards=th.zeros(0),
            pursued_goals=self.to_torch(stored_goals),
            intrinsic_rewards=self.to_torch(self.intrinsic_rewards[batch_indices, env_indices]),
        )
        raw_goals = np.concatenate([stored_goals[:n_real], relabelled_goals]).astype(np.float32)
        return self._with_goal_reached_rewards(samples, batch_indices, env_indices, raw_goals)

    # ----- success test shared by both parts -----
    def goal_reached(
        self, achieved_goal: np.ndarray, desired_goal: np.ndarray, infos: list[dict[str, Any]] | None = None
    ) -> np.ndarray:
        """
        Whether each achieved goal reaches the matching desired goal.

        :param achieved_goal: Array (batch, goal_dim)
        :param desired_goal: Array (batch, goal_dim)
        :param infos: Info dict of each transition, passed to ``compute_reward`` (None: empty dicts)
        :return: Boolean array (batch,)
        """
        if self.goal_threshold is not None:
            return np.linalg.norm(achieved_goal - desired_goal, axis=-1) <= self.goal_threshold
        assert self.env is not None, "The buffer needs its env (compute_reward) to test goal reaching"
        if infos is None:
            infos = [{} for _ in range(len(achieved_goal))]
        env = self.env

        def compute_reward(achieved: np.ndarray, desired: np.ndarray, infos: list) -> Any:
            return env.env_method("compute_reward", achieved, desired, infos, indices=[0])[0]

        return goal_reached_by_reward(compute_reward, achieved_goal, desired_goal, infos)

    # ----- observation-only part -----
    def add_trajectories(self, observations: list[np.ndarray] | Any, achieved_goals: list[np.ndarray] | None = None) -> None:
        """
        Add observation-only trajectories, from an :class:`~sb3_diffsubgoal.datasets.ObservationDataset` or from
        matching lists of ``observation (T + 1, D)`` and ``achieved_goal (T + 1, G)`` arrays.

        :param observations: A dataset, or a list of observation arrays
        :param achieved_goals: The list of achieved-goal arrays (when ``observations`` is a list)
        """
        if achieved_goals is None:
            for episode in observations.iter_episodes():  # type: ignore[union-attr]
                self.trajectories.add_trajectory(episode["observation"], episode["achieved_goal"])
            return
        for observation, achieved_goal in zip(observations, achieved_goals, strict=True):
            self.trajectories.add_trajectory(observation, achieved_goal)

    def sample_value_batch(self, batch_size: int, gamma: float) -> dict[str, np.ndarray]:
        """
        Transitions with goals for the state-goal value function (appendix A.2).

        :param batch_size: Number of transitions
        :param gamma: Discount of the geometric future-goal offsets
        :return: ``state`` and ``next_state`` (``[observation, achieved_goal]``, see ``TrajectoryStore.states``),
            ``goal``, ``reward`` (0 reached, -1 otherwise) and
            ``mask`` (0 reached, 1 otherwise); success is tested on the current state, as in the reference
        """
        store = self.trajectories
        indices = store.sample_transition_indices(batch_size)
        goal_indices = store.sample_value_goals(indices, gamma)
        goals = store.achieved_goals[goal_indices]
        reached = self.goal_reached(store.achieved_goals[indices], goals).astype(np.float32)
        return {
            "state": store.states(indices),
            "next_state": store.states(indices + 1),
            "goal": goals,
            "reward": reached - 1.0,
            "mask": 1.0 - reached,
        }

    def sample_subgoal_batch(self, batch_size: int, subgoal_steps: int) -> dict[str, np.ndarray]:
        """
        Training tuples for the high-level policy (appendix A.2).

        :param batch_size: Number of tuples
        :param subgoal_steps: The subgoal horizon k
        :return: ``state`` (``[observation, achieved_goal]``), ``goal``, ``subgoal`` (goal space target) and
            ``subgoal_state`` (the state whose achieved goal is the target, for the advantage of Eq. 14)
        """
        store = self.trajectories
        indices = store.sample_transition_indices(batch_size)
        goal_indices, subgoal_indices = store.sample_subgoal_targets(indices, subgoal_steps)
        return {
            "state": store.states(indices),
            "goal": store.achieved_goals[goal_indices],
            "subgoal": store.achieved_goals[subgoal_indices],
            "subgoal_state": store.states(subgoal_indices),
        }


__all__ = ["DiffSubgoalHerReplayBuffer"]
