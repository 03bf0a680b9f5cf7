"""
Exploration guidance on the subgoal the agent pursued (paper Eq. 13, issue 15): the buffer returns each row's
stored subgoal next to its possibly relabelled goal, Q_g regresses r_i on that subgoal, and the actor's guidance term
is Q_g at the policy's deterministic action under it. Each test names the bug it catches.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch as th
from helpers import TINY, make_env

import sb3_diffsubgoal.diffsubgoal.guided_sac as guided_sac_module
from sb3_diffsubgoal import DiffSubgoal
from sb3_diffsubgoal.common.utils import high_level_state
from sb3_diffsubgoal.datasets import generate_dataset


@pytest.fixture(scope="module")
def model():
    """Pretrained on a small dataset, 300 online steps: the buffer holds 6 episodes whose goals are subgoals."""
    dataset = generate_dataset("PointMaze_UMaze-v3", n_steps=2000, seed=0, progress_bar=False)
    return DiffSubgoal("MultiInputPolicy", make_env(), offline_dataset=dataset, **TINY).learn(300)


def _capture(monkeypatch, name: str) -> list[tuple]:
    """Record the positional arguments of a function DiffSubgoal's module calls, still calling it."""
    calls: list[tuple] = []
    original = getattr(guided_sac_module, name)

    def recording(*args):
        calls.append(args)
        return original(*args)

    monkeypatch.setattr(guided_sac_module, name, recording)
    return calls


def _fixed_batch(model, monkeypatch, batch_size: int = 64, stored_rewards: bool = False):
    """
    Sample one batch and make the buffer return it on every call; without the intrinsic rewards stored at rollout
    time unless ``stored_rewards`` (then the update reads them instead of computing r_i from V).
    """
    th.manual_seed(0)
    np.random.seed(0)
    batch = model.replay_buffer.sample(batch_size)
    if not stored_rewards:
        batch = batch._replace(intrinsic_rewards=None)
    monkeypatch.setattr(model.replay_buffer, "sample", lambda *args, **kwargs: batch)
    return batch


def test_buffer_returns_the_stored_subgoal_next_to_the_relabelled_goal(model):
    """Catches a buffer whose ``pursued_goals`` are the relabelled goals, or are taken from the wrong rows."""
    np.random.seed(1)
    batch = model.replay_buffer.sample(400)
    pursued = batch.pursued_goals.numpy()
    goals = batch.observations["desired_goal"].numpy()
    stored = model.replay_buffer.observations["desired_goal"][: model.replay_buffer.pos, 0]
    # every pursued goal is a subgoal that was stored with some transition
    distances = np.linalg.norm(pursued[:, None, :] - stored[None, :, :], axis=-1).min(axis=1)
    np.testing.assert_allclose(distances, 0.0, atol=1e-6)
    # HER keeps the stored goal in the real rows (the first 20 %) and relabels most of the others
    n_real = len(goals) - int(model.replay_buffer.her_ratio * len(goals))
    np.testing.assert_array_equal(pursued[:n_real], goals[:n_real])
    assert np.mean(np.any(pursued[n_real:] != goals[n_real:], axis=1)) > 0.9


def test_guidance_critic_regresses_the_reward_of_the_pursued_subgoal(model, monkeypatch):
    """Catches r_i (or Q_g's input) on the relabelled goal, and r_i with V(s) and V(s') swapped."""
    batch = _fixed_batch(model, monkeypatch)
    rewards = _capture(monkeypatch, "intrinsic_reward")
    critic_inputs: list[dict] = []
    original_critic = model.guidance_critic.forward
    monkeypatch.setattr(
        model.guidance_critic, "forward", lambda obs, act: critic_inputs.append(obs) or original_critic(obs, act)
    )
    model._train_low_level(64, update_index=model._n_updates)

    subgoal = batch.pursued_goals.float()
    with th.no_grad():
        value = model.value_net.value(high_level_state(batch.observations), subgoal)
        next_value = model.value_net.value(high_level_state(batch.next_observations), subgoal)
        relabelled_value = model.value_net.value(
            high_level_state(batch.observations), batch.observations["desired_goal"].float()
        )
    ((first, second),) = rewards
    th.testing.assert_close(first, value)
    th.testing.assert_close(second, next_value)
    assert not th.allclose(first, relabelled_value, atol=1e-4)  # the relabelled goal would give other values
    assert not th.allclose(first, second, atol=1e-4)  # so a swap is visible
    assert critic_inputs and all(th.equal(obs["desired_goal"].float(), subgoal) for obs in critic_inputs)


