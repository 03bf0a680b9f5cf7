"""Pictures: dataset coverage and subgoal chain PNGs, the maze frame of draw_maze."""

from __future__ import annotations

import numpy as np
from helpers import ENV_ID as UMAZE

from sb3_diffsubgoal.viz import draw_maze, plot_dataset_coverage, plot_subgoal_chain


def test_plots_write_png(tmp_path, umaze_dataset):
    coverage = plot_dataset_coverage(umaze_dataset, UMAZE, tmp_path / "coverage.png", max_marks=3)
    xy = umaze_dataset.achieved_goal[:50]
    chain = plot_subgoal_chain(UMAZE, xy, xy + 0.3, np.array([0.5, 0.5]), tmp_path / "sub" / "chain.png", title="t")
    for path in (coverage, chain):
        with open(path, "rb") as handle:
            assert handle.read(8) == b"\x89PNG\r\n\x1a\n"


def test_draw_maze_frame():
    from matplotlib.figure import Figure

    ax = Figure().add_subplot()
    draw_maze(ax, [[1, 1, 1], [1, 0, 1]], scaling=2.0)
    corners = sorted((patch.get_x(), patch.get_y()) for patch in ax.patches)
    assert len(corners) == 5
    assert (-3.0, 0.0) in corners and (-1.0, -2.0) not in corners  # free cell (1, 1) has lower-left (-1, -2)
