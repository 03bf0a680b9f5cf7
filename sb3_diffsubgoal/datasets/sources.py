"""
Dataset sources: everything an ``offline_dataset`` argument may be, checked cheaply when a model is built and loaded
once when it learns.

A source is an :class:`ObservationDataset`, a path (or local Minari id) accepted by
:func:`~sb3_diffsubgoal.datasets.load_dataset`, or a ``"generated:<env_id>?n_steps=<N>&seed=<S>"`` string. The last
lets a hyperparameter file (rl-zoo3 YAML) ask for a dataset made once by the env's scripted generator and cached on disk
(:mod:`sb3_diffsubgoal.datasets.cache`): ``resolve_dataset_source("generated:PointMaze_UMaze-v3?n_steps=200000")``
returns ``<cache>/datasets/PointMaze_UMaze-v3_200000_seed0.npz``, generating it first when it is absent.
"""

from __future__ import annotations

import functools
import os
from collections.abc import Callable
from typing import NamedTuple, TypeAlias, TypeGuard

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from sb3_diffsubgoal.datasets.cache import check_generation_parameters, ensure_cached
from sb3_diffsubgoal.datasets.env_match import check_dataset_env, check_generated_env
from sb3_diffsubgoal.datasets.format import DatasetError, ObservationDataset
from sb3_diffsubgoal.datasets.formats.minari import find_minari_dataset
from sb3_diffsubgoal.datasets.generate import dataset_env_kwargs, find_generator
from sb3_diffsubgoal.datasets.loading import load_dataset
from sb3_diffsubgoal.envs import register_robotics_envs

DatasetSource: TypeAlias = str | os.PathLike | ObservationDataset

GENERATED_PREFIX = "generated:"
_SOURCE_PARAMETERS = ("n_steps", "seed", "goals")


class GoalConversion(NamedTuple):
    """
    A ``&goals=<name>`` conversion of generated data: the goals of an env whose goal space a wrapper widened.

    :param wrapper: The wrapper's class name (for messages)
    :param convert: ``fn(dataset) -> dataset`` with the wrapper's goals
    """

    wrapper: str
    convert: Callable[[ObservationDataset], ObservationDataset]


class GeneratedSource(str):
    """
    A checked ``"generated:..."`` source string that keeps its parsed parts, so that it is parsed only once. It equals
    (and saves as) the string it was made from.

    :param text: The source string as given
    :param env_id: Its env id
    :param n_steps: Its number of env steps
    :param seed: Its generator seed
    :param goals: The goal conversion it asks for (a name of :func:`goal_conversions`), or None
    """

    env_id: str
    n_steps: int
    seed: int
    goals: str | None

    def __new__(cls, text: str, env_id: str, n_steps: int, seed: int, goals: str | None = None) -> GeneratedSource:
        source = super().__new__(cls, text)
        source.env_id, source.n_steps, source.seed, source.goals = env_id, n_steps, seed, goals
        return source

    def __getnewargs__(self) -> tuple[str, str, int, int, str | None]:  # type: ignore[override]  # __new__ takes 5
        return str(self), self.env_id, self.n_steps, self.seed, self.goals


def is_generated_source(source: object) -> TypeGuard[str]:
    """
    Whether ``source`` is a ``"generated:..."`` dataset source string.

    :param source: Any ``offline_dataset`` value
    :return: True for strings starting with ``"generated:"``
    """
    return isinstance(source, str) and source.startswith(GENERATED_PREFIX)


def parse_dataset_source(source: str) -> tuple[str, int, int]:
    """
    Split ``"generated:<env_id>?n_steps=<N>&seed=<S>"`` (``seed`` optional, default 0) into its parts and check them.

    :param source: The source string
    :return: ``(env_id, n_steps, seed)``
    """
    env_id, n_steps, seed, _ = _parse_source(source)
    return env_id, n_steps, seed


