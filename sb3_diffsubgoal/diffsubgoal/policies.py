"""Low-level policy of DiffSubgoal: SB3's SAC actor and critics, plus the guidance critic Q_g."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import ContinuousCritic
from stable_baselines3.common.preprocessing import get_flattened_obs_dim
from stable_baselines3.common.torch_layers import CombinedExtractor
from stable_baselines3.common.type_aliases import PyTorchObs, Schedule
from stable_baselines3.sac.policies import SACPolicy
from torch import nn

from sb3_diffsubgoal.common.utils import Normalizer, adam_kwargs


class NormalizedCombinedExtractor(CombinedExtractor):
    """
    SB3's :class:`~stable_baselines3.common.torch_layers.CombinedExtractor` on inputs normalised per key,
    ``(x - mean) / std``, with fixed statistics kept as module buffers (saved and loaded with the policy). It is the
    identity until :meth:`fit` sets them; DiffSubgoal fits them once from its offline dataset
    (``normalize_low_level=True``). It does for the low level what ``VecNormalize`` does for SB3's SAC+HER, which
    DiffSubgoal cannot use (its subgoals come from raw offline states).

    :param observation_space: The goal ``Dict`` observation space
    :param cnn_output_dim: As for ``CombinedExtractor``
    :param normalized_image: As for ``CombinedExtractor``
    """

    def __init__(self, observation_space: spaces.Dict, cnn_output_dim: int = 256, normalized_image: bool = False) -> None:
        super().__init__(observation_space, cnn_output_dim=cnn_output_dim, normalized_image=normalized_image)
        self.input_dims = {key: get_flattened_obs_dim(space) for key, space in observation_space.spaces.items()}
        self.normalizers = nn.ModuleDict({key: Normalizer(dim) for key, dim in self.input_dims.items()})

    def fit(self, data: Mapping[str, np.ndarray]) -> None:
        """
        Set the statistics of every key.

        :param data: One ``(n, dim)`` array per key of the observation space
        :raises ValueError: when a key is missing or an array has the wrong width
        """
        for key, dim in self.input_dims.items():
            if key not in data:
                raise ValueError(f"NormalizedCombinedExtractor.fit: no data for key {key!r} (given: {sorted(data)})")
            values = np.asarray(data[key]).reshape(len(data[key]), -1)
            if values.shape[1] != dim:
                raise ValueError(
                    f"NormalizedCombinedExtractor.fit: {key!r} data have {values.shape[1]} dims, the observation space {dim}"
                )
            normalizer = self.normalizers[key]
            assert isinstance(normalizer, Normalizer)
            normalizer.fit(values)

    def forward(self, observations: PyTorchObs) -> th.Tensor:
        assert isinstance(observations, dict)
        normalized = {
            key: self.normalizers[key](value.flatten(start_dim=1)).view_as(value) for key, value in observations.items()
        }
        return super().forward(normalized)


class DiffSubgoalPolicy(SACPolicy):
    """
    SAC policy whose observations are ``{observation, achieved_goal, desired_goal := subgoal}``, with an extra
    single-head critic ``guidance_critic`` = Q_g(s, g_sub, a) that regresses the intrinsic reward
    ``2 sigma(V̄(s', g_sub) - V̄(s, g_sub)) - 1`` (the paper's exploration guidance). It takes the same arguments
    as :class:`~stable_baselines3.sac.policies.SACPolicy`.
    """

    guidance_critic: ContinuousCritic

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        if kwargs.get("optimizer_class", th.optim.Adam) is th.optim.Adam:
            kwargs["optimizer_kwargs"] = adam_kwargs(kwargs.get("optimizer_kwargs"))  # fused Adam unless chosen
        super().__init__(*args, **kwargs)

    def _build(self, lr_schedule: Schedule) -> None:
        super()._build(lr_schedule)
        guidance_kwargs = self._update_features_extractor({**self.critic_kwargs, "n_critics": 1}, None)
        self.guidance_critic = ContinuousCritic(**guidance_kwargs).to(self.device)
        self.guidance_critic.optimizer = self.optimizer_class(
            self.guidance_critic.parameters(),
            lr=lr_schedule(1),  # type: ignore[call-arg]
            **self.optimizer_kwargs,
        )

    def set_training_mode(self, mode: bool) -> None:
        super().set_training_mode(mode)
        self.guidance_critic.set_training_mode(mode)


class MultiInputPolicy(DiffSubgoalPolicy):
    """:class:`DiffSubgoalPolicy` for goal ``Dict`` observations (CombinedExtractor), the only policy of DiffSubgoal."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs.setdefault("features_extractor_class", CombinedExtractor)
        super().__init__(*args, **kwargs)
