"""benchmark.md's tables are the ones generated from benchmarks/results, and every result file records its provenance."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from helpers import REPO, import_benchmark_script

RESULTS = REPO / "benchmarks" / "results"
BENCHMARK_MD = REPO / "benchmark.md"


report = import_benchmark_script("report")
provenance = import_benchmark_script("provenance")


def result_blocks() -> list[tuple[str, dict | None]]:
    """(label, provenance block) of every result: one per file, or one per entry of the dataset survey files."""
    blocks = []
    for path in sorted(RESULTS.glob("*.json")):
        data = json.loads(path.read_text())
        is_entries = "provenance" not in data and all(isinstance(v, dict) and "env" in v for v in data.values())
        if is_entries:
            blocks += [(f"{path.name}[{key}]", entry.get("provenance")) for key, entry in data.items()]
        else:
            blocks.append((path.name, data.get("provenance")))
    return blocks


def test_benchmark_md_tables_are_generated_from_the_result_files():
    current = BENCHMARK_MD.read_text()
    text, problems = report.render(current, report.sections(str(RESULTS)))
    assert problems == []
    assert text == current, "benchmark.md's tables differ from the result files: run python benchmarks/report.py --write"


def test_benchmark_md_has_the_main_tables():
    names = {match.group("name") for match in report.MARKER.finditer(BENCHMARK_MD.read_text())}
    assert {
        "runs",
        "commands",
        "pointmaze_umaze",
        "pointmaze_medium",
        "sawyerreach",
        "paper_envs_sawyerreach",
        "paper_envs_fetchreach",
        "paper_envs_runs",
        "timing",
        "pretrain_timing",
        "learning_unchanged",
    } <= names


def test_a_hand_edited_number_is_caught():
    current = BENCHMARK_MD.read_text()
    body = next(m for m in report.MARKER.finditer(current) if m.group("name") == "pointmaze_umaze")
    number = re.search(r"\d\.\d\d", body.group("body"))
    start = body.start("body") + number.start()
    edited = current[:start] + ("0.00" if number.group() != "0.00" else "0.01") + current[start + 4 :]
    text, problems = report.render(edited, report.sections(str(RESULTS)))
    assert problems == []
    assert text != edited and text == current


def test_every_result_has_a_provenance_block():
    blocks = result_blocks()
    assert len(blocks) >= 20  # 11 training runs, 18 survey entries when this test was written
    for label, block in blocks:
        assert block is not None, f"{label} has no provenance block"
        missing = [key for key in provenance.REQUIRED_KEYS if key not in block]
        assert not missing, f"{label}: provenance lacks {missing}"
        assert re.fullmatch(r"[0-9a-f]{40}", block["commit"] or ""), f"{label}: commit {block['commit']!r}"
        assert block["recorded"] in ("at run time", "reconstructed from git history"), label
        if block["recorded"] == "at run time":
            assert block["command"] and block["date_utc"] and block["hostname"], label
        else:  # honest about what is not known
            assert block["command"] is None and block["date_utc"] is None and block["hostname"] is None, label


def test_provenance_records_code_command_and_machine():
    block = provenance.provenance(["python", "benchmarks/x.py", "--note", "two words"], other_load="nothing else")
    assert set(provenance.REQUIRED_KEYS) <= set(block)
    assert block["command"] == "python benchmarks/x.py --note 'two words'"
    assert block["recorded"] == "at run time" and block["other_load"] == "nothing else"
    assert block["cpu_count"] >= 1 and block["date_utc"].endswith("+00:00")
    assert block["versions"]["torch"] and block["versions"]["stable_baselines3"] and block["versions"]["gymnasium"]
    if block["commit"] is not None:  # a git checkout
        assert re.fullmatch(r"[0-9a-f]{40}", block["commit"]) and isinstance(block["dirty"], bool)
    json.dumps(block)
    assert provenance.provenance("python x.py")["command"] == "python x.py"


def test_other_load_defaults_to_the_environment(monkeypatch):
    monkeypatch.setenv(provenance.OTHER_LOAD_ENV, "two other runs")
    assert provenance.provenance("x")["other_load"] == "two other runs"
    monkeypatch.delenv(provenance.OTHER_LOAD_ENV)
    assert provenance.provenance("x")["other_load"] == "not stated"


def test_provenance_refuses_a_package_from_another_checkout(monkeypatch):
    """A worktree's script with the package of another checkout (an editable install elsewhere) would record the
    worktree's commit for code that is not it: refused before the run, naming both places."""
    import sb3_diffsubgoal

    assert Path(sb3_diffsubgoal.__file__).resolve().parent == REPO / "sb3_diffsubgoal"
    provenance.check_package_is_this_checkout()  # the test run's own package: accepted
    monkeypatch.setattr(provenance, "_package_location", lambda: "/elsewhere/main/sb3_diffsubgoal")
    with pytest.raises(RuntimeError, match=r"imported from /elsewhere/main/sb3_diffsubgoal.*PYTHONPATH="):
        provenance.provenance("python benchmarks/train.py")


