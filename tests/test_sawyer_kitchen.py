"""SawyerReach-v0 and FrankaKitchenGoal-v1: GoalEnv contracts, HER-safe rewards, non-expert generators, DiffSubgoal."""

import numpy as np
import pytest
from helpers import MICRO, tiny_sac
from stable_baselines3 import SAC, HerReplayBuffer
from stable_baselines3.common.env_checker import check_env

from sb3_diffsubgoal import DiffSubgoal
from sb3_diffsubgoal.common.wrappers import make_goal_env
from sb3_diffsubgoal.datasets import generate_dataset
from sb3_diffsubgoal.envs.kitchen import DEFAULT_TASKS, FrankaKitchenGoalEnv, achieved_goal_from_observation
from sb3_diffsubgoal.envs.sawyer import SUCCESS_RADIUS


@pytest.fixture(scope="module")
def sawyer():
    env = make_goal_env("SawyerReach-v0")
    yield env
    env.close()


def test_sawyer_is_a_goal_env_with_fresh_seeded_goals(sawyer):
    check_env(sawyer.unwrapped)
    first, _ = sawyer.reset(seed=0)
    assert all(first[key].shape == (3,) for key in ("observation", "achieved_goal", "desired_goal"))
    assert np.array_equal(first["observation"], first["achieved_goal"])  # the paper's phi = identity
    again, _ = sawyer.reset(seed=0)
    assert np.array_equal(first["desired_goal"], again["desired_goal"])
    goals = {tuple(sawyer.reset()[0]["desired_goal"]) for _ in range(5)}
    assert len(goals) == 5  # metaworld's frozen goals are unfrozen
    assert sawyer.spec.max_episode_steps == 100 and sawyer.action_space.shape == (3,)


def test_sawyer_reward_is_vectorised_and_matches_success(sawyer):
    goal = np.zeros((4, 3))
    achieved = np.array([[0.0, 0.0, 0.0], [SUCCESS_RADIUS * 0.9, 0, 0], [SUCCESS_RADIUS * 1.1, 0, 0], [1.0, 1.0, 1.0]])
    assert np.array_equal(sawyer.unwrapped.compute_reward(achieved, goal, [{}] * 4), [0.0, 0.0, -1.0, -1.0])
    obs, _ = sawyer.reset(seed=1)
    for _ in range(100):  # proportional control reaches the target
        obs, reward, _, _, info = sawyer.step(np.clip(20 * (obs["desired_goal"] - obs["achieved_goal"]), -1, 1))
        if info["success"]:
            break
    assert info["is_success"] and reward == 0.0


def test_sawyer_generator_wanders_around_the_goal_box():
    dataset = generate_dataset("SawyerReach-v0", n_steps=1000, seed=0, progress_bar=False)
    assert (dataset.observation_dim, dataset.goal_dim, dataset.n_transitions) == (3, 3, 1000)
    assert np.all(dataset.episode_lengths == 101) and dataset.metadata["metaworld_version"] == "3.0.0"
    low, high = dataset.achieved_goal.min(axis=0), dataset.achieved_goal.max(axis=0)
    # the data reaches into the goal box x [-0.1, 0.1], y [0.8, 0.9], z [0.05, 0.3] from all sides
    assert np.all(low <= np.array([-0.05, 0.8, 0.1])) and np.all(high >= np.array([0.05, 0.85, 0.2]))
    again = generate_dataset("SawyerReach-v0", n_steps=1000, seed=0, progress_bar=False)
    assert np.array_equal(dataset.observation, again.observation)


def test_sawyer_v1_is_multiworlds_reach_task():
    """
    SawyerReach-v1: goals uniform in multiworld's box, 2 cm per action unit, the hand at its commanded position within
    a step (so the 3-D observation is the whole state), 50 steps. A straight-line controller reaches every goal in a
    few steps, and the box bounds the tool-centre point.
    """
    from sb3_diffsubgoal.envs.sawyer import V1_GOAL_HIGH, V1_GOAL_LOW

    env = make_goal_env("SawyerReach-v1")
    assert env.spec.max_episode_steps == 50
    steps_needed = []
    for seed in range(10):
        obs, _ = env.reset(seed=seed)
        assert np.all(obs["desired_goal"] >= V1_GOAL_LOW) and np.all(obs["desired_goal"] <= V1_GOAL_HIGH)
        steps = 0
        while steps < 50:
            command = np.clip((obs["desired_goal"] - obs["achieved_goal"]) / 0.02, -1, 1)
            obs, reward, _, _, info = env.step(command)
            steps += 1
            if info["is_success"]:
                break
        assert info["is_success"] and reward == 0.0
        steps_needed.append(steps)
    assert max(steps_needed) <= 12  # at 2 cm per step the farthest goals of the box are ~0.4 m away
    obs, _ = env.reset(seed=0)
    moved = env.step(np.array([1.0, 0.0, 0.0]))[0]["achieved_goal"] - obs["achieved_goal"]
    assert moved[0] == pytest.approx(0.02, abs=0.004)  # the hand follows the command within the step (v0 lags ~7 cm)
    for _ in range(40):
        obs = env.step(np.ones(3))[0]
    assert np.all(obs["achieved_goal"] <= V1_GOAL_HIGH + 0.005)
    env.close()


