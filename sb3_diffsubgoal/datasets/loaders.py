"""
Loaders for foreign offline-dataset layouts (Minari, D4RL hdf5, OGBench npz, per-key ``.npy`` folders) and a Minari export.

Every loader reads local files only (nothing is downloaded) and ends in the :class:`ObservationDataset` constructor, which
validates the result. They are reached through :func:`sb3_diffsubgoal.datasets.load_dataset`, which detects the format.
"""

from __future__ import annotations

import itertools
import json
import os
import re
import shutil
import warnings
import zipfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from gymnasium import spaces

from sb3_diffsubgoal.datasets.format import DatasetError, ObservationDataset, _read_npz_arrays

AchievedGoalFn = Callable[[np.ndarray], np.ndarray]

HDF5_SIGNATURE = b"\x89HDF\r\n\x1a\n"
ZIP_SIGNATURE = b"PK\x03\x04"
MINARI_DATA_FILE = "main_data.hdf5"
NPY_FOLDER_KEYS = ("state", "next_state", "not_done")
# layout name -> (slice of the raw observation kept as ``observation``, whether xy sits at obs[:2])
LAYOUTS: dict[str, tuple[slice, bool]] = {
    "xy": (slice(None), True),
    "d4rl_maze2d": (slice(None), True),
    "d4rl_antmaze": (slice(2, None), True),
    "flat": (slice(None), False),
}
_LAYOUT_BY_DIM = {2: "xy", 4: "d4rl_maze2d", 29: "d4rl_antmaze"}
# layout -> columns of the planar velocity in the raw observation (converted together with the position by ``frame``)
_VELOCITY_COLUMNS = {"d4rl_maze2d": slice(2, 4), "d4rl_antmaze": slice(15, 17)}
FRAMES = ("d4rl_maze2d", "ogbench")
_MINARI_ID = re.compile(r"^[A-Za-z0-9_.-]+(/[A-Za-z0-9_.-]+)*$")
_KNOWN_SUFFIXES = (".npz", ".npy", ".hdf5", ".h5")


@dataclass(frozen=True)
class LoadOptions:
    """
    Options of the foreign-format loaders (see :func:`sb3_diffsubgoal.datasets.load_dataset`).

    :param achieved_goal_fn: ``fn(observations) -> achieved_goals`` applied to the observations as stored in the file
        (before any ``layout`` slicing); required where the data has no achieved goals and no xy layout, and
        overrides the default achieved goals elsewhere.
    :param env_id: Gymnasium id of the target env (e.g. ``"PointMaze_UMaze-v3"``); needed by ``frame`` conversions and
        stored in the metadata.
    :param layout: How a flat observation splits into ``observation`` / ``achieved_goal``: ``"d4rl_maze2d"`` (4-D
        xy+velocity, goal = obs[:2]), ``"d4rl_antmaze"`` (29-D qpos+qvel, observation = obs[2:], goal = obs[:2]),
        ``"xy"`` (goal = obs[:2], observation kept) or ``"flat"`` (goal from ``achieved_goal_fn``); None picks it from the
        observation dim (2 → xy, 4 → maze2d, 29 → antmaze, else flat).
    :param frame: Coordinate frame of the stored xy to convert into gymnasium-robotics' frame (``"d4rl_maze2d"`` or
        ``"ogbench"``); None (default) leaves coordinates untouched.
    :param keep_actions: Keep the actions when the file has them and they are all finite.
    :param include_val: OGBench: also load the ``<name>-val.npz`` sibling file.
    :param jump_threshold: D4RL: split episodes where xy jumps by more than this between consecutive rows (None: one
        maze cell, 1.0 for maze2d and 4.0 for antmaze; 0 disables the check).
    """

    achieved_goal_fn: AchievedGoalFn | None = None
    env_id: str | None = None
    layout: str | None = None
    frame: str | None = None
    keep_actions: bool = False
    include_val: bool = False
    jump_threshold: float | None = None


# ---------------------------------------------------------------------------------------------------------------------
# Shared helpers


def apply_achieved_goal_fn(fn: AchievedGoalFn, observation: np.ndarray, source: str) -> np.ndarray:
    """
    Compute achieved goals from observations and check the result has one row per observation.

    :param fn: ``fn(observations (N, D)) -> achieved_goals (N, G)`` (a 1-D result is read as ``G = 1``).
    :param observation: The observations.
    :param source: Name used in error messages.
    :return: The achieved goals, shape ``(N, G)``.
    """
    goals = np.asarray(fn(observation))
    if goals.ndim == 1:
        goals = goals.reshape(-1, 1)
    if goals.ndim != 2 or len(goals) != len(observation):
        raise DatasetError(
            f"{source}: achieved_goal_fn returned shape {goals.shape} for observations of shape {observation.shape}; "
            f"it must return one row per observation ({len(observation)} rows)"
        )
    return goals


def _missing_goal_fn_error(source: str, reason: str) -> DatasetError:
    """
    Error for a layout that needs ``achieved_goal_fn`` when none was given.

    :param source: Name used in error messages.
    :param reason: Why the achieved goals cannot be read from the data.
    :return: The error to raise.
    """
    return DatasetError(
        f"{source}: {reason}; pass achieved_goal_fn=... to load_dataset (e.g. achieved_goal_fn=lambda obs: obs[..., :3] "
        f"for FetchReach)"
    )


