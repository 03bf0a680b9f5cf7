"""Hand-checked values of the pure losses, the noise schedule and the offline models."""

from __future__ import annotations

import math
from types import SimpleNamespace as types_namespace

import numpy as np
import pytest
import torch as th

from sb3_diffsubgoal.common.utils import linear_schedule_value
from sb3_diffsubgoal.diffsubgoal.losses import guidance_critic_loss, guided_actor_loss, intrinsic_reward
from sb3_diffsubgoal.subgoals.diffusion import (
    DiffusionSubgoalPolicy,
    advantage_weighted_subgoal_loss,
    denoising_loss,
    sinusoidal_embedding,
    vp_beta_schedule,
)
from sb3_diffsubgoal.subgoals.trainer import SubgoalTrainer
from sb3_diffsubgoal.subgoals.value import GoalValueNetwork, expectile_weight, goal_value_loss


def t(*values: float) -> th.Tensor:
    return th.tensor(values, dtype=th.float32)


# ---------------------------------------------------------------- noise schedule
def test_vp_beta_schedule_n5():
    # beta_i = 1 - exp(-0.1/5 - 0.5 * 9.9 * (2i - 1) / 25): exponents 0.218, 0.614, 1.01, 1.406, 1.802
    np.testing.assert_allclose(vp_beta_schedule(5).numpy(), [0.196, 0.459, 0.636, 0.755, 0.835], atol=1e-3)


def test_vp_beta_schedule_matches_eq12():
    n, beta_min, beta_max = 10, 0.1, 10.0
    expected = [1 - math.exp(-beta_min / n - 0.5 * (beta_max - beta_min) * (2 * i - 1) / n**2) for i in range(1, n + 1)]
    betas = vp_beta_schedule(n)
    assert betas.shape == (n,)
    np.testing.assert_allclose(betas.numpy(), expected, rtol=1e-6)
    assert th.all(betas[1:] > betas[:-1])  # increasing noise
    # other beta bounds are used
    np.testing.assert_allclose(
        vp_beta_schedule(3, 0.5, 2.0).numpy(),
        [1 - math.exp(-0.5 / 3 - 0.5 * 1.5 * (2 * i - 1) / 9) for i in (1, 2, 3)],
        rtol=1e-6,
    )


def test_diffusion_policy_schedule_buffers():
    policy = DiffusionSubgoalPolicy(4, 2, (8,), n_diffusion_steps=5)
    betas = vp_beta_schedule(5)
    th.testing.assert_close(policy.betas, betas)
    th.testing.assert_close(policy.alphas, 1 - betas)
    # alpha_bar_3 = (1 - 0.196)(1 - 0.459)(1 - 0.636) ~ 0.1583
    th.testing.assert_close(policy.alpha_bars, th.cumprod(1 - betas, dim=0))
    assert policy.alpha_bars[2].item() == pytest.approx(0.804 * 0.541 * 0.364, abs=2e-3)
    assert {"betas", "alphas", "alpha_bars"} <= set(policy.state_dict())


# ---------------------------------------------------------------- value function
def test_expectile_weight():
    weight = expectile_weight(t(-1.0, 0.0, 2.0, -1e-6), 0.7)
    np.testing.assert_allclose(weight.numpy(), [0.3, 0.7, 0.7, 0.3], atol=1e-7)
    np.testing.assert_allclose(expectile_weight(t(-3.0, 3.0), 0.9).numpy(), [0.1, 0.9], atol=1e-7)


def _value_loss_inputs():
    values = (t(-1.0, -2.0), t(-1.5, -2.5))
    target_values = (t(-1.0, -2.0), t(-2.0, -3.0))
    target_next_values = (t(-1.0, 0.0), t(-3.0, -1.0))
    reward, mask = t(-1.0, 0.0), t(1.0, 0.0)
    return values, target_values, target_next_values, reward, mask


