from collections import deque

import numpy as np

from sb3_diffsubgoal.common.wrappers import make_goal_env
from sb3_diffsubgoal.datasets import generate_dataset
from sb3_diffsubgoal.envs import ULTRA_MAZE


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


def test_pointmaze_generator_covers_the_ultra_maze():
    dataset = generate_dataset("PointMaze_Ultra-v3", n_steps=20_000, seed=0, progress_bar=False)
    env = make_goal_env("PointMaze_Ultra-v3")
    maze = env.unwrapped.maze
    visited = {tuple(maze.cell_xy_to_rowcol(xy)) for xy in dataset.achieved_goal[::10]}
    assert visited <= free_cells(ULTRA_MAZE)  # never inside a wall
    assert len(visited) >= 0.6 * len(free_cells(ULTRA_MAZE)), f"{len(visited)} cells visited"
    assert np.isfinite(dataset.observation).all()
