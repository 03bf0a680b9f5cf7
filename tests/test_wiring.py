"""
Wiring tests (issue 14, item 2): each checks that one piece of the method reaches the place ALGORITHM.md puts it,
and is built so that the plausible slip (swapped argument, wrong goal, missing term, wrong sign, wrong coefficient)
makes it fail. The pure losses themselves are hand-checked in test_losses.py; here we check what the algorithm
feeds them and where their output goes.
"""

from __future__ import annotations

import copy
import inspect
import types

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from helpers import EPISODE_STEPS, MICRO, make_env

import sb3_diffsubgoal.diffsubgoal.guided_sac as guided_sac_module
import sb3_diffsubgoal.subgoals.trainer as trainer_module
from sb3_diffsubgoal.common.utils import high_level_state
from sb3_diffsubgoal.datasets import generate_dataset
from sb3_diffsubgoal.diffsubgoal import DiffSubgoal
from sb3_diffsubgoal.diffsubgoal.subgoal_tracking import advance_subgoals
from sb3_diffsubgoal.subgoals.diffusion import DiffusionSubgoalPolicy
from sb3_diffsubgoal.subgoals.trainer import SubgoalTrainer
from sb3_diffsubgoal.subgoals.value import GoalValueNetwork

LEARN_STEPS = 100
SUBGOAL_INTERVAL = 3
UPDATE_INDEX = 37  # guidance_decay_steps = 100: c = 1 - 0.7 * 37 / 100 = 0.741
GUIDANCE_COEF_AT_UPDATE = 1.0 - 0.7 * UPDATE_INDEX / 100


def guidance_goal(batch) -> th.Tensor:
    """
    The goal the intrinsic reward and Q_g are computed for (default ``guidance_goal="pursued_subgoal"``): the subgoal
    pursued at the stored step, not the batch's (possibly HER-relabelled) desired goal.
    """
    return batch.pursued_goals.flatten(1).float()


def guidance_observations(batch) -> dict[str, th.Tensor]:
    """The batch observations with the pursued subgoal as desired goal: what Q_g and mu(s, g_sub) see."""
    return {**batch.observations, "desired_goal": batch.pursued_goals.to(batch.observations["desired_goal"].dtype)}


def record_proposals(model: DiffSubgoal) -> list[dict]:
    """Wrap ``model._propose_subgoals``: every call appends the step, the env observation it saw and its subgoals."""
    calls: list[dict] = []
    original = model._propose_subgoals

    def propose(observation, deterministic):
        subgoals = original(observation, deterministic)
        calls.append(
            dict(step=model.num_timesteps, env_goal=np.array(observation["desired_goal"]), subgoals=np.array(subgoals))
        )
        return subgoals

    model._propose_subgoals = propose  # type: ignore[method-assign]
    return calls


def fix_batch(model: DiffSubgoal, monkeypatch):
    """
    Draw one HER batch and make every ``replay_buffer.sample`` return it, without the intrinsic rewards stored at
    rollout time, so the update computes r_i from V (tests/test_guidance.py checks the stored ones).
    """
    batch = model.replay_buffer.sample(MICRO["batch_size"])._replace(intrinsic_rewards=None)
    monkeypatch.setattr(model.replay_buffer, "sample", lambda *args, **kwargs: batch)
    return batch


def spy(monkeypatch, module, name: str, record: list, before=None):
    """Replace ``module.name`` by a wrapper that appends its arguments (and ``before(*args)``, run first) to ``record``."""
    original = getattr(module, name)
    signature = inspect.signature(original)

    def wrapper(*args, **kwargs):
        args = signature.bind(*args, **kwargs).args  # positional, in the signature's order
        record.append(dict(args=args, before=before(*args) if before is not None else None))
        return original(*args)

    monkeypatch.setattr(module, name, wrapper)
    return original


@pytest.fixture(scope="module")
def dataset():
    return generate_dataset("PointMaze_UMaze-v3", n_steps=2000, seed=0, progress_bar=False)


@pytest.fixture(scope="module")
def pretrained(dataset):
    """A pretrained model (tiny dataset) learned 100 steps, subgoals every 3 steps, every proposal recorded."""
    model = DiffSubgoal(
        "MultiInputPolicy",
        make_env(),
        **{**MICRO, "offline_dataset": dataset, "subgoal_interval": SUBGOAL_INTERVAL, "guidance_decay_steps": 100},
    )
    proposals = record_proposals(model)
    model.learn(LEARN_STEPS)
    buffer = model.replay_buffer
    stored = dict(
        desired_goal=buffer.observations["desired_goal"][:LEARN_STEPS, 0].copy(),
        next_desired_goal=buffer.next_observations["desired_goal"][:LEARN_STEPS, 0].copy(),
        ep_start=buffer.ep_start[:LEARN_STEPS, 0].copy(),
        ep_length=buffer.ep_length[:LEARN_STEPS, 0].copy(),
    )
    return model, proposals, stored