def test_report_flags_results_whose_package_came_from_another_checkout():
    run = {"recorded": "at run time", "commit": "a" * 40, "date_utc": "d", "cpu_count": 2, "other_load": "none"}
    same = {**run, "cwd": "/w/wt-A", "command": "python benchmarks/train.py --seed 0",
            "sb3_diffsubgoal_imported_from": "/w/wt-A/sb3_diffsubgoal"}  # fmt: skip
    absolute_script = {**same, "cwd": "/w/main", "command": "python /w/wt-A/benchmarks/train.py"}
    other = {**same, "sb3_diffsubgoal_imported_from": "/w/main/sb3_diffsubgoal"}
    assert report.package_elsewhere(same) is None and report.package_elsewhere(absolute_script) is None
    assert report.package_elsewhere(run) is None  # not recorded: nothing to say
    assert report.package_elsewhere(other) == "/w/main/sb3_diffsubgoal"
    assert "scripts only: package imported from /w/main/sb3_diffsubgoal" in report.provenance_cell(other)
    assert "scripts only" not in report.provenance_cell(same)


def test_write_json_refuses_results_without_provenance(tmp_path):
    with pytest.raises(ValueError, match="provenance"):
        provenance.write_json(tmp_path / "r.json", {"x": 1})
    out = provenance.write_json(tmp_path / "sub" / "r.json", {"x": 1, "provenance": {"commit": None}})
    assert json.loads(out.read_text())["x"] == 1


def test_other_result_files_get_their_tables_and_markers_are_checked(tmp_path):
    block = provenance.provenance("python benchmarks/timing.py")
    files = {
        "timing_PointMaze_UMaze-v3.json": {
            "sac_her": {"ms_per_step": 39.0, "all_ms": [37.8, 43.6, 39.0]},
            "diffsubgoal": {"ms_per_step": 64.4, "all_ms": [67.2, 64.4, 55.8]},
            "ratio_diffsubgoal_over_sac_her": 64.4 / 39.0,
        },
        "rnd_ablation.json": {
            "env": "PointMaze_UMaze-v3",
            "runs": [
                {"rnd_coef": c, "seed": s, "curve": [{"steps": 3000, "success_rate": 0.1 * s + c}]}
                for c in (0.0, 0.1)
                for s in (0, 1)
            ],
        },
        "quickstart.json": {
            "quickstart_args": {
                "env": "PointMaze_UMaze-v3",
                "dataset_steps": 200_000,
                "pretrain_steps": 5000,
                "steps": 10_000,
                "eval_episodes": 50,
            },
            "success_rate": 0.5,
            "wall_seconds": 480.4,
        },
        "subgoal_validity_PointMaze_UMaze-v3.json": {
            "env": "PointMaze_UMaze-v3",
            "n": 500,
            "subgoals_in_free_cells": 0.5,
            "median_distance_state_to_subgoal": 0.8,
            "median_distance_state_to_goal": 1.8,
            "args": {"model": "diffsubgoal_quickstart/diffsubgoal_model.zip"},
        },
    }
    for name, data in files.items():
        provenance.write_json(tmp_path / name, {**data, "provenance": block})
    generated = report.sections(str(tmp_path))
    assert {"timing", "rnd_ablation", "quickstart", "subgoal_validity"} <= set(generated)
    assert "| ratio | 1.65x | |" in generated["timing"]
    assert "8 min 0 s" in generated["quickstart"] and "| 0.50 |" in generated["quickstart"]
    assert "**mean 0.1**" in generated["rnd_ablation"]
    row = "| `diffsubgoal_quickstart/diffsubgoal_model.zip` | PointMaze_UMaze-v3 | 500 | 50.0% |"
    assert row in generated["subgoal_validity"]
    markdown = "a\n<!-- table:timing -->\nold\n<!-- /table -->\n<!-- table:nothing -->\nx\n<!-- /table -->\n"
    text, problems = report.render(markdown, generated)
    assert "| ratio | 1.65x | |" in text and "old" not in text
    assert any("table:nothing has no result files" in problem for problem in problems)
    assert any("table quickstart" in problem for problem in problems)


def test_steps_to_and_ratio_follow_the_protocol():
    steps = np.array([1000, 2000, 3000])
    # (0.4 + 1 + 1) / 3 is 0.7999999999999999 in floats: it still reaches 80 %
    ours = np.array([[0.0, 0.4, 1.0], [0.2, 1.0, 1.0], [0.1, 1.0, 1.0]])
    never = np.zeros((3, 3))
    late = np.array([[0.0, 0.0, 0.9]] * 3)
    assert report.steps_to(steps, ours, 0.8) == "2k"
    assert report.steps_to(steps, never, 0.8) == "> 3k"
    assert report.ratio_to_reference(steps, ours, (steps, late), 0.8) == f"{2000 / 3000:.2f}"
    assert report.ratio_to_reference(steps, ours, (steps, never), 0.8) == f"< {2000 / 3000:.2f}"  # < ours / budget
    assert report.ratio_to_reference(steps, never, (steps, late), 0.8) == "> 1.00"
    assert report.ratio_to_reference(steps, never, (steps, never), 0.8) == "n/a"


