"""Pieces shared by the dataset generators."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Protocol

import gymnasium as gym
import numpy as np
from tqdm.auto import tqdm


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


class Script(Protocol):
    """A scripted controller for one episode: ``act(observation, noise) -> action``."""

    def act(self, observation: np.ndarray, noise: np.ndarray) -> np.ndarray: ...


def collect_scripted_episodes(
    env: gym.Env,
    new_script: Callable[[dict[str, np.ndarray]], Script],
    n_steps: int,
    rng: np.random.Generator,
    noise: float,
    keep_actions: bool = False,
    progress_bar: bool = True,
    desc: str = "data",
) -> list[dict[str, np.ndarray]]:
    """
    Run env episodes (reset, a fresh script per episode, until terminated or truncated) for ``n_steps`` transitions
    in total; the last episode may be cut short.

    :param env: A goal env (dict observations with ``observation`` and ``achieved_goal``).
    :param new_script: Builds the episode's script from the reset observation.
    :param n_steps: Number of transitions.
    :param rng: Random generator of the resets' seeds and of the action noise.
    :param noise: Standard deviation of the Gaussian action noise handed to the script.
    :param keep_actions: Whether to store the actions.
    :param progress_bar: Whether to show a progress bar.
    :param desc: Progress bar label.
    :return: Episodes as dicts of ``observation (T + 1, D)``, ``achieved_goal (T + 1, G)`` (and ``actions (T, A)``).
    """
    action_dim = int(np.prod(env.action_space.shape))
    episodes: list[dict[str, np.ndarray]] = []
    collected = 0
    with tqdm(total=n_steps, disable=not progress_bar, desc=desc, unit="step") as progress:
        while collected < n_steps:
            obs, _ = env.reset(seed=int(rng.integers(2**31)))
            script = new_script(obs)
            observations, goals, actions = [obs["observation"]], [obs["achieved_goal"]], []
            done = False
            while not done and collected < n_steps:
                action = script.act(obs["observation"], noise * rng.standard_normal(action_dim))
                obs, _, terminated, truncated, _ = env.step(action)
                observations.append(obs["observation"])
                goals.append(obs["achieved_goal"])
                actions.append(action)
                collected += 1
                done = terminated or truncated
            episode = {"observation": np.array(observations), "achieved_goal": np.array(goals)}
            if keep_actions:
                episode["actions"] = np.array(actions)
            episodes.append(episode)
            progress.update(len(actions))
    return episodes
