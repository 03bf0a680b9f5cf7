"""
``normalize_low_level``: the low-level SAC's inputs normalised per key with the offline dataset's statistics, fitted
once, in every network that reads observations (actor, critics, their targets, guidance critic), kept by save/load.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch as th
from helpers import make_env, make_model
from stable_baselines3.common.torch_layers import CombinedExtractor

from sb3_diffsubgoal import DiffSubgoal
from sb3_diffsubgoal.diffsubgoal.policies import NormalizedCombinedExtractor


def extractors(model: DiffSubgoal) -> dict[str, NormalizedCombinedExtractor]:
    """The features extractor of each low-level network, by network."""
    policy = model.policy
    networks = {"actor": policy.actor, "critic": policy.critic, "critic_target": policy.critic_target}
    networks["guidance_critic"] = policy.guidance_critic
    return {name: network.features_extractor for name, network in networks.items()}


@pytest.fixture(scope="module")
def normalized(dataset):
    """A model with ``normalize_low_level=True`` after its offline phase (``learn(0)``)."""
    model = make_model(make_env(), offline_dataset=dataset, normalize_low_level=True)
    model.learn(0)
    return model


def test_every_low_level_network_reads_the_dataset_statistics(normalized, dataset):
    observation_mean, goal_mean = dataset.observation.mean(axis=0), dataset.achieved_goal.mean(axis=0)
    goal_std = dataset.achieved_goal.std(axis=0)
    for name, extractor in extractors(normalized).items():
        assert isinstance(extractor, NormalizedCombinedExtractor), name
        normalizers = extractor.normalizers
        np.testing.assert_allclose(normalizers["observation"].mean.numpy(), observation_mean, rtol=1e-5, err_msg=name)
        for key in ("achieved_goal", "desired_goal"):  # a subgoal and the state it names normalise alike
            np.testing.assert_allclose(normalizers[key].mean.numpy(), goal_mean, rtol=1e-5, err_msg=f"{name} {key}")
            np.testing.assert_allclose(normalizers[key].std.numpy(), goal_std, rtol=1e-5, err_msg=f"{name} {key}")
    assert normalized._low_level_normalized


def test_the_extractor_feeds_normalised_inputs_to_combined_extractor(normalized, env):
    extractor = extractors(normalized)["actor"]
    observation, _ = env.reset(seed=0)
    tensors = {key: th.as_tensor(value, dtype=th.float32)[None] for key, value in observation.items()}
    normalizers = extractor.normalizers
    by_hand = {key: (value - normalizers[key].mean) / normalizers[key].std for key, value in tensors.items()}
    expected = CombinedExtractor.forward(extractor, by_hand)  # the parent's forward on inputs normalised by hand
    th.testing.assert_close(extractor(tensors), expected)
    assert not th.allclose(extractor(tensors), CombinedExtractor.forward(extractor, tensors))  # the statistics act


def test_the_statistics_are_fitted_once_and_saved(normalized, tmp_path):
    before = {key: value.clone() for key, value in normalized.policy.state_dict().items() if "normalizers" in key}
    assert before
    path = tmp_path / "model.zip"
    normalized.save(path)
    loaded = DiffSubgoal.load(path, env=make_env())
    loaded.learn(60)  # continues online; the dataset is not refitted
    after = {key: value for key, value in loaded.policy.state_dict().items() if "normalizers" in key}
    assert before.keys() == after.keys()
    for key, value in before.items():
        th.testing.assert_close(after[key], value, msg=key)
    assert isinstance(loaded.actor.features_extractor, NormalizedCombinedExtractor)


def test_the_default_keeps_sb3s_combined_extractor(dataset):
    model = make_model(make_env(), offline_dataset=dataset)
    assert type(model.actor.features_extractor) is CombinedExtractor and not model.normalize_low_level


def test_normalize_low_level_needs_a_dataset_and_its_extractor(dataset):
    with pytest.raises(ValueError, match="normalize_low_level=True needs an offline_dataset"):
        make_model(make_env(), normalize_low_level=True)
    with pytest.raises(ValueError, match=r"features_extractor_class.*CombinedExtractor"):
        make_model(
            make_env(),
            offline_dataset=dataset,
            normalize_low_level=True,
            policy_kwargs=dict(net_arch=[16], features_extractor_class=CombinedExtractor),
        )


def test_fit_names_a_missing_key_and_a_wrong_width(normalized):
    extractor = extractors(normalized)["actor"]
    width = extractor.input_dims["observation"]
    with pytest.raises(ValueError, match="no data for key 'achieved_goal'"):
        extractor.fit({"observation": np.zeros((3, width))})
    with pytest.raises(ValueError, match="'observation' data have 2 dims, the observation space 4"):
        extractor.fit({"observation": np.zeros((3, 2)), "achieved_goal": np.zeros((3, 2)), "desired_goal": np.zeros((3, 2))})