def _fresh_intrinsic_rewards(model, observations, next_observations, goal):
    with th.no_grad():
        value = model.value_net.value(high_level_state(observations), goal.float())
        next_value = model.value_net.value(high_level_state(next_observations), goal.float())
    assert (next_value - value).abs().max() > 1e-3  # else a swapped V(s), V(s') would go unnoticed
    return 2 * th.sigmoid(next_value - value) - 1


def test_intrinsic_rewards_stored_at_rollout_are_those_of_the_stored_rows(model):
    """
    With a frozen V (dataset, no online subgoal training) r_i is computed when a transition is stored. Catches a value
    stored in the wrong row, on the env goal instead of the subgoal, with V(s) and V(s') swapped, or on the next
    reset observation instead of the terminal one.
    """
    buffer = model.replay_buffer
    assert model._intrinsic_rewards_at_rollout()
    rows = np.arange(buffer.pos)
    stored = th.as_tensor(buffer.intrinsic_rewards[rows, 0])
    observations = {key: th.as_tensor(values[rows, 0]) for key, values in buffer.observations.items()}
    next_observations = {key: th.as_tensor(values[rows, 0]) for key, values in buffer.next_observations.items()}
    expected = _fresh_intrinsic_rewards(model, observations, next_observations, observations["desired_goal"])
    th.testing.assert_close(stored, expected, rtol=1e-5, atol=1e-6)


def test_update_regresses_q_g_on_the_stored_intrinsic_rewards(model, monkeypatch):
    """The stored r_i reach Q_g's loss as its target, and V is not evaluated again (that is the point of storing)."""
    batch = _fixed_batch(model, monkeypatch, stored_rewards=True)
    assert not th.isnan(batch.intrinsic_rewards).any()
    targets = []
    original_loss = guided_sac_module.guidance_critic_loss
    monkeypatch.setattr(guided_sac_module, "guidance_critic_loss", lambda p, t: targets.append(t) or original_loss(p, t))
    evaluations = _capture(monkeypatch, "intrinsic_reward")
    model._train_low_level(64, update_index=model._n_updates)
    expected = _fresh_intrinsic_rewards(model, batch.observations, batch.next_observations, batch.pursued_goals)
    th.testing.assert_close(targets[0], batch.intrinsic_rewards)
    th.testing.assert_close(targets[0], expected, rtol=1e-5, atol=1e-6)
    assert evaluations == []


def test_stored_intrinsic_rewards_are_forgotten_when_v_changes(model, monkeypatch):
    """A NaN in the batch (a row stored before V was ready, or after pretrain() changed V) means: compute r_i from V."""
    batch = _fixed_batch(model, monkeypatch, stored_rewards=True)
    stored = batch.intrinsic_rewards.clone()
    stored[3] = float("nan")
    monkeypatch.setattr(model.replay_buffer, "sample", lambda *args, **kwargs: batch._replace(intrinsic_rewards=stored))
    evaluations = _capture(monkeypatch, "intrinsic_reward")
    model._train_low_level(64, update_index=model._n_updates)
    assert len(evaluations) == 1
    buffer = model.replay_buffer
    saved = buffer.intrinsic_rewards.copy()
    monkeypatch.setattr(model._subgoal_trainer, "pretrain", lambda *args, **kwargs: {})
    monkeypatch.setattr(model, "pretrain_steps", model.pretrain_steps + 1)  # one more offline step: V changes
    model.pretrain()
    assert np.isnan(buffer.intrinsic_rewards).all()
    buffer.intrinsic_rewards[:] = saved