def source_goal_conversion(source: str) -> str | None:
    """
    The goal conversion a ``"generated:..."`` source asks for with ``&goals=<name>`` (:func:`goal_conversions`):
    ``"gripper_in_goal"`` gives the data :class:`~sb3_diffsubgoal.envs.gripper_goal.GripperInGoal`'s goals,
    ``"end_effector_in_goal"`` :class:`~sb3_diffsubgoal.envs.kitchen_arm_goal.EndEffectorInGoal`'s (for an env wrapped
    in it, e.g. by rl-zoo3's ``env_wrapper``); None without the parameter.

    :param source: The source string
    :return: The conversion's name, or None
    """
    return _parse_source(source)[3]


def _parse_source(source: str) -> tuple[str, int, int, str | None]:
    """The parts of a ``"generated:..."`` source, checked: ``(env_id, n_steps, seed, goals)``."""
    if not is_generated_source(source):
        raise ValueError(f"dataset source must start with {GENERATED_PREFIX!r}, got {source!r}")
    body = source[len(GENERATED_PREFIX) :]
    env_id, separator, query = body.partition("?")
    if not env_id:
        raise ValueError(f"dataset source {source!r}: missing env id after {GENERATED_PREFIX!r}")
    if not separator or not query:
        raise ValueError(f"dataset source {source!r}: missing '?n_steps=<N>' after the env id {env_id!r}")
    values: dict[str, int] = {}
    goals = None
    for item in query.split("&"):
        key, equals, text = item.partition("=")
        if not equals or not key:
            raise ValueError(f"dataset source {source!r}: parameter {item!r} is not of the form key=value")
        if key not in _SOURCE_PARAMETERS:
            raise ValueError(f"dataset source {source!r}: unknown parameter {key!r} (known: {', '.join(_SOURCE_PARAMETERS)})")
        if key in values or (key == "goals" and goals is not None):
            raise ValueError(f"dataset source {source!r}: parameter {key!r} is given twice")
        if key == "goals":
            if text not in goal_conversions():
                raise ValueError(f"dataset source {source!r}: unknown goals={text!r} (known: {', '.join(goal_conversions())})")
            goals = text
            continue
        try:
            values[key] = int(text)
        except ValueError:
            raise ValueError(f"dataset source {source!r}: {key}={text!r} is not an integer") from None
    if "n_steps" not in values:
        raise ValueError(f"dataset source {source!r}: missing parameter 'n_steps'")
    n_steps, seed = values["n_steps"], values.get("seed", 0)
    try:
        check_generation_parameters(env_id, n_steps, seed)
    except ValueError as error:
        raise ValueError(f"dataset source {source!r}: {error}") from None
    return env_id, n_steps, seed, goals


def dataset_source(env_id: str, n_steps: int, seed: int = 0) -> str:
    """
    The source string naming a cached generated dataset (inverse of :func:`parse_dataset_source`).

    :param env_id: Env id with a dataset generator
    :param n_steps: Number of env steps
    :param seed: Seed of the generator
    :return: ``"generated:<env_id>?n_steps=<n_steps>&seed=<seed>"``
    """
    return f"{GENERATED_PREFIX}{env_id}?n_steps={n_steps}&seed={seed}"


def _check_generated_source(source: str) -> GeneratedSource:
    """
    Parse a ``"generated:..."`` string (unless it already was) and check that its env id has a generator.

    :param source: The source string
    :return: The parsed source
    """
    if isinstance(source, GeneratedSource):
        return source
    parsed = GeneratedSource(source, *_parse_source(source))
    try:
        find_generator(parsed.env_id)
    except ValueError as error:
        raise ValueError(f"dataset source {source!r}: {error}") from None
    return parsed


@functools.cache
def _generated_observation_shapes(env_id: str) -> dict[str, tuple[int, ...]]:
    """
    Observation shapes of an env made with its generator's ``gym.make`` arguments (one env made per id and process).

    :param env_id: Env id with a generator
    :return: Shape per key of the goal ``Dict`` observation space
    """
    register_robotics_envs()
    env = gym.make(env_id, **dataset_env_kwargs(env_id))
    try:
        return {key: space.shape for key, space in env.observation_space.items()}  # type: ignore[attr-defined]
    finally:
        env.close()


