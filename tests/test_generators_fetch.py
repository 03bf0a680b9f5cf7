import numpy as np
import pytest

from sb3_diffsubgoal.common.wrappers import make_goal_env
from sb3_diffsubgoal.datasets import generate_dataset


@pytest.mark.parametrize("env_id, observation_dim", [("FetchReach-v4", 10), ("FetchPickAndPlace-v4", 25)])
def test_fetch_generator_matches_env_and_is_seeded(env_id, observation_dim):
    dataset = generate_dataset(env_id, n_steps=600, seed=3, progress_bar=False)
    assert (dataset.observation_dim, dataset.goal_dim, dataset.n_transitions) == (observation_dim, 3, 600)
    assert np.all(dataset.episode_lengths == 51)  # one env episode of 50 steps each
    assert dataset.actions is None and dataset.metadata["mujoco_version"]
    dataset.check_compatible(make_goal_env(env_id).observation_space)
    again = generate_dataset(env_id, n_steps=600, seed=3, progress_bar=False)
    assert np.array_equal(dataset.observation, again.observation)


def test_reach_wanders_over_the_goal_region():
    dataset = generate_dataset("FetchReach-v4", n_steps=1000, seed=0, progress_bar=False)
    spread = dataset.achieved_goal.max(axis=0) - dataset.achieved_goal.min(axis=0)
    assert np.all(spread > 0.2)  # env goals span +-0.15 m around the start


def test_pick_and_place_lifts_the_cube_in_some_episodes_only():
    dataset = generate_dataset("FetchPickAndPlace-v4", n_steps=1500, seed=0, progress_bar=False, keep_actions=True)
    heights = [episode["achieved_goal"][:, 2] for episode in dataset.iter_episodes()]
    lifted = [height.max() - height[0] > 0.03 for height in heights]
    assert 0.2 < np.mean(lifted) < 0.95  # non-expert: fumbled grasps and failures
    assert dataset.actions.shape == (1500, 4) and np.all(np.abs(dataset.actions) <= 1)