def write_run(
    folder: Path,
    algo: str,
    seed: int,
    finals: list[float],
    tag: str = "",
    env: str = "PointMaze_Large-v3",
    tasks_completed: list[float] | None = None,
    **extra_args,
) -> None:
    """A result file of train.py's layout, evaluated every 2000 steps with success ``finals`` (and the kitchen's
    ``tasks_completed`` where given), with ``extra_args``."""
    args = {"steps": 2000 * len(finals), "eval_freq": 2000, "pretrain_steps": 10_000, "subgoal_steps": 25, **extra_args}
    args.update(tag=tag, dataset_steps=1000)
    curve = [{"steps": 2000 * (i + 1), "success_rate": value} for i, value in enumerate(finals)]
    for point, tasks in zip(curve, tasks_completed or [], strict=False):
        point["tasks_completed"] = tasks
    block = provenance.provenance("python benchmarks/train.py")
    data = {"algo": algo, "env": env, "seed": seed, "args": args, "curve": curve, "provenance": block}
    data.update(seconds_per_step_online=0.02, pretrain_seconds=1.0)
    provenance.write_json(folder / f"{env}_{algo}_seed{seed}{tag}.json", data)


def test_a_study_spans_folders_and_keeps_to_its_algorithm(tmp_path):
    """``pretrain_large`` compares DiffSubgoal runs by ``pretrain_steps`` across two folders; other algorithms stay out."""
    write_run(tmp_path / "pointmaze_large", "diffsubgoal", 0, [0.2, 0.4])
    write_run(tmp_path / "pointmaze_large", "diffsubgoal", 1, [0.4, 0.6])
    write_run(tmp_path / "pointmaze_large", "sac_her", 0, [0.0, 0.1])  # same pretrain_steps argument, another algorithm
    write_run(tmp_path / "pointmaze_large_pretrain", "diffsubgoal", 1, [0.5, 0.9], tag="_pre40k", pretrain_steps=40_000)
    variants = report.STUDIES["pretrain_large"].load(str(tmp_path))["PointMaze_Large-v3"]
    assert {value: [run["seed"] for run in runs] for value, runs in variants.items()} == {10_000: [0, 1], 40_000: [1]}
    table = report.sections(str(tmp_path))["pretrain_large"]
    assert "| PointMaze_Large-v3 | `10000` | 2 | 2k: 0.30 ± 1.27; 4k: 0.50 ± 1.27 |" in table
    assert "| PointMaze_Large-v3 | `40000` | 1 | 2k: 0.50; 4k: 0.90 | 0.90 (seed 1) | 4k |" in table
    assert "sac_her" not in table


def test_a_comparison_keeps_two_variants_of_one_algorithm_apart(tmp_path):
    """Two result tags of one algorithm in a comparison folder are two rows and two curves, not one average; an
    algorithm with one tag keeps its plain entry (its colour, SAC+HER the reference of the ratios)."""
    folder = tmp_path / "fetchpickandplace"
    env = "FetchPickAndPlace-v4"
    for seed in (0, 1):
        write_run(folder, "diffsubgoal", seed, [0.0, 0.0], tag="_normalized", env=env)
        write_run(folder, "diffsubgoal", seed, [0.2, 0.6], tag="_gripper_in_goal", env=env)
        write_run(folder, "sac_her", seed, [0.0, 0.5], env=env)
    table = report.sections(str(tmp_path))["pick_and_place_fetchpickandplace"].splitlines()
    assert [line.split(" | ")[0] for line in table[2:]] == [
        "| DiffSubgoal (gripper_in_goal)",
        "| DiffSubgoal (normalized)",
        "| SB3 SAC+HER",
    ]
    assert table[2].startswith("| DiffSubgoal (gripper_in_goal) | 2 | 2k: 0.20 ± 0.00; 4k: 0.60 ± 0.00 | 4k (1.00) |")
    assert table[3].startswith("| DiffSubgoal (normalized) | 2 | 2k: 0.00 ± 0.00; 4k: 0.00 ± 0.00 | > 4k (> 1.00) |")
    split = report.split_by_tag(report.load_results(str(folder))[env])
    assert sorted(split) == ["DiffSubgoal (gripper_in_goal)", "DiffSubgoal (normalized)", "sac_her"]


