"""Pieces shared by the dataset generators."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any, Protocol

import gymnasium as gym
import numpy as np

from sb3_diffsubgoal.common.progress import make_progress_bar
from sb3_diffsubgoal.datasets.format import ObservationDataset
from sb3_diffsubgoal.envs import register_robotics_envs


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
    assert env.action_space.shape is not None
    action_dim = int(np.prod(env.action_space.shape))
    episodes: list[dict[str, np.ndarray]] = []
    collected = 0
    with make_progress_bar(total=n_steps, disable=not progress_bar, desc=desc, unit="step") as progress:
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


def generate_scripted(
    env_id: str,
    supported_env_ids: Sequence[str],
    new_script: Callable[[gym.Env, np.random.Generator, dict[str, np.ndarray]], Script],
    n_steps: int,
    seed: int,
    noise: float,
    keep_actions: bool,
    progress_bar: bool,
    generator: str,
    **extra: Any,
) -> ObservationDataset:
    """
    Generate a dataset of scripted episodes: check the arguments, make the env, run
    :func:`collect_scripted_episodes` and record the provenance.

    :param env_id: Env id.
    :param supported_env_ids: Env ids the script is made for.
    :param new_script: ``new_script(unwrapped_env, rng, reset_observation)`` builds each episode's script.
    :param n_steps: Number of transitions.
    :param seed: Seed of the resets, the scripts and the noise.
    :param noise: Standard deviation of the Gaussian action noise (before clipping).
    :param keep_actions: Whether to store the actions.
    :param progress_bar: Whether to show a progress bar.
    :param generator: Generator name stored in the metadata.
    :param extra: More metadata (the generator's options).
    :return: The dataset.
    """
    if env_id not in supported_env_ids:
        raise ValueError(f"the {generator} generator does not handle {env_id!r}; supported: {tuple(supported_env_ids)}")
    if noise < 0:
        raise ValueError(f"noise must be non-negative, got {noise}")
    register_robotics_envs()
    env = gym.make(env_id)
    rng = np.random.default_rng(seed)
    try:
        episodes = collect_scripted_episodes(
            env,
            lambda obs: new_script(env.unwrapped, rng, obs),
            n_steps,
            rng,
            noise,
            keep_actions,
            progress_bar,
            desc=f"{env_id} data",
        )
    finally:
        env.close()
    metadata = provenance(env_id, generator, n_steps, seed, noise, **extra)
    return ObservationDataset.from_episodes(episodes, metadata=metadata, source=f"<generated {env_id}>")