def test_goal_value_loss_hand_computed():
    values, target_values, target_next_values, reward, mask = _value_loss_inputs()
    # A = r + g m min(Vt1', Vt2') - (Vt1 + Vt2) / 2, g = 0.5:
    #   row 0: -1 + 0.5 * (-3) + 1.5 = -1  -> weight 0.3;  row 1: 0 + 0 + 2.5 = 2.5 -> weight 0.7
    # head 1: targets [-1 + 0.5 * -1, 0] = [-1.5, 0]; errors^2 [0.25, 4];  mean(0.3*0.25, 0.7*4) = 1.4375
    # head 2: targets [-1 + 0.5 * -3, 0] = [-2.5, 0]; errors^2 [1, 6.25];  mean(0.3*1, 0.7*6.25) = 2.3375
    loss = goal_value_loss(values, target_values, target_next_values, reward, mask, gamma=0.5, expectile=0.7)
    assert loss.shape == ()
    assert loss.item() == pytest.approx(1.4375 + 2.3375, abs=1e-6)


def test_goal_value_loss_mask_zero_kills_bootstrap():
    values, target_values, _, reward, mask = _value_loss_inputs()
    reference = goal_value_loss(values, target_values, (t(-1.0, 0.0), t(-3.0, -1.0)), reward, mask, 0.5, 0.7)
    # row 1 has mask 0: its next values must not matter at all
    changed = goal_value_loss(values, target_values, (t(-1.0, -1e3), t(-3.0, 1e3)), reward, mask, 0.5, 0.7)
    assert changed.item() == pytest.approx(reference.item(), abs=1e-6)
    # row 0 has mask 1: its next values matter
    bootstrapped = goal_value_loss(values, target_values, (t(-5.0, 0.0), t(-3.0, -1.0)), reward, mask, 0.5, 0.7)
    assert bootstrapped.item() != pytest.approx(reference.item(), abs=1e-3)


def test_goal_value_loss_gradient_only_to_values():
    values, target_values, target_next_values, reward, mask = _value_loss_inputs()
    values = tuple(v.clone().requires_grad_(True) for v in values)
    goal_value_loss(values, target_values, target_next_values, reward, mask, 0.5, 0.7).backward()
    # d/dV1 of mean(w (target - V1)^2) = -2 w (target - V1) / B: row 0: -2*0.3*(-0.5)/2 = 0.15, row 1: -2*0.7*2/2 = -1.4
    np.testing.assert_allclose(values[0].grad.numpy(), [0.15, -1.4], atol=1e-6)


# ---------------------------------------------------------------- diffusion losses
def test_denoising_loss():
    predicted = th.tensor([[1.0, 2.0], [0.0, 0.0]])
    noise = th.tensor([[0.0, 0.0], [3.0, 4.0]])
    # squared norms [5, 25], mean 15
    assert denoising_loss(predicted, noise).item() == pytest.approx(15.0)


def test_advantage_weighted_subgoal_loss_clipped_weights():
    sampled = th.tensor([[1.0, 0.0], [0.0, 0.0], [0.0, 0.0]], requires_grad=True)
    target = th.tensor([[0.0, 0.0], [0.0, 2.0], [0.0, 1.0]])
    advantage = th.tensor([0.0, 10.0, -math.log(2.0)], requires_grad=True)
    # weights: exp(0) = 1, min(exp(10), 100) = 100, exp(-ln 2) = 0.5; errors 1, 4, 1 -> (1 + 400 + 0.5) / 3
    loss = advantage_weighted_subgoal_loss(sampled, target, advantage, temperature=1.0)
    assert loss.item() == pytest.approx(401.5 / 3, rel=1e-6)
    loss.backward()
    assert advantage.grad is None  # weights carry no gradient
    # d/dx = 2 w (x - target) / B
    np.testing.assert_allclose(sampled.grad.numpy(), [[2 / 3, 0.0], [0.0, -400 / 3], [0.0, -1 / 3]], rtol=1e-5)
    # temperature 0.5 with A = 2 ln 3 -> weight 3; other clip value
    half = advantage_weighted_subgoal_loss(sampled[:1], target[:1], t(2 * math.log(3.0)), 0.5)
    assert half.item() == pytest.approx(3.0, rel=1e-5)
    assert advantage_weighted_subgoal_loss(sampled[:1], target[:1], t(10.0), 1.0, max_weight=7.0).item() == pytest.approx(7.0)


