"""Small torch helpers shared by the offline models and the algorithm."""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.torch_layers import create_mlp
from torch import nn


def build_mlp(
    input_dim: int,
    output_dim: int,
    net_arch: Sequence[int],
    activation_fn: type[nn.Module] = nn.ReLU,
    layer_norm: bool = False,
) -> nn.Sequential:
    """
    Build a multi-layer perceptron ``Linear -> [LayerNorm] -> activation`` per hidden layer, then a linear output
    (SB3's ``create_mlp``, the LayerNorm as one of its ``post_linear_modules``).

    :param input_dim: Size of the input vector
    :param output_dim: Size of the output vector
    :param net_arch: Width of each hidden layer
    :param activation_fn: Activation class applied after each hidden layer
    :param layer_norm: Whether to add a LayerNorm after each hidden linear layer
    :return: The network
    """
    post_linear_modules: list[type[nn.Module]] | None = [nn.LayerNorm] if layer_norm else None
    return nn.Sequential(
        *create_mlp(input_dim, output_dim, list(net_arch), activation_fn, post_linear_modules=post_linear_modules)
    )


class Normalizer(nn.Module):
    """
    Per-dimension affine normalisation ``(x - mean) / std`` whose statistics are module buffers,
    so they are saved and restored with the model (no VecNormalize needed).
    It also keeps the data bounds, used to clip generated goals to the region the data covers.

    :param dim: Size of the vectors to normalise
    """

    mean: th.Tensor
    std: th.Tensor
    low: th.Tensor
    high: th.Tensor

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.register_buffer("mean", th.zeros(dim))
        self.register_buffer("std", th.ones(dim))
        self.register_buffer("low", th.full((dim,), -np.inf))
        self.register_buffer("high", th.full((dim,), np.inf))

    def fit(self, data: np.ndarray, min_std: float = 1e-3) -> None:
        """
        Set the statistics from a data matrix.

        :param data: Array of shape (n, dim)
        :param min_std: Lower bound on the standard deviation, so constant dimensions stay finite
        """
        data = np.asarray(data, dtype=np.float64)
        self.mean.copy_(th.as_tensor(data.mean(axis=0)))
        self.std.copy_(th.as_tensor(np.maximum(data.std(axis=0), min_std)))
        self.low.copy_(th.as_tensor(data.min(axis=0)))
        self.high.copy_(th.as_tensor(data.max(axis=0)))

    def forward(self, x: th.Tensor) -> th.Tensor:
        return (x - self.mean) / self.std

    def unnormalize(self, x: th.Tensor) -> th.Tensor:
        return x * self.std + self.mean

    def clip(self, x: th.Tensor) -> th.Tensor:
        """Clip un-normalised vectors to the bounds of the data the statistics were fitted on."""
        return th.maximum(th.minimum(x, self.high), self.low)


def fused_polyak_update(params: Iterable[th.Tensor], target_params: Iterable[th.Tensor], tau: float) -> None:
    """
    ``target = (1 - tau) * target + tau * param`` for every pair, as SB3's ``polyak_update`` computes it (same
    operations, same results) but with one multi-tensor (``torch._foreach``) kernel per operation instead of two
    per parameter.

    :param params: Parameters of the online network
    :param target_params: The matching parameters of the target network, updated in place
    :param tau: Polyak coefficient (1: copy)
    """
    with th.no_grad():
        targets = [target.data for target in target_params]
        sources = [param.data for param in params]
        if len(targets) != len(sources):
            raise ValueError(f"fused_polyak_update: {len(sources)} parameters for {len(targets)} target parameters")
        if targets:
            th._foreach_mul_(targets, 1 - tau)
            th._foreach_add_(targets, sources, alpha=tau)


def adam_kwargs(optimizer_kwargs: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """
    Keyword arguments of ``torch.optim.Adam`` with the fused (one kernel for all parameters) implementation unless
    ``optimizer_kwargs`` chooses one (``fused`` or ``foreach``): same update, about 3x cheaper on small networks.

    :param optimizer_kwargs: The user's keyword arguments (kept, they take precedence)
    :return: The keyword arguments to pass
    """
    kwargs = dict(optimizer_kwargs or {})
    if "fused" not in kwargs and "foreach" not in kwargs:
        kwargs["fused"] = True
    return kwargs


def linear_schedule_value(start: float, end: float, duration: int, step: int) -> float:
    """
    Value of a linear schedule from ``start`` to ``end`` over ``duration`` steps, constant afterwards.

    :param start: Value at step 0
    :param end: Value from step ``duration`` on
    :param duration: Number of steps of the ramp (0: always ``end``)
    :param step: Current step
    :return: The scheduled value
    """
    if duration <= 0:
        return end
    fraction = min(max(step, 0) / duration, 1.0)
    return start + fraction * (end - start)


def high_level_state(observation: Mapping[str, Any]) -> Any:
    """
    Input ``s`` of V(s, g) and of the subgoal policy pi_h(g_sub | s, g): ``[observation, achieved_goal]``, flattened
    per row. The achieved goal is appended because some observations leave it out (AntMaze's omits the torso xy).

    :param observation: Batched goal observation with ``observation`` and ``achieved_goal`` (numpy arrays or torch
        tensors, (B, ...) each); other keys are ignored
    :return: Array or tensor (B, observation_dim + goal_dim)
    """
    parts = (observation["observation"], observation["achieved_goal"])
    if isinstance(parts[0], th.Tensor):
        return th.cat([part.flatten(1).float() for part in parts], dim=1)
    return np.concatenate([np.asarray(part).reshape(len(part), -1) for part in parts], axis=1)


def flat_dim(space: spaces.Space) -> int:
    """
    :param space: A ``Box`` space (or any space with a shape)
    :return: The number of entries of one flattened element
    """
    assert space.shape is not None, f"{space} has no shape"
    return int(np.prod(space.shape))


def goal_reached_by_reward(
    compute_reward: Any, achieved_goal: np.ndarray, desired_goal: np.ndarray, infos: list
) -> np.ndarray:
    """
    The package's success test on goals from a goal env's ``compute_reward``: an achieved goal reaches a desired goal
    when its reward equals the reward of the desired goal itself.

    :param compute_reward: ``compute_reward(achieved (B, G), desired (B, G), infos) -> (B,)`` of the env
    :param achieved_goal: (B, G) achieved goals
    :param desired_goal: (B, G) desired goals
    :param infos: One info dict per row, passed to ``compute_reward``
    :return: (B,) booleans
    """
    reward = np.asarray(compute_reward(achieved_goal, desired_goal, infos), dtype=np.float64)
    return np.isclose(reward, np.asarray(compute_reward(desired_goal, desired_goal, infos), dtype=np.float64))


# The info keys envs report success under besides SB3's ``is_success``: PointMaze, AntMaze, metaworld, OGBench
# ("success"), the kitchen ("goal_achieved")
SUCCESS_KEYS = ("success", "goal_achieved")


def reported_success(info: Mapping[str, Any]) -> bool | None:
    """
    The success a step's info reports: ``info["is_success"]``, else the first of :data:`SUCCESS_KEYS` it has.

    :param info: One step's info dict
    :return: The success, or None when the info reports none
    """
    for key in ("is_success", *SUCCESS_KEYS):
        if key in info:
            return bool(info[key])
    return None
