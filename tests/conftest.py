"""
Fixtures shared by the test modules. All are module-scoped: each module that uses one builds its own, so a module's
tests see the same model whether the module runs alone or in the whole suite.
"""

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MPLBACKEND", "Agg")

import gymnasium as gym
import pytest
import torch as th
from helpers import ENV_ID, UMAZE_STEPS, count_pretrain_calls, make_env, make_model
from stable_baselines3.common.logger import configure

from sb3_diffsubgoal.common.wrappers import register_robotics_envs
from sb3_diffsubgoal.datasets import generate_dataset

th.set_num_threads(1)

# The modules that take minutes on 2 cores, run first: the test command spreads whole modules over two pytest-xdist
# processes (-n 2 --dist loadfile --no-loadscope-reorder: each takes the next module in collection order when it is
# free), so starting these first keeps one process from being left alone with one of them at the end
LONGEST_MODULES = ("test_learning.py", "test_benchmark_runner.py", "test_zoo.py", "test_crash_resume.py", "test_gcsl.py")


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Put the tests of :data:`LONGEST_MODULES` first, in that order; the rest keep theirs (the sort is stable)."""
    rank = {name: position for position, name in enumerate(LONGEST_MODULES)}
    items.sort(key=lambda item: rank.get(item.path.name, len(LONGEST_MODULES)))


@pytest.fixture(scope="module")
def dataset():
    """2000 generated PointMaze UMaze steps (seed 0)."""
    return generate_dataset(ENV_ID, n_steps=2000, seed=0, progress_bar=False)


@pytest.fixture(scope="module")
def env():
    """The 50-step PointMaze UMaze of :func:`helpers.make_env`."""
    env = make_env()
    yield env
    env.close()


@pytest.fixture(scope="module")
def trained(dataset, tmp_path_factory):
    """A model learned 150 steps (3 episodes) with the dataset, logging to CSV every episode."""
    log_dir = tmp_path_factory.mktemp("log")
    model = make_model(make_env(), offline_dataset=dataset)
    model.set_logger(configure(str(log_dir), ["csv"]))
    calls = count_pretrain_calls(model)
    value_before = [p.clone() for p in model.value_net.parameters()]
    model.learn(150, log_interval=1)
    return model, calls, log_dir, value_before


@pytest.fixture(scope="module")
def observations(env):
    """Five consecutive observations of one random-action episode (reset seed 3)."""
    obs, _ = env.reset(seed=3)
    result = [obs]
    for _ in range(4):
        obs, *_ = env.step(env.action_space.sample())
        result.append(obs)
    return result


@pytest.fixture(scope="module")
def umaze_space():
    """Observation space of the plain ``gym.make`` PointMaze UMaze."""
    register_robotics_envs()
    env = gym.make(ENV_ID)
    yield env.observation_space
    env.close()


@pytest.fixture(scope="module")
def umaze_dataset():
    """3000 generated PointMaze UMaze steps (seed 0) in episodes of 500 steps."""
    return generate_dataset(ENV_ID, UMAZE_STEPS, seed=0, progress_bar=False, episode_length=500)
