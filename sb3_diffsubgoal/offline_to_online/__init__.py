"""d3rlpy's offline-to-online algorithms on goal envs and observation datasets with actions (optional: d3rlpy)."""

from sb3_diffsubgoal.offline_to_online.learner import ALGORITHMS, FlatGoalEnv, OfflineToOnline, goal_reached_test
from sb3_diffsubgoal.offline_to_online.relabel import RelabelledTransitions, goal_observation_rows, hindsight_segments

__all__ = [
    "ALGORITHMS",
    "FlatGoalEnv",
    "OfflineToOnline",
    "RelabelledTransitions",
    "goal_observation_rows",
    "goal_reached_test",
    "hindsight_segments",
]