# ---------------------------------------------------------------- 1. guidance reaches the actor
def test_guidance_critic_reaches_the_actor_gradient(pretrained, monkeypatch):
    """
    The actor's gradient is d/dθ [SAC loss] - c dQ_g(s, g_sub, mu(s, g_sub))/dθ with c the schedule at this update.
    Catches: Q_g evaluated at the buffer's actions or detached (no path to θ), the term dropped or added with
    the wrong sign, c taken from another step of the schedule.
    """
    model, *_ = pretrained
    batch = fix_batch(model, monkeypatch)
    actor_params = list(model.actor.parameters())

    def gradients(*args):
        log_prob, q_value, guidance_value, ent_coef, _ = args
        assert guidance_value.requires_grad, "Q_g(s, g_sub, mu) is detached from the actor"
        subgoal_observations = guidance_observations(batch)
        mean_actions = model.actor(subgoal_observations, deterministic=True)
        recomputed = model.guidance_critic(subgoal_observations, mean_actions)[0].reshape(-1).detach()
        d_guidance = th.autograd.grad(guidance_value.mean(), actor_params, retain_graph=True, allow_unused=True)
        d_sac = th.autograd.grad((ent_coef * log_prob - q_value).mean(), actor_params, retain_graph=True, allow_unused=True)
        zeros = [th.zeros_like(p) for p in actor_params]
        return dict(
            recomputed=recomputed,
            d_guidance=[g if g is not None else z for g, z in zip(d_guidance, zeros, strict=True)],
            d_sac=[g if g is not None else z for g, z in zip(d_sac, zeros, strict=True)],
        )

    calls: list = []
    spy(monkeypatch, guided_sac_module, "guided_actor_loss", calls, before=gradients)
    actor_grads: list = []
    original_step = model.actor.optimizer.step

    def step(*args, **kwargs):
        actor_grads.append([p.grad.clone() if p.grad is not None else th.zeros_like(p) for p in actor_params])
        return original_step(*args, **kwargs)

    monkeypatch.setattr(model.actor.optimizer, "step", step)

    model._train_low_level(MICRO["batch_size"], update_index=UPDATE_INDEX)

    assert len(calls) == 1 and len(actor_grads) == 1
    (_, _, guidance_value, _, guidance_coef), info = calls[0]["args"], calls[0]["before"]
    th.testing.assert_close(guidance_value.detach(), info["recomputed"])
    assert guidance_coef == pytest.approx(GUIDANCE_COEF_AT_UPDATE) and guidance_coef == pytest.approx(
        model.guidance_coef(UPDATE_INDEX)
    )
    guidance_norm = sum(g.abs().sum() for g in info["d_guidance"]).item()
    assert guidance_norm > 1e-3, "dQ_g(s, g_sub, mu)/dθ is zero: Q_g does not depend on the actor"
    for actual, d_sac, d_guidance in zip(actor_grads[0], info["d_sac"], info["d_guidance"], strict=True):
        th.testing.assert_close(actual, d_sac - guidance_coef * d_guidance, rtol=1e-4, atol=1e-6)
    # and the guidance term is not negligible next to the tolerance: dropping it would fail the check above
    assert guidance_coef * guidance_norm > 1e-2


# ---------------------------------------------------------------- 2. intrinsic reward: order and goal
def test_intrinsic_reward_order_and_goal(pretrained, monkeypatch):
    """
    Q_g(s, g, a) regresses r_i = 2 sigma(V̄(s', g) - V̄(s, g)) - 1 at the buffer's action, with g = ``guidance_goal``.
    Catches: V̄(s) and V̄(s') swapped (guidance flipped), the wrong goal (env goal, achieved goal, next state's),
    Q_g regressed at the policy's actions instead of the stored ones.
    """
    model, *_ = pretrained
    batch = fix_batch(model, monkeypatch)
    rewards: list = []
    spy(monkeypatch, guided_sac_module, "intrinsic_reward", rewards)
    regressions: list = []
    spy(
        monkeypatch,
        guided_sac_module,
        "guidance_critic_loss",
        regressions,
        before=lambda *args: model.guidance_critic(guidance_observations(batch), batch.actions)[0].reshape(-1).detach(),
    )
    model._train_low_level(MICRO["batch_size"], update_index=UPDATE_INDEX)

    goal = guidance_goal(batch)
    with th.no_grad():
        value = model.value_net.value(high_level_state(batch.observations), goal)
        next_value = model.value_net.value(high_level_state(batch.next_observations), goal)
    assert (value - next_value).abs().max() > 1e-3, "V̄(s, g) = V̄(s', g): the order check would be vacuous"
    assert len(rewards) == 1
    passed_value, passed_next_value = rewards[0]["args"]
    th.testing.assert_close(passed_value, value)  # first argument: V̄(s, g)
    th.testing.assert_close(passed_next_value, next_value)  # second argument: V̄(s', g)

    assert len(regressions) == 1
    predicted, target = regressions[0]["args"]
    th.testing.assert_close(target, 2 * th.sigmoid(next_value - value) - 1)
    th.testing.assert_close(predicted.detach(), regressions[0]["before"])