def _check_generated_observations(source: GeneratedSource, observation_space: spaces.Dict) -> None:
    """
    Check that the env's observations have the dims of the data the source will generate (after its ``goals=``
    conversion), so that a mismatch is reported when the model is built rather than after the data are generated:
    a generator that makes its env with other arguments than ``gym.make``'s defaults (AntMaze-v5: without the 78
    contact forces), or an env whose goals a wrapper widened (``GripperInGoal``: ``&goals=gripper_in_goal``,
    ``EndEffectorInGoal``: ``&goals=end_effector_in_goal``).

    :param source: The parsed source
    :param observation_space: Goal ``Dict`` observation space of the env
    """
    if not isinstance(observation_space, spaces.Dict):
        return
    shapes = dict(_generated_observation_shapes(source.env_id))
    if source.goals is not None:  # the converted goals' dim: the conversion applied to a two-state stand-in
        observation, goal = np.zeros((2, *shapes["observation"])), np.zeros((2, *shapes["achieved_goal"]))
        stand_in = ObservationDataset(observation, goal, np.array([2]))
        shapes["achieved_goal"] = shapes["desired_goal"] = (convert_goals(stand_in, source.goals).goal_dim,)
    env_kwargs = dataset_env_kwargs(source.env_id)
    for key, shape in shapes.items():
        if key not in observation_space.spaces or observation_space[key].shape == shape:
            continue
        if env_kwargs:
            arguments = ", ".join(f"{name}={value!r}" for name, value in env_kwargs.items())
            raise DatasetError(
                f"offline_dataset {str(source)!r}: the generated data's '{key}' has shape {shape} (the generator makes "
                f"{source.env_id} with {arguments}) but the env's '{key}' space has shape {observation_space[key].shape}: "
                f"make the env with sb3_diffsubgoal.common.wrappers.make_goal_env({source.env_id!r}), or gym.make with "
                f"{arguments}"
            )
        conversion = f" (after goals={source.goals})" if source.goals else ""
        wrapped = ", ".join(f"one in {kind.wrapper} '&goals={name}'" for name, kind in goal_conversions().items())
        raise DatasetError(
            f"offline_dataset {str(source)!r}: the generated data's '{key}' has shape {shape}{conversion} but the env's "
            f"'{key}' space has shape {observation_space[key].shape}: an env whose goals a wrapper widened needs the "
            f"wrapper's conversion in the source ({wrapped}), an unwrapped one none"
        )


def _check_path(source: str | os.PathLike) -> str:
    """
    Check that a path source exists, or names a local Minari dataset.

    :param source: A path or Minari dataset id
    :return: The path as a string
    """
    path = os.fspath(source)
    if os.path.exists(path):
        return path
    try:
        find_minari_dataset(path)
    except DatasetError:
        raise FileNotFoundError(f"offline_dataset: no such file or directory, and no local Minari dataset: {path!r}") from None
    return path


def check_dataset_source(
    source: DatasetSource, observation_space: spaces.Dict, env_id: str | None = None, allow_env_mismatch: bool = False
) -> str | ObservationDataset:
    """
    Cheap checks of a dataset source, done once when a model is built; the data is loaded by
    :func:`load_dataset_source`.

    An in-memory dataset is checked against the observation space (dims) and the env (recorded env id, goal region:
    :func:`~sb3_diffsubgoal.datasets.env_match.check_dataset_env`); a ``"generated:..."`` string is parsed (env id,
    ``n_steps`` and ``seed`` checked), its env id must have a generator and name the env; a path must exist or be a
    local Minari dataset id.

    :param source: The ``offline_dataset`` value
    :param observation_space: Goal ``Dict`` observation space of the env
    :param env_id: Id of the env (None: unknown, the env id checks are skipped)
    :param allow_env_mismatch: Accept data recorded in another env
    :return: The normalised source: the dataset itself, a :class:`GeneratedSource`, or the path as a string
    """
    if isinstance(source, ObservationDataset):
        source.check_compatible(observation_space)
        check_dataset_env(source, env_id, observation_space, allow_env_mismatch)
        return source
    if is_generated_source(source):
        generated = _check_generated_source(source)
        check_generated_env(generated.env_id, env_id, allow_env_mismatch)
        _check_generated_observations(generated, observation_space)
        return generated
    return _check_path(source)