def test_sinusoidal_embedding():
    steps = th.tensor([0, 1, 4])
    embedding = sinusoidal_embedding(steps, 16)
    assert embedding.shape == (3, 16)
    np.testing.assert_allclose(embedding[0].numpy(), [0.0] * 8 + [1.0] * 8, atol=1e-7)  # sin 0, cos 0
    # first frequency is 1: sin(step), cos(step)
    assert embedding[1, 0].item() == pytest.approx(math.sin(1.0), abs=1e-6)
    assert embedding[2, 8].item() == pytest.approx(math.cos(4.0), abs=1e-6)
    assert len({tuple(row.tolist()) for row in embedding}) == 3


# ---------------------------------------------------------------- online losses
def test_intrinsic_reward():
    assert intrinsic_reward(t(3.0, -2.0), t(3.0, -2.0)).abs().max().item() == pytest.approx(0.0, abs=1e-7)
    # difference 1 -> 2 sigma(1) - 1 = tanh(0.5) ~ 0.4621; progress is positive, regress negative
    rewards = intrinsic_reward(t(0.0, 1.0), t(1.0, 0.0))
    np.testing.assert_allclose(rewards.numpy(), [2 / (1 + math.exp(-1)) - 1, -(2 / (1 + math.exp(-1)) - 1)], atol=1e-6)
    assert rewards[0].item() == pytest.approx(0.46212, abs=1e-5)
    moderate = intrinsic_reward(th.zeros(5), t(-5.0, -1.0, 0.5, 2.0, 5.0))
    assert th.all(moderate > -1) and th.all(moderate < 1)
    assert th.all(moderate[1:] > moderate[:-1])  # monotone in the progress
    extreme = intrinsic_reward(th.zeros(2), t(-1e4, 1e4))
    np.testing.assert_array_equal(extreme.numpy(), [-1.0, 1.0])  # saturates at the bounds, no overflow to NaN


def test_guidance_critic_loss():
    # ((1 - 0)^2 + (0 - 0.5)^2) / 2 = 0.625
    assert guidance_critic_loss(t(1.0, 0.0), t(0.0, 0.5)).item() == pytest.approx(0.625)
    # a residual, not a sum: ((1 - 2)^2 + (-1 - 0.5)^2) / 2 = 1.625
    assert guidance_critic_loss(t(1.0, -1.0), t(2.0, 0.5)).item() == pytest.approx(1.625)


def test_guided_actor_loss():
    log_prob, q_value, guidance = t(-1.0, 2.0), t(3.0, -1.0), t(0.5, 1.0)
    # row 0: 0.1 * -1 - 3 - 2 * 0.5 = -4.1; row 1: 0.1 * 2 + 1 - 2 * 1 = -0.8; mean -2.45
    assert guided_actor_loss(log_prob, q_value, guidance, 0.1, 2.0).item() == pytest.approx(-2.45, abs=1e-6)
    assert guided_actor_loss(log_prob, q_value, guidance, th.tensor(0.1), 2.0).item() == pytest.approx(-2.45, abs=1e-6)
    # c = 0 gives SAC's actor loss: (-0.1 - 3 + 0.2 + 1) / 2 = -0.95
    assert guided_actor_loss(log_prob, q_value, guidance, 0.1, 0.0).item() == pytest.approx(-0.95, abs=1e-6)


def test_linear_schedule_value():
    assert linear_schedule_value(1.0, 0.3, 100, 0) == pytest.approx(1.0)
    assert linear_schedule_value(1.0, 0.3, 100, 50) == pytest.approx(0.65)
    assert linear_schedule_value(1.0, 0.3, 100, 100) == pytest.approx(0.3)
    assert linear_schedule_value(1.0, 0.3, 100, 10_000) == pytest.approx(0.3)
    assert linear_schedule_value(1.0, 0.3, 100, -5) == pytest.approx(1.0)
    assert linear_schedule_value(1.0, 0.3, 0, 0) == pytest.approx(0.3)


