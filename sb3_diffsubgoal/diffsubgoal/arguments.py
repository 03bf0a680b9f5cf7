"""Checks of DiffSubgoal's arguments, run by the constructor before anything is built or trained."""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces

GOAL_KEYS = ("observation", "achieved_goal", "desired_goal")
GUIDANCE_GOALS = ("pursued_subgoal", "relabelled_goal")
POSITIVE_INTEGERS = ("subgoal_steps", "subgoal_interval", "pretrain_batch_size", "n_diffusion_steps", "n_subgoal_samples")
NON_NEGATIVE_NUMBERS = (
    "pretrain_steps",
    "guidance_decay_steps",
    "guidance_coef_start",
    "guidance_coef_end",
    "rnd_coef",
    "subgoal_loss_weight",
    "awr_temperature",
)


def _is_positive_integer(value: Any) -> bool:
    """An int (numpy's too, not a bool) >= 1."""
    return not isinstance(value, bool) and isinstance(value, int | np.integer) and bool(value >= 1)


def check_hyperparameters(model: Any) -> None:
    """
    Reject DiffSubgoal hyperparameters outside their domain, naming the argument and the value.

    :param model: The algorithm (its attributes carry the constructor arguments)
    """
    for name in POSITIVE_INTEGERS:
        value = getattr(model, name)
        if not _is_positive_integer(value):
            raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
    for name in NON_NEGATIVE_NUMBERS:
        value = getattr(model, name)
        if not np.isfinite(value) or value < 0:
            raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
    steps = model.subgoal_pretrain_steps
    # 0 would leave an untrained subgoal policy proposing the subgoals online
    if steps is not None and not _is_positive_integer(steps):
        raise ValueError(f"subgoal_pretrain_steps must be None or an integer >= 1, got {steps!r}")
    if model.guidance_goal not in GUIDANCE_GOALS:
        raise ValueError(f"guidance_goal must be one of {GUIDANCE_GOALS}, got {model.guidance_goal!r}")
    if not 0.0 < model.expectile < 1.0:
        raise ValueError(f"expectile must be in (0, 1), got {model.expectile!r}")
    if not model.subgoal_learning_rate > 0:
        raise ValueError(f"subgoal_learning_rate must be > 0, got {model.subgoal_learning_rate!r}")
    if model.goal_threshold is not None and not model.goal_threshold > 0:
        raise ValueError(f"goal_threshold must be > 0 or None, got {model.goal_threshold!r}")


def check_goal_space(space: spaces.Space, algorithm: str = "DiffSubgoal") -> None:
    """
    The algorithm needs a goal env: Dict observations with ``observation``, ``achieved_goal`` and ``desired_goal``,
    the two goals of one shape.

    :param space: Observation space of the env
    :param algorithm: Name of the algorithm, for the message
    """
    if not isinstance(space, spaces.Dict) or not set(GOAL_KEYS) <= set(space.spaces):
        raise ValueError(
            f"{algorithm} needs a goal env: Dict observations with keys 'observation', 'achieved_goal' and "
            f"'desired_goal', got {space}"
        )
    if space["achieved_goal"].shape != space["desired_goal"].shape:
        raise ValueError(
            f"achieved_goal {space['achieved_goal'].shape} and desired_goal {space['desired_goal'].shape} "
            "must have the same shape"
        )


def her_buffer_kwargs(
    subgoal_steps: int, goal_threshold: float | None, store_online_trajectories: bool, user_kwargs: dict[str, Any]
) -> dict[str, Any]:
    """
    Keyword arguments of DiffSubgoal's replay buffer: 4 HER goals per transition at exponential future offsets of
    scale k, 0 / -1 rewards on reaching the relabelled goal (ALGORITHM.md section 3); the user's kwargs win.

    :param subgoal_steps: Subgoal horizon k (scale of the offsets)
    :param goal_threshold: Distance at which a goal counts as reached (None: the env's ``compute_reward``)
    :param store_online_trajectories: Whether finished episodes are copied into the trajectory store
    :param user_kwargs: ``replay_buffer_kwargs`` passed to DiffSubgoal
    :return: The merged keyword arguments
    """
    return {
        "n_sampled_goal": 4,
        "goal_selection_strategy": "future",
        "future_offset_scale": float(subgoal_steps),
        "relabel_reward": "goal_reached",
        "goal_threshold": goal_threshold,
        "store_online_trajectories": store_online_trajectories,
        **user_kwargs,
    }