def _require_keys(arrays: dict[str, Any], keys: tuple[str, ...], source: str) -> None:
    """
    Raise when required keys are missing.

    :param arrays: The arrays read from the file.
    :param keys: Required keys.
    :param source: Name used in error messages.
    """
    missing = [key for key in keys if key not in arrays]
    if missing:
        raise DatasetError(f"{source}: missing required key '{missing[0]}' (found keys: {sorted(arrays)})")


def _check_rows(arrays: dict[str, np.ndarray], keys: tuple[str, ...], n_rows: int, reference: str, source: str) -> None:
    """
    Raise when per-row arrays do not have as many rows as the reference array.

    :param arrays: The arrays read from the file.
    :param keys: Keys to check (absent keys are skipped).
    :param n_rows: Expected number of rows.
    :param reference: Name of the reference array.
    :param source: Name used in error messages.
    """
    for key in keys:
        if key in arrays and len(arrays[key]) != n_rows:
            raise DatasetError(
                f"{source}: key '{key}' has {len(arrays[key])} rows but key '{reference}' has {n_rows} rows "
                f"(they must have one row per step)"
            )


def _segments(ends: np.ndarray) -> list[tuple[int, int]]:
    """
    Cut ``len(ends)`` rows into contiguous segments.

    :param ends: Boolean per row; True where the row is the last one of its episode (the final row always ends one).
    :return: ``(start, stop)`` row ranges, in order.
    """
    stops = np.flatnonzero(ends[:-1]) + 1
    bounds = np.concatenate(([0], stops, [len(ends)])).astype(np.int64)
    return [(int(start), int(stop)) for start, stop in itertools.pairwise(bounds) if stop > start]


def _usable_actions(actions: np.ndarray | None, keep_actions: bool, source: str) -> np.ndarray | None:
    """
    Return the actions when requested and all finite, else None (warning when requested but unusable).

    :param actions: Actions read from the file, or None.
    :param keep_actions: Whether actions were requested.
    :param source: Name used in error messages.
    :return: The float32 actions or None.
    """
    if not keep_actions or actions is None:
        return None
    actions = np.asarray(actions, dtype=np.float32)
    if actions.ndim == 1:
        actions = actions.reshape(-1, 1)
    if not np.all(np.isfinite(actions)):
        warnings.warn(f"{source}: actions hold NaN/inf values (action-free data?); loading without actions")
        return None
    return actions


def _from_segments(
    observation: np.ndarray,
    achieved_goal: np.ndarray,
    actions: np.ndarray | None,
    segments: list[tuple[int, int]],
    metadata: dict[str, Any],
    source: str,
) -> ObservationDataset:
    """
    Build a dataset from flat per-row arrays cut into episodes (segments with fewer than 2 rows are dropped).

    :param observation: Observations, one row per state.
    :param achieved_goal: Achieved goals, one row per state.
    :param actions: Optional actions, one row per state (the action of the last state of an episode is dropped).
    :param segments: ``(start, stop)`` row ranges of the episodes.
    :param metadata: Metadata of the dataset (``dropped_episodes`` is added).
    :param source: The file path.
    :return: The validated dataset.
    """
    kept = [(start, stop) for start, stop in segments if stop - start >= 2]
    if not kept:
        raise DatasetError(f"{source}: no episode with at least 2 states after splitting ({len(segments)} segment(s))")
    rows = np.concatenate([np.arange(start, stop) for start, stop in kept])
    metadata = {**metadata, "dropped_episodes": len(segments) - len(kept)}
    action_rows = np.concatenate([np.arange(start, stop - 1) for start, stop in kept]) if actions is not None else None
    return ObservationDataset(
        observation=observation[rows],
        achieved_goal=achieved_goal[rows],
        episode_lengths=np.array([stop - start for start, stop in kept], dtype=np.int64),
        actions=None if actions is None else actions[action_rows],
        metadata=metadata,
        source=source,
    )


# ---------------------------------------------------------------------------------------------------------------------
# Layouts and coordinate frames of flat maze observations


def resolve_layout(layout: str | None, obs_dim: int, source: str) -> str:
    """
    Pick the observation layout.

    :param layout: Requested layout, or None to detect it from the observation dim.
    :param obs_dim: Dimension of the stored observations.
    :param source: Name used in error messages.
    :return: A key of ``LAYOUTS``.
    """
    if layout is None:
        return _LAYOUT_BY_DIM.get(obs_dim, "flat")
    if layout not in LAYOUTS:
        raise DatasetError(f"{source}: unknown layout {layout!r}; known layouts: {sorted(LAYOUTS)}")
    if layout == "d4rl_antmaze" and obs_dim < 3:
        raise DatasetError(f"{source}: layout 'd4rl_antmaze' needs observations with xy first, got dim {obs_dim}")
    return layout


