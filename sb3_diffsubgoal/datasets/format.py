"""
Observation-only goal-reaching datasets: :class:`ObservationDataset`, its validation, and our ``.npz`` file format
(written by :meth:`ObservationDataset.save`, read by :func:`load_npz`). Other formats: :mod:`sb3_diffsubgoal.datasets.loading`.

Trajectories are stored flat: all states of all episodes are concatenated along the first axis and
``episode_lengths[e]`` gives the number of states (``T_e + 1``) of episode ``e``.
"""

from __future__ import annotations

import json
import math
import os
import zipfile
import zlib
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from gymnasium import spaces

from sb3_diffsubgoal.common.atomic import atomic_write

REQUIRED_KEYS = ("observation", "achieved_goal", "episode_lengths")
GOAL_SPACE_KEYS = ("observation", "achieved_goal", "desired_goal")
REAL_KINDS = "biuf"  # numpy dtype kinds accepted as numbers: bool, signed / unsigned integer, float
MAX_EPISODE_LENGTH = 2**53  # far beyond any real episode; keeps sums of lengths exact
# What reading a malformed archive can raise (besides DatasetError): zip, zlib and npy header errors, impossible
# allocations; all are reported as DatasetError
READ_ERRORS = (OSError, ValueError, EOFError, zipfile.BadZipFile, zlib.error, NotImplementedError, RuntimeError, MemoryError)
# Largest uncompressed / compressed size ratio a genuine member can have, by zip compression method (deflate: 1032)
_MAX_RATIO = {zipfile.ZIP_STORED: 1, zipfile.ZIP_DEFLATED: 1100}
_HEADER_READERS = {(1, 0): np.lib.format.read_array_header_1_0, (2, 0): np.lib.format.read_array_header_2_0}


class DatasetError(ValueError):
    """Raised when a dataset file or array is malformed or does not match an environment."""


