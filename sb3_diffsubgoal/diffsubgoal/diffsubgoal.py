"""DiffSubgoal: goal-reaching SAC guided by diffusion subgoals learned from action-free observations."""

from __future__ import annotations

import os
import time
import warnings
from collections.abc import Sequence
from typing import Any, ClassVar, TypeVar

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3 import SAC
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.callbacks import BaseCallback, CallbackList, CheckpointCallback, EventCallback
from stable_baselines3.common.noise import ActionNoise
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, Schedule
from stable_baselines3.common.vec_env import VecEnv, is_vecenv_wrapped

from sb3_diffsubgoal.common.atomic import AtomicSaves
from sb3_diffsubgoal.common.buffers import DiffSubgoalHerReplayBuffer
from sb3_diffsubgoal.common.checkpoints import pretrain_checkpoint_name
from sb3_diffsubgoal.common.deferred_buffer import ReplayBufferOnLearn
from sb3_diffsubgoal.common.guards import check_finite_parameters
from sb3_diffsubgoal.common.metrics import TrainingMetrics
from sb3_diffsubgoal.common.rnd import RND
from sb3_diffsubgoal.common.utils import adam_kwargs, flat_dim, high_level_state
from sb3_diffsubgoal.common.wrappers import (
    CONTINUING_GOAL_ENV_PREFIXES,
    VecSuccessInfoWrapper,
    add_success_info_to_eval_envs,
)
from sb3_diffsubgoal.datasets import check_dataset_source, load_dataset_source
from sb3_diffsubgoal.datasets.sources import DatasetSource
from sb3_diffsubgoal.diffsubgoal.arguments import check_goal_space, check_hyperparameters, her_buffer_kwargs
from sb3_diffsubgoal.diffsubgoal.guided_sac import GuidedSAC
from sb3_diffsubgoal.diffsubgoal.policies import DiffSubgoalPolicy, MultiInputPolicy, NormalizedCombinedExtractor
from sb3_diffsubgoal.diffsubgoal.subgoal_tracking import (
    SubgoalState,
    advance_subgoals,
    as_goal_batch,
    with_subgoals,
    with_subgoals_in_terminal_observations,
)
from sb3_diffsubgoal.envs import register_robotics_envs
from sb3_diffsubgoal.subgoals.diffusion import DiffusionSubgoalPolicy
from sb3_diffsubgoal.subgoals.trainer import SubgoalTrainer
from sb3_diffsubgoal.subgoals.value import GoalValueNetwork

SelfDiffSubgoal = TypeVar("SelfDiffSubgoal", bound="DiffSubgoal")
# The network and batch sizes of the paper (appendix tables), for a GPU: DiffSubgoal(..., **PAPER_SIZES). The
# constructor's defaults are CPU-sized (V 2x256, batch 256, 10k pretraining steps: about 3 min on one core).
PAPER_SIZES: dict[str, Any] = {
    "value_net_arch": (512, 512, 512),
    "pretrain_batch_size": 1024,
    "pretrain_steps": 20_000,
    "batch_size": 1024,
    "policy_kwargs": {"net_arch": [512, 512, 512]},
}


def _callbacks_in(callback: BaseCallback) -> list[BaseCallback]:
    """``callback`` and every callback inside it (the members of a ``CallbackList``, an ``EventCallback``'s child)."""
    found = [callback]
    if isinstance(callback, CallbackList):
        for member in callback.callbacks:
            found += _callbacks_in(member)
    if isinstance(callback, EventCallback) and callback.callback is not None:
        found += _callbacks_in(callback.callback)
    return found