def split_observation(raw: np.ndarray, layout: str, options: LoadOptions, source: str) -> tuple[np.ndarray, np.ndarray]:
    """
    Split flat stored observations into ``(observation, achieved_goal)`` according to a layout.

    :param raw: Stored observations, shape ``(N, D)``.
    :param layout: A key of ``LAYOUTS``.
    :param options: Loader options (``achieved_goal_fn`` overrides the layout's goal).
    :param source: Name used in error messages.
    :return: ``(observation, achieved_goal)``.
    """
    keep, has_xy = LAYOUTS[layout]
    if options.achieved_goal_fn is not None:
        goals = apply_achieved_goal_fn(options.achieved_goal_fn, raw, source)
    elif has_xy:
        goals = raw[:, :2]
    else:
        raise _missing_goal_fn_error(source, f"observations of dim {raw.shape[1]} have no known achieved-goal layout")
    return raw[:, keep], goals


def maze_geometry(env_id: str) -> tuple[int, int, float]:
    """
    Maze size and cell size of a gymnasium-robotics maze env.

    :param env_id: A PointMaze or AntMaze env id, e.g. ``"PointMaze_UMaze-v3"``.
    :return: ``(n_rows, n_cols, maze_size_scaling)``.
    """
    import gymnasium as gym

    from sb3_diffsubgoal.common.wrappers import register_robotics_envs

    register_robotics_envs()
    env = gym.make(env_id)
    try:
        maze = env.unwrapped.maze
        return len(maze.maze_map), len(maze.maze_map[0]), float(maze.maze_size_scaling)
    finally:
        env.close()


def convert_frame(raw: np.ndarray, frame: str, layout: str, env_id: str | None, source: str) -> np.ndarray:
    """
    Convert stored maze xy (and planar velocity) into gymnasium-robotics' centred frame.

    With ``H x W`` the maze size and ``s`` the cell size of ``env_id``:

    - ``"d4rl_maze2d"``: obs[:2] = ``(r, c)`` ≈ (row, col) of the maze string →
      ``x = (c + 0.5 - W/2) s``, ``y = (H/2 - r - 0.5) s``, velocity ``(v_r, v_c) → (v_c, -v_r)``.
      **Unverified on a real D4RL file** (ENVS_NOTES: possibly off by up to 0.2); check before relying on it.
    - ``"ogbench"``: obs[:2] = ``(4j - 4, 4i - 4)``-style (``x = s (j - 1)``, ``y = s (i - 1)``) →
      ``x' = x + 1.5 s - W s / 2``, ``y' = H s / 2 - y - 1.5 s``, velocity ``(vx, vy) → (vx, -vy)``.
      The ant's orientation is not mirrored, so only the planar position/velocity are consistent.

    :param raw: Stored observations (a converted copy is returned).
    :param frame: One of ``FRAMES``.
    :param layout: Observation layout (tells where the velocity columns are).
    :param env_id: Target maze env id.
    :param source: Name used in error messages.
    :return: The converted observations.
    """
    if frame not in FRAMES:
        raise DatasetError(f"{source}: unknown frame {frame!r}; known frames: {list(FRAMES)} (or None to keep coordinates)")
    if env_id is None:
        raise DatasetError(f"{source}: frame={frame!r} needs env_id=... naming the PointMaze/AntMaze env (for its maze size)")
    n_rows, n_cols, scale = maze_geometry(env_id)
    out = np.array(raw, dtype=np.float64)
    first, second = raw[:, 0], raw[:, 1]
    velocity = _VELOCITY_COLUMNS.get(layout)
    if frame == "d4rl_maze2d":
        out[:, 0] = (second + 0.5 - n_cols / 2) * scale
        out[:, 1] = (n_rows / 2 - first - 0.5) * scale
        if velocity is not None:
            out[:, velocity.start] = raw[:, velocity.start + 1] * scale
            out[:, velocity.start + 1] = -raw[:, velocity.start] * scale
    else:
        out[:, 0] = first + 1.5 * scale - n_cols * scale / 2
        out[:, 1] = n_rows * scale / 2 - second - 1.5 * scale
        if velocity is not None:
            out[:, velocity.start + 1] = -raw[:, velocity.start + 1]
    return out


def _flat_observations(raw: np.ndarray, options: LoadOptions, source: str) -> tuple[np.ndarray, np.ndarray, str]:
    """
    Apply the frame conversion and layout split to flat stored observations.

    :param raw: Stored observations, shape ``(N, D)``.
    :param options: Loader options.
    :param source: Name used in error messages.
    :return: ``(observation, achieved_goal, layout)``.
    """
    raw = np.asarray(raw, dtype=np.float64)
    if raw.ndim != 2:
        raise DatasetError(f"{source}: key 'observations' must be 2-D (rows, dim), got shape {raw.shape}")
    layout = resolve_layout(options.layout, raw.shape[1], source)
    if options.frame is not None:
        raw = convert_frame(raw, options.frame, layout, options.env_id, source)
    observation, goals = split_observation(raw, layout, options, source)
    return observation, goals, layout


def _base_metadata(format_name: str, options: LoadOptions, **extra: Any) -> dict[str, Any]:
    """
    Metadata common to all foreign loaders.

    :param format_name: Name of the source format.
    :param options: Loader options.
    :param extra: Further entries.
    :return: The metadata dict.
    """
    metadata: dict[str, Any] = {"source_format": format_name, **extra}
    if options.env_id is not None:
        metadata["env_id"] = options.env_id
    if options.frame is not None:
        metadata["converted_from_frame"] = options.frame
    return metadata


