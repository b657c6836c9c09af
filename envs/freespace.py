"""The robot's free space on a grid (NumPy, computed once per scene): clearance and connectivity
(shortest paths on it: ``envs.geodesic``).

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
