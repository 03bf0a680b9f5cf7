"""
Reinforcement learning with Imagined Subgoals (RIS): Chane-Sane, Schmid and Laptev, "Goal-Conditioned Reinforcement
Learning with Imagined Subgoals", ICML 2021.

A goal-conditioned SAC-style actor-critic on HER-relabelled goals with the reward -1 per step until the goal is
reached (0 and termination then), so that -Q is a distance. A high-level policy pi_H(s_g | s, g) learns to imagine
subgoals halfway to the goal: states s_g of the replay buffer are weighted by how much they lower
max(D(s, s_g), D(s_g, g)) below that of pi_H's own proposal (advantage-weighted regression, a softmax over the batch).
The actor does not pursue the subgoals: they define a prior policy pi_prior(a | s, g) = E_{s_g ~ pi_H}[pi_target(a | s,
s_g)], and the actor loss is alpha * KL(pi(. | s, g) || pi_prior) - Q(s, a, g), with KL in place of SAC's entropy.
The critic's target has no entropy term. Acting, as in the paper, uses the actor alone.
"""

from __future__ import annotations

import math
from typing import Any, ClassVar, TypeVar, cast

import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.noise import ActionNoise
from stable_baselines3.common.policies import BasePolicy, ContinuousCritic
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, Schedule
from stable_baselines3.common.utils import get_parameters_by_name, polyak_update
from stable_baselines3.sac.policies import Actor
from torch.nn import functional as F

from sb3_diffsubgoal.common.atomic import AtomicSaves
from sb3_diffsubgoal.common.buffers import DiffSubgoalHerReplayBuffer
from sb3_diffsubgoal.common.deferred_buffer import ReplayBufferOnLearn
from sb3_diffsubgoal.common.utils import flat_dim, high_level_state
from sb3_diffsubgoal.diffsubgoal.arguments import check_goal_space
from sb3_diffsubgoal.envs import register_robotics_envs
from sb3_diffsubgoal.ris.policies import LaplaceSubgoalPolicy, MultiInputPolicy, RISPolicy

SelfRIS = TypeVar("SelfRIS", bound="RIS")


def distance_from_value(values: th.Tensor, max_distance: float) -> th.Tensor:
    """
    D(s, g) = -V(s, g), clipped to [0, max_distance]: with reward -1 per step, -V counts discounted steps to the goal.

    :param values: V(s, g), any shape
    :param max_distance: Largest distance, 1 / (1 - gamma) (the value of never reaching the goal)
    :return: Distances, the shape of ``values``
    """
    return (-values).clamp(0.0, max_distance)


def subgoal_weights(candidate_costs: th.Tensor, proposal_costs: th.Tensor, temperature: float) -> th.Tensor:
    """
    Weights of the high-level policy's regression onto buffer states: the advantage of a candidate subgoal is how much
    lower its cost max(D(s, s_g), D(s_g, g)) is than that of the policy's own proposal for the same (s, g); the weights
    are a softmax of advantage / temperature over the batch (they sum to 1).

    :param candidate_costs: (B,) costs of the candidate subgoals
    :param proposal_costs: (B,) costs of the high-level policy's proposals (its location)
    :param temperature: lambda; lower concentrates the weight on the best candidates
    :return: (B,) weights
    """
    advantages = proposal_costs - candidate_costs
    return F.softmax(advantages / temperature, dim=0)


