from collections import deque

import numpy as np
import pytest

from sb3_diffsubgoal.common.wrappers import make_goal_env
from sb3_diffsubgoal.datasets import generate_dataset
from sb3_diffsubgoal.envs.mazes import maze_geometry, maze_layout
from sb3_diffsubgoal.envs.ultra import ULTRA_MAZE


def free_cells(maze_map) -> set[tuple[int, int]]:
    return {(i, j) for i, row in enumerate(maze_map) for j, cell in enumerate(row) if cell == 0}


def test_ultra_maze_is_twice_large_and_connected():
    assert (len(ULTRA_MAZE), len(ULTRA_MAZE[0])) == (12, 16)
    cells = free_cells(ULTRA_MAZE)
    start = min(cells)
    seen, queue = {start}, deque([start])
    while queue:
        i, j = queue.popleft()
        for step in ((1, 0), (-1, 0), (0, 1), (0, -1)):
            neighbour = (i + step[0], j + step[1])
            if neighbour in cells and neighbour not in seen:
                seen.add(neighbour)
                queue.append(neighbour)
    assert seen == cells


def test_ultra_envs_are_registered_goal_envs():
    env = make_goal_env("PointMaze_Ultra-v3", continuing_task=False)
    observation, _ = env.reset(seed=0)
    assert observation["observation"].shape == (4,) and env.spec.max_episode_steps == 1000
    ant = make_goal_env("AntMaze_Ultra-v5", continuing_task=False)
    assert ant.spec.max_episode_steps == 2000
    assert ant.observation_space["achieved_goal"].shape == (2,)
    ant.close()


def test_make_goal_env_gives_antmaze_the_observations_of_its_data():
    """AntMaze-v5 as the generator records it (27-D, no contact forces); the caller's kwargs win; v4 as it is."""

    def observation_shape(env_id: str, **kwargs) -> tuple[int, ...]:
        env = make_goal_env(env_id, **kwargs)
        env.close()
        return env.observation_space["observation"].shape

    assert observation_shape("AntMaze_Ultra-v5") == (27,)
    assert observation_shape("AntMaze_Ultra-v5", include_cfrc_ext_in_observation=True) == (105,)
    assert observation_shape("AntMaze_UMaze-v4") == (27,)  # its own default; gym.make would refuse the argument


def test_pointmaze_generator_covers_the_ultra_maze():
    dataset = generate_dataset("PointMaze_Ultra-v3", n_steps=20_000, seed=0, progress_bar=False)
    env = make_goal_env("PointMaze_Ultra-v3")
    maze = env.unwrapped.maze
    visited = {tuple(maze.cell_xy_to_rowcol(xy)) for xy in dataset.achieved_goal[::10]}
    assert visited <= free_cells(ULTRA_MAZE)  # never inside a wall
    assert len(visited) >= 0.6 * len(free_cells(ULTRA_MAZE)), f"{len(visited)} cells visited"
    assert np.isfinite(dataset.observation).all()


@pytest.mark.parametrize("env_id", ["PointMaze_UMaze-v3", "PointMaze_Ultra-v3", "AntMaze_UMaze-v5"])
def test_maze_layout_matches_gymnasium_robotics(env_id):
    env = make_goal_env(env_id)
    maze = env.unwrapped.maze
    layout = maze_layout(env_id)
    assert layout.maze_map == maze.maze_map
    assert maze_geometry(env_id) == (maze.map_length, maze.map_width, float(maze.maze_size_scaling))
    if env_id == "PointMaze_Ultra-v3":
        assert layout.maze_map == ULTRA_MAZE
    np.testing.assert_array_equal(layout.free, np.array(maze.maze_map) != 1)
    for row, col in [(0, 0), (1, 1), (layout.n_rows - 1, layout.n_cols - 1), (2, layout.n_cols // 2)]:
        xy = layout.cell_to_xy(row, col)
        np.testing.assert_array_equal(xy, maze.cell_rowcol_to_xy(np.array([row, col])))
        np.testing.assert_array_equal(layout.cell_centres()[row, col], xy)
        for offset in ([0.0, 0.0], [0.49, -0.49], [-0.49, 0.49]):
            assert layout.xy_to_cell(*(xy + np.array(offset) * layout.scaling)) == (row, col)
            assert tuple(maze.cell_xy_to_rowcol(xy + np.array(offset) * layout.scaling)) == (row, col)
    assert layout.xy_to_cell(-1e3, 1e3) == (0, 0)  # clamped to the grid
    assert layout.xy_to_cell(1e3, -1e3) == (layout.n_rows - 1, layout.n_cols - 1)
    env.close()


def test_maze_layout_is_none_for_other_envs():
    assert maze_layout("Pendulum-v1") is None
    with pytest.raises(ValueError, match="not a gymnasium-robotics maze env"):
        maze_geometry("Pendulum-v1")


def test_ends_at_goal_makes_mazes_end_their_episodes_and_leaves_other_envs_alone():
    """``ends_at_goal=True`` is ``continuing_task=False`` for the mazes (they continue by default) and nothing else."""
    maze = make_goal_env("PointMaze_UMaze-v3", ends_at_goal=True)
    assert maze.unwrapped.continuing_task is False
    assert make_goal_env("PointMaze_UMaze-v3").unwrapped.continuing_task is True
    assert make_goal_env("PointMaze_UMaze-v3", ends_at_goal=True, continuing_task=True).unwrapped.continuing_task is True
    fetch = make_goal_env("FetchReach-v4", ends_at_goal=True)  # no continuing_task argument: gym.make would refuse it
    plain = make_goal_env("FetchReach-v4")
    assert fetch.spec.kwargs == plain.spec.kwargs and fetch.spec.max_episode_steps == plain.spec.max_episode_steps
    for env in (maze, fetch, plain):
        env.close()
