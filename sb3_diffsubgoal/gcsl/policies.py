"""GCSL's policy: a goal-conditioned actor with a fixed-variance Gaussian around its (squashed) mean action."""

from __future__ import annotations

from typing import Any

import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor, CombinedExtractor
from stable_baselines3.common.type_aliases import PyTorchObs, Schedule
from stable_baselines3.td3.policies import Actor
from torch import nn


class GCSLPolicy(BasePolicy):
    """
    Policy pi(a | s, g) = N(mu(s, g), action_std^2) in the scaled action space [-1, 1], mu a tanh MLP (SB3's TD3
    actor). With a fixed variance, maximising the log-likelihood of the relabelled actions is minimising their squared
    error to mu. Acting samples from the Gaussian (clipped to [-1, 1]); ``deterministic=True`` returns mu.

    :param observation_space: Goal ``Dict`` observation space
    :param action_space: ``Box`` action space
    :param lr_schedule: Learning rate schedule
    :param net_arch: Hidden layer widths of mu (default ``[256, 256]``)
    :param activation_fn: Activation function
    :param action_std: Standard deviation of the Gaussian in the scaled action space (exploration)
    :param features_extractor_class: Features extractor (``CombinedExtractor`` for Dict observations)
    :param features_extractor_kwargs: Its keyword arguments
    :param normalize_images: Whether to normalise images (as SB3)
    :param optimizer_class: Optimizer class
    :param optimizer_kwargs: Its keyword arguments, besides the learning rate
    """

    actor: Actor

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Box,
        lr_schedule: Schedule,
        net_arch: list[int] | None = None,
        activation_fn: type[nn.Module] = nn.ReLU,
        action_std: float = 0.2,
        features_extractor_class: type[BaseFeaturesExtractor] = CombinedExtractor,
        features_extractor_kwargs: dict[str, Any] | None = None,
        normalize_images: bool = True,
        optimizer_class: type[th.optim.Optimizer] = th.optim.Adam,
        optimizer_kwargs: dict[str, Any] | None = None,
    ) -> None:
        super().__init__(
            observation_space,
            action_space,
            features_extractor_class,
            features_extractor_kwargs,
            optimizer_class=optimizer_class,
            optimizer_kwargs=optimizer_kwargs,
            squash_output=True,
            normalize_images=normalize_images,
        )
        if action_std <= 0:
            raise ValueError(f"action_std must be > 0, got {action_std}")
        self.net_arch = [256, 256] if net_arch is None else list(net_arch)
        self.activation_fn = activation_fn
        self.action_std = action_std
        features_extractor = self.make_features_extractor()
        self.actor = Actor(
            observation_space,
            action_space,
            self.net_arch,
            features_extractor,
            features_extractor.features_dim,
            activation_fn=activation_fn,
            normalize_images=normalize_images,
        ).to(self.device)
        self.optimizer = self.optimizer_class(self.actor.parameters(), lr=lr_schedule(1), **self.optimizer_kwargs)  # type: ignore[call-arg]

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(
            net_arch=self.net_arch,
            activation_fn=self.activation_fn,
            action_std=self.action_std,
            features_extractor_class=self.features_extractor_class,
            features_extractor_kwargs=self.features_extractor_kwargs,
            optimizer_class=self.optimizer_class,
            optimizer_kwargs=self.optimizer_kwargs,
        )
        return data

    def forward(self, obs: PyTorchObs, deterministic: bool = False) -> th.Tensor:
        return self._predict(obs, deterministic=deterministic)

    def _predict(self, observation: PyTorchObs, deterministic: bool = False) -> th.Tensor:
        mean = self.actor(observation)
        if deterministic:
            return mean
        return (mean + self.action_std * th.randn_like(mean)).clamp(-1.0, 1.0)

    def set_training_mode(self, mode: bool) -> None:
        self.actor.set_training_mode(mode)
        self.training = mode


MultiInputPolicy = GCSLPolicy