def test_the_kitchen_comparison_has_a_table_and_a_figure_of_the_tasks_done(tmp_path):
    """Where the evaluations recorded ``tasks_completed`` (the kitchen), the comparison gets its table and curves too;
    an algorithm whose runs did not record it is left out of that table, not shown as 0."""
    results, env = tmp_path / "results", "FrankaKitchenGoal-v1"
    write_run(results / "kitchen", "diffsubgoal", 0, [0.0, 0.0], env=env, tasks_completed=[0.5, 1.5])
    write_run(results / "kitchen", "diffsubgoal", 1, [0.0, 0.0], env=env, tasks_completed=[0.5, 0.5])
    write_run(results / "kitchen", "sac_her", 0, [0.0, 0.0], env=env, tasks_completed=[0.0, 0.25])
    write_run(results / "kitchen", "sac", 0, [0.0, 0.0], env=env)  # from before train.py recorded it
    generated = report.sections(str(results))
    assert "kitchen_frankakitchengoal" in generated
    table = generated["kitchen_frankakitchengoal_tasks_completed"].splitlines()
    assert table[2] == "| DiffSubgoal | 2 | 2k: 0.50 ± 0.00; 4k: 1.00 ± 6.35 |"
    assert table[3] == "| SB3 SAC+HER | 1 | 2k: 0.00; 4k: 0.25 |" and len(table) == 4
    drawn = {Path(path).name for path in report.draw_figures(str(results), str(tmp_path / "figures"))}
    assert {f"{env}_kitchen.png", f"{env}_kitchen_tasks_completed.png"} <= drawn


def test_a_run_from_before_the_studied_argument_existed_counts_at_its_old_value(tmp_path):
    """``antmaze_scale_sac_her``: a run without ``action_scale`` in its args (train.py before the argument) is a
    full-torque run, not left out and not an error."""
    env = "AntMaze_UMaze-v5"
    write_run(tmp_path / "antmaze_scale", "sac_her", 0, [0.02, 0.02], env=env)  # no action_scale recorded
    write_run(tmp_path / "antmaze_scale", "sac_her", 0, [0.0, 0.0], tag="_scale0.6", env=env, action_scale=0.6)
    write_run(tmp_path / "antmaze_scale", "diffsubgoal", 0, [0.1, 0.2], tag="_scale0.6", env=env, action_scale=0.6)
    variants = report.STUDIES["antmaze_scale_sac_her"].load(str(tmp_path))[env]
    assert {value: [run["algo"] for run in runs] for value, runs in variants.items()} == {1.0: ["sac_her"], 0.6: ["sac_her"]}


def test_the_k_ablation_is_drawn_from_its_k_tagged_cells(tmp_path):
    """Only the ``_k<N>`` cells of the ablations study go into the success-vs-k figure, keyed by their subgoal_steps."""
    folder = tmp_path / "ablations_medium"
    for seed, (five, hundred) in enumerate([(0.1, 0.5), (0.3, 0.7)]):
        write_run(folder, "diffsubgoal", seed, [five / 2, five], tag="_k5", env="PointMaze_Medium-v3", subgoal_steps=5)
        write_run(folder, "diffsubgoal", seed, [0.4, hundred], tag="_k100", env="PointMaze_Medium-v3", subgoal_steps=100)
        write_run(folder, "diffsubgoal", seed, [0.9, 0.9], tag="_no_subgoals", env="PointMaze_Medium-v3")
    variants = report.STUDIES["ablations_medium"].load(str(tmp_path))["PointMaze_Medium-v3"]
    by_k = report.subgoal_step_runs(variants)
    assert list(by_k) == [5, 100]
    assert [run["curve"][-1]["success_rate"] for run in by_k[5]] == [0.1, 0.3]
    path = report.plot_subgoal_steps("PointMaze_Medium-v3", by_k, str(tmp_path / "k.png"))
    assert Path(path).stat().st_size > 10_000
    # A tag that names another k than the run's arguments is refused
    write_run(folder, "diffsubgoal", 0, [0.1, 0.2], tag="_k50", env="PointMaze_Medium-v3", subgoal_steps=15)
    variants = report.STUDIES["ablations_medium"].load(str(tmp_path))["PointMaze_Medium-v3"]
    with pytest.raises(ValueError, match="tag '_k50' names subgoal_steps=50"):
        report.subgoal_step_runs(variants)


def test_a_reference_tag_joins_the_k_ablation_at_its_own_subgoal_steps(tmp_path):
    """A study's ``k_reference`` (a copied cell of another grid, tag without ``_k<N>``) is the point at its k."""
    folder = tmp_path / "ablations_fetchreach_tuned"
    for seed in (0, 1):
        write_run(folder, "diffsubgoal", seed, [0.4, 1.0], tag="_k5", env="FetchReach-v4", subgoal_steps=5)
        write_run(folder, "diffsubgoal", seed, [0.3, 0.9], tag="_tuned", env="FetchReach-v4", subgoal_steps=15)
    write_run(folder, "diffsubgoal", 0, [0.0, 0.0], tag="_no_guidance", env="FetchReach-v4", subgoal_steps=15)
    variants = report.Study(("ablations_fetchreach_tuned",), "tag", "diffsubgoal").load(str(tmp_path))["FetchReach-v4"]
    assert list(report.subgoal_step_runs(variants)) == [5]
    by_k = report.subgoal_step_runs(variants, reference="_tuned")
    assert list(by_k) == [5, 15] and [run["curve"][-1]["success_rate"] for run in by_k[15]] == [0.9, 0.9]
    # A reference whose runs disagree on k is refused, and so is one at a k that a _k<N> tag has already
    write_run(folder, "diffsubgoal", 2, [0.3, 0.9], tag="_tuned", env="FetchReach-v4", subgoal_steps=25)
    variants = report.Study(("ablations_fetchreach_tuned",), "tag", "diffsubgoal").load(str(tmp_path))["FetchReach-v4"]
    with pytest.raises(ValueError, match="several subgoal_steps: \\[15, 25\\]"):
        report.subgoal_step_runs(variants, reference="_tuned")
    with pytest.raises(ValueError, match="two tags of the k-ablation have subgoal_steps=15"):
        report.subgoal_step_runs({**variants, "_tuned": variants["_tuned"][:2], "_k15": variants["_tuned"][:2]}, "_tuned")


