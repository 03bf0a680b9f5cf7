"""Ant waypoint controller (observation, training env, export / load) and the AntMaze generator."""

import numpy as np
import pytest
from gymnasium.wrappers import RescaleAction
from helpers import MICRO, tiny_sac
from stable_baselines3 import SAC
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_diffsubgoal.common.wrappers import ScaleAction, TerminateWhenFlipped, TruncateWhenFlipped, make_goal_env
from sb3_diffsubgoal.datasets import DatasetError, generate_dataset
from sb3_diffsubgoal.datasets.generators.ant_controller import (
    WEIGHTS_FILE,
    AntWaypointController,
    evaluate_waypoint_following,
    export_controller_weights,
    latest_checkpoint,
)
from sb3_diffsubgoal.envs.ant_waypoint import AntWaypointEnv, controller_observation, is_flipped, torso_yaw


def yaw_quaternion(angle: float) -> np.ndarray:
    return np.array([np.cos(angle / 2), 0.0, 0.0, np.sin(angle / 2)])


def quaternion_product(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array(
        [
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        ]
    )


def test_controller_observation_does_not_depend_on_the_heading():
    rng = np.random.default_rng(0)
    ant_obs = rng.normal(size=27)
    tilt = rng.normal(size=4) * [1, 0.1, 0.1, 1]
    ant_obs[1:5] = tilt / np.linalg.norm(tilt)
    xy, waypoint = np.array([1.0, 2.0]), np.array([3.0, -1.0])
    reference = controller_observation(ant_obs, xy, waypoint)
    angle = 1.1  # turn the whole scene about z: torso orientation, planar velocity and waypoint offset
    rotation = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
    turned = ant_obs.copy()
    turned[1:5] = quaternion_product(yaw_quaternion(angle), ant_obs[1:5])
    turned[13:15] = rotation @ ant_obs[13:15]
    assert np.isclose(torso_yaw(turned), torso_yaw(ant_obs) + angle)
    assert np.allclose(controller_observation(turned, xy, xy + rotation @ (waypoint - xy)), reference, atol=1e-5)
    assert reference.shape == (29,) and np.isclose(np.linalg.norm(reference[27:]), 1.0)


def test_training_env_rewards_approach_and_terminates_flipped_ants():
    env = AntWaypointEnv(episode_steps=20)
    env.reset(seed=0)
    _, reward, terminated, truncated, info = env.step(np.zeros(8))
    assert not terminated and not truncated and info["waypoints_reached"] == 0
    assert abs(reward - env.healthy_reward) < 1.0  # standing still: little approach, no control cost
    upside_down = env._ant_obs.copy()
    upside_down[1:5] = [0.0, 1.0, 0.0, 0.0]  # 180 degrees about x
    assert is_flipped(upside_down) and not is_flipped(env._ant_obs)
    ant = env.maze_env.ant_env
    qpos = ant.data.qpos.copy()
    qpos[3:7] = [0.0, 1.0, 0.0, 0.0]
    ant.set_state(qpos, ant.data.qvel.copy())
    *_, terminated, _, _ = env.step(np.zeros(8))
    assert terminated
    for _ in range(25):
        *_, truncated, _ = env.step(np.zeros(8))
        if truncated:
            break
    assert truncated
    env.close()


def test_flipped_ant_truncates_the_training_episode():
    """
    An ant flipped for ``flipped_steps`` steps in a row ends the episode as a truncation (what SB3 bootstraps through);
    an upright ant, or one that rights itself in time, runs on.
    """
    env = TruncateWhenFlipped(make_goal_env("AntMaze_UMaze-v5"), flipped_steps=3)
    env.reset(seed=0)
    ant = env.unwrapped.ant_env

    def turn(quaternion: list[float]) -> None:
        qpos = ant.data.qpos.copy()
        qpos[3:7] = quaternion
        ant.set_state(qpos, np.zeros_like(ant.data.qvel))

    def flip() -> None:
        turn([0.0, 1.0, 0.0, 0.0])  # 180 degrees about x

    for _ in range(5):
        _, _, terminated, truncated, info = env.step(np.zeros(8))
        assert not terminated and not truncated and "flipped" not in info
    flip()
    for _ in range(2):  # flipped, within its steps
        observation, _, terminated, truncated, info = env.step(np.zeros(8))
        assert is_flipped(observation["observation"]) and not truncated and "flipped" not in info
    turn([1.0, 0.0, 0.0, 0.0])  # upright again: the count starts over
    assert not env.step(np.zeros(8))[3]
    flip()
    for _ in range(2):
        assert not env.step(np.zeros(8))[3]
    observation, _, terminated, truncated, info = env.step(np.zeros(8))
    assert is_flipped(observation["observation"]) and truncated and not terminated and info["flipped"]

    venv = DummyVecEnv([lambda: env])  # what SB3's off-policy algorithms see: a timeout, bootstrapped through
    venv.reset()
    flip()
    for _ in range(3):
        *_, dones, infos = venv.step(np.zeros((1, 8)))
    assert dones[0] and infos[0]["TimeLimit.truncated"] and infos[0]["flipped"]
    venv.close()
    with pytest.raises(ValueError, match="TruncateWhenFlipped watches an AntMaze ant; PointMaze_UMaze-v3 has none"):
        TruncateWhenFlipped(make_goal_env("PointMaze_UMaze-v3"))
    with pytest.raises(ValueError, match="flipped_steps must be >= 1, got 0"):
        TruncateWhenFlipped(make_goal_env("AntMaze_UMaze-v5"), flipped_steps=0)


def test_flipped_ant_terminates_the_training_episode_at_the_flip():
    """``TerminateWhenFlipped`` ends the episode at the first flipped step as a termination (SB3 does not bootstrap
    through it), also over ``TruncateWhenFlipped``, whose truncation 25 steps later never comes."""
    env = TerminateWhenFlipped(TruncateWhenFlipped(make_goal_env("AntMaze_UMaze-v5")))
    env.reset(seed=0)
    for _ in range(3):
        _, _, terminated, truncated, info = env.step(np.zeros(8))
        assert not terminated and not truncated and "flipped" not in info
    ant = env.unwrapped.ant_env
    qpos = ant.data.qpos.copy()
    qpos[3:7] = [0.0, 1.0, 0.0, 0.0]  # 180 degrees about x
    ant.set_state(qpos, np.zeros_like(ant.data.qvel))
    observation, _, terminated, truncated, info = env.step(np.zeros(8))
    assert is_flipped(observation["observation"]) and terminated and not truncated and info["flipped"]
    venv = DummyVecEnv([lambda: TerminateWhenFlipped(make_goal_env("AntMaze_UMaze-v5"))])
    venv.reset()
    ant = venv.envs[0].unwrapped.ant_env
    ant.set_state(qpos, np.zeros_like(ant.data.qvel))
    *_, dones, infos = venv.step(np.zeros((1, 8)))
    assert dones[0] and not infos[0]["TimeLimit.truncated"] and infos[0]["flipped"]  # no bootstrap
    with pytest.raises(ValueError, match="TerminateWhenFlipped watches an AntMaze ant"):
        TerminateWhenFlipped(make_goal_env("PointMaze_UMaze-v3"))


@pytest.fixture(scope="module")
def untrained_controller(tmp_path_factory):
    """An exported, untrained SAC actor (the code path of the shipped weights, without their quality)."""
    model = SAC("MlpPolicy", AntWaypointEnv(), **tiny_sac(policy_kwargs=dict(net_arch=[32, 32]), device="cpu"))
    path = export_controller_weights(model, tmp_path_factory.mktemp("ant") / "controller.zip", training_steps=0)
    return model, path


def test_exported_actor_acts_like_the_sac_policy(untrained_controller):
    model, path = untrained_controller
    controller = AntWaypointController(path)
    env = AntWaypointEnv()
    observation, _ = env.reset(seed=3)
    expected, _ = model.predict(observation, deterministic=True)
    assert np.allclose(controller.action(env._ant_obs, env._xy, env._waypoint), expected, atol=1e-5)
    batch = controller.action(np.stack([env._ant_obs] * 4), np.stack([env._xy] * 4), np.stack([env._waypoint] * 4))
    assert batch.shape == (4, 8) and controller.metadata["training_steps"] == 0


def test_controller_weights_errors_name_the_file(tmp_path):
    with pytest.raises(FileNotFoundError, match=r"missing\.zip"):
        AntWaypointController(tmp_path / "missing.zip")
    (tmp_path / "bad.zip").write_bytes(b"not a zip")
    with pytest.raises(ValueError, match=r"bad\.zip is not an ant controller weights zip"):
        AntWaypointController(tmp_path / "bad.zip")
    assert latest_checkpoint(tmp_path) is None


def test_antmaze_generator_matches_the_env_and_ends_episodes_at_flips(untrained_controller):
    _, path = untrained_controller
    dataset = generate_dataset("AntMaze_UMaze-v5", n_steps=600, seed=1, progress_bar=False, controller_path=str(path))
    assert (dataset.observation_dim, dataset.goal_dim, dataset.n_transitions) == (27, 2, 600)
    # make_goal_env makes the env as the generator records it (dataset_env_kwargs), not with AntMaze's default
    dataset.check_compatible(make_goal_env("AntMaze_UMaze-v5").observation_space)
    with_contact_forces = make_goal_env("AntMaze_UMaze-v5", include_cfrc_ext_in_observation=True)  # the caller's wins
    with pytest.raises(DatasetError, match=r"dim 27 in the dataset but the env 'observation' space has shape \(105,\)"):
        dataset.check_compatible(with_contact_forces.observation_space)
    flipped_episodes = 0
    for episode in dataset.iter_episodes():
        flipped = is_flipped(episode["observation"])
        assert not flipped[:-1].any()  # nothing is recorded after a flip
        flipped_episodes += int(flipped[-1])
    assert flipped_episodes == dataset.metadata["flipped_episodes"]
    again = generate_dataset("AntMaze_UMaze-v5", n_steps=600, seed=1, progress_bar=False, controller_path=str(path))
    assert np.array_equal(dataset.observation, again.observation)


def test_shipped_controller_follows_waypoints():
    controller = AntWaypointController(WEIGHTS_FILE)
    assert controller.metadata["training_steps"] > 0 and 0.0 <= controller.metadata["success_rate"] <= 1.0
    # trials the export did not measure (it used seeds 0..199)
    metrics = evaluate_waypoint_following(controller, n_waypoints=20, seed=10_000)
    assert metrics["success_rate"] >= 0.8 and metrics["flip_rate"] <= 0.2


def test_high_level_sees_the_ant_position(untrained_controller):
    """AntMaze observations omit the torso xy: V and the subgoal policy must get it from the achieved goal."""
    import torch as th

    from sb3_diffsubgoal import DiffSubgoal
    from sb3_diffsubgoal.common.utils import high_level_state

    _, path = untrained_controller
    dataset = generate_dataset("AntMaze_UMaze-v5", n_steps=300, seed=2, progress_bar=False, controller_path=str(path))
    env = make_goal_env("AntMaze_UMaze-v5", max_episode_steps=50)
    model = DiffSubgoal("MultiInputPolicy", env, offline_dataset=dataset, **MICRO)
    model.learn(0)
    obs, _ = env.reset(seed=0)
    # same body state and goal, the ant elsewhere (the visited point farthest away, inside the data's bounds)
    farthest = dataset.achieved_goal[np.argmax(np.linalg.norm(dataset.achieved_goal - obs["achieved_goal"], axis=1))]
    moved = {**obs, "achieved_goal": farthest.astype(obs["achieved_goal"].dtype)}
    batch = {key: np.stack([obs[key], moved[key]]) for key in obs}
    with th.no_grad():
        values = model.value_net.value(th.as_tensor(high_level_state(batch), dtype=th.float32), th.zeros(2, 2))
    assert not th.isclose(values[0], values[1])
    assert not np.allclose(model.predict_subgoal(obs), model.predict_subgoal(moved))
    env.close()


def test_antmaze_generator_scales_the_controller_before_the_noise(untrained_controller, monkeypatch):
    """action_scale multiplies the controller's action; the noise is added after it, at its own scale."""
    from sb3_diffsubgoal.datasets.generators import antmaze

    _, path = untrained_controller
    monkeypatch.setattr(antmaze.AntWaypointController, "action", lambda self, obs, xy, waypoint: np.full(8, 0.5))
    for scale, noise, expected in ((1.0, 0.0, 0.5), (0.6, 0.0, 0.3)):
        data = generate_dataset("AntMaze_UMaze-v5", 20, seed=0, progress_bar=False, controller_path=str(path),
                                keep_actions=True, action_scale=scale, noise=noise)  # fmt: skip
        assert np.allclose(data.actions, expected) and data.metadata["action_scale"] == scale
    noisy = generate_dataset("AntMaze_UMaze-v5", 200, seed=0, progress_bar=False, controller_path=str(path),
                             keep_actions=True, action_scale=0.6, noise=0.2)  # fmt: skip
    assert abs(float(np.std(noisy.actions - 0.3)) - 0.2) < 0.02 and abs(float(np.mean(noisy.actions)) - 0.3) < 0.02
    with pytest.raises(ValueError, match=r"action_scale must be in \(0, 1\], got 1.5"):
        generate_dataset("AntMaze_UMaze-v5", 20, progress_bar=False, controller_path=str(path), action_scale=1.5)


def test_scaled_actions_reach_the_ant_motors_scaled():
    """``ScaleAction`` hands the ant ``scale`` times the agent's action; the agent's action space stays the env's, the
    env's spec records the scale (``gym.make(env.spec)`` rebuilds it), and the wrapper refuses scales outside (0, 1]
    and asymmetric action spaces."""
    env = ScaleAction(make_goal_env("AntMaze_UMaze-v5"), 0.6)
    assert env.action_space == env.unwrapped.action_space
    env.reset(seed=0)
    action = np.linspace(-1.0, 1.0, 8, dtype=np.float32)
    env.step(action)
    np.testing.assert_allclose(env.unwrapped.ant_env.data.ctrl, 0.6 * action, rtol=1e-6)
    assert env.spec.additional_wrappers[-1].kwargs == {"scale": 0.6}
    for scale in (0.0, -0.5, 1.5):
        with pytest.raises(ValueError, match=f"scale must be in \\(0, 1\\], got {scale}"):
            ScaleAction(make_goal_env("AntMaze_UMaze-v5"), scale)
    with pytest.raises(ValueError, match="symmetric about 0"):
        ScaleAction(RescaleAction(make_goal_env("AntMaze_UMaze-v5"), 0.0, 1.0), 0.5)
