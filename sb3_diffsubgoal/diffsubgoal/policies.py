"""Low-level policy of DiffSubgoal: SB3's SAC actor and critics, plus the guidance critic Q_g."""

from __future__ import annotations

from typing import Any

import torch as th
from stable_baselines3.common.policies import ContinuousCritic
from stable_baselines3.common.torch_layers import CombinedExtractor
from stable_baselines3.common.type_aliases import Schedule
from stable_baselines3.sac.policies import SACPolicy

from sb3_diffsubgoal.common.utils import adam_kwargs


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
