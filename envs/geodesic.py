"""Geodesic distance to a goal on the robot's free space: a potential that knows the way round walls.

A Euclidean potential (``reward='potential'``) pays for every step toward the goal, so the detour
to a gap in a wall costs reward first and pays only later; the shortest-path distance pays for it
at once. One field per (scene, goal point) is computed on the host when the env is made:

- the grid: cell centres every ``RESOLUTION`` m; a cell is free when its static clearance exceeds
  the robot's radius (movers are ignored: they move), as in ``envs.freespace``;
- free cells: the shortest 8-connected grid path (m) to the goal's cell, by Dijkstra
  (``scipy.sparse.csgraph``); a grid path is at most ~8% longer than the true one;
- blocked cells: the distance of the nearest free cell plus the way to it (``scipy.ndimage``), so
  a bilinear read at any pose the robot can hold is finite and continuous, and a wall's cells take
  the value of the robot's own side, not of the other side;
- cells no path reaches (pockets the starts cannot reach) read ``UNREACHED`` m.

``shortest_path_lengths`` is the same search at 0.05 m, read at given starts (SPL's shortest
paths). ``read`` gives the bilinear distance and its gradient at a point in jitted code: the direction of
the shortest path is minus the gradient (``reward='geodesic'`` measures its heading term from it).
"""
from __future__ import annotations

import numpy as np
import jax.numpy as jnp
from scipy import ndimage, sparse
from scipy.sparse import csgraph

from envs.freespace import clearance_grid
from envs.scene import Scene

RESOLUTION = 0.1
"""Grid step (m): a 0.40 m gap leaves its 0.21 m robot a 0.19 m wide strip, at least one cell."""
UNREACHED = 50.0
"""The distance (m) of cells no path reaches: more than any path in a 6 m arena."""
_MOVES = [(dy, dx) for dy in (-1, 0, 1) for dx in (-1, 0, 1) if dy or dx]


def grid_origin(half: float) -> float:
    """The coordinate (m) of cell 0's centre on both axes of the ``RESOLUTION`` grid."""
    return -half + RESOLUTION / 2


def free_space_graph(free: np.ndarray, resolution: float) -> sparse.csr_matrix:
    """The 8-connected graph of the free cells of ``free`` (n, n) on a grid of side
    ``resolution`` (m): edge weights in metres, nodes numbered ``iy * n + ix``."""
    n = free.shape[0]
    iy, ix = np.nonzero(free)
    rows, cols, costs = [], [], []
    for dy, dx in _MOVES:
        jy, jx = iy + dy, ix + dx
        inside = (jy >= 0) & (jy < n) & (jx >= 0) & (jx < n)
        ok = inside.copy()
        ok[inside] = free[jy[inside], jx[inside]]
        rows.append(iy[ok] * n + ix[ok])
        cols.append(jy[ok] * n + jx[ok])
        costs.append(np.full(ok.sum(), resolution * np.hypot(dy, dx)))
    return sparse.csr_matrix((np.concatenate(costs), (np.concatenate(rows), np.concatenate(cols))),
                             shape=(n * n, n * n))


def _cells(centres: np.ndarray, xy, resolution: float) -> np.ndarray:
    """The (ix, iy) grid cells (k, 2) nearest to points ``xy`` (k, 2) m."""
    u = (np.asarray(xy) - centres[0]) / resolution
    return np.clip(np.round(u).astype(int), 0, len(centres) - 1)


def _path_distances(scene: Scene, goals: np.ndarray, robot_radius: float, resolution: float):
    """Cell centres (n,), free mask (n, n) and the shortest 8-connected path (m) from every cell to
    each goal (G, n, n), ``inf`` where blocked or unreached."""
    centres, grid = clearance_grid(scene, resolution)
    n = len(centres)
    free = grid > robot_radius
    cells = _cells(centres, goals, resolution)
    if not free[cells[:, 1], cells[:, 0]].all():
        raise ValueError("a goal point lies in blocked space; goals need clearance > robot radius")
    dist = csgraph.dijkstra(free_space_graph(free, resolution), indices=cells[:, 1] * n + cells[:, 0])
    return centres, free, dist.reshape(len(cells), n, n)


def distance_fields(scene: Scene, goals: np.ndarray, robot_radius: float) -> np.ndarray:
    """Geodesic distance (m) to each of ``goals`` (G, 2) from every cell of the ``RESOLUTION``
    grid: (G, n, n) float32, indexed ``[g, iy, ix]`` (see the module docstring)."""
    _, free, dist = _path_distances(scene, goals, robot_radius, RESOLUTION)
    dist = np.where(np.isfinite(dist), dist, UNREACHED)
    away, (ny, nx) = ndimage.distance_transform_edt(~free, sampling=RESOLUTION, return_indices=True)
    fields = dist[:, ny, nx] + away[None]
    return np.minimum(fields, UNREACHED).astype(np.float32)


def shortest_path_lengths(scene: Scene, starts: np.ndarray, goals: np.ndarray, robot_radius: float,
                          resolution: float = 0.05) -> np.ndarray:
    """Shortest collision-free path lengths (m) from ``starts`` (k, 2) to ``goals`` (k, 2) for a
    disc of ``robot_radius`` (the SPL of ``lt_sac.evaluation``): 8-connected grid paths through
    free cells of side ``resolution``, read at each start's cell; ``inf`` where unreachable."""
    centres, _, dist = _path_distances(scene, goals, robot_radius, resolution)
    cells = _cells(centres, starts, resolution)
    return dist[np.arange(len(cells)), cells[:, 1], cells[:, 0]]


def read(field: jnp.ndarray, xy: jnp.ndarray, origin: float) -> tuple[jnp.ndarray, jnp.ndarray]:
    """Bilinear distance (m) and its gradient (2,) (m/m) of ``field`` (n, n) at ``xy`` (2,) m;
    points beyond the outer cell centres read the border cells."""
    n = field.shape[-1]
    u = (xy - origin) / RESOLUTION
    i0 = jnp.clip(jnp.floor(u), 0, n - 2).astype(jnp.int32)
    tx, ty = jnp.clip(u - i0, 0.0, 1.0)
    ix, iy = i0
    f00, f01 = field[iy, ix], field[iy, ix + 1]
    f10, f11 = field[iy + 1, ix], field[iy + 1, ix + 1]
    distance = (1 - ty) * ((1 - tx) * f00 + tx * f01) + ty * ((1 - tx) * f10 + tx * f11)
    gradient = jnp.stack([(1 - ty) * (f01 - f00) + ty * (f11 - f10),
                          (1 - tx) * (f10 - f00) + tx * (f11 - f01)]) / RESOLUTION
    return distance, gradient
