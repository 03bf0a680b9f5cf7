"""Env adapters: report goal success under the key SB3 reads, for every goal env; AntMaze training adapters."""

from __future__ import annotations

import dataclasses
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.wrappers import TransformAction
from stable_baselines3.common.callbacks import CallbackList, EvalCallback
from stable_baselines3.common.type_aliases import MaybeCallback
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper, is_vecenv_wrapped
from stable_baselines3.common.vec_env.base_vec_env import VecEnvStepReturn

from sb3_diffsubgoal.common.utils import reported_success
from sb3_diffsubgoal.datasets import dataset_env_kwargs
from sb3_diffsubgoal.envs import register_robotics_envs
from sb3_diffsubgoal.envs.ant_waypoint import is_flipped


def copy_success_key(info: dict[str, Any]) -> dict[str, Any]:
    """
    Copy ``info["success"]`` (PointMaze, AntMaze, metaworld, OGBench) to ``info["is_success"]``, the key SB3 uses
    for ``rollout/success_rate`` and EvalCallback; an existing ``is_success`` is kept.

    :param info: One step's info dict (modified in place)
    :return: The same dict
    """
    success = reported_success(info)
    if "is_success" not in info and success is not None:
        info["is_success"] = success
    return info


class SuccessInfoWrapper(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Gym wrapper applying :func:`copy_success_key` to every step's info."""

    def __init__(self, env: gym.Env) -> None:
        gym.utils.RecordConstructorArgs.__init__(self)
        gym.Wrapper.__init__(self, env)

    def step(self, action):
        observation, reward, terminated, truncated, info = self.env.step(action)
        return observation, reward, terminated, truncated, copy_success_key(info)


class TruncateWhenFlipped(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """
    End an AntMaze episode once the ant has lain on its back or side for ``flipped_steps`` steps in a row:
    ``truncated`` (not ``terminated``) and ``info["flipped"] = True``. AntMaze ignores the ant's own unhealthy flag, so
    a flipped ant would otherwise spend the rest of its episode (700-1000 steps) where it cannot move. Meant for
    training envs, for any SB3 algorithm: SB3's off-policy algorithms bootstrap through a truncation
    (``TimeLimit.truncated``), and the ``flipped_steps`` kept before it let the critics learn what lying flipped is
    worth from transitions between flipped states (with none, the value at a flip would only be extrapolated from
    upright ones). (The data generators, which learn nothing online, end theirs at the first flipped step,
    :func:`~sb3_diffsubgoal.envs.ant_waypoint.is_flipped`.) Evaluate on the env without it.

    :param env: An AntMaze env (``gymnasium_robotics``' ``AntMaze_*``), its 27-D or 105-D observations
    :param flipped_steps: Steps in a row the ant lies flipped before the episode ends (>= 1; 1 ends it at the flip)
    """

    ends_as_termination = False  # a truncation (TerminateWhenFlipped: a termination)

    def __init__(self, env: gym.Env, flipped_steps: int = 25) -> None:
        gym.utils.RecordConstructorArgs.__init__(self, flipped_steps=flipped_steps)
        gym.Wrapper.__init__(self, env)
        if not hasattr(env.unwrapped, "ant_env"):
            name = env.spec.id if env.spec is not None else type(env.unwrapped).__name__
            raise ValueError(f"{type(self).__name__} watches an AntMaze ant; {name} has none (no ant_env)")
        if flipped_steps < 1:
            raise ValueError(f"flipped_steps must be >= 1, got {flipped_steps}")
        self.flipped_steps = flipped_steps
        self._steps_flipped = 0

    def reset(self, **kwargs):
        self._steps_flipped = 0
        return self.env.reset(**kwargs)

    def step(self, action):
        observation, reward, terminated, truncated, info = self.env.step(action)
        self._steps_flipped = self._steps_flipped + 1 if is_flipped(observation["observation"]) else 0
        if self._steps_flipped >= self.flipped_steps:
            info = {**info, "flipped": True}
            terminated, truncated = (True, truncated) if self.ends_as_termination else (terminated, True)
        return observation, reward, terminated, truncated, info


class TerminateWhenFlipped(TruncateWhenFlipped):
    """
    :class:`TruncateWhenFlipped`, but the episode ends as a termination (``terminated``), as Ant-v5 ends an unhealthy
    ant's: SB3 does not bootstrap through it, so the critics learn that a flipped ant's future is worth nothing, where
    after a truncation they extrapolate it from their own estimates. With AntMaze's 0 / 1 rewards (HER relabels such
    an episode's goals as any other's) nothing is the least an agent can get, so the flip is a loss; with -1 / 0
    rewards it would be the most, and pay for flipping. DiffSubgoal's critics learn from its own 0 / -1 goal-reaching
    rewards and ignore the termination unless ``failure_terminations=True``, which gives the flip the value of never
    reaching the goal. Meant for training envs; evaluate on the env without it.

    :param env: An AntMaze env (``gymnasium_robotics``' ``AntMaze_*``), its 27-D or 105-D observations
    :param flipped_steps: Steps in a row the ant lies flipped before the episode ends (>= 1; 1, the default, ends it
        at the flip, as Ant-v5 does)
    """

    ends_as_termination = True

    def __init__(self, env: gym.Env, flipped_steps: int = 1) -> None:
        super().__init__(env, flipped_steps=flipped_steps)


class ScaleAction(TransformAction, gym.utils.RecordConstructorArgs):
    """
    Multiply every action by ``scale`` before the env sees it; the action space the agent sees stays the env's. An
    agent at full action (SAC's squashed actions often are) then applies ``scale`` of the env's largest action. For
    AntMaze: the package's ant data generator walks at 0.6 of the ant's torque (its controller flips the ant in 79 %
    of UMaze episodes at full torque, 31 % at 0.6; docs/datasets.md), and the motors of D4RL's AntMaze ant, which the
    paper used, reach 30 where this one's reach 150 (gymnasium's ``ant.xml``: gear 150; D4RL's: control range 30, gear
    1, at twice the physics time step). Wrap the training and the evaluation env alike: the agent's actions
    mean the same in both.

    :param env: An env with a ``Box`` action space symmetric about 0 (so the scaled actions stay inside it)
    :param scale: The factor, in (0, 1]
    """

    def __init__(self, env: gym.Env, scale: float) -> None:
        gym.utils.RecordConstructorArgs.__init__(self, scale=scale)
        space = env.action_space
        if not isinstance(space, gym.spaces.Box) or not np.array_equal(space.low, -space.high):
            raise ValueError(f"ScaleAction needs a Box action space symmetric about 0, got {space}")
        if not 0.0 < scale <= 1.0:
            raise ValueError(f"scale must be in (0, 1], got {scale}")
        self.scale = scale
        TransformAction.__init__(self, env, lambda action: (scale * np.asarray(action)).astype(space.dtype), space)


class VecSuccessInfoWrapper(VecEnvWrapper):
    """VecEnv wrapper applying :func:`copy_success_key` to every env's info (DiffSubgoal adds it itself)."""

    def __init__(self, venv: VecEnv) -> None:
        super().__init__(venv)

    def reset(self):
        return self.venv.reset()

    def step_wait(self) -> VecEnvStepReturn:
        observations, rewards, dones, infos = self.venv.step_wait()
        return observations, rewards, dones, [copy_success_key(info) for info in infos]


def add_success_info_to_eval_envs(callback: MaybeCallback) -> None:
    """
    Give the eval env of every :class:`~stable_baselines3.common.callbacks.EvalCallback` in ``callback`` (a callback,
    a list or a ``CallbackList``, nested) a :class:`VecSuccessInfoWrapper`, so its success rate is read from
    ``info["is_success"]``. DiffSubgoal calls it before SB3 compares the eval and training env types.

    :param callback: Callback(s) passed to ``learn`` (modified in place)
    """
    pending = [callback]
    while pending:
        current = pending.pop()
        if isinstance(current, list):
            pending.extend(current)
        elif isinstance(current, CallbackList):
            pending.extend(current.callbacks)
        elif isinstance(current, EvalCallback) and not is_vecenv_wrapped(current.eval_env, VecSuccessInfoWrapper):
            current.eval_env = VecSuccessInfoWrapper(current.eval_env)


def report_success_in_spec(env_id: str) -> None:
    """
    Make ``gym.make(env_id)`` itself report ``info["is_success"]``, in this process: the registered spec gets
    :class:`SuccessInfoWrapper` as an additional wrapper, applied right after the env's own wrappers, so a
    ``Monitor`` around it (rl-zoo3's ``make_vec_env``) can record ``is_success`` in its files. Idempotent; ids that
    are not registered are left alone.

    :param env_id: Registered env id
    """
    spec = gym.registry.get(env_id)
    if spec is None or any(wrapper.name == SuccessInfoWrapper.__name__ for wrapper in spec.additional_wrappers):
        return
    wrapper = gym.envs.registration.WrapperSpec(
        name=SuccessInfoWrapper.__name__, entry_point=f"{__name__}:{SuccessInfoWrapper.__name__}", kwargs={}
    )
    gym.registry[env_id] = dataclasses.replace(spec, additional_wrappers=(*spec.additional_wrappers, wrapper))


# Goal envs whose episodes go on after the goal is reached unless made with continuing_task=False
CONTINUING_GOAL_ENV_PREFIXES = ("PointMaze", "AntMaze")


def make_goal_env(env_id: str, ends_at_goal: bool = False, **kwargs: Any) -> gym.Env:
    """
    ``gym.make`` for goal envs with gymnasium-robotics registered and success reported as ``is_success``
    (use it for EvalCallback's eval env). The env has the observations of the package's generated data for it
    (``sb3_diffsubgoal.datasets.dataset_env_kwargs``): AntMaze without its 78 contact forces, 27-D as in D4RL's and
    Minari's AntMaze datasets, not gymnasium-robotics' 105-D default; pass ``include_cfrc_ext_in_observation=True``
    for those.

    :param env_id: Registered env id, e.g. ``"PointMaze_UMaze-v3"``
    :param ends_at_goal: End the episode when the goal is reached: ``continuing_task=False`` for PointMaze and
        AntMaze (which go on by default), nothing for the other envs, whose episodes run to their time limit
    :param kwargs: Passed to ``gym.make`` (e.g. ``continuing_task=False``), over the generated data's arguments
    :return: The wrapped env
    """
    register_robotics_envs()
    kwargs = {**dataset_env_kwargs(env_id), **kwargs}
    if ends_at_goal and env_id.startswith(CONTINUING_GOAL_ENV_PREFIXES):
        kwargs.setdefault("continuing_task", False)
    return SuccessInfoWrapper(gym.make(env_id, **kwargs))
