"""The robot's free space on a grid (NumPy, computed once per scene): clearance and connectivity.

A grid cell of side ``resolution`` (m) is free when the static clearance at its centre exceeds the
robot's radius; movers are ignored (they move). Free space is *connected* when every cell that a
start or goal may be drawn from (clearance >= ``clearance``) is reachable from every other through
4-connected free cells.
"""
from __future__ import annotations

import numpy as np

from envs.scene import Scene, static_clearance_on_host


def clearance_grid(scene: Scene, resolution: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
    """Cell-centre coordinates ``(n,)`` (same for x and y) and static clearance ``(n, n)`` (m),
    indexed ``[iy, ix]``."""
    half = float(scene.half)
    n = int(round(2 * half / resolution))
    centres = -half + resolution * (np.arange(n) + 0.5)
    gx, gy = np.meshgrid(centres, centres)
    return centres, static_clearance_on_host(scene, gx, gy).astype(np.float64)


def _flood(free: np.ndarray, seed: tuple[int, int]) -> np.ndarray:
    reached = np.zeros_like(free)
    reached[seed] = True
    while True:
        grown = reached.copy()
        grown[1:] |= reached[:-1]
        grown[:-1] |= reached[1:]
        grown[:, 1:] |= reached[:, :-1]
        grown[:, :-1] |= reached[:, 1:]
        grown &= free
        if (grown == reached).all():
            return reached
        reached = grown


def is_connected(scene: Scene, robot_radius: float, clearance: float,
                 resolution: float = 0.05) -> bool:
    """Whether all start/goal-valid cells of ``scene`` lie in one free component."""
    _, grid = clearance_grid(scene, resolution)
    valid = grid >= clearance
    if not valid.any():
        return False
    seed = tuple(np.argwhere(valid)[0])
    reached = _flood(grid > robot_radius, seed)
    return bool(reached[valid].all())


def _cell(centres: np.ndarray, xy: np.ndarray) -> np.ndarray:
    res = centres[1] - centres[0]
    return np.clip(np.round((xy - centres[0]) / res).astype(int), 0, len(centres) - 1)


def shortest_path_lengths(scene: Scene, starts: np.ndarray, goals: np.ndarray, robot_radius: float,
                          resolution: float = 0.05) -> np.ndarray:
    """Shortest collision-free path lengths (m) from ``starts`` (k, 2) to ``goals`` (k, 2) for a
    disc of ``robot_radius``: 8-connected grid paths through free cells (a grid path is at most
    ~8% longer than the true one, less on open ground), computed for all pairs at once by
    relaxing a distance field from each goal; ``inf`` where unreachable."""
    centres, grid = clearance_grid(scene, resolution)
    free = grid > robot_radius
    goals_ij, starts_ij = _cell(centres, np.asarray(goals)), _cell(centres, np.asarray(starts))
    k, n = len(goals_ij), len(centres)
    dist = np.full((k, n, n), np.inf)
    dist[np.arange(k), goals_ij[:, 1], goals_ij[:, 0]] = 0.0
    moves = [(dy, dx, resolution * np.hypot(dy, dx)) for dy in (-1, 0, 1) for dx in (-1, 0, 1)
             if dy or dx]
    blocked = ~free[None]
    while True:
        best = dist
        for dy, dx, cost in moves:
            best = np.minimum(best, np.roll(dist, (dy, dx), axis=(1, 2)) + cost)
        best[np.broadcast_to(blocked, best.shape)] = np.inf
        best[np.arange(k), goals_ij[:, 1], goals_ij[:, 0]] = 0.0
        if np.array_equal(best, dist):
            break
        dist = best
    return dist[np.arange(k), starts_ij[:, 1], starts_ij[:, 0]]
