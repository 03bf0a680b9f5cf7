"""
ExPLORe's replay buffer: the online HER buffer plus prior transitions (s, a, s') from a dataset with actions, each
batch half online and half prior, the prior half labelled with the reward of a hindsight goal plus an optimistic
RND bonus.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.vec_env import VecNormalize

from sb3_diffsubgoal.common.buffers import DiffSubgoalHerReplayBuffer, GoalReplayBufferSamples
from sb3_diffsubgoal.common.rnd import RND
from sb3_diffsubgoal.common.utils import high_level_state
from sb3_diffsubgoal.datasets.format import DatasetError, ObservationDataset


def rnd_input(observations: dict[str, Any], actions: Any) -> Any:
    """
    What ExPLORe's RND sees: ``[observation, achieved_goal, action]`` per row (the state and the action, not the goal).

    :param observations: Batched goal observations (numpy arrays or torch tensors)
    :param actions: Batched actions, in the buffer's (scaled) units
    :return: (B, observation_dim + goal_dim + action_dim), of the inputs' kind
    """
    states = high_level_state(observations)
    if isinstance(actions, th.Tensor):
        return th.cat([states, actions.flatten(1).float()], dim=1)
    return np.concatenate([states, np.asarray(actions).reshape(len(actions), -1)], axis=1).astype(np.float32)


class PriorTransitions:
    """
    The transitions of a dataset with actions, drawn uniformly with a hindsight goal: the achieved goal of a state
    after the transition's in its own trajectory (the next state included), as HER's "future" strategy.

    Actions are kept in the buffer's units: rescaled from the env's action bounds to [-1, 1], as SB3 stores the
    actions of a squashed policy. Actions outside the bounds are an error, not clipped.

    :param dataset: The prior data; it must have ``actions``
    :param action_space: The env's action space (``Box``)
    """

    def __init__(self, dataset: ObservationDataset, action_space: spaces.Box) -> None:
        if dataset.actions is None:
            raise DatasetError(
                f"{dataset.source}: ExPLORe needs the actions of its prior data and this dataset has none "
                "(generate it with keep_actions=True)"
            )
        if dataset.actions.shape[1:] != action_space.shape:
            raise DatasetError(
                f"{dataset.source}: actions have shape {dataset.actions.shape[1:]} per transition but the env's action "
                f"space has shape {action_space.shape}"
            )
        low, high = action_space.low.astype(np.float64), action_space.high.astype(np.float64)
        outside = np.any((dataset.actions < low) | (dataset.actions > high), axis=1)
        if outside.any():
            row = int(np.argmax(outside))
            raise DatasetError(
                f"{dataset.source}: action row {row} ({dataset.actions[row].tolist()}) is outside the env's action bounds "
                f"[{low.tolist()}, {high.tolist()}]; {int(outside.sum())} of {len(outside)} rows are"
            )
        self.observation = dataset.observation
        self.achieved_goal = dataset.achieved_goal
        self.actions = (2.0 * (dataset.actions - low) / (high - low) - 1.0).astype(np.float32)
        lengths = dataset.episode_lengths
        self.state_rows = dataset.transition_state_rows  # aligned with the action rows
        self.last_rows = np.repeat(dataset.episode_starts + lengths - 1, lengths - 1)
        self.source = dataset.source

    def __len__(self) -> int:
        return len(self.state_rows)

    def sample(self, batch_size: int) -> tuple[dict[str, np.ndarray], np.ndarray, dict[str, np.ndarray]]:
        """
        Draw transitions and their hindsight goals (with ``np.random``, as SB3's buffers do).

        :param batch_size: Number of transitions
        :return: Observations (with the goal as ``desired_goal``), actions (in [-1, 1]) and next observations
        """
        transitions = np.random.randint(len(self.state_rows), size=batch_size)
        rows, last = self.state_rows[transitions], self.last_rows[transitions]
        goal_rows = rows + 1 + (np.random.random(batch_size) * (last - rows)).astype(np.int64)  # in [t + 1, T]
        goals = self.achieved_goal[goal_rows]
        observations = {
            "observation": self.observation[rows],
            "achieved_goal": self.achieved_goal[rows],
            "desired_goal": goals,
        }
        next_observations = {
            "observation": self.observation[rows + 1],
            "achieved_goal": self.achieved_goal[rows + 1],
            "desired_goal": goals,
        }
        return observations, self.actions[transitions], next_observations


class ExPLOReReplayBuffer(DiffSubgoalHerReplayBuffer):
    """
    :class:`DiffSubgoalHerReplayBuffer` (HER, with the reward 0 and termination on reaching a goal, -1 otherwise) whose
    batches are completed by prior transitions once :meth:`set_prior` is called: a share ``prior_ratio`` of each batch
    comes from the prior data, relabelled with hindsight goals, with the optimistic reward
    ``goal-reached reward + rnd_coef * RND bonus(s, a)`` (Li et al., 2023); the online part is HER's. The prior rows
    come last.

    :param args: ``DiffSubgoalHerReplayBuffer``'s arguments
    :param prior_ratio: Share of each batch from the prior data
    :param rnd_coef: Weight of the RND bonus in the prior rows' rewards
    :param kwargs: ``DiffSubgoalHerReplayBuffer``'s keyword arguments (``relabel_reward`` defaults to "goal_reached")
    """

    def __init__(self, *args: Any, prior_ratio: float = 0.5, rnd_coef: float = 0.1, **kwargs: Any) -> None:
        if not 0.0 <= prior_ratio < 1.0:
            raise ValueError(f"prior_ratio must be in [0, 1), got {prior_ratio}")
        if rnd_coef < 0:
            raise ValueError(f"rnd_coef must be >= 0, got {rnd_coef}")
        super().__init__(*args, **{"relabel_reward": "goal_reached", **kwargs})
        if self.relabel_reward != "goal_reached":
            raise ValueError("ExPLOReReplayBuffer labels prior rows with goal-reached rewards: relabel_reward='goal_reached'")
        self.prior_ratio = prior_ratio
        self.rnd_coef = rnd_coef
        self.prior: PriorTransitions | None = None
        self.rnd: RND | None = None

    def set_prior(self, prior: PriorTransitions, rnd: RND) -> None:
        """
        Attach the prior transitions and the RND module that scores them.

        :param prior: The prior transitions
        :param rnd: RND over :func:`rnd_input` (trained on online transitions by the algorithm)
        """
        self.prior, self.rnd = prior, rnd

    def __getstate__(self) -> dict[str, Any]:
        state = super().__getstate__()
        # the RND module is saved with the model and the prior data are the user's: the algorithm attaches both again
        state["rnd"] = state["prior"] = None
        return state

    def sample(self, batch_size: int, env: VecNormalize | None = None) -> GoalReplayBufferSamples:  # type: ignore[override]
        """
        ``batch_size - round(prior_ratio * batch_size)`` online rows (HER), then the prior rows.

        :param batch_size: Number of transitions
        :param env: VecNormalize to normalise the observations with, as in SB3
        :return: The samples
        """
        if self.prior is None or self.rnd is None:
            raise RuntimeError("ExPLOReReplayBuffer has no prior data: call set_prior(prior, rnd) before sampling")
        n_prior = round(self.prior_ratio * batch_size)
        online = super().sample(batch_size - n_prior, env)
        raw_observations, actions, raw_next_observations = self.prior.sample(n_prior)
        reached = self.goal_reached(raw_next_observations["achieved_goal"], raw_next_observations["desired_goal"])
        observations = self._normalize_obs(raw_observations, env)  # type: ignore[arg-type]
        next_observations = self._normalize_obs(raw_next_observations, env)  # type: ignore[arg-type]
        prior_observations = {key: self.to_torch(value) for key, value in observations.items()}  # type: ignore[union-attr]
        prior_actions = self.to_torch(actions)
        bonus = self.rnd.bonus(rnd_input(prior_observations, prior_actions).to(self.rnd.device)).to(self.device)
        dones = self.to_torch(reached.astype(np.float32)).reshape(-1, 1)
        rewards = dones - 1.0 + self.rnd_coef * bonus.reshape(-1, 1)

        def both(online_part: th.Tensor, prior_part: th.Tensor) -> th.Tensor:
            return th.cat([online_part, prior_part.to(online_part.dtype)])

        return GoalReplayBufferSamples(
            observations={key: both(value, prior_observations[key]) for key, value in online.observations.items()},
            actions=both(online.actions, prior_actions),
            next_observations={
                key: both(value, self.to_torch(next_observations[key]))  # type: ignore[index]
                for key, value in online.next_observations.items()
            },
            dones=both(online.dones, dones),
            rewards=both(online.rewards, rewards),
            pursued_goals=None  # the prior rows' goal is their hindsight goal, raw (not normalised)
            if online.pursued_goals is None
            else both(online.pursued_goals, self.to_torch(raw_observations["desired_goal"])),
            intrinsic_rewards=None
            if online.intrinsic_rewards is None
            else both(online.intrinsic_rewards, th.full((n_prior,), float("nan"), device=self.device)),
        )