# ---------------------------------------------------------------- diffusion policy
def test_add_noise_uses_alpha_bar_of_step():
    policy = DiffusionSubgoalPolicy(4, 2, (8,))
    subgoal = th.tensor([[1.0, 2.0], [1.0, 2.0]])
    noise = th.tensor([[0.5, -1.0], [0.5, -1.0]])
    step = th.tensor([2, 0])
    noisy = policy.add_noise(subgoal, step, noise)
    for row, index in enumerate((2, 0)):
        alpha_bar = policy.alpha_bars[index].item()
        expected = math.sqrt(alpha_bar) * subgoal[row] + math.sqrt(1 - alpha_bar) * noise[row]
        th.testing.assert_close(noisy[row], expected)
    # index 0 is diffusion step 1: alpha_bar = 1 - beta_1 ~ 0.804
    assert policy.alpha_bars[0].item() == pytest.approx(1 - 0.196, abs=1e-3)


def _fitted_policy():
    th.manual_seed(0)
    policy = DiffusionSubgoalPolicy(4, 2, (16,))
    rng = np.random.default_rng(0)
    policy.state_normalizer.fit(rng.normal(size=(100, 4)))
    goals = rng.uniform([0.0, -1.0], [1.0, 0.5], size=(100, 2))
    policy.goal_normalizer.fit(goals)
    return policy, goals


def test_predict_subgoal_reproducible_and_clipped():
    policy, goals = _fitted_policy()
    observation, goal = th.randn(3, 4), th.randn(3, 2)

    def draw(seed: int) -> th.Tensor:
        return policy.predict_subgoal(observation, goal, n_samples=4, generator=th.Generator().manual_seed(seed))

    first = draw(7)
    assert first.shape == (3, 2)
    th.testing.assert_close(draw(7), first, rtol=0, atol=0)
    assert not th.equal(draw(8), first)
    low, high = goals.min(axis=0), goals.max(axis=0)
    # the acting rule: the mean of the 4 chains, each row reading the same 4 noise sequences (drawn once from the
    # generator, so a row's subgoal does not depend on the batch), in goal coordinates, clipped to the data
    condition = policy.condition(observation, goal).repeat_interleave(4, dim=0)
    shared = th.randn((policy.n_diffusion_steps, 4, 2), generator=th.Generator().manual_seed(7))
    with th.no_grad():
        chains = policy.sample_normalized(condition, noise=shared.repeat(1, 3, 1)).view(3, 4, 2).mean(dim=1)
    expected = np.clip(policy.goal_normalizer.unnormalize(chains).numpy(), low, high)
    np.testing.assert_allclose(first.numpy(), expected, rtol=1e-5, atol=1e-6)

    # a noise predictor that always says eps = -50 drives x0 far above the data: clipped exactly to the top bound
    last = policy.noise_predictor[-1]
    with th.no_grad():
        last.weight.zero_()
        last.bias.fill_(-50.0)
    np.testing.assert_allclose(draw(0).numpy(), np.tile(high, (3, 1)), rtol=1e-6)
    with th.no_grad():
        last.bias.fill_(50.0)
    np.testing.assert_allclose(draw(0).numpy(), np.tile(low, (3, 1)), rtol=1e-6)


def test_sample_normalized_is_differentiable():
    policy, _ = _fitted_policy()
    condition = policy.condition(th.randn(5, 4), th.randn(5, 2))
    sample = policy.sample_normalized(condition, th.Generator().manual_seed(0))
    assert sample.shape == (5, 2)
    sample.sum().backward()
    assert policy.noise_predictor[0].weight.grad is not None
    assert policy.noise_predictor[0].weight.grad.abs().sum() > 0


