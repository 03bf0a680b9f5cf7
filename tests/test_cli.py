import os

import numpy as np
import pytest

from sb3_diffsubgoal.cli import main
from sb3_diffsubgoal.datasets import load_dataset


def test_dataset_generate_and_inspect(tmp_path, capsys):
    output = str(tmp_path / "umaze.npz")
    main(["dataset", "generate", "PointMaze_UMaze-v3", "--steps", "1500", "--seed", "3", "--output", output])
    dataset = load_dataset(output)
    assert dataset.n_transitions == 1500
    assert dataset.actions is None
    picture = str(tmp_path / "coverage.png")
    main(["dataset", "inspect", output, "--plot", picture])
    printed = capsys.readouterr().out
    assert "1500" in printed
    assert os.path.getsize(picture) > 1000


def test_dataset_inspect_reports_bad_file(tmp_path):
    bad = tmp_path / "bad.npz"
    bad.write_text("not numpy")
    with pytest.raises(ValueError, match=r"bad\.npz"):
        main(["--debug", "dataset", "inspect", str(bad)])


@pytest.mark.slow
# a maze's chain; a robot's goal panels; AntMaze, whose env must be made like its generator's (27-D, not 105-D)
@pytest.mark.parametrize("env_id", ["PointMaze_UMaze-v3", "FetchReach-v4", "AntMaze_UMaze-v5"])
def test_quickstart_runs_end_to_end(tmp_path, capsys, env_id):
    out_dir = str(tmp_path / "quick")
    args = ["quickstart", "--steps", "400", "--dataset-steps", "3000", "--pretrain-steps", "30", "--net-width", "16"]
    main([*args, "--eval-episodes", "2", "--out-dir", out_dir, "--env", env_id])
    lines = capsys.readouterr().out.strip().splitlines()
    assert lines[-1].startswith("success rate over 2 episodes: ")
    assert os.path.exists(os.path.join(out_dir, "diffsubgoal_model.zip"))
    assert os.path.getsize(os.path.join(out_dir, "subgoal_chain.png")) > 1000


def test_dataset_corrupt_and_plot(tmp_path, capsys):
    source = str(tmp_path / "clean.npz")
    main(["dataset", "generate", "PointMaze_UMaze-v3", "--steps", "1200", "--output", source])
    fragments = str(tmp_path / "fragments.npz")
    main(["dataset", "corrupt", source, "--kind", "incomplete", "--fragment-length", "100", "-o", fragments])
    corrupted = load_dataset(fragments)
    assert corrupted.n_episodes == 12 and corrupted.n_transitions == 1200
    assert corrupted.metadata["corruption"]["kind"] == "incomplete"
    picture = str(tmp_path / "coverage.png")
    main(["dataset", "plot", fragments, "-o", picture])
    assert os.path.getsize(picture) > 1000


def test_dataset_convert_npy_folder_to_npz_and_minari(tmp_path, monkeypatch):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    folder = tmp_path / "npy"
    folder.mkdir()
    states = np.stack([np.arange(6.0), np.zeros(6), np.ones(6), np.ones(6)], axis=1)  # one 6-transition episode
    np.save(folder / "state.npy", states)
    np.save(folder / "next_state.npy", states + np.array([1.0, 0.0, 0.0, 0.0]))
    np.save(folder / "not_done.npy", np.array([1, 1, 1, 1, 1, 0]))
    output = str(tmp_path / "converted.npz")
    args = ["dataset", "convert", str(folder), "--goal-slice", "0:2", "-o", output]
    main([*args, "--minari-id", "toy/line-v0", "--env", "PointMaze_UMaze-v3"])
    converted = load_dataset(output)
    assert converted.n_episodes == 1 and converted.n_states == 7
    assert np.array_equal(converted.achieved_goal[:, 0], np.arange(7.0))
    assert load_dataset("toy/line-v0").n_states == 7


@pytest.mark.parametrize("env_id", ["SawyerReach-v0", "FrankaKitchenGoal-v1"])
def test_dataset_plot_draws_goal_histograms_outside_mazes(tmp_path, capsys, env_id):
    source = str(tmp_path / "data.npz")
    main(["dataset", "generate", env_id, "--steps", "300", "--output", source])
    picture = tmp_path / "goals.png"
    main(["dataset", "plot", source, "-o", str(picture)])
    assert "coverage picture" in capsys.readouterr().out and picture.stat().st_size > 1000


def test_errors_are_one_line_with_exit_status_1(tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["dataset", "inspect", str(tmp_path / "missing.npz")])
    assert exit_info.value.code == 1
    error = capsys.readouterr().err.strip()
    assert error.startswith("sb3-diffsubgoal: error: dataset file not found") and "\n" not in error
    with pytest.raises(FileNotFoundError):  # --debug: the exception itself, with its traceback
        main(["--debug", "dataset", "inspect", str(tmp_path / "missing.npz")])


def test_output_folder_is_checked_before_any_work(tmp_path, capsys, monkeypatch):
    import sb3_diffsubgoal.datasets as datasets

    monkeypatch.setattr(datasets, "generate_dataset", lambda *args, **kwargs: pytest.fail("generated before checking -o"))
    with pytest.raises(SystemExit):
        main(["dataset", "generate", "PointMaze_UMaze-v3", "--steps", "100", "-o", str(tmp_path / "no" / "x.npz")])
    assert "does not exist" in capsys.readouterr().err


def test_version_and_defaults_in_help(capsys):
    from sb3_diffsubgoal import __version__

    with pytest.raises(SystemExit):
        main(["--version"])
    assert capsys.readouterr().out.strip() == f"sb3-diffsubgoal {__version__}"
    with pytest.raises(SystemExit):
        main(["dataset", "generate", "--help"])
    assert "(default: 200000)" in capsys.readouterr().out
    with pytest.raises(SystemExit) as exit_info:
        main(["dataset", "convert", "x.npz", "--format", "pickle"])
    assert exit_info.value.code == 2 and "invalid choice" in capsys.readouterr().err