def load_dataset_source(
    source: DatasetSource,
    observation_space: spaces.Dict,
    cache_dir: str | os.PathLike | None = None,
    env_id: str | None = None,
    allow_env_mismatch: bool = False,
) -> ObservationDataset:
    """
    Load and validate the data of a source normalised by :func:`check_dataset_source` (a plain string is accepted too).

    A ``"generated:..."`` source reads its cached file, or generates the dataset, writes the cache and returns the
    dataset held in memory; a path or Minari id goes to :func:`~sb3_diffsubgoal.datasets.load_dataset`; an in-memory
    dataset is returned as is (it was checked by :func:`check_dataset_source`). Loaded data is checked against the env
    (:func:`~sb3_diffsubgoal.datasets.env_match.check_dataset_env`).

    :param source: The normalised source
    :param observation_space: Goal ``Dict`` observation space the data must match
    :param cache_dir: Cache folder of generated datasets (default: ``$SB3_DIFFSUBGOAL_CACHE`` or
        ``~/.cache/sb3_diffsubgoal``)
    :param env_id: Id of the env (None: unknown, only the goal region is checked)
    :param allow_env_mismatch: Accept data recorded in another env
    :return: The validated dataset
    """
    if isinstance(source, ObservationDataset):
        return source
    if not is_generated_source(source):
        dataset = load_dataset(source, env=observation_space)
    else:
        generated = _check_generated_source(source)
        path, generated_dataset = ensure_cached(generated.env_id, generated.n_steps, generated.seed, cache_dir)
        dataset = load_dataset(path) if generated_dataset is None else generated_dataset
        dataset = convert_goals(dataset, generated.goals)  # the cache holds the generator's own goals
        dataset.check_compatible(observation_space)
    check_dataset_env(dataset, env_id, observation_space, allow_env_mismatch)
    return dataset


def goal_conversions() -> dict[str, GoalConversion]:
    """
    The goal conversions a ``"generated:..."`` source may ask for with ``&goals=<name>``, by name: each gives the
    generated data the goals of an env whose goal space a wrapper widened (``"gripper_in_goal"``:
    :class:`~sb3_diffsubgoal.envs.gripper_goal.GripperInGoal`, ``"end_effector_in_goal"``:
    :class:`~sb3_diffsubgoal.envs.kitchen_arm_goal.EndEffectorInGoal`).

    :return: ``{name: GoalConversion}``
    """
    # imported here: the env modules import the datasets package themselves
    from sb3_diffsubgoal.envs.gripper_goal import with_gripper_in_goal
    from sb3_diffsubgoal.envs.kitchen_arm_goal import with_end_effector_in_goal

    return {
        "gripper_in_goal": GoalConversion("GripperInGoal", with_gripper_in_goal),
        "end_effector_in_goal": GoalConversion("EndEffectorInGoal", with_end_effector_in_goal),
    }


def convert_goals(dataset: ObservationDataset, goals: str | None) -> ObservationDataset:
    """
    ``dataset`` with the goals of a ``goals=`` conversion (:func:`goal_conversions`), or as it is for None.

    :param dataset: Data with the generator's goals
    :param goals: The conversion's name, or None
    :return: The converted dataset
    """
    return dataset if goals is None else goal_conversions()[goals].convert(dataset)


def resolve_dataset_source(source: str, cache_dir: str | os.PathLike | None = None) -> str:
    """
    Path of the cached dataset a ``"generated:<env_id>?n_steps=<N>&seed=<S>"`` string names, generating it if needed.

    :param source: The source string (``seed`` is optional, default 0)
    :param cache_dir: Cache folder (default: ``$SB3_DIFFSUBGOAL_CACHE`` or ``~/.cache/sb3_diffsubgoal``)
    :return: Path of the ``.npz`` file
    """
    generated = _check_generated_source(source)
    return ensure_cached(generated.env_id, generated.n_steps, generated.seed, cache_dir)[0]