@pytest.fixture(scope="module")
def kitchen():
    env = make_goal_env("FrankaKitchenGoal-v1")
    yield env
    env.close()


def test_kitchen_goal_env_has_box_goals_and_a_side_effect_free_count_reward(kitchen):
    check_env(kitchen.unwrapped, skip_render_check=True)
    obs, info = kitchen.reset(seed=0)
    assert obs["achieved_goal"].shape == obs["desired_goal"].shape == (11,) and info["tasks_completed"] == 0
    assert kitchen.spec.max_episode_steps == 280
    env = kitchen.unwrapped
    achieved = np.repeat(obs["achieved_goal"][None], 3, axis=0)
    achieved[1, 0] = env.goal[0]  # microwave open
    achieved[2] = env.goal  # every task done
    rewards = env.compute_reward(achieved, np.repeat(env.goal[None], 3, axis=0), None)
    assert np.array_equal(rewards, [0.0, 1.0, 4.0])
    assert np.array_equal(env.compute_reward(achieved, np.repeat(env.goal[None], 3, axis=0), None), rewards)
    assert env.kitchen.step_task_completions == []  # gymnasium-robotics' own reward would have recorded tasks
    # phi from the observation matches the env's achieved goal (up to the kitchen's observation noise)
    assert np.allclose(achieved_goal_from_observation(obs["observation"]), obs["achieved_goal"], atol=1e-3)


def test_scripted_generators_reject_other_envs_and_negative_noise():
    from sb3_diffsubgoal.datasets.generators.kitchen import generate_kitchen
    from sb3_diffsubgoal.datasets.generators.sawyer import generate_sawyer

    with pytest.raises(ValueError, match="sawyer-wandering-reacher generator does not handle 'FetchReach-v4'"):
        generate_sawyer("FetchReach-v4", 10)
    with pytest.raises(ValueError, match=r"noise must be non-negative, got -0\.1"):
        generate_kitchen("FrankaKitchenGoal-v1", 10, noise=-0.1)


def test_kitchen_rejects_unknown_tasks():
    with pytest.raises(ValueError, match="unknown kitchen tasks \\['fridge'\\]"):
        FrankaKitchenGoalEnv(tasks=("microwave", "fridge"))


@pytest.mark.slow
def test_kitchen_generator_attempts_subtasks_and_completes_some():
    dataset = generate_dataset("FrankaKitchenGoal-v1", n_steps=1400, seed=0, progress_bar=False)
    assert (dataset.observation_dim, dataset.goal_dim, dataset.n_transitions) == (59, 11, 1400)
    env = FrankaKitchenGoalEnv()
    done = env.tasks_done(dataset.achieved_goal, env.goal)
    assert not done[0].any() and 0 < done.any(axis=1).mean() < 1  # some states complete a task, not all
    moved = np.abs(dataset.achieved_goal - dataset.achieved_goal[0]).max(axis=0) > 0.05
    assert moved.sum() >= 2  # the scripts move several objects
    assert dataset.metadata["tasks"] == list(DEFAULT_TASKS)
    env.close()


@pytest.mark.slow
@pytest.mark.parametrize("env_id", ["SawyerReach-v0", "FrankaKitchenGoal-v1"])
def test_diffsubgoal_and_sac_her_train_on_the_new_envs(env_id):
    dataset = generate_dataset(env_id, n_steps=400, seed=0, progress_bar=False)
    env = make_goal_env(env_id, max_episode_steps=40)
    model = DiffSubgoal("MultiInputPolicy", env, offline_dataset=dataset, subgoal_steps=15, **MICRO)
    model.learn(150)
    assert model.num_timesteps == 150 and model._pretrained
    subgoal = model.predict_subgoal(env.reset(seed=0)[0])
    assert subgoal.shape == env.observation_space["achieved_goal"].shape
    SAC("MultiInputPolicy", env, **tiny_sac(replay_buffer_class=HerReplayBuffer, learning_starts=50)).learn(100)
    env.close()
