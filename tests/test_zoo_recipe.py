"""
``benchmarks/zoo_recipe.py``: a cell run by rl-zoo3's own ``train`` becomes a result file that benchmark.md's tables
read, and the committed recipe is rl-zoo3's.
"""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from helpers import REPO, import_benchmark_script

SCRIPT = REPO / "benchmarks" / "zoo_recipe.py"
FETCH_RECIPE = REPO / "benchmarks" / "zoo" / "sac_fetchreach.yml"


def _write_evaluations(path: Path, **arrays) -> Path:
    """An ``evaluations.npz`` as SB3's EvalCallback writes it: timesteps (n,), results and ep_lengths (n, episodes)."""
    np.savez(path, **arrays)
    return path


def test_the_curve_is_the_success_mean_of_each_evaluation(tmp_path):
    path = _write_evaluations(
        tmp_path / "evaluations.npz",
        timesteps=np.array([1000, 2000]),
        results=np.array([[-50.0, -50.0, -50.0, -50.0], [-3.0, -50.0, -2.0, -1.0]]),
        ep_lengths=np.full((2, 4), 50),
        successes=np.array([[0.0, 0.0, 0.0, 0.0], [1.0, 0.0, 1.0, 1.0]]),
    )
    curve = import_benchmark_script("zoo_recipe").curve_from_evaluations(path)
    assert [point["steps"] for point in curve] == [1000, 2000]
    assert [point["success_rate"] for point in curve] == [0.0, 0.75]
    assert curve[1]["mean_return"] == pytest.approx(-14.0)


def test_evaluations_without_successes_are_refused_by_name(tmp_path):
    path = _write_evaluations(
        tmp_path / "evaluations.npz", timesteps=np.array([1000]), results=np.zeros((1, 2)), ep_lengths=np.ones((1, 2))
    )
    with pytest.raises(ValueError, match=r"evaluations\.npz.*successes"):
        import_benchmark_script("zoo_recipe").curve_from_evaluations(path)


def test_a_conf_without_the_env_is_refused_by_name(tmp_path):
    conf = tmp_path / "recipe.yml"
    conf.write_text(yaml.safe_dump({"FetchPush-v4": {"n_timesteps": 10}}))
    with pytest.raises(ValueError, match=r"recipe\.yml.*FetchReach-v4.*FetchPush-v4"):
        import_benchmark_script("zoo_recipe").recipe(str(conf), "FetchReach-v4")


def test_the_committed_fetchreach_recipe_is_rl_zoo3s():
    """benchmarks/zoo/sac_fetchreach.yml is rl-zoo3's own SAC section for FetchReach-v1, under the env's current id."""
    spec = importlib.util.find_spec("rl_zoo3")  # locates the package without importing it (the import patches gymnasium)
    zoo_file = Path(next(iter(spec.submodule_search_locations))) / "hyperparams" / "sac.yml"
    zoo_section = yaml.safe_load(zoo_file.read_text())["FetchReach-v1"]
    committed = yaml.safe_load(FETCH_RECIPE.read_text())["FetchReach-v4"]

    def normalised(section: dict) -> dict:  # the YAML strings differ in whitespace only
        return {key: "".join(value.split()) if isinstance(value, str) else value for key, value in section.items()}

    assert normalised(committed) == normalised(zoo_section)


@pytest.mark.slow
def test_a_short_zoo_run_becomes_a_result_file(tmp_path):
    """rl-zoo3's train runs the recipe (a 600-step budget, tiny buffer) and its two evaluations reach the result."""
    conf = tmp_path / "tiny.yml"
    section = yaml.safe_load(FETCH_RECIPE.read_text())["FetchReach-v4"]
    conf.write_text(yaml.safe_dump({"FetchReach-v4": {**section, "buffer_size": 2000, "learning_starts": 200}}))
    output = tmp_path / "result.json"
    subprocess.run(
        [sys.executable, str(SCRIPT), "--name", "sac_her_zoo_recipe", "--algo", "sac", "--env", "FetchReach-v4",
         "--conf", str(conf), "--steps", "600", "--eval-freq", "300", "--eval-episodes", "2",
         "--log-folder", str(tmp_path / "logs"), "--output", str(output)],
        check=True, cwd=REPO, capture_output=True, timeout=300,
    )  # fmt: skip
    result = json.loads(output.read_text())
    assert result["algo"] == "sac_her_zoo_recipe" and result["args"]["zoo_hyperparams"]["normalize"] is True
    assert [point["steps"] for point in result["curve"]] == [300, 600]
    assert all(0.0 <= point["success_rate"] <= 1.0 for point in result["curve"])
    assert result["provenance"]["command"] and result["seconds_per_step_online"] > 0
    assert (tmp_path / "logs" / "sac" / "FetchReach-v4_1" / "evaluations.npz").exists()
