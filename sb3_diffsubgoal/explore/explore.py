"""
ExPLORe (Exploration from Prior data by Labeling Optimistic Reward): Li, Zhang, Geng, Levine, "Accelerating
Exploration with Unlabeled Prior Data", NeurIPS 2023, for goal envs.

SAC trains on batches that are half online experience and half prior transitions (s, a, s') whose rewards were never
recorded. The prior half is labelled optimistically: the reward of its (hindsight) goal plus an RND novelty bonus of
(s, a), the RND predictor being trained on the online transitions, so prior data the agent has not visited yet look
rewarding and draw it there. The online half is HER's.

In the paper a reward model learned from online data gives the prior rows their task reward. In a goal env the reward
of any (achieved goal, goal) pair is known (``compute_reward``), so here the prior rows get the exact reward of a
hindsight goal from their own trajectory: what a learned reward model could at best reproduce.
"""

from __future__ import annotations

from typing import Any, ClassVar, TypeVar

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3 import SAC
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.noise import ActionNoise
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, Schedule
from stable_baselines3.sac.policies import MultiInputPolicy, SACPolicy

from sb3_diffsubgoal.common.atomic import AtomicSaves
from sb3_diffsubgoal.common.deferred_buffer import ReplayBufferOnLearn
from sb3_diffsubgoal.common.rnd import RND
from sb3_diffsubgoal.common.utils import flat_dim
from sb3_diffsubgoal.datasets.format import ObservationDataset
from sb3_diffsubgoal.diffsubgoal.arguments import check_goal_space
from sb3_diffsubgoal.envs import register_robotics_envs
from sb3_diffsubgoal.explore.buffers import ExPLOReReplayBuffer, PriorTransitions, rnd_input

SelfExPLORe = TypeVar("SelfExPLORe", bound="ExPLORe")