# ---------------------------------------------------------------------------------------------------------------------
# Format detection and Minari ids


def minari_root() -> Path:
    """
    Local Minari storage root: ``$MINARI_DATASETS_PATH``, else ``~/.minari/datasets`` (not created here).

    :return: The root folder.
    """
    root = os.environ.get("MINARI_DATASETS_PATH")
    return Path(root) if root else Path.home() / ".minari" / "datasets"


def looks_like_minari_id(text: str) -> bool:
    """
    Whether a string that is not an existing path could be a Minari dataset id (``namespace/name-vN``).

    :param text: The user-given source.
    :return: True for relative, slash-separated names without a dataset file suffix.
    """
    return bool(_MINARI_ID.match(text)) and not text.startswith(".") and not text.endswith(_KNOWN_SUFFIXES)


def find_minari_dataset(dataset_id: str) -> str:
    """
    Find a Minari dataset stored locally (nothing is downloaded).

    :param dataset_id: ``namespace/name-vN``; without ``-vN`` the highest local version is used.
    :return: Path of its ``data/main_data.hdf5``.
    """
    root = minari_root()
    candidates = [root / dataset_id]
    if not re.search(r"-v\d+$", dataset_id):
        candidates = _minari_versions(root / dataset_id) + candidates
    for folder in candidates:
        data_file = folder / "data" / MINARI_DATA_FILE
        if data_file.is_file():
            return str(data_file)
    raise DatasetError(
        f"Minari dataset {dataset_id!r} not found locally (and no such file or folder): looked for "
        f"{candidates[-1] / 'data' / MINARI_DATA_FILE} under "
        f"the Minari root {root} ($MINARI_DATASETS_PATH, else ~/.minari/datasets); nothing is downloaded"
    )


def _minari_versions(base: Path) -> list[Path]:
    """
    Local versions ``<name>-vN`` of a Minari dataset given without version, newest first.

    :param base: ``<root>/<namespace>/<name>``.
    :return: The existing version folders sorted by decreasing ``N``.
    """
    if not base.parent.is_dir():
        return []
    versions = [folder for folder in base.parent.glob(f"{base.name}-v*") if folder.name.rsplit("-v", 1)[1].isdigit()]
    return sorted(versions, key=lambda folder: int(folder.name.rsplit("-v", 1)[1]), reverse=True)


def _file_signature(path: str) -> bytes:
    """
    First 8 bytes of a file.

    :param path: Path of the file.
    :return: The bytes (fewer for short files).
    """
    with open(path, "rb") as file:
        return file.read(8)


def _hdf5_root_keys(path: str) -> list[str]:
    """
    Names of the root members of an hdf5 file.

    :param path: Path of the file.
    :return: Sorted names.
    """
    import h5py

    try:
        with h5py.File(path, "r") as file:
            return sorted(file.keys())
    except OSError as error:
        raise DatasetError(f"{path}: cannot read it as an hdf5 file ({error})") from error


def _npz_keys(path: str) -> list[str] | None:
    """
    Array names of an ``.npz`` archive, or None when it cannot be read.

    :param path: Path of the file.
    :return: The names without ``.npy`` suffix, or None.
    """
    try:
        with zipfile.ZipFile(path) as archive:
            return [name.removesuffix(".npy") for name in archive.namelist()]
    except (OSError, zipfile.BadZipFile):
        return None


def _detect_folder(path: str) -> str:
    """
    Detect the format of a folder.

    :param path: Path of an existing folder.
    :return: ``"minari"`` or ``"npy_folder"``.
    """
    folder = Path(path)
    if (folder / "data" / MINARI_DATA_FILE).is_file() or (folder / MINARI_DATA_FILE).is_file():
        return "minari"
    entries = list(folder.iterdir())
    if not entries or any(entry.suffix == ".npy" for entry in entries):
        return "npy_folder"
    raise DatasetError(
        f"{path}: cannot detect the dataset format of this folder: it has neither data/{MINARI_DATA_FILE} (Minari) nor "
        f".npy files (found: {sorted(entry.name for entry in entries)[:10]})"
    )


def _detect_hdf5(path: str) -> str:
    """
    Tell a Minari hdf5 from a D4RL-style one.

    :param path: Path of an hdf5 file.
    :return: ``"minari"`` or ``"d4rl"``.
    """
    keys = _hdf5_root_keys(path)
    if any(key.startswith("episode_") for key in keys):
        return "minari"
    if "observations" in keys:
        return "d4rl"
    raise DatasetError(
        f"{path} is not a dataset file: hdf5 with neither 'episode_*' groups (Minari) nor an 'observations' dataset "
        f"(D4RL) at its root (found keys: {keys})"
    )


