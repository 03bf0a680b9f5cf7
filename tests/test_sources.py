"""Dataset sources: cheap checks when a model is built, one load at learn, each ``generated:`` spec parsed once."""

from __future__ import annotations

import copy
import dataclasses
import json
import os
import pickle
from pathlib import Path

import numpy as np
import pytest
from helpers import ENV_ID, MICRO, make_env

from sb3_diffsubgoal import DiffSubgoal
from sb3_diffsubgoal.datasets import (
    DatasetError,
    ObservationDataset,
    cached_dataset_path,
    check_dataset_source,
    load_dataset,
    load_dataset_source,
    sources,
)
from sb3_diffsubgoal.datasets.cache import CACHE_ENV_VAR
from sb3_diffsubgoal.datasets.sources import GeneratedSource

SPEC = f"generated:{ENV_ID}?n_steps=200&seed=1"


@pytest.fixture()
def space():
    env = make_env()
    yield env.observation_space
    env.close()


def count_calls(monkeypatch, module, name: str) -> list:
    """Replace ``module.name`` by a wrapper recording its calls; return the list of recorded arguments."""
    calls = []
    original = getattr(module, name)

    def wrapper(*args, **kwargs):
        calls.append(args)
        return original(*args, **kwargs)

    monkeypatch.setattr(module, name, wrapper)
    return calls


def test_generated_spec_is_parsed_and_checked_once_from_construction_to_learn(tmp_path, monkeypatch):
    monkeypatch.setenv(CACHE_ENV_VAR, str(tmp_path))
    parsed = count_calls(monkeypatch, sources, "_parse_source")
    validated = count_calls(monkeypatch, sources, "check_generation_parameters")
    generator_lookups = count_calls(monkeypatch, sources, "find_generator")
    model = DiffSubgoal("MultiInputPolicy", make_env(), offline_dataset=SPEC, **{**MICRO, "pretrain_steps": 5})
    model.learn(0)
    assert model._pretrained and model.replay_buffer.trajectories.n_trajectories > 0
    assert (len(parsed), len(validated), len(generator_lookups)) == (1, 1, 1)
    assert model.offline_dataset == SPEC and os.path.isfile(tmp_path / "datasets" / f"{ENV_ID}_200_seed1.npz")


def test_first_generation_returns_the_dataset_without_reading_the_file_back(tmp_path, monkeypatch, space):
    def no_read(source, **kwargs):
        raise AssertionError(f"load_dataset({source!r}) called")

    source = check_dataset_source(SPEC, space)
    monkeypatch.setattr(sources, "load_dataset", no_read)
    generated = load_dataset_source(source, space, cache_dir=tmp_path)
    path = str(tmp_path / "datasets" / f"{ENV_ID}_200_seed1.npz")
    assert generated.source == path and os.listdir(tmp_path / "datasets") == [os.path.basename(path)]
    # The cached file holds the same data; a later load reads it instead of generating again
    monkeypatch.undo()
    reads = count_calls(monkeypatch, sources, "load_dataset")
    again = load_dataset_source(source, space, cache_dir=tmp_path)
    assert reads == [(path,)]
    for key in ("observation", "achieved_goal", "episode_lengths"):
        np.testing.assert_array_equal(getattr(again, key), getattr(generated, key))
        np.testing.assert_array_equal(getattr(load_dataset(path), key), getattr(generated, key))


@pytest.mark.parametrize(
    ("source", "error", "message"),
    [
        (f"generated:{ENV_ID}?n_steps=0", ValueError, "n_steps must be >= 1, got 0"),
        (f"generated:{ENV_ID}?n_steps=5&seed=-1", ValueError, "seed must be >= 0, got -1"),
        ("generated:Point/Maze?n_steps=5", ValueError, "without path separators"),
        ("generated:CartPole-v1?n_steps=5", ValueError, "no dataset generator for env id 'CartPole-v1'"),
        ("missing/dataset.npz", FileNotFoundError, "no such file or directory, and no local Minari dataset"),
    ],
)
def test_bad_sources_fail_at_construction(tmp_path, monkeypatch, source, error, message):
    monkeypatch.setenv(CACHE_ENV_VAR, str(tmp_path))
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    with pytest.raises(error, match=message):
        DiffSubgoal("MultiInputPolicy", make_env(), offline_dataset=source, **MICRO)
    assert not os.path.exists(tmp_path / "datasets")  # nothing generated


