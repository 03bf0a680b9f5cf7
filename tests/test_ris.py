"""
RIS: the KL to the subgoal prior, the subgoal weights and costs (which part of a subgoal is a state and which a goal),
the prior's inputs, the critic target without entropy, a short run on PointMaze, save/load of every network and
optimizer, and clear errors.
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
import torch as th
from helpers import make_env

from sb3_diffsubgoal import RIS
from sb3_diffsubgoal.common.buffers import DiffSubgoalHerReplayBuffer
from sb3_diffsubgoal.common.utils import high_level_state
from sb3_diffsubgoal.ris.ris import distance_from_value, kl_to_prior, subgoal_weights

TINY_RIS = dict(
    buffer_size=5000,
    learning_starts=60,
    batch_size=32,
    policy_kwargs=dict(net_arch=[16], subgoal_net_arch=[16]),
    seed=0,
    device="cpu",
)


def normal_log_density(x: np.ndarray, mean: np.ndarray, log_std: np.ndarray) -> np.ndarray:
    std = np.exp(log_std)
    return np.sum(-0.5 * ((x - mean) / std) ** 2 - log_std - 0.5 * np.log(2 * np.pi), axis=-1)


def test_kl_to_prior_is_the_log_ratio_to_the_mixture():
    rng = np.random.default_rng(0)
    u, mean, log_std = rng.normal(size=(3, 5, 2))
    prior_means, prior_log_stds = rng.normal(size=(4, 5, 2)), rng.normal(scale=0.3, size=(4, 5, 2))
    kl = kl_to_prior(*(th.tensor(x) for x in (u, mean, log_std, prior_means, prior_log_stds)), epsilon=1e-16).numpy()
    mixture = np.mean(np.exp(normal_log_density(u, prior_means, prior_log_stds)), axis=0) + 1e-16
    np.testing.assert_allclose(kl, normal_log_density(u, mean, log_std) - np.log(mixture), rtol=1e-6)
    # a prior made of the policy itself: no divergence
    same = kl_to_prior(*(th.tensor(x) for x in (u, mean, log_std)), th.tensor(mean).expand(3, 5, 2),
                       th.tensor(log_std).expand(3, 5, 2), epsilon=1e-16)  # fmt: skip
    np.testing.assert_allclose(same.numpy(), 0.0, atol=1e-6)
    # a prior without mass at u: epsilon bounds the estimate
    far = kl_to_prior(*(th.tensor(x) for x in (u, mean, log_std)), th.full((3, 5, 2), 1e3), th.zeros(3, 5, 2), epsilon=1e-4)
    np.testing.assert_allclose(far.numpy(), normal_log_density(u, mean, log_std) - np.log(1e-4), rtol=1e-6)


def test_subgoal_weights_favour_candidates_cheaper_than_the_proposal():
    candidate, proposal = th.tensor([1.0, 3.0, 2.0, 5.0]), th.tensor([2.0, 2.0, 2.0, 2.0])
    weights = subgoal_weights(candidate, proposal, temperature=0.5)
    assert weights.sum().item() == pytest.approx(1.0)
    assert weights.argsort().tolist() == [3, 1, 2, 0]  # the cheapest candidate weighs most
    np.testing.assert_allclose(weights.numpy(), th.softmax((proposal - candidate) / 0.5, 0).numpy())
    assert subgoal_weights(candidate, proposal, temperature=1e-3)[0].item() == pytest.approx(1.0)
    # advantage relative to each row's own proposal: a candidate as costly as its proposal ties with another
    np.testing.assert_allclose(subgoal_weights(th.tensor([3.0, 1.0]), th.tensor([3.0, 1.0]), 1.0).numpy(), [0.5, 0.5])
    np.testing.assert_allclose(distance_from_value(th.tensor([-150.0, -3.0, 2.0]), 100.0).numpy(), [100.0, 3.0, 0.0])


@pytest.fixture(scope="module")
def trained():
    return RIS("MultiInputPolicy", make_env(), **TINY_RIS).learn(200)


def sample(model: RIS, size: int = 16):
    return model.replay_buffer.sample(size)


def test_subgoal_costs_treat_the_subgoal_as_a_goal_then_as_a_state(trained, monkeypatch):
    """max(D(s, s_g), D(s_g, g)): s_g's achieved goal is the goal of the first half, s_g the state of the second."""
    data = sample(trained)
    # a value whose distance is how far the observation's achieved goal is from its desired goal
    monkeypatch.setattr(trained, "value", lambda obs: -th.linalg.norm(obs["achieved_goal"] - obs["desired_goal"], dim=-1))
    subgoals = th.randn(16, 6)  # observation (4) and achieved goal (2) parts that differ
    costs = trained.subgoal_costs(data.observations, subgoals)
    achieved, goals, subgoal_goals = data.observations["achieved_goal"], data.observations["desired_goal"], subgoals[:, -2:]
    expected = th.maximum(th.linalg.norm(achieved - subgoal_goals, dim=-1), th.linalg.norm(subgoal_goals - goals, dim=-1))
    np.testing.assert_allclose(costs.numpy(), expected.numpy(), rtol=1e-5)
    parts = trained.policy.goal_observation(subgoals, goals)
    np.testing.assert_array_equal(parts["observation"].numpy(), subgoals[:, :4].numpy())