# ---------------------------------------------------------------- 3. the buffer stores the subgoal
def current_subgoals(proposals: list[dict], n_steps: int) -> tuple[np.ndarray, np.ndarray]:
    """Subgoal pursued and env goal at each step 0..n_steps-1 (one env), from the recorded proposals."""
    by_step = {call["step"]: call for call in proposals}
    subgoals, env_goals = [], []
    for step in range(n_steps):
        if step in by_step:
            subgoal, env_goal = by_step[step]["subgoals"][0], by_step[step]["env_goal"][0]
        subgoals.append(subgoal)
        env_goals.append(env_goal)
    return np.array(subgoals), np.array(env_goals)


def test_buffer_stores_the_subgoal_as_desired_goal(pretrained):
    """
    Every stored transition (observation and next observation, the terminal one included) carries the subgoal
    pursued at that step as ``desired_goal``. Catches: the env goal stored, a fresh proposal stored instead of the
    one acted on, the terminal observation of an episode left with the env goal.
    """
    _, proposals, stored = pretrained
    subgoals, env_goals = current_subgoals(proposals, LEARN_STEPS)
    assert np.linalg.norm(subgoals - env_goals, axis=1).min() > 1e-3, "subgoals equal the env goal: test is vacuous"
    np.testing.assert_allclose(stored["desired_goal"], subgoals, atol=1e-6)
    np.testing.assert_allclose(stored["next_desired_goal"], subgoals, atol=1e-6)
    # the last transition of the first episode: next observation = terminal observation
    last = int(stored["ep_start"][0] + stored["ep_length"][0] - 1)
    assert stored["ep_length"][0] > 0 and last < LEARN_STEPS - 1
    np.testing.assert_allclose(stored["next_desired_goal"][last], subgoals[last], atol=1e-6)
    assert not np.allclose(stored["next_desired_goal"][last], env_goals[last])


def test_without_subgoals_the_low_level_pursues_the_env_goal_and_is_still_guided(dataset, monkeypatch):
    """
    ``use_subgoals=False`` (the paper's "no subgoals" ablation): after pretraining, the buffer holds the env's goal as
    ``desired_goal``, ``predict_subgoal`` returns it, and the low-level updates still train the guidance critic.
    """
    model = DiffSubgoal("MultiInputPolicy", make_env(), **{**MICRO, "offline_dataset": dataset, "use_subgoals": False})
    guided = []
    original = DiffSubgoal._guidance_observations
    monkeypatch.setattr(DiffSubgoal, "_guidance_observations", lambda self, data: guided.append(1) or original(self, data))
    proposals = record_proposals(model)  # subgoal_interval 1: one call per step, with the env goal it saw
    model.learn(LEARN_STEPS)
    assert model._subgoals_ready() and guided, "the guidance critic did not train"
    env_goals = np.concatenate([call["env_goal"] for call in proposals])
    assert len(env_goals) == LEARN_STEPS and len(np.unique(env_goals, axis=0)) > 1  # more than one episode's goal
    buffer = model.replay_buffer
    np.testing.assert_allclose(buffer.observations["desired_goal"][:LEARN_STEPS, 0], env_goals, atol=1e-6)
    obs, _ = make_env().reset(seed=5)
    np.testing.assert_allclose(model.predict_subgoal(obs), obs["desired_goal"])
    # the same model with subgoals on proposes something else
    model.use_subgoals = True
    assert not np.allclose(model.predict_subgoal(obs), obs["desired_goal"])


# ---------------------------------------------------------------- 4. RND enters the critic target
class _TargetCaptured(Exception):
    pass


def critic_target(model: DiffSubgoal, monkeypatch, bonus) -> tuple[th.Tensor, list]:
    """
    Run ``_train_low_level`` up to the SAC critic loss with ``model.rnd.bonus`` replaced by ``bonus(x, real)``;
    return the critic target and the bonuses used. The RNG, alpha and its optimizer are reset, so two calls differ
    by the bonus alone.
    """
    used: list = []
    real_bonus = type(model.rnd).bonus

    def patched_bonus(x):
        value = bonus(x, real_bonus(model.rnd, x))
        used.append(value)
        return value

    targets: list = []

    def mse_loss(current, target):
        targets.append(target.detach().clone())
        raise _TargetCaptured

    log_ent_coef = model.log_ent_coef.detach().clone()
    ent_state = copy.deepcopy(model.ent_coef_optimizer.state_dict())
    monkeypatch.setattr(model.rnd, "bonus", patched_bonus)
    monkeypatch.setattr(guided_sac_module, "F", types.SimpleNamespace(mse_loss=mse_loss))
    th.manual_seed(0)
    with pytest.raises(_TargetCaptured):
        model._train_low_level(MICRO["batch_size"], update_index=UPDATE_INDEX)
    with th.no_grad():
        model.log_ent_coef.copy_(log_ent_coef)
    model.ent_coef_optimizer.load_state_dict(ent_state)
    monkeypatch.undo()
    return targets[0], used