def kl_to_prior(
    pre_tanh_actions: th.Tensor,
    mean: th.Tensor,
    log_std: th.Tensor,
    prior_means: th.Tensor,
    prior_log_stds: th.Tensor,
    epsilon: float,
) -> th.Tensor:
    """
    One-sample estimate of KL(pi(. | s, g) || pi_prior(. | s, g)) at u ~ pi: log pi(u) - log(mean_j pi_j(u) + epsilon),
    pi_j the target actor's Gaussian for the j-th imagined subgoal. Both densities are taken before the tanh squashing,
    whose correction is the same for both and cancels. ``epsilon`` bounds the estimate where the prior has no mass.

    :param pre_tanh_actions: (B, A) the sample u
    :param mean: (B, A) mean of pi
    :param log_std: (B, A) log standard deviation of pi
    :param prior_means: (N, B, A) means of the prior's N components
    :param prior_log_stds: (N, B, A) their log standard deviations
    :param epsilon: Added to the prior's density (the paper's code: 1e-16)
    :return: (B,) estimates
    """
    log_probability = th.distributions.Normal(mean, log_std.exp()).log_prob(pre_tanh_actions).sum(-1)
    component_log_probabilities = th.distributions.Normal(prior_means, prior_log_stds.exp()).log_prob(pre_tanh_actions).sum(-1)
    log_mean_prior = th.logsumexp(component_log_probabilities, dim=0) - math.log(prior_means.shape[0])
    log_prior = th.logaddexp(log_mean_prior, th.full_like(log_mean_prior, math.log(epsilon)))
    return log_probability - log_prior