def test_prior_is_the_target_actor_given_the_imagined_subgoals_goals(trained, monkeypatch):
    data = sample(trained, 8)
    states = high_level_state(data.observations)
    subgoals = th.randn(trained.n_prior_subgoals, 8, states.shape[1])
    imagined = SimpleNamespace(sample=lambda shape: subgoals if shape == (trained.n_prior_subgoals,) else None)
    monkeypatch.setattr(trained.subgoal_policy, "forward", lambda s, g: imagined)
    seen = []
    original = trained.actor_target.get_action_dist_params
    monkeypatch.setattr(trained.actor_target, "get_action_dist_params", lambda obs: seen.append(obs) or original(obs))
    with th.no_grad():
        means, log_stds = trained._prior_parameters(data.observations, states)
        expected, _, _ = original({key: value[:8] for key, value in seen[0].items()})
    assert means.shape == log_stds.shape == (trained.n_prior_subgoals, 8, 2)
    (observed,) = seen
    np.testing.assert_allclose(observed["desired_goal"].numpy(), subgoals[..., -2:].reshape(-1, 2).numpy(), atol=1e-6)
    np.testing.assert_array_equal(observed["observation"].numpy(), data.observations["observation"].repeat(10, 1).numpy())
    np.testing.assert_allclose(means[0].numpy(), expected.numpy(), rtol=1e-6)  # the first subgoal's rows


def test_critic_target_has_no_entropy_term(trained, monkeypatch):
    """With a fixed batch and the target actor's sampling fixed, the critic regresses onto r + gamma (1 - d) min Q'."""
    data = sample(trained, 32)
    monkeypatch.setattr(trained.replay_buffer, "sample", lambda *args, **kwargs: data)
    next_actions = th.rand(32, 2) * 2 - 1
    monkeypatch.setattr(trained.actor, "action_log_prob", lambda obs: (next_actions, th.full((32,), 1e6)))
    with th.no_grad():
        next_q = th.cat(trained.critic_target(data.next_observations, next_actions), 1).min(1, keepdim=True).values
        target = data.rewards + (1 - data.dones) * trained.gamma * next_q
        expected = 0.5 * sum(th.nn.functional.mse_loss(q, target) for q in trained.critic(data.observations, data.actions))
    trained.train(1, 32)
    assert trained.logger.name_to_value["train/critic_loss"] == pytest.approx(expected.item(), rel=1e-5)


def test_actor_moves_toward_the_prior_under_the_kl_term(monkeypatch):
    """Critics held constant (no Q gradient), targets frozen: the KL term alone must pull the actor to the prior."""
    model = RIS("MultiInputPolicy", make_env(), **{**TINY_RIS, "tau": 0.0, "kl_coef": 1.0}).learn(61)
    for q_net in model.critic.q_networks:
        th.nn.init.zeros_(q_net[-1].weight)
    monkeypatch.setattr(model.critic.optimizer, "step", lambda: None)
    with th.no_grad():
        model.actor_target.mu.bias += 1.0  # the prior's actions: the actor's, shifted by +1 before tanh
    model.train(1, 64)
    first = model.logger.name_to_value["train/kl"]
    model.train(300, 64)
    assert model.logger.name_to_value["train/kl"] < 0.3 * first
    observations = model.replay_buffer.sample(256).observations
    with th.no_grad():
        gap = model.actor_target.get_action_dist_params(observations)[0] - model.actor.get_action_dist_params(observations)[0]
    assert gap.abs().mean().item() < 0.5  # 1.0 at the start