class ObservationDataset:
    """
    Observation-only goal-reaching trajectories stored as flat arrays.

    :param observation: Observations of all states of all episodes, shape ``(N, D)``.
    :param achieved_goal: Achieved goals of all states, shape ``(N, G)``.
    :param episode_lengths: Number of states (``T_e + 1``) of each episode, shape ``(E,)``; must sum to ``N``.
    :param actions: Optional actions, one row per transition, shape ``(N - E, A)``.
    :param metadata: Free-form JSON-serializable information (env id, generator, seed, versions, ...).
    :param source: Where the data comes from (a file path), used in error messages.
    """

    def __init__(
        self,
        observation: np.ndarray,
        achieved_goal: np.ndarray,
        episode_lengths: np.ndarray,
        actions: np.ndarray | None = None,
        metadata: dict[str, Any] | None = None,
        source: str = "<in memory>",
    ) -> None:
        self.source = str(source)
        self.observation = real_array(observation, "observation", self.source)
        self.achieved_goal = real_array(achieved_goal, "achieved_goal", self.source)
        self.episode_lengths = _as_int_array(episode_lengths, self.source)
        self.actions = None if actions is None else real_array(actions, "actions", self.source)
        self.metadata: dict[str, Any] = dict(metadata) if metadata is not None else {}
        self.validate()

    @classmethod
    def from_episodes(
        cls,
        episodes: list[dict[str, np.ndarray]],
        metadata: dict[str, Any] | None = None,
        source: str = "<in memory>",
    ) -> ObservationDataset:
        """
        Build a dataset from a list of per-episode arrays.

        :param episodes: One dict per episode with ``"observation"`` ``(T+1, D)``, ``"achieved_goal"`` ``(T+1, G)``
            and optionally ``"actions"`` ``(T, A)`` (either all episodes have actions or none).
        :param metadata: Free-form metadata stored with the dataset.
        :param source: Name used in error messages.
        :return: The flat dataset.
        """
        if isinstance(episodes, str | bytes | Mapping) or not isinstance(episodes, Sequence):
            raise DatasetError(f"{source}: episodes must be a list of dicts of arrays, got {type(episodes).__name__}")
        if len(episodes) == 0:
            raise DatasetError(f"{source}: empty dataset (0 episodes)")
        for index, episode in enumerate(episodes):
            if not isinstance(episode, Mapping):
                raise DatasetError(f"{source}: episode {index} is a {type(episode).__name__}, not a dict of arrays")
        with_actions = ["actions" in episode for episode in episodes]
        if any(with_actions) and not all(with_actions):
            missing = with_actions.index(False)
            raise DatasetError(f"{source}: key 'actions' is present in some episodes but missing in episode {missing}")
        for index, episode in enumerate(episodes):
            for key in ("observation", "achieved_goal"):
                if key not in episode:
                    raise DatasetError(
                        f"{source}: episode {index} has no key '{key}' (found keys: {sorted(map(str, episode))})"
                    )
        keys = ("observation", "achieved_goal", "actions") if all(with_actions) else ("observation", "achieved_goal")
        columns: dict[str, list[np.ndarray]] = {key: [] for key in keys}
        for index, episode in enumerate(episodes):
            for key, array in _episode_arrays(episode, keys, index, source).items():
                if index and array.shape[1] != columns[key][0].shape[1]:
                    raise DatasetError(
                        f"{source}: episode {index}: key '{key}' has dim {array.shape[1]} but episode 0 has dim "
                        f"{columns[key][0].shape[1]}"
                    )
                columns[key].append(array)
        return cls(
            observation=np.concatenate(columns["observation"]),
            achieved_goal=np.concatenate(columns["achieved_goal"]),
            episode_lengths=np.array([len(array) for array in columns["observation"]], dtype=np.int64),
            actions=np.concatenate(columns["actions"]) if "actions" in columns else None,
            metadata=metadata,
            source=source,
        )

    @property
    def n_episodes(self) -> int:
        """Number of episodes ``E``."""
        return len(self.episode_lengths)

    @property
    def n_states(self) -> int:
        """Number of states ``N`` (all episodes together)."""
        return len(self.observation)

    @property
    def n_transitions(self) -> int:
        """Number of transitions ``N - E``."""
        return self.n_states - self.n_episodes

    @property
    def observation_dim(self) -> int:
        """Dimension ``D`` of the observations."""
        return self.observation.shape[1]

    @property
    def goal_dim(self) -> int:
        """Dimension ``G`` of the achieved goals."""
        return self.achieved_goal.shape[1]

    @property
    def episode_starts(self) -> np.ndarray:
        """Index of the first state of each episode in the flat arrays, shape ``(E,)``."""
        return np.concatenate(([0], np.cumsum(self.episode_lengths)[:-1])).astype(np.int64)

    @property
    def action_starts(self) -> np.ndarray:
        """Index of the first action row of each episode, shape ``(E,)`` (episodes have one action fewer than states)."""
        return self.episode_starts - np.arange(self.n_episodes)

    @property
    def transition_state_rows(self) -> np.ndarray:
        """State row of each transition, shape ``(N - E,)``, in action-row order: every state but each episode's last."""
        return np.delete(np.arange(self.n_states), self.episode_starts + self.episode_lengths - 1)

    def episode(self, index: int) -> dict[str, np.ndarray]:
        """
        Return one episode as a dict of array views.

        :param index: Episode index (negative indices count from the end).
        :return: Dict with ``"observation"`` ``(T+1, D)``, ``"achieved_goal"`` ``(T+1, G)`` and,
            when present, ``"actions"`` ``(T, A)``.
        """
        if not -self.n_episodes <= index < self.n_episodes:
            raise IndexError(f"episode index {index} out of range for {self.n_episodes} episodes")
        index %= self.n_episodes
        start = int(self.episode_starts[index])
        stop = start + int(self.episode_lengths[index])
        episode = {"observation": self.observation[start:stop], "achieved_goal": self.achieved_goal[start:stop]}
        if self.actions is not None:
            action_start = start - index  # as action_starts[index]
            episode["actions"] = self.actions[action_start : action_start + stop - start - 1]
        return episode

    def iter_episodes(self) -> Iterator[dict[str, np.ndarray]]:
        """
        Iterate over the episodes in order.

        :return: An iterator of dicts as returned by :meth:`episode`.
        """
        for index in range(self.n_episodes):
            yield self.episode(index)

    def validate(self) -> None:
        """
        Check shapes, lengths and values; raise :class:`DatasetError` describing the first problem found.
        """
        _check_2d(self.observation, "observation", self.source)
        _check_2d(self.achieved_goal, "achieved_goal", self.source)
        _check_episode_lengths(self.episode_lengths, len(self.observation), self.source)
        if len(self.achieved_goal) != len(self.observation):
            raise DatasetError(
                f"{self.source}: key 'observation' has {len(self.observation)} rows but key 'achieved_goal' has "
                f"{len(self.achieved_goal)} rows (shapes {self.observation.shape} and {self.achieved_goal.shape})"
            )
        if self.actions is not None:
            _check_2d(self.actions, "actions", self.source)
            _check_action_rows(self.actions, self.episode_lengths, self.source)
        for key in ("observation", "achieved_goal", "actions"):
            value = getattr(self, key)
            if value is not None:
                _check_finite(value, key, self._episode_of_row(key), self.source)

    def check_compatible(self, observation_space: spaces.Dict | Any) -> None:
        """
        Check that the dataset dims match a goal-conditioned ``Dict`` observation space.

        :param observation_space: A ``gymnasium.spaces.Dict`` with ``observation``, ``achieved_goal`` and
            ``desired_goal`` keys, or an env whose ``observation_space`` is one.
        """
        space = _observation_space_of(observation_space)
        if not isinstance(space, spaces.Dict):
            raise DatasetError(
                f"{self.source}: the env observation space is {type(space).__name__}, not a goal Dict space with keys "
                f"{list(GOAL_SPACE_KEYS)}"
            )
        missing = [key for key in GOAL_SPACE_KEYS if key not in space.spaces]
        if missing:
            raise DatasetError(
                f"{self.source}: the env observation space is not a goal Dict space: missing key(s) {missing} "
                f"(found keys: {list(space.spaces)})"
            )
        for key, dim in (("observation", self.observation_dim), ("achieved_goal", self.goal_dim)):
            env_shape = space[key].shape
            if env_shape != (dim,):
                raise DatasetError(
                    f"{self.source}: key '{key}' has dim {dim} in the dataset but the env '{key}' space has shape "
                    f"{env_shape} (dim {env_shape[-1] if env_shape else 0})"
                )

    def save(self, path: str | os.PathLike) -> str:
        """
        Save the dataset as a compressed ``.npz`` file, atomically: the file is written under a temporary name and
        renamed over ``path`` once complete, so a crash mid-write leaves the previous file (if any) intact.

        :param path: Destination; ``.npz`` is appended when missing (as numpy does).
        :return: The path of the written file.
        """
        path = str(path)
        if not path.endswith(".npz"):
            path += ".npz"
        arrays = {
            "observation": self.observation,
            "achieved_goal": self.achieved_goal,
            "episode_lengths": self.episode_lengths,
            "metadata": np.array(json.dumps(self.metadata, default=_json_default)),
        }
        if self.actions is not None:
            arrays["actions"] = self.actions
        with atomic_write(path) as file:
            np.savez_compressed(file, **arrays)  # type: ignore[arg-type]  # numpy's stub: ** could fill allow_pickle
        return path

    def _episode_of_row(self, key: str) -> Callable[[int], int]:
        """
        Map a row index of one of the flat arrays to its episode index.

        :param key: Array name; ``"actions"`` has one row fewer per episode than the state arrays.
        :return: A function from row index to episode index.
        """
        rows_per_episode = self.episode_lengths - 1 if key == "actions" else self.episode_lengths
        ends = np.cumsum(rows_per_episode)
        return lambda row: int(np.searchsorted(ends, row, side="right"))

    def __repr__(self) -> str:
        return (
            f"ObservationDataset(n_episodes={self.n_episodes}, n_states={self.n_states}, "
            f"observation_dim={self.observation_dim}, goal_dim={self.goal_dim}, "
            f"actions={'yes' if self.actions is not None else 'no'}, source={self.source!r})"
        )


