"""ObservationDataset: flat layout, episodes, validation errors, env compatibility, npz save / load, summary."""

from __future__ import annotations

import json

import gymnasium as gym
import gymnasium_robotics
import numpy as np
import pytest
from helpers import ENV_ID as UMAZE

from sb3_diffsubgoal.datasets import DatasetError, ObservationDataset, dataset_env_kwargs, load_dataset, summarize_dataset

gym.register_envs(gymnasium_robotics)


def make_arrays(episode_lengths=(4, 3), obs_dim=4, goal_dim=2, seed=0):
    rng = np.random.default_rng(seed)
    n_states = sum(episode_lengths)
    observation = rng.normal(size=(n_states, obs_dim)).astype(np.float32)
    return {
        "observation": observation,
        "achieved_goal": observation[:, :goal_dim].copy(),
        "episode_lengths": np.array(episode_lengths),
    }


def test_flat_layout_and_properties():
    dataset = ObservationDataset(**make_arrays(), actions=np.zeros((5, 2)))
    assert (dataset.n_episodes, dataset.n_states, dataset.n_transitions) == (2, 7, 5)
    assert (dataset.observation_dim, dataset.goal_dim) == (4, 2)
    assert dataset.observation.dtype == np.float32 and dataset.achieved_goal.dtype == np.float32
    np.testing.assert_array_equal(dataset.episode_starts, [0, 4])
    second = dataset.episode(1)
    np.testing.assert_array_equal(second["observation"], dataset.observation[4:])
    assert second["actions"].shape == (2, 2)
    assert [len(episode["observation"]) for episode in dataset.iter_episodes()] == [4, 3]
    with pytest.raises(IndexError):
        dataset.episode(2)


def test_from_episodes():
    episodes = [
        {"observation": np.ones((3, 4)), "achieved_goal": np.ones((3, 2)), "actions": np.ones((2, 2))},
        {"observation": np.zeros((5, 4)), "achieved_goal": np.zeros((5, 2)), "actions": np.zeros((4, 2))},
    ]
    dataset = ObservationDataset.from_episodes(episodes, metadata={"env_id": UMAZE})
    np.testing.assert_array_equal(dataset.episode_lengths, [3, 5])
    assert dataset.actions.shape == (6, 2)
    np.testing.assert_array_equal(dataset.episode(1)["observation"], np.zeros((5, 4)))
    assert dataset.metadata == {"env_id": UMAZE}
    no_actions = ObservationDataset.from_episodes([{k: v for k, v in ep.items() if k != "actions"} for ep in episodes])
    assert no_actions.actions is None


def test_nan_observation():
    arrays = make_arrays()
    arrays["observation"][5, 1] = np.nan
    with pytest.raises(DatasetError, match=r"'observation'.*1 non-finite.*1 NaN.*flat index 21.*episode 1"):
        ObservationDataset(**arrays)


def test_inf_achieved_goal_names_file(tmp_path):
    arrays = make_arrays()
    arrays["achieved_goal"][0, 0] = np.inf
    path = tmp_path / "bad.npz"
    np.savez(path, **arrays)
    with pytest.raises(DatasetError, match=r"bad\.npz.*'achieved_goal'.*non-finite.*1 inf.*episode 0"):
        load_dataset(path)


def test_wrong_observation_dim_vs_env(umaze_space):
    dataset = ObservationDataset(**make_arrays(obs_dim=5))
    with pytest.raises(DatasetError, match=r"'observation' has dim 5 in the dataset.*shape \(4,\)"):
        dataset.check_compatible(umaze_space)


def test_wrong_goal_dim_vs_env(tmp_path, umaze_space):
    path = ObservationDataset(**make_arrays(goal_dim=3)).save(tmp_path / "goal3")
    with pytest.raises(DatasetError, match=r"goal3\.npz.*'achieved_goal' has dim 3 in the dataset.*shape \(2,\)"):
        load_dataset(path, env=umaze_space)


def test_check_compatible_accepts_env_and_rejects_non_goal_space(umaze_space):
    dataset = ObservationDataset(**make_arrays())
    env = gym.make(UMAZE)
    dataset.check_compatible(env)
    env.close()
    dataset.check_compatible(umaze_space)
    with pytest.raises(DatasetError, match=r"not a goal Dict space"):
        dataset.check_compatible(gym.spaces.Box(-1, 1, (4,)))
    with pytest.raises(DatasetError, match=r"missing key\(s\) \['desired_goal'\]"):
        dataset.check_compatible(
            gym.spaces.Dict({"observation": umaze_space["observation"], "achieved_goal": umaze_space["achieved_goal"]})
        )


def test_dataset_env_kwargs_per_generator():
    assert dataset_env_kwargs("AntMaze_Medium-v5") == {"include_cfrc_ext_in_observation": False}
    assert dataset_env_kwargs(UMAZE) == {} and dataset_env_kwargs("FetchReach-v4") == {}
    assert dataset_env_kwargs("CartPole-v1") == {}  # no generator, no generated data to match
    assert dataset_env_kwargs("AntMaze_Open-v5") == {"include_cfrc_ext_in_observation": False}  # the generator's version
    assert dataset_env_kwargs("AntMaze_UMaze-v4") == {}  # 27-D already, and gym.make would refuse the argument
    dataset_env_kwargs("AntMaze_Medium-v5")["include_cfrc_ext_in_observation"] = True  # a copy: the registry keeps its own
    assert dataset_env_kwargs("AntMaze_Medium-v5") == {"include_cfrc_ext_in_observation": False}