class ExPLORe(AtomicSaves, ReplayBufferOnLearn, SAC):
    """
    ExPLORe (Li et al., NeurIPS 2023) on SB3's SAC for goal envs (Dict observations with ``observation``,
    ``achieved_goal`` and ``desired_goal``), with prior data that have actions but no rewards.

    The authors build on RLPD (an ensemble of 10 LayerNorm critics, 20 updates per env step); here the SAC is SB3's, with
    the networks, batch and update ratio every other algorithm of this package gets, so that the prior data make the
    difference. Their RND bonus is unnormalised with weight 1; this package's RND divides it by the running standard
    deviation of the prediction error (a bonus of 1 is a typical online error), with weight ``rnd_coef`` = 0.1, the
    weight of the package's other RND uses: unvisited prior states then score a few times 0.1 per step against the
    reward of -1.

    :param policy: The policy (``"MultiInputPolicy"``)
    :param env: The goal env to learn from (if registered in Gym, can be str)
    :param prior_dataset: Prior trajectories with actions (an ``ObservationDataset`` with ``actions``, e.g. from
        ``generate_dataset(..., keep_actions=True)``); needed to learn, not to predict
    :param prior_ratio: Share of each batch drawn from the prior data (the authors': 0.5)
    :param rnd_coef: Weight of the RND bonus in the prior rows' rewards
    :param rnd_kwargs: Keyword arguments of :class:`~sb3_diffsubgoal.common.rnd.RND` (``net_arch``,
        ``learning_rate``, ``output_dim``)
    :param learning_rate: Learning rate of SAC's optimizers
    :param buffer_size: Size of the online replay buffer
    :param learning_starts: Steps of uniformly random actions before learning starts
    :param batch_size: Minibatch size (online and prior rows together)
    :param tau: Polyak coefficient
    :param gamma: Discount factor
    :param train_freq: Update the model every ``train_freq`` steps
    :param gradient_steps: Gradient steps after each rollout
    :param action_noise: Extra action noise
    :param replay_buffer_class: Replay buffer class (default :class:`ExPLOReReplayBuffer`)
    :param replay_buffer_kwargs: Its keyword arguments (over HER "future" with 4 virtual goals per real one)
    :param ent_coef: SAC's entropy coefficient ("auto" to learn it)
    :param target_update_interval: Update the target network every ``target_update_interval`` gradient steps
    :param target_entropy: Target entropy of the automatic coefficient
    :param stats_window_size: Window of the rollout logging averages
    :param tensorboard_log: Tensorboard log folder (None: no logging)
    :param policy_kwargs: Keyword arguments of SAC's policy
    :param verbose: Verbosity: 0 none, 1 info, 2 debug
    :param seed: Seed of the pseudo-random generators
    :param device: Device (cpu, cuda, ...) the code runs on
    :param _init_setup_model: Whether to build the networks when the instance is created
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {"MultiInputPolicy": MultiInputPolicy}
    policy: SACPolicy
    replay_buffer: ExPLOReReplayBuffer | None  # type: ignore[assignment]

    def __init__(
        self,
        policy: str | type[SACPolicy],
        env: GymEnv | str,
        prior_dataset: ObservationDataset | None = None,
        prior_ratio: float = 0.5,
        rnd_coef: float = 0.1,
        rnd_kwargs: dict[str, Any] | None = None,
        learning_rate: float | Schedule = 3e-4,
        buffer_size: int = 1_000_000,
        learning_starts: int = 1000,
        batch_size: int = 256,
        tau: float = 0.005,
        gamma: float = 0.99,
        train_freq: int | tuple[int, str] = 1,
        gradient_steps: int = 1,
        action_noise: ActionNoise | None = None,
        replay_buffer_class: type[ReplayBuffer] | None = None,
        replay_buffer_kwargs: dict[str, Any] | None = None,
        ent_coef: str | float = "auto",
        target_update_interval: int = 1,
        target_entropy: str | float = "auto",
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
        self.prior_dataset = prior_dataset
        self.rnd_kwargs = dict(rnd_kwargs or {})
        buffer_kwargs = {"n_sampled_goal": 4, "goal_selection_strategy": "future", "prior_ratio": prior_ratio,
                         "rnd_coef": rnd_coef, **(replay_buffer_kwargs or {})}  # fmt: skip
        super().__init__(
            policy,
            env,  # type: ignore[arg-type]
            learning_rate=learning_rate,
            buffer_size=buffer_size,
            learning_starts=learning_starts,
            batch_size=batch_size,
            tau=tau,
            gamma=gamma,
            train_freq=train_freq,
            gradient_steps=gradient_steps,
            action_noise=action_noise,
            replay_buffer_class=ExPLOReReplayBuffer if replay_buffer_class is None else replay_buffer_class,
            replay_buffer_kwargs=buffer_kwargs,
            ent_coef=ent_coef,
            target_update_interval=target_update_interval,
            target_entropy=target_entropy,
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log,
            policy_kwargs=policy_kwargs,
            verbose=verbose,
            seed=seed,
            device=device,
            _init_setup_model=False,
        )
        if _init_setup_model:
            self._setup_model()

    def _setup_model(self) -> None:
        check_goal_space(self.observation_space, "ExPLORe")
        assert isinstance(self.observation_space, spaces.Dict) and isinstance(self.action_space, spaces.Box)
        if self.prior_dataset is not None:
            self.prior_dataset.check_compatible(self.observation_space)
            self._prior = PriorTransitions(self.prior_dataset, self.action_space)  # checks the actions
        super()._setup_model()
        if getattr(self, "rnd", None) is None:  # a loaded model gets its RND from the saved state dict
            input_dim = sum(flat_dim(self.observation_space[key]) for key in ("observation", "achieved_goal"))
            self.rnd = RND(input_dim + flat_dim(self.action_space), **self.rnd_kwargs).to(self.device)
        self._attach_prior()

    def _attach_prior(self) -> None:
        """Hand the prior transitions and the RND module to the replay buffer (once both exist)."""
        if self.replay_buffer is not None and getattr(self, "_prior", None) is not None:
            self.replay_buffer.set_prior(self._prior, self.rnd)

    def _setup_learn(self, *args: Any, **kwargs: Any) -> Any:
        if self.prior_dataset is None:
            raise ValueError("ExPLORe needs prior data to learn: pass prior_dataset= (to the constructor or to load())")
        result = super()._setup_learn(*args, **kwargs)
        self._attach_prior()  # the buffer of a model loaded without env is built in _setup_learn
        return result

    def _store_transition(self, replay_buffer: ReplayBuffer, buffer_action: np.ndarray, *args: Any, **kwargs: Any) -> None:
        """Store the transition, and train the RND predictor on it: the online experience the bonus measures novelty to."""
        assert isinstance(self._last_obs, dict)
        self.rnd.update(th.as_tensor(rnd_input(self._last_obs, buffer_action), device=self.rnd.device))
        super()._store_transition(replay_buffer, buffer_action, *args, **kwargs)

    def load_replay_buffer(self, *args: Any, **kwargs: Any) -> None:
        super().load_replay_buffer(*args, **kwargs)
        self._attach_prior()

    def learn(
        self: SelfExPLORe,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int = 4,
        tb_log_name: str = "ExPLORe",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfExPLORe:
        return super().learn(
            total_timesteps=total_timesteps,
            callback=callback,
            log_interval=log_interval,
            tb_log_name=tb_log_name,
            reset_num_timesteps=reset_num_timesteps,
            progress_bar=progress_bar,
        )

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "prior_dataset", "_prior", "rnd"]

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        state_dicts, tensors = super()._get_torch_save_params()
        return [*state_dicts, "rnd", "rnd.optimizer"], tensors