def test_rnd_bonus_enters_the_critic_target(pretrained, monkeypatch):
    """
    y = r + rnd_coef * bonus + gamma (1 - d) (...): the critic target moves by exactly rnd_coef times the bonus.
    Catches: bonus computed but not added, added with another coefficient, added to the actor loss instead.
    """
    model, *_ = pretrained
    batch = model.replay_buffer.sample(MICRO["batch_size"])
    rnd_coef = 0.5

    def run(bonus):
        monkeypatch.setattr(model, "rnd_coef", rnd_coef)
        monkeypatch.setattr(model.replay_buffer, "sample", lambda *args, **kwargs: batch)
        return critic_target(model, monkeypatch, bonus)

    with_real, (real,) = run(lambda x, value: value)
    without, _ = run(lambda x, value: th.zeros_like(value))
    with_one, _ = run(lambda x, value: th.ones_like(value))
    assert real.abs().min() > 1e-4
    th.testing.assert_close(with_real - without, rnd_coef * real.reshape(-1, 1))
    th.testing.assert_close(with_one - without, th.full_like(without, rnd_coef))
    # rnd_coef = 0 switches it off: the bonus is not even computed
    monkeypatch.setattr(model.replay_buffer, "sample", lambda *args, **kwargs: batch)
    off, used = critic_target(model, monkeypatch, lambda x, value: th.ones_like(value))
    assert used == []
    th.testing.assert_close(off, without)


def test_failure_terminations_are_absorbing_in_both_critics(pretrained, monkeypatch):
    """
    failure_terminations=True: at the rows the buffer marks as failures the SAC target bootstraps from
    -1 / (1 - gamma) and Q_g regresses r_i = -1; the other rows keep their targets, and the default ignores the
    failures. Catches: the mask inverted or ignored, the value of never reaching taken as 0 (a termination's usual
    value, which would pay the agent for failing), r_i left at V's progress on a failure.
    """
    model, *_ = pretrained
    batch = fix_batch(model, monkeypatch)
    failures = th.zeros_like(batch.dones)
    failures[::3] = 1.0
    batch = batch._replace(failures=failures)
    assert (batch.dones[::3] == 0).any(), "no unreached row among the failures: the test would be vacuous"
    monkeypatch.setattr(model, "rnd_coef", 0.0)

    def target(enabled: bool) -> th.Tensor:
        monkeypatch.setattr(model, "failure_terminations", enabled)
        monkeypatch.setattr(model.replay_buffer, "sample", lambda *args, **kwargs: batch)
        return critic_target(model, monkeypatch, lambda x, value: value)[0]

    ignored, absorbing = target(False), target(True)
    failed = failures.bool()
    th.testing.assert_close(absorbing[~failed], ignored[~failed])
    never_reaching = batch.rewards + (1 - batch.dones) * model.gamma * (-1.0 / (1.0 - model.gamma))
    th.testing.assert_close(absorbing[failed], never_reaching[failed])
    assert not th.allclose(absorbing[failed], ignored[failed])

    regressions: list = []
    monkeypatch.setattr(model, "failure_terminations", True)
    monkeypatch.setattr(model.replay_buffer, "sample", lambda *args, **kwargs: batch)
    spy(monkeypatch, guided_sac_module, "guidance_critic_loss", regressions)
    model._train_low_level(MICRO["batch_size"], update_index=UPDATE_INDEX)
    goal = guidance_goal(batch)
    with th.no_grad():
        progress = model.value_net.value(high_level_state(batch.next_observations), goal) - model.value_net.value(
            high_level_state(batch.observations), goal
        )
    (_, reward_i), *_ = [record["args"] for record in regressions]
    expected = th.where(failed.reshape(-1), th.full_like(progress, -1.0), 2 * th.sigmoid(progress) - 1)
    th.testing.assert_close(reward_i, expected)


class _TerminateEveryOtherEpisode(gym.Wrapper):
    """Terminates the 1st, 3rd, ... episode at its ``step``-th step without success (as TerminateWhenFlipped would);
    the others run to the time limit."""

    def __init__(self, env: gym.Env, step: int) -> None:
        super().__init__(env)
        self.step_at, self.n_steps, self.n_episodes = step, 0, 0

    def reset(self, **kwargs):
        self.n_steps, self.n_episodes = 0, self.n_episodes + 1
        return self.env.reset(**kwargs)

    def step(self, action):
        observation, reward, terminated, truncated, info = self.env.step(action)
        self.n_steps += 1
        fails = self.n_episodes % 2 == 1 and self.n_steps == self.step_at
        return observation, reward, terminated or fails, truncated, info


def test_failed_terminations_reach_the_buffer_from_learn():
    """
    An env's termination without success, through SB3's VecEnv and DiffSubgoal's rollout, is recorded as a failure
    in the buffer row of that step; a time-limit end is not. Catches: the buffer fed the truncation flags, the
    rollout's infos without the env's, the record one row off.
    """
    half = EPISODE_STEPS // 2
    env = _TerminateEveryOtherEpisode(make_env(), step=half)
    model = DiffSubgoal("MultiInputPolicy", env, **{**MICRO, "failure_terminations": True}).learn(2 * EPISODE_STEPS)
    buffer = model.replay_buffer
    ends = np.flatnonzero(buffer.dones[: 2 * EPISODE_STEPS, 0])
    # no success in these steps: episodes end at 25 (terminated), 25 + 50 (time limit), 25 + 50 + 25 (terminated)
    np.testing.assert_array_equal(ends, [half - 1, half + EPISODE_STEPS - 1, 2 * EPISODE_STEPS - 1])
    np.testing.assert_array_equal(np.flatnonzero(buffer.failed_terminations[: 2 * EPISODE_STEPS, 0]), ends[[0, 2]])
    assert buffer.timeouts[ends, 0].tolist() == [0, 1, 0]


