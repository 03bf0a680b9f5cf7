"""
Goal-Conditioned Supervised Learning (GCSL): Ghosh, Gupta, Reddy, Fu, Devin, Eysenbach and Levine, "Learning to Reach
Goals via Iterated Supervised Learning", ICLR 2021.

The agent acts toward the env's goals with its current policy; every stored transition (s_t, a_t) is then relabelled
with a goal it reached later in the same episode, g = achieved goal at t' > t, and the policy is trained by maximum
likelihood on those pairs: an action that led to g is a good action for g (the paper's Eq. 2 without the horizon
input: its time-invariant variant). No reward and no critic are used. Continuous actions here use a fixed-variance
Gaussian (the paper discretises them or fits a Gaussian), so the loss is the squared error to the policy's mean.
"""

from __future__ import annotations

from typing import Any, ClassVar, TypeVar

import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.noise import ActionNoise
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, Schedule
from torch.nn import functional as F

from sb3_diffsubgoal.common.atomic import AtomicSaves
from sb3_diffsubgoal.common.deferred_buffer import ReplayBufferOnLearn
from sb3_diffsubgoal.diffsubgoal.arguments import check_goal_space
from sb3_diffsubgoal.envs import register_robotics_envs
from sb3_diffsubgoal.gcsl.buffers import HindsightReplayBuffer
from sb3_diffsubgoal.gcsl.policies import GCSLPolicy, MultiInputPolicy

SelfGCSL = TypeVar("SelfGCSL", bound="GCSL")


def relabelled_action_loss(mean_actions: th.Tensor, actions: th.Tensor) -> th.Tensor:
    """
    GCSL's objective for a fixed-variance Gaussian policy: -log pi(a_t | s_t, g) up to constants, i.e. the mean
    squared error between the policy's mean action and the action taken (both in the scaled space [-1, 1]).

    :param mean_actions: mu(s_t, g) for the relabelled goals, (B, action_dim)
    :param actions: The stored actions a_t, (B, action_dim)
    :return: The loss (0-d)
    """
    return F.mse_loss(mean_actions, actions)


class GCSL(AtomicSaves, ReplayBufferOnLearn):
    """
    Goal-Conditioned Supervised Learning (Ghosh et al., ICLR 2021) for goal envs (Dict observations with
    ``observation``, ``achieved_goal`` and ``desired_goal``).

    :param policy: The policy (``"MultiInputPolicy"``)
    :param env: The goal env to learn from (if registered in Gym, can be str)
    :param learning_rate: Learning rate of Adam, a constant or a function of the remaining progress
    :param buffer_size: Size of the replay buffer
    :param learning_starts: Steps of uniformly random actions before learning starts
    :param batch_size: Minibatch size of each gradient step
    :param train_freq: Update the policy every ``train_freq`` steps (an int or a tuple such as ``(1, "episode")``)
    :param gradient_steps: Gradient steps after each rollout (-1: as many as env steps collected)
    :param action_noise: Extra action noise (the policy already samples from its Gaussian; default: none)
    :param replay_buffer_class: Replay buffer class (default ``HindsightReplayBuffer``: every sample relabelled)
    :param replay_buffer_kwargs: Its keyword arguments (default ``goal_selection_strategy="future"``)
    :param stats_window_size: Window of the rollout logging averages
    :param tensorboard_log: Tensorboard log folder (None: no logging)
    :param policy_kwargs: Keyword arguments of the policy (``net_arch``, ``action_std``, ...)
    :param verbose: Verbosity: 0 none, 1 info, 2 debug
    :param seed: Seed of the pseudo-random generators
    :param device: Device (cpu, cuda, ...) the code runs on
    :param _init_setup_model: Whether to build the networks when the instance is created
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {"MultiInputPolicy": MultiInputPolicy}
    policy: GCSLPolicy

    def __init__(
        self,
        policy: str | type[GCSLPolicy],
        env: GymEnv | str,
        learning_rate: float | Schedule = 1e-3,
        buffer_size: int = 1_000_000,
        learning_starts: int = 1000,
        batch_size: int = 256,
        train_freq: int | tuple[int, str] = 1,
        gradient_steps: int = 1,
        action_noise: ActionNoise | None = None,
        replay_buffer_class: type[ReplayBuffer] | None = None,
        replay_buffer_kwargs: dict[str, Any] | None = None,
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        _init_setup_model: bool = True,
    ) -> None:
        if isinstance(env, str):
            register_robotics_envs()  # SB3 makes the env with gym.make: gymnasium-robotics' ids must be registered
        super().__init__(
            policy,
            env,
            learning_rate,
            buffer_size,
            learning_starts,
            batch_size,
            tau=1.0,  # no target network
            gamma=1.0,  # no bootstrapping: GCSL has no value
            train_freq=train_freq,
            gradient_steps=gradient_steps,
            action_noise=action_noise,
            replay_buffer_class=HindsightReplayBuffer if replay_buffer_class is None else replay_buffer_class,
            replay_buffer_kwargs={"goal_selection_strategy": "future", **(replay_buffer_kwargs or {})},
            policy_kwargs=policy_kwargs,
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log,
            verbose=verbose,
            device=device,
            seed=seed,
            sde_support=False,
            supported_action_spaces=(spaces.Box,),
        )
        if _init_setup_model:
            self._setup_model()

    def _setup_model(self) -> None:
        check_goal_space(self.observation_space, "GCSL")
        super()._setup_model()

    def train(self, gradient_steps: int, batch_size: int = 256) -> None:
        """
        Fit the policy's mean to the actions that reached the relabelled goals.

        :param gradient_steps: Number of gradient steps
        :param batch_size: Minibatch size
        """
        self.policy.set_training_mode(True)
        self._update_learning_rate(self.policy.optimizer)
        losses = []
        for _ in range(gradient_steps):
            data = self.replay_buffer.sample(batch_size, env=self._vec_normalize_env)  # type: ignore[union-attr]
            loss = relabelled_action_loss(self.policy.actor(data.observations), data.actions)
            self.policy.optimizer.zero_grad()
            loss.backward()
            self.policy.optimizer.step()
            losses.append(loss.detach())
        self._n_updates += gradient_steps
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        self.logger.record("train/actor_loss", th.stack(losses).mean().item())

    def learn(
        self: SelfGCSL,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int = 4,
        tb_log_name: str = "GCSL",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfGCSL:
        return super().learn(
            total_timesteps=total_timesteps,
            callback=callback,
            log_interval=log_interval,
            tb_log_name=tb_log_name,
            reset_num_timesteps=reset_num_timesteps,
            progress_bar=progress_bar,
        )

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        return ["policy", "policy.optimizer"], []