def test_the_ablation_table_lists_every_planned_variant(tmp_path):
    """Variants of the ablations grid without result files are rows saying "not run"; seeds are counted against the plan."""
    folder = tmp_path / "ablations_medium"
    for seed in (0, 1):
        write_run(folder, "diffsubgoal", seed, [0.4, 0.8], tag="_k25", env="PointMaze_Medium-v3", subgoal_steps=25)
    table = report.sections(str(tmp_path))["ablations_medium"]
    assert "| PointMaze_Medium-v3 | `_k25` | 2 of 5 | 2k: 0.40 ± 0.00; 4k: 0.80 ± 0.00 |" in table
    assert "| PointMaze_Medium-v3 | `_k5` | 0 of 5 | not run | - | - |" in table
    assert "| PointMaze_Medium-v3 | `_unsuccess_6_6` | 0 of 5 | not run | - | - |" in table
    tags = [row.split("`")[1] for row in table.split("\n\n")[0].splitlines()[2:]]
    assert len(tags) == 14  # every variant of benchmarks/grid.py's ablations_medium, in natural order
    assert [tag for tag in tags if tag.startswith("_k")] == ["_k5", "_k15", "_k25", "_k50", "_k100"]


def test_the_overview_compares_the_best_rows_at_the_budget_both_reached(tmp_path):
    """The overview takes the largest budget that a DiffSubgoal row and a SAC+HER row both reached with all their
    seeds, picks each kind's best row there (success, then 80 % sooner), keeps SAC+HER+RND among the other methods,
    and leaves out a row without an evaluation at that budget."""
    folder = tmp_path / "pointmaze_large"
    for seed in (0, 1):
        write_run(folder, "diffsubgoal", seed, [0.5, 0.9, 0.9])
        write_run(folder, "diffsubgoal", seed, [0.9, 0.9, 0.9], tag="_k50")  # as good at 4k, and 80 % sooner
        write_run(folder, "sac_her", seed, [0.1, 0.3 + 0.2 * seed, 0.9][: 3 - seed])  # seed 1 stopped at 4k: the budget
        write_run(folder, "sac_her_rnd", seed, [0.2, 0.6])
        write_run(folder, "gcsl", seed, [0.3])  # no evaluation at 4k
    row = report.table_overview(str(tmp_path)).splitlines()[2]
    assert row == (
        "| PointMaze_Large-v3 | `benchmarks/results/pointmaze_large` | 4k | DiffSubgoal (k50): 0.90 ± 0.00 (2 seeds; 80 % at"
        " 2k) | SB3 SAC+HER: 0.40 ± 1.27 (2 seeds; 80 % at > 4k) | SB3 SAC+HER+RND: 0.60 ± 0.00 (2 seeds; 80 % at > 4k) |"
    )


def test_the_ablations_are_paired_seed_by_seed_with_their_reference(tmp_path):
    """The paired table subtracts the reference's success on the same seed at the same evaluation: a seed the
    reference lacks is left out, an interval is starred only from 3 seeds, the one-goal-cell variants pair with each
    other and not with k = 25, and two runs of one seed are refused."""
    folder = tmp_path / "ablations_medium"
    medium = {"env": "PointMaze_Medium-v3"}
    for seed, (reference, variant) in enumerate([(0.8, 0.5), (0.9, 0.7), (0.7, 0.4), (None, 0.1)]):
        if reference is not None:
            write_run(folder, "diffsubgoal", seed, [0.5, reference], tag="_k25", **medium)
        write_run(folder, "diffsubgoal", seed, [0.5, variant], tag="_no_guidance", **medium)
    for seed, (goal, unsuccess) in enumerate([(1.0, 0.3), (0.9, 0.5)]):
        write_run(folder, "diffsubgoal", seed, [goal, goal], tag="_goal_6_6", **medium)
        write_run(folder, "diffsubgoal", seed, [unsuccess, unsuccess], tag="_unsuccess_6_6", **medium)
    table = report.sections(str(tmp_path))["ablations_medium_paired"]
    rows = table.splitlines()[2:]
    assert rows == [  # differences -0.3, -0.2, -0.3: mean -0.27, t(2) 4.30 x standard error 0.033 = 0.14
        "| PointMaze_Medium-v3 | `_no_guidance` | `_k25` | 3 | 2k: +0.00 ± 0.00; 4k: -0.27 ± 0.14* |"
        " -0.30 (seed 0), -0.20 (seed 1), -0.30 (seed 2) |",
        "| PointMaze_Medium-v3 | `_unsuccess_6_6` | `_goal_6_6` | 2 | 2k: -0.55 ± 1.91; 4k: -0.55 ± 1.91 |"
        " -0.70 (seed 0), -0.40 (seed 1) |",
    ]  # no row for the reference, nor for goal_6_6 (paired with none); seed 3 of no_guidance has no k = 25 twin

    (folder / "PointMaze_Medium-v3_diffsubgoal_seed0_no_guidance.json").rename(folder / "copy_of_seed0_no_guidance.json")
    write_run(folder, "diffsubgoal", 0, [0.5, 0.5], tag="_no_guidance", **medium)
    with pytest.raises(ValueError, match="the variant has several runs of one seed"):
        report.sections(str(tmp_path))