# ---------------------------------------------------------------- trainer on toy data
def _trainer(value_lr: float = 3e-3, tau: float = 0.05, gamma: float = 0.9) -> SubgoalTrainer:
    th.manual_seed(0)
    value_net = GoalValueNetwork(1, 1, (32,))
    value_net_target = GoalValueNetwork(1, 1, (32,))
    value_net_target.load_state_dict(value_net.state_dict())
    subgoal_policy = DiffusionSubgoalPolicy(1, 1, (16,))
    return SubgoalTrainer(
        value_net,
        value_net_target,
        th.optim.Adam(value_net.parameters(), lr=value_lr),
        subgoal_policy,
        th.optim.Adam(subgoal_policy.parameters(), lr=1e-3),
        gamma=gamma,
        expectile=0.7,
        tau=tau,
        subgoal_steps=3,
        awr_temperature=1.0,
        subgoal_loss_weight=1.0,
        device=th.device("cpu"),
    )


def _chain_batch(length: int = 11) -> dict[str, np.ndarray]:
    """All (s, g) pairs with g >= s of the chain 0 -> 1 -> ... -> length - 1 (reached: r = 0, m = 0)."""
    pairs = [(s, g) for s in range(length) for g in range(s, length)]
    state = np.array([[s] for s, _ in pairs], dtype=np.float32)
    goal = np.array([[g] for _, g in pairs], dtype=np.float32)
    reached = (state == goal).astype(np.float32).ravel()
    return {
        "state": state,
        "next_state": np.minimum(state + 1, length - 1),
        "goal": goal,
        "reward": reached - 1.0,
        "mask": 1.0 - reached,
    }


def test_train_value_reduces_loss_and_ranks_chain_states():
    trainer = _trainer()
    batch = _chain_batch()
    states = np.arange(11, dtype=np.float32)[:, None]
    for module in (trainer.value_net, trainer.value_net_target):
        module.state_normalizer.fit(states)
        module.goal_normalizer.fit(states)
    target_before = [p.clone() for p in trainer.value_net_target.parameters()]
    losses = [trainer.train_value(batch)["value_loss"] for _ in range(600)]
    assert np.mean(losses[-20:]) < 0.2 * np.mean(losses[:5])
    assert any(not th.equal(a, b) for a, b in zip(target_before, trainer.value_net_target.parameters(), strict=True))
    with th.no_grad():
        goal = th.full((11, 1), 10.0)
        values = trainer.value_net.value(th.as_tensor(states), goal).numpy()
    # -V ~ discounted steps to go: states nearer the goal 10 have higher values
    assert np.all(np.diff(values[::2]) > 0), values
    assert values[10] > -1.0 > values[0]


class _ToySource:
    """Minimal TrajectoryBatchSource returning fixed batches."""

    def __init__(self) -> None:
        rng = np.random.default_rng(0)
        self.value_batch = _chain_batch()
        n = 32
        observation = rng.integers(0, 8, size=(n, 1)).astype(np.float32)
        self.subgoal_batch = {
            "state": observation,
            "goal": observation + 3,
            "subgoal": observation + 2,
            "subgoal_state": observation + 2,
        }

    def sample_value_batch(self, batch_size, gamma):
        return self.value_batch

    def sample_subgoal_batch(self, batch_size, subgoal_steps):
        return self.subgoal_batch


def test_train_step_reduces_denoising_loss():
    trainer = _trainer()
    source = _ToySource()
    states = np.arange(11, dtype=np.float32)[:, None]
    for module in (trainer.value_net, trainer.value_net_target, trainer.subgoal_policy):
        module.state_normalizer.fit(states)
        module.goal_normalizer.fit(states)
    before = [p.clone() for p in trainer.subgoal_policy.parameters()]
    metrics = [trainer.train_step(source, 32) for _ in range(150)]
    assert {"value_loss", "value_mean", "subgoal_loss", "denoising_loss", "weighted_subgoal_loss", "subgoal_advantage"} <= set(
        metrics[0]
    )
    assert all(np.isfinite(list(m.values())).all() for m in metrics)
    first = np.mean([m["denoising_loss"] for m in metrics[:10]])
    last = np.mean([m["denoising_loss"] for m in metrics[-10:]])
    assert last < first
    assert any(not th.equal(a, b) for a, b in zip(before, trainer.subgoal_policy.parameters(), strict=True))


