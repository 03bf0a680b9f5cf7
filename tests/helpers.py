"""Helpers shared by the test modules (short PointMaze episodes, deep equality of saved states)."""

from __future__ import annotations

import torch as th

from sb3_diffsubgoal.common.wrappers import make_goal_env

ENV_ID = "PointMaze_UMaze-v3"
EPISODE_STEPS = 50
# Tiny DiffSubgoal settings for fast tests
TINY = dict(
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
# Smaller still, for envs with short (40-50 step) episodes: 16-wide nets, 20 pretraining steps, warm-up 50
MICRO = {**TINY, "buffer_size": 5000, "value_net_arch": (16,), "subgoal_net_arch": (16,)}
MICRO.update(learning_starts=50, pretrain_steps=20, pretrain_batch_size=32)


def make_env():
    """PointMaze UMaze that ends at the goal or after 50 steps, reporting ``is_success``."""
    return make_goal_env(ENV_ID, continuing_task=False, max_episode_steps=EPISODE_STEPS)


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