def detect_format(path: str) -> str:
    """
    Guess the storage format of an existing file or folder.

    :param path: Path of an existing file or folder.
    :return: A format name (``"npz"``, ``"ogbench"``, ``"minari"``, ``"d4rl"`` or ``"npy_folder"``).
    """
    if os.path.isdir(path):
        return _detect_folder(path)
    signature = _file_signature(path)
    if signature.startswith(HDF5_SIGNATURE) or path.endswith((".hdf5", ".h5")):
        return _detect_hdf5(path)
    keys = _npz_keys(path) if signature.startswith(ZIP_SIGNATURE) else None
    if keys is not None and "observations" in keys and "terminals" in keys and "episode_lengths" not in keys:
        return "ogbench"
    if keys is not None or path.endswith(".npz"):
        return "npz"
    raise DatasetError(
        f"{path} is not a dataset file: cannot detect its format (not an .npz archive, hdf5 file or dataset folder); "
        f"known formats: npz, minari, d4rl, ogbench, npy_folder (pass format=...)"
    )


# ---------------------------------------------------------------------------------------------------------------------
# Minari


def _minari_data_file(path: str) -> str:
    """
    Path of the hdf5 data file of a Minari dataset given as folder or file.

    :param path: The dataset folder, its ``data`` folder or ``main_data.hdf5``.
    :return: Path of ``main_data.hdf5``.
    """
    if os.path.isfile(path):
        return path
    for candidate in (Path(path) / "data" / MINARI_DATA_FILE, Path(path) / MINARI_DATA_FILE):
        if candidate.is_file():
            return str(candidate)
    raise DatasetError(f"{path}: not a Minari dataset folder (no data/{MINARI_DATA_FILE} in it)")


def _minari_metadata(data_file: str, options: LoadOptions) -> dict[str, Any]:
    """
    Read the ``metadata.json`` next to a Minari data file.

    :param data_file: Path of ``main_data.hdf5``.
    :param options: Loader options.
    :return: Dataset metadata (dataset id and env id when known).
    """
    metadata = _base_metadata("minari", options)
    json_path = Path(data_file).with_name("metadata.json")
    if not json_path.is_file():
        return metadata
    try:
        stored = json.loads(json_path.read_text())
    except (OSError, json.JSONDecodeError):
        return metadata
    metadata["minari_dataset_id"] = stored.get("dataset_id")
    env_spec = stored.get("env_spec")
    if isinstance(env_spec, str) and "env_id" not in metadata:
        try:
            metadata["env_id"] = json.loads(env_spec).get("id")
        except (json.JSONDecodeError, AttributeError):
            pass
    return metadata


def _minari_episode(group: Any, name: str, options: LoadOptions, source: str) -> dict[str, np.ndarray]:
    """
    Read one ``episode_*`` group of a Minari hdf5 file.

    :param group: The h5py group.
    :param name: Its name (for error messages).
    :param options: Loader options.
    :param source: The file path.
    :return: Episode dict for :meth:`ObservationDataset.from_episodes`.
    """
    if "observations" not in group:
        raise DatasetError(f"{source}: {name} has no key 'observations' (found keys: {sorted(group.keys())})")
    stored = group["observations"]
    if hasattr(stored, "keys"):
        if "observation" not in stored:
            raise DatasetError(f"{source}: {name}/observations has no key 'observation' (found keys: {sorted(stored.keys())})")
        observation = np.asarray(stored["observation"], dtype=np.float64)
        goals = np.asarray(stored["achieved_goal"]) if "achieved_goal" in stored else None
    else:
        observation, goals = np.asarray(stored, dtype=np.float64), None
    if observation.ndim == 1:
        observation = observation.reshape(-1, 1)
    if options.achieved_goal_fn is not None:
        goals = apply_achieved_goal_fn(options.achieved_goal_fn, observation, f"{source} ({name})")
    elif goals is None:
        raise _missing_goal_fn_error(source, f"{name} has no observations/achieved_goal (flat or goal-less observations)")
    episode = {"observation": observation, "achieved_goal": goals}
    if "actions" in group and not hasattr(group["actions"], "keys"):
        episode["actions"] = np.asarray(group["actions"])
    return episode


def load_minari(path: str, options: LoadOptions) -> ObservationDataset:
    """
    Load a local Minari dataset (hdf5 storage) read directly with h5py.

    :param path: The dataset folder, its ``data`` folder or ``data/main_data.hdf5``.
    :param options: Loader options (``achieved_goal_fn`` for flat observations; ``keep_actions``).
    :return: The validated dataset (``source`` is the hdf5 path).
    """
    import h5py

    data_file = _minari_data_file(path)
    try:
        with h5py.File(data_file, "r") as file:
            names = sorted((key for key in file if key.startswith("episode_")), key=lambda key: int(key.split("_")[1]))
            episodes = [_minari_episode(file[name], name, options, data_file) for name in names]
    except OSError as error:
        raise DatasetError(f"{data_file}: cannot read it as an hdf5 file ({error})") from error
    if not episodes:
        raise DatasetError(f"{data_file}: Minari file without 'episode_*' groups (0 episodes)")
    with_actions = all("actions" in episode for episode in episodes)
    actions = np.concatenate([episode["actions"] for episode in episodes]) if with_actions else None
    return ObservationDataset(
        observation=np.concatenate([episode["observation"] for episode in episodes]),
        achieved_goal=np.concatenate([episode["achieved_goal"] for episode in episodes]),
        episode_lengths=np.array([len(episode["observation"]) for episode in episodes], dtype=np.int64),
        actions=_usable_actions(actions, options.keep_actions, data_file),
        metadata=_minari_metadata(data_file, options),
        source=data_file,
    )