# ---------------------------------------------------------------- what the networks compute from their inputs
def test_value_network_normalises_each_input_and_averages_its_heads():
    """
    V(s, g) = (head_1, head_2)([norm_s(s), norm_g(g)]) and V̄ their mean. Catches: the normalisers swapped or
    skipped, another mean than (V1 + V2) / 2, one head returned twice.
    """
    th.manual_seed(0)
    net = GoalValueNetwork(3, 2, (8,))
    rng = np.random.default_rng(0)
    net.state_normalizer.fit(rng.normal(5.0, 2.0, size=(50, 3)))
    net.goal_normalizer.fit(rng.normal(-3.0, 0.5, size=(50, 2)))
    state, goal = th.randn(4, 3) * 2 + 5, th.randn(4, 2) * 0.5 - 3
    inputs = th.cat(
        [
            (state - net.state_normalizer.mean) / net.state_normalizer.std,
            (goal - net.goal_normalizer.mean) / net.goal_normalizer.std,
        ],
        dim=1,
    )
    with th.no_grad():
        first, second = net(state, goal)
        th.testing.assert_close(first, net.heads[0](inputs)[:, 0])
        th.testing.assert_close(second, net.heads[1](inputs)[:, 0])
        assert first.shape == (4,) and not th.allclose(first, second)
        th.testing.assert_close(net.value(state, goal), (first + second) / 2)