class DiffSubgoal(AtomicSaves, ReplayBufferOnLearn, GuidedSAC):
    """
    Goal-reaching policy learning from non-expert, action-free observations with diffusion subgoal guidance
    (Huang et al., CoRL 2024, https://arxiv.org/abs/2409.03996).

    Offline (once, inside ``learn``): a state-goal value V(s, g) (goal-conditioned IQL) and a diffusion high-level
    policy pi_h(g_sub | s, g) are trained on observation-only trajectories. Online: a low-level SAC acts on
    ``{observation, achieved_goal, desired_goal := g_sub}``, learns from HER-relabelled sparse rewards, and its
    actor is guided by a critic of the intrinsic reward ``2 sigma(V̄(s', g_sub) - V̄(s, g_sub)) - 1``.
    Without a dataset, V and pi_h learn from the agent's own finished episodes.

    :param policy: The policy model to use ("MultiInputPolicy")
    :param env: A goal env (Dict observations with ``observation``, ``achieved_goal``, ``desired_goal``)
    :param learning_rate: Learning rate of the SAC actor, critics, guidance critic and entropy coefficient
    :param buffer_size: Size of the online replay buffer
    :param learning_starts: Number of uniform random steps before the low-level policy acts and learns
    :param batch_size: Minibatch size of each low-level gradient step
    :param tau: Polyak coefficient of the SAC target critics
    :param gamma: Discount factor (also used by V)
    :param train_freq: Update the model every ``train_freq`` steps (int or tuple (frequency, unit))
    :param gradient_steps: Gradient steps after each rollout (-1: as many as env steps)
    :param action_noise: Optional action noise
    :param replay_buffer_class: Replay buffer class; must be (a subclass of) :class:`DiffSubgoalHerReplayBuffer`
    :param replay_buffer_kwargs: Keyword arguments of the buffer; they override DiffSubgoal's defaults
        (4 HER goals per transition, exponential future offsets of scale ``subgoal_steps``, 0/-1 rewards)
    :param optimize_memory_usage: Not supported by HER buffers
    :param n_steps: Accepted for SAC compatibility and ignored with a warning (DiffSubgoal's HER buffer learns from
        1-step transitions, as SAC with a HER buffer does)
    :param ent_coef: SAC entropy coefficient ("auto" to learn it)
    :param target_update_interval: Critic target update interval, in gradient steps
    :param target_entropy: Target entropy when learning ``ent_coef``
    :param use_sde: Whether to use generalized State Dependent Exploration
    :param sde_sample_freq: gSDE noise resampling frequency
    :param use_sde_at_warmup: Use gSDE instead of uniform sampling during the warm up phase
    :param stats_window_size: Window size of the rollout logging
    :param tensorboard_log: The log location for tensorboard (if None, no logging)
    :param policy_kwargs: Additional arguments to be passed to the policy on creation
    :param verbose: Verbosity level: 0 no output, 1 info, 2 debug
    :param seed: Seed for the pseudo random generators
    :param device: Device (cpu, cuda, ...) on which the code should be run
    :param offline_dataset: Observation-only data: a path or local Minari id accepted by ``load_dataset``, an
        ``ObservationDataset``, or ``"generated:<env_id>?n_steps=<N>&seed=<S>"`` (made by ``generate_dataset`` on the
        first ``learn`` and cached); None to learn V and the subgoal policy from online episodes only
    :param allow_dataset_env_mismatch: Accept an offline dataset recorded in another env (its ``env_id`` metadata or
        the region its goals cover do not match the env): for deliberate transfer
    :param subgoal_steps: Subgoal horizon k: subgoals are the states ~k steps ahead (paper: 25, 50 for
        AntMaze-Ultra, 15 for Fetch and Sawyer); also the scale of the HER offsets
    :param subgoal_interval: Env steps between two subgoal proposals (the reference re-plans every step: 1);
        subgoals are also refreshed at episode starts
    :param pretrain_steps: Offline gradient steps of V (and of the subgoal policy, unless ``subgoal_pretrain_steps``
        is given), run once at the first ``learn``
    :param subgoal_pretrain_steps: Offline gradient steps of the subgoal policy where they should differ from V's
        ``pretrain_steps`` (None: the same). The offline phase then runs the larger number of steps, V's first and
        the subgoal policy's last: with fewer steps the policy trains on the most trained V, with more its first
        ones see V still training. To tell apart what V's training and the subgoal policy's buy
    :param pretrain_batch_size: Batch size of the offline models (paper: 1024; the CPU-sized defaults of
        ``pretrain_steps``, ``pretrain_batch_size`` and ``value_net_arch`` are those of the benchmarks, the paper's
        sizes are :data:`PAPER_SIZES`, meant for a GPU)
    :param value_net_arch: Hidden widths of each value head (paper: 512, 512, 512)
    :param subgoal_net_arch: Hidden widths of the diffusion noise predictor (paper: 256, 256)
    :param subgoal_policy_kwargs: Extra keyword arguments of
        :class:`~sb3_diffsubgoal.subgoals.diffusion.DiffusionSubgoalPolicy` (e.g. ``activation_fn=nn.Mish``, ``beta_max``)
    :param subgoal_learning_rate: Adam learning rate of V and of the subgoal policy (paper: 3e-4)
    :param expectile: IQL expectile of V (paper: 0.7)
    :param awr_temperature: Temperature beta of the advantage weights (paper: 1.0)
    :param subgoal_loss_weight: Weight of the advantage-weighted sample error in the high-level loss
    :param n_diffusion_steps: Diffusion steps N (paper: 5)
    :param n_subgoal_samples: Samples averaged into one subgoal when acting (paper: 32)
    :param guidance_coef_start: Initial weight c of the guidance critic in the actor loss
    :param guidance_coef_end: Final weight c of the guidance critic
    :param guidance_decay_steps: Gradient steps over which c decays linearly (reference: 70k)
    :param guidance_goal: Goal of the exploration guidance. "pursued_subgoal" (the paper and its reference code):
        Q_g is trained on the subgoal the agent pursued at each stored step and the actor term uses the policy's
        deterministic action under that subgoal. "relabelled_goal" (this package before 0.1.0): Q_g and the actor
        term use the batch's goal, HER-relabelled in most rows, and the sampled action
    :param rnd_coef: Weight of the RND exploration bonus added to the low-level rewards (0 disables it)
    :param rnd_kwargs: Keyword arguments of :class:`~sb3_diffsubgoal.common.rnd.RND`
    :param online_subgoal_training: Keep training V and the subgoal policy online on the trajectory store (the
        finished online episodes are added to it). None: only when there is no offline dataset
    :param goal_threshold: Distance at which a goal counts as reached; None uses the env's ``compute_reward``
    :param subgoal_seed: Seed of the subgoal noise used by deterministic predictions
    :param use_subgoals: Let the high-level policy propose subgoals; False: the low level pursues the env's goal, the
        guidance critic and V still on it (the paper's "no subgoals" ablation)
    :param normalize_low_level: Normalise the inputs of the low-level SAC (actor, critics, guidance critic) per key
        with the offline dataset's statistics (``achieved_goal`` and ``desired_goal`` both with the achieved goals'),
        fitted once when the dataset is first loaded and saved with the model
        (:class:`~sb3_diffsubgoal.diffsubgoal.policies.NormalizedCombinedExtractor`); what ``VecNormalize`` gives SB3's
        SAC+HER. Needs ``offline_dataset``. Default False (the behaviour of the committed benchmarks)
    :param failure_terminations: Treat the env's terminations without success (``terminated``, no
        ``info["is_success"]``, e.g. :class:`~sb3_diffsubgoal.common.wrappers.TerminateWhenFlipped`'s flipped ant) as
        absorbing failures: the SAC critic target bootstraps from -1 / (1 - gamma) there, the value of never reaching
        the goal, and the intrinsic reward of that transition is -1. False (the default, the paper's): the critics
        learn from goal reaching alone, as if the env had truncated the episode. Needs ``relabel_reward="goal_reached"``
    :param check_finite: Stop training with :class:`~sb3_diffsubgoal.common.guards.NonFiniteTrainingError` at a NaN
        or infinite loss (checked after every ``train`` call online, every logging interval in pretraining) or
        parameter (every ``parameter_check_interval`` online updates and every pretraining logging interval), naming
        the network and the first bad update
    :param _init_setup_model: Whether or not to build the network at the creation of the instance
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {"MultiInputPolicy": MultiInputPolicy}
    policy: DiffSubgoalPolicy
    replay_buffer: DiffSubgoalHerReplayBuffer  # type: ignore[assignment]

    # Online subgoal training (no dataset) uses the env goal as "subgoal" until this many updates were made
    min_online_subgoal_updates: ClassVar[int] = 1000
    # Online subgoal training refits the input statistics of V and pi_h every this many updates
    normalizer_refit_interval: ClassVar[int] = 5000
    # With check_finite, the parameters are checked every this many online updates (the losses at every update)
    parameter_check_interval: ClassVar[int] = 1000

    def __init__(
        self,
        policy: str | type[DiffSubgoalPolicy],
        env: GymEnv | str | None,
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
        optimize_memory_usage: bool = False,
        n_steps: int = 1,
        ent_coef: str | float = "auto",
        target_update_interval: int = 1,
        target_entropy: str | float = "auto",
        use_sde: bool = False,
        sde_sample_freq: int = -1,
        use_sde_at_warmup: bool = False,
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        offline_dataset: DatasetSource | None = None,
        allow_dataset_env_mismatch: bool = False,
        subgoal_steps: int = 25,
        subgoal_interval: int = 1,
        pretrain_steps: int = 10_000,
        subgoal_pretrain_steps: int | None = None,
        pretrain_batch_size: int = 256,
        value_net_arch: Sequence[int] = (256, 256),
        subgoal_net_arch: Sequence[int] = (256, 256),
        subgoal_policy_kwargs: dict[str, Any] | None = None,
        subgoal_learning_rate: float = 3e-4,
        expectile: float = 0.7,
        awr_temperature: float = 1.0,
        subgoal_loss_weight: float = 1.0,
        n_diffusion_steps: int = 5,
        n_subgoal_samples: int = 32,
        guidance_coef_start: float = 1.0,
        guidance_coef_end: float = 0.3,
        guidance_decay_steps: int = 70_000,
        guidance_goal: str = "pursued_subgoal",
        rnd_coef: float = 0.0,
        rnd_kwargs: dict[str, Any] | None = None,
        online_subgoal_training: bool | None = None,
        goal_threshold: float | None = None,
        subgoal_seed: int = 0,
        use_subgoals: bool = True,
        normalize_low_level: bool = False,
        failure_terminations: bool = False,
        check_finite: bool = True,
        _init_setup_model: bool = True,
    ) -> None:
        if isinstance(env, str):
            register_robotics_envs()  # SB3 makes the env with gym.make: gymnasium-robotics' ids must be registered
        if isinstance(env, str) and env.startswith(CONTINUING_GOAL_ENV_PREFIXES):
            warnings.warn(
                f"env={env!r} is made by gym.make with its defaults, so continuing_task=True: episodes do not end at the "
                f"goal. Pass make_goal_env({env!r}, ends_at_goal=True) (sb3_diffsubgoal.common.wrappers) to end them "
                "there, as the paper and the benchmarks do, with the observations of the env's generated data (AntMaze: "
                "27-D, not the 105-D default)."
            )
        super().__init__(
            policy,
            env,  # type: ignore[arg-type]  # SB3's load() builds the model with env=None
            learning_rate=learning_rate,
            buffer_size=buffer_size,
            learning_starts=learning_starts,
            batch_size=batch_size,
            tau=tau,
            gamma=gamma,
            train_freq=train_freq,
            gradient_steps=gradient_steps,
            action_noise=action_noise,
            replay_buffer_class=replay_buffer_class,
            replay_buffer_kwargs=replay_buffer_kwargs,
            optimize_memory_usage=optimize_memory_usage,
            n_steps=n_steps,
            ent_coef=ent_coef,
            target_update_interval=target_update_interval,
            target_entropy=target_entropy,
            use_sde=use_sde,
            sde_sample_freq=sde_sample_freq,
            use_sde_at_warmup=use_sde_at_warmup,
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log,
            policy_kwargs=policy_kwargs,
            verbose=verbose,
            seed=seed,
            device=device,
            _init_setup_model=False,
        )
        self.offline_dataset = offline_dataset
        self.allow_dataset_env_mismatch = allow_dataset_env_mismatch
        self.subgoal_steps = subgoal_steps
        self.subgoal_interval = subgoal_interval
        self.pretrain_steps = pretrain_steps
        self.subgoal_pretrain_steps = subgoal_pretrain_steps
        self.pretrain_batch_size = pretrain_batch_size
        self.value_net_arch = tuple(value_net_arch)
        self.subgoal_net_arch = tuple(subgoal_net_arch)
        self.subgoal_policy_kwargs = subgoal_policy_kwargs or {}
        self.subgoal_learning_rate = subgoal_learning_rate
        self.expectile = expectile
        self.awr_temperature = awr_temperature
        self.subgoal_loss_weight = subgoal_loss_weight
        self.n_diffusion_steps = n_diffusion_steps
        self.n_subgoal_samples = n_subgoal_samples
        self.guidance_coef_start = guidance_coef_start
        self.guidance_coef_end = guidance_coef_end
        self.guidance_decay_steps = guidance_decay_steps
        self.guidance_goal = guidance_goal
        self.rnd_coef = rnd_coef
        self.rnd_kwargs = rnd_kwargs or {}
        self.online_subgoal_training = offline_dataset is None if online_subgoal_training is None else online_subgoal_training
        self.goal_threshold = goal_threshold
        self.subgoal_seed = subgoal_seed
        self.use_subgoals = use_subgoals
        self.normalize_low_level = normalize_low_level
        self.failure_terminations = failure_terminations
        self.check_finite = check_finite
        # Saved training state
        self._pretrained = False
        self._n_pretrain_updates = 0  # offline updates done: a model saved mid-way continues from them
        self._low_level_normalized = False  # the low level's input statistics are fitted (normalize_low_level)
        self._n_subgoal_updates = 0
        # Transient rollout state (not saved)
        self._rollout_state: SubgoalState | None = None
        # env steps since the last log, and those whose pursued subgoal the state already met (rollout/subgoal_met_already)
        self._subgoal_steps_logged = 0
        self._subgoal_met_steps = 0

        if _init_setup_model:
            self._check_arguments()
            self._setup_model()

    # ------------------------------------------------------------------ set-up
    def _get_policy_from_name(self, policy_name: str) -> type[BasePolicy]:
        if policy_name not in self.policy_aliases:
            raise ValueError(
                f"DiffSubgoal has no policy {policy_name!r}: it needs a goal env (Dict observations with 'observation', "
                "'achieved_goal' and 'desired_goal') and policy='MultiInputPolicy'"
            )
        return super()._get_policy_from_name(policy_name)

    def _check_arguments(self) -> None:
        """Reject bad hyperparameters and unusable inputs before anything is built or trained."""
        check_hyperparameters(self)
        check_goal_space(self.observation_space)
        if self.replay_buffer_class is None:
            self.replay_buffer_class = DiffSubgoalHerReplayBuffer
        if not issubclass(self.replay_buffer_class, DiffSubgoalHerReplayBuffer):
            raise ValueError(
                f"DiffSubgoal needs replay_buffer_class=DiffSubgoalHerReplayBuffer (or a subclass), "
                f"got {self.replay_buffer_class.__name__}"
            )
        self.replay_buffer_kwargs = her_buffer_kwargs(
            self.subgoal_steps, self.goal_threshold, self.online_subgoal_training, self.replay_buffer_kwargs
        )
        if self.failure_terminations and self.replay_buffer_kwargs["relabel_reward"] != "goal_reached":
            raise ValueError(
                "failure_terminations=True reads the buffer's failures, which only relabel_reward='goal_reached' marks; "
                f"replay_buffer_kwargs has relabel_reward={self.replay_buffer_kwargs['relabel_reward']!r}"
            )
        self._check_offline_dataset()
        if self.normalize_low_level:
            self._use_normalized_extractor()

    def _use_normalized_extractor(self) -> None:
        """With ``normalize_low_level``: the low level's features extractor is a NormalizedCombinedExtractor."""
        if self.offline_dataset is None:
            raise ValueError("normalize_low_level=True needs an offline_dataset: the input statistics come from it")
        extractor = self.policy_kwargs.get("features_extractor_class", NormalizedCombinedExtractor)
        if not (isinstance(extractor, type) and issubclass(extractor, NormalizedCombinedExtractor)):
            raise ValueError(
                f"normalize_low_level=True uses policy_kwargs['features_extractor_class']=NormalizedCombinedExtractor "
                f"(or a subclass), got {extractor!r}"
            )
        self.policy_kwargs = {**self.policy_kwargs, "features_extractor_class": extractor}  # the caller's dict unchanged

    def _check_offline_dataset(self) -> None:
        """Cheap checks now (dims of an in-memory dataset, the file exists, the spec parses); the data is loaded at learn()."""
        if self.offline_dataset is not None:
            assert isinstance(self.observation_space, spaces.Dict)  # check_goal_space ran before
            self.offline_dataset = check_dataset_source(
                self.offline_dataset, self.observation_space, self._env_id(), self.allow_dataset_env_mismatch
            )

    def _env_id(self) -> str | None:
        """Gymnasium id of the training env (None without env or spec)."""
        if self.env is None:
            return None
        spec = self.env.get_attr("spec", [0])[0]
        return getattr(spec, "id", None)

    def _setup_model(self) -> None:
        super()._setup_model()  # without env (a loaded model), the replay buffer waits for learn (ReplayBufferOnLearn)

        space = self.observation_space
        assert isinstance(space, spaces.Dict)
        observation_dim = flat_dim(space["observation"])
        goal_dim = flat_dim(space["achieved_goal"])
        action_dim = flat_dim(self.action_space)
        state_dim = observation_dim + goal_dim  # V and pi_h see s = [observation, achieved_goal] (high_level_state)

        self.value_net = GoalValueNetwork(state_dim, goal_dim, self.value_net_arch).to(self.device)
        self.value_net_target = GoalValueNetwork(state_dim, goal_dim, self.value_net_arch).to(self.device)
        self.value_net_target.load_state_dict(self.value_net.state_dict())
        self.value_net_target.requires_grad_(False)
        self.value_optimizer = th.optim.Adam(self.value_net.parameters(), lr=self.subgoal_learning_rate, **adam_kwargs())
        self.subgoal_policy = DiffusionSubgoalPolicy(
            state_dim, goal_dim, self.subgoal_net_arch, n_diffusion_steps=self.n_diffusion_steps, **self.subgoal_policy_kwargs
        ).to(self.device)
        self.subgoal_optimizer = th.optim.Adam(
            self.subgoal_policy.parameters(), lr=self.subgoal_learning_rate, **adam_kwargs()
        )
        self.rnd = RND(observation_dim + action_dim, **self.rnd_kwargs).to(self.device)
        self._subgoal_trainer = SubgoalTrainer(
            self.value_net,
            self.value_net_target,
            self.value_optimizer,
            self.subgoal_policy,
            self.subgoal_optimizer,
            gamma=self.gamma,
            expectile=self.expectile,
            tau=self.tau,
            subgoal_steps=self.subgoal_steps,
            awr_temperature=self.awr_temperature,
            subgoal_loss_weight=self.subgoal_loss_weight,
            device=self.device,
            check_finite=self.check_finite,
        )
        if self._pretrained and self._n_pretrain_updates == 0:  # saved before the count existed: its phase was complete
            self._n_pretrain_updates = self._n_pretrain_steps()  # (as load's custom_objects / kwargs set the steps)

    def _create_aliases(self) -> None:
        super()._create_aliases()
        self.guidance_critic = self.policy.guidance_critic

    @staticmethod
    def _wrap_env(env: GymEnv, verbose: int = 0, monitor_wrapper: bool = True) -> VecEnv:
        vec_env = SAC._wrap_env(env, verbose, monitor_wrapper)
        if not is_vecenv_wrapped(vec_env, VecSuccessInfoWrapper):
            vec_env = VecSuccessInfoWrapper(vec_env)
        return vec_env

    def _init_callback(self, callback: MaybeCallback, progress_bar: bool = False) -> BaseCallback:
        add_success_info_to_eval_envs(callback)  # before SB3 compares the eval and training env types
        return super()._init_callback(callback, progress_bar)

    # ------------------------------------------------------------------ offline phase
    def _setup_learn(
        self,
        total_timesteps: int,
        callback: MaybeCallback = None,
        reset_num_timesteps: bool = True,
        tb_log_name: str = "run",
        progress_bar: bool = False,
    ) -> tuple[int, BaseCallback]:
        if self._vec_normalize_env is not None:
            raise ValueError(
                "DiffSubgoal does not support VecNormalize: subgoals from raw offline data cannot be put in normalised "
                "goal slots. V and the subgoal policy keep their own input statistics; remove VecNormalize."
            )
        result = super()._setup_learn(total_timesteps, callback, reset_num_timesteps, tb_log_name, progress_bar)
        self._rollout_state = None
        has_offline_data = False
        if not self._pretrained or self.online_subgoal_training:
            has_offline_data = self._load_offline_dataset()
        done, planned = self.pretrain_progress
        if not self._pretrained and 0 < done < planned and not has_offline_data:
            raise ValueError(
                f"the offline phase stopped at {done} of {planned} updates and the "
                "model has no offline dataset to finish it (an in-memory dataset is not saved with the model): pass it "
                "again, DiffSubgoal.load(path, env, offline_dataset=...)"
            )
        if not self._pretrained and self._n_pretrain_steps() > 0 and has_offline_data:
            self._pretrain_with_checkpoints(result[1], progress_bar)  # what is left of it
            self.start_time = time.time_ns()  # time/fps and time/time_elapsed count the online phase only
        return result

    def _pretrain_with_checkpoints(self, callback: BaseCallback, progress_bar: bool) -> None:
        """
        What is left of the offline phase, in which every ``CheckpointCallback`` of ``learn``'s callbacks (rl-zoo3's
        ``--save-freq``) also saves the model every ``save_freq`` offline updates and at the end of the phase, as
        ``<name_prefix>_pretrain_<n>_updates.zip``: a run killed there goes on from its newest one
        (``DiffSubgoal.load(path, env).learn(...)``, or rl-zoo3's ``-i``) instead of pretraining from the start.
        """
        checkpoints = [child for child in _callbacks_in(callback) if isinstance(child, CheckpointCallback)]
        if not checkpoints:
            self.pretrain(progress_bar=progress_bar)
            return
        interval = min(checkpoint.save_freq for checkpoint in checkpoints)
        while not self._pretrained:
            self.pretrain(progress_bar=progress_bar, max_updates=interval - self._n_pretrain_updates % interval)
            done, planned = self.pretrain_progress
            for checkpoint in checkpoints:
                if done % checkpoint.save_freq == 0 or done >= planned:
                    path = os.path.join(checkpoint.save_path, pretrain_checkpoint_name(checkpoint.name_prefix, done))
                    self.save(path)
                    if checkpoint.verbose >= 2:
                        print(f"Saving model checkpoint to {path}")

    def _load_offline_dataset(self) -> bool:
        """
        Load the offline dataset and move it into the buffer's trajectory store, unless it is there already.

        :return: Whether the store holds offline (not online) trajectories
        """
        store = self.replay_buffer.trajectories
        already_loaded = store.n_trajectories > store.n_online_trajectories
        if self.offline_dataset is None or already_loaded:
            return already_loaded
        assert isinstance(self.observation_space, spaces.Dict)
        dataset = load_dataset_source(
            self.offline_dataset,
            self.observation_space,
            env_id=self._env_id(),
            allow_env_mismatch=self.allow_dataset_env_mismatch,
        )
        self.replay_buffer.add_trajectories(dataset)
        if self.normalize_low_level and not self._low_level_normalized:
            self._fit_low_level_normalizers(dataset.observation, dataset.achieved_goal)
        if self.verbose >= 1:
            print(f"Offline dataset: {dataset.n_episodes} trajectories, {dataset.n_states} states")
        return True

    def _fit_low_level_normalizers(self, observations: np.ndarray, achieved_goals: np.ndarray) -> None:
        """Fit every NormalizedCombinedExtractor of the policy (online and target networks alike) once."""
        data = {"observation": observations, "achieved_goal": achieved_goals, "desired_goal": achieved_goals}
        extractors = [module for module in self.policy.modules() if isinstance(module, NormalizedCombinedExtractor)]
        if not extractors:
            raise ValueError("normalize_low_level=True but the policy has no NormalizedCombinedExtractor to fit")
        for extractor in extractors:
            extractor.fit(data)
        self._low_level_normalized = True

    def _n_pretrain_steps(self) -> int:
        """Steps of the offline phase: the larger of V's and the subgoal policy's."""
        return max(self.pretrain_steps, self.subgoal_pretrain_steps or 0)

    @property
    def pretrained(self) -> bool:
        """Whether the offline phase is complete (``learn`` will not pretrain again)."""
        return self._pretrained

    @property
    def pretrain_progress(self) -> tuple[int, int]:
        """The offline phase's updates done and its updates in all (``pretrain_steps``, or the policy's if larger)."""
        return self._n_pretrain_updates, self._n_pretrain_steps()

    def pretrain(self, progress_bar: bool = False, max_updates: int | None = None) -> dict[str, float]:
        """
        Offline phase: the gradient steps of V and of the subgoal policy still to do of ``pretrain_steps``
        (``subgoal_pretrain_steps`` of the policy where given) on the offline trajectories, logged under
        ``pretrain/``; or at most ``max_updates`` of them. ``learn`` calls it for the steps that remain, once; the
        count of steps done is saved with the model, so a model saved after a partial call continues where it
        stopped (``DiffSubgoal.load(path, env).pretrain()``; the offline dataset is loaded first if it is not yet).
        Raising ``pretrain_steps`` of a pretrained model (``subgoal_pretrain_steps=None``: one count for both) trains
        it further. A call before the first ``learn`` logs only to a logger given with ``set_logger``.

        :param progress_bar: Show a progress bar
        :param max_updates: Run at most this many of the remaining steps (None: all of them)
        :return: The metrics of the last logging interval (empty when no step was left)
        """
        if max_updates is not None and max_updates < 1:
            raise ValueError(f"max_updates must be >= 1 or None, got {max_updates}")
        remaining = self._n_pretrain_steps() - self._n_pretrain_updates
        if remaining <= 0:
            self._pretrained = self._pretrained or self._n_pretrain_updates > 0  # e.g. pretrain_steps lowered to the count
            return {}
        if self.replay_buffer is None:  # a model loaded without env (ReplayBufferOnLearn)
            if self.env is None:
                raise ValueError("pretrain() needs the model's env: pass env= to DiffSubgoal.load or call set_env")
            self._make_replay_buffer()
        if not self._load_offline_dataset():
            raise ValueError("pretrain() needs offline trajectories: build the model with offline_dataset=")
        n_updates = remaining if max_updates is None else min(max_updates, remaining)
        metrics = self._subgoal_trainer.pretrain(
            self.replay_buffer,
            self.pretrain_steps,
            self.pretrain_batch_size,
            getattr(self, "_logger", None),  # set up by learn(); a direct call before it logs nothing
            progress_bar,
            n_subgoal_policy_steps=self.subgoal_pretrain_steps,
            steps_done=self._n_pretrain_updates,
            max_steps=n_updates,
        )
        self._n_pretrain_updates += n_updates
        self.replay_buffer.forget_intrinsic_rewards()  # computed with the V before this training, if any
        # a complete phase trained further (pretrain_steps raised) keeps proposing subgoals while it goes on
        self._pretrained = self._pretrained or self._n_pretrain_updates >= self._n_pretrain_steps()
        return metrics

    # ------------------------------------------------------------------ acting
    def _subgoals_ready(self) -> bool:
        """Whether pi_h proposes subgoals; before (no dataset, too few online updates) the env goal is the subgoal."""
        return self._pretrained or self._n_subgoal_updates >= self.min_online_subgoal_updates

    def _propose_subgoals(self, observation: dict[str, np.ndarray], deterministic: bool) -> np.ndarray:
        desired_goal = observation["desired_goal"]
        if not self.use_subgoals or not self._subgoals_ready():
            return desired_goal.astype(np.float32)
        generator = None
        if deterministic:
            generator = th.Generator(device=self.device).manual_seed(self.subgoal_seed)
        subgoals = self.subgoal_policy.predict_subgoal(
            th.as_tensor(high_level_state(observation), device=self.device).float(),
            th.as_tensor(desired_goal.reshape(len(desired_goal), -1), dtype=th.float32, device=self.device),
            n_samples=self.n_subgoal_samples,
            generator=generator,
        )
        return subgoals.cpu().numpy().reshape(desired_goal.shape)

    def predict(  # type: ignore[override]
        self,
        observation: dict[str, np.ndarray],
        state: SubgoalState | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = False,
    ) -> tuple[np.ndarray, SubgoalState]:
        """
        Low-level action for the current subgoal; the subgoals travel in ``state`` (pass it back at each step,
        with ``episode_start``, as ``evaluate_policy`` and EvalCallback do).

        :param observation: Goal observation dict (batched over envs, or a single one)
        :param state: Subgoal state returned by the previous call (None: propose new subgoals)
        :param episode_start: Which envs start an episode (their subgoal is refreshed)
        :param deterministic: Deterministic actions and reproducible subgoals (fixed noise seed)
        :return: Actions and the new subgoal state ``(subgoals, steps since proposal)``
        """
        batch, batched = as_goal_batch(observation, self.observation_space["desired_goal"].shape)  # type: ignore[index]
        state = advance_subgoals(batch, state, episode_start, self.subgoal_interval, self._propose_subgoals, deterministic)
        actions, _ = self.policy.predict(with_subgoals(batch, state[0]), deterministic=deterministic)
        return (actions if batched else actions[0]), state

    def predict_subgoal(self, observation: dict[str, np.ndarray], deterministic: bool = True) -> np.ndarray:
        """
        The subgoal the high-level policy proposes for a goal observation (in goal space), for plots and debugging.
        Before the subgoal models are trained it is the desired goal itself.

        :param observation: Goal observation dict (batched or single)
        :param deterministic: Use the fixed subgoal noise seed
        :return: Subgoals, shaped like ``observation["desired_goal"]``
        """
        batch, batched = as_goal_batch(observation, self.observation_space["desired_goal"].shape)  # type: ignore[index]
        subgoals = self._propose_subgoals(batch, deterministic)
        return subgoals if batched else subgoals[0]

    def predict_value(self, observation: dict[str, np.ndarray], goal: np.ndarray | None = None) -> np.ndarray:
        """
        The learned state-goal value V̄(s, g), the mean of V's two heads (about minus the discounted number of steps
        from s to g, section 3), for plots and debugging.

        :param observation: Goal observation dict (batched or single); s = [observation, achieved_goal]
        :param goal: Goals g in goal space, one per observation or one for all (default: the desired goals)
        :return: Values, (B,) for a batch, a 0-d array for a single observation
        """
        goal_shape = self.observation_space["desired_goal"].shape  # type: ignore[index]
        batch, batched = as_goal_batch(observation, goal_shape)
        goals = np.asarray(batch["desired_goal"] if goal is None else goal, dtype=np.float32).reshape(-1, *goal_shape)
        if len(goals) not in (1, len(batch["desired_goal"])):
            raise ValueError(
                f"goal has {len(goals)} rows for {len(batch['desired_goal'])} observations; give one or one per row"
            )
        states = th.as_tensor(high_level_state(batch), device=self.device).float()
        goals_th = th.as_tensor(goals.reshape(len(goals), -1), device=self.device).expand(len(states), -1)
        with th.no_grad():
            values = self.value_net.value(states, goals_th).cpu().numpy()
        return values if batched else values[0]

    def _sample_action(
        self, learning_starts: int, action_noise: ActionNoise | None = None, n_envs: int = 1
    ) -> tuple[np.ndarray, np.ndarray]:
        assert isinstance(self._last_obs, dict)
        self._rollout_state = advance_subgoals(
            self._last_obs,
            self._rollout_state,
            self._last_episode_starts,
            self.subgoal_interval,
            self._propose_subgoals,
            False,
        )
        if self.num_timesteps < learning_starts:
            return super()._sample_action(learning_starts, action_noise, n_envs)  # uniform warm-up
        actions, _ = self.policy.predict(with_subgoals(self._last_obs, self._rollout_state[0]))
        scaled_actions = self.policy.scale_action(actions)
        if action_noise is not None:
            scaled_actions = np.clip(scaled_actions + action_noise(), -1, 1)
        return self.policy.unscale_action(scaled_actions), scaled_actions

    def _store_transition(
        self,
        replay_buffer: ReplayBuffer,
        buffer_action: np.ndarray,
        new_obs: dict[str, np.ndarray],  # type: ignore[override]
        reward: np.ndarray,
        dones: np.ndarray,
        infos: list[dict[str, Any]],
    ) -> None:
        # The buffer stores what the low-level policy saw: the env observation with the subgoal as desired goal.
        assert self._rollout_state is not None and isinstance(self._last_obs, dict)
        subgoals = self._rollout_state[0]
        self._count_subgoals_met_already(replay_buffer, self._last_obs["achieved_goal"], subgoals)
        self._last_obs = with_subgoals(self._last_obs, subgoals)
        infos = with_subgoals_in_terminal_observations(infos, subgoals)
        super()._store_transition(replay_buffer, buffer_action, with_subgoals(new_obs, subgoals), reward, dones, infos)
        self._last_obs = new_obs  # the next step acts on the env observation
        self._last_episode_starts = np.asarray(dones, dtype=bool)
        if self._intrinsic_rewards_at_rollout():
            assert isinstance(replay_buffer, DiffSubgoalHerReplayBuffer)
            observations, next_observations = replay_buffer.last_transitions()
            to_tensor = self.policy.obs_to_tensor
            reward_i = self._intrinsic_reward(to_tensor(observations)[0], to_tensor(next_observations)[0])  # type: ignore[arg-type]
            replay_buffer.store_intrinsic_rewards(reward_i.cpu().numpy())

    def _count_subgoals_met_already(
        self, replay_buffer: ReplayBuffer, achieved_goals: np.ndarray, subgoals: np.ndarray
    ) -> None:
        """
        Count the steps whose pursued subgoal the state they start from already meets (the buffer's goal-reached test):
        a subgoal that asks for nothing teaches the low level nothing, e.g. when k is short for the pace of the data.
        """
        assert isinstance(replay_buffer, DiffSubgoalHerReplayBuffer)
        n_envs = len(subgoals)
        met = replay_buffer.goal_reached(achieved_goals.reshape(n_envs, -1), subgoals.reshape(n_envs, -1))
        self._subgoal_met_steps += int(np.sum(met))
        self._subgoal_steps_logged += n_envs

    def dump_logs(self) -> None:
        if self._subgoal_steps_logged > 0:
            self.logger.record("rollout/subgoal_met_already", self._subgoal_met_steps / self._subgoal_steps_logged)
            self._subgoal_met_steps = self._subgoal_steps_logged = 0
        super().dump_logs()

    # ------------------------------------------------------------------ online phase
    def train(self, gradient_steps: int, batch_size: int = 64) -> None:
        if not self.replay_buffer.has_finished_episode():
            return  # HER samples only from finished episodes
        self.policy.set_training_mode(True)
        optimizers = [self.actor.optimizer, self.critic.optimizer, self.guidance_critic.optimizer]
        if self.ent_coef_optimizer is not None:
            optimizers.append(self.ent_coef_optimizer)
        self._update_learning_rate(optimizers)

        metrics = TrainingMetrics()
        for gradient_step in range(gradient_steps):
            update_index = self._n_updates + gradient_step
            step_metrics = self._train_low_level(batch_size, update_index)
            if self.online_subgoal_training and self.replay_buffer.trajectories.n_states > 0:
                step_metrics.update(self._train_subgoal_models(batch_size))
            metrics.add(update_index, step_metrics)
        means = metrics.read("online" if self.check_finite else None)  # one host copy per call
        checked_until = self._n_updates // self.parameter_check_interval
        self._n_updates += gradient_steps
        if self.check_finite and self._n_updates // self.parameter_check_interval > checked_until:
            check_finite_parameters(self._trained_networks(), self._n_updates, "online")

        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        for key, value in means.items():
            self.logger.record(f"train/{key}", value)

    def _trained_networks(self) -> dict[str, th.nn.Module | th.Tensor | None]:
        """The networks the online updates change, by name (for the finiteness guard)."""
        networks: dict[str, th.nn.Module | th.Tensor | None] = {
            "actor": self.actor,
            "critic": self.critic,
            "guidance_critic": self.guidance_critic,
            "log_ent_coef": self.log_ent_coef,
        }
        if self.rnd_coef > 0:
            networks["rnd"] = self.rnd
        if self.online_subgoal_training:
            networks.update(value_net=self.value_net, subgoal_policy=self.subgoal_policy)
        return networks

    def _train_subgoal_models(self, batch_size: int) -> dict[str, th.Tensor]:
        """One online step of V and pi_h on the trajectory store (no dataset, or ``online_subgoal_training``)."""
        if self._n_subgoal_updates % self.normalizer_refit_interval == 0:
            self._subgoal_trainer.fit_normalizers(self.replay_buffer.trajectories)
        self._n_subgoal_updates += 1
        return self._subgoal_trainer.train_step(self.replay_buffer, batch_size)

    # ------------------------------------------------------------------ SB3 plumbing
    def learn(
        self: SelfDiffSubgoal,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int = 4,
        tb_log_name: str = "DiffSubgoal",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfDiffSubgoal:
        return super().learn(
            total_timesteps=total_timesteps,
            callback=callback,
            log_interval=log_interval,
            tb_log_name=tb_log_name,
            reset_num_timesteps=reset_num_timesteps,
            progress_bar=progress_bar,
        )

    def _excluded_save_params(self) -> list[str]:
        excluded = [*super()._excluded_save_params(), "guidance_critic", "_subgoal_trainer", "_rollout_state"]
        excluded += ["_subgoal_steps_logged", "_subgoal_met_steps"]
        if not isinstance(self.offline_dataset, str | None):
            excluded.append("offline_dataset")  # an in-memory dataset is not copied into the model zip
        return excluded

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        state_dicts, variables = super()._get_torch_save_params()
        state_dicts += [
            "guidance_critic.optimizer",
            "value_net",
            "value_net_target",
            "value_optimizer",
            "subgoal_policy",
            "subgoal_optimizer",
            "rnd",
            "rnd.optimizer",
        ]
        return state_dicts, variables
