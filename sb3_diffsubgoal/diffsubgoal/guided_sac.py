"""
The low level of DiffSubgoal: SAC on HER-relabelled goal-reaching rewards, whose actor is also guided by a critic of
the intrinsic reward of the pursued subgoal (paper Eq. 13), with an optional RND bonus in the critic target (Eq. 15).
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

import torch as th
from stable_baselines3 import SAC
from stable_baselines3.common.distributions import SquashedDiagGaussianDistribution
from stable_baselines3.common.policies import ContinuousCritic
from torch.nn import functional as F

from sb3_diffsubgoal.common.buffers import DiffSubgoalHerReplayBuffer, GoalReplayBufferSamples
from sb3_diffsubgoal.common.rnd import RND
from sb3_diffsubgoal.common.utils import fused_polyak_update, high_level_state, linear_schedule_value
from sb3_diffsubgoal.diffsubgoal.losses import guidance_critic_loss, guided_actor_loss, intrinsic_reward
from sb3_diffsubgoal.subgoals.value import GoalValueNetwork


@contextmanager
def _frozen(network: th.nn.Module) -> Iterator[None]:
    """No weight gradients for ``network`` inside the block (inputs still get theirs): SAC's actor loss does not
    train the critics, so computing their weight gradients there is wasted work."""
    parameters = [parameter for parameter in network.parameters() if parameter.requires_grad]
    for parameter in parameters:
        parameter.requires_grad_(False)
    try:
        yield
    finally:
        for parameter in parameters:
            parameter.requires_grad_(True)


class GuidedSAC(SAC):
    """
    SAC whose update also trains the guidance critic Q_g(s, g_sub, a) on the intrinsic reward
    ``2 sigma(V̄(s', g_sub) - V̄(s, g_sub)) - 1`` and adds ``c Q_g(s, g_sub, mu(s, g_sub))`` to the actor's objective.
    The base of :class:`~sb3_diffsubgoal.DiffSubgoal`, which provides V, the subgoals and the attributes declared
    here; it is not meant to be used alone.
    """

    guidance_critic: ContinuousCritic
    value_net: GoalValueNetwork
    rnd: RND
    replay_buffer: DiffSubgoalHerReplayBuffer  # type: ignore[assignment]
    rnd_coef: float
    guidance_goal: str
    guidance_coef_start: float
    guidance_coef_end: float
    guidance_decay_steps: int
    online_subgoal_training: bool
    failure_terminations: bool

    def _subgoals_ready(self) -> bool:
        """Whether the high level proposes subgoals (before, the env goal is the subgoal and there is no guidance)."""
        raise NotImplementedError

    def guidance_coef(self, update_index: int | None = None) -> float:
        """
        Weight c of the guidance critic, decaying linearly over ``guidance_decay_steps`` updates.

        :param update_index: Update at which to evaluate the schedule (default: the number of updates so far)
        :return: c
        """
        step = self._n_updates if update_index is None else update_index
        return linear_schedule_value(self.guidance_coef_start, self.guidance_coef_end, self.guidance_decay_steps, step)

    def _intrinsic_rewards_at_rollout(self) -> bool:
        """
        Whether r_i is computed once, when a transition is stored, instead of at every update that samples it: when
        it is computed on the pursued subgoal (stored with the row) with a V that no longer trains, the two are the
        same number, and one V forward per env step replaces one per update over the whole batch.
        """
        return self.guidance_goal == "pursued_subgoal" and not self.online_subgoal_training and self._subgoals_ready()

    def _intrinsic_reward(self, observations: dict[str, th.Tensor], next_observations: dict[str, th.Tensor]) -> th.Tensor:
        """r_i = 2 sigma(V̄(s', g) - V̄(s, g)) - 1 with g the observations' desired goal; both V̄ in one forward."""
        goals = observations["desired_goal"].flatten(1).float()
        with th.no_grad():
            states = th.cat([high_level_state(observations), high_level_state(next_observations)])
            values = self.value_net.value(states, th.cat([goals, goals]))
        return intrinsic_reward(values[: len(goals)], values[len(goals) :])

    def _train_low_level(self, batch_size: int, update_index: int) -> dict[str, th.Tensor | float]:
        """
        One update of the low-level SAC on a HER batch, with the guidance critic and the optional RND bonus.

        :param batch_size: Minibatch size
        :param update_index: Index of this update since the start (target updates and the guidance schedule)
        :return: The metrics of this step (0-d tensors, read by ``train`` once per call)
        """
        data = self.replay_buffer.sample(batch_size)  # HER-relabelled goals, 0 / -1 rewards (section 3)
        observations, next_observations, rewards = data.observations, data.next_observations, data.rewards
        metrics: dict[str, th.Tensor | float] = {}
        guided = self._subgoals_ready()
        if guided:
            guidance_observations, guidance_next_observations = self._guidance_observations(data)

        # RND bonus on (s', a), added to the rewards of the SAC critic target (Eq. 15)
        if self.rnd_coef > 0:
            rnd_input = th.cat([next_observations["observation"].flatten(1).float(), data.actions], dim=1)
            bonus = self.rnd.bonus(rnd_input).reshape(-1, 1)
            rewards = rewards + self.rnd_coef * bonus
            metrics.update(rnd_loss=self.rnd.update(rnd_input), rnd_bonus=bonus.mean())

        # Actions of the current policy a ~ pi(. | s, g), and mu(s, g_sub) for the guidance term (one actor forward)
        if self.use_sde:
            self.actor.reset_noise()
        actions_pi, log_prob, guidance_actions = self._policy_actions(
            observations, guidance_observations if guided and self.guidance_goal == "pursued_subgoal" else None
        )
        log_prob = log_prob.reshape(-1)
        ent_coef, ent_metrics = self._entropy_coef(log_prob)
        metrics.update(ent_metrics)

        # SAC critics: y = r + gamma (1 - d) (min_k Q_target,k(s', g, a') - alpha log pi(a' | s', g)), a' ~ pi
        with th.no_grad():
            next_actions, next_log_prob = self.actor.action_log_prob(next_observations)
            next_q_values = th.cat(self.critic_target(next_observations, next_actions), dim=1)
            next_q_values = th.min(next_q_values, dim=1, keepdim=True)[0] - ent_coef * next_log_prob.reshape(-1, 1)
            failed = self._failures(data)
            if failed is not None:  # an absorbing failure: -1 a step forever, never reaching the goal
                next_q_values = th.where(failed, th.full_like(next_q_values, -1.0 / (1.0 - self.gamma)), next_q_values)
            target_q_values = rewards + (1 - data.dones) * self.gamma * next_q_values
        current_q_values = self.critic(observations, data.actions)
        critic_loss = 0.5 * sum(F.mse_loss(current_q, target_q_values) for current_q in current_q_values)
        assert isinstance(critic_loss, th.Tensor)
        self.critic.optimizer.zero_grad()
        critic_loss.backward()
        self.critic.optimizer.step()
        metrics["critic_loss"] = critic_loss.detach()

        # Exploration guidance (Eq. 13): the guidance critic Q_g(s, g_sub, a) regresses the intrinsic reward
        # r_i = 2 sigma(V̄(s', g_sub) - V̄(s, g_sub)) - 1 of the subgoal g_sub pursued at that step, and the actor term
        # is c Q_g(s, g_sub, mu(s, g_sub)) at the policy's deterministic action. guidance_goal="relabelled_goal" uses
        # the batch's (HER-relabelled) goal and the sampled action a ~ pi(. | s, g) instead.
        guidance_coef = 0.0
        guidance_value = th.zeros_like(log_prob)
        if guided:
            reward_i = data.intrinsic_rewards  # stored at rollout time (see _intrinsic_rewards_at_rollout), else NaN
            if not self._intrinsic_rewards_at_rollout() or reward_i is None or bool(th.isnan(reward_i).any()):
                reward_i = self._intrinsic_reward(guidance_observations, guidance_next_observations)
            if failed is not None:  # no progress toward any subgoal from a failure: the lowest intrinsic reward
                reward_i = th.where(failed.reshape(-1), th.full_like(reward_i, -1.0), reward_i)
            predicted_reward = self.guidance_critic(guidance_observations, data.actions)[0].reshape(-1)
            guidance_loss = guidance_critic_loss(predicted_reward, reward_i)
            self.guidance_critic.optimizer.zero_grad()
            guidance_loss.backward()
            self.guidance_critic.optimizer.step()
            guidance_coef = self.guidance_coef(update_index)
            if guidance_actions is None:  # relabelled_goal: the sampled action
                guidance_actions = actions_pi
            with _frozen(self.guidance_critic):
                guidance_value = self.guidance_critic(guidance_observations, guidance_actions)[0].reshape(-1)
            metrics.update(guidance_loss=guidance_loss.detach(), intrinsic_reward=reward_i.mean())
        metrics["guidance_coef"] = guidance_coef

        # Actor: mean[alpha log pi(a | s, g) - min_k Q_k(s, g, a) - c Q_g(s, g_sub, mu(s, g_sub))], a ~ pi (Eq. 13).
        # The critics are frozen here: the actor loss needs their input gradients, not their weight gradients.
        with _frozen(self.critic):
            min_q_pi = th.min(th.cat(self.critic(observations, actions_pi), dim=1), dim=1)[0]
        actor_loss = guided_actor_loss(log_prob, min_q_pi, guidance_value, ent_coef, guidance_coef)
        self.actor.optimizer.zero_grad()
        actor_loss.backward()
        self.actor.optimizer.step()
        metrics["actor_loss"] = actor_loss.detach()

        # Polyak update of the SAC target critics
        if update_index % self.target_update_interval == 0:
            fused_polyak_update(self.critic.parameters(), self.critic_target.parameters(), self.tau)
            fused_polyak_update(self.batch_norm_stats, self.batch_norm_stats_target, 1.0)
        return metrics

    def _failures(self, data: GoalReplayBufferSamples) -> th.Tensor | None:
        """With ``failure_terminations``: the rows (B, 1, bool) where the env ended the episode by a failure; else None."""
        if not self.failure_terminations:
            return None
        assert data.failures is not None, "failure_terminations needs the buffer's failures (relabel_reward='goal_reached')"
        return data.failures.bool()

    def _policy_actions(
        self, observations: dict[str, th.Tensor], guidance_observations: dict[str, th.Tensor] | None
    ) -> tuple[th.Tensor, th.Tensor, th.Tensor | None]:
        """
        a ~ pi(. | s, g) with its log-probability, and (when ``guidance_observations`` are given) the deterministic
        action mu(s, g_sub); both from one actor forward over the two batches stacked.

        :return: ``(actions, log_prob, deterministic guidance actions or None)``
        """
        if guidance_observations is None or self.use_sde:
            actions_pi, log_prob = self.actor.action_log_prob(observations)
            guidance_actions = None if guidance_observations is None else self.actor(guidance_observations, deterministic=True)
            return actions_pi, log_prob, guidance_actions
        batch_size = len(observations["desired_goal"])
        stacked = {key: th.cat([observations[key], guidance_observations[key]]) for key in observations}
        mean_actions, log_std, _ = self.actor.get_action_dist_params(stacked)
        distribution = self.actor.action_dist
        assert isinstance(distribution, SquashedDiagGaussianDistribution)  # SAC without gSDE
        guidance_actions = distribution.actions_from_params(
            mean_actions[batch_size:], log_std[batch_size:], deterministic=True
        )
        actions_pi, log_prob = distribution.log_prob_from_params(mean_actions[:batch_size], log_std[:batch_size])
        return actions_pi, log_prob, guidance_actions

    def _guidance_observations(self, data: GoalReplayBufferSamples) -> tuple[dict[str, th.Tensor], dict[str, th.Tensor]]:
        """Observations and next observations of the guidance critic: their goal is g_sub (or the batch goal)."""
        if self.guidance_goal == "relabelled_goal":
            return data.observations, data.next_observations
        assert data.pursued_goals is not None
        goal = data.pursued_goals.to(data.observations["desired_goal"].dtype)
        return {**data.observations, "desired_goal": goal}, {**data.next_observations, "desired_goal": goal}

    def _entropy_coef(self, log_prob: th.Tensor) -> tuple[th.Tensor, dict[str, th.Tensor]]:
        """Current SAC entropy coefficient, after one step on its loss when it is learned."""
        if self.ent_coef_optimizer is None or self.log_ent_coef is None:
            return self.ent_coef_tensor, {"ent_coef": self.ent_coef_tensor}
        ent_coef = th.exp(self.log_ent_coef.detach())
        assert isinstance(self.target_entropy, float)
        ent_coef_loss = -(self.log_ent_coef * (log_prob + self.target_entropy).detach()).mean()
        self.ent_coef_optimizer.zero_grad()
        ent_coef_loss.backward()
        self.ent_coef_optimizer.step()
        return ent_coef, {"ent_coef": ent_coef, "ent_coef_loss": ent_coef_loss.detach()}
