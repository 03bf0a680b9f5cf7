"""
The cheaper implementations of the training step (issue 9) compute what the plain ones compute: the one-forward
actor call, the frozen critics of the actor loss, the fused Polyak update and Adam, the precomputed reverse-chain
constants, and the metrics read once per ``train`` call. Each test names what it catches.
"""

from __future__ import annotations

import math

import pytest
import torch as th
from helpers import TINY, make_env
from stable_baselines3.common.utils import polyak_update

from sb3_diffsubgoal import DiffSubgoal
from sb3_diffsubgoal.common.guards import NonFiniteTrainingError
from sb3_diffsubgoal.common.metrics import TrainingMetrics
from sb3_diffsubgoal.common.utils import adam_kwargs, build_mlp, fused_polyak_update
from sb3_diffsubgoal.datasets import generate_dataset
from sb3_diffsubgoal.diffsubgoal.guided_sac import _frozen
from sb3_diffsubgoal.subgoals.diffusion import DiffusionSubgoalPolicy, sinusoidal_embedding


@pytest.fixture(scope="module")
def model():
    dataset = generate_dataset("PointMaze_UMaze-v3", n_steps=2000, seed=0, progress_bar=False)
    return DiffSubgoal("MultiInputPolicy", make_env(), offline_dataset=dataset, **TINY).learn(200)


def test_one_actor_forward_gives_the_sampled_and_the_deterministic_actions(model):
    """Catches the stacked batches split at the wrong row, or mu taken from the sampled half."""
    th.manual_seed(0)
    data = model.replay_buffer.sample(16)
    observations, guidance_observations = model._guidance_observations(data)
    th.manual_seed(1)
    actions, log_prob, mu = model._policy_actions(observations, guidance_observations)
    th.manual_seed(1)
    expected_actions, expected_log_prob = model.actor.action_log_prob(observations)
    th.testing.assert_close(actions, expected_actions)
    th.testing.assert_close(log_prob, expected_log_prob)
    th.testing.assert_close(mu, model.actor(guidance_observations, deterministic=True))


def test_frozen_critic_passes_input_gradients_but_computes_no_weight_gradients():
    """The actor's gradient through a frozen critic equals the one through a trainable critic."""
    th.manual_seed(0)
    critic, actor = build_mlp(3, 1, (8,)), build_mlp(2, 3, (8,))
    inputs = th.randn(5, 2)
    critic(actor(inputs)).sum().backward()
    expected = [parameter.grad.clone() for parameter in actor.parameters()]
    actor.zero_grad()
    critic.zero_grad(set_to_none=True)
    with _frozen(critic):
        critic(actor(inputs)).sum().backward()
    for parameter, gradient in zip(actor.parameters(), expected, strict=True):
        th.testing.assert_close(parameter.grad, gradient)
    assert all(parameter.grad is None and parameter.requires_grad for parameter in critic.parameters())


def test_fused_polyak_update_equals_sb3s():
    th.manual_seed(0)
    source, target, reference = (build_mlp(3, 2, (4,)) for _ in range(3))
    reference.load_state_dict(target.state_dict())
    fused_polyak_update(source.parameters(), target.parameters(), 0.05)
    polyak_update(source.parameters(), reference.parameters(), 0.05)
    for got, expected in zip(target.parameters(), reference.parameters(), strict=True):
        assert th.equal(got, expected)
    with pytest.raises(ValueError, match="2 parameters for 4 target parameters"):
        fused_polyak_update(list(source.parameters())[:2], target.parameters(), 0.05)


def test_adam_is_fused_unless_the_user_chose():
    assert adam_kwargs() == {"fused": True}
    assert adam_kwargs({"foreach": True, "eps": 1e-5}) == {"foreach": True, "eps": 1e-5}
    assert adam_kwargs({"fused": False}) == {"fused": False}
    model = DiffSubgoal("MultiInputPolicy", make_env(), **TINY)
    for optimizer in (model.actor.optimizer, model.critic.optimizer, model.guidance_critic.optimizer, model.value_optimizer):
        assert optimizer.defaults["fused"] is True
    custom = DiffSubgoal(
        "MultiInputPolicy", make_env(), **{**TINY, "policy_kwargs": dict(net_arch=[16], optimizer_kwargs={"foreach": True})}
    )
    assert custom.actor.optimizer.defaults["foreach"] is True and not custom.actor.optimizer.defaults["fused"]


def test_reverse_chain_constants_equal_the_schedule():
    """Catches a constant taken from the wrong step index (i instead of i - 1) or a stale embedding table."""
    policy = DiffusionSubgoalPolicy(3, 2, (8,), n_diffusion_steps=5)
    th.testing.assert_close(policy.step_embeddings, sinusoidal_embedding(th.arange(5), policy.time_embedding_dim))
    for i in range(5):
        beta, alpha, alpha_bar = policy.betas[i], policy.alphas[i], policy.alpha_bars[i]
        assert policy._noise_coefs[i] == (beta / (1 - alpha_bar).sqrt()).item()
        assert policy._alpha_sqrts[i] == alpha.sqrt().item()
        if i > 0:
            variance = beta * (1 - policy.alpha_bars[i - 1]) / (1 - alpha_bar)
            assert policy._posterior_stds[i] == variance.sqrt().item()


def test_metrics_are_averaged_and_the_first_bad_update_is_named():
    metrics = TrainingMetrics()
    metrics.add(7, {"critic_loss": th.tensor(1.0), "guidance_coef": 0.5})
    metrics.add(8, {"critic_loss": th.tensor(3.0), "guidance_coef": 0.3, "actor_loss": th.tensor(2.0)})
    means = metrics.read("online")
    assert means == pytest.approx({"critic_loss": 2.0, "guidance_coef": 0.4, "actor_loss": 2.0})
    assert metrics.read("online") == {}  # forgotten after the read
    metrics.add(3, {"critic_loss": th.tensor(1.0), "actor_loss": th.tensor(math.inf)})
    metrics.add(4, {"critic_loss": th.tensor(math.nan), "actor_loss": th.tensor(math.nan)})
    with pytest.raises(NonFiniteTrainingError, match=r"online update 3: actor_loss = inf \(network: actor\)"):
        metrics.read("online")
    metrics.add(4, {"critic_loss": th.tensor(math.nan), "actor_loss": th.tensor(math.nan)})
    with pytest.raises(NonFiniteTrainingError, match=r"update 4: critic_loss = nan"):  # within an update: the order added
        metrics.read("online")
    metrics.add(5, {"critic_loss": th.tensor(math.nan)})
    assert math.isnan(metrics.read(None)["critic_loss"])  # no check without a phase
