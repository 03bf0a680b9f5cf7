"""Pieces shared by the dataset generators."""

from __future__ import annotations

from typing import Any

import gymnasium as gym


def provenance(env_id: str, generator: str, n_steps: int, seed: int, noise: float, **extra: Any) -> dict[str, Any]:
    """
    Provenance stored with a generated dataset: env, generator, seed, noise and the simulator versions
    (physics differs between mujoco versions, so datasets record which one made them).

    :param env_id: Env id
    :param generator: Generator name
    :param n_steps: Number of transitions
    :param seed: Seed
    :param noise: Action noise
    :param extra: Generator-specific entries
    :return: The metadata dict
    """
    import gymnasium_robotics
    import mujoco

    return {
        "env_id": env_id,
        "generator": generator,
        "seed": seed,
        "noise": noise,
        "n_steps": n_steps,
        "mujoco_version": mujoco.__version__,
        "gymnasium_robotics_version": gymnasium_robotics.__version__,
        "gymnasium_version": gym.__version__,
        **extra,
    }
