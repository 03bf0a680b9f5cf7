"""
A base for SB3 off-policy algorithms whose replay buffer needs the env (``HerReplayBuffer`` and its subclasses): a
model loaded without an env can still predict, and gets its buffer when an env is set and ``learn`` starts. SB3 builds
the buffer in ``_setup_model`` and asserts an env there, so ``SAC.load(path)`` of a HER model fails without ``env=``.
"""

from __future__ import annotations

from typing import Any

from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm


class ReplayBufferOnLearn(OffPolicyAlgorithm):
    """
    Put before the algorithm in the bases (``class Algo(ReplayBufferOnLearn, SAC)``): the replay buffer of a model
    without env is built by the first ``learn`` after ``set_env``, with the arguments SB3 would have used.
    """

    def _setup_model(self) -> None:
        defer_buffer = self.env is None and self.replay_buffer is None
        if defer_buffer:
            self.replay_buffer = ReplayBuffer.__new__(ReplayBuffer)  # placeholder: the base class then builds none
        super()._setup_model()
        if defer_buffer:
            self.replay_buffer = None

    def _make_replay_buffer(self) -> None:
        assert self.env is not None, f"{type(self).__name__} needs an env to train: pass env= to load() or call set_env()"
        assert self.replay_buffer_class is not None
        self.replay_buffer = self.replay_buffer_class(
            self.buffer_size,
            self.observation_space,
            self.action_space,
            env=self.env,  # type: ignore[call-arg]
            device=self.device,
            n_envs=self.n_envs,
            optimize_memory_usage=self.optimize_memory_usage,
            **self.replay_buffer_kwargs,
        )

    def _setup_learn(self, *args: Any, **kwargs: Any) -> Any:
        if self.replay_buffer is None:
            self._make_replay_buffer()
        return super()._setup_learn(*args, **kwargs)