def _episode_arrays(episode: Mapping[str, Any], keys: tuple[str, ...], index: int, source: str) -> dict[str, np.ndarray]:
    """
    Convert and check the arrays of one episode given to :meth:`ObservationDataset.from_episodes`.

    :param episode: The episode dict.
    :param keys: Keys to read (``observation``, ``achieved_goal`` and maybe ``actions``).
    :param index: Episode index, for error messages.
    :param source: Name used in error messages.
    :return: float32 2-D arrays by key, with ``T + 1`` state rows (at least 2) and ``T`` action rows.
    """
    where = f"{source}: episode {index}"
    arrays = {}
    for key in keys:
        arrays[key] = real_array(episode[key], key, where)
        _check_2d(arrays[key], key, where)
    n_states = len(arrays["observation"])
    if n_states < 2:
        raise DatasetError(f"{where}: key 'observation' has {n_states} state(s); at least 2 are needed (one transition)")
    if len(arrays["achieved_goal"]) != n_states:
        raise DatasetError(
            f"{where}: key 'achieved_goal' has {len(arrays['achieved_goal'])} rows but key 'observation' has {n_states}"
        )
    if "actions" in arrays and len(arrays["actions"]) != n_states - 1:
        raise DatasetError(
            f"{where}: key 'actions' has {len(arrays['actions'])} rows but the episode has {n_states - 1} transitions"
        )
    return arrays


