"""
rl-zoo3 bridge (``sb3_diffsubgoal.zoo``): train / enjoy / continue / checkpoints from a YAML, the packaged YAML,
Optuna tuning shared by two processes, generated dataset sources.

``sb3_diffsubgoal.zoo`` is imported inside the tests, never at collection: importing rl_zoo3 patches gymnasium's
TimeLimit for the whole process, which the other test modules should not see.
"""

from __future__ import annotations

import copy
import importlib
import os
import shutil
import subprocess
import sys
import uuid
from pathlib import Path

import numpy as np
import optuna
import pytest
import yaml
from helpers import MICRO

from sb3_diffsubgoal import DiffSubgoal, DiffSubgoalHerReplayBuffer
from sb3_diffsubgoal.common.wrappers import make_goal_env
from sb3_diffsubgoal.datasets import cached_dataset_path, is_generated_source, resolve_dataset_source
from sb3_diffsubgoal.datasets.cache import CACHE_ENV_VAR
from sb3_diffsubgoal.datasets.sources import dataset_source, parse_dataset_source, source_goal_conversion

EVAL_AND_SAVE = ["--eval-freq", "150", "--eval-episodes", "2", "--save-freq", "150", "--save-replay-buffer"]
REPO = Path(__file__).resolve().parents[1]
ENV_ID = "PointMaze_UMaze-v3"
SOURCE = f"generated:{ENV_ID}?n_steps=2000"  # seed defaults to 0
# Keys rl-zoo3 consumes itself (never constructor arguments)
ZOO_KEYS = {"n_timesteps", "env_kwargs", "n_envs", "normalize", "env_wrapper", "vec_env_wrapper", "callback", "frame_stack"}
# MICRO with a 1000-row buffer and a warm-up of 100 steps (after the first 50-step episode, so that HER can sample)
ZOO_TINY = {**MICRO, "buffer_size": 1000, "learning_starts": 100}
# The same as a YAML section (lists, policy_kwargs as a string), with a 5000-row buffer
TINY_SECTION = {
    "n_timesteps": 300,
    "policy": "MultiInputPolicy",
    "env_kwargs": {"continuing_task": False, "max_episode_steps": 50},
    "offline_dataset": SOURCE,
    "replay_buffer_class": "DiffSubgoalHerReplayBuffer",
    **{key: list(value) if isinstance(value, tuple) else value for key, value in ZOO_TINY.items() if key != "seed"},
    "policy_kwargs": f"dict(net_arch={ZOO_TINY['policy_kwargs']['net_arch']})",
    "buffer_size": 5000,
}


def write_yaml(path: Path, section: dict) -> str:
    path.write_text(yaml.safe_dump({ENV_ID: section}))
    return str(path)


@pytest.fixture(scope="module")
def cache_dir(tmp_path_factory):
    """A private dataset cache (``$SB3_DIFFSUBGOAL_CACHE``) holding the small generated UMaze dataset."""
    folder = tmp_path_factory.mktemp("cache")
    previous = os.environ.get(CACHE_ENV_VAR)
    os.environ[CACHE_ENV_VAR] = str(folder)
    resolve_dataset_source(SOURCE)
    yield folder
    if previous is None:
        del os.environ[CACHE_ENV_VAR]
    else:
        os.environ[CACHE_ENV_VAR] = previous


@pytest.fixture(scope="module")
def trained(cache_dir, tmp_path_factory):
    """One 300-step ``train`` run from a tiny YAML, with evaluation, checkpoints and the replay buffer saved."""
    from sb3_diffsubgoal import zoo

    folder = tmp_path_factory.mktemp("zoo")
    config = write_yaml(folder / "tiny.yml", TINY_SECTION)
    logs = folder / "logs"
    zoo.main(["train", "--env", ENV_ID, "-conf", config, "-f", str(logs), "--seed", "0", *EVAL_AND_SAVE])
    return {"config": config, "logs": logs, "run": logs / "diffsubgoal" / f"{ENV_ID}_1"}


