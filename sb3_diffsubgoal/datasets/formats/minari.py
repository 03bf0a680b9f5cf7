"""
Minari datasets stored locally: finding them by id, loading their hdf5 data directly with h5py, and exporting an
:class:`ObservationDataset` as one. Nothing is downloaded.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import shutil
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
from gymnasium import spaces

from sb3_diffsubgoal.common.atomic import remove_stale_temporaries, temporary_path
from sb3_diffsubgoal.datasets.format import DatasetError, ObservationDataset
from sb3_diffsubgoal.datasets.formats.common import (
    LoadOptions,
    apply_achieved_goal_fn,
    base_metadata,
    missing_goal_fn_error,
    real_array,
    row_count,
    usable_actions,
)

MINARI_DATA_FILE = "main_data.hdf5"
_MINARI_ID = re.compile(r"^[A-Za-z0-9_.-]+(/[A-Za-z0-9_.-]+)*$")
_KNOWN_SUFFIXES = (".npz", ".npy", ".hdf5", ".h5")

# ---------------------------------------------------------------------------------------------------------------------
# Local ids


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


# ---------------------------------------------------------------------------------------------------------------------
# Loading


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
    metadata = base_metadata("minari", options)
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
        observation = real_array(stored["observation"], f"{name}/observations/observation", source, np.float64)
        goals = stored["achieved_goal"][()] if "achieved_goal" in stored else None
    else:
        observation, goals = real_array(stored, f"{name}/observations", source, np.float64), None
    if observation.ndim == 1:
        observation = observation.reshape(-1, 1)
    if options.achieved_goal_fn is not None:
        goals = apply_achieved_goal_fn(options.achieved_goal_fn, observation, f"{source} ({name})")
    elif goals is None:
        raise missing_goal_fn_error(source, f"{name} has no observations/achieved_goal (flat or goal-less observations)")
    episode = {"observation": observation, "achieved_goal": goals}
    if "actions" in group and not hasattr(group["actions"], "keys"):
        episode["actions"] = real_array(group["actions"], f"{name}/actions", source, np.float64)
    return episode


def _episode_order(name: str) -> tuple[int, int, str]:
    """
    Sort key of ``episode_<n>`` group names: by ``n``, names without a number last.

    :param name: The group name.
    :return: The key.
    """
    number = name.split("_", 1)[1]
    return (0, int(number), name) if number.isdigit() else (1, 0, name)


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
            names = sorted((key for key in file if key.startswith("episode_")), key=_episode_order)
            episodes = [_minari_episode(file[name], name, options, data_file) for name in names]
    except OSError as error:
        raise DatasetError(f"{data_file}: cannot read it as an hdf5 file ({error})") from error
    if not episodes:
        raise DatasetError(f"{data_file}: Minari file without 'episode_*' groups (0 episodes)")
    metadata = _minari_metadata(data_file, options)
    states = [{key: episode[key] for key in ("observation", "achieved_goal")} for episode in episodes]
    dataset = ObservationDataset.from_episodes(states, metadata=metadata, source=data_file)
    if not options.keep_actions or not all("actions" in episode for episode in episodes):
        return dataset
    try:
        actions = np.concatenate(
            [episode["actions"].reshape(row_count(episode["actions"], "actions", data_file), -1) for episode in episodes]
        )
    except ValueError as error:
        raise DatasetError(f"{data_file}: key 'actions' has different shapes in different episodes ({error})") from error
    kept_actions = usable_actions(actions, options.keep_actions, data_file)
    if kept_actions is None:
        return dataset
    return ObservationDataset(
        dataset.observation, dataset.achieved_goal, dataset.episode_lengths, kept_actions, metadata=metadata, source=data_file
    )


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
    box: dict[str, spaces.Space] = {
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

    from sb3_diffsubgoal.envs import register_robotics_envs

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
        assert action_space.shape is not None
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


@contextlib.contextmanager
def _minari_root_at(folder: Path) -> Iterator[None]:
    """
    Point Minari's storage root (``$MINARI_DATASETS_PATH``) at another folder for the duration of a block.

    :param folder: The temporary root
    :return: A context manager restoring the previous value
    """
    previous = os.environ.get("MINARI_DATASETS_PATH")
    os.environ["MINARI_DATASETS_PATH"] = str(folder)
    try:
        yield
    finally:
        if previous is None:
            del os.environ["MINARI_DATASETS_PATH"]
        else:
            os.environ["MINARI_DATASETS_PATH"] = previous


def _ensure_namespace(dataset_id: str) -> None:
    """
    Create the Minari namespace of a dataset id under the real root when it does not exist there yet.

    :param dataset_id: ``namespace/name-vN``
    """
    from minari.namespace import create_namespace, list_local_namespaces
    from minari.storage.datasets_root_dir import get_dataset_path
    from minari.utils import parse_dataset_id

    namespace = parse_dataset_id(dataset_id)[0]
    if namespace is None:
        return
    if namespace not in list_local_namespaces():
        create_namespace(namespace)
    get_dataset_path(namespace).mkdir(parents=True, exist_ok=True)


def _swap_in(built: Path, folder: Path) -> None:
    """
    Move a complete dataset folder into place by renames; an existing one is renamed aside first and then removed.

    :param built: The complete folder
    :param folder: Its destination
    """
    folder.parent.mkdir(parents=True, exist_ok=True)
    if not folder.exists():
        os.replace(built, folder)
        return
    replaced = Path(temporary_path(folder))
    os.replace(folder, replaced)
    os.replace(built, folder)
    shutil.rmtree(replaced, ignore_errors=True)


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

    The dataset is written to a hidden staging folder under the Minari root and renamed into place once complete, so a
    crash mid-export leaves no half-written dataset under ``dataset_id`` (with ``overwrite``, the previous one stays
    until the new one is complete).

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

    root = minari_root()
    folder = root / dataset_id
    if folder.exists() and not overwrite:
        raise FileExistsError(f"Minari dataset {dataset_id!r} already exists at {folder} (pass overwrite=True)")
    observation_space, action_space = _export_spaces(dataset, env, action_space)
    buffers = [_episode_buffer(index, episode, action_space) for index, episode in enumerate(dataset.iter_episodes())]
    root.mkdir(parents=True, exist_ok=True)
    remove_stale_temporaries(root)
    staging = Path(temporary_path(root / "minari-export"))  # hidden, so Minari's listings skip it
    try:
        with _minari_root_at(staging):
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
        _ensure_namespace(dataset_id)
        _swap_in(staging / dataset_id, folder)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return str(folder)
