"""The replay buffer of GCSL: every sampled transition gets a goal the agent reached later in its episode."""

from __future__ import annotations

from typing import Any

from stable_baselines3 import HerReplayBuffer


class HindsightReplayBuffer(HerReplayBuffer):
    """
    SB3's ``HerReplayBuffer`` with every sampled transition relabelled (``her_ratio = 1``): its desired goal is an
    achieved goal of the same episode after it, drawn with the buffer's goal selection strategy (default ``"future"``:
    uniform over the next achieved goals from the transition's own to the episode's last). GCSL learns only from such
    pairs: the action taken at s_t led to the relabelled goal, which the commanded goal need not be.

    :param args: As for ``HerReplayBuffer``
    :param kwargs: As for ``HerReplayBuffer`` (``n_sampled_goal`` has no effect: every sample is relabelled)
    """

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.her_ratio = 1.0

    def __setstate__(self, state: dict[str, Any]) -> None:
        super().__setstate__(state)
        self.her_ratio = 1.0
