"""
The ``sb3-diffsubgoal plot`` family and what it reads: learning curves from EvalCallback / Monitor files and rl-zoo3
log folders, the subgoals of a saved model on a maze and on a non-maze goal env, the value map, and the public
``predict_value``.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch as th
from helpers import ENV_ID, MICRO, make_env, make_model
from stable_baselines3.common.callbacks import EvalCallback
from stable_baselines3.common.monitor import Monitor

from sb3_diffsubgoal import DiffSubgoal
from sb3_diffsubgoal.cli import main
from sb3_diffsubgoal.common.utils import high_level_state
from sb3_diffsubgoal.common.wrappers import make_goal_env
from sb3_diffsubgoal.datasets import generate_dataset
from sb3_diffsubgoal.envs.mazes import require_maze_layout
from sb3_diffsubgoal.learning_curves import SuccessCurve, find_runs, load_success_curve, mean_curve
from sb3_diffsubgoal.viz import maze_states_at, plot_value_map

PNG = b"\x89PNG\r\n\x1a\n"


def _is_png(path) -> bool:
    with open(path, "rb") as handle:
        return handle.read(8) == PNG


@pytest.fixture(scope="module")
def model(dataset):
    """The tiny model learned 150 steps (3 episodes) with the dataset."""
    model = make_model(make_env(), offline_dataset=dataset)
    model.learn(150)
    return model


def test_predict_value_is_the_mean_of_the_value_heads(model, observations):
    batch = {key: np.stack([obs[key] for obs in observations]) for key in observations[0]}
    values = model.predict_value(batch)
    states = th.as_tensor(high_level_state(batch)).float()
    expected = model.value_net.value(states, th.as_tensor(batch["desired_goal"]).float()).detach().numpy()
    np.testing.assert_allclose(values, expected, rtol=1e-6)
    assert model.predict_value(observations[2]).shape == ()  # a single observation gives a scalar
    np.testing.assert_allclose(model.predict_value(observations[2]), values[2], rtol=1e-6)
    # One goal for all rows is broadcast; it is the goal that is evaluated, not the desired goal
    goal = np.array([1.0, -1.0], dtype=np.float32)
    with_goal = model.predict_value(batch, goal=goal)
    np.testing.assert_allclose(with_goal, model.predict_value({**batch, "desired_goal": np.tile(goal, (5, 1))}), rtol=1e-6)
    assert not np.allclose(with_goal, values)
    with pytest.raises(ValueError, match="goal has 2 rows for 5 observations"):
        model.predict_value(batch, goal=np.zeros((2, 2)))


def test_maze_states_place_the_agent_at_each_point(observations):
    points = np.array([[0.5, 0.5], [-1.0, 0.25]])
    pointmaze = maze_states_at(observations[0], points)  # PointMaze: observation = [x, y, vx, vy]
    np.testing.assert_allclose(pointmaze["achieved_goal"], points)
    np.testing.assert_allclose(pointmaze["observation"][:, :2], points)
    np.testing.assert_allclose(pointmaze["observation"][:, 2:], np.tile(observations[0]["observation"][2:], (2, 1)))
    np.testing.assert_allclose(pointmaze["desired_goal"], np.tile(observations[0]["desired_goal"], (2, 1)))
    # AntMaze's observation leaves the xy out: it is kept, only the achieved goal moves
    ant_like = {**observations[0], "observation": np.arange(5, dtype=np.float32) + 10}
    np.testing.assert_allclose(maze_states_at(ant_like, points)["observation"], np.tile(ant_like["observation"], (2, 1)))


def test_value_map_evaluates_every_free_point_once(tmp_path, observations):
    layout = require_maze_layout(ENV_ID)
    seen = []

    def value_fn(states, goal):
        seen.append((states, goal))
        return -np.linalg.norm(states["achieved_goal"] - goal, axis=1)

    goal = np.array([0.5, -0.5])
    path = plot_value_map(ENV_ID, value_fn, observations[0], goal, tmp_path / "values.png", points_per_cell=4)
    assert _is_png(path)
    ((states, passed_goal),) = seen
    assert len(states["achieved_goal"]) == layout.free.sum() * 16
    assert all(layout.free[layout.xy_to_cell(*xy)] for xy in states["achieved_goal"])
    np.testing.assert_allclose(passed_goal, goal)


def test_plot_subgoals_and_values_of_a_saved_model(tmp_path, model, capsys):
    model_path = tmp_path / "model.zip"
    model.save(model_path)
    main(["plot", "subgoals", str(model_path), "--env", ENV_ID, "-o", str(tmp_path / "chain.png")])
    main(["plot", "values", str(model_path), "--env", ENV_ID, "--goal", "0.5", "0.5", "-o", str(tmp_path / "v.png")])
    assert _is_png(tmp_path / "chain.png") and _is_png(tmp_path / "v.png")
    output = capsys.readouterr().out
    assert f"subgoals: {tmp_path / 'chain.png'}" in output and f"value map: {tmp_path / 'v.png'}" in output
    with pytest.raises(SystemExit) as error:
        main(["plot", "values", str(model_path), "--env", ENV_ID, "--goal", "0.5", "-o", str(tmp_path / "v.png")])
    assert error.value.code == 1
    assert "--goal has 1 coordinates; PointMaze_UMaze-v3's goals have 2" in capsys.readouterr().err
    with pytest.raises(SystemExit) as error:  # a model of another env: refused before any rollout
        main(["plot", "subgoals", str(model_path), "--env", "FetchReach-v4", "-o", str(tmp_path / "fetch.png")])
    assert error.value.code == 1 and not (tmp_path / "fetch.png").exists()
    message = capsys.readouterr().err
    assert f"{model_path} was trained on observations shaped" in message and "'observation': (4,)" in message
    assert "--env FetchReach-v4 (made by make_goal_env) gives" in message and "'observation': (10,)" in message


@pytest.mark.slow
def test_plot_subgoals_outside_mazes(tmp_path):
    env = make_goal_env("FetchReach-v4")
    dataset = generate_dataset("FetchReach-v4", n_steps=500, seed=0, progress_bar=False)
    model = DiffSubgoal("MultiInputPolicy", env, offline_dataset=dataset, subgoal_steps=5, **MICRO)
    model.learn(60)
    model.save(tmp_path / "fetch.zip")
    main(["plot", "subgoals", str(tmp_path / "fetch.zip"), "--env", "FetchReach-v4", "-o", str(tmp_path / "fetch.png")])
    assert _is_png(tmp_path / "fetch.png")


@pytest.fixture(scope="module")
def zoo_logs(tmp_path_factory, dataset):
    """An rl-zoo3-like ``logs/diffsubgoal`` folder: two runs with Monitor files (is_success), one with evaluations."""
    root = tmp_path_factory.mktemp("logs") / "diffsubgoal"
    for run in (1, 2):
        env = Monitor(make_env(), str(root / f"{ENV_ID}_{run}" / "0"), info_keywords=("is_success",))
        env.reset(seed=run)
        for _ in range(6):
            done = False
            while not done:
                *_, terminated, truncated, _ = env.step(env.action_space.sample())
                done = terminated or truncated
            env.reset()
        env.close()
    log_path = str(root / f"{ENV_ID}_1")
    callback = EvalCallback(Monitor(make_env()), n_eval_episodes=2, eval_freq=50, log_path=log_path, verbose=0)
    make_model(make_env(), offline_dataset=dataset).learn(150, callback=callback)
    return root


def test_learning_curves_from_evaluations_and_monitor_files(zoo_logs):
    runs = find_runs(zoo_logs)
    assert {label: [path.name for path in paths] for label, paths in runs.items()} == {ENV_ID: [f"{ENV_ID}_1", f"{ENV_ID}_2"]}
    evaluation = load_success_curve(zoo_logs / f"{ENV_ID}_1")  # evaluations.npz is preferred in a run folder
    assert evaluation.kind == "evaluation"
    np.testing.assert_array_equal(evaluation.steps, [50, 100, 150])
    with np.load(zoo_logs / f"{ENV_ID}_1" / "evaluations.npz") as data:
        np.testing.assert_allclose(evaluation.success, data["successes"].mean(axis=1))
    training = load_success_curve(zoo_logs / f"{ENV_ID}_2" / "0.monitor.csv", window=3)
    assert training.kind == "training" and len(training.steps) == 4  # 6 episodes, rolling mean over 3
    assert np.all(np.diff(training.steps) > 0)
    with pytest.raises(ValueError, match="fewer than the rolling window of 100"):
        load_success_curve(zoo_logs / f"{ENV_ID}_2")


def test_mean_curve_and_its_interval():
    first = SuccessCurve(np.array([1, 2, 3]), np.array([0.0, 0.5, 1.0]), "a", "evaluation")
    second = SuccessCurve(np.array([1, 2]), np.array([0.2, 0.7]), "b", "evaluation")
    steps, mean, half_width = mean_curve([first, second])
    np.testing.assert_array_equal(steps, [1, 2])  # the evaluations both runs have
    np.testing.assert_allclose(mean, [0.1, 0.6])
    np.testing.assert_allclose(half_width, 12.7062047 * np.std([0.0, 0.2], ddof=1) / np.sqrt(2), rtol=1e-6)
    assert np.all(mean_curve([first])[2] == 0)
    # Evaluations at other steps are interpolated where both runs have data, not averaged index by index
    shifted = SuccessCurve(np.array([2, 4]), np.array([0.5, 1.0]), "c", "evaluation")
    steps, mean, _ = mean_curve([first, shifted], n_points=3)
    np.testing.assert_allclose(steps, [2, 2.5, 3])
    np.testing.assert_allclose(mean, [0.5, (0.75 + 0.625) / 2, (1.0 + 0.75) / 2])


def test_plot_curves_command(tmp_path, zoo_logs, capsys):
    out = tmp_path / "curves.png"
    main(["plot", "curves", str(zoo_logs), str(zoo_logs / f"{ENV_ID}_1" / "evaluations.npz"), "--window", "3", "-o", str(out)])
    assert _is_png(out) and f"learning curves: {out}" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        main(["plot", "curves", str(zoo_logs), "--label", "a", "--label", "b", "-o", str(out)])
    assert "got 2 --label for 1 runs" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["plot", "curves", str(tmp_path / "nothing_here"), "-o", str(out)])
    assert "no evaluations.npz or *monitor.csv file here" in capsys.readouterr().err