# ---------------------------------------------------------------------------------------------------------------------
# D4RL hdf5


def read_hdf5_arrays(path: str) -> dict[str, np.ndarray]:
    """
    Read every dataset of an hdf5 file into memory, keyed by its full name (``infos/goal``, ...).

    :param path: Path of the file.
    :return: Dict from name to array.
    """
    import h5py

    arrays: dict[str, np.ndarray] = {}

    def visit(name: str, item: Any) -> None:
        if isinstance(item, h5py.Dataset):
            arrays[name] = item[()]

    try:
        with h5py.File(path, "r") as file:
            file.visititems(visit)
    except OSError as error:
        raise DatasetError(f"{path}: cannot read it as an hdf5 file ({error})") from error
    return arrays


def xy_jumps(xy: np.ndarray, threshold: float) -> np.ndarray:
    """
    Rows after which the position jumps by more than a threshold (a reset between episodes).

    :param xy: Positions, shape ``(N, 2)``.
    :param threshold: Jump distance; ``<= 0`` disables the check.
    :return: Boolean per row, True where ``||xy[i+1] - xy[i]|| > threshold`` (False for the last row).
    """
    jumps = np.zeros(len(xy), dtype=bool)
    if threshold > 0 and len(xy) > 1:
        jumps[:-1] = np.linalg.norm(np.diff(xy, axis=0), axis=1) > threshold
    return jumps


def _d4rl_flags(arrays: dict[str, np.ndarray], layout: str) -> np.ndarray | None:
    """
    Episode-end flags of a D4RL file: timeouts, plus terminals except for antmaze (where they mark goal-reaching).

    :param arrays: The arrays of the file.
    :param layout: Observation layout.
    :return: Boolean per row, or None when the file has none of the usable flag keys.
    """
    keys = ["timeouts"] + ([] if layout == "d4rl_antmaze" else ["terminals"])
    used = [key for key in keys if key in arrays]
    if not used:
        return None
    flags = np.zeros(len(arrays[used[0]]), dtype=bool)
    for key in used:
        flags |= np.asarray(arrays[key]).reshape(-1).astype(bool)
    return flags


def _d4rl_episode_ends(
    arrays: dict[str, np.ndarray], layout: str, xy: np.ndarray, options: LoadOptions, source: str
) -> np.ndarray:
    """
    Rows that end an episode in a D4RL file.

    :param arrays: The arrays of the file.
    :param layout: Observation layout.
    :param xy: Stored positions (obs[:2]), or an empty array when the layout has none.
    :param options: Loader options (``jump_threshold``).
    :param source: The file path.
    :return: Boolean per row.
    """
    flags = _d4rl_flags(arrays, layout)
    has_xy = LAYOUTS[layout][1]
    if flags is None and not has_xy:
        raise DatasetError(
            f"{source}: no episode boundary info: none of the keys 'timeouts'/'terminals' and no xy layout to detect "
            f"resets (found keys: {sorted(arrays)})"
        )
    ends = flags if flags is not None else np.zeros(len(xy), dtype=bool)
    if has_xy:
        default = 4.0 if layout == "d4rl_antmaze" else 1.0
        ends = ends | xy_jumps(xy, default if options.jump_threshold is None else options.jump_threshold)
    return ends


def load_d4rl(path: str, options: LoadOptions) -> ObservationDataset:
    """
    Load a D4RL-style hdf5 file (flat ``observations`` plus optional ``actions``, ``terminals``, ``timeouts``, ``infos/*``).

    Episodes end at rows with ``timeouts`` (and ``terminals``, except for the antmaze layout where terminals mark
    goal-reaching) and where xy jumps by more than ``jump_threshold``; a row that ends an episode is its last state.

    :param path: Path of the hdf5 file.
    :param options: Loader options (``layout``, ``frame``, ``env_id``, ``achieved_goal_fn``, ``keep_actions``, ...).
    :return: The validated dataset (``source`` is the path).
    """
    arrays = read_hdf5_arrays(path)
    _require_keys(arrays, ("observations",), path)
    raw = np.asarray(arrays["observations"], dtype=np.float64)
    if raw.ndim != 2:
        raise DatasetError(f"{path}: key 'observations' must be 2-D (rows, dim), got shape {raw.shape}")
    _check_rows(arrays, ("actions", "terminals", "timeouts"), len(raw), "observations", path)
    xy_source = raw[:, :2] if raw.shape[1] >= 2 else np.empty((len(raw), 0))
    observation, goals, layout = _flat_observations(raw, options, path)
    ends = _d4rl_episode_ends(arrays, layout, xy_source, options, path)
    actions = _usable_actions(arrays.get("actions"), options.keep_actions, path)
    metadata = _base_metadata("d4rl", options, layout=layout)
    return _from_segments(observation, goals, actions, _segments(ends), metadata, path)


# ---------------------------------------------------------------------------------------------------------------------
# OGBench npz


def _ogbench_val_path(path: str) -> str:
    """
    Path of the validation sibling of an OGBench file.

    :param path: Path of ``<name>.npz``.
    :return: Path of ``<name>-val.npz``.
    """
    return str(Path(path).with_name(Path(path).stem + "-val.npz"))


