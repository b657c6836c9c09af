"""The six arenas (a)-(f) of the paper, procedural ``random`` layouts, and episode pools.

Layouts (a)-(f) come from ``envs/data/scenarios.json`` (its ``_motions`` entry documents the
mover scripts). An ``open`` ``random`` layout (``random_spec``) has a configurable number of static
circles, static boxes and movers drawn uniformly; ``envs.worlds`` adds the other families and
makes the pool (connected layouts only) once, with a NumPy seed, when the env is made.

Episode pools: for each scene, ``pairs`` of (start x, y, yaw, goal x, y) that satisfy the static
clearance (>= ``clearance`` from walls and static shapes, both ends) and the minimum start-goal
distance; resets draw from this pool (one gather, no loop), and mover phases are drawn per episode
to keep movers away from both ends. With ``fixed_start`` every pair starts at the scene's fixed
start: the start-valid grid point nearest to (-2.4, -2.4), facing the arena centre, as the paper's
robot starts each episode from one place; with ``fixed_goal`` the goal is the start-valid grid point
nearest to (2.4, 2.4) (the fixed start and goal of the path-length test, Figure 8).
"""
from __future__ import annotations

import json
import math
from importlib import resources
from typing import Optional, Sequence

import numpy as np

from envs.freespace import clearance_grid
from envs.scene import Scene, static_clearance_on_host

NAMES = ("a", "b", "c", "d", "e", "f")
FIXED_START_NEAR = (-2.4, -2.4)
FIXED_GOAL_NEAR = (2.4, 2.4)


def load_specs() -> dict[str, dict]:
    """The scenario specs of ``scenarios.json`` by name."""
    text = resources.files("envs").joinpath("data/scenarios.json").read_text()
    return json.loads(text)["scenarios"]


def random_spec(rng: np.random.Generator, n_circles: int, n_boxes: int, n_movers: int,
                half: float = 3.0) -> dict:
    """One random layout in the ``scenarios.json`` format (not yet checked for connectivity)."""
    lim = half - 0.6
    circles = [[*rng.uniform(-lim, lim, 2), rng.uniform(0.15, 0.35)] for _ in range(n_circles)]
    boxes = [[*rng.uniform(-lim, lim, 2), rng.uniform(0.2, 1.0), rng.uniform(0.15, 0.6),
              rng.uniform(-90, 90)] for _ in range(n_boxes)]
    movers = []
    for _ in range(n_movers):
        common = dict(v=float(rng.uniform(0.08, 0.2)), r=float(rng.uniform(0.12, 0.18)))
        kind = rng.choice(["pingpong", "orbit", "loop"])
        if kind == "pingpong":
            a = rng.uniform(-lim, lim, 2)
            b = rng.uniform(-lim, lim, 2)
            movers.append(dict(kind="pingpong", a=a.tolist(), b=b.tolist(), phase=0.0, **common))
        elif kind == "orbit":
            radius = rng.uniform(0.6, 2.0)
            c = rng.uniform(-(lim - radius + 0.3), lim - radius + 0.3, 2) if radius < lim else np.zeros(2)
            movers.append(dict(kind="orbit", c=c.tolist(), R=float(radius * rng.choice([-1, 1])),
                               phase=0.0, **common))
        else:
            pts = rng.uniform(-lim, lim, (int(rng.integers(3, 5)), 2))
            movers.append(dict(kind="loop", pts=pts.tolist(), phase=0.0, **common))
    return {"description": "random", "static": {"circles": circles, "boxes": boxes},
            "dynamic": movers}


def nearest_valid(scene: Scene, point: Sequence[float], clearance: float) -> np.ndarray:
    """The start-valid grid cell centre nearest to ``point``."""
    centres, grid = clearance_grid(scene)
    iy, ix = np.nonzero(grid >= clearance)
    d = (centres[ix] - point[0]) ** 2 + (centres[iy] - point[1]) ** 2
    k = int(np.argmin(d))
    return np.array([centres[ix[k]], centres[iy[k]]])


def _valid_points(scene: Scene, n: int, clearance: float, rng: np.random.Generator) -> np.ndarray:
    """The points of ``n`` uniform draws over the arena with static clearance >= ``clearance``."""
    half = float(scene.half)
    pts = rng.uniform(-half + clearance, half - clearance, (n, 2))
    pts = pts[static_clearance_on_host(scene, pts[:, 0], pts[:, 1]) >= clearance]
    if len(pts) < 2:
        raise ValueError("scene has no free space for starts and goals")
    return pts


def goal_points(scene: Scene, n_goals: int, clearance: float, seed: int,
                fixed_goal: bool = False) -> np.ndarray:
    """(n_goals, 2) goal points drawn uniformly from the valid free space (the fixed goal alone
    with ``fixed_goal``): the points the pairs' goals come from when the pool has goal points."""
    if fixed_goal:
        return nearest_valid(scene, FIXED_GOAL_NEAR, clearance)[None]
    rng = np.random.default_rng((seed, 1))  # not the stream of the pairs of the same seed
    pts = _valid_points(scene, 8 * n_goals, clearance, rng)
    return pts[:n_goals] if len(pts) >= n_goals else pts[rng.integers(0, len(pts), n_goals)]


def episode_pairs(scene: Scene, n_pairs: int, clearance: float, min_goal_distance: float,
                  fixed_start: bool, seed: int, fixed_goal: bool = False,
                  goal_set: Optional[np.ndarray] = None) -> np.ndarray:
    """(n_pairs, 5) start x, y, yaw and goal x, y drawn uniformly from the valid free space; with
    ``goal_set`` (G, 2) each pair's goal is one of them at least ``min_goal_distance`` from its start."""
    rng = np.random.default_rng(seed)
    pts = _valid_points(scene, 8 * n_pairs, clearance, rng)
    if fixed_start:
        start = nearest_valid(scene, FIXED_START_NEAR, clearance)
        starts = np.tile(start, (n_pairs, 1))
        yaw = np.full(n_pairs, math.atan2(-start[1], -start[0]))
    else:
        starts = pts[rng.integers(0, len(pts), n_pairs)]
        yaw = rng.uniform(-math.pi, math.pi, n_pairs)
    goals = np.empty_like(starts)
    if fixed_goal:
        goals[:] = nearest_valid(scene, FIXED_GOAL_NEAR, clearance)
        far = np.linalg.norm(goals - starts, axis=1) >= min_goal_distance
        if not far.all():
            raise ValueError(f"the fixed goal {goals[0].tolist()} is closer than "
                             f"{min_goal_distance} m to a start")
        return np.concatenate([starts, yaw[:, None], goals], axis=1)
    candidates = pts if goal_set is None else np.asarray(goal_set)
    for i, s in enumerate(starts):
        far = candidates[np.linalg.norm(candidates - s, axis=1) >= min_goal_distance]
        if len(far) == 0:
            raise ValueError(f"no goal at least {min_goal_distance} m from start {s.tolist()}")
        goals[i] = far[rng.integers(len(far))]
    return np.concatenate([starts, yaw[:, None], goals], axis=1)
