"""
Helpers shared by the test modules: the one tiny config, short PointMaze episodes, small log readers, deep equality.

Every test that builds DiffSubgoal (or plain SAC) starts from ``TINY``: ``tiny(**overrides)`` for a one-off change,
the named variations below where several tests need the same one.
"""

from __future__ import annotations

import copy
import csv
import importlib
import sys
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np
import torch as th

from sb3_diffsubgoal.common.wrappers import make_goal_env
from sb3_diffsubgoal.diffsubgoal import DiffSubgoal

ENV_ID = "PointMaze_UMaze-v3"
EPISODE_STEPS = 50
UMAZE_STEPS = 3000  # the umaze_dataset fixture: 6 episodes of 500 steps
# The tests' DiffSubgoal config: 16-wide policy, 32-wide V and pi_h, 100 pretraining steps, warm-up 100
TINY: dict[str, Any] = dict(
    buffer_size=10_000,
    policy_kwargs=dict(net_arch=[16]),
    value_net_arch=(32,),
    subgoal_net_arch=(32,),
    pretrain_steps=100,
    pretrain_batch_size=64,
    batch_size=32,
    n_subgoal_samples=4,
    learning_starts=100,
    seed=0,
)
# The arguments of TINY that plain SAC takes too
SAC_KEYS = ("buffer_size", "policy_kwargs", "batch_size", "learning_starts", "seed")


def tiny(**overrides: Any) -> dict[str, Any]:
    """
    ``TINY`` with ``overrides``, as a fresh dict (TINY's nested values copied, so a test cannot change another's
    config; the overrides are used as given: a dataset is passed on, not copied).

    :param overrides: Arguments to change or add.
    :return: DiffSubgoal keyword arguments.
    """
    return {**copy.deepcopy(TINY), **overrides}


def tiny_sac(**overrides: Any) -> dict[str, Any]:
    """
    The SAC arguments of ``TINY`` (buffer, 16-wide nets, batch 32, warm-up 100, seed 0) with ``overrides``.

    :param overrides: Arguments to change or add (``replay_buffer_class``, ``device``, ...).
    :return: SAC keyword arguments.
    """
    base = tiny()
    return {**{key: base[key] for key in SAC_KEYS}, **overrides}


# Smaller still, for envs with short (40-50 step) episodes: 16-wide nets, 20 pretraining steps, warm-up 50
MICRO = tiny(
    buffer_size=5000,
    value_net_arch=(16,),
    subgoal_net_arch=(16,),
    learning_starts=50,
    pretrain_steps=20,
    pretrain_batch_size=32,
)


def make_env():
    """PointMaze UMaze that ends at the goal or after 50 steps, reporting ``is_success``."""
    return make_goal_env(ENV_ID, continuing_task=False, max_episode_steps=EPISODE_STEPS)


def make_model(env, **overrides: Any) -> DiffSubgoal:
    """DiffSubgoal on ``env`` with :func:`tiny` ``(**overrides)``."""
    return DiffSubgoal("MultiInputPolicy", env, **tiny(**overrides))


def count_pretrain_calls(model) -> list[int]:
    """Record ``model.num_timesteps`` at each call of ``model.pretrain`` (patched on the instance)."""
    calls: list[int] = []
    original = model.pretrain

    def counted(*args, **kwargs):
        calls.append(model.num_timesteps)
        return original(*args, **kwargs)

    model.pretrain = counted
    return calls


def read_csv(path) -> list[dict[str, str]]:
    """Rows of an SB3 ``progress.csv``."""
    with open(path) as file:
        return list(csv.DictReader(file))


def column(rows: list[dict[str, str]], key: str) -> list[float]:
    """The logged values of ``key`` (rows where it was not logged are skipped)."""
    return [float(row[key]) for row in rows if row.get(key) not in (None, "")]


def stack_obs(observations: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """Stack single goal observations into one batch."""
    return {key: np.stack([obs[key] for obs in observations]) for key in observations[0]}


def assert_same(a, b, name: str = "") -> None:
    """Recursive equality of state dicts, optimizer states, tensors and plain values."""
    if isinstance(a, dict):
        assert isinstance(b, dict) and a.keys() == b.keys(), name
        for key in a:
            assert_same(a[key], b[key], f"{name}.{key}")
    elif isinstance(a, list | tuple):
        assert len(a) == len(b), name
        for index, (x, y) in enumerate(zip(a, b, strict=True)):
            assert_same(x, y, f"{name}[{index}]")
    elif isinstance(a, th.Tensor):
        assert th.equal(a, b), name
    else:
        assert a == b, name


REPO = Path(__file__).resolve().parent.parent


def import_benchmark_script(name: str) -> ModuleType:
    """Import ``benchmarks/<name>.py`` as the module ``name`` (the scripts import their siblings, such as
    ``provenance``, so ``benchmarks/`` is on ``sys.path`` while it loads)."""
    folder = str(REPO / "benchmarks")
    sys.path.insert(0, folder)
    try:
        return importlib.import_module(name)
    finally:
        sys.path.remove(folder)


def assert_diffsubgoal_learns_on_widened_goals(env, goals, goal_dim: int) -> None:
    """
    DiffSubgoal trains on a position-in-goal wrapper's env and data (``goal_threshold`` 0.05 over the whole goal), with
    ``goal_dim``-D subgoals, and a goal whose position part (the first 3) is elsewhere is not reached.
    """
    from sb3_diffsubgoal import DiffSubgoal

    model = DiffSubgoal("MultiInputPolicy", env, **tiny(offline_dataset=goals, subgoal_steps=5, goal_threshold=0.05))
    model.learn(250)
    observation, _ = env.reset(seed=1)
    assert model.predict_subgoal(observation).shape[-1] == goal_dim
    achieved = goals.achieved_goal[:1]
    position_elsewhere = achieved.copy()
    position_elsewhere[:, :3] += 0.2
    assert model.replay_buffer.goal_reached(achieved, achieved).tolist() == [True]
    assert model.replay_buffer.goal_reached(achieved, position_elsewhere).tolist() == [False]


def widened_dataset(env, env_id: str, n_steps: int, widen) -> tuple:
    """
    Generated data of ``env_id`` and ``widen(data)``, for a position-in-goal wrapper ``env``: the bare data do not fit
    the wrapped env (its ``achieved_goal`` is wider), the widened ones do.

    :return: ``(data, widened data)``
    """
    import pytest

    from sb3_diffsubgoal.datasets import generate_dataset

    data = generate_dataset(env_id, n_steps, seed=0, progress_bar=False)
    with pytest.raises(ValueError, match="achieved_goal"):
        data.check_compatible(env)
    goals = widen(data)
    goals.check_compatible(env)
    return data, goals