# ---------------------------------------------------------------- 5. no dataset: env goal, then diffusion subgoals
def test_no_dataset_switches_to_diffusion_subgoals(monkeypatch):
    """
    Without dataset the subgoal is the env goal until ``min_online_subgoal_updates`` online updates of pi_h, then
    pi_h's proposal. Catches: never switching (readiness tied to pretraining only), switching one update late or
    early, diffusion subgoals from an untrained pi_h at the start.
    """
    model = DiffSubgoal("MultiInputPolicy", make_env(), **MICRO)
    model.min_online_subgoal_updates = 5  # type: ignore[misc]
    env = make_env()
    observation, _ = env.reset(seed=1)
    env_goal = observation["desired_goal"].astype(np.float32)
    np.testing.assert_array_equal(model.predict_subgoal(observation), env_goal)

    model.learn(60)
    assert not model._pretrained and model._n_subgoal_updates >= 5
    expected = model.subgoal_policy.predict_subgoal(
        th.as_tensor(high_level_state({k: v[None] for k, v in observation.items()})).float(),
        th.as_tensor(env_goal[None]),
        n_samples=model.n_subgoal_samples,
        generator=th.Generator().manual_seed(model.subgoal_seed),
    )[0].numpy()
    assert np.linalg.norm(expected - env_goal) > 1e-3
    np.testing.assert_allclose(model.predict_subgoal(observation), expected, atol=1e-6)
    # the threshold is exact
    monkeypatch.setattr(model, "_n_subgoal_updates", 4)
    np.testing.assert_array_equal(model.predict_subgoal(observation), env_goal)
    monkeypatch.setattr(model, "_n_subgoal_updates", 5)
    np.testing.assert_allclose(model.predict_subgoal(observation), expected, atol=1e-6)
    env.close()


# ---------------------------------------------------------------- 6. refresh every subgoal_interval
def test_advance_subgoals_refreshes_every_interval_and_at_episode_starts():
    """
    Interval 3, three envs, episodes starting mid-way: each env gets a new subgoal at its episode start and then
    every 3 steps, the others keep theirs. Catches: ``>`` for ``>=`` (every 4 steps), episode starts ignored, the
    age restarted at 0, every env refreshed when one needs it, subgoals of other envs overwritten.
    """
    episode_starts = {4: [1], 5: [0], 6: [2]}  # env 2 starts at a step where it is refreshed anyway
    expected_refreshes = {0: [0, 1, 2], 3: [0, 1, 2], 4: [1], 5: [0], 6: [2], 7: [1], 8: [0], 9: [2]}
    # step at which each env's current subgoal was proposed, after each step
    expected_last = [[0, 0, 0]] * 3 + [[3, 3, 3], [3, 4, 3], [5, 4, 3], [5, 4, 6], [5, 7, 6], [8, 7, 6], [8, 7, 9]]
    observation = {
        "observation": np.arange(3, dtype=np.float64).reshape(3, 1),  # env index
        "achieved_goal": np.zeros((3, 2)),
        "desired_goal": np.zeros((3, 2)),
    }
    calls: dict[int, list[int]] = {}
    step = 0

    def propose(rows, deterministic):
        assert deterministic
        envs = rows["observation"][:, 0].astype(int)
        calls.setdefault(step, []).extend(envs.tolist())
        return np.stack([np.full(len(envs), step), envs], axis=1).astype(np.float32)  # subgoal = (step, env)

    state = None
    for step in range(10):
        starts = np.isin(np.arange(3), episode_starts.get(step, []))
        state = advance_subgoals(observation, state, starts, 3, propose, True)
        np.testing.assert_array_equal(state[0], np.stack([expected_last[step], np.arange(3)], axis=1), err_msg=f"step {step}")
    assert calls == expected_refreshes


def test_learn_proposes_every_subgoal_interval_steps(pretrained):
    """
    During ``learn`` with ``subgoal_interval=3``, ``_propose_subgoals`` runs at each episode start and every 3 steps
    after it. Catches: proposals every step regardless of the interval, no refresh at episode starts (the age
    carried over from the last episode).
    """
    _, proposals, stored = pretrained
    episode_starts = stored["ep_start"]
    expected = [step for step in range(LEARN_STEPS) if (step - episode_starts[step]) % SUBGOAL_INTERVAL == 0]
    assert len(set(episode_starts.tolist())) >= 2
    assert [call["step"] for call in proposals] == expected


