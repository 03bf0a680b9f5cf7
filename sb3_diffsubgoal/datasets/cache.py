"""
Generated datasets cached on disk, and the ``"generated:<env_id>?n_steps=<N>&seed=<S>"`` source strings that name them.

A source string lets a hyperparameter file (rl-zoo3 YAML) ask for an offline dataset that is generated once by the
env's scripted generator and reused afterwards: ``resolve_dataset_source("generated:PointMaze_UMaze-v3?n_steps=200000")``
returns ``<cache>/datasets/PointMaze_UMaze-v3_200000_seed0.npz``, generating it first when it is absent.
The cache folder is ``cache_dir``, else ``$SB3_DIFFSUBGOAL_CACHE``, else ``~/.cache/sb3_diffsubgoal``.
"""

from __future__ import annotations

import os
import tempfile

GENERATED_PREFIX = "generated:"
CACHE_ENV_VAR = "SB3_DIFFSUBGOAL_CACHE"
_SOURCE_PARAMETERS = ("n_steps", "seed")


def cache_root(cache_dir: str | os.PathLike | None = None) -> str:
    """
    Folder of the cache: ``cache_dir``, else ``$SB3_DIFFSUBGOAL_CACHE``, else ``~/.cache/sb3_diffsubgoal``.

    :param cache_dir: Explicit cache folder (wins over the environment variable)
    :return: The cache folder (not created)
    """
    if cache_dir is not None:
        return os.fspath(cache_dir)
    return os.environ.get(CACHE_ENV_VAR) or os.path.join(os.path.expanduser("~"), ".cache", "sb3_diffsubgoal")


def cached_dataset_path(env_id: str, n_steps: int, seed: int = 0, cache_dir: str | os.PathLike | None = None) -> str:
    """
    Path of the generated dataset ``<cache>/datasets/<env_id>_<n_steps>_seed<seed>.npz``, generated with
    :func:`~sb3_diffsubgoal.datasets.generate_dataset` when absent. The file is written to a temporary name and then
    renamed, so concurrent processes (e.g. Optuna workers) never read a partial file.

    :param env_id: Env id with a dataset generator, e.g. ``"PointMaze_Medium-v3"``
    :param n_steps: Number of env steps (transitions) of the dataset
    :param seed: Seed of the generator
    :param cache_dir: Cache folder (default: ``$SB3_DIFFSUBGOAL_CACHE`` or ``~/.cache/sb3_diffsubgoal``)
    :return: Path of the ``.npz`` file
    """
    if isinstance(n_steps, bool) or not isinstance(n_steps, int) or n_steps < 1:
        raise ValueError(f"n_steps must be an integer >= 1, got {n_steps!r}")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ValueError(f"seed must be an integer >= 0, got {seed!r}")
    if not env_id or os.sep in env_id or (os.altsep is not None and os.altsep in env_id):
        raise ValueError(f"env_id must be a non-empty env id without path separators, got {env_id!r}")
    folder = os.path.join(cache_root(cache_dir), "datasets")
    path = os.path.join(folder, f"{env_id}_{n_steps}_seed{seed}.npz")
    if os.path.exists(path):
        return path

    from sb3_diffsubgoal.datasets.generate import generate_dataset

    dataset = generate_dataset(env_id, n_steps, seed=seed, progress_bar=False)
    os.makedirs(folder, exist_ok=True)
    handle, temporary = tempfile.mkstemp(dir=folder, prefix=f".{env_id}_", suffix=".npz")
    os.close(handle)
    try:
        written = dataset.save(temporary)
        os.chmod(written, 0o644)  # mkstemp creates owner-only files
        os.replace(written, path)
    finally:
        for leftover in {temporary, temporary + ".npz"}:
            if os.path.exists(leftover):
                os.remove(leftover)
    return path


def is_generated_source(source: object) -> bool:
    """
    Whether ``source`` is a ``"generated:..."`` dataset source string.

    :param source: Any ``offline_dataset`` value
    :return: True for strings starting with ``"generated:"``
    """
    return isinstance(source, str) and source.startswith(GENERATED_PREFIX)


def parse_dataset_source(source: str) -> tuple[str, int, int]:
    """
    Split ``"generated:<env_id>?n_steps=<N>&seed=<S>"`` (``seed`` optional, default 0) into its parts.

    :param source: The source string
    :return: ``(env_id, n_steps, seed)``
    """
    if not is_generated_source(source):
        raise ValueError(f"dataset source must start with {GENERATED_PREFIX!r}, got {source!r}")
    body = source[len(GENERATED_PREFIX) :]
    env_id, separator, query = body.partition("?")
    if not env_id:
        raise ValueError(f"dataset source {source!r}: missing env id after {GENERATED_PREFIX!r}")
    if not separator or not query:
        raise ValueError(f"dataset source {source!r}: missing '?n_steps=<N>' after the env id {env_id!r}")
    values: dict[str, int] = {}
    for item in query.split("&"):
        key, equals, text = item.partition("=")
        if not equals or not key:
            raise ValueError(f"dataset source {source!r}: parameter {item!r} is not of the form key=value")
        if key not in _SOURCE_PARAMETERS:
            raise ValueError(f"dataset source {source!r}: unknown parameter {key!r} (known: {', '.join(_SOURCE_PARAMETERS)})")
        if key in values:
            raise ValueError(f"dataset source {source!r}: parameter {key!r} is given twice")
        try:
            values[key] = int(text)
        except ValueError:
            raise ValueError(f"dataset source {source!r}: {key}={text!r} is not an integer") from None
    if "n_steps" not in values:
        raise ValueError(f"dataset source {source!r}: missing parameter 'n_steps'")
    if values["n_steps"] < 1:
        raise ValueError(f"dataset source {source!r}: n_steps must be >= 1, got {values['n_steps']}")
    seed = values.get("seed", 0)
    if seed < 0:
        raise ValueError(f"dataset source {source!r}: seed must be >= 0, got {seed}")
    return env_id, values["n_steps"], seed


def dataset_source(env_id: str, n_steps: int, seed: int = 0) -> str:
    """
    The source string naming a cached generated dataset (inverse of :func:`parse_dataset_source`).

    :param env_id: Env id with a dataset generator
    :param n_steps: Number of env steps
    :param seed: Seed of the generator
    :return: ``"generated:<env_id>?n_steps=<n_steps>&seed=<seed>"``
    """
    return f"{GENERATED_PREFIX}{env_id}?n_steps={n_steps}&seed={seed}"


def resolve_dataset_source(source: str, cache_dir: str | os.PathLike | None = None) -> str:
    """
    Path of the cached dataset a ``"generated:<env_id>?n_steps=<N>&seed=<S>"`` string names, generating it if needed.

    :param source: The source string (``seed`` is optional, default 0)
    :param cache_dir: Cache folder (default: ``$SB3_DIFFSUBGOAL_CACHE`` or ``~/.cache/sb3_diffsubgoal``)
    :return: Path of the ``.npz`` file
    """
    env_id, n_steps, seed = parse_dataset_source(source)
    from sb3_diffsubgoal.datasets.generate import find_generator

    try:
        find_generator(env_id)
    except ValueError as error:
        raise ValueError(f"dataset source {source!r}: {error}") from None
    return cached_dataset_path(env_id, n_steps, seed=seed, cache_dir=cache_dir)
