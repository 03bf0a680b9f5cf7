"""
RIS's networks: SB3's SAC actor and twin critics, a Polyak copy of the actor (the prior policy's weights), and the
high-level policy pi_H(s_g | s, g), a Laplace distribution over the high-level state ``[observation, achieved_goal]``.
"""

from __future__ import annotations

from typing import Any

import torch as th
from gymnasium import spaces
from stable_baselines3.common.torch_layers import create_mlp
from stable_baselines3.common.type_aliases import Schedule
from stable_baselines3.sac.policies import Actor
from stable_baselines3.sac.policies import MultiInputPolicy as SACMultiInputPolicy
from torch import nn

from sb3_diffsubgoal.common.utils import flat_dim

LOG_SCALE_MIN, LOG_SCALE_MAX = -20.0, 2.0  # bounds of the high-level policy's log scale (as the actor's log std)


class LaplaceSubgoalPolicy(nn.Module):
    """
    pi_H(s_g | s, g): a diagonal Laplace distribution over high-level states, its location and log scale given by an
    MLP of ``[high-level state s, goal g]``.

    :param state_dim: Size of a high-level state (observation + achieved goal)
    :param goal_dim: Size of a goal
    :param net_arch: Hidden layer widths
    :param activation_fn: Activation function
    """

    optimizer: th.optim.Optimizer

    def __init__(self, state_dim: int, goal_dim: int, net_arch: list[int], activation_fn: type[nn.Module] = nn.ReLU) -> None:
        super().__init__()
        self.state_dim = state_dim
        self.latent = nn.Sequential(*create_mlp(state_dim + goal_dim, -1, net_arch, activation_fn))
        width = net_arch[-1] if net_arch else state_dim + goal_dim
        self.location = nn.Linear(width, state_dim)
        self.log_scale = nn.Linear(width, state_dim)

    def forward(self, states: th.Tensor, goals: th.Tensor) -> th.distributions.Laplace:
        """
        :param states: (B, state_dim) high-level states
        :param goals: (B, goal_dim) goals
        :return: The distribution of subgoals, batch shape (B, state_dim)
        """
        latent = self.latent(th.cat([states, goals], dim=-1))
        scale = self.log_scale(latent).clamp(LOG_SCALE_MIN, LOG_SCALE_MAX).exp()
        return th.distributions.Laplace(self.location(latent), scale)


class RISPolicy(SACMultiInputPolicy):
    """
    SB3's SAC policy for goal ``Dict`` observations (actor, twin critics and their target) plus ``actor_target``, a
    Polyak-averaged copy of the actor that defines RIS's prior policy, and ``subgoal_policy``
    (:class:`LaplaceSubgoalPolicy`) with its own optimizer. Acting uses the actor only, as SAC's does.

    :param observation_space: Goal ``Dict`` observation space
    :param action_space: ``Box`` action space
    :param lr_schedule: Learning rate schedule of the actor and the critics
    :param subgoal_net_arch: Hidden layer widths of the high-level policy
    :param subgoal_learning_rate: Learning rate of the high-level policy
    :param kwargs: SAC's ``MultiInputPolicy`` arguments (``net_arch``, ``n_critics``, ...)
    """

    actor_target: Actor
    subgoal_policy: LaplaceSubgoalPolicy

    def __init__(
        self,
        observation_space: spaces.Dict,
        action_space: spaces.Box,
        lr_schedule: Schedule,
        subgoal_net_arch: list[int] | None = None,
        subgoal_learning_rate: float = 1e-4,
        **kwargs: Any,
    ) -> None:
        self.subgoal_net_arch = [256, 256] if subgoal_net_arch is None else list(subgoal_net_arch)
        self.subgoal_learning_rate = subgoal_learning_rate
        super().__init__(observation_space, action_space, lr_schedule, **kwargs)

    def _build(self, lr_schedule: Schedule) -> None:
        super()._build(lr_schedule)
        self.actor_target = self.make_actor(features_extractor=None)
        self.actor_target.load_state_dict(self.actor.state_dict())
        self.actor_target.set_training_mode(False)
        space = self.observation_space
        assert isinstance(space, spaces.Dict)
        state_dim = sum(flat_dim(space[key]) for key in ("observation", "achieved_goal"))
        goal_dim = flat_dim(space["desired_goal"])
        self.subgoal_policy = LaplaceSubgoalPolicy(state_dim, goal_dim, self.subgoal_net_arch, self.activation_fn)
        self.subgoal_policy.optimizer = self.optimizer_class(
            self.subgoal_policy.parameters(),
            lr=self.subgoal_learning_rate,  # type: ignore[call-arg]
            **self.optimizer_kwargs,
        )

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(subgoal_net_arch=self.subgoal_net_arch, subgoal_learning_rate=self.subgoal_learning_rate)
        return data

    def goal_observation(self, states: th.Tensor, goals: th.Tensor) -> dict[str, th.Tensor]:
        """
        The goal observation of high-level states and goals, for the actor and the critics.

        :param states: (..., observation_dim + goal_dim) high-level states ``[observation, achieved_goal]``
        :param goals: (..., goal_dim) desired goals
        :return: ``{"observation", "achieved_goal", "desired_goal"}`` with the observation space's shapes
        """
        space = self.observation_space
        assert isinstance(space, spaces.Dict)
        observation_shape = tuple(space["observation"].shape or ())
        goal_shape = tuple(space["desired_goal"].shape or ())
        observation_dim = flat_dim(space["observation"])
        batch = states.shape[:-1]
        return {
            "observation": states[..., :observation_dim].reshape(*batch, *observation_shape),
            "achieved_goal": states[..., observation_dim:].reshape(*batch, *goal_shape),
            "desired_goal": goals.reshape(*batch, *goal_shape),
        }


MultiInputPolicy = RISPolicy
