"""Dispatch dataset generation to the generator registered for an env id."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from sb3_diffsubgoal.datasets.format import ObservationDataset
from sb3_diffsubgoal.datasets.generators.antmaze import SUPPORTED_ENV_IDS as ANTMAZE_ENV_IDS
from sb3_diffsubgoal.datasets.generators.antmaze import generate_antmaze
from sb3_diffsubgoal.datasets.generators.fetch import SUPPORTED_ENV_IDS as FETCH_ENV_IDS
from sb3_diffsubgoal.datasets.generators.fetch import generate_fetch
from sb3_diffsubgoal.datasets.generators.kitchen import SUPPORTED_ENV_IDS as KITCHEN_ENV_IDS
from sb3_diffsubgoal.datasets.generators.kitchen import generate_kitchen
from sb3_diffsubgoal.datasets.generators.pointmaze import SUPPORTED_ENV_IDS as POINTMAZE_ENV_IDS
from sb3_diffsubgoal.datasets.generators.pointmaze import generate_pointmaze
from sb3_diffsubgoal.datasets.generators.sawyer import SUPPORTED_ENV_IDS as SAWYER_ENV_IDS
from sb3_diffsubgoal.datasets.generators.sawyer import generate_sawyer


@dataclass(frozen=True)
class GeneratorSpec:
    """
    A dataset generator and the env ids it handles.

    :param name: Short name of the generator.
    :param prefix: Env ids starting with this prefix are dispatched to ``function``.
    :param function: ``function(env_id, n_steps, seed=..., keep_actions=..., progress_bar=..., [noise=...], **kwargs)``.
    :param env_ids: Env ids known to work (listed in error messages).
    :param version: Version of what the generator produces: raised whenever a change makes it generate other data for
        the same arguments, so that cached datasets of an older version are not taken for the new ones.
    :param env_kwargs: ``gym.make`` arguments that give the env the observations the generator records (AntMaze: no
        contact forces, 27 dims); an agent trained on the data must see its env made with them. They apply to the env
        versions of ``env_ids`` (AntMaze-v5): another version may not take them (AntMaze-v4 has no contact forces to
        leave out, and no such argument).
    """

    name: str
    prefix: str
    function: Callable[..., ObservationDataset]
    env_ids: tuple[str, ...]
    version: int = 1
    env_kwargs: dict[str, Any] = field(default_factory=dict)

    def matches(self, env_id: str) -> bool:
        """
        Whether this generator handles an env id.

        :param env_id: Env id.
        :return: True when ``env_id`` is listed or starts with the prefix.
        """
        return env_id in self.env_ids or env_id.startswith(self.prefix)

    def env_kwargs_for(self, env_id: str) -> dict[str, Any]:
        """
        The ``env_kwargs`` for an env id it handles: a copy of them for the versions of ``env_ids``, none for others.

        :param env_id: Env id, e.g. ``"AntMaze_Open-v5"``.
        :return: The ``gym.make`` arguments.
        """
        versions = {known.rpartition("-")[2] for known in self.env_ids}
        return dict(self.env_kwargs) if env_id.rpartition("-")[2] in versions else {}


_GENERATORS: list[GeneratorSpec] = []


def register_generator(
    name: str,
    prefix: str,
    function: Callable[..., ObservationDataset],
    env_ids: tuple[str, ...],
    version: int = 1,
    env_kwargs: dict[str, Any] | None = None,
) -> None:
    """
    Register a generator for the env ids starting with ``prefix`` (later registrations take precedence).

    :param name: Short name of the generator.
    :param prefix: Env id prefix, e.g. ``"PointMaze_"``.
    :param function: The generator function.
    :param env_ids: Env ids known to work.
    :param version: Version of what it generates (see :class:`GeneratorSpec`).
    :param env_kwargs: ``gym.make`` arguments of the env whose observations it records (see :class:`GeneratorSpec`).
    """
    _GENERATORS.insert(0, GeneratorSpec(name, prefix, function, tuple(env_ids), version, dict(env_kwargs or {})))


def supported_env_ids() -> list[str]:
    """
    Env ids of all registered generators.

    :return: The sorted list of supported env ids.
    """
    return sorted({env_id for spec in _GENERATORS for env_id in spec.env_ids})


def _matching_generator(env_id: str) -> GeneratorSpec | None:
    """The generator registered for an env id (the latest registration that matches), or None."""
    return next((spec for spec in _GENERATORS if spec.matches(env_id)), None)


def find_generator(env_id: str) -> GeneratorSpec:
    """
    Look up the generator for an env id.

    :param env_id: Env id.
    :return: The registered generator.
    """
    spec = _matching_generator(env_id)
    if spec is not None:
        return spec
    raise ValueError(f"no dataset generator for env id {env_id!r}; supported env ids: {', '.join(supported_env_ids())}")


def dataset_env_kwargs(env_id: str) -> dict[str, Any]:
    """
    The ``gym.make`` arguments that give an env the observation layout of its generator's data.

    :param env_id: Env id.
    :return: The arguments, e.g. ``{"include_cfrc_ext_in_observation": False}`` for AntMaze-v5 (empty for most envs,
        for other versions than the generator's, and for envs without a generator: there are no generated data to match).
    """
    spec = _matching_generator(env_id)
    return spec.env_kwargs_for(env_id) if spec is not None else {}


def generate_dataset(
    env_id: str,
    n_steps: int,
    seed: int = 0,
    noise: float | None = None,
    keep_actions: bool = False,
    progress_bar: bool = True,
    **kwargs: Any,
) -> ObservationDataset:
    """
    Generate a non-expert observation dataset for an env with its scripted generator.

    :param env_id: Env id, e.g. ``"PointMaze_Medium-v3"``.
    :param n_steps: Number of env steps (transitions) to collect.
    :param seed: Seed of the env and of the controller.
    :param noise: Action noise; None uses the generator's default.
    :param keep_actions: Whether to store the actions.
    :param progress_bar: Whether to show a progress bar.
    :param kwargs: Generator-specific options (e.g. ``episode_length``, ``maze_map`` for PointMaze).
    :return: The generated dataset.
    """
    if n_steps <= 0:
        raise ValueError(f"n_steps must be positive, got {n_steps}")
    spec = find_generator(env_id)
    if noise is not None:
        kwargs["noise"] = noise
    return spec.function(env_id, n_steps, seed=seed, keep_actions=keep_actions, progress_bar=progress_bar, **kwargs)


register_generator("pointmaze", "PointMaze_", generate_pointmaze, POINTMAZE_ENV_IDS)
register_generator("fetch", "Fetch", generate_fetch, FETCH_ENV_IDS)
register_generator("sawyer", "SawyerReach", generate_sawyer, SAWYER_ENV_IDS)
register_generator("kitchen", "FrankaKitchenGoal", generate_kitchen, KITCHEN_ENV_IDS)
# version 2: the controller's actions scaled by DEFAULT_ACTION_SCALE (0.6) before the noise, for fewer flips
register_generator(
    "antmaze", "AntMaze_", generate_antmaze, ANTMAZE_ENV_IDS, version=2, env_kwargs={"include_cfrc_ext_in_observation": False}
)
