"""The BFS planner the maze generators and the subgoal checks share."""

import numpy as np
import pytest

from sb3_diffsubgoal.datasets.generators.maze_planner import MazePlanner
from sb3_diffsubgoal.envs.mazes import require_maze_layout


@pytest.fixture(scope="module")
def planner() -> MazePlanner:
    return MazePlanner(require_maze_layout("PointMaze_UMaze-v3"))


def test_distance_field_counts_cells_around_the_wall(planner):
    # UMaze: the free cells form a U, (1, 1) -> (1, 3) along the top, (3, 1) -> (3, 3) along the bottom, joined at (2, 3)
    distance = planner.distance_field((1, 1))
    assert distance[1, 1] == 0 and distance[1, 3] == 2 and distance[2, 3] == 3 and distance[3, 1] == 6
    assert np.isinf(distance[2, 2]) and np.isinf(distance[0, 0])  # walls
    assert np.array_equal(np.isfinite(distance), planner.free)


def test_distance_field_is_cached_and_read_only(planner):
    first = planner.distance_field((3, 1))
    assert planner.distance_field((np.int64(3), np.int64(1))) is first
    with pytest.raises(ValueError, match="read-only"):
        first[1, 1] = 0.0


def test_waypoints_step_one_cell_nearer(planner):
    target = (3, 1)
    distance, table = planner.distance_field(target), planner.waypoint_table(target)
    for i, j in planner.free_cells:
        if distance[i, j] == 0:
            assert np.isnan(table[i, j]).all()
            continue
        assert distance[planner.cell_of(*table[i, j])] == distance[i, j] - 1
