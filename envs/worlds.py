"""Procedural world families for the ``random`` pool, each with a difficulty knob in [0, 1].

Every generator draws one layout in the ``scenarios.json`` format from a NumPy ``Generator``; the
pool (``random_specs``) rejects layouts whose free space is not connected. Walls
are thin oriented boxes. Difficulty ``d`` sets, per family:

- ``open``: circles and boxes anywhere plus movers (the original ``random`` layouts; its knob is
  the counts ``random_circles``, ``random_boxes``, ``random_movers``, not ``d``);
- ``walls``: 1 + round(2 d) parallel walls across the arena (as in (c)), each with one gap (a
  second one when d < 0.5) whose width is drawn from [0.9, 1.1] m at d = 0 down to [0.40, 0.50] m
  at d = 1 (a 0.21 m robot), plus round(2 d) circles;
- ``rooms``: a cross of walls making four rooms, a doorway in each of its four arms (one arm
  closed when d > 0.5), doorway widths as ``walls``', plus round(2 d) circles in the rooms;
- ``deadends``: 1 + round(2 d) U-shaped traps (three boxes, 0.8-1.4 m, open on a random side)
  that a goal-seeking policy drives into, plus round(3 d) circles;
- ``movers``: round(2 + 4 d) movers on ping-pong, orbit and loop scripts (up to (f)'s six), faster
  with d, plus 2 - round(2 d) circles.

The knob is one number for the whole pool, or a range (lo, hi) from which each layout draws its
own ``d`` uniformly (a pool that spans easy and hard layouts); a family may have its own (e.g.
the movers at 1, the rest at 0.5). Each layout records its ``d`` as ``spec["difficulty"]`` (None
for ``open``).
"""
from __future__ import annotations

from numbers import Real
from typing import Any, Callable, Sequence

import numpy as np

from envs.freespace import is_connected
from envs.scenarios import random_spec
from envs.scene import build_scene, slots_of

HALF = 3.0
LIM = HALF - 0.6
WALL = 0.12
"""Wall thickness (m)."""


def gap_width(rng: np.random.Generator, d: float) -> float:
    """A gap or doorway width (m): [0.9, 1.1] at difficulty 0, [0.40, 0.50] at 1."""
    lo = 0.9 - 0.5 * d
    return float(rng.uniform(lo, lo + 0.2 - 0.1 * d))


def wall_with_gaps(axis: int, at: float, gaps: list[tuple[float, float]], lo: float = -HALF,
                   hi: float = HALF) -> list[list[float]]:
    """Boxes (x, y, width, height, yaw deg) of a wall along ``axis`` (0: along x at y = ``at``;
    1: along y at x = ``at``) from ``lo`` to ``hi`` with ``gaps`` ((centre, width), ...) left open."""
    edges = [lo]
    for centre, width in sorted(gaps):
        edges += [centre - width / 2, centre + width / 2]
    edges.append(hi)
    boxes = []
    for a, b in zip(edges[::2], edges[1::2]):
        if b - a > 0.05:
            mid, length = (a + b) / 2, b - a
            boxes.append([mid, at, length, WALL, 0.0] if axis == 0 else [at, mid, WALL, length, 0.0])
    return boxes


def _circles(rng: np.random.Generator, n: int) -> list[list[float]]:
    return [[*rng.uniform(-LIM, LIM, 2), rng.uniform(0.12, 0.25)] for _ in range(n)]


def _movers(rng: np.random.Generator, n: int, speed: tuple[float, float]) -> list[dict]:
    spec = random_spec(rng, 0, 0, n)["dynamic"]
    for m in spec:
        m["v"] = float(rng.uniform(*speed))
    return spec


def _layout(circles, boxes, movers, family: str) -> dict:
    return {"description": family, "static": {"circles": circles, "boxes": boxes},
            "dynamic": movers}


def walls(rng: np.random.Generator, d: float) -> dict:
    n, axis = 1 + int(round(2 * d)), int(rng.integers(2))
    positions = np.linspace(-HALF, HALF, n + 2)[1:-1] + rng.uniform(-0.3, 0.3, n)
    boxes = []
    for at in positions:
        gaps = [(float(rng.uniform(-2.2, -0.3) if d < 0.5 else rng.uniform(-2.2, 2.2)),
                 gap_width(rng, d))]
        if d < 0.5:
            gaps.append((float(rng.uniform(0.3, 2.2)), gap_width(rng, d)))
        boxes += wall_with_gaps(axis, float(at), gaps)
    return _layout(_circles(rng, int(round(2 * d))), boxes, [], "walls")


def rooms(rng: np.random.Generator, d: float) -> dict:
    cx, cy = rng.uniform(-0.8, 0.8, 2)
    closed = int(rng.integers(4)) if d > 0.5 else -1
    arms = [(0, cy, -HALF, cx), (0, cy, cx, HALF), (1, cx, -HALF, cy), (1, cx, cy, HALF)]
    boxes = []
    for k, (axis, at, lo, hi) in enumerate(arms):
        width = gap_width(rng, d)
        gaps = [] if k == closed else [(float(rng.uniform(lo + width / 2 + 0.3,
                                                          hi - width / 2 - 0.3)), width)]
        if k != closed and hi - lo < width + 0.8:  # arm too short for a door with posts: open it
            gaps = [((lo + hi) / 2, hi - lo)]
        boxes += wall_with_gaps(axis, float(at), gaps, lo, hi)
    return _layout(_circles(rng, int(round(2 * d))), boxes, [], "rooms")