def test_sinusoidal_embedding_spans_frequencies_1_to_1e_minus_4():
    """Frequencies 10000^(-k / (half - 1)), k = 0..half-1. Catches a wrong exponent scale (only k = 0 is 1 anyway)."""
    steps = th.tensor([3])
    embedding = sinusoidal_embedding(steps, 8)[0]
    frequencies = [10_000.0 ** (-k / 3) for k in range(4)]  # 1, 0.0464, 0.00215, 1e-4
    np.testing.assert_allclose(embedding[:4].numpy(), [math.sin(3 * f) for f in frequencies], rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(embedding[4:].numpy(), [math.cos(3 * f) for f in frequencies], rtol=1e-5, atol=1e-7)


def test_predict_noise_reads_the_step_embedding_and_the_condition():
    """eps_theta(x_i, i, c) is the MLP on [x_i, emb(i), c], in that order. Catches the step or the condition dropped."""
    th.manual_seed(0)
    policy = DiffusionSubgoalPolicy(3, 2, (8,), time_embedding_dim=4)
    x, condition = th.randn(2, 2), th.randn(2, 5)
    step = th.tensor([0, 4])
    with th.no_grad():
        expected = policy.noise_predictor(th.cat([x, sinusoidal_embedding(step, 4), condition], dim=1))
        th.testing.assert_close(policy.predict_noise(x, step, condition), expected)
        state, goal = th.randn(2, 3), th.randn(2, 2)
        th.testing.assert_close(policy.condition(state, goal), th.cat([state, goal], dim=1))  # identity normalisers


def test_sample_normalized_reproducible_with_a_generator():
    """The reverse chain reads its draws from ``generator``. Catches the generator ignored (global RNG used)."""
    policy, _ = _fitted_policy()
    condition = policy.condition(th.randn(3, 4), th.randn(3, 2))
    with th.no_grad():
        th.manual_seed(1)
        first = policy.sample_normalized(condition, th.Generator().manual_seed(5))
        th.manual_seed(2)
        second = policy.sample_normalized(condition, th.Generator().manual_seed(5))
    th.testing.assert_close(first, second, rtol=0, atol=0)
    # the same draws through the ``noise`` argument: x_N first, then one posterior draw per step
    generator = th.Generator().manual_seed(5)
    noise = th.stack([th.randn((3, 2), generator=generator) for _ in range(policy.n_diffusion_steps)])
    with th.no_grad():
        th.testing.assert_close(policy.sample_normalized(condition, noise=noise), first)


class _RecordingSource(_ToySource):
    def __init__(self) -> None:
        super().__init__()
        self.calls: list[tuple] = []

    def sample_value_batch(self, batch_size, gamma):
        self.calls.append(("value", batch_size, gamma))
        return self.value_batch

    def sample_subgoal_batch(self, batch_size, subgoal_steps):
        self.calls.append(("subgoal", batch_size, subgoal_steps))
        return self.subgoal_batch


def test_train_step_asks_the_source_for_gamma_and_k_and_reports_consistent_metrics():
    """
    One train step draws a value batch with the trainer's gamma and a subgoal batch with its horizon k; its
    ``subgoal_loss`` is ``denoising + alpha_w * weighted`` and ``value_mean`` the batch mean of V̄ before the step.
    Catches: k or gamma not passed, the two high-level terms combined with another sign or weight.
    """
    trainer = _trainer(gamma=0.8)
    trainer.subgoal_loss_weight = 0.5
    source = _RecordingSource()
    data = trainer._to_torch(source.value_batch)
    with th.no_grad():
        value_mean = trainer.value_net.value(data["state"], data["goal"]).mean().item()
    metrics = trainer.train_step(source, 32)
    assert source.calls == [("value", 32, 0.8), ("subgoal", 32, 3)]
    assert metrics["subgoal_loss"] == pytest.approx(metrics["denoising_loss"] + 0.5 * metrics["weighted_subgoal_loss"])
    assert metrics["value_mean"] == pytest.approx(value_mean, rel=1e-5)


BOTH, VALUE, POLICY = ["value", "subgoal"], ["value"], ["subgoal"]  # what one pretraining step draws batches for


@pytest.mark.parametrize(
    ("n_value", "n_policy", "steps"),
    [
        (3, None, [BOTH] * 3),  # the default: both models every step
        (3, 5, [BOTH] * 3 + [POLICY] * 2),  # more subgoal-policy steps: V's come first
        (5, 2, [VALUE] * 3 + [BOTH] * 2),  # fewer: the subgoal policy's are the last ones, on the most trained V
        (0, 2, [POLICY] * 2),
    ],
)
def test_pretrain_schedules_the_two_models_own_step_counts(monkeypatch, n_value, n_policy, steps):
    """
    ``pretrain(n_steps, n_subgoal_policy_steps=...)`` runs the larger count, V's steps first and the subgoal
    policy's last, and returns the last step's metrics. Catches: the counts swapped, the policy's steps at the start.
    """
    trainer = _trainer()
    monkeypatch.setattr(trainer, "fit_normalizers", lambda trajectories: None)
    source = _RecordingSource()
    source.trajectories = None
    metrics = trainer.pretrain(source, n_value, 32, log_interval=1, n_subgoal_policy_steps=n_policy)
    assert [kind for kind, *_ in source.calls] == [kind for step in steps for kind in step]
    assert ("value_loss" in metrics) == ("value" in steps[-1]) and ("subgoal_loss" in metrics) == ("subgoal" in steps[-1])


def test_train_subgoal_draws_every_diffusion_step():
    """The denoising loss trains on steps drawn uniformly from all N indices. Catches index 0 (step i = 1) never drawn."""
    trainer = _trainer()
    source = _ToySource()
    steps: list = []
    real_add_noise = trainer.subgoal_policy.add_noise

    def add_noise(subgoal, step, noise):
        steps.append(step.clone())
        return real_add_noise(subgoal, step, noise)

    trainer.subgoal_policy.add_noise = add_noise
    th.manual_seed(0)
    for _ in range(5):
        trainer.train_subgoal(source.subgoal_batch)
    drawn = th.cat(steps)
    assert len(drawn) == 5 * 32 and set(drawn.tolist()) == set(range(trainer.subgoal_policy.n_diffusion_steps))


def test_trainer_accepts_float64_batches():
    """Batches are cast to float32 (a buffer may hand float64 arrays). Catches the cast dropped."""
    trainer = _trainer()
    source = _ToySource()
    metrics = trainer.train_step(
        types_namespace(
            sample_value_batch=lambda *_: {k: v.astype(np.float64) for k, v in source.value_batch.items()},
            sample_subgoal_batch=lambda *_: {k: v.astype(np.float64) for k, v in source.subgoal_batch.items()},
        ),
        32,
    )
    assert np.isfinite(list(metrics.values())).all()
