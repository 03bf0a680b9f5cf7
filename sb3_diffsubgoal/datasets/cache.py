"""
Generated datasets cached on disk: the cache folder, the file naming, the checks of the parameters that name a file
(env id, number of steps, seed), the atomic write and the lock that lets one process generate a file while others wait.

The cache folder is ``cache_dir``, else ``$SB3_DIFFSUBGOAL_CACHE``, else the user cache folder of
``platformdirs`` (``~/.cache/sb3_diffsubgoal`` on Linux, under ``$XDG_CACHE_HOME`` when set); a dataset lives
at ``<cache>/datasets/<env_id>_<n_steps>_seed<seed>.npz``, with ``_v<version>`` before ``.npz`` once its generator's
version is above 1 (a generator that changed what it makes does not read its old files). The ``"generated:..."``
source strings that name these files are handled by :mod:`sb3_diffsubgoal.datasets.sources`.
"""

from __future__ import annotations

import logging
import os
import sys

import platformdirs
from filelock import FileLock, Timeout

from sb3_diffsubgoal.datasets.format import ObservationDataset
from sb3_diffsubgoal.datasets.generate import find_generator, generate_dataset

CACHE_ENV_VAR = "SB3_DIFFSUBGOAL_CACHE"
logger = logging.getLogger(__name__)


def cache_root(cache_dir: str | os.PathLike | None = None) -> str:
    """
    Folder of the cache: ``cache_dir``, else ``$SB3_DIFFSUBGOAL_CACHE``, else ``~/.cache/sb3_diffsubgoal``.

    :param cache_dir: Explicit cache folder (wins over the environment variable)
    :return: The cache folder (not created)
    """
    if cache_dir is not None:
        return os.fspath(cache_dir)
    return os.environ.get(CACHE_ENV_VAR) or platformdirs.user_cache_dir("sb3_diffsubgoal")


def check_generation_parameters(env_id: str, n_steps: int, seed: int) -> None:
    """
    Check the parameters that name a generated dataset (the only place where they are checked before generation).

    :param env_id: Env id; non-empty and without path separators (it becomes part of a file name)
    :param n_steps: Number of env steps; an integer >= 1
    :param seed: Seed of the generator; an integer >= 0
    """
    if not isinstance(env_id, str) or not env_id or os.sep in env_id or (os.altsep is not None and os.altsep in env_id):
        raise ValueError(f"env_id must be a non-empty env id without path separators, got {env_id!r}")
    for name, value, minimum in (("n_steps", n_steps, 1), ("seed", seed, 0)):
        if isinstance(value, bool) or not isinstance(value, int):
            raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
        if value < minimum:
            raise ValueError(f"{name} must be >= {minimum}, got {value!r}")


def cache_file(env_id: str, n_steps: int, seed: int, cache_dir: str | os.PathLike | None = None) -> str:
    """
    Path of the cached dataset named by already checked parameters (see :func:`check_generation_parameters`).

    :param env_id: Env id
    :param n_steps: Number of env steps
    :param seed: Seed of the generator
    :param cache_dir: Cache folder (default: ``$SB3_DIFFSUBGOAL_CACHE`` or ``~/.cache/sb3_diffsubgoal``)
    :return: ``<cache>/datasets/<env_id>_<n_steps>_seed<seed>.npz``, or ``..._seed<seed>_v<version>.npz`` when the
        env's generator is at a version above 1 (it may not exist)
    """
    version = find_generator(env_id).version
    suffix = f"_v{version}" if version > 1 else ""
    return os.path.join(cache_root(cache_dir), "datasets", f"{env_id}_{n_steps}_seed{seed}{suffix}.npz")


def write_atomically(dataset: ObservationDataset, path: str) -> None:
    """
    Save a dataset atomically (:meth:`ObservationDataset.save` writes a temporary file beside ``path`` and renames it),
    so that concurrent processes (e.g. Optuna workers) never read a partial file. ``dataset.source`` becomes ``path``,
    as if it had been read from there.

    :param dataset: The dataset to write
    :param path: Destination ``.npz`` path (its folder is created)
    """
    dataset.source = dataset.save(path)


def lock_path(path: str) -> str:
    """
    The lock file guarding the generation of a cached dataset.

    :param path: The cached ``.npz`` path, ``<cache>/datasets/<name>.npz``
    :return: ``<cache>/locks/<name>.npz.lock`` (kept after use, outside ``datasets/``; the lock is the OS lock on it,
        released when its holder exits or dies)
    """
    folder, name = os.path.split(path)
    return os.path.join(os.path.dirname(folder), "locks", name + ".lock")


def ensure_cached(
    env_id: str, n_steps: int, seed: int, cache_dir: str | os.PathLike | None = None
) -> tuple[str, ObservationDataset | None]:
    """
    Make sure the cached dataset named by already checked parameters exists, generating and writing it when absent.

    Processes resolving the same dataset at once take an OS file lock (:func:`lock_path`, :mod:`filelock`): one generates
    and writes the file (atomically), the others wait and then read it; a holder killed mid-generation releases the lock
    with its death, and the next one generates afresh.

    :param env_id: Env id with a dataset generator
    :param n_steps: Number of env steps (transitions)
    :param seed: Seed of the generator
    :param cache_dir: Cache folder (default: ``$SB3_DIFFSUBGOAL_CACHE`` or ``~/.cache/sb3_diffsubgoal``)
    :return: ``(path, dataset)``: the dataset just generated (in memory, so the file need not be read back), or None
        when the file was already there (or another process wrote it meanwhile)
    """
    path = cache_file(env_id, n_steps, seed, cache_dir)
    if os.path.exists(path):  # complete: it only ever appears by an atomic rename
        return path, None
    lock_file = lock_path(path)
    os.makedirs(os.path.dirname(lock_file), exist_ok=True)
    lock = FileLock(lock_file)
    try:
        lock.acquire(timeout=0)
    except Timeout:
        logger.info("waiting for another process to generate %s", path)
        lock.acquire()
    try:
        if os.path.exists(path):
            return path, None
        # a first generation takes minutes for the large envs: say so, with a progress bar on a terminal
        print(f"Generating the {env_id} dataset ({n_steps} steps, seed {seed}) into {path}", file=sys.stderr, flush=True)
        dataset = generate_dataset(env_id, n_steps, seed=seed, progress_bar=sys.stderr.isatty())
        write_atomically(dataset, path)
    finally:
        lock.release()
    return path, dataset


def cached_dataset_path(env_id: str, n_steps: int, seed: int = 0, cache_dir: str | os.PathLike | None = None) -> str:
    """
    Path of the generated dataset ``<cache>/datasets/<env_id>_<n_steps>_seed<seed>.npz``, generated with
    :func:`~sb3_diffsubgoal.datasets.generate_dataset` when absent. The file is written to a temporary name and then
    renamed, so concurrent processes (e.g. Optuna workers) never read a partial file, and only one of them generates it
    (the others wait on ``<cache>/locks/<name>.npz.lock``).

    :param env_id: Env id with a dataset generator, e.g. ``"PointMaze_Medium-v3"``
    :param n_steps: Number of env steps (transitions) of the dataset
    :param seed: Seed of the generator
    :param cache_dir: Cache folder (default: ``$SB3_DIFFSUBGOAL_CACHE`` or ``~/.cache/sb3_diffsubgoal``)
    :return: Path of the ``.npz`` file
    """
    check_generation_parameters(env_id, n_steps, seed)
    return ensure_cached(env_id, n_steps, seed, cache_dir)[0]