def _ogbench_part(path: str, options: LoadOptions) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, list[tuple[int, int]]]:
    """
    Read one OGBench npz file.

    :param path: Path of the file.
    :param options: Loader options.
    :return: ``(observation, achieved_goal, actions or None, segments)``.
    """
    arrays = _read_npz_arrays(path)
    _require_keys(arrays, ("observations", "terminals"), path)
    _check_rows(arrays, ("terminals", "actions"), len(arrays["observations"]), "observations", path)
    observation, goals, _ = _flat_observations(arrays["observations"], options, path)
    ends = np.asarray(arrays["terminals"]).reshape(-1).astype(bool)
    actions = _usable_actions(arrays.get("actions"), options.keep_actions, path)
    return observation, goals, actions, _segments(ends)


def load_ogbench(path: str, options: LoadOptions) -> ObservationDataset:
    """
    Load an OGBench dataset ``.npz`` (``observations``, ``actions``, ``terminals`` = 1 on the last step of each trajectory).

    :param path: Path of ``<name>.npz``; with ``include_val`` the sibling ``<name>-val.npz`` is appended.
    :param options: Loader options (goal = obs[:2] unless ``achieved_goal_fn``; ``layout`` as for D4RL).
    :return: The validated dataset (``source`` is the path).
    """
    paths = [path]
    if options.include_val:
        val_path = _ogbench_val_path(path)
        if not os.path.isfile(val_path):
            raise FileNotFoundError(f"{path}: include_val=True but the validation file {val_path} does not exist")
        paths.append(val_path)
    parts = [_ogbench_part(part_path, options) for part_path in paths]
    offsets = np.cumsum([0] + [len(part[0]) for part in parts])
    segments = [(start + shift, stop + shift) for part, shift in zip(parts, offsets, strict=False) for start, stop in part[3]]
    with_actions = all(part[2] is not None for part in parts)
    actions = np.concatenate([part[2] for part in parts]) if with_actions else None
    metadata = _base_metadata("ogbench", options, files=[os.path.basename(part_path) for part_path in paths])
    observation = np.concatenate([part[0] for part in parts])
    goals = np.concatenate([part[1] for part in parts])
    return _from_segments(observation, goals, actions, segments, metadata, path)


# ---------------------------------------------------------------------------------------------------------------------
# Folder of per-key .npy files (state / next_state / not_done transitions)


def _read_npy_folder(path: str) -> dict[str, np.ndarray]:
    """
    Read the ``.npy`` files of a folder.

    :param path: Path of the folder.
    :return: Dict from file stem to array.
    """
    files = sorted(Path(path).glob("*.npy"))
    if not files:
        raise DatasetError(
            f"{path}: empty dataset folder: no .npy files (expected {', '.join(key + '.npy' for key in NPY_FOLDER_KEYS)})"
        )
    arrays = {}
    for file in files:
        try:
            arrays[file.stem] = np.load(file, allow_pickle=False)
        except (OSError, ValueError) as error:
            raise DatasetError(f"{file}: cannot read it as a .npy array ({error})") from error
    return arrays


def load_npy_folder(path: str, options: LoadOptions) -> ObservationDataset:
    """
    Load transitions stored as ``state.npy``, ``next_state.npy``, ``not_done.npy`` (optionally ``action.npy``).

    An episode ends at transition ``i`` when ``not_done[i] == 0`` or ``next_state[i] != state[i+1]``; its states are
    ``state[start:stop]`` plus ``next_state[stop-1]``.

    :param path: Path of the folder.
    :param options: Loader options (``achieved_goal_fn`` is required; ``keep_actions``).
    :return: The validated dataset (``source`` is the folder path).
    """
    arrays = _read_npy_folder(path)
    _require_keys(arrays, NPY_FOLDER_KEYS, path)
    state = np.asarray(arrays["state"], dtype=np.float64)
    next_state = np.asarray(arrays["next_state"], dtype=np.float64)
    _check_rows(arrays, ("next_state", "not_done", "action"), len(state), "state", path)
    if options.achieved_goal_fn is None:
        raise _missing_goal_fn_error(path, "the state/next_state layout stores no achieved goals")
    ends = np.asarray(arrays["not_done"]).reshape(-1) == 0
    ends[:-1] |= ~np.all(np.isclose(next_state[:-1], state[1:], rtol=1e-6, atol=1e-8), axis=1)
    segments = _segments(ends)
    observation = np.concatenate([np.vstack((state[start:stop], next_state[stop - 1 : stop])) for start, stop in segments])
    goals = apply_achieved_goal_fn(options.achieved_goal_fn, observation, path)
    actions = _usable_actions(arrays.get("action"), options.keep_actions, path)
    action_rows = np.concatenate([np.arange(start, stop) for start, stop in segments])
    return ObservationDataset(
        observation=observation,
        achieved_goal=goals,
        episode_lengths=np.array([stop - start + 1 for start, stop in segments], dtype=np.int64),
        actions=None if actions is None else actions[action_rows],
        metadata=_base_metadata("npy_folder", options),
        source=path,
    )