def test_importing_the_package_does_not_import_rl_zoo3():
    code = (
        "import sys, sb3_diffsubgoal, sb3_diffsubgoal.cli, sb3_diffsubgoal.datasets, sb3_diffsubgoal.envs\n"
        "assert 'rl_zoo3' not in sys.modules, 'rl_zoo3 imported'\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)


def test_packaged_yaml_is_the_repository_yaml():
    from sb3_diffsubgoal import zoo

    packaged = Path(zoo.default_config_path())
    assert packaged == REPO / "sb3_diffsubgoal" / "hyperparams" / "diffsubgoal.yml"
    top_level = REPO / "hyperparams" / "diffsubgoal.yml"
    assert top_level.is_symlink() and top_level.resolve() == packaged.resolve()  # one file, not two copies
    assert "hyperparams/*.yml" in (REPO / "setup.cfg").read_text()


def test_zoo_arguments(monkeypatch):
    from sb3_diffsubgoal import cli, zoo

    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    train = zoo.build_zoo_argv("train", ["--env", ENV_ID])
    assert train[:4] == ["--algo", "diffsubgoal", "-conf", zoo.default_config_path()] and train[-2:] == ["--env", ENV_ID]
    # The user's -conf and --algo win; enjoy takes no -conf; optimize adds -optimize once
    assert zoo.build_zoo_argv("train", ["-conf", "mine.yml", "--algo=diffsubgoal"]) == [
        "-conf",
        "mine.yml",
        "--algo=diffsubgoal",
    ]
    assert zoo.build_zoo_argv("train", ["--conf-file=mine.yml"]) == ["--algo", "diffsubgoal", "--conf-file=mine.yml"]
    assert zoo.build_zoo_argv("enjoy", ["-f", "logs"]) == ["--algo", "diffsubgoal", "-f", "logs"]
    assert zoo.build_zoo_argv("optimize", ["-conf", "c.yml"]).count("-optimize") == 1
    assert zoo.build_zoo_argv("optimize", ["-conf", "c.yml", "-optimize"]).count("-optimize") == 1
    monkeypatch.delenv("OMP_NUM_THREADS")
    assert zoo.build_zoo_argv("enjoy", [])[-2:] == ["--num-threads", "1"]
    assert "1" not in zoo.build_zoo_argv("enjoy", ["--num-threads", "4"])
    with pytest.raises(SystemExit, match="unknown command"):
        zoo.main(["fly"])
    # sb3-diffsubgoal train|enjoy|optimize forward everything to zoo.main
    calls = []
    monkeypatch.setattr(zoo, "main", calls.append)
    cli.main(["optimize", "--env", ENV_ID, "--n-trials", "3"])
    assert calls == [["optimize", "--env", ENV_ID, "--n-trials", "3"]]


def test_register_makes_diffsubgoal_known_to_rl_zoo3():
    import rl_zoo3.exp_manager
    import rl_zoo3.hyperparams_opt
    import rl_zoo3.utils

    from sb3_diffsubgoal import zoo

    zoo.register()
    zoo.register()  # idempotent
    assert rl_zoo3.utils.ALGOS["diffsubgoal"] is DiffSubgoal
    assert rl_zoo3.hyperparams_opt.HYPERPARAMS_SAMPLER["diffsubgoal"] is zoo.sample_diffsubgoal_params
    assert rl_zoo3.hyperparams_opt.HYPERPARAMS_CONVERTER["diffsubgoal"] is zoo.convert_diffsubgoal_params
    namespace = vars(rl_zoo3.exp_manager)
    assert eval("DiffSubgoalHerReplayBuffer", namespace) is DiffSubgoalHerReplayBuffer
    assert eval("sb3_diffsubgoal.DiffSubgoal", namespace) is DiffSubgoal
    import gymnasium as gym

    assert {"PointMaze_Ultra-v3", "FetchReach-v4", "FetchPickAndPlace-v4"} <= set(gym.registry)


def test_dataset_sources(tmp_path, monkeypatch):
    assert parse_dataset_source("generated:FetchReach-v4?n_steps=100&seed=3") == ("FetchReach-v4", 100, 3)
    assert parse_dataset_source(dataset_source(ENV_ID, 7)) == (ENV_ID, 7, 0)
    assert is_generated_source(SOURCE) and not is_generated_source("data.npz") and not is_generated_source(None)
    bad = {
        "data.npz": "must start with",
        "generated:?n_steps=5": "missing env id",
        f"generated:{ENV_ID}": "missing '\\?n_steps",
        f"generated:{ENV_ID}?n_steps=5&sed=1": "unknown parameter 'sed'",
        f"generated:{ENV_ID}?n_steps=five": "n_steps='five' is not an integer",
        f"generated:{ENV_ID}?seed=1": "missing parameter 'n_steps'",
        f"generated:{ENV_ID}?n_steps=0": "n_steps must be >= 1",
        f"generated:{ENV_ID}?n_steps=5&n_steps=6": "given twice",
        f"generated:{ENV_ID}?n_steps": "not of the form key=value",
        "generated:CartPole-v1?n_steps=5": "no dataset generator for env id 'CartPole-v1'",
    }
    for source, message in bad.items():
        with pytest.raises(ValueError, match=message):
            resolve_dataset_source(source, cache_dir=tmp_path)
    # Generated once, then reused; the environment variable picks the cache; no temporary file is left behind
    monkeypatch.setenv(CACHE_ENV_VAR, str(tmp_path / "env_cache"))
    path = resolve_dataset_source(f"generated:{ENV_ID}?n_steps=300&seed=2")
    assert path == str(tmp_path / "env_cache" / "datasets" / f"{ENV_ID}_300_seed2.npz")
    modified = os.path.getmtime(path)
    assert cached_dataset_path(ENV_ID, 300, seed=2) == path and os.path.getmtime(path) == modified
    assert os.listdir(os.path.dirname(path)) == [os.path.basename(path)]
    explicit = cached_dataset_path(ENV_ID, 300, seed=2, cache_dir=tmp_path / "explicit")
    assert explicit.startswith(str(tmp_path / "explicit"))
    np.testing.assert_array_equal(np.load(explicit)["observation"], np.load(path)["observation"])


def test_sampler_and_converter():
    from sb3_diffsubgoal import zoo

    feasible = {
        "subgoal_steps": 25,
        "subgoal_interval": 5,
        "guidance_coef_start": 1.0,
        "guidance_coef_end": 0.3,
        "rnd_coef": 0.1,
        "awr_temperature": 1.0,
        "learning_rate": 3e-4,
        "subgoal_learning_rate": 3e-4,
        "one_minus_gamma": 0.01,
    }
    params = zoo.sample_diffsubgoal_params(optuna.trial.FixedTrial(feasible), 2, 1, {})
    assert params["gamma"] == pytest.approx(0.99) and "one_minus_gamma" not in params
    assert zoo.convert_diffsubgoal_params(feasible) == params  # what --trial-id gets from the stored params
    model = DiffSubgoal("MultiInputPolicy", make_goal_env(ENV_ID, continuing_task=False), **params, **tiny_overrides())
    assert (model.subgoal_steps, model.guidance_coef_end, model.gamma) == (25, 0.3, pytest.approx(0.99))
    for change in ({"guidance_coef_end": 1.0, "guidance_coef_start": 0.5}, {"subgoal_interval": 10, "subgoal_steps": 5}):
        with pytest.raises(ValueError, match="must not exceed") as error:
            zoo.sample_diffsubgoal_params(optuna.trial.FixedTrial({**feasible, **change}), 2, 1, {})
        assert isinstance(error.value, optuna.TrialPruned)  # Optuna prunes the trial instead of failing the worker


def tiny_overrides() -> dict:
    return {key: copy.deepcopy(value) for key, value in ZOO_TINY.items() if key != "seed"}  # the tests pass their own seed


def test_train_saves_a_loadable_model_with_success_evaluations_and_checkpoints(trained):
    run = trained["run"]
    model = DiffSubgoal.load(run / f"{ENV_ID}.zip")  # no env: predict only
    assert model.num_timesteps == 300 and model._pretrained
    assert list(model.value_net_arch) == [16] and model.n_subgoal_samples == 4
    # The hook may keep the source string (portable) or store the resolved cache path
    assert is_generated_source(model.offline_dataset) or os.path.isfile(model.offline_dataset)
    env = make_goal_env(ENV_ID, continuing_task=False, max_episode_steps=50)
    observation, _ = env.reset(seed=0)
    action, state = model.predict(observation, deterministic=True)
    assert env.action_space.contains(action.astype(np.float32)) and state is not None
    # EvalCallback ran on an env that ends at the goal and reported success (PointMaze's info key is "success")
    evaluations = np.load(run / "evaluations.npz")
    assert evaluations["successes"].shape == (2, 2)
    assert (evaluations["ep_lengths"] <= 50).all()
    for steps in (150, 300):
        checkpoint = DiffSubgoal.load(run / f"rl_model_{steps}_steps.zip")
        assert checkpoint.num_timesteps == steps
    # --save-freq also checkpoints the offline phase (MICRO's 20 updates, fewer than 150: its end only)
    assert DiffSubgoal.load(run / "rl_model_pretrain_20_updates.zip").pretrain_progress == (20, 20)
    assert (run / "best_model.zip").exists() and (run / "replay_buffer.pkl").exists()


def test_monitor_files_have_a_success_column_for_plot_train(trained):
    """rl-zoo3's ``plot_train -y success`` reads the ``is_success`` column of the Monitor files."""
    from stable_baselines3.common.monitor import load_results

    frame = load_results(str(trained["run"]))
    assert "is_success" in frame.columns and len(frame) >= 2
    assert set(frame["is_success"].astype(bool).unique()) <= {True, False}


def test_enjoy_runs_the_trained_model(trained, capsys):
    from sb3_diffsubgoal import zoo

    zoo.main(["enjoy", "--env", ENV_ID, "-f", str(trained["logs"]), "--no-render", "-n", "50"])
    output = capsys.readouterr().out
    assert "Mean episode length" in output and "Success rate:" in output
    zoo.main(["enjoy", "--env", ENV_ID, "-f", str(trained["logs"]), "--no-render", "-n", "20", "--load-checkpoint", "150"])
    assert "rl_model_150_steps.zip" in capsys.readouterr().out


def test_enjoy_without_replay_buffer_class_in_the_config(trained, tmp_path, capsys):
    # rl-zoo3 passes the env to load() only when the config names a HerReplayBuffer: without it, load has no env
    from sb3_diffsubgoal import zoo

    logs = tmp_path / "logs"
    shutil.copytree(trained["logs"], logs)
    config_path = logs / "diffsubgoal" / f"{ENV_ID}_1" / ENV_ID / "config.yml"
    config = yaml.load(config_path.read_text(), Loader=yaml.UnsafeLoader)
    del config["replay_buffer_class"]
    config_path.write_text(yaml.dump(config))
    zoo.main(["enjoy", "--env", ENV_ID, "-f", str(logs), "--no-render", "-n", "20"])
    assert "Loading" in capsys.readouterr().out


def test_continue_training_reloads_the_replay_buffer(trained, capsys):
    from sb3_diffsubgoal import zoo

    first = trained["run"] / f"{ENV_ID}.zip"
    arguments = ["--env", ENV_ID, "-conf", trained["config"], "-f", str(trained["logs"]), "--seed", "1", "-n", "200"]
    zoo.main(["train", *arguments, "-i", str(first), "--save-replay-buffer"])
    assert "Loading replay buffer" in capsys.readouterr().out
    second = trained["logs"] / "diffsubgoal" / f"{ENV_ID}_2"
    model = DiffSubgoal.load(second / f"{ENV_ID}.zip", env=make_goal_env(ENV_ID, **TINY_SECTION["env_kwargs"]))
    assert model._pretrained and model.num_timesteps == 200  # rl-zoo3 restarts the step counter
    model.load_replay_buffer(second / "replay_buffer.pkl")
    store = model.replay_buffer.trajectories
    assert store.n_trajectories > store.n_online_trajectories  # the offline trajectories came back
    assert model.replay_buffer.size() >= 300  # the first run's transitions too


def pretrain_checkpoints(run: Path) -> dict[int, tuple[int, int]]:
    """The offline-phase checkpoints of a zoo run folder: ``{updates in the name: the model's pretrain_progress}``."""
    found = {}
    for path in run.glob("rl_model_pretrain_*_updates.zip"):
        updates = int(path.name.removeprefix("rl_model_pretrain_").removesuffix("_updates.zip"))
        found[updates] = DiffSubgoal.load(path).pretrain_progress
    return found


def test_continue_from_an_offline_phase_checkpoint_runs_only_the_updates_left(cache_dir, tmp_path):
    """``-i rl_model_pretrain_<n>_updates.zip`` (a run cut while pretraining) does the updates after n, then goes online."""
    from sb3_diffsubgoal import zoo

    config = write_yaml(tmp_path / "tiny.yml", TINY_SECTION)
    logs = tmp_path / "logs"
    arguments = ["--env", ENV_ID, "-conf", config, "-f", str(logs), "--seed", "0", "-n", "100", "-params", "pretrain_steps:40"]
    zoo.main(["train", *arguments, "--save-freq", "15"])
    first = logs / "diffsubgoal" / f"{ENV_ID}_1"
    assert pretrain_checkpoints(first) == {15: (15, 40), 30: (30, 40), 40: (40, 40)}

    zoo.main(["train", *arguments, "--save-freq", "10", "-i", str(first / "rl_model_pretrain_15_updates.zip")])
    second = logs / "diffsubgoal" / f"{ENV_ID}_2"
    # From 15 updates on: saves at 20, 30 and the end (a second phase from 0 would also save at 10)
    assert pretrain_checkpoints(second) == {20: (20, 40), 30: (30, 40), 40: (40, 40)}
    model = DiffSubgoal.load(second / f"{ENV_ID}.zip")
    assert model.pretrain_progress == (40, 40) and model.num_timesteps == 100


def test_docs_list_every_packaged_section():
    from sb3_diffsubgoal import zoo

    with open(zoo.default_config_path()) as file:
        sections = yaml.safe_load(file)
    docs = (REPO / "docs" / "rl_zoo.md").read_text()
    assert [env_id for env_id in sections if f"| `{env_id}` |" not in docs] == []


@pytest.mark.slow
def test_every_packaged_section_trains_briefly(cache_dir):
    from sb3_diffsubgoal import zoo

    with open(zoo.default_config_path()) as file:
        sections = yaml.safe_load(file)
    assert set(sections) == {
        "PointMaze_UMaze-v3",
        "PointMaze_Medium-v3",
        "PointMaze_Large-v3",
        "PointMaze_Ultra-v3",
        "FetchReach-v4",
        "FetchPickAndPlace-v4",
        "SawyerReach-v0",
        "SawyerReach-v1",
        "FrankaKitchenGoal-v1",
        "AntMaze_UMaze-v5",
        "AntMaze_Medium-v5",
        "AntMaze_Large-v5",
        "AntMaze_Ultra-v5",
    }
    names = {"dict": dict, "DiffSubgoalHerReplayBuffer": DiffSubgoalHerReplayBuffer}
    for env_id, section in sections.items():
        assert section["policy"] == "MultiInputPolicy" and section["n_timesteps"] > 0
        expected_k = 15 if env_id.startswith(("Fetch", "Sawyer")) else 50 if env_id == "AntMaze_Ultra-v5" else 25
        assert section["subgoal_steps"] == expected_k  # ALGORITHM.md section 4
        assert section["pretrain_batch_size"] == 256 and section["learning_starts"] == 1000
        assert section["value_net_arch"] == section["subgoal_net_arch"] == [256, 256]
        assert eval(section["policy_kwargs"], names) == {"net_arch": [256, 256]}
        if env_id.startswith("PointMaze"):
            assert section["env_kwargs"] == {"continuing_task": False}
        if env_id.startswith("AntMaze"):
            assert section["env_kwargs"] == {"continuing_task": False, "include_cfrc_ext_in_observation": False}
        source_env, n_steps, seed = parse_dataset_source(section["offline_dataset"])
        assert source_env == env_id and n_steps >= 100_000
        goals = source_goal_conversion(section["offline_dataset"])
        small_data = dataset_source(env_id, 500, seed) + (f"&goals={goals}" if goals else "")
        kwargs = {key: value for key, value in section.items() if key not in ZOO_KEYS | {"policy"}}
        kwargs = {
            key: eval(value, names) if key in ("policy_kwargs", "replay_buffer_class") else value
            for key, value in kwargs.items()
        }
        kwargs.update(tiny_overrides(), offline_dataset=small_data)  # small data, same generator and goals
        # every section trains briefly: short episodes so that HER can sample after learning_starts=100
        env = make_goal_env(env_id, **section.get("env_kwargs", {}), max_episode_steps=50)
        if "env_wrapper" in section:  # rl-zoo3 imports it by its dotted name
            module, _, name = section["env_wrapper"].rpartition(".")
            env = getattr(importlib.import_module(module), name)(env)
        assert (goals is not None) == ("env_wrapper" in section)  # FetchPickAndPlace: GripperInGoal and its data
        model = DiffSubgoal(section["policy"], env, seed=0, **kwargs)
        assert model.subgoal_steps == section["subgoal_steps"]
        assert model.replay_buffer_class is DiffSubgoalHerReplayBuffer
        model.learn(150)
        assert model.num_timesteps == 150 and model._pretrained
        env.close()


POSTGRES_URL_VAR = "SB3_DIFFSUBGOAL_POSTGRES_URL"  # set by .ci/run, which starts a throwaway server


@pytest.fixture(params=["sqlite", "postgresql"])
def optuna_storage(request, tmp_path):
    """An Optuna storage URL: a fresh sqlite file, or the PostgreSQL server that ``.ci/run`` starts on loopback."""
    if request.param == "sqlite":
        return f"sqlite:///{tmp_path / 'study.db'}"
    url = os.environ.get(POSTGRES_URL_VAR)
    if url is None:
        if os.environ.get("SB3_DIFFSUBGOAL_REQUIRE_POSTGRES") == "1":
            pytest.fail(f"{POSTGRES_URL_VAR} is not set but SB3_DIFFSUBGOAL_REQUIRE_POSTGRES=1")
        pytest.skip(f"no PostgreSQL server: set {POSTGRES_URL_VAR} (bash .ci/run starts one)")
    return url


@pytest.mark.slow
def test_optimize_two_processes_share_one_study(cache_dir, tmp_path, optuna_storage):
    config = write_yaml(tmp_path / "tiny.yml", TINY_SECTION)
    study_name = f"two-workers-{uuid.uuid4().hex[:8]}"  # unique, so a long-lived server never mixes runs
    command = [sys.executable, "-m", "sb3_diffsubgoal.zoo", "optimize", "--env", ENV_ID, "-conf", config]
    command += ["-f", str(tmp_path / "logs"), "-n", "300", "--n-trials", "2", "--storage", optuna_storage]
    command += ["--study-name", study_name, "--sampler", "random", "--pruner", "none", "--n-evaluations", "1"]
    command += ["--eval-episodes", "2", "--no-optim-plots"]
    # Random-sampler seeds whose first trials include a feasible configuration each (the report needs a best trial)
    workers = [
        subprocess.Popen([*command, "--seed", seed], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        for seed in ("1", "2")
    ]
    outputs = [worker.communicate(timeout=300)[0] for worker in workers]
    for worker, output in zip(workers, outputs, strict=True):
        assert worker.returncode == 0, output[-3000:]
    summaries = optuna.get_all_study_summaries(storage=optuna_storage)
    assert [summary.study_name for summary in summaries if summary.study_name == study_name] == [study_name]
    trials = optuna.load_study(study_name=study_name, storage=optuna_storage).trials  # each worker ran 2 of the 4
    finished = [trial for trial in trials if trial.state in (optuna.trial.TrialState.COMPLETE, optuna.trial.TrialState.PRUNED)]
    assert len(trials) == len(finished) == 4
    assert any(trial.state == optuna.trial.TrialState.COMPLETE for trial in trials)