# ---------------------------------------------------------------- 7. sign of the advantage weighting
def test_subgoal_advantage_sign_and_weights():
    """
    The advantage-weighted term gets Ã = V̄(subgoal_state, g) - V̄(state, g) and weights min(exp(beta Ã), 100)
    per row (read off its gradient). Catches: Ã reversed, exp(-beta Ã), the temperature ignored, the value target
    instead of V.
    """
    th.manual_seed(0)
    state_dim, goal_dim, batch_size = 3, 2, 16
    value_net, value_target = GoalValueNetwork(state_dim, goal_dim, (16,)), GoalValueNetwork(state_dim, goal_dim, (16,))
    policy = DiffusionSubgoalPolicy(state_dim, goal_dim, (16,))
    trainer = SubgoalTrainer(
        value_net,
        value_target,
        th.optim.Adam(value_net.parameters()),
        policy,
        th.optim.Adam(policy.parameters()),
        gamma=0.99,
        expectile=0.7,
        tau=0.005,
        subgoal_steps=3,
        awr_temperature=0.5,
        subgoal_loss_weight=1.0,
        device=th.device("cpu"),
    )
    rng = np.random.default_rng(0)
    batch = {
        "state": rng.normal(size=(batch_size, state_dim)).astype(np.float32),
        "goal": rng.normal(size=(batch_size, goal_dim)).astype(np.float32),
        "subgoal": rng.normal(size=(batch_size, goal_dim)).astype(np.float32),
        "subgoal_state": 3 * rng.normal(size=(batch_size, state_dim)).astype(np.float32),
    }
    calls: list = []
    with pytest.MonkeyPatch.context() as monkeypatch:
        original = spy(monkeypatch, trainer_module, "advantage_weighted_subgoal_loss", calls)
        trainer.train_subgoal(batch)
    data = {key: th.as_tensor(value) for key, value in batch.items()}
    with th.no_grad():
        expected = value_net.value(data["subgoal_state"], data["goal"]) - value_net.value(data["state"], data["goal"])
    assert expected.abs().min() > 1e-3
    sampled, target, advantage, temperature = calls[0]["args"]
    th.testing.assert_close(advantage, expected)
    th.testing.assert_close(target, policy.goal_normalizer(data["subgoal"]))
    assert temperature == 0.5

    def weights(advantage: th.Tensor, temperature: float) -> th.Tensor:
        """Per-row weights of the loss, from its gradient 2 w (x - t) / B with respect to the sample x."""
        x = sampled.detach()[: len(advantage)].clone().requires_grad_(True)
        t = target[: len(advantage)]
        original(x, t, advantage, temperature).backward()
        return (x.grad / (2 * (x - t).detach() / len(advantage))).mean(dim=1)

    th.testing.assert_close(weights(advantage, 0.5), th.exp(0.5 * advantage), rtol=1e-4, atol=1e-6)
    graded = th.tensor([-3.0, 0.0, 2.0, 10.0])
    capped = th.tensor([np.exp(-3.0), 1.0, np.exp(2.0), 100.0], dtype=th.float32)  # min(exp(beta A), 100)
    th.testing.assert_close(weights(graded, 1.0), capped, rtol=1e-4, atol=1e-6)


# ---------------------------------------------------------------- 8. the reverse DDPM step
def reference_betas(n_steps: int = 5, beta_min: float = 0.1, beta_max: float = 10.0) -> np.ndarray:
    """Eq. 12 of ALGORITHM.md, by hand."""
    i = np.arange(1, n_steps + 1)
    return 1 - np.exp(-beta_min / n_steps - 0.5 * (beta_max - beta_min) * (2 * i - 1) / n_steps**2)


def reference_chain(noise: np.ndarray, predict_noise) -> np.ndarray:
    """
    x_N = noise[0]; for i = N..1: x_{i-1} = (x_i - beta_i / sqrt(1 - alpha_bar_i) eps(x_i, i)) / sqrt(alpha_i)
    + sigma_i z, sigma_i^2 = beta_i (1 - alpha_bar_{i-1}) / (1 - alpha_bar_i), z = noise[N - i + 1], none at i = 1.
    ``predict_noise(x, i)`` takes the diffusion step i (1-based).
    """
    betas = reference_betas(len(noise))
    alphas = 1 - betas
    alpha_bars = np.cumprod(alphas)
    n_steps = len(betas)
    x = noise[0].astype(np.float64)
    for reverse_step, i in enumerate(range(n_steps, 0, -1), start=1):
        beta, alpha, alpha_bar = betas[i - 1], alphas[i - 1], alpha_bars[i - 1]
        x = (x - beta / np.sqrt(1 - alpha_bar) * predict_noise(x, i)) / np.sqrt(alpha)
        if i > 1:
            sigma = np.sqrt(beta * (1 - alpha_bars[i - 2]) / (1 - alpha_bar))
            x = x + sigma * noise[reverse_step]
    return x