def test_check_normalises_and_load_returns_in_memory_datasets(tmp_path, space):
    rng = np.random.default_rng(0)
    dataset = ObservationDataset(rng.normal(size=(20, 4)), rng.normal(size=(20, 2)), np.array([10, 10]))
    assert check_dataset_source(dataset, space) is dataset and load_dataset_source(dataset, space) is dataset
    path = dataset.save(tmp_path / "data.npz")
    assert check_dataset_source(Path(path), space) == path
    wrong = ObservationDataset(rng.normal(size=(20, 3)), rng.normal(size=(20, 2)), np.array([10, 10]))
    with pytest.raises(DatasetError, match="key 'observation' has dim 3"):
        check_dataset_source(wrong, space)


def test_generated_source_behaves_as_its_string():
    source = GeneratedSource(SPEC, ENV_ID, 200, 1)
    for copied in (pickle.loads(pickle.dumps(source)), copy.deepcopy(source), pickle.loads(pickle.dumps(source, 0))):
        assert copied == SPEC and (copied.env_id, copied.n_steps, copied.seed) == (ENV_ID, 200, 1)
    assert json.loads(json.dumps(source)) == SPEC and type(str(source)) is str


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        (dict(env_id=ENV_ID, n_steps=0), "n_steps must be >= 1, got 0"),
        (dict(env_id=ENV_ID, n_steps=2.5), "n_steps must be an integer >= 1, got 2.5"),
        (dict(env_id=ENV_ID, n_steps=True), "n_steps must be an integer >= 1, got True"),
        (dict(env_id=ENV_ID, n_steps=5, seed=-2), "seed must be >= 0, got -2"),
        (dict(env_id="../x", n_steps=5), "env_id must be a non-empty env id without path separators"),
        (dict(env_id="", n_steps=5), "env_id must be a non-empty env id"),
    ],
)
def test_cached_dataset_path_checks_its_parameters(tmp_path, kwargs, message):
    with pytest.raises(ValueError, match=message):
        cached_dataset_path(**kwargs, cache_dir=tmp_path)


def test_first_generation_of_a_cached_dataset_is_announced(tmp_path, capsys):
    """The zoo's cached datasets take minutes to make for the large envs: the first generation says what it makes."""
    from sb3_diffsubgoal.datasets.cache import cached_dataset_path

    path = cached_dataset_path("PointMaze_UMaze-v3", 300, seed=0, cache_dir=tmp_path)
    assert f"Generating the PointMaze_UMaze-v3 dataset (300 steps, seed 0) into {path}" in capsys.readouterr().err
    cached_dataset_path("PointMaze_UMaze-v3", 300, seed=0, cache_dir=tmp_path)
    assert "Generating" not in capsys.readouterr().err  # read from the cache, silently


def test_a_new_generator_version_does_not_read_the_old_versions_cache(tmp_path, monkeypatch):
    """A generator that makes other data for the same arguments bumps its version: its cached files get a new name."""
    from sb3_diffsubgoal.datasets import generate
    from sb3_diffsubgoal.datasets.cache import cache_file, cached_dataset_path

    assert cache_file("PointMaze_UMaze-v3", 300, 0, tmp_path).endswith("datasets/PointMaze_UMaze-v3_300_seed0.npz")
    assert cache_file("AntMaze_UMaze-v5", 300, 0, tmp_path).endswith("datasets/AntMaze_UMaze-v5_300_seed0_v2.npz")
    old = cached_dataset_path("PointMaze_UMaze-v3", 300, seed=0, cache_dir=tmp_path)
    spec = generate.find_generator("PointMaze_UMaze-v3")
    monkeypatch.setattr(generate, "_GENERATORS", [dataclasses.replace(spec, version=2), *generate._GENERATORS])
    new = cached_dataset_path("PointMaze_UMaze-v3", 300, seed=0, cache_dir=tmp_path)
    assert new != old and new.endswith("_seed0_v2.npz") and os.path.exists(old) and os.path.exists(new)