def deadends(rng: np.random.Generator, d: float) -> dict:
    boxes = []
    for _ in range(1 + int(round(2 * d))):
        x, y = rng.uniform(-1.9, 1.9, 2)
        size = float(rng.uniform(0.8, 1.4))
        yaw = float(rng.choice([0.0, 90.0, 180.0, 270.0]))
        c, s = np.cos(np.deg2rad(yaw)), np.sin(np.deg2rad(yaw))
        # a U open towards +x in its own frame: the back at -size/2, two arms along x
        for lx, ly, w, h in ((-size / 2, 0.0, WALL, size), (0.0, size / 2, size, WALL),
                             (0.0, -size / 2, size, WALL)):
            boxes.append([x + c * lx - s * ly, y + s * lx + c * ly, w, h, yaw])
    return _layout(_circles(rng, int(round(3 * d))), boxes, [], "deadends")


def movers(rng: np.random.Generator, d: float) -> dict:
    return _layout(_circles(rng, 2 - int(round(2 * d))), [],
                   _movers(rng, int(round(2 + 4 * d)), (0.06 + 0.08 * d, 0.12 + 0.1 * d)), "movers")


FAMILIES: dict[str, Callable[[np.random.Generator, float], dict]] = {
    "walls": walls, "rooms": rooms, "deadends": deadends, "movers": movers}
"""The families with a difficulty knob; ``open`` is ``envs.scenarios.random_spec``."""
NAMES = ("open",) + tuple(FAMILIES)


def difficulty_range(difficulty: float | Sequence[float]) -> tuple[float, float]:
    """(lo, hi) of a difficulty given as one number (lo = hi) or a range. Raises ValueError naming
    a value outside [0, 1] or a range that is not (lo, hi) with lo <= hi."""
    pair = tuple(difficulty) if isinstance(difficulty, (tuple, list)) else (difficulty, difficulty)
    numbers = all(isinstance(x, Real) and not isinstance(x, bool) for x in pair)
    if len(pair) != 2 or not numbers or not 0 <= pair[0] <= pair[1] <= 1:
        raise ValueError(f"difficulty = {difficulty!r} must be a number in [0, 1] or a range "
                         "(lo, hi) with 0 <= lo <= hi <= 1")
    lo, hi = pair
    return float(lo), float(hi)


def family_ranges(difficulty: float | Sequence[float],
                  per_family: Sequence[tuple[str, Any]] = ()) -> dict[str, tuple[float, float]]:
    """(lo, hi) of every family with a knob: ``difficulty``'s, or the family's own from
    ``per_family`` ((family, number or range), ...). Raises ValueError naming a bad entry."""
    ranges = dict.fromkeys(FAMILIES, difficulty_range(difficulty))
    for entry in per_family:
        if not isinstance(entry, (tuple, list)) or len(entry) != 2 or entry[0] not in FAMILIES:
            raise ValueError(f"family_difficulty entry {entry!r} must be (family, difficulty) with "
                             f"family one of {', '.join(FAMILIES)}")
        ranges[entry[0]] = difficulty_range(entry[1])
    return ranges


def random_specs(n_layouts: int, families: Sequence[str], difficulty: float | Sequence[float],
                 counts: tuple[int, int, int], seed: int, robot_radius: float, clearance: float,
                 max_tries: int = 100, per_family: Sequence[tuple[str, Any]] = ()) -> list[dict]:
    """``n_layouts`` layouts with connected free space, layout i of family ``families[i %
    len(families)]`` at ``difficulty`` (a number, or a range (lo, hi) that each layout draws its
    own from; ``per_family``: some families' own, as ``family_ranges``); ``counts`` = (circles,
    boxes, movers) of an ``open`` layout. Raises ValueError naming the family that found no
    connected layout in ``max_tries`` draws."""
    unknown = sorted(set(families) - set(NAMES))
    if unknown or not families:
        raise ValueError(f"world famil(ies) {unknown or families!r} unknown; allowed: {', '.join(NAMES)}")
    ranges = family_ranges(difficulty, per_family)
    rng = np.random.default_rng(seed)
    specs = []
    for i in range(n_layouts):
        family = families[i % len(families)]
        span = ranges.get(family)  # None: open, whose knob is the counts
        # one number: no draw, so a pool of one difficulty is the pool it always was
        d = None if span is None else span[0] if span[0] == span[1] else float(rng.uniform(*span))
        for _ in range(max_tries):
            spec = random_spec(rng, *counts) if family == "open" else FAMILIES[family](rng, d)
            if is_connected(build_scene(spec, slots_of([spec])), robot_radius, clearance):
                specs.append({**spec, "difficulty": d})
                break
        else:
            raise ValueError(f"no connected {family} layout (counts {counts}, difficulty "
                             f"{span}) in {max_tries} tries; use fewer obstacles")
    return specs