def test_denoising_step_coefficients():
    """
    ``sample_normalized`` with fixed draws against the reverse chain computed by hand (numpy), first with a constant
    noise prediction, then with the real network queried at the documented step index. Catches: sqrt(beta) for the
    posterior sigma, alpha_bar for alpha, noise added at the last step, draws used in another order, the step
    index off by one.
    """
    np.testing.assert_allclose(reference_betas(), [0.196, 0.459, 0.636, 0.755, 0.835], atol=1e-3)
    th.manual_seed(0)
    policy = DiffusionSubgoalPolicy(3, 2, (8,))
    rng = np.random.default_rng(0)
    condition = th.as_tensor(rng.normal(size=(4, 5)), dtype=th.float32)
    noise = rng.normal(size=(5, 4, 2)).astype(np.float32)

    # the real network, queried at step index i - 1 for diffusion step i
    def network(x, i):
        step = th.full((len(x),), i - 1, dtype=th.long)
        with th.no_grad():
            return policy.predict_noise(th.as_tensor(x, dtype=th.float32), step, condition).double().numpy()

    with th.no_grad():
        sample = policy.sample_normalized(condition, noise=th.as_tensor(noise)).numpy()
    np.testing.assert_allclose(sample, reference_chain(noise, network), rtol=1e-4, atol=1e-4)

    # a constant prediction eps = (0.3, -0.7): pure arithmetic of the schedule
    last = policy.noise_predictor[-1]
    with th.no_grad():
        last.weight.zero_()
        last.bias.copy_(th.tensor([0.3, -0.7]))
        sample = policy.sample_normalized(condition, noise=th.as_tensor(noise)).numpy()
    np.testing.assert_allclose(sample, reference_chain(noise, lambda x, i: np.array([0.3, -0.7])), rtol=1e-5, atol=1e-5)


# ---------------------------------------------------------------- 8. the training step's bookkeeping
@pytest.fixture(scope="module")
def online_model():
    """No dataset (online V and pi_h training), 60 steps: one finished episode, the store holds its trajectory."""
    model = DiffSubgoal("MultiInputPolicy", make_env(), **MICRO)
    model.learn(60)
    assert model.replay_buffer.trajectories.n_states > 0 and model.online_subgoal_training
    return model


def stub_updates(model: DiffSubgoal, monkeypatch) -> tuple[list[int], list[int]]:
    """Replace the two update functions of ``train``: each returns a metric and records its call."""
    low_level: list[int] = []
    subgoal: list[int] = []

    def train_low_level(batch_size, update_index):
        low_level.append(update_index)
        return {"update_index": float(update_index)}

    def train_subgoal_models(batch_size):
        subgoal.append(len(low_level))
        return {"subgoal_call": float(len(subgoal))}

    monkeypatch.setattr(model, "_train_low_level", train_low_level)
    monkeypatch.setattr(model, "_train_subgoal_models", train_subgoal_models)
    return low_level, subgoal


def test_train_numbers_the_updates_and_logs_their_mean_metrics(online_model, monkeypatch):
    """
    ``train(k)`` runs k low-level updates numbered on from ``_n_updates`` (the guidance schedule and the target
    updates read that number), adds k to it and logs each metric's mean over the k updates. Catches: the index
    counted down, ``_n_updates`` reset or decremented, the metrics or the update count logged under another name.
    """
    model = online_model
    low_level, subgoal = stub_updates(model, monkeypatch)
    monkeypatch.setattr(model, "_n_updates", 40)
    model.train(3, batch_size=8)
    model.train(2, batch_size=8)
    assert low_level == [40, 41, 42, 43, 44]
    assert model._n_updates == 45
    logged = model.logger.name_to_value
    assert logged["train/n_updates"] == 45
    assert logged["train/update_index"] == pytest.approx(43.5)  # mean over the last call's two updates
    assert logged["train/subgoal_call"] == pytest.approx(4.5)
    assert subgoal == [1, 2, 3, 4, 5]  # online V and pi_h step after each low-level update


def test_train_steps_the_subgoal_models_only_online_and_with_data(online_model, monkeypatch):
    """Catches V and pi_h trained online without ``online_subgoal_training``, or on an empty trajectory store."""
    model = online_model
    _, subgoal = stub_updates(model, monkeypatch)
    monkeypatch.setattr(model, "online_subgoal_training", False)
    model.train(2, batch_size=8)
    assert subgoal == []
    monkeypatch.setattr(model, "online_subgoal_training", True)
    monkeypatch.setattr(model.replay_buffer.trajectories, "n_states", 0)
    model.train(2, batch_size=8)
    assert subgoal == []


def test_online_subgoal_updates_refit_the_normalizers_every_interval(online_model, monkeypatch):
    """
    Online, the input statistics of V and pi_h are refit from the store at the first update and then every
    ``normalizer_refit_interval`` updates, before that update's step. Catches: ``/`` for ``%``, the refit on every
    other update, the counter stepping by 2.
    """
    model = online_model
    refits: list[int] = []
    steps: list[int] = []
    monkeypatch.setattr(model, "_n_subgoal_updates", 0)
    monkeypatch.setattr(model, "normalizer_refit_interval", 3)
    trainer = model._subgoal_trainer

    def fit_normalizers(store):
        assert store is model.replay_buffer.trajectories
        refits.append(model._n_subgoal_updates)

    def train_step(source, batch_size):
        assert source is model.replay_buffer and batch_size == 8
        steps.append(model._n_subgoal_updates)
        return {"value_loss": 0.0}

    monkeypatch.setattr(trainer, "fit_normalizers", fit_normalizers)
    monkeypatch.setattr(trainer, "train_step", train_step)
    for _ in range(7):
        assert model._train_subgoal_models(8) == {"value_loss": 0.0}
    assert refits == [0, 3, 6]
    assert steps == [1, 2, 3, 4, 5, 6, 7]
    assert model._n_subgoal_updates == 7


