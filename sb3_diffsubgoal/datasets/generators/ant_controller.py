"""
A waypoint-following locomotion controller for the gymnasium-robotics ant, trained with SB3 SAC.

AntMaze datasets in D4RL, Minari and OGBench were made by a goal-reaching ant policy fed the next waypoint of a maze
planner. No such weights can be downloaded here, so this module trains one (:func:`train_ant_controller`) in
:class:`AntWaypointEnv` and loads the shipped actor weights (:class:`AntWaypointController`).

The controller sees the ant's own state in its heading frame and the unit direction to the waypoint in the same
frame, so one gait generalises over headings; the maze generator only has to supply waypoints.
"""

from __future__ import annotations

import io
import math
import zipfile
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from gymnasium import spaces

from sb3_diffsubgoal.envs import register_robotics_envs

ANT_OBS_DIM = 27  # qpos[2:15] (torso z, quaternion, 8 joints) + qvel (14), without cfrc_ext
CONTROLLER_OBS_DIM = ANT_OBS_DIM + 2
WEIGHTS_FILE = Path(__file__).resolve().parent.parent.parent / "data" / "ant_waypoint_controller.zip"
HEALTHY_Z_RANGE = (0.2, 1.0)  # Ant-v5's healthy torso height, used as the training termination
MIN_UPRIGHT = 0.0  # z component of the torso's up axis; below it the ant counts as flipped


def torso_yaw(ant_obs: np.ndarray) -> np.ndarray:
    """
    Heading (yaw) of the torso from the quaternion in an AntMaze observation.

    :param ant_obs: (..., 27+) AntMaze ``observation`` (quaternion w, x, y, z at indices 1:5).
    :return: (...) yaw angles in radians.
    """
    w, x, y, z = (ant_obs[..., i] for i in range(1, 5))
    return np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def torso_upright(ant_obs: np.ndarray) -> np.ndarray:
    """
    z component of the torso's up axis (1 upright, -1 on its back).

    :param ant_obs: (..., 27+) AntMaze ``observation``.
    :return: (...) values in [-1, 1].
    """
    x, y = ant_obs[..., 2], ant_obs[..., 3]
    return 1.0 - 2.0 * (x * x + y * y)


def is_flipped(ant_obs: np.ndarray) -> np.ndarray:
    """
    Whether the ant lies on its back or side (AntMaze never terminates for it, so generators must reset it).

    :param ant_obs: (..., 27+) AntMaze ``observation``.
    :return: (...) booleans.
    """
    return torso_upright(ant_obs) < MIN_UPRIGHT


def is_unhealthy(ant_obs: np.ndarray) -> np.ndarray:
    """
    Ant-v5's termination rule plus flipping: torso height outside ``HEALTHY_Z_RANGE`` or :func:`is_flipped`.

    :param ant_obs: (..., 27+) AntMaze ``observation``.
    :return: (...) booleans.
    """
    height = ant_obs[..., 0]
    return is_flipped(ant_obs) | (height < HEALTHY_Z_RANGE[0]) | (height > HEALTHY_Z_RANGE[1])


