"""
The scripted navigator shared by the PointMaze and AntMaze generators: random target cells and a BFS waypoint
planner over the maze grid (the maze geometry itself lives in :mod:`sb3_diffsubgoal.envs.mazes`).
"""

from __future__ import annotations

from collections import deque
from typing import Any

import numpy as np

from sb3_diffsubgoal.envs.mazes import MazeLayout

TARGET_JITTER = 0.25  # targets are drawn uniformly within +-TARGET_JITTER cells of a cell centre
_NEIGHBOURS = ((-1, 0), (1, 0), (0, -1), (0, 1))


class MazePlanner:
    """
    Waypoint planner over a gymnasium-robotics maze grid.

    For each target cell a BFS distance field is computed once (and cached, read-only); the waypoint from a cell is the
    centre of a 4-neighbour cell that is one step closer to the target, or the target itself inside the target cell.

    :param maze: The ``env.unwrapped.maze`` object of a gymnasium-robotics maze env, or a :class:`MazeLayout`.
    """

    def __init__(self, maze: Any) -> None:
        self.layout = maze if isinstance(maze, MazeLayout) else MazeLayout.from_maze(maze)
        self.maze_map = self.layout.maze_map
        self.n_rows = self.layout.n_rows
        self.n_cols = self.layout.n_cols
        self.scaling = self.layout.scaling
        self.free = self.layout.free
        self.centres = self.layout.cell_centres()
        self._distances: dict[tuple[int, int], np.ndarray] = {}
        self._waypoints: dict[tuple[int, int], np.ndarray] = {}

    @property
    def free_cells(self) -> np.ndarray:
        """(K, 2) row/column indices of the free cells."""
        return np.argwhere(self.free)

    def cell_of(self, x: float, y: float) -> tuple[int, int]:
        """
        Row/column of the cell containing a point (clamped to the grid).

        :param x: x coordinate.
        :param y: y coordinate.
        :return: ``(row, column)``.
        """
        return self.layout.xy_to_cell(x, y)

    def distance_field(self, target: tuple[int, int]) -> np.ndarray:
        """
        BFS distance (in cells) from every free cell to the target cell (cached).

        :param target: ``(row, column)`` of the target cell.
        :return: (rows, cols) read-only float array, ``inf`` for walls and unreachable cells.
        """
        target = (int(target[0]), int(target[1]))
        if target not in self._distances:
            distance = self._breadth_first_distances(target)
            distance.setflags(write=False)
            self._distances[target] = distance
        return self._distances[target]

    def _breadth_first_distances(self, target: tuple[int, int]) -> np.ndarray:
        """
        Compute the distance field of :meth:`distance_field`.

        :param target: ``(row, column)`` of the target cell.
        :return: (rows, cols) float array.
        """
        distance = np.full((self.n_rows, self.n_cols), np.inf)
        distance[target] = 0.0
        queue = deque([target])
        while queue:
            i, j = queue.popleft()
            for di, dj in _NEIGHBOURS:
                ni, nj = i + di, j + dj
                if 0 <= ni < self.n_rows and 0 <= nj < self.n_cols and self.free[ni, nj] and np.isinf(distance[ni, nj]):
                    distance[ni, nj] = distance[i, j] + 1.0
                    queue.append((ni, nj))
        return distance

    def waypoint_table(self, target: tuple[int, int]) -> np.ndarray:
        """
        Waypoint xy for every cell when heading to the target cell (cached).

        :param target: ``(row, column)`` of the target cell.
        :return: (rows, cols, 2) array; NaN where the waypoint is the target itself
            (the target cell, walls, unreachable cells).
        """
        target = (int(target[0]), int(target[1]))
        if target not in self._waypoints:
            self._waypoints[target] = self._build_waypoint_table(target)
        return self._waypoints[target]

    def _build_waypoint_table(self, target: tuple[int, int]) -> np.ndarray:
        """
        Compute the waypoint table of :meth:`waypoint_table`.

        :param target: ``(row, column)`` of the target cell.
        :return: (rows, cols, 2) array of waypoints.
        """
        distance = self.distance_field(target)
        table = np.full((self.n_rows, self.n_cols, 2), np.nan)
        for i, j in self.free_cells:
            if distance[i, j] in (0.0, np.inf):
                continue
            for di, dj in _NEIGHBOURS:
                ni, nj = i + di, j + dj
                if 0 <= ni < self.n_rows and 0 <= nj < self.n_cols and distance[ni, nj] < distance[i, j]:
                    table[i, j] = self.centres[ni, nj]
                    break
        return table

    def waypoint(self, xy: np.ndarray, target_xy: np.ndarray, target_cell: tuple[int, int]) -> np.ndarray:
        """
        Next point to steer toward.

        :param xy: Current position.
        :param target_xy: Target position.
        :param target_cell: Cell of the target.
        :return: The waypoint xy.
        """
        waypoint = self.waypoint_table(target_cell)[self.cell_of(xy[0], xy[1])]
        return target_xy if np.isnan(waypoint[0]) else waypoint


def sample_target(
    planner: MazePlanner, rng: np.random.Generator, current: tuple[int, int]
) -> tuple[np.ndarray, tuple[int, int]]:
    """
    Draw a random free target cell (different from the current one when possible) and a jittered point in it.

    :param planner: The maze planner.
    :param rng: Random number generator.
    :param current: Cell the point is in now.
    :return: Target xy and target cell.
    """
    cells = planner.free_cells
    if len(cells) > 1:
        cells = cells[np.any(cells != np.array(current), axis=1)]
    i, j = (int(v) for v in cells[rng.integers(len(cells))])
    jitter = rng.uniform(-TARGET_JITTER, TARGET_JITTER, size=2) * planner.scaling
    return planner.centres[i, j] + jitter, (i, j)
