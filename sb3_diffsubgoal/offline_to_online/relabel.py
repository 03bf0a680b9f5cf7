"""
Action- and reward-labelled goal-reaching data for offline RL libraries: hindsight segments of the trajectories of an
:class:`~sb3_diffsubgoal.datasets.ObservationDataset` with actions, each with a goal reached at its end, as rows of
``[observation, achieved_goal, desired_goal]``, reward -1 per step and 0 with termination on reaching the goal (the
convention of the package's HER buffers).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from sb3_diffsubgoal.datasets.format import DatasetError, ObservationDataset

GoalReachedTest = Callable[[np.ndarray, np.ndarray], np.ndarray]


@dataclass
class RelabelledTransitions:
    """
    Hindsight-relabelled transitions in episode order (the arrays an ``MDPDataset`` is made of).

    :param observations: (N, observation_dim + 2 * goal_dim) rows ``[observation, achieved_goal, desired_goal]``
    :param actions: (N, action_dim) actions, as recorded
    :param rewards: (N,) 0 where the next state reaches the goal, -1 otherwise
    :param terminals: (N,) 1 on the last row of each segment, where the goal is first reached
    """

    observations: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    terminals: np.ndarray


def goal_observation_rows(observation: np.ndarray, achieved_goal: np.ndarray, desired_goal: np.ndarray) -> np.ndarray:
    """
    The flat observation the offline-to-online learners see: ``[observation, achieved_goal, desired_goal]``.

    :param observation: (..., observation_dim)
    :param achieved_goal: (..., goal_dim)
    :param desired_goal: (..., goal_dim)
    :return: (..., observation_dim + 2 * goal_dim) float32
    """
    return np.concatenate([observation, achieved_goal, desired_goal], axis=-1).astype(np.float32)


def hindsight_segments(
    dataset: ObservationDataset, goal_reached: GoalReachedTest, n_transitions: int | None = None, seed: int = 0
) -> RelabelledTransitions:
    """
    Cut hindsight segments out of a dataset's trajectories until there are ``n_transitions`` rows: a trajectory is
    drawn with probability proportional to its transitions, a start state uniformly, and a goal state uniformly after
    it in the same trajectory; the segment runs from the start to the first state that reaches that goal's achieved
    goal (at the latest the goal state itself), all its rows carrying that goal.

    :param dataset: Trajectories with actions
    :param goal_reached: ``goal_reached(achieved (B, G), desired (B, G)) -> (B,) bool``, the env's success test
    :param n_transitions: Rows to make (default: the dataset's number of transitions); the last segment may add a few
    :param seed: Seed of the draws
    :return: The relabelled transitions
    """
    if dataset.actions is None:
        raise DatasetError(
            f"{dataset.source}: offline-to-online learners need the actions of the data and this dataset has none "
            "(generate it with keep_actions=True)"
        )
    rng = np.random.default_rng(seed)
    target = dataset.n_transitions if n_transitions is None else n_transitions
    starts, action_starts, lengths = dataset.episode_starts, dataset.action_starts, dataset.episode_lengths - 1
    usable = np.flatnonzero(lengths > 0)
    weights = lengths[usable] / lengths[usable].sum()
    parts: dict[str, list[np.ndarray]] = {"observations": [], "actions": [], "rewards": [], "terminals": []}
    made = 0
    while made < target:
        episode = usable[rng.choice(len(usable), p=weights)]
        t0 = int(rng.integers(lengths[episode]))
        goal_t = int(rng.integers(t0 + 1, lengths[episode] + 1))
        rows = starts[episode] + np.arange(t0, goal_t + 1)  # states t0..goal_t
        goal = dataset.achieved_goal[rows[-1]]
        reached = goal_reached(dataset.achieved_goal[rows[1:]], np.broadcast_to(goal, (len(rows) - 1, len(goal))))
        end = int(np.argmax(reached))  # first transition whose next state reaches the goal
        if not reached[end]:
            raise ValueError(f"the goal test does not count a state as reaching its own achieved goal ({goal.tolist()})")
        states = rows[: end + 1]
        parts["observations"].append(
            goal_observation_rows(
                dataset.observation[states], dataset.achieved_goal[states], np.broadcast_to(goal, (len(states), len(goal)))
            )
        )
        parts["actions"].append(dataset.actions[action_starts[episode] + np.arange(t0, t0 + end + 1)])
        parts["rewards"].append(np.where(np.arange(end + 1) == end, 0.0, -1.0).astype(np.float32))
        parts["terminals"].append(np.where(np.arange(end + 1) == end, 1.0, 0.0).astype(np.float32))
        made += end + 1
    return RelabelledTransitions(**{key: np.concatenate(values) for key, values in parts.items()})