def test_mismatched_lengths():
    arrays = make_arrays()
    arrays["achieved_goal"] = arrays["achieved_goal"][:-1]
    with pytest.raises(DatasetError, match=r"'observation' has 7 rows but key 'achieved_goal' has 6 rows"):
        ObservationDataset(**arrays)


def test_episode_lengths_not_summing():
    arrays = make_arrays()
    arrays["episode_lengths"] = np.array([4, 4])
    with pytest.raises(DatasetError, match=r"'episode_lengths' sums to 8 states but key 'observation' has 7 rows"):
        ObservationDataset(**arrays)


def test_empty_dataset():
    with pytest.raises(DatasetError, match=r"empty dataset \(0 episodes"):
        ObservationDataset(np.zeros((0, 4)), np.zeros((0, 2)), np.zeros(0, dtype=int))
    with pytest.raises(DatasetError, match=r"empty dataset"):
        ObservationDataset.from_episodes([])


def test_single_state_episode():
    with pytest.raises(DatasetError, match=r"fewer than 2 states.*episode 1 with 1 state"):
        ObservationDataset(**make_arrays(episode_lengths=(3, 1, 3)))


def test_wrong_ndim():
    arrays = make_arrays()
    arrays["observation"] = arrays["observation"].reshape(7, 2, 2)
    with pytest.raises(DatasetError, match=r"'observation' must be 2-D.*\(7, 2, 2\)"):
        ObservationDataset(**arrays)


def test_actions_wrong_row_count():
    with pytest.raises(DatasetError, match=r"'actions' has 7 rows.*5 transitions"):
        ObservationDataset(**make_arrays(), actions=np.zeros((7, 2)))


def test_missing_key_in_npz(tmp_path):
    arrays = make_arrays()
    del arrays["achieved_goal"]
    path = tmp_path / "partial.npz"
    np.savez(path, **arrays)
    with pytest.raises(
        DatasetError, match=r"partial\.npz: missing required key 'achieved_goal' \(found keys: \['episode_lengths'"
    ):
        load_dataset(path)


def test_text_file_is_not_a_dataset(tmp_path):
    path = tmp_path / "x.npz"
    path.write_text("hello, I am not an archive\n")
    with pytest.raises(DatasetError, match=r"x\.npz is not a dataset file"):
        load_dataset(path)


def test_unrelated_npz_is_not_a_dataset(tmp_path):
    path = tmp_path / "other.npz"
    np.savez(path, weights=np.zeros(3), bias=np.ones(1))
    with pytest.raises(DatasetError, match=r"other\.npz is not a dataset file.*found keys: \['bias', 'weights'\]"):
        load_dataset(path)


def test_npy_file_is_not_a_dataset(tmp_path):
    path = tmp_path / "single.npy"
    np.save(path, np.zeros((3, 4)))
    with pytest.raises(DatasetError, match=r"single\.npy is not a dataset file"):
        load_dataset(path)


def test_missing_file(tmp_path):
    path = tmp_path / "does_not_exist.npz"
    with pytest.raises(FileNotFoundError, match=r"does_not_exist\.npz"):
        load_dataset(path)


@pytest.mark.parametrize("with_actions", [False, True])
def test_save_load_round_trip(tmp_path, with_actions):
    metadata = {"env_id": UMAZE, "seed": np.int64(3), "noise": 0.5, "nested": {"a": [1, 2]}}
    actions = np.arange(10, dtype=np.float32).reshape(5, 2) if with_actions else None
    dataset = ObservationDataset(**make_arrays(), actions=actions, metadata=metadata)
    path = dataset.save(tmp_path / "round")
    assert path.endswith("round.npz")
    loaded = load_dataset(tmp_path / "round")  # numpy-style: the .npz suffix is optional
    for key in ("observation", "achieved_goal", "episode_lengths"):
        np.testing.assert_array_equal(getattr(loaded, key), getattr(dataset, key))
    assert loaded.metadata == {"env_id": UMAZE, "seed": 3, "noise": 0.5, "nested": {"a": [1, 2]}}
    assert loaded.source == path
    if with_actions:
        np.testing.assert_array_equal(loaded.actions, actions)
    else:
        assert loaded.actions is None
    with np.load(path) as raw:
        assert raw["metadata"].ndim == 0 and json.loads(str(raw["metadata"]))["env_id"] == UMAZE


def test_summarize(umaze_dataset):
    summary = summarize_dataset(umaze_dataset)
    for text in (
        "episodes:        6",
        "states:          3006",
        "transitions:     3000",
        "observation dim: 4",
        "goal dim:        2",
    ):
        assert text in summary
    assert "min 501, mean 501.0, max 501" in summary
    assert "NaN values:      0" in summary and "observation-only" in summary and UMAZE in summary


def test_transition_rows_and_action_starts_line_states_up_with_actions():
    """Transition t of the flat arrays pairs state row ``transition_state_rows[t]`` with action row t."""
    lengths = np.array([3, 2, 4])
    observation = np.arange(9, dtype=np.float32)[:, None]
    actions = np.array([[0.0], [1.0], [3.0], [5.0], [6.0], [7.0]], dtype=np.float32)  # each = its state's observation
    dataset = ObservationDataset(observation, observation.copy(), lengths, actions=actions)
    np.testing.assert_array_equal(dataset.transition_state_rows, [0, 1, 3, 5, 6, 7])
    np.testing.assert_array_equal(dataset.action_starts, [0, 2, 3])
    np.testing.assert_array_equal(dataset.observation[dataset.transition_state_rows], dataset.actions)
    for index in range(dataset.n_episodes):
        start = dataset.action_starts[index]
        np.testing.assert_array_equal(dataset.episode(index)["actions"], actions[start : start + lengths[index] - 1])