FOREIGN_LOADERS: dict[str, Callable[[str, LoadOptions], ObservationDataset]] = {
    "minari": load_minari,
    "d4rl": load_d4rl,
    "ogbench": load_ogbench,
    "npy_folder": load_npy_folder,
}


# ---------------------------------------------------------------------------------------------------------------------
# Export


def _export_spaces(
    dataset: ObservationDataset, env: Any | None, action_space: spaces.Space | None
) -> tuple[spaces.Dict, spaces.Space]:
    """
    Observation and action spaces for a Minari export.

    :param dataset: The dataset.
    :param env: Env, env id or None.
    :param action_space: Explicit action space, or None.
    :return: ``(observation_space, action_space)``.
    """
    box = {
        "observation": spaces.Box(-np.inf, np.inf, (dataset.observation_dim,), np.float64),
        "achieved_goal": spaces.Box(-np.inf, np.inf, (dataset.goal_dim,), np.float64),
        "desired_goal": spaces.Box(-np.inf, np.inf, (dataset.goal_dim,), np.float64),
    }
    if action_space is None and env is not None:
        action_space = _env_action_space(env)
    if action_space is None and dataset.actions is not None:
        action_space = spaces.Box(-np.inf, np.inf, (dataset.actions.shape[1],), np.float32)
    if action_space is None:
        raise ValueError("export_to_minari: an action-free dataset needs env=... or action_space=... (NaN actions are stored)")
    return spaces.Dict(box), action_space


def _env_action_space(env: Any) -> spaces.Space:
    """
    Action space of an env or env id.

    :param env: A gymnasium env or registered env id.
    :return: Its action space.
    """
    if not isinstance(env, str):
        return env.action_space
    import gymnasium as gym

    from sb3_diffsubgoal.common.wrappers import register_robotics_envs

    register_robotics_envs()
    made = gym.make(env)
    try:
        return made.action_space
    finally:
        made.close()


def _episode_buffer(index: int, episode: dict[str, np.ndarray], action_space: spaces.Space) -> Any:
    """
    Minari episode buffer of one episode (desired goal = the episode's last achieved goal, rewards 0).

    :param index: Episode id.
    :param episode: Episode dict of :meth:`ObservationDataset.episode`.
    :param action_space: Action space (its shape sizes NaN actions of action-free data).
    :return: A ``minari.data_collector.EpisodeBuffer``.
    """
    from minari.data_collector import EpisodeBuffer

    n_steps = len(episode["observation"]) - 1
    goals = episode["achieved_goal"].astype(np.float64)
    if "actions" in episode:
        actions = episode["actions"].astype(np.float32)
    else:
        actions = np.full((n_steps, *action_space.shape), np.nan, dtype=np.float32)
    truncations = np.zeros(n_steps, dtype=bool)
    truncations[-1] = True
    return EpisodeBuffer(
        id=index,
        observations={
            "observation": episode["observation"].astype(np.float64),
            "achieved_goal": goals,
            "desired_goal": np.repeat(goals[-1:], len(goals), axis=0),
        },
        actions=actions,
        rewards=np.zeros(n_steps, dtype=np.float64),
        terminations=np.zeros(n_steps, dtype=bool),
        truncations=truncations,
        infos={},
    )


def export_to_minari(
    dataset: ObservationDataset,
    dataset_id: str,
    env: Any | None = None,
    *,
    action_space: spaces.Space | None = None,
    algorithm_name: str = "sb3_diffsubgoal",
    description: str | None = None,
    overwrite: bool = False,
) -> str:
    """
    Write an observation dataset as a local Minari dataset (under ``$MINARI_DATASETS_PATH`` or ``~/.minari/datasets``).

    Observations are stored as a dict with ``observation``, ``achieved_goal`` and ``desired_goal`` (the last achieved
    goal of each episode); rewards are 0, the last step of each episode is a truncation. Action-free datasets get NaN
    actions shaped by the env's (or ``action_space``'s) action space.

    :param dataset: The dataset to export.
    :param dataset_id: Minari id ``namespace/name-vN``.
    :param env: Gymnasium env or env id recorded as the dataset env (also gives the action space), or None.
    :param action_space: Action space to record (needed for action-free data when ``env`` is None).
    :param algorithm_name: Name of the data-collecting algorithm stored in the metadata.
    :param description: Free-text description.
    :param overwrite: Replace an existing local dataset with the same id.
    :return: Path of the dataset folder.
    """
    import minari

    folder = minari_root() / dataset_id
    if folder.exists():
        if not overwrite:
            raise FileExistsError(f"Minari dataset {dataset_id!r} already exists at {folder} (pass overwrite=True)")
        shutil.rmtree(folder)
    observation_space, action_space = _export_spaces(dataset, env, action_space)
    buffers = [_episode_buffer(index, episode, action_space) for index, episode in enumerate(dataset.iter_episodes())]
    minari.create_dataset_from_buffers(
        dataset_id,
        buffers,
        env=env,
        algorithm_name=algorithm_name,
        action_space=action_space,
        observation_space=observation_space,
        description=description or f"Exported from {dataset.source} by sb3_diffsubgoal",
        data_format="hdf5",
    )
    return str(folder)