def real_array(value: Any, key: str, source: str, dtype: type[np.floating] = np.float32) -> np.ndarray:
    """
    Convert an array-like of real numbers (bool, integer or float dtype) to a float array; anything else raises.

    :param value: Array-like of numbers.
    :param key: Its name in the dataset or file.
    :param source: Name used in error messages.
    :param dtype: The float dtype of the result (float32 for datasets, float64 for raw foreign arrays).
    :return: The float array (values beyond the dtype's range become inf, reported by the finiteness check).
    """
    try:
        array = np.asarray(value)
    except (TypeError, ValueError) as error:
        raise DatasetError(f"{source}: key '{key}' cannot be converted to an array ({error})") from error
    if array.dtype.kind not in REAL_KINDS:
        raise DatasetError(
            f"{source}: key '{key}' must hold real numbers (bool, integer or float dtype), got dtype {array.dtype} "
            f"(shape {array.shape})"
        )
    with np.errstate(over="ignore", invalid="ignore"):
        return array.astype(dtype)


def _as_int_array(episode_lengths: Any, source: str) -> np.ndarray:
    """
    Convert episode lengths to a 1-D int64 array.

    :param episode_lengths: Array-like of episode lengths (integers, or floats with integer values).
    :param source: Name used in error messages.
    :return: The int64 array.
    """
    try:
        lengths = np.asarray(episode_lengths)
    except (TypeError, ValueError) as error:
        raise DatasetError(f"{source}: key 'episode_lengths' cannot be converted to an array ({error})") from error
    if lengths.ndim != 1:
        raise DatasetError(f"{source}: key 'episode_lengths' must be 1-D, got shape {lengths.shape}")
    if not lengths.size:
        return lengths.astype(np.int64)
    if lengths.dtype.kind == "f":
        if not np.all(np.isfinite(lengths) & (lengths == np.round(lengths))):
            raise DatasetError(f"{source}: key 'episode_lengths' must hold integers, got dtype {lengths.dtype}")
    elif lengths.dtype.kind not in "iu":
        raise DatasetError(f"{source}: key 'episode_lengths' must hold integers, got dtype {lengths.dtype}")
    if float(np.max(lengths)) > MAX_EPISODE_LENGTH:
        raise DatasetError(
            f"{source}: key 'episode_lengths' holds an impossibly large length {np.max(lengths)} (max {MAX_EPISODE_LENGTH})"
        )
    return lengths.astype(np.int64)


def _check_2d(array: np.ndarray, key: str, source: str) -> None:
    """
    Raise when an array is not 2-D with at least one column.

    :param array: The array to check.
    :param key: Its name in the dataset.
    :param source: Name used in error messages.
    """
    if array.ndim != 2:
        raise DatasetError(f"{source}: key '{key}' must be 2-D (rows, dim), got shape {array.shape}")
    if array.shape[1] == 0:
        raise DatasetError(f"{source}: key '{key}' has dim 0 (shape {array.shape}); at least one column is needed")