def test_figures_are_drawn_for_every_study(tmp_path):
    """``report.py --figures`` over studies keyed by a number (pretrain_steps) and by tag (the ablations, with k)."""
    results = tmp_path / "results"
    write_run(results / "pointmaze_large", "diffsubgoal", 0, [0.2, 0.4])
    write_run(results / "pointmaze_large_pretrain", "diffsubgoal", 0, [0.5, 0.9], tag="_pre40k", pretrain_steps=40_000)
    for k in (5, 25):
        write_run(results / "ablations_medium", "diffsubgoal", 0, [0.3, 0.6], tag=f"_k{k}", env="PointMaze_Medium-v3",
                  subgoal_steps=k)  # fmt: skip
    write_run(results / "ablations_medium", "diffsubgoal", 0, [0.3, 0.4], tag="_no_guidance", env="PointMaze_Medium-v3")
    write_run(results / "ablations_medium", "diffsubgoal", 0, [0.3, 0.4], tag="_mini", env="PointMaze_Medium-v3")
    figures = tmp_path / "figures"
    command = [sys.executable, str(REPO / "benchmarks" / "report.py"), "--results", str(results), "--figures", str(figures)]
    done = subprocess.run(command, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    drawn = {path.name for path in figures.glob("*.png")}
    ablations = {f"PointMaze_Medium-v3_ablations_medium_{name}.png" for name in ("k", "switches", "data")}
    assert {name for name in drawn if "ablations" in name} == ablations  # unsuccess, rnd: under two of their curves
    assert {"PointMaze_Large-v3_pretrain_large.png", "PointMaze_Large-v3_maze.png"} <= drawn
    # the ablations' figures: the reference and the variants present, in the study's order
    groups = report.STUDIES["ablations_medium"].figure_groups(report.STUDIES["ablations_medium"].load(str(results))[
        "PointMaze_Medium-v3"])  # fmt: skip
    assert {name: list(labelled) for name, labelled in groups.items()} == {
        "switches": ["k25", "no_guidance"], "data": ["k25", "mini"]}  # fmt: skip


def test_the_oracle_table_spans_runs_with_and_without_oracles():
    """A run that tried fewer high levels (``subgoal_oracle.py --cells-ahead`` with none) gets n/a in the others."""
    ranking = {"spearman_all_pairs": 0.5, "spearman_pairs_within_5_cells": 0.4, "mean_value_by_cell_distance": {"0": -1.0}}
    common = {"env": "PointMaze_Ultra-v3", "seed": 0, "model_steps": 50_000, "episodes": 50, "value_ranking": ranking}
    common["args"] = {"model": "/runs/checkpoints/PointMaze_Ultra-v3_diffsubgoal_seed0/model.zip"}
    with_oracle = {**common, "pretrain_steps": 40_000, "success": {"learned": 0.28, "env_goal": 0.26, "oracle_1_cells": 1.0}}
    learned_only = {**common, "pretrain_steps": 60_000, "success": {"learned": 0.4, "env_goal": 0.26}}
    for results in ([with_oracle, learned_only], [learned_only, with_oracle]):
        header, _, *rows = report.table_subgoal_oracle(results).splitlines()
        assert "| learned | env_goal | oracle_1_cells |" in header
        (row_60k,) = [row for row in rows if "| 60000 |" in row]
        assert "| 0.40 | 0.26 | n/a |" in row_60k


def test_the_ant_flips_table_reads_ant_flips_files():
    """``ant_flips.py``'s files: a row per model; a model whose ant never flipped says so; not read as training runs."""
    common = {"env": "AntMaze_UMaze-v5", "model_algo": "diffsubgoal", "seed": 0, "model_steps": 75_000, "episodes": [{}] * 50}
    common["args"] = {"model": "/runs/checkpoints/AntMaze_UMaze-v5_diffsubgoal_seed0/model.zip"}
    shares = {"success_rate": 0.0, "episodes_flipped_at_end": 0.72, "share_of_steps_flipped": 0.65}
    shares.update(
        median_metres_from_start=1.6, mean_abs_action=0.8, training_steps={"share_flipped": 0.5, "online_transitions": 75_000}
    )
    flips = {**common, **shares, "episodes_with_a_flip": 0.74, "median_first_flip_step": 60.0}
    never = {**common, **shares, "episodes_with_a_flip": 0.0, "median_first_flip_step": None}
    never.update(episodes_flipped_at_end=0.0, share_of_steps_flipped=0.0, training_steps=None, action_scale=0.6)
    _, _, row, row_never = report.table_ant_flips([flips, never]).splitlines()
    assert (  # a file from before --action-scale existed: full torque
        "model.zip` | 1 | DiffSubgoal | AntMaze_UMaze-v5 | 0 | 75,000 | 50 | 0.00 | 0.74 | 0.72 | 60 | 0.65 | 0.80 | 1.6 |"
        " 0.50 of 75,000 |" in row
    )
    assert "model.zip` | 0.6 | DiffSubgoal |" in row_never
    assert "| 0.00 | 0.00 | 0.00 | none | 0.00 | 0.80 | 1.6 | not measured | - / - |" in row_never
    flips["flips_per_1000_upright_steps"], flips["training_steps"]["flips_per_1000_upright_steps"] = 4.25, 1.5
    assert "| 0.50 of 75,000 | 4.2 / 1.5 |" in report.table_ant_flips([flips]).splitlines()[2]
    # the guidance table: a row only for files whose buffer held guidance rewards
    paid = {"upright_steps": 0.028, "flips": 0.077, "10_steps_before_a_flip": 0.1, "flipped_steps": -0.041}
    flips["training_steps"]["guidance_reward"] = {**paid, "rows_with_a_reward": 75_000}
    rows = report.table_guidance_around_flips([flips, never]).splitlines()[2:]
    model = "`checkpoints/AntMaze_UMaze-v5_diffsubgoal_seed0/model.zip`"
    assert rows == [f"| {model} | 1 | 75,000 | +0.028 | +0.077 | +0.100 | -0.041 | 75,000 |"]


def test_the_object_motion_table_reads_object_motion_files():
    """``object_motion.py``'s files: a row per model, DiffSubgoal's first; "-" for a model without subgoals."""
    common = {"env": "FetchPickAndPlace-v4", "seed": 1, "model_steps": 40_000, "episodes": [{}] * 50, "met_at_reset": 0.04}
    common.update(success_rate=0.06, episodes_object_moved=0.3, episodes_object_lifted=0.1)
    common["median_closest_gripper_to_object"] = 0.0512
    sac = {**common, "model_algo": "sac_her_zoo_recipe_normalized", "share_of_steps_subgoal_met": None}
    diffsubgoal = {**common, "model_algo": "diffsubgoal", "share_of_steps_subgoal_met": 0.9, "median_subgoal_distance": 0.012}
    _, _, first, second = report.table_object_motion([{**sac, "median_subgoal_distance": None}, diffsubgoal]).splitlines()
    assert first.startswith("| DiffSubgoal | FetchPickAndPlace-v4 | 1 | 40,000 | 50 | 0.06 | 0.04 | 0.30 | 0.10 | 5.1")
    assert "| 5.1 | 0.90 | 1.2 | - |" in first  # a file from before the gripper's share existed
    assert second.startswith("| SB3 SAC+HER, rl-zoo3's FetchReach recipe (VecNormalize, 2x256) | FetchPickAndPlace-v4 | 1 |")
    assert "| 5.1 | - | - | - |" in second
    gripper_goal = {**diffsubgoal, "share_of_steps_subgoal_gripper_nearer": 0.37}
    assert "| 5.1 | 0.90 | 1.2 | 0.37 |" in report.table_object_motion([gripper_goal]).splitlines()[2]


def test_the_kitchen_tasks_table_has_a_row_per_model_and_one_for_its_data():
    def counts(done: float) -> dict:
        share = {"episodes_done_at_end": done, "episodes_done_at_any_step": 0.5, "episodes_object_moved": 0.75}
        return {"mean_tasks_done_at_end": done, "median_largest_arm_joint_travel": 1.25,
                "per_task": {"microwave": share, "kettle": share}}  # fmt: skip

    result = {"env": "FrankaKitchenGoal-v1", "model_algo": "diffsubgoal", "seed": 0, "model_steps": 50_000,
              "subgoal_steps": 25, "episodes": [{}] * 50, **counts(0.0),
              "dataset": {"episodes": 357, **counts(0.25)}}  # fmt: skip
    pretrained = {**result, "model_steps": 0, "subgoal_steps": 50}  # another model of the same seed: its data once
    header, _, model, data, other = report.table_kitchen_tasks([pretrained, result]).splitlines()
    assert "| microwave: done at end / at any step / object moved | kettle: done at end" in header
    assert model.startswith("| DiffSubgoal | 0 | 25 | 50,000 | 50 | 0.00 | 1.25 | 0.00 / 0.50 / 0.75 | 0.00 / 0.50 / 0.75 |")
    assert data.startswith("| its prior data | 0 | - | - | 357 | 0.25 | 1.25 | 0.25 / 0.50 / 0.75 |")
    assert other.startswith("| DiffSubgoal | 0 | 50 | 0 | 50 | 0.00 |")
    assert report.table_kitchen_tasks([{**result, "dataset": None}]).count("\n") == 2
    radius = {**result, "goal_threshold": 0.1}  # a model with its own goal-reached radius says so in its k column
    assert (
        report.table_kitchen_tasks([radius])
        .splitlines()[2]
        .startswith("| DiffSubgoal | 0 | 25, reached: L2 <= 0.1 | 50,000 |")
    )
    assert report.subgoal_settings({"subgoal_steps": None}) == "-"  # SAC's files
    arm = {**radius, "provenance": {"command": "python kitchen_tasks.py --model m.zip --gripper-in-goal"}}
    assert report.subgoal_settings(arm) == "25, reached: L2 <= 0.1, end effector in goal"


def test_the_kitchen_subgoals_table_has_a_row_per_subgoal_model_and_one_for_its_data_targets():
    def shares(met: float) -> dict:
        return {"share_met_already": met, "share_at_goal": 0.0, "share_asks_to_move": {"microwave": 0.0, "kettle": 0.072}}

    result = {"model_algo": "diffsubgoal", "seed": 1, "model_steps": 50_000, "subgoal_steps": 25,
              "subgoals": shares(0.973), "dataset": {"episodes": 358, "subgoals": shares(0.882)}}  # fmt: skip
    sac_her = {"model_algo": "sac_her", "seed": 0, "model_steps": 50_000, "subgoal_steps": None, "subgoals": None}
    later = {**result, "model_steps": 60_000}  # its data's row is not repeated
    header, _, model, data, later_row = report.table_kitchen_subgoals([sac_her, later, result]).splitlines()
    assert later_row.startswith("| DiffSubgoal | 1 | 25 | env's | 60,000 |")
    assert header.endswith("| steps whose subgoal moves the microwave | steps whose subgoal moves the kettle |")
    assert model == "| DiffSubgoal | 1 | 25 | env's | 50,000 | 0.973 | - | 0.000 | 0.000 | 0.072 |"
    assert data == "| its prior data, the state k steps ahead | 1 | 25 | env's | - | 0.882 | - | 0.000 | 0.000 | 0.072 |"
    # a model with its own goal-reached radius: that test's share, and its data's row again (other test, same data)
    radius = {**result, "goal_threshold": 0.1, "subgoals": {**shares(0.973), "share_met_by_goal_threshold": 0.5},
              "dataset": {"subgoals": {**shares(0.882), "share_met_by_goal_threshold": 0.49}}}  # fmt: skip
    rows = report.table_kitchen_subgoals([result, radius]).splitlines()[2:]
    assert rows[2] == "| DiffSubgoal | 1 | 25 | L2 <= 0.1 | 50,000 | 0.973 | 0.500 | 0.000 | 0.000 | 0.072 |"
    assert rows[3].startswith("| its prior data, the state k steps ahead | 1 | 25 | L2 <= 0.1 | - | 0.882 | 0.490 |")
    assert report.table_kitchen_subgoals([sac_her]).count("\n") == 1  # the header only


def test_the_kitchen_values_table_has_a_row_per_file_with_v_over_its_data():
    by_done = {"0": {"states": 51027, "mean": -53.37}, "1": {"states": 44172, "mean": -50.41}}
    by_change = {"stay": {"pairs": 88270, "mean": 0.55}, "rise": {"pairs": 9748, "mean": 1.484}}
    values = {"value_by_tasks_done": by_done, "advantage_by_change": by_change}
    result = {"model_algo": "diffsubgoal", "seed": 0, "subgoal_steps": 25, "dataset": {"values": values}}
    later = {**result, "model_steps": 50_000}  # the same V after online steps: shown once
    sac_her = {"model_algo": "sac_her", "seed": 0, "dataset": {}}
    header, _, row = report.table_kitchen_values([result, later, sac_her]).splitlines()
    assert "at 0 / 1 / 2 / 3 / 4 tasks done" in header and "fall / stay / rise (pairs)" in header
    assert (
        row == "| DiffSubgoal | 0 | 25 | -53.37 (51,027) / -50.41 (44,172) / - / - / - | - / +0.55 (88,270) / +1.48 (9,748) |"
    )


def test_the_guidance_and_approach_table_has_a_row_per_file_with_a_replay_buffer():
    bands = {"0-5 cm": {"transitions": 676, "correlation": 0.21}, ">= 20 cm": {"transitions": 12, "correlation": None}}
    paid = {"online_transitions": 40_000, "share_subgoal_met": 0.49, "correlation_with_distance_closed": bands}
    paid.update(mean_reward={"subgoal_met": 0.0177, "subgoal_not_met": -0.0018})
    paid["mean_reward_when_not_met"] = {"approaching": -0.0034, "moving_away": None}
    with_buffer = {"model_algo": "diffsubgoal", "seed": 2, "training_steps": paid}
    header, _, row = report.table_guidance_and_approach([with_buffer, {"model_algo": "sac_her", "seed": 0}]).splitlines()
    assert "gripper 0-5 cm away (transitions) |" in header and "gripper >= 20 cm away" in header
    assert row == "| DiffSubgoal | 2 | 40,000 | 0.49 | +0.0177 / -0.0018 | -0.0034 / - | +0.21 (676) | - (12) |"