def _rotate(vectors: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """
    Rotate 2-D vectors by ``-angle`` (world frame to heading frame).

    :param vectors: (..., 2) vectors.
    :param angle: (...) angles.
    :return: (..., 2) rotated vectors.
    """
    cos, sin = np.cos(angle), np.sin(angle)
    return np.stack([cos * vectors[..., 0] + sin * vectors[..., 1], -sin * vectors[..., 0] + cos * vectors[..., 1]], -1)


def _remove_yaw(quaternion: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """
    Left-multiply a (w, x, y, z) quaternion by the inverse of the rotation about z by ``yaw``.

    :param quaternion: (..., 4) quaternions.
    :param yaw: (...) angles.
    :return: (..., 4) quaternions whose heading is zero.
    """
    cos, sin = np.cos(yaw / 2.0), np.sin(yaw / 2.0)
    w, x, y, z = (quaternion[..., i] for i in range(4))
    return np.stack([cos * w + sin * z, cos * x + sin * y, cos * y - sin * x, cos * z - sin * w], axis=-1)


def controller_observation(ant_obs: np.ndarray, xy: np.ndarray, waypoint: np.ndarray) -> np.ndarray:
    """
    Input of the controller: the ant state with its heading removed (torso quaternion and planar velocity expressed
    in the heading frame), and the unit direction to the waypoint in the heading frame.

    :param ant_obs: (..., 27+) AntMaze ``observation`` (extra entries such as cfrc_ext are ignored).
    :param xy: (..., 2) torso position (AntMaze ``achieved_goal``).
    :param waypoint: (..., 2) point to walk toward.
    :return: (..., 29) float32 controller observation.
    """
    state = np.array(ant_obs[..., :ANT_OBS_DIM], dtype=np.float64)
    yaw = torso_yaw(state)
    state[..., 1:5] = _remove_yaw(state[..., 1:5], yaw)
    state[..., 13:15] = _rotate(state[..., 13:15], yaw)
    offset = np.asarray(waypoint, dtype=np.float64) - np.asarray(xy, dtype=np.float64)
    direction = offset / np.maximum(np.linalg.norm(offset, axis=-1, keepdims=True), 1e-6)
    return np.concatenate([state, _rotate(direction, yaw)], axis=-1).astype(np.float32)


class AntWaypointEnv(gym.Env):
    """
    Training env of the controller: the AntMaze ant on the open 5x3-cell floor of ``AntMaze_Open-v5`` walks to
    random waypoints 1-4 m away; a new waypoint is drawn on arrival.

    Reward per step: the speed of approach to the waypoint (m/s) + ``healthy_reward`` - ``ctrl_cost_weight * |a|^2``.
    The episode terminates as Ant-v5's does, or when the ant flips (:func:`is_unhealthy`).

    :param episode_steps: Steps per episode (time limit, truncation).
    :param arrival_radius: Distance at which a waypoint counts as reached.
    :param healthy_reward: Reward per step while upright.
    :param ctrl_cost_weight: Weight of the squared-action cost.
    """

    metadata: dict[str, Any] = {"render_modes": []}
    _FREE_HALF_EXTENT = np.array([9.0, 5.0])  # free floor of the open map is 20 m x 12 m; keep 1 m from the walls

    def __init__(
        self,
        episode_steps: int = 1000,
        arrival_radius: float = 0.5,
        healthy_reward: float = 1.0,
        ctrl_cost_weight: float = 0.25,
    ) -> None:
        register_robotics_envs()
        self.maze_env = gym.make(
            "AntMaze_Open-v5", include_cfrc_ext_in_observation=False, continuing_task=True, max_episode_steps=10**9
        ).unwrapped
        self.episode_steps = episode_steps
        self.arrival_radius = arrival_radius
        self.healthy_reward = healthy_reward
        self.ctrl_cost_weight = ctrl_cost_weight
        self.dt = float(self.maze_env.ant_env.dt)
        self.action_space = self.maze_env.action_space
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(CONTROLLER_OBS_DIM,), dtype=np.float32)
        self.waypoints_reached = 0
        self._steps = 0
        self._ant_obs = np.zeros(ANT_OBS_DIM)
        self._xy = np.zeros(2)
        self._waypoint = np.zeros(2)

    def _new_waypoint(self) -> None:
        """Draw a waypoint 1-4 m away in a random direction, inside the free floor."""
        angle = self.np_random.uniform(-math.pi, math.pi)
        distance = self.np_random.uniform(1.0, 4.0)
        target = self._xy + distance * np.array([math.cos(angle), math.sin(angle)])
        self._waypoint = np.clip(target, -self._FREE_HALF_EXTENT, self._FREE_HALF_EXTENT)

    def _observation(self) -> np.ndarray:
        return controller_observation(self._ant_obs, self._xy, self._waypoint)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        obs, _ = self.maze_env.reset(seed=seed)
        self._ant_obs, self._xy = obs["observation"], obs["achieved_goal"].copy()
        self._steps = 0
        self.waypoints_reached = 0
        self._new_waypoint()
        return self._observation(), {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        distance_before = float(np.linalg.norm(self._waypoint - self._xy))
        obs, _, _, _, _ = self.maze_env.step(action)
        self._ant_obs, self._xy = obs["observation"], obs["achieved_goal"].copy()
        self._steps += 1
        distance = float(np.linalg.norm(self._waypoint - self._xy))
        reward = (distance_before - distance) / self.dt + self.healthy_reward
        reward -= self.ctrl_cost_weight * float(np.sum(np.square(action)))
        arrived = distance < self.arrival_radius
        if arrived:
            self.waypoints_reached += 1
            self._new_waypoint()
        unhealthy = bool(is_unhealthy(self._ant_obs))
        info = {"arrived": arrived, "unhealthy": unhealthy, "waypoints_reached": self.waypoints_reached}
        return self._observation(), reward, unhealthy, self._steps >= self.episode_steps, info

    def close(self) -> None:
        self.maze_env.close()


def latest_checkpoint(checkpoint_dir: Path) -> Path | None:
    """
    The checkpoint of the most steps in a CheckpointCallback folder.

    :param checkpoint_dir: Folder written by :func:`train_ant_controller`.
    :return: The model zip, or None when there is none.
    """
    checkpoints = sorted(checkpoint_dir.glob("ant_controller_*_steps.zip"), key=lambda p: int(p.stem.split("_")[-2]))
    return checkpoints[-1] if checkpoints else None


def train_ant_controller(
    total_steps: int,
    checkpoint_dir: str | Path,
    checkpoint_freq: int = 25_000,
    seed: int = 0,
    device: str = "auto",
    verbose: int = 1,
) -> Any:
    """
    Train (or resume training) the waypoint controller with SB3 SAC, checkpointing model and replay buffer so that a
    long run can be stopped and resumed by calling this again with the same ``checkpoint_dir``.

    :param total_steps: Total env steps of the run (including those of earlier, resumed runs).
    :param checkpoint_dir: Folder of checkpoints and the final model.
    :param checkpoint_freq: Steps between checkpoints.
    :param seed: Seed of a fresh run.
    :param device: Torch device (a GPU helps when there is one).
    :param verbose: SB3 verbosity.
    :return: The trained SAC model.
    """
    from stable_baselines3 import SAC
    from stable_baselines3.common.callbacks import CheckpointCallback
    from stable_baselines3.common.logger import configure
    from stable_baselines3.common.monitor import Monitor

    checkpoint_dir = Path(checkpoint_dir)
    checkpoint_dir.mkdir(parents=True, exist_ok=True)
    env = Monitor(AntWaypointEnv(), info_keywords=("waypoints_reached",))
    latest = latest_checkpoint(checkpoint_dir)
    if latest is None:
        model = SAC(
            "MlpPolicy",
            env,
            learning_starts=5_000,
            buffer_size=1_000_000,
            policy_kwargs=dict(net_arch=[256, 256]),
            seed=seed,
            device=device,
            verbose=verbose,
        )
    else:
        model = SAC.load(latest, env=env, device=device)
        buffer = latest.with_name(latest.stem.replace("ant_controller_", "ant_controller_replay_buffer_") + ".pkl")
        if buffer.exists():
            model.load_replay_buffer(buffer)
        if verbose:
            print(f"resuming from {latest} at {model.num_timesteps} steps")
    remaining = total_steps - model.num_timesteps
    if remaining > 0:
        log_dir = checkpoint_dir / "logs" / f"from_{model.num_timesteps}_steps"
        model.set_logger(configure(str(log_dir), ["stdout", "csv"] if verbose else ["csv"]))
        callback = CheckpointCallback(
            checkpoint_freq, str(checkpoint_dir), name_prefix="ant_controller", save_replay_buffer=True
        )
        model.learn(remaining, callback=callback, reset_num_timesteps=False, log_interval=10)
    model.save(checkpoint_dir / "ant_controller_final.zip")
    return model


def export_controller_weights(model: Any, path: str | Path = WEIGHTS_FILE, **metadata: Any) -> Path:
    """
    Write the deterministic actor of a trained controller as a small zip (``actor.pt`` state dict + ``meta.pt``).

    :param model: Trained SB3 SAC model from :func:`train_ant_controller`.
    :param path: Output zip.
    :param metadata: Extra entries (e.g. training steps, measured success rate).
    :return: The written path.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    actor = model.policy.actor
    action_dim = int(model.action_space.shape[0])
    meta = {"net_arch": list(actor.net_arch), "obs_dim": CONTROLLER_OBS_DIM, "action_dim": action_dim, **metadata}
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED) as archive:
        for name, obj in (("actor.pt", {k: v.cpu() for k, v in actor.state_dict().items()}), ("meta.pt", meta)):
            buffer = io.BytesIO()
            th.save(obj, buffer)
            archive.writestr(name, buffer.getvalue())
    return path


class AntWaypointController:
    """
    The shipped (or a given) waypoint controller: ``action(ant_obs, xy, waypoint)`` for one or many ants.

    The network is SAC's actor (latent MLP, ReLU, then the mean head, squashed with tanh); the deterministic action
    is used, and generators add their own noise.

    :param path: Weights zip written by :func:`export_controller_weights`.
    """

    def __init__(self, path: str | Path = WEIGHTS_FILE) -> None:
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(
                f"ant controller weights not found at {path}; train them with benchmarks/train_ant_controller.py"
            )
        try:
            with zipfile.ZipFile(path) as archive:
                state = th.load(io.BytesIO(archive.read("actor.pt")), weights_only=True)
                self.metadata = th.load(io.BytesIO(archive.read("meta.pt")), weights_only=True)
        except (KeyError, zipfile.BadZipFile) as error:
            message = f"{path} is not an ant controller weights zip (expected actor.pt and meta.pt): {error}"
            raise ValueError(message) from error
        layers: list[th.nn.Module] = []
        last = self.metadata["obs_dim"]
        for width in self.metadata["net_arch"]:
            layers += [th.nn.Linear(last, width), th.nn.ReLU()]
            last = width
        self.latent = th.nn.Sequential(*layers)
        self.mean = th.nn.Linear(last, self.metadata["action_dim"])
        self.latent.load_state_dict({k.removeprefix("latent_pi."): v for k, v in state.items() if k.startswith("latent_pi.")})
        self.mean.load_state_dict({k.removeprefix("mu."): v for k, v in state.items() if k.startswith("mu.")})

    @th.no_grad()
    def action(self, ant_obs: np.ndarray, xy: np.ndarray, waypoint: np.ndarray) -> np.ndarray:
        """
        Deterministic action toward a waypoint.

        :param ant_obs: (..., 27+) AntMaze ``observation``.
        :param xy: (..., 2) torso position.
        :param waypoint: (..., 2) waypoint.
        :return: (..., 8) action in [-1, 1].
        """
        obs = th.as_tensor(controller_observation(ant_obs, xy, waypoint))
        return th.tanh(self.mean(self.latent(obs))).numpy().astype(np.float64)


def evaluate_waypoint_following(
    controller: AntWaypointController, n_waypoints: int = 100, time_limit: int = 200, seed: int = 0
) -> dict[str, float]:
    """
    Waypoint-following success of a controller in :class:`AntWaypointEnv`: each trial resets the ant and asks it to
    reach one waypoint 1-4 m away in a random direction within ``time_limit`` steps (10 s at 200), without flipping.

    :param controller: The controller.
    :param n_waypoints: Number of trials.
    :param time_limit: Steps allowed per waypoint.
    :param seed: Seed of the trials.
    :return: ``success_rate``, ``flip_rate`` and ``mean_steps`` (of the successful trials).
    """
    env = AntWaypointEnv(episode_steps=time_limit)
    successes, flips, steps = 0, 0, []
    for trial in range(n_waypoints):
        env.reset(seed=seed + trial)
        for step in range(1, time_limit + 1):
            _, _, _, _, info = env.step(controller.action(env._ant_obs, env._xy, env._waypoint))
            if info["arrived"]:
                successes += 1
                steps.append(step)
                break
            if is_flipped(env._ant_obs):
                flips += 1
                break
    env.close()
    return {
        "success_rate": successes / n_waypoints,
        "flip_rate": flips / n_waypoints,
        "mean_steps": float(np.mean(steps)) if steps else float("nan"),
    }