def _check_episode_lengths(episode_lengths: np.ndarray, n_states: int, source: str) -> None:
    """
    Raise for an empty dataset, too short or too long episodes or lengths not summing to the number of states.

    :param episode_lengths: Number of states of each episode.
    :param n_states: Number of rows of the state arrays.
    :param source: Name used in error messages.
    """
    if len(episode_lengths) == 0:
        raise DatasetError(f"{source}: empty dataset (0 episodes, key 'episode_lengths' has shape {episode_lengths.shape})")
    short = np.flatnonzero(episode_lengths < 2)
    if short.size:
        raise DatasetError(
            f"{source}: key 'episode_lengths': {short.size} episode(s) have fewer than 2 states (at least one transition "
            f"is needed); first is episode {short[0]} with {episode_lengths[short[0]]} state(s)"
        )
    long = np.flatnonzero(episode_lengths > n_states)
    if long.size:  # also keeps the sum below from overflowing
        raise DatasetError(
            f"{source}: key 'episode_lengths': episode {long[0]} has {episode_lengths[long[0]]} states but key "
            f"'observation' has only {n_states} rows"
        )
    total = int(episode_lengths.sum())
    if total != n_states:
        raise DatasetError(f"{source}: key 'episode_lengths' sums to {total} states but key 'observation' has {n_states} rows")


def _check_action_rows(actions: np.ndarray, episode_lengths: np.ndarray, source: str) -> None:
    """
    Raise when the actions do not have one row per transition.

    :param actions: Flat actions.
    :param episode_lengths: Number of states of each episode.
    :param source: Name used in error messages.
    """
    expected = int(episode_lengths.sum()) - len(episode_lengths)
    if len(actions) != expected:
        raise DatasetError(
            f"{source}: key 'actions' has {len(actions)} rows (shape {actions.shape}) but the dataset has {expected} "
            f"transitions (one action per transition: n_states - n_episodes)"
        )


def _check_finite(array: np.ndarray, key: str, episode_of_row: Callable[[int], int], source: str) -> None:
    """
    Raise when an array holds NaN or inf values.

    :param array: The 2-D array to check.
    :param key: Its name in the dataset.
    :param episode_of_row: Maps a row index to its episode index.
    :param source: Name used in error messages.
    """
    bad = ~np.isfinite(array)
    n_bad = int(bad.sum())
    if n_bad == 0:
        return
    first = int(np.flatnonzero(bad)[0])
    row, column = divmod(first, array.shape[1])
    n_nan = int(np.isnan(array).sum())
    raise DatasetError(
        f"{source}: key '{key}' (shape {array.shape}) has {n_bad} non-finite value(s) ({n_nan} NaN, {n_bad - n_nan} inf); "
        f"first at flat index {first} (row {row}, column {column}, episode {episode_of_row(row)}): {array[row, column]}"
    )


def _observation_space_of(space_or_env: spaces.Space | Any) -> spaces.Space:
    """
    Return the observation space of an env, or the argument itself when it is already a space.

    :param space_or_env: A gymnasium space or an object with an ``observation_space`` attribute.
    :return: The observation space.
    """
    if isinstance(space_or_env, spaces.Space):
        return space_or_env
    if hasattr(space_or_env, "observation_space"):
        return space_or_env.observation_space
    raise TypeError(f"expected a gymnasium Dict space or an env, got {type(space_or_env).__name__}")


def _json_default(value: Any) -> Any:
    """
    Convert numpy scalars and arrays for ``json.dumps``.

    :param value: A value json cannot serialize by itself.
    :return: A JSON-serializable equivalent.
    """
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"metadata value of type {type(value).__name__} is not JSON serializable")


def load_npz(path: str) -> ObservationDataset:
    """
    Read a dataset written by :meth:`ObservationDataset.save`.

    :param path: Path of the ``.npz`` file.
    :return: The validated dataset (``source`` is the path).
    """
    arrays = read_npz_arrays(path)
    missing = [key for key in REQUIRED_KEYS if key not in arrays]
    if len(missing) == len(REQUIRED_KEYS):
        raise DatasetError(
            f"{path} is not a dataset file: it has none of the required keys {list(REQUIRED_KEYS)} "
            f"(found keys: {sorted(arrays)})"
        )
    if missing:
        raise DatasetError(f"{path}: missing required key '{missing[0]}' (found keys: {sorted(arrays)})")
    return ObservationDataset(
        observation=arrays["observation"],
        achieved_goal=arrays["achieved_goal"],
        episode_lengths=arrays["episode_lengths"],
        actions=arrays.get("actions"),
        metadata=_parse_metadata(arrays.get("metadata"), path),
        source=path,
    )