def test_actor_guidance_term_reaches_the_actor_with_weight_c(model, monkeypatch):
    """Catches a detached guidance term (or one at the buffer's actions), a wrong c, and a wrong sign."""
    _fixed_batch(model, monkeypatch)
    calls: list[tuple] = []
    gradients: list[float] = []
    original = guided_sac_module.guided_actor_loss

    def recording(log_prob, min_q, guidance_value, ent_coef, guidance_coef):
        calls.append((log_prob.detach(), min_q.detach(), guidance_value.detach(), ent_coef, guidance_coef))
        grads = th.autograd.grad(guidance_value.sum(), list(model.actor.parameters()), retain_graph=True, allow_unused=True)
        gradients.append(float(sum(g.abs().sum() for g in grads if g is not None)))
        return original(log_prob, min_q, guidance_value, ent_coef, guidance_coef)

    monkeypatch.setattr(guided_sac_module, "guided_actor_loss", recording)
    model._train_low_level(64, update_index=model._n_updates)
    ((log_prob, min_q, guidance_value, ent_coef, guidance_coef),) = calls
    assert guidance_coef == pytest.approx(model.guidance_coef(model._n_updates)) and guidance_coef > 0
    assert gradients[0] > 0  # the guidance term's gradient reaches the actor's weights
    # the actor loss falls when Q_g rises: the term is subtracted, weighted by c
    base = original(log_prob, min_q, guidance_value, ent_coef, guidance_coef)
    raised = original(log_prob, min_q, guidance_value + 1.0, ent_coef, guidance_coef)
    assert (base - raised).item() == pytest.approx(guidance_coef, rel=1e-5)


def test_guidance_value_equals_q_g_at_mu_of_the_subgoal(model, monkeypatch):
    """
    The actor term is Q_g(s, g_sub, mu(s, g_sub)) (optimizer steps disabled so the weights stay those of the call).
    Catches Q_g at the sampled action a ~ pi, at the relabelled goal, or at the buffer's actions.
    """
    batch = _fixed_batch(model, monkeypatch)
    calls = _capture(monkeypatch, "guided_actor_loss")
    monkeypatch.setattr(model.actor.optimizer, "step", lambda *args, **kwargs: None)
    monkeypatch.setattr(model.guidance_critic.optimizer, "step", lambda *args, **kwargs: None)
    model._train_low_level(64, update_index=model._n_updates)
    guidance_value = calls[0][2]
    subgoal_observations = {**batch.observations, "desired_goal": batch.pursued_goals}
    with th.no_grad():
        expected = model.guidance_critic(subgoal_observations, model.actor(subgoal_observations, deterministic=True))[0]
    th.testing.assert_close(guidance_value.detach(), expected.reshape(-1))
    with th.no_grad():
        at_relabelled_goal = model.guidance_critic(batch.observations, model.actor(batch.observations, deterministic=True))[0]
        at_buffer_actions = model.guidance_critic(subgoal_observations, batch.actions)[0]
    assert not th.allclose(guidance_value.detach(), at_relabelled_goal.reshape(-1), atol=1e-5)
    assert not th.allclose(guidance_value.detach(), at_buffer_actions.reshape(-1), atol=1e-5)


def test_relabelled_goal_variant_keeps_the_earlier_behaviour(model, monkeypatch):
    """guidance_goal="relabelled_goal": r_i on the batch goal, the actor term at the sampled action."""
    monkeypatch.setattr(model, "guidance_goal", "relabelled_goal")
    batch = _fixed_batch(model, monkeypatch, stored_rewards=True)  # stored r_i are on g_sub: this variant ignores them
    rewards = _capture(monkeypatch, "intrinsic_reward")
    model._train_low_level(64, update_index=model._n_updates)
    with th.no_grad():
        value = model.value_net.value(high_level_state(batch.observations), batch.observations["desired_goal"].float())
    th.testing.assert_close(rewards[0][0], value)


def test_unknown_guidance_goal_rejected():
    with pytest.raises(ValueError, match="guidance_goal must be one of"):
        DiffSubgoal("MultiInputPolicy", make_env(), guidance_goal="env_goal", **TINY)