def test_train_schedules_every_learning_rate_and_keeps_a_fixed_alpha():
    """
    The learning-rate schedule reaches all optimizers, the entropy coefficient's included; with a fixed ``ent_coef``
    there is no entropy optimizer and alpha stays put. Catches: the entropy optimizer left out of the schedule (or
    a missing one added to it), the fixed alpha branch of ``_entropy_coef``.
    """
    model = DiffSubgoal("MultiInputPolicy", make_env(), **{**MICRO, "learning_rate": lambda progress: 1e-3 * progress})
    model.learn(60)
    model._current_progress_remaining = 0.25
    model.train(1, batch_size=8)
    optimizers = [model.actor.optimizer, model.critic.optimizer, model.guidance_critic.optimizer, model.ent_coef_optimizer]
    for optimizer in optimizers:
        assert optimizer.param_groups[0]["lr"] == pytest.approx(2.5e-4)

    fixed = DiffSubgoal("MultiInputPolicy", make_env(), **{**MICRO, "ent_coef": 0.1})
    fixed.learn(60)
    assert fixed.ent_coef_optimizer is None
    fixed.train(2, batch_size=8)
    assert fixed.logger.name_to_value["train/ent_coef"] == pytest.approx(0.1)
    assert "train/ent_coef_loss" not in fixed.logger.name_to_value


def test_rnd_predictor_learns_on_the_bonus_inputs(online_model, monkeypatch):
    """
    With ``rnd_coef > 0`` each low-level update takes one RND step on the same (s', a) the bonus is computed on and
    reports its loss and the mean bonus. Catches: the RND predictor never trained, trained on (s, a), the metrics
    replaced or dropped.
    """
    model = online_model
    batch = model.replay_buffer.sample(MICRO["batch_size"])
    monkeypatch.setattr(model.replay_buffer, "sample", lambda *args, **kwargs: batch)
    monkeypatch.setattr(model, "rnd_coef", 0.5)
    expected_input = th.cat([batch.next_observations["observation"].flatten(1).float(), batch.actions], dim=1)
    bonus = model.rnd.bonus(expected_input)
    updates: list = []
    real_update = model.rnd.update

    def update(x):
        updates.append(x.clone())
        return real_update(x)

    monkeypatch.setattr(model.rnd, "update", update)
    trainable = [p for p in model.rnd.parameters() if p.requires_grad]
    predictor = [p.clone() for p in trainable]
    metrics = model._train_low_level(MICRO["batch_size"], update_index=1)
    assert len(updates) == 1
    th.testing.assert_close(updates[0], expected_input)
    assert any(not th.equal(a, b) for a, b in zip(predictor, trainable, strict=True))
    assert np.isfinite(metrics["rnd_loss"]) and metrics["rnd_loss"] > 0
    assert metrics["rnd_bonus"] == pytest.approx(bonus.mean().item(), rel=1e-5)


def test_guidance_coef_defaults_to_the_update_count(online_model, monkeypatch):
    """``guidance_coef()`` is c at ``_n_updates``. Catches the default ignored (the schedule read at ``None``)."""
    model = online_model
    monkeypatch.setattr(model, "guidance_decay_steps", 100)
    monkeypatch.setattr(model, "_n_updates", UPDATE_INDEX)
    assert model.guidance_coef() == pytest.approx(GUIDANCE_COEF_AT_UPDATE)
    assert model.guidance_coef(0) == pytest.approx(1.0)


def test_critic_target_is_the_soft_bellman_backup(online_model, monkeypatch):
    """
    y = r + gamma (1 - d) (min_k Q_target,k(s', g, a') - alpha log pi(a' | s', g)), a' ~ pi(. | s', g), checked
    against the target networks queried by hand at the a' the update drew. Catches: the argmin index for the min,
    max for min, the online critics in the target, the entropy term's sign or the bootstrap mask.
    """
    model = online_model
    batch = model.replay_buffer.sample(MICRO["batch_size"])
    monkeypatch.setattr(model.replay_buffer, "sample", lambda *args, **kwargs: batch)
    monkeypatch.setattr(model, "rnd_coef", 0.0)
    draws: list = []
    real_action_log_prob = model.actor.action_log_prob

    def action_log_prob(observation):
        actions, log_prob = real_action_log_prob(observation)
        draws.append((observation, actions.detach().clone(), log_prob.detach().clone()))
        return actions, log_prob

    monkeypatch.setattr(model.actor, "action_log_prob", action_log_prob)
    alpha = th.exp(model.log_ent_coef.detach()).item()
    target, _ = critic_target(model, monkeypatch, lambda x, value: value)
    next_observation, next_actions, next_log_prob = draws[1]
    assert next_observation is batch.next_observations
    with th.no_grad():
        next_q = th.cat(model.critic_target(batch.next_observations, next_actions), dim=1).min(dim=1, keepdim=True).values
    expected = batch.rewards + (1 - batch.dones) * model.gamma * (next_q - alpha * next_log_prob.reshape(-1, 1))
    th.testing.assert_close(target, expected)