def test_high_level_policy_learns_to_propose_cheaper_subgoals(monkeypatch):
    """With distances known (D = |achieved goal - goal|), the weighted regression must lower the proposals' cost."""
    model = RIS("MultiInputPolicy", make_env(), **{**TINY_RIS, "learning_starts": 200}).learn(201)
    monkeypatch.setattr(model, "value", lambda obs: -th.linalg.norm(obs["achieved_goal"] - obs["desired_goal"], dim=-1))
    data = model.replay_buffer.sample(256)
    states = high_level_state(data.observations)

    def proposal_cost() -> float:
        with th.no_grad():
            proposals = model.subgoal_policy(states, data.observations["desired_goal"].float()).loc
            return model.subgoal_costs(data.observations, proposals).mean().item()

    before = proposal_cost()
    model.subgoal_policy.optimizer.param_groups[0]["lr"] = 1e-3
    model.train(400, 64)
    assert proposal_cost() < 0.7 * before


def test_advantage_is_against_the_high_level_policys_own_proposal(trained, monkeypatch):
    data = sample(trained, 32)
    monkeypatch.setattr(trained.replay_buffer, "sample", lambda *args, **kwargs: data)
    with th.no_grad():
        states, goals = high_level_state(data.observations), data.observations["desired_goal"].float()
        location = trained.subgoal_policy(states, goals).loc
    costed = []
    original = trained.subgoal_costs
    monkeypatch.setattr(trained, "subgoal_costs", lambda obs, subgoals: costed.append(subgoals) or original(obs, subgoals))
    trained.train(1, 32)
    proposal, candidates = costed
    np.testing.assert_allclose(proposal.detach().numpy(), location.numpy(), rtol=1e-6)
    assert sorted(map(tuple, candidates.tolist())) == sorted(map(tuple, states.tolist()))  # the batch's own states


def test_learn_logs_finite_losses_and_save_load_restores_every_network(trained, tmp_path):
    values = trained.logger.name_to_value
    for key in ("critic_loss", "subgoal_loss", "actor_loss", "kl", "subgoal_advantage_positive"):
        assert np.isfinite(values[f"train/{key}"]), key
    assert isinstance(trained.replay_buffer, DiffSubgoalHerReplayBuffer)
    assert trained.replay_buffer.relabel_reward == "goal_reached"
    trained.save(tmp_path / "ris")
    loaded = RIS.load(tmp_path / "ris")
    for name, tensor in trained.policy.state_dict().items():
        assert th.equal(tensor, loaded.policy.state_dict()[name]), name
    assert any(name.startswith("actor_target.") for name in loaded.policy.state_dict())
    assert any(name.startswith("subgoal_policy.") for name in loaded.policy.state_dict())
    for optimizer in ("actor", "critic", "subgoal_policy"):
        saved = getattr(trained, optimizer).optimizer.state_dict()["state"]
        restored = getattr(loaded, optimizer).optimizer.state_dict()["state"]
        assert saved.keys() == restored.keys() and all(th.equal(saved[k]["exp_avg"], restored[k]["exp_avg"]) for k in saved)
    obs, _ = make_env().reset(seed=5)
    np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0], trained.predict(obs, deterministic=True)[0])
    assert loaded.replay_buffer is None and loaded.kl_coef == trained.kl_coef
    loaded.set_env(make_env())
    loaded.learn(80)  # the buffer is built on learn; warm-up again, then updates
    assert np.isfinite(loaded.logger.name_to_value["train/actor_loss"])


def test_arguments_are_checked():
    with pytest.raises(ValueError, match="RIS needs a goal env"):
        RIS("MultiInputPolicy", "Pendulum-v1")
    with pytest.raises(ValueError, match="kl_coef must be > 0, got 0"):
        RIS("MultiInputPolicy", make_env(), kl_coef=0)
    with pytest.raises(ValueError, match="n_prior_subgoals and target_update_interval must be >= 1, got 0 and 1"):
        RIS("MultiInputPolicy", make_env(), n_prior_subgoals=0)


def test_several_envs_and_no_vec_normalize():
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    model = RIS("MultiInputPolicy", DummyVecEnv([make_env, make_env]), **{**TINY_RIS, "learning_starts": 120}).learn(160)
    assert model.num_timesteps == 160 and np.isfinite(model.logger.name_to_value["train/actor_loss"])
    with pytest.raises(ValueError, match="RIS does not support VecNormalize"):
        RIS("MultiInputPolicy", VecNormalize(DummyVecEnv([make_env])), **TINY_RIS).learn(10)