def test_generated_antmaze_data_and_a_default_made_env_are_refused_before_generation(tmp_path, monkeypatch):
    """AntMaze's generator records 27-D observations; gym.make's AntMaze has 105: said when the model is built."""
    import gymnasium as gym

    from sb3_diffsubgoal.common.wrappers import make_goal_env
    from sb3_diffsubgoal.envs import register_robotics_envs

    monkeypatch.setenv(CACHE_ENV_VAR, str(tmp_path))
    register_robotics_envs()
    source = "generated:AntMaze_UMaze-v5?n_steps=300&seed=0"
    default_env = gym.make("AntMaze_UMaze-v5")
    expected = r"'observation' has shape \(27,\).*include_cfrc_ext_in_observation=False.*\(105,\)"
    with pytest.raises(DatasetError, match=expected):
        check_dataset_source(source, default_env.observation_space, "AntMaze_UMaze-v5")
    assert not os.path.exists(tmp_path / "datasets")  # refused before anything was generated
    matching = make_goal_env("AntMaze_UMaze-v5")
    assert check_dataset_source(source, matching.observation_space, "AntMaze_UMaze-v5") == source
    default_env.close()
    matching.close()


def test_a_goals_conversion_gives_the_data_a_wrapped_envs_goals_and_a_mismatch_is_refused_before_generation(
    tmp_path, monkeypatch
):
    """``&goals=gripper_in_goal``: the cache keeps the generator's goals, the loaded data get GripperInGoal's (the
    YAML route to the wrapper, rl-zoo3's ``env_wrapper``); the source's and the env's goals disagreeing is said when
    the model is built, before anything is generated; the parsed source keeps its conversion through pickling."""
    from sb3_diffsubgoal.common.wrappers import make_goal_env
    from sb3_diffsubgoal.envs.gripper_goal import GripperInGoal

    monkeypatch.setenv(CACHE_ENV_VAR, str(tmp_path))
    plain_source = "generated:FetchPickAndPlace-v4?n_steps=120&seed=2"
    source = plain_source + "&goals=gripper_in_goal"
    assert sources.source_goal_conversion(source) == "gripper_in_goal" and sources.source_goal_conversion(plain_source) is None
    assert sources.parse_dataset_source(source) == ("FetchPickAndPlace-v4", 120, 2)
    for bad, message in (
        (plain_source + "&goals=joints", "unknown goals='joints'"),
        (source + "&goals=gripper_in_goal", "twice"),
    ):
        with pytest.raises(ValueError, match=message):
            sources.source_goal_conversion(bad)
    wrapped, plain = GripperInGoal(make_goal_env("FetchPickAndPlace-v4")), make_goal_env("FetchPickAndPlace-v4")
    for env, wrong in ((wrapped, plain_source), (plain, source)):
        with pytest.raises(DatasetError, match=r"'achieved_goal' has shape \((3|6),\).*'&goals=gripper_in_goal'"):
            check_dataset_source(wrong, env.observation_space, "FetchPickAndPlace-v4")
    assert not os.path.exists(tmp_path / "datasets")  # refused before anything was generated

    checked = check_dataset_source(source, wrapped.observation_space, "FetchPickAndPlace-v4")
    assert pickle.loads(pickle.dumps(checked)).goals == "gripper_in_goal"
    for _ in range(2):  # generated, then read from the cache
        data = load_dataset_source(checked, wrapped.observation_space, env_id="FetchPickAndPlace-v4")
        assert data.goal_dim == 6 and np.array_equal(data.achieved_goal[:, :3], data.observation[:, :3])
    cached = load_dataset(cached_dataset_path("FetchPickAndPlace-v4", 120, seed=2))
    assert cached.goal_dim == 3 and np.array_equal(cached.achieved_goal, data.achieved_goal[:, 3:])