class RIS(AtomicSaves, ReplayBufferOnLearn):
    """
    Reinforcement learning with Imagined Subgoals (Chane-Sane et al., ICML 2021) for goal envs (Dict observations
    with ``observation``, ``achieved_goal`` and ``desired_goal``). Subgoals live in the high-level state space
    ``[observation, achieved_goal]``; the prior policy is given their achieved-goal part as its goal.

    The defaults follow the authors' code (KL weight 0.1, temperature 0.1, 10 imagined subgoals, learning rates 1e-3
    for actor and critic and 1e-4 for the high-level policy, Polyak 0.005) except for the batch (256 here, 2048
    there) and the goal relabelling (SB3's HER "future" strategy with 4 virtual goals per real one; theirs mixes 20 %
    stored, 40 % random buffer and 40 % future goals).

    :param policy: The policy (``"MultiInputPolicy"``)
    :param env: The goal env to learn from (if registered in Gym, can be str)
    :param learning_rate: Learning rate of the actor and the critics, a constant or a function of the remaining
        progress (the high-level policy's is ``policy_kwargs["subgoal_learning_rate"]``, default 1e-4)
    :param buffer_size: Size of the replay buffer
    :param learning_starts: Steps of uniformly random actions before learning starts
    :param batch_size: Minibatch size of each gradient step
    :param tau: Polyak coefficient of the critic and actor targets
    :param gamma: Discount factor
    :param train_freq: Update the model every ``train_freq`` steps (an int or a tuple such as ``(1, "episode")``)
    :param gradient_steps: Gradient steps after each rollout (-1: as many as env steps collected)
    :param action_noise: Extra action noise (the actor already samples from its Gaussian; default: none)
    :param replay_buffer_class: Replay buffer class (default :class:`DiffSubgoalHerReplayBuffer`, HER with the
        reward 0 and termination on reaching a goal, -1 otherwise)
    :param replay_buffer_kwargs: Its keyword arguments (over the defaults ``n_sampled_goal=4``,
        ``goal_selection_strategy="future"``, ``relabel_reward="goal_reached"``)
    :param kl_coef: alpha, the weight of the KL to the prior policy in the actor loss
    :param subgoal_temperature: lambda, the temperature of the high-level policy's advantage weights
    :param n_prior_subgoals: Imagined subgoals per state in the prior policy
    :param prior_epsilon: Added to the prior's density in the KL (bounds it where the prior has no mass)
    :param target_update_interval: Update the target networks every ``target_update_interval`` gradient steps
    :param stats_window_size: Window of the rollout logging averages
    :param tensorboard_log: Tensorboard log folder (None: no logging)
    :param policy_kwargs: Keyword arguments of the policy (``net_arch``, ``subgoal_net_arch``, ...)
    :param verbose: Verbosity: 0 none, 1 info, 2 debug
    :param seed: Seed of the pseudo-random generators
    :param device: Device (cpu, cuda, ...) the code runs on
    :param _init_setup_model: Whether to build the networks when the instance is created
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {"MultiInputPolicy": MultiInputPolicy}
    policy: RISPolicy
    actor: Actor
    actor_target: Actor
    critic: ContinuousCritic
    critic_target: ContinuousCritic
    subgoal_policy: LaplaceSubgoalPolicy

    def __init__(
        self,
        policy: str | type[RISPolicy],
        env: GymEnv | str,
        learning_rate: float | Schedule = 1e-3,
        buffer_size: int = 1_000_000,
        learning_starts: int = 1000,
        batch_size: int = 256,
        tau: float = 0.005,
        gamma: float = 0.99,
        train_freq: int | tuple[int, str] = 1,
        gradient_steps: int = 1,
        action_noise: ActionNoise | None = None,
        replay_buffer_class: type[ReplayBuffer] | None = None,
        replay_buffer_kwargs: dict[str, Any] | None = None,
        kl_coef: float = 0.1,
        subgoal_temperature: float = 0.1,
        n_prior_subgoals: int = 10,
        prior_epsilon: float = 1e-16,
        target_update_interval: int = 1,
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        _init_setup_model: bool = True,
    ) -> None:
        if isinstance(env, str):
            register_robotics_envs()  # SB3 makes the env with gym.make: gymnasium-robotics' ids must be registered
        for name, value in (
            ("kl_coef", kl_coef),
            ("subgoal_temperature", subgoal_temperature),
            ("prior_epsilon", prior_epsilon),
        ):
            if not value > 0:
                raise ValueError(f"{name} must be > 0, got {value}")
        if n_prior_subgoals < 1 or target_update_interval < 1:
            raise ValueError(
                "n_prior_subgoals and target_update_interval must be >= 1, "
                f"got {n_prior_subgoals} and {target_update_interval}"
            )
        buffer_kwargs = {"n_sampled_goal": 4, "goal_selection_strategy": "future", "relabel_reward": "goal_reached"}
        super().__init__(
            policy,
            env,
            learning_rate,
            buffer_size,
            learning_starts,
            batch_size,
            tau,
            gamma,
            train_freq=train_freq,
            gradient_steps=gradient_steps,
            action_noise=action_noise,
            replay_buffer_class=DiffSubgoalHerReplayBuffer if replay_buffer_class is None else replay_buffer_class,
            replay_buffer_kwargs={**buffer_kwargs, **(replay_buffer_kwargs or {})},
            policy_kwargs=policy_kwargs,
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log,
            verbose=verbose,
            device=device,
            seed=seed,
            sde_support=False,
            supported_action_spaces=(spaces.Box,),
            support_multi_env=True,
        )
        self.kl_coef = kl_coef
        self.subgoal_temperature = subgoal_temperature
        self.n_prior_subgoals = n_prior_subgoals
        self.prior_epsilon = prior_epsilon
        self.target_update_interval = target_update_interval
        if _init_setup_model:
            self._setup_model()

    def _setup_model(self) -> None:
        check_goal_space(self.observation_space, "RIS")
        super()._setup_model()
        self.actor = self.policy.actor
        self.actor_target = self.policy.actor_target
        self.critic = self.policy.critic
        self.critic_target = self.policy.critic_target
        self.subgoal_policy = self.policy.subgoal_policy
        # running statistics of batch norm layers, copied to the targets (as SB3's SAC does)
        self._batch_norm_stats = get_parameters_by_name(self.critic, ["running_"]) + get_parameters_by_name(
            self.actor, ["running_"]
        )
        self._batch_norm_stats_target = get_parameters_by_name(self.critic_target, ["running_"]) + get_parameters_by_name(
            self.actor_target, ["running_"]
        )

    @property
    def max_distance(self) -> float:
        """Distance of a goal never reached: 1 / (1 - gamma) (``inf`` without discounting)."""
        return 1.0 / (1.0 - self.gamma) if self.gamma < 1 else math.inf

    def value(self, observations: dict[str, th.Tensor]) -> th.Tensor:
        """
        V(s, g) = min_i Q_i(s, mu(s, g), g), the critics at the actor's deterministic action.

        :param observations: Batched goal observations
        :return: (B,) values
        """
        actions = self.actor(observations, deterministic=True)
        return th.cat(self.critic(observations, actions), dim=1).min(dim=1).values

    def subgoal_costs(self, observations: dict[str, th.Tensor], subgoals: th.Tensor) -> th.Tensor:
        """
        max(D(s, s_g), D(s_g, g)): how far the farther half of the way through a subgoal is.

        :param observations: Batched goal observations (s and g)
        :param subgoals: (B, state_dim) subgoals s_g in the high-level state space
        :return: (B,) costs
        """
        goal_dim = flat_dim(self.observation_space["desired_goal"])  # type: ignore[index]
        to_subgoal = {**observations, "desired_goal": subgoals[:, -goal_dim:].reshape(observations["desired_goal"].shape)}
        from_subgoal = self.policy.goal_observation(subgoals, observations["desired_goal"])
        distances = th.stack([self.value(to_subgoal), self.value(from_subgoal)], dim=1)
        return distance_from_value(distances, self.max_distance).max(dim=1).values

    def _prior_parameters(self, observations: dict[str, th.Tensor], states: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """
        The prior policy's components: the target actor's Gaussian (before tanh) at s for each of
        ``n_prior_subgoals`` subgoals imagined by pi_H(. | s, g), the subgoal's achieved-goal part as the goal.

        :param observations: Batched goal observations
        :param states: (B, state_dim) their high-level states
        :return: Means and log standard deviations, (N, B, A) each
        """
        goal_shape = observations["desired_goal"].shape[1:]
        goal_dim = flat_dim(self.observation_space["desired_goal"])  # type: ignore[index]
        subgoals = self.subgoal_policy(states, observations["desired_goal"].flatten(1).float()).sample(
            (self.n_prior_subgoals,)
        )
        n, batch = self.n_prior_subgoals, states.shape[0]
        repeated = {
            key: value.unsqueeze(0).expand(n, *value.shape).reshape(n * batch, *value.shape[1:])
            for key, value in observations.items()
        }
        repeated["desired_goal"] = subgoals[..., -goal_dim:].reshape(n * batch, *goal_shape)
        means, log_stds, _ = self.actor_target.get_action_dist_params(repeated)
        return means.reshape(n, batch, -1), log_stds.reshape(n, batch, -1)

    def train(self, gradient_steps: int, batch_size: int = 256) -> None:
        """
        Gradient steps of the critics, the high-level policy and the actor, then the targets' Polyak updates.

        :param gradient_steps: Number of gradient steps
        :param batch_size: Minibatch size
        """
        self.policy.set_training_mode(True)
        self._update_learning_rate([self.actor.optimizer, self.critic.optimizer])
        metrics: dict[str, list[th.Tensor]] = {name: [] for name in ("critic_loss", "subgoal_loss", "actor_loss", "kl")}
        metrics["subgoal_advantage_positive"] = []
        for _ in range(gradient_steps):
            data = self.replay_buffer.sample(batch_size, env=self._vec_normalize_env)  # type: ignore[union-attr]
            observations = cast(dict[str, th.Tensor], data.observations)
            next_observations = cast(dict[str, th.Tensor], data.next_observations)
            goals = observations["desired_goal"].flatten(1).float()
            discounts = data.discounts if data.discounts is not None else self.gamma

            # Critics: a SAC backup without the entropy term
            with th.no_grad():
                next_actions, _ = self.actor.action_log_prob(next_observations)
                next_q = th.cat(self.critic_target(next_observations, next_actions), dim=1).min(dim=1, keepdim=True).values
                target_q = data.rewards + (1 - data.dones) * discounts * next_q
            critic_loss = 0.5 * sum(F.mse_loss(q, target_q) for q in self.critic(observations, data.actions))
            assert isinstance(critic_loss, th.Tensor)
            self.critic.optimizer.zero_grad()
            critic_loss.backward()
            self.critic.optimizer.step()

            # High-level policy: advantage-weighted regression onto buffer states (the other rows' states)
            states = high_level_state(observations)
            candidates = states[th.randperm(states.shape[0], device=states.device)]
            subgoal_distribution = self.subgoal_policy(states, goals)
            with th.no_grad():
                proposal_costs = self.subgoal_costs(observations, subgoal_distribution.loc)
                candidate_costs = self.subgoal_costs(observations, candidates)
                weights = subgoal_weights(candidate_costs, proposal_costs, self.subgoal_temperature)
            subgoal_loss = -(subgoal_distribution.log_prob(candidates).sum(-1) * weights).mean()
            self.subgoal_policy.optimizer.zero_grad()
            subgoal_loss.backward()
            self.subgoal_policy.optimizer.step()

            # Actor: alpha * KL(pi || prior) - Q, the critics frozen (no weight gradients to compute)
            mean, log_std, _ = self.actor.get_action_dist_params(observations)
            pre_tanh_actions = th.distributions.Normal(mean, log_std.exp()).rsample()
            with th.no_grad():
                prior_means, prior_log_stds = self._prior_parameters(observations, states)
            kl = kl_to_prior(pre_tanh_actions, mean, log_std, prior_means, prior_log_stds, self.prior_epsilon)
            self.critic.requires_grad_(False)
            q_pi = th.cat(self.critic(observations, th.tanh(pre_tanh_actions)), dim=1).min(dim=1).values
            self.critic.requires_grad_(True)
            actor_loss = (self.kl_coef * kl - q_pi).mean()
            self.actor.optimizer.zero_grad()
            actor_loss.backward()
            self.actor.optimizer.step()

            self._n_updates += 1
            if self._n_updates % self.target_update_interval == 0:
                polyak_update(self.critic.parameters(), self.critic_target.parameters(), self.tau)
                polyak_update(self.actor.parameters(), self.actor_target.parameters(), self.tau)
                polyak_update(self._batch_norm_stats, self._batch_norm_stats_target, 1.0)
            for name, value in (("critic_loss", critic_loss), ("subgoal_loss", subgoal_loss), ("actor_loss", actor_loss)):
                metrics[name].append(value.detach())
            metrics["kl"].append(kl.detach().mean())
            metrics["subgoal_advantage_positive"].append((candidate_costs <= proposal_costs).float().mean())
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        for name, values in metrics.items():
            self.logger.record(f"train/{name}", th.stack(values).mean().item())

    def _setup_learn(self, *args: Any, **kwargs: Any) -> Any:
        if self._vec_normalize_env is not None:
            raise ValueError(
                "RIS does not support VecNormalize: a subgoal's achieved-goal part becomes a desired goal, and VecNormalize "
                "normalises the two keys with different statistics; remove VecNormalize."
            )
        return super()._setup_learn(*args, **kwargs)

    def learn(
        self: SelfRIS,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int = 4,
        tb_log_name: str = "RIS",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfRIS:
        return super().learn(
            total_timesteps=total_timesteps,
            callback=callback,
            log_interval=log_interval,
            tb_log_name=tb_log_name,
            reset_num_timesteps=reset_num_timesteps,
            progress_bar=progress_bar,
        )

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "actor", "actor_target", "critic", "critic_target", "subgoal_policy"]

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        return ["policy", "actor.optimizer", "critic.optimizer", "subgoal_policy.optimizer"], []