def read_npz_arrays(path: str) -> dict[str, np.ndarray]:
    """
    Read all arrays of an ``.npz`` archive into memory, safely: every member must be a ``.npy`` array whose header
    is checked before anything is allocated (no Python objects: pickles are never loaded; no shape claiming more bytes
    than the member holds).

    :param path: Path of the file.
    :return: Dict from key to array.
    """
    try:
        archive = zipfile.ZipFile(path)
    except READ_ERRORS as error:
        raise DatasetError(f"{path} is not a dataset file: cannot read it as an .npz archive ({error})") from error
    with archive:
        try:
            members = archive.infolist()
        except READ_ERRORS as error:
            raise DatasetError(f"{path} is not a dataset file: cannot list its arrays ({error})") from error
        return {info.filename.removesuffix(".npy"): _read_npz_member(archive, info, path) for info in members}


def _read_npz_member(archive: zipfile.ZipFile, info: zipfile.ZipInfo, path: str) -> np.ndarray:
    """
    Read one ``.npy`` member of an archive after checking its header.

    :param archive: The open archive.
    :param info: The member.
    :param path: Path of the file, for error messages.
    :return: The array.
    """
    key = info.filename.removesuffix(".npy")
    where = f"{path}: key '{key}'"
    try:
        if info.compress_type in _MAX_RATIO and info.file_size > _MAX_RATIO[info.compress_type] * info.compress_size + 1024:
            raise DatasetError(f"{where}: the archive claims {info.file_size} bytes from {info.compress_size} compressed")
        with archive.open(info) as member:
            version = np.lib.format.read_magic(member)
            if version not in _HEADER_READERS:
                raise DatasetError(f"{where}: unsupported .npy format version {version}")
            shape, _, dtype = _HEADER_READERS[version](member)
        if dtype.hasobject:
            raise DatasetError(
                f"{where} holds Python objects (dtype {dtype}); pickled data is never loaded (allow_pickle=False)"
            )
        if any(dim < 0 for dim in shape):
            raise DatasetError(f"{where}: the .npy header has a negative shape {shape}")
        n_bytes = math.prod(shape) * dtype.itemsize
        if n_bytes > info.file_size:
            raise DatasetError(
                f"{where}: the .npy header claims shape {shape} of {dtype} ({n_bytes} bytes) but the member holds only "
                f"{info.file_size} bytes"
            )
        with archive.open(info) as member:
            return np.lib.format.read_array(member, allow_pickle=False)
    except DatasetError:
        raise
    except READ_ERRORS as error:
        raise DatasetError(f"{where} cannot be read as a .npy array ({type(error).__name__}: {error})") from error


def _parse_metadata(raw: np.ndarray | None, path: str) -> dict[str, Any]:
    """
    Decode the JSON metadata stored in a 0-d (or one-element) string array.

    :param raw: The stored array, or None when absent.
    :param path: Path used in error messages.
    :return: The metadata dict (empty when absent).
    """
    if raw is None:
        return {}
    if raw.dtype.kind not in "US" or raw.size != 1:
        raise DatasetError(f"{path}: key 'metadata' must be one JSON string, got dtype {raw.dtype} and shape {raw.shape}")
    text = raw.reshape(()).item()
    try:
        metadata = json.loads(text.decode("utf-8") if isinstance(text, bytes) else text)
    except (ValueError, RecursionError) as error:  # JSONDecodeError and UnicodeDecodeError are ValueErrors
        raise DatasetError(f"{path}: key 'metadata' is not a JSON string ({type(error).__name__}: {error})") from error
    if not isinstance(metadata, dict):
        raise DatasetError(f"{path}: key 'metadata' must encode a JSON object, got {type(metadata).__name__}")
    return metadata
