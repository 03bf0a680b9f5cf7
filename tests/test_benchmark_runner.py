"""
The benchmark runner survives SIGKILL: ``benchmarks/train.py --resume`` continues a killed run from its newest complete
checkpoint into the same result file (model, replay buffer, RND state and curve), and ``benchmarks/grid.py`` takes a
killed worker's cell up again through the Optuna storage's heartbeat, killing the worker's child with it.
"""

from __future__ import annotations

import inspect
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import optuna
import pytest
import torch as th
from helpers import MICRO, REPO, import_benchmark_script

from sb3_diffsubgoal import DiffSubgoal

TRAIN = REPO / "benchmarks" / "train.py"
GRID = REPO / "benchmarks" / "grid.py"
# Tiny cells: 3 evaluations of 400 steps on UMaze (episodes last up to 300 steps, so learning starts after one)
TINY = "--steps 1200 --eval-freq 400 --eval-episodes 2 --net-width 16 --batch-size 32 --learning-starts 350"

pytestmark = pytest.mark.slow


def _environment() -> dict[str, str]:
    return {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(REPO)}


def _wait_for(predicate, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        time.sleep(0.2)


def _checkpoint_steps(folder: Path) -> int:
    """Steps of the newest complete checkpoint in ``folder`` or, during its swap, ``folder.old`` (0 when none yet)."""
    for candidate in (folder, folder.with_name(folder.name + ".old")):
        try:
            return json.loads((candidate / "state.json").read_text())["curve"][-1]["steps"]
        except (FileNotFoundError, json.JSONDecodeError):
            continue
    return 0


def _processes_mentioning(text: str) -> list[int]:
    pids = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                if text in (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode():
                    pids.append(int(entry.name))
            except OSError:
                pass
    return pids


def test_train_resumes_after_sigkill(tmp_path: Path) -> None:
    command = [sys.executable, str(TRAIN), "--algo", "sac_her_rnd", "--env", "PointMaze_UMaze-v3", *TINY.split()]
    command += ["--out-dir", str(tmp_path), "--checkpoint-dir", str(tmp_path / "checkpoints"), "--resume"]
    checkpoint = tmp_path / "checkpoints" / "PointMaze_UMaze-v3_sac_her_rnd_seed0"
    first = subprocess.Popen(command, env=_environment(), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        _wait_for(lambda: _checkpoint_steps(checkpoint) >= 400, 120, "the first checkpoint")
    finally:
        first.send_signal(signal.SIGKILL)
        first.wait()
    killed_at = _checkpoint_steps(checkpoint)
    assert killed_at in (400, 800), "killed before the run ended"
    assert not (tmp_path / "PointMaze_UMaze-v3_sac_her_rnd_seed0.json").exists()

    resumed = subprocess.run(command, env=_environment(), capture_output=True, text=True, timeout=300)
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    assert f"resumed PointMaze_UMaze-v3_sac_her_rnd_seed0 at {killed_at} steps" in resumed.stdout
    result = json.loads((tmp_path / "PointMaze_UMaze-v3_sac_her_rnd_seed0.json").read_text())
    assert [point["steps"] for point in result["curve"]] == [400, 800, 1200]
    assert result["resumed_at"] == [killed_at]
    # the killed process's provenance is kept beside the resuming one's (the same code here: one checkout)
    (killed_provenance,) = result["earlier_provenance"]
    assert killed_provenance["command"] == result["provenance"]["command"]
    assert killed_provenance["date_utc"] < result["provenance"]["date_utc"]
    assert result["rnd_coef"] == 0.1
    # The RND normaliser counted every step of the run, before and after the kill: its state was restored.
    rnd_state = th.load(checkpoint / "rnd.pt")["module"]
    assert rnd_state["input_count"].item() == pytest.approx(1200, abs=1)

    # A checkpoint is never resumed with other settings, nor past its budget; a longer budget extends the run
    other = subprocess.run([*command, "--net-width", "32"], env=_environment(), capture_output=True, text=True, timeout=120)
    assert other.returncode != 0 and "was made with other settings (saved, now): {'net_width': (16, 32)}" in other.stderr
    shorter = subprocess.run([*command, "--steps", "800"], env=_environment(), capture_output=True, text=True, timeout=120)
    assert shorter.returncode != 0 and "is at 1200 steps, past --steps 800" in shorter.stderr
    longer = subprocess.run([*command, "--steps", "1600"], env=_environment(), capture_output=True, text=True, timeout=300)
    assert longer.returncode == 0, longer.stderr[-2000:]
    result = json.loads((tmp_path / "PointMaze_UMaze-v3_sac_her_rnd_seed0.json").read_text())
    assert [point["steps"] for point in result["curve"]] == [400, 800, 1200, 1600]
    assert result["resumed_at"] == [killed_at, 1200]
    assert len(result["earlier_provenance"]) == 2 and result["earlier_provenance"][0] == killed_provenance
    assert result["dataset_seconds"] == 0.0  # SAC learns from no dataset


def test_a_checkpoint_from_before_the_provenance_record_resumes_with_its_processes_marked_unknown() -> None:
    train = import_benchmark_script("train")
    now = {"commit": "c" * 40}
    old_checkpoint = {"resumed_at": [400]}  # saved by a resumed run of a commit that kept no provenance in checkpoints
    history = train.RunHistory(now).resumed(old_checkpoint, 800)
    assert history.resumed_at == [400, 800] and history.earlier_provenance == [None, None]
    later = train.RunHistory(now).resumed(history.as_dict(), 1200)  # as its checkpoint keeps it
    assert later.resumed_at == [400, 800, 1200] and later.earlier_provenance == [None, None, now]


def test_train_killed_within_the_offline_phase_resumes_within_it(tmp_path: Path) -> None:
    """DiffSubgoal's pretraining is checkpointed every --pretrain-checkpoint-freq updates; --resume goes on from there."""
    command = [sys.executable, str(TRAIN), "--algo", "diffsubgoal", "--env", "PointMaze_UMaze-v3", *TINY.split()]
    command += ["--steps", "400", "--dataset-steps", "2000", "--pretrain-steps", "3000", "--pretrain-checkpoint-freq", "500"]
    command += ["--out-dir", str(tmp_path), "--checkpoint-dir", str(tmp_path / "checkpoints"), "--resume"]
    checkpoint = tmp_path / "checkpoints" / "PointMaze_UMaze-v3_diffsubgoal_seed0"
    assert not list(tmp_path.glob("datasets/*.npz"))  # the first run generates its dataset: dataset_seconds times it
    first = subprocess.Popen(command, env=_environment(), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        _wait_for(lambda: (checkpoint / "state.json").exists(), 300, "the first offline-phase checkpoint")
    finally:
        first.send_signal(signal.SIGKILL)
        first.wait()
    complete = checkpoint if (checkpoint / "state.json").exists() else checkpoint.with_name(checkpoint.name + ".old")
    state = json.loads((complete / "state.json").read_text())  # (the kill may have come within a later save)
    assert state["curve"] == [], "killed after the offline phase"
    done = DiffSubgoal.load(complete / "model.zip", device="cpu")._n_pretrain_updates
    assert done in range(500, 3000, 500)

    resumed = subprocess.run(command, env=_environment(), capture_output=True, text=True, timeout=300)
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    expected = f"resumed PointMaze_UMaze-v3_diffsubgoal_seed0 at 0 steps\noffline phase at {done} of 3000 updates"
    assert expected in resumed.stdout
    result = json.loads((tmp_path / "PointMaze_UMaze-v3_diffsubgoal_seed0.json").read_text())
    assert [point["steps"] for point in result["curve"]] == [400] and result["resumed_at"] == [0]
    assert state["pretrain_seconds"] < result["pretrain_seconds"] < result["train_seconds"]  # the rest ran offline
    assert state["dataset_seconds"] > 0 and result["dataset_seconds"] == state["dataset_seconds"]  # generated once
    final = DiffSubgoal.load(checkpoint / "model.zip", device="cpu")
    assert final._pretrained and final._n_pretrain_updates == 3000 and final.num_timesteps == 400


def test_a_running_cell_is_not_started_twice(tmp_path: Path) -> None:
    command = [sys.executable, str(TRAIN), "--algo", "sac", "--env", "PointMaze_UMaze-v3", *TINY.split()]
    command += ["--out-dir", str(tmp_path), "--checkpoint-dir", str(tmp_path / "checkpoints"), "--resume"]
    first = subprocess.Popen(command, env=_environment(), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        lock = tmp_path / "checkpoints" / "PointMaze_UMaze-v3_sac_seed0.lock"
        _wait_for(lock.exists, 60, "the first run's lock")
        second = subprocess.run(command, env=_environment(), capture_output=True, text=True, timeout=120)
    finally:
        first.send_signal(signal.SIGKILL)
        first.wait()
    assert second.returncode != 0 and "another process is running this cell" in second.stderr


def test_grid_takes_up_a_killed_workers_cell(tmp_path: Path) -> None:
    grid = [sys.executable, str(GRID), "work", "--envs", "PointMaze_UMaze-v3", "--algos", "sac", "sac_her"]
    grid += ["--seeds", "0", "--results", str(tmp_path), "--cell-args", TINY]
    grid += ["--heartbeat-interval", "1", "--grace-period", "2"]
    first = subprocess.Popen(grid, env=_environment(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    checkpoints = tmp_path / "checkpoints"
    try:
        _wait_for(lambda: any(_checkpoint_steps(folder) >= 400 for folder in checkpoints.glob("*seed0")), 120, "a checkpoint")
    finally:
        first.send_signal(signal.SIGKILL)
        first.wait()
    # The worker's child (the train.py run of its cell) dies with it
    _wait_for(lambda: not _processes_mentioning(str(tmp_path / "checkpoints")), 10, "the killed worker's child to exit")
    killed = [folder.name for folder in checkpoints.glob("*seed0") if _checkpoint_steps(folder) < 1200]
    assert len(killed) == 1, "one cell was interrupted"
    time.sleep(3)  # past the grace period: the killed cell's heartbeat is stale

    second = subprocess.run(grid, env=_environment(), capture_output=True, text=True, timeout=300)
    assert second.returncode == 0, second.stdout[-2000:] + second.stderr[-2000:]
    # The heartbeat did it: the killed trial is failed and its retry names it
    trials = optuna.load_study(study_name="PointMaze_UMaze-v3", storage=f"sqlite:///{tmp_path / 'grid.db'}").trials
    killed_trial = next(trial for trial in trials if trial.state == optuna.trial.TrialState.FAIL)
    assert any(trial.system_attrs.get("failed_trial") == killed_trial.number for trial in trials)
    assert "PointMaze_UMaze-v3       sac          seed 0: complete" in second.stdout
    assert "PointMaze_UMaze-v3       sac_her      seed 0: complete" in second.stdout
    for algo in ("sac", "sac_her"):
        result = json.loads((tmp_path / f"PointMaze_UMaze-v3_{algo}_seed0.json").read_text())
        assert [point["steps"] for point in result["curve"]] == [400, 800, 1200]
        assert bool(result["resumed_at"]) == (f"PointMaze_UMaze-v3_{algo}_seed0" in killed)

    # Another study over the same cells: their result files exist with the same settings, so nothing runs again
    again = subprocess.run([*grid, "--study", "again"], env=_environment(), capture_output=True, text=True, timeout=120)
    assert again.returncode == 0, again.stderr[-2000:]
    assert again.stdout.count("complete (reused)") == 2


def test_grid_variants_run_with_their_arguments_and_tags(tmp_path: Path, monkeypatch) -> None:
    """A grid's variants are a dimension of its cells: each runs with its own train.py arguments and result tag."""
    grid_module = import_benchmark_script("grid")
    monkeypatch.setenv("PYTHONPATH", str(REPO))
    grid = grid_module.Grid(
        envs=("PointMaze_UMaze-v3",),
        algos=("diffsubgoal",),
        seeds=(0,),
        cell_args=f"{TINY} --dataset-steps 3000 --pretrain-steps 20 --steps 800",
        variants=(("no_subgoals", """--algo-kwargs '{"use_subgoals": false}'"""), ("mini", "--corrupt mini")),
    )
    study = grid_module.open_study("variants", grid, f"sqlite:///{tmp_path / 'grid.db'}", 60, 300)
    study.optimize(lambda trial: grid_module.run_cell(trial, grid, tmp_path, ""))
    assert set(grid_module.cell_states(study, grid).values()) == {"complete"}
    no_subgoals = json.loads((tmp_path / "PointMaze_UMaze-v3_diffsubgoal_seed0_no_subgoals.json").read_text())
    mini = json.loads((tmp_path / "PointMaze_UMaze-v3_diffsubgoal_seed0_mini.json").read_text())
    assert no_subgoals["args"]["algo_kwargs"] == '{"use_subgoals": false}' and no_subgoals["args"]["corrupt"] is None
    assert mini["args"]["corrupt"] == "mini" and mini["args"]["algo_kwargs"] == "{}"
    assert [point["steps"] for point in mini["curve"]] == [400, 800]


def test_grid_runs_a_part_of_its_variants_and_names_unknown_ones(tmp_path: Path) -> None:
    status = [sys.executable, str(GRID), "status", "--grid", "ablations_medium", "--results", str(tmp_path), "--seeds", "0"]
    part = subprocess.run([*status, "--variants", "k5", "k100"], env=_environment(), capture_output=True, text=True)
    assert part.returncode == 0, part.stderr[-2000:]
    cells = [line for line in part.stdout.splitlines() if "seed 0" in line]
    assert [line.split()[-3] for line in cells] == ["k5:", "k100:"] and all(line.endswith("not started") for line in cells)
    wrong = subprocess.run([*status, "--variants", "k5", "k7"], env=_environment(), capture_output=True, text=True)
    assert wrong.returncode != 0 and "--variants ['k7']: not variants of this grid" in wrong.stderr


def test_grid_cells_import_the_package_of_the_grids_checkout(tmp_path: Path, monkeypatch) -> None:
    """A worker started in a worktree runs its cells on that worktree's package, whatever is installed editable."""
    grid_module = import_benchmark_script("grid")
    monkeypatch.setenv("PYTHONPATH", "/somewhere/else")
    seen: list[dict] = []

    def fake_run(command, env, **kwargs):
        seen.append(env)
        raise KeyboardInterrupt  # stop here: only the child's environment matters

    monkeypatch.setattr(grid_module.subprocess, "run", fake_run)
    grid = grid_module.Grid(envs=("PointMaze_UMaze-v3",), algos=("sac",), seeds=(0,), cell_args=f"{TINY} --steps 400")
    study = grid_module.open_study("checkout", grid, f"sqlite:///{tmp_path / 'grid.db'}", 60, 300)
    with pytest.raises(KeyboardInterrupt):
        grid_module.run_cell(study.ask(), grid, tmp_path, "")
    assert seen[0]["PYTHONPATH"].split(os.pathsep) == [str(GRID.parent.parent), "/somewhere/else"]


def test_a_failed_cell_does_not_stop_the_grid_and_is_queued_again(tmp_path: Path, monkeypatch) -> None:
    grid_module = import_benchmark_script("grid")
    monkeypatch.setenv("PYTHONPATH", str(REPO))
    grid = grid_module.Grid(
        envs=("PointMaze_UMaze-v3",),
        algos=("sac",),
        seeds=(0,),
        cell_args=f"{TINY} --steps 400",
        variants=(("broken", """--algo-kwargs '{"no_such_argument": 1}'"""), ("fine", "")),
    )
    study = grid_module.open_study("failing", grid, f"sqlite:///{tmp_path / 'grid.db'}", 60, 300)
    study.optimize(lambda trial: grid_module.run_cell(trial, grid, tmp_path, ""), catch=(RuntimeError,))
    states = grid_module.cell_states(study, grid)
    assert states == {("PointMaze_UMaze-v3", "sac", 0, "broken"): "fail", ("PointMaze_UMaze-v3", "sac", 0, "fine"): "complete"}
    assert "no_such_argument" in (tmp_path / "logs" / "PointMaze_UMaze-v3_sac_seed0_broken.log").read_text()
    assert grid_module.requeue_failed_cells(study, grid) == [("PointMaze_UMaze-v3", "sac", 0, "broken")]
    waiting = study.get_trials(states=(optuna.trial.TrialState.WAITING,))
    broken = {"env": "PointMaze_UMaze-v3", "algo": "sac", "seed": 0, "variant": "broken"}
    assert [trial.system_attrs["fixed_params"] for trial in waiting] == [broken]
    # The next worker runs that cell first (and it fails again: the bug is not fixed)
    study.optimize(lambda trial: grid_module.run_cell(trial, grid, tmp_path, ""), n_trials=1, catch=(RuntimeError,))
    failed = study.get_trials(states=(optuna.trial.TrialState.FAIL,))
    assert len(failed) == 2 and all(trial.params == broken for trial in failed)


def test_data_of_another_generator_version_are_other_settings(tmp_path: Path) -> None:
    """
    A result or checkpoint made from data of an older generator version is not taken for today's: AntMaze's generator
    is at version 2 (fewer flips), so its files from before the version was recorded (version 1) do not match.
    """
    grid_module = import_benchmark_script("grid")
    parse = grid_module.build_parser().parse_args
    antmaze = parse(["--algo", "diffsubgoal", "--env", "AntMaze_UMaze-v5", "--out-dir", str(tmp_path)])
    pointmaze = parse(["--algo", "diffsubgoal", "--env", "PointMaze_UMaze-v3", "--out-dir", str(tmp_path)])
    assert grid_module.settings(antmaze)["generator_version"] == 2
    assert grid_module.settings(pointmaze)["generator_version"] == 1
    assert "generator_version" not in grid_module.settings(parse(["--algo", "sac_her", "--env", "AntMaze_UMaze-v5"]))
    for args, same in ((antmaze, False), (pointmaze, True)):
        unversioned = {"args": vars(args)}  # a result file written before the version was recorded
        assert grid_module.same_settings(args, unversioned) is same
        assert grid_module.same_settings(args, {**unversioned, "settings": grid_module.settings(args)})
    # A checkpoint without the version (version 1) is not resumed; the reused offline phase is another file
    train = sys.modules["train"]
    folder = tmp_path / "checkpoint"
    folder.mkdir()
    settings_then = {key: value for key, value in grid_module.settings(antmaze).items() if key != "generator_version"}
    (folder / "state.json").write_text(json.dumps({"settings": settings_then, "curve": []}))
    with pytest.raises(SystemExit, match=r"other settings \(saved, now\): \{'generator_version': \(1, 2\)\}"):
        train.Checkpoint(str(folder)).check_settings(grid_module.settings(antmaze), antmaze.steps)
    pretrained = parse(["--algo", "diffsubgoal", "--env", "AntMaze_UMaze-v5", "--pretrained-dir", str(tmp_path)])
    assert train.pretrained_path(pretrained).name.endswith("_b256_v2.zip")


def test_sac_rnd_is_sac_with_the_bonus_and_no_her(tmp_path: Path) -> None:
    """The paper's "RND" baseline: SB3 SAC on the RND-wrapped env with a plain replay buffer; its rewards carry the bonus."""
    from stable_baselines3 import HerReplayBuffer

    from sb3_diffsubgoal.common.rnd import RNDRewardWrapper
    from sb3_diffsubgoal.common.wrappers import make_goal_env

    import_benchmark_script("grid")
    train = sys.modules["train"]
    args = train.build_parser().parse_args(
        ["--algo", "sac_rnd", "--env", "PointMaze_UMaze-v3", *"--net-width 16 --batch-size 16 --learning-starts 30".split()]
    )
    env = train.training_env(args, make_goal_env("PointMaze_UMaze-v3", continuing_task=False))
    assert isinstance(env, RNDRewardWrapper) and env.coef == 0.1 == train.settings(args)["rnd_coef"]
    model = train.build_model(args, env).learn(60)
    assert not isinstance(model.replay_buffer, HerReplayBuffer)
    rewards = model.replay_buffer.rewards[: model.replay_buffer.pos].ravel()
    assert np.all(rewards != np.round(rewards))  # PointMaze's 0 / 1, plus a bonus > 0 on every stored transition


def test_goal_cell_fixes_the_goal_and_unsuccess_drops_the_trajectories_reaching_it(tmp_path: Path) -> None:
    """``--goal-cell`` fixes a maze's goal (start still random); "unsuccess" then defaults to that cell's centre."""
    from sb3_diffsubgoal.common.wrappers import make_goal_env
    from sb3_diffsubgoal.datasets import corrupt, generate_dataset

    import_benchmark_script("grid")
    train = sys.modules["train"]
    parse = train.build_parser().parse_args
    args = parse(["--algo", "diffsubgoal", "--env", "PointMaze_Medium-v3", "--goal-cell", "6", "6", "--corrupt", "unsuccess"])
    env = make_goal_env(args.env, continuing_task=False, **train.goal_cell_kwargs(args))
    center = env.unwrapped.maze.cell_rowcol_to_xy(np.array([6, 6]))
    observations = [env.reset(seed=seed)[0] for seed in range(30)]
    goals = np.array([observation["desired_goal"] for observation in observations])
    starts = np.array([observation["achieved_goal"] for observation in observations])
    assert np.abs(goals - center).max() <= 0.25 + 1e-6 and np.ptp(starts, axis=0).min() > 1.0
    kwargs = train.corrupt_kwargs(args, env)
    assert kwargs == {"center": center.tolist()}
    dataset = generate_dataset(args.env, n_steps=5000, seed=0)
    kept = corrupt(dataset, "unsuccess", radius=0.75, **kwargs)
    assert 0 < len(kept.achieved_goal) < len(dataset.achieved_goal)
    assert np.linalg.norm(kept.achieved_goal - center, axis=-1).min() > 0.75
    assert train.settings(args)["goal_cell"] == [6, 6]
    # Walls and non-maze envs are refused before anything runs
    for wrong in (["--goal-cell", "0", "0"], ["--goal-cell", "9", "1"]):
        with pytest.raises(SystemExit, match="is not a free cell"):
            train.goal_cell_kwargs(parse(["--algo", "sac", "--env", "PointMaze_UMaze-v3", *wrong]))
    with pytest.raises(SystemExit, match="only PointMaze and AntMaze"):
        train.goal_cell_kwargs(parse(["--algo", "sac", "--env", "FetchReach-v4", "--goal-cell", "1", "1"]))
    with pytest.raises(SystemExit, match="give --goal-cell"):
        train.corrupt_kwargs(parse(["--algo", "diffsubgoal", "--corrupt", "unsuccess"]), env)


def test_kitchen_evaluations_count_the_tasks_done(tmp_path: Path) -> None:
    """On the kitchen, where success needs all four tasks, each evaluation point also records the mean tasks done."""
    tiny = "--steps 300 --eval-freq 300 --eval-episodes 2 --net-width 16 --batch-size 16 --learning-starts 100"
    command = [sys.executable, str(TRAIN), "--algo", "sac", "--env", "FrankaKitchenGoal-v1", "--out-dir", str(tmp_path)]
    command += tiny.split()
    done = subprocess.run(command, capture_output=True, text=True, env=_environment(), timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    (point,) = json.loads((tmp_path / "FrankaKitchenGoal-v1_sac_seed0.json").read_text())["curve"]
    assert point["steps"] == 300 and 0.0 <= point["tasks_completed"] <= 4.0 and point["success_rate"] == 0.0


def test_action_scale_scales_the_training_and_the_evaluation_env_alike(tmp_path: Path) -> None:
    """``--action-scale`` wraps the evaluation env (and so the training env built on it) in ``ScaleAction``, is a
    measured setting (1.0 for runs recorded before it existed), and is refused for algorithms that learn from the
    prior data's actions, before anything runs."""
    from sb3_diffsubgoal.common.wrappers import ScaleAction, TerminateWhenFlipped, TruncateWhenFlipped

    import_benchmark_script("grid")
    train = sys.modules["train"]
    parse = train.build_parser().parse_args
    args = parse(["--algo", "sac_her", "--env", "AntMaze_UMaze-v5", "--action-scale", "0.6"])
    env = train.evaluation_env(args)
    assert isinstance(env, ScaleAction) and env.scale == 0.6 and train.settings(args)["action_scale"] == 0.6
    assert not isinstance(train.evaluation_env(parse(["--algo", "sac_her", "--env", "AntMaze_UMaze-v5"])), ScaleAction)
    assert train.SETTINGS_BEFORE_THEY_EXISTED["action_scale"] == 1.0
    assert train.SETTINGS_BEFORE_THEY_EXISTED["terminate_when_flipped"] is False
    both = parse(["--algo", "sac_her", "--env", "AntMaze_UMaze-v5", "--truncate-when-flipped", "--terminate-when-flipped"])
    assert train.settings(both)["terminate_when_flipped"] and train.settings(both)["truncate_when_flipped"]
    wrapped = train.end_flipped_episodes(both, train.evaluation_env(both))
    assert isinstance(wrapped, TerminateWhenFlipped) and type(wrapped.env) is TruncateWhenFlipped
    assert train.end_flipped_episodes(args, env) is env
    command = [sys.executable, str(TRAIN), "--algo", "explore", "--action-scale", "0.5", "--out-dir", str(tmp_path)]
    done = subprocess.run(command, capture_output=True, text=True, env=_environment(), timeout=120)
    assert done.returncode != 0 and "explore learns from the prior data's actions" in done.stderr
    assert not any(tmp_path.iterdir())


def test_gripper_in_goal_wraps_the_env_and_is_refused_where_the_prior_data_keep_the_envs_goals(tmp_path: Path) -> None:
    """``--gripper-in-goal`` wraps the evaluation env (so the training env) in ``GripperInGoal``, is a measured setting
    (False for runs recorded before it), and is refused, before anything runs, for the algorithms whose prior data or
    saved offline phase keep the env's goals."""
    from sb3_diffsubgoal.envs.gripper_goal import GripperInGoal
    from sb3_diffsubgoal.envs.kitchen_arm_goal import EndEffectorInGoal

    import_benchmark_script("grid")
    train = sys.modules["train"]
    parse = train.build_parser().parse_args
    args = parse(["--algo", "diffsubgoal", "--env", "FetchPickAndPlace-v4", "--gripper-in-goal"])
    assert isinstance(train.evaluation_env(args), GripperInGoal) and train.settings(args)["gripper_in_goal"]
    assert not isinstance(train.evaluation_env(parse(["--algo", "sac_her", "--env", "FetchPickAndPlace-v4"])), GripperInGoal)
    assert isinstance(  # the kitchen's: its end effector
        train.evaluation_env(parse(["--algo", "sac_her", "--env", "FrankaKitchenGoal-v1", "--gripper-in-goal"])),
        EndEffectorInGoal,
    )
    assert train.SETTINGS_BEFORE_THEY_EXISTED["gripper_in_goal"] is False
    for extra in (["--algo", "explore"], ["--algo", "cql"], ["--algo", "diffsubgoal", "--pretrained-dir", str(tmp_path)]):
        command = [sys.executable, str(TRAIN), *extra, "--env", "FetchPickAndPlace-v4", "--gripper-in-goal", "--out-dir",
                   str(tmp_path)]  # fmt: skip
        done = subprocess.run(command, capture_output=True, text=True, env=_environment(), timeout=120)
        assert done.returncode != 0 and "--gripper-in-goal: not with" in done.stderr
    assert not any(tmp_path.iterdir())


def test_a_reused_offline_phase_is_refused_with_corrupted_data_or_other_constructor_arguments(tmp_path: Path) -> None:
    """``--pretrained-dir`` keys the saved offline phase by env, seed, data and sizes: other data must not reuse it."""
    for extra in (["--corrupt", "mini"], ["--algo-kwargs", '{"use_subgoals": false}']):
        command = [sys.executable, str(TRAIN), "--algo", "diffsubgoal", "--pretrained-dir", str(tmp_path), *extra]
        done = subprocess.run(command, capture_output=True, text=True, env=_environment(), timeout=120)
        assert done.returncode != 0 and "cannot be combined with --corrupt or --algo-kwargs" in done.stderr
    assert not any(tmp_path.iterdir())


def test_the_oracle_high_level_walks_the_shortest_path() -> None:
    """``subgoal_oracle``'s oracle: the centre of the cell n cells ahead on the BFS path, the goal once that is nearer."""
    from sb3_diffsubgoal.common.wrappers import make_goal_env
    from sb3_diffsubgoal.datasets.generators.maze_planner import MazePlanner

    sys.path.insert(0, str(REPO / "benchmarks"))
    try:
        import subgoal_oracle
    finally:
        sys.path.remove(str(REPO / "benchmarks"))
    maze = make_goal_env("PointMaze_UMaze-v3").unwrapped.maze  # free: row 1 (cols 1-3), (2, 3), row 3 (cols 1-3)
    planner = MazePlanner(maze)
    start, goal = maze.cell_rowcol_to_xy(np.array([1, 1])) + 0.1, maze.cell_rowcol_to_xy(np.array([3, 1])) - 0.1
    observation = {"achieved_goal": np.array([start]), "desired_goal": np.array([goal])}
    path = [(1, 2), (1, 3), (2, 3), (3, 3), (3, 2)]
    for cells_ahead, cell in enumerate(path, start=1):
        subgoal = subgoal_oracle.oracle_subgoals(planner, cells_ahead)(observation, True)
        np.testing.assert_allclose(subgoal[0], maze.cell_rowcol_to_xy(np.array(cell)), atol=1e-6)
    for cells_ahead in (6, 9):
        np.testing.assert_allclose(subgoal_oracle.oracle_subgoals(planner, cells_ahead)(observation, True)[0], goal, atol=1e-6)


def test_the_subgoal_checks_refuse_a_model_taken_within_its_offline_phase(tmp_path: Path) -> None:
    from sb3_diffsubgoal.common.wrappers import make_goal_env
    from sb3_diffsubgoal.datasets import generate_dataset

    dataset = generate_dataset("PointMaze_UMaze-v3", n_steps=500, seed=0, progress_bar=False)
    model = DiffSubgoal("MultiInputPolicy", make_goal_env("PointMaze_UMaze-v3"), offline_dataset=dataset, **MICRO)
    model.pretrain(max_updates=5)
    model.save(tmp_path / "partial.zip")
    load_pretrained = import_benchmark_script("subgoal_validity").load_pretrained
    with pytest.raises(ValueError, match="its offline phase stopped at 5 of 20 updates"):
        load_pretrained(str(tmp_path / "partial.zip"))
    model.pretrain()
    model.save(tmp_path / "complete.zip")
    assert load_pretrained(str(tmp_path / "complete.zip")).pretrained


def test_subgoal_validity_says_where_the_subgoals_lead() -> None:
    """``subgoal_validity``: a subgoal nearer the goal, as near, farther (maze BFS) or in a wall; the data's row k on."""
    from sb3_diffsubgoal.common.wrappers import make_goal_env
    from sb3_diffsubgoal.datasets import ObservationDataset
    from sb3_diffsubgoal.datasets.generators.maze_planner import MazePlanner

    subgoal_validity = import_benchmark_script("subgoal_validity")
    maze = make_goal_env("PointMaze_UMaze-v3").unwrapped.maze  # free: row 1 (cols 1-3), (2, 3), row 3 (cols 1-3)

    def centre(row: int, col: int) -> np.ndarray:
        return maze.cell_rowcol_to_xy(np.array([row, col]))

    goal = centre(3, 1)  # the path from (1, 1): (1, 2), (1, 3), (2, 3), (3, 3), (3, 2), (3, 1)
    states = np.array([centre(1, 2), centre(1, 2), centre(1, 2), centre(1, 2), centre(3, 1) + 0.1])
    subgoals = np.array([centre(1, 3), centre(1, 2) + 0.2, centre(1, 1), centre(2, 2), centre(1, 1)])
    shares = subgoal_validity.subgoal_progress(MazePlanner(maze), states, np.array([goal] * 5), subgoals)
    assert shares["pairs_off_the_goal_cell"] == 4  # the last state is in the goal's cell: not counted
    assert [shares[f"subgoals_{kind}"] for kind in ("nearer", "as_near", "farther", "in_walls")] == [0.25] * 4
    assert shares["mean_cells_gained"] == 0.0  # +1, 0, -1 over the three subgoals in free cells
    assert shares["by_cells_to_goal"]["4-7"] == {
        "pairs": 4,
        **{key: shares[key] for key in shares if key.startswith("subgoals_")},
    }
    assert shares["by_cells_to_goal"]["1-3"]["pairs"] == 0  # every counted state is 5 cells from the goal
    dataset = ObservationDataset.from_episodes(
        [{"observation": np.zeros((n, 4)), "achieved_goal": np.zeros((n, 2))} for n in (5, 3)]
    )
    np.testing.assert_array_equal(subgoal_validity.rows_ahead(dataset, np.array([0, 1, 4, 5, 6]), 2), [2, 3, 4, 7, 7])


def test_every_planned_cell_parses_and_names_real_constructor_arguments(tmp_path: Path) -> None:
    """A typo in a grid (an unknown flag, bad JSON, a DiffSubgoal keyword that does not exist) fails here, not hours
    into a worker's queue."""
    grid_module = import_benchmark_script("grid")
    parameters = set(inspect.signature(DiffSubgoal.__init__).parameters)
    for name, grid in grid_module.GRIDS.items():
        tags = [variant for variant, _ in grid.variants]
        assert len(tags) == len(set(tags)), f"grid {name}: a variant name twice"
        for values in grid.cells():
            cell = dict(zip(grid.search_space(), values, strict=True))
            planned = grid_module.build_parser().parse_args(grid_module.grid_cell_arguments(grid, cell, tmp_path, ""))
            if "variant" in cell:
                assert planned.tag == f"_{cell['variant']}"
            if planned.algo == "diffsubgoal":
                unknown = set(json.loads(planned.algo_kwargs)) - parameters
                assert not unknown, f"grid {name}, cell {cell}: not DiffSubgoal arguments: {unknown}"


def test_pretrain_more_trains_the_high_level_further_and_keeps_the_low_level(tmp_path: Path, monkeypatch) -> None:
    """``pretrain_more.py``: V and the subgoal policy take more offline steps per round; the low level is untouched."""
    from sb3_diffsubgoal.common.wrappers import make_goal_env
    from sb3_diffsubgoal.datasets import generate_dataset

    pretrain_more = import_benchmark_script("pretrain_more")
    generate_dataset("PointMaze_UMaze-v3", n_steps=2000, seed=0, progress_bar=False).save(tmp_path / "data.npz")
    env = make_goal_env("PointMaze_UMaze-v3", continuing_task=False)
    model = DiffSubgoal("MultiInputPolicy", env, offline_dataset=str(tmp_path / "data.npz"), **MICRO).learn(60)
    model.save(tmp_path / "model.zip")
    out = tmp_path / "more"
    arguments = f"--model {tmp_path / 'model.zip'} --dataset {tmp_path / 'data.npz'} --env PointMaze_UMaze-v3"
    monkeypatch.setattr(
        sys, "argv", ["pretrain_more.py", *arguments.split(), *"--steps 7 --rounds 2".split(), "--out-dir", str(out)]
    )
    pretrain_more.main()
    first, second = (DiffSubgoal.load(out / f"model_pretrain{total}.zip", device="cpu") for total in (27, 34))
    assert (first.pretrain_steps, second.pretrain_steps) == (27, 34)
    assert (first._n_pretrain_updates, second._n_pretrain_updates) == (27, 34)  # each round went on from the last
    assert first.num_timesteps == second.num_timesteps == model.num_timesteps

    def parameters(module: th.nn.Module) -> th.Tensor:
        return th.cat([parameter.detach().flatten() for parameter in module.parameters()])

    for trained in (first, second):  # the low level as the online run left it
        assert th.equal(parameters(trained.policy), parameters(model.policy))
    for before, after in ((model, first), (first, second)):  # V and the subgoal policy trained on in every round
        assert not th.equal(parameters(before.value_net), parameters(after.value_net))
        assert not th.equal(parameters(before.subgoal_policy), parameters(after.subgoal_policy))
    log = json.loads((out / "pretrain_more.json").read_text())
    assert [entry["pretrain_steps"] for entry in log["rounds"]] == [27, 34] and log["initial_pretrain_steps"] == 20
    assert (out / "logs_pretrain34" / "progress.csv").exists() and "provenance" in log
    # --override: saved settings changed for the continued training (here the AWR temperature); unknown keys refused
    overridden = ["--steps", "3", "--out-dir", str(tmp_path / "hot"), "--override", '{"awr_temperature": 2.0}']
    monkeypatch.setattr(sys, "argv", ["pretrain_more.py", *arguments.split(), *overridden])
    pretrain_more.main()
    hot = DiffSubgoal.load(tmp_path / "hot" / "model_pretrain23.zip", device="cpu")
    assert hot.awr_temperature == hot._subgoal_trainer.awr_temperature == 2.0
    monkeypatch.setattr(sys, "argv", ["pretrain_more.py", *arguments.split(), *overridden[:-1], '{"awr_temperatur": 2.0}'])
    with pytest.raises(ValueError, match=r"awr_temperatur.*not settings saved with"):
        pretrain_more.main()


def test_ant_flips_counts_a_flipped_ant() -> None:
    """``ant_flips``: an ant turned onto its back at the first step and left there is flipped for the whole episode."""
    from sb3_diffsubgoal.common.wrappers import make_goal_env

    ant_flips = import_benchmark_script("ant_flips")
    env = make_goal_env("AntMaze_UMaze-v5", ends_at_goal=True, max_episode_steps=8)

    class FlipsTheAnt:  # the model's place: turns the ant over once, then stands still
        def predict(self, observation, state=None, episode_start=None, deterministic=False):
            if episode_start[0]:
                ant = env.unwrapped.ant_env
                qpos = ant.data.qpos.copy()
                qpos[3:7] = [0.0, 1.0, 0.0, 0.0]  # 180 degrees about x
                ant.set_state(qpos, np.zeros_like(ant.data.qvel))
            return np.zeros(8), state

    class StandsStill:
        def predict(self, observation, state=None, episode_start=None, deterministic=False):
            return np.zeros(8), state

    env.reset(seed=0)
    flipped = ant_flips.run_episode(FlipsTheAnt(), env)
    assert flipped["steps"] == 8 and flipped["first_flip"] == 1 and flipped["share_flipped"] == 1.0
    assert flipped["flipped_at_end"] and not flipped["success"]
    assert flipped["flips"] == 1 and flipped["upright_steps"] == 1  # upright at the reset, flipped from then on
    upright = ant_flips.run_episode(StandsStill(), env)
    assert upright["first_flip"] is None and upright["share_flipped"] == 0.0 and upright["metres_from_start"] < 0.5
    assert upright["flips"] == 0 and upright["upright_steps"] == 8
    summary = ant_flips.summarise([flipped, upright])
    assert summary["episodes_with_a_flip"] == 0.5 and summary["median_first_flip_step"] == 1.0
    assert summary["share_of_steps_flipped"] == 0.5 and summary["success_rate"] == 0.0
    assert summary["flips_per_1000_upright_steps"] == pytest.approx(1000 / 9)
    # flips are counted from upright to flipped only: lying flipped, righting itself and flipping again is two
    before = np.array([False, False, True, True, False, True])
    after = np.array([False, True, True, False, True, True])
    assert ant_flips.flip_events(before, after) == {"flips": 2, "upright_steps": 3}
    # the guidance reward around flips: a flip at row 6, whose episode starts at row 5 (row 4 is another episode's)
    after = np.zeros(10, dtype=bool)
    after[6:] = True
    before = np.concatenate([[False], after[:-1]])
    rewards = np.arange(10) * 0.1
    rewards[8] = np.nan  # no stored reward: left out
    starts = np.array([0] * 5 + [5] * 5)
    paid = ant_flips.guidance_reward_around_flips(before, after, rewards, starts)
    assert paid["flips"] == pytest.approx(0.6) and paid["10_steps_before_a_flip"] == pytest.approx(0.5)
    assert paid["upright_steps"] == pytest.approx(0.25) and paid["flipped_steps"] == pytest.approx((0.7 + 0.9) / 2)
    assert paid["rows_with_a_reward"] == 9


def test_ant_flips_runs_a_saved_her_model_at_its_action_scale(tmp_path: Path) -> None:
    """``ant_flips.py`` loads an SB3 SAC+HER checkpoint (whose buffer needs the env) and records its action scale."""
    from stable_baselines3 import SAC, HerReplayBuffer

    from sb3_diffsubgoal.common.wrappers import make_goal_env

    env = make_goal_env("AntMaze_UMaze-v5", ends_at_goal=True)
    model = SAC("MultiInputPolicy", env, replay_buffer_class=HerReplayBuffer, buffer_size=1000, learning_starts=100,
                policy_kwargs=dict(net_arch=[16]), batch_size=8, device="cpu")  # fmt: skip
    model.learn(20)
    model.save(tmp_path / "model.zip")
    model.save_replay_buffer(tmp_path / "replay_buffer.pkl")
    output = tmp_path / "flips.json"
    command = [sys.executable, str(REPO / "benchmarks" / "ant_flips.py"), "--model", str(tmp_path / "model.zip"),
               "--algo", "sac_her", "--env", "AntMaze_UMaze-v5", "--episodes", "1", "--action-scale", "0.5",
               "--replay-buffer", str(tmp_path / "replay_buffer.pkl"), "--output", str(output)]  # fmt: skip
    done = subprocess.run(command, capture_output=True, text=True, env=_environment(), timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    result = json.loads(output.read_text())
    assert result["model_algo"] == "sac_her" and result["action_scale"] == 0.5 and result["model_steps"] == 20
    assert len(result["episodes"]) == 1 and result["episodes"][0]["steps"] == 700  # UMaze's time limit, no goal reached
    training = result["training_steps"]  # 20 random steps from upright: the buffer's transitions, none flipped
    assert training == {"online_transitions": 20, "share_flipped": 0.0, "flips_per_1000_upright_steps": 0.0,
                        "guidance_reward": None}  # SB3 SAC+HER: no guidance rewards stored  # fmt: skip


def test_kitchen_tasks_tells_a_task_done_on_the_way_from_one_done_at_the_end() -> None:
    """Per task: done at the end, done at some step, and how far its object's joints moved from the first state."""
    from sb3_diffsubgoal.common.wrappers import make_goal_env

    kitchen_tasks = import_benchmark_script("kitchen_tasks")
    kitchen = make_goal_env("FrankaKitchenGoal-v1").unwrapped
    desired = kitchen.goal
    achieved = np.repeat(desired[None] + 1.0, 4, axis=0)  # every task far from its target
    microwave, kettle = kitchen_tasks.goal_slices(kitchen.tasks)[:2]
    achieved[2, microwave] = desired[microwave]  # the microwave done at step 2 only
    achieved[3, kettle] = desired[kettle]  # the kettle done at the end
    arm = np.zeros((4, 7))
    arm[1, 0] = 0.5
    record = kitchen_tasks.episode_record(kitchen, achieved, arm, desired)
    assert record["tasks_done_at_end"] == 1 and record["largest_arm_joint_travel"] == 0.5
    assert record["tasks"]["microwave"] == {"done_at_end": False, "done_at_any_step": True, "largest_move": 1.0}
    assert record["tasks"]["kettle"]["done_at_end"] and record["tasks"]["kettle"]["largest_move"] == pytest.approx(7**0.5)
    assert record["tasks"]["light switch"] == {"done_at_end": False, "done_at_any_step": False, "largest_move": 0.0}
    summary = kitchen_tasks.summarise([record, kitchen_tasks.episode_record(kitchen, achieved[:2], arm[:2], desired)])
    assert summary["mean_tasks_done_at_end"] == 0.5 and summary["per_task"]["microwave"] == {
        "episodes_done_at_end": 0.0, "episodes_done_at_any_step": 0.5, "episodes_object_moved": 0.5}  # fmt: skip


def test_kitchen_tasks_tells_a_subgoal_that_moves_an_object_from_one_met_already() -> None:
    """Per step: the subgoal met by the state (every task within 0.3) or asking one task's object to move."""
    from sb3_diffsubgoal.common.wrappers import make_goal_env

    kitchen_tasks = import_benchmark_script("kitchen_tasks")
    kitchen = make_goal_env("FrankaKitchenGoal-v1").unwrapped
    achieved = np.zeros((4, kitchen.goal.shape[0]))
    subgoals = achieved.copy()
    microwave, kettle = kitchen_tasks.goal_slices(kitchen.tasks)[:2]
    subgoals[1, microwave] = 0.5  # the microwave's door farther than 0.3 from where it is
    subgoals[2, kettle] = 0.2 / 7**0.5  # the kettle 0.2 away: within the threshold, met
    subgoals[3, kettle] = 0.3 / 7**0.5 + 1e-6  # just past it
    subgoals[0] = kitchen.goal  # the env's goal: every task at its target
    record = kitchen_tasks.subgoal_record(kitchen, achieved, subgoals, kitchen.goal)
    assert record["share_met_already"] == 0.25 and record["share_at_goal"] == 0.25
    assert record["share_asks_to_move"] == {"microwave": 0.5, "kettle": 0.5, "light switch": 0.25, "slide cabinet": 0.25}
    still = kitchen_tasks.subgoal_record(kitchen, achieved, achieved, kitchen.goal)
    summary = kitchen_tasks.summarise_subgoals([record, still])
    assert summary["share_met_already"] == 0.625 and summary["share_at_goal"] == 0.125
    assert summary["share_asks_to_move"]["microwave"] == 0.25 and "share_met_by_goal_threshold" not in summary
    # a model's own L2 radius over the whole goal: 0.25 calls the kettle 0.2 away met, not the one 0.3 away
    by_radius = kitchen_tasks.subgoal_record(kitchen, achieved, subgoals, kitchen.goal, goal_threshold=0.25)
    assert by_radius["share_met_by_goal_threshold"] == 0.25 and by_radius["share_met_already"] == 0.25
    assert kitchen_tasks.subgoal_record(kitchen, achieved, achieved, kitchen.goal, 0.25)["share_met_by_goal_threshold"] == 1


def test_kitchen_tasks_reads_the_data_states_k_steps_ahead_as_their_subgoals(tmp_path: Path) -> None:
    from sb3_diffsubgoal.common.wrappers import make_goal_env
    from sb3_diffsubgoal.datasets import generate_dataset

    kitchen_tasks = import_benchmark_script("kitchen_tasks")
    env = make_goal_env("FrankaKitchenGoal-v1")
    generate_dataset("FrankaKitchenGoal-v1", 600, seed=0).save(tmp_path / "data.npz")  # episodes of 280, 280, 40 steps
    achieved = kitchen_tasks.load_dataset(tmp_path / "data.npz", env=env).achieved_goal
    dataset = kitchen_tasks.load_dataset(tmp_path / "data.npz", env=env)
    records = []
    for start, length in ((0, 281), (281, 281), (562, 41)):  # their states, the last one's included
        ahead = start + np.minimum(np.arange(length) + 50, length - 1)  # near an episode's end: its last state
        state, target = achieved[start : start + length], achieved[ahead]
        records.append(kitchen_tasks.subgoal_record(env.unwrapped, state, target, env.unwrapped.goal, 0.1))
    with_subgoals = kitchen_tasks.dataset_tasks(dataset, env, subgoal_steps=50, goal_threshold=0.1)
    assert with_subgoals["episodes"] == 3
    expected = kitchen_tasks.summarise_subgoals(records)
    for share in ("share_met_already", "share_at_goal", "share_met_by_goal_threshold"):
        assert with_subgoals["subgoals"][share] == pytest.approx(expected[share])
    assert with_subgoals["subgoals"]["share_asks_to_move"] == pytest.approx(expected["share_asks_to_move"])
    assert with_subgoals["subgoals"]["share_asks_to_move"]["kettle"] > 0  # this seed's arm moves the kettle
    assert with_subgoals["subgoals"]["share_met_by_goal_threshold"] < with_subgoals["subgoals"]["share_met_already"]
    assert kitchen_tasks.dataset_tasks(dataset, env, subgoal_steps=None, goal_threshold=None)["subgoals"] is None


def test_kitchen_tasks_averages_v_over_the_data_by_tasks_done_and_their_change_k_steps_ahead(tmp_path: Path) -> None:
    """With V = the number of tasks done, V's mean at c tasks done is c, and the advantage is the change in tasks."""
    from sb3_diffsubgoal.common.wrappers import make_goal_env
    from sb3_diffsubgoal.datasets import generate_dataset

    kitchen_tasks = import_benchmark_script("kitchen_tasks")
    env = make_goal_env("FrankaKitchenGoal-v1")
    kitchen = env.unwrapped

    class TasksDoneValue:
        subgoal_steps = 50

        def predict_value(self, observation: dict) -> np.ndarray:
            return kitchen.tasks_done(observation["achieved_goal"], observation["desired_goal"]).sum(-1).astype(float)

    generate_dataset("FrankaKitchenGoal-v1", 1200, seed=3).save(tmp_path / "data.npz")
    dataset = kitchen_tasks.load_dataset(tmp_path / "data.npz", env=env)
    values = kitchen_tasks.data_values(TasksDoneValue(), dataset, env, chunk=100)
    by_done = values["value_by_tasks_done"]
    assert sum(entry["states"] for entry in by_done.values()) == 1205  # 1200 steps in 5 episodes: their states
    assert all(entry["mean"] == int(count) for count, entry in by_done.items()) and len(by_done) > 1
    by_change = values["advantage_by_change"]
    assert sum(entry["pairs"] for entry in by_change.values()) == 1205 and by_change["stay"]["mean"] == 0.0
    assert by_change["rise"]["mean"] >= 1.0 and ("fall" not in by_change or by_change["fall"]["mean"] <= -1.0)


def test_kitchen_tasks_runs_a_saved_model_and_counts_its_data(tmp_path: Path) -> None:
    from stable_baselines3 import SAC, HerReplayBuffer

    from sb3_diffsubgoal.common.wrappers import make_goal_env
    from sb3_diffsubgoal.datasets import generate_dataset

    env = make_goal_env("FrankaKitchenGoal-v1")
    model = SAC("MultiInputPolicy", env, replay_buffer_class=HerReplayBuffer, buffer_size=1000, learning_starts=100,
                policy_kwargs=dict(net_arch=[16]), batch_size=8, device="cpu")  # fmt: skip
    model.learn(20)
    model.save(tmp_path / "model.zip")
    generate_dataset("FrankaKitchenGoal-v1", 600, seed=0).save(tmp_path / "data.npz")
    output = tmp_path / "tasks.json"
    command = [sys.executable, str(REPO / "benchmarks" / "kitchen_tasks.py"), "--model", str(tmp_path / "model.zip"),
               "--algo", "sac_her", "--env", "FrankaKitchenGoal-v1", "--episodes", "1", "--dataset",
               str(tmp_path / "data.npz"), "--output", str(output)]  # fmt: skip
    done = subprocess.run(command, capture_output=True, text=True, env=_environment(), timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    result = json.loads(output.read_text())
    assert result["model_algo"] == "sac_her" and result["model_steps"] == 20 and len(result["episodes"]) == 1
    assert set(result["per_task"]) == {"microwave", "kettle", "light switch", "slide cabinet"}
    assert result["dataset"]["episodes"] == 3  # 600 steps of 280-step episodes: 280 + 280 + 40
    assert result["dataset"]["median_largest_arm_joint_travel"] > 0.1  # the scripted arm moves
    assert result["subgoals"] is None and result["subgoal_steps"] is None  # SAC+HER pursues no subgoals
    wrong = subprocess.run([*command[:7], "FetchReach-v4", *command[8:]], capture_output=True, text=True, env=_environment())
    assert wrong.returncode != 0 and "--env must be FrankaKitchenGoal-v1, got FetchReach-v4" in wrong.stderr


def test_kitchen_tasks_reads_a_model_of_end_effector_goals_on_the_objects_part(tmp_path: Path) -> None:
    """With ``--gripper-in-goal`` a model trained on EndEffectorInGoal's 14-D goals is replayed on that env, its data
    get the same goals, the tasks are counted on the objects' part and the model's radius on the whole goal."""
    from sb3_diffsubgoal import DiffSubgoal
    from sb3_diffsubgoal.common.wrappers import make_goal_env
    from sb3_diffsubgoal.datasets import generate_dataset
    from sb3_diffsubgoal.envs.kitchen_arm_goal import EndEffectorInGoal, with_end_effector_in_goal

    env = EndEffectorInGoal(make_goal_env("FrankaKitchenGoal-v1"))
    data = generate_dataset("FrankaKitchenGoal-v1", 600, seed=0)
    data.save(tmp_path / "data.npz")
    model = DiffSubgoal("MultiInputPolicy", env, offline_dataset=with_end_effector_in_goal(data), pretrain_steps=4,
                        pretrain_batch_size=8, value_net_arch=[8], subgoal_net_arch=[8], policy_kwargs=dict(net_arch=[8]),
                        buffer_size=1000, learning_starts=50, batch_size=8, goal_threshold=0.05, device="cpu")  # fmt: skip
    model.learn(60)
    model.save(tmp_path / "model.zip")
    output = tmp_path / "tasks.json"
    command = [sys.executable, str(REPO / "benchmarks" / "kitchen_tasks.py"), "--model", str(tmp_path / "model.zip"),
               "--env", "FrankaKitchenGoal-v1", "--episodes", "1", "--dataset", str(tmp_path / "data.npz"),
               "--output", str(output), "--gripper-in-goal"]  # fmt: skip
    done = subprocess.run(command, capture_output=True, text=True, env=_environment(), timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    result = json.loads(output.read_text())
    assert result["goal_threshold"] == 0.05 and result["dataset"]["episodes"] == 3
    data_subgoals = result["dataset"]["subgoals"]  # k = 25 ahead: the arm has moved, the objects mostly not
    assert data_subgoals["share_met_by_goal_threshold"] < data_subgoals["share_met_already"]
    assert 0 <= result["subgoals"]["share_met_by_goal_threshold"] <= 1
    assert set(result["dataset"]["values"]["value_by_tasks_done"]) <= {"0", "1", "2", "3", "4"}


def test_kitchen_tasks_refuses_a_diffsubgoal_model_saved_within_its_pretraining(tmp_path: Path) -> None:
    """Until its offline phase is complete a DiffSubgoal model pursues the env's goal: its subgoals say nothing."""
    from sb3_diffsubgoal import DiffSubgoal
    from sb3_diffsubgoal.common.wrappers import make_goal_env
    from sb3_diffsubgoal.datasets import generate_dataset

    env = make_goal_env("FrankaKitchenGoal-v1")
    model = DiffSubgoal("MultiInputPolicy", env, offline_dataset=generate_dataset("FrankaKitchenGoal-v1", 300, seed=0),
                        pretrain_steps=4, pretrain_batch_size=8, value_net_arch=[8], subgoal_net_arch=[8],
                        policy_kwargs=dict(net_arch=[8]), buffer_size=1000, device="cpu")  # fmt: skip
    model.pretrain(max_updates=2)
    model.save(tmp_path / "model.zip")
    command = [sys.executable, str(REPO / "benchmarks" / "kitchen_tasks.py"), "--model", str(tmp_path / "model.zip"),
               "--env", "FrankaKitchenGoal-v1", "--episodes", "1", "--output", str(tmp_path / "tasks.json")]  # fmt: skip
    done = subprocess.run(command, capture_output=True, text=True, env=_environment(), timeout=300)
    assert done.returncode != 0 and "its offline phase stopped at 2 of 4 updates" in done.stderr
    assert not (tmp_path / "tasks.json").exists()


def test_object_motion_tells_a_moved_object_from_one_left_alone() -> None:
    """``object_motion``: an object shifted 5 cm along x and lifted 3 cm at the first step is moved and lifted."""
    import mujoco

    from sb3_diffsubgoal.common.wrappers import make_goal_env
    from sb3_diffsubgoal.envs.gripper_goal import GripperInGoal

    object_motion = import_benchmark_script("object_motion")
    env = make_goal_env("FetchPickAndPlace-v4", ends_at_goal=True, max_episode_steps=5)

    class ShiftsTheObject:  # the model's place: moves the object once, then holds the gripper still
        def predict(self, observation, state=None, episode_start=None, deterministic=False):
            if episode_start[0]:
                fetch = env.unwrapped
                fetch.data.joint("object0:joint").qpos[[0, 2]] += [0.05, 0.03]
                mujoco.mj_forward(fetch.model, fetch.data)
            return np.zeros(4), state

    class HoldsStill:
        def predict(self, observation, state=None, episode_start=None, deterministic=False):
            return np.zeros(4), state

    class AsksForAShift(HoldsStill):  # DiffSubgoal's place: a subgoal 10 cm from the object, then one at it
        def predict(self, observation, state=None, episode_start=None, deterministic=False):
            offset = [0.1, 0.0, 0.0] if episode_start[0] else [0.0, 0.0, 0.01]
            return np.zeros(4), (observation["achieved_goal"][None] + offset, np.zeros(1, dtype=int))

    env.reset(seed=0)
    shifted, left = object_motion.run_episode(ShiftsTheObject(), env), object_motion.run_episode(HoldsStill(), env)
    assert shifted["largest_object_shift"] > 0.05 and shifted["highest_object_lift"] > 0.02  # lifted, then falling
    assert left["largest_object_shift"] < 0.005 and left["highest_object_lift"] < 0.005
    assert 0.0 < left["closest_gripper_to_object"] < 0.5  # the gripper starts above the table, away from the object
    assert left["share_of_steps_subgoal_met"] is None and left["median_subgoal_distance"] is None  # no subgoals
    summary = object_motion.summarise([shifted, left])
    assert summary["episodes_object_moved"] == 0.5 and summary["episodes_object_lifted"] == 0.5
    assert summary["success_rate"] == float(shifted["success"] + left["success"]) / 2
    asked = object_motion.run_episode(AsksForAShift(), env)  # 5 steps: 1 subgoal 10 cm away, 4 within 1 cm
    assert asked["share_of_steps_subgoal_met"] == pytest.approx(0.8)
    assert asked["median_subgoal_distance"] == pytest.approx(0.01, abs=1e-3)
    assert object_motion.summarise([asked])["share_of_steps_subgoal_met"] == pytest.approx(0.8)
    assert asked["share_of_steps_subgoal_gripper_nearer"] is None  # the env's goals: no gripper in the subgoal

    class PutsTheGripperAtTheObject(HoldsStill):  # on GripperInGoal's goals: the gripper asked to the object, then back
        def predict(self, observation, state=None, episode_start=None, deterministic=False):
            achieved = observation["achieved_goal"]
            gripper = achieved[3:] if episode_start[0] else achieved[:3] + np.array([0.0, 0.0, 0.2])
            return np.zeros(4), (np.concatenate([gripper, achieved[3:]])[None], np.zeros(1, dtype=int))

    wrapped = GripperInGoal(env)
    wrapped.reset(seed=0)
    at_object = object_motion.run_episode(PutsTheGripperAtTheObject(), wrapped)  # 1 step of 5 nearer the object
    assert at_object["share_of_steps_subgoal_gripper_nearer"] == pytest.approx(0.2)
    assert at_object["met_at_reset"] == left["met_at_reset"]  # the object's part of the [target, target] goal
    assert object_motion.summarise([at_object])["share_of_steps_subgoal_gripper_nearer"] == pytest.approx(0.2)


def test_object_motion_runs_a_model_trained_under_vecnormalize(tmp_path: Path) -> None:
    """``object_motion.py --vecnormalize``: the saved statistics normalise the raw observations the model predicts from."""
    from stable_baselines3 import SAC, HerReplayBuffer
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    from sb3_diffsubgoal.common.wrappers import make_goal_env

    object_motion = import_benchmark_script("object_motion")
    venv = VecNormalize(DummyVecEnv([lambda: make_goal_env("FetchPickAndPlace-v4", ends_at_goal=True)]), norm_reward=False)
    model = SAC("MultiInputPolicy", venv, replay_buffer_class=HerReplayBuffer, buffer_size=1000, learning_starts=100,
                policy_kwargs=dict(net_arch=[16]), batch_size=8, seed=0, device="cpu")  # fmt: skip
    model.learn(60)
    model.save(tmp_path / "model.zip")
    venv.save(tmp_path / "vecnormalize.pkl")
    wrapped = object_motion.NormalizedInputs(model, venv)
    venv.training = False
    observation = venv.get_original_obs()
    action = wrapped.predict(observation, deterministic=True)[0]
    assert np.allclose(action, model.predict(venv.normalize_obs(observation), deterministic=True)[0])
    assert not np.allclose(action, model.predict(observation, deterministic=True)[0])  # raw inputs: another action
    output = tmp_path / "motion.json"
    command = [sys.executable, str(REPO / "benchmarks" / "object_motion.py"), "--model", str(tmp_path / "model.zip"),
               "--algo", "sac_her", "--name", "sac_her_zoo_recipe_normalized", "--vecnormalize",
               str(tmp_path / "vecnormalize.pkl"), "--env", "FetchPickAndPlace-v4", "--episodes", "1",
               "--output", str(output)]  # fmt: skip
    done = subprocess.run(command, capture_output=True, text=True, env=_environment(), timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    result = json.loads(output.read_text())
    assert result["model_algo"] == "sac_her_zoo_recipe_normalized" and result["model_steps"] == 60
    assert len(result["episodes"]) == 1 and set(result["episodes"][0]) >= {"success", "largest_object_shift"}


def test_object_motion_reads_what_the_guidance_paid_for_approaching(tmp_path: Path) -> None:
    """``object_motion.guidance_and_approach``: r_i on met / unmet subgoals, approaching / moving away, by distance."""
    from types import SimpleNamespace

    from stable_baselines3.common.save_util import save_to_pkl

    object_motion = import_benchmark_script("object_motion")
    # 4 transitions of one env, gripper at x = 0.30 / 0.10 / 0.10 / 0.03 from the object at the origin, then 1 cm
    # nearer, 1 cm farther, 1 cm nearer, still; subgoal 10 cm from the object (not met) but for the last row
    gripper_before, gripper_after = np.array([0.30, 0.10, 0.10, 0.03]), np.array([0.29, 0.11, 0.09, 0.03])

    def observations(gripper_x: np.ndarray) -> dict:
        observation = np.zeros((4, 1, 25), dtype=np.float32)
        observation[:, 0, 0] = gripper_x
        return {"observation": observation, "achieved_goal": np.zeros((4, 1, 3)), "desired_goal": np.zeros((4, 1, 3))}

    before, after = observations(gripper_before), observations(gripper_after)
    before["desired_goal"][:3, 0, 0] = 0.1
    rewards = np.array([[0.2], [-0.1], [0.4], [np.nan]])  # the last row's was never stored
    buffer = SimpleNamespace(
        observations=before, next_observations=after, intrinsic_rewards=rewards, buffer_size=8, full=False, pos=4
    )
    save_to_pkl(tmp_path / "buffer.pkl", buffer)
    paid = object_motion.guidance_and_approach(str(tmp_path / "buffer.pkl"))
    assert paid["online_transitions"] == 4 and paid["share_subgoal_met"] == 0.25
    assert paid["mean_reward"]["subgoal_not_met"] == pytest.approx(0.5 / 3) and paid["mean_reward"]["subgoal_met"] is None
    assert paid["mean_reward_when_not_met"] == {"approaching": pytest.approx(0.3), "moving_away": pytest.approx(-0.1)}
    bands = paid["correlation_with_distance_closed"]
    assert list(bands) == ["0-5 cm", "5-10 cm", "10-20 cm", ">= 20 cm"]
    assert bands["10-20 cm"] == {"transitions": 2, "correlation": None}  # too few to correlate
    assert bands["0-5 cm"]["transitions"] == 0 and bands[">= 20 cm"]["transitions"] == 1
