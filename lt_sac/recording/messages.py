"""The messages of lt-sac's recordings: schemas, rounding, and one builder per Foxglove message.

Schemas: JSON messages (message encoding ``json``) with jsonschema schemas (schema encoding
``jsonschema``). The schema text is the project's own copy in ``lt_sac/schemas/``: the four
Foxglove schemas are copied unchanged (but for their ``$comment``, which carries Foxglove's
copyright line; the MIT licence text is ``lt_sac/schemas/FOXGLOVE_LICENSE.json``), the two metric
schemas are lt-sac's.

Rounding: lengths (positions, ranges, sizes) to millimetres (``DECIMALS`` = 3), quaternion
components and scan angles to ``ANGLE_DECIMALS`` = 4 (0.1 mrad), metrics to ``METRIC_DECIMALS``
= 6; non-finite metrics become ``null``.

LaserScan: every beam's range as the env reports it (a beam with no return within ``range_max``
reads ``range_max``), with ``intensities`` 1 for a return and 0 for no return
(``NO_RETURN_INTENSITY``), so that a viewer can hide the no-return beams (Foxglove's
LaserScan panel colours or filters by intensity) instead of drawing a false ring at the range
limit.
"""
from __future__ import annotations

import functools
import json
import math
from pathlib import Path
from typing import Any, Mapping

import numpy as np


SCHEMA_DIR = Path(__file__).resolve().parent.parent / "schemas"
SCHEMA_FILES = {
    "foxglove.FrameTransform": "FrameTransform.json",
    "foxglove.LaserScan": "LaserScan.json",
    "foxglove.SceneUpdate": "SceneUpdate.json",
    "foxglove.PosesInFrame": "PosesInFrame.json",
    "lt_sac.StepMetrics": "StepMetrics.json",
    "lt_sac.TrainingMetrics": "TrainingMetrics.json",
}
"""Schema name -> file in ``SCHEMA_DIR``."""
TOPICS = {
    "/tf": "foxglove.FrameTransform",
    "/scan": "foxglove.LaserScan",
    "/scene": "foxglove.SceneUpdate",
    "/trajectory": "foxglove.PosesInFrame",
    "/metrics": "lt_sac.StepMetrics",
    "/training": "lt_sac.TrainingMetrics",
}
"""Topic -> schema name of every topic lt-sac writes."""
WORLD_FRAME, ROBOT_FRAME = "world", "base_link"
DECIMALS, ANGLE_DECIMALS, METRIC_DECIMALS = 3, 4, 6
MCAP_MAGIC = b"\x89MCAP0\r\n"
NS = 1_000_000_000
HEIGHT = 0.3
"""Height (m) of the drawn walls, obstacles and robot (the sim is 2-D)."""
WALL_THICKNESS = 0.05
COLORS = {
    "walls": (0.55, 0.55, 0.6, 1.0), "static": (0.35, 0.35, 0.4, 1.0),
    "mover": (0.95, 0.55, 0.1, 1.0), "goal": (0.1, 0.8, 0.2, 0.6), "robot": (0.15, 0.4, 0.95, 1.0),
}


@functools.lru_cache(maxsize=None)
def schema_text(name: str) -> bytes:
    """The project's schema text (bytes, as written into recordings) of schema ``name``."""
    if name not in SCHEMA_FILES:
        raise ValueError(f"schema {name!r} is unknown; allowed: {', '.join(SCHEMA_FILES)}")
    return (SCHEMA_DIR / SCHEMA_FILES[name]).read_bytes()


def load_schema(name: str) -> dict:
    """The project's JSON schema ``name`` (e.g. ``"foxglove.LaserScan"``) as a dict."""
    return json.loads(schema_text(name))


def dt_ns(dt: float) -> int:
    """The control period ``dt`` (s) in whole nanoseconds."""
    return int(round(float(dt) * NS))


def stamp(time_ns: int) -> dict:
    return {"sec": int(time_ns // NS), "nsec": int(time_ns % NS)}


def rounded(x, decimals: int = DECIMALS) -> float:
    return round(float(x), decimals) + 0.0  # + 0.0: no "-0.0"


def rounded_list(a, decimals: int = DECIMALS) -> list:
    return (np.round(np.asarray(a, np.float64), decimals) + 0.0).tolist()


def json_number(x, decimals: int = METRIC_DECIMALS):
    """A JSON number (or None for a non-finite value) from a scalar."""
    v = np.asarray(x)
    if v.dtype == bool or np.issubdtype(v.dtype, np.integer):
        return int(v)
    v = float(v)
    return round(v, decimals) + 0.0 if math.isfinite(v) else None


def quaternion(yaw: float) -> dict:
    return {"x": 0.0, "y": 0.0, "z": rounded(math.sin(yaw / 2), ANGLE_DECIMALS),
            "w": rounded(math.cos(yaw / 2), ANGLE_DECIMALS)}


def pose(x: float, y: float, z: float = 0.0, yaw: float = 0.0) -> dict:
    return {"position": {"x": rounded(x), "y": rounded(y), "z": rounded(z)}, "orientation": quaternion(yaw)}


def color(name: str) -> dict:
    return dict(zip("rgba", COLORS[name]))


def dumps(msg: Any) -> bytes:
    return json.dumps(msg, separators=(",", ":"), allow_nan=False).encode()


def yaw_of(q: Mapping) -> float:
    x, y, z, w = (float(q.get(k, 0.0)) for k in "xyzw")
    return math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def entity(time_ns: int, entity_id: str, kind: str, cubes=(), cylinders=()) -> dict:
    return {"timestamp": stamp(time_ns), "frame_id": WORLD_FRAME, "id": entity_id,
            "lifetime": {"sec": 0, "nsec": 0}, "frame_locked": False,
            "metadata": [{"key": "kind", "value": kind}], "arrows": [], "cubes": list(cubes),
            "spheres": [], "cylinders": list(cylinders), "lines": [], "triangles": [], "texts": [],
            "models": []}


def cylinder(x, y, radius, color_name, height=HEIGHT) -> dict:
    return {"pose": pose(x, y, height / 2), "size": {"x": rounded(2 * radius), "y": rounded(2 * radius),
                                                      "z": rounded(height)},
            "bottom_scale": 1.0, "top_scale": 1.0, "color": color(color_name)}


def cube(x, y, sx, sy, yaw, color_name, height=HEIGHT) -> dict:
    return {"pose": pose(x, y, height / 2, yaw), "size": {"x": rounded(sx), "y": rounded(sy), "z": rounded(height)},
            "color": color(color_name)}


RETURN_INTENSITY, NO_RETURN_INTENSITY = 1.0, 0.0
SUCCESS_OUTCOME = 1
"""``envs.OUTCOMES.index("success")`` (a test checks they agree): recordings are written and read
without JAX, so this module cannot import ``envs``."""


def frame_transform(time_ns: int, x: float, y: float, yaw: float, parent: str = "",
                    child: str = "") -> dict:
    """``foxglove.FrameTransform`` of the robot pose (m, rad) from ``parent`` (default
    ``WORLD_FRAME``) to ``child`` (default ``ROBOT_FRAME``)."""
    return {"timestamp": stamp(time_ns), "parent_frame_id": parent or WORLD_FRAME,
            "child_frame_id": child or ROBOT_FRAME,
            "translation": {"x": rounded(x), "y": rounded(y), "z": 0.0}, "rotation": quaternion(yaw)}


def laser_scan(time_ns: int, ranges, angles, range_max: float) -> dict:
    """``foxglove.LaserScan`` in ``ROBOT_FRAME`` of ``ranges`` (n,) m at beam ``angles`` (n,) rad
    (evenly spaced, first to last); intensities mark the beams without a return (range
    >= ``range_max``)."""
    ranges = np.asarray(ranges, np.float64).ravel()
    angles = np.asarray(angles, np.float64).ravel()
    if len(angles) != len(ranges):
        raise ValueError(f"{len(ranges)} ranges but {len(angles)} beam angles")
    hit = ranges < range_max  # the env reports a beam without a return as exactly range_max
    return {"timestamp": stamp(time_ns), "frame_id": ROBOT_FRAME, "pose": pose(0.0, 0.0),
            "start_angle": rounded(angles[0], ANGLE_DECIMALS),
            "end_angle": rounded(angles[-1], ANGLE_DECIMALS), "ranges": rounded_list(ranges),
            "intensities": np.where(hit, RETURN_INTENSITY, NO_RETURN_INTENSITY).tolist()}


def scene_update(time_ns: int, tel: Mapping[str, np.ndarray], arena_half: float,
                 robot_radius: float, goal_radius: float) -> dict:
    """``foxglove.SceneUpdate``: a ``deletions`` ALL at ``time_ns``, then every entity of the
    telemetry ``tel`` (one env's ``NavEnv.telemetry``: ``pose``, ``goal``, ``circles``, ``boxes``,
    ``movers`` with their ``circle_active``, ``box_active``, ``mover_active`` masks): ``walls`` (4
    cubes), ``circle_<i>``, ``box_<i>``, ``mover_<i>``, ``goal`` and ``robot``, all in ``WORLD_FRAME``;
    inactive slots are left out."""
    x, y, yaw = (float(v) for v in np.asarray(tel["pose"], np.float64)[:3])
    h, w = float(tel.get("half", arena_half)), WALL_THICKNESS
    c = h + w / 2
    walls = [cube(0.0, c, 2 * (h + w), w, 0.0, "walls"), cube(0.0, -c, 2 * (h + w), w, 0.0, "walls"),
             cube(c, 0.0, w, 2 * h, 0.0, "walls"), cube(-c, 0.0, w, 2 * h, 0.0, "walls")]
    entities = [entity(time_ns, "walls", "walls", cubes=walls)]

    def active_rows(name: str, mask: str):
        arr = np.asarray(tel.get(name, np.zeros((0, 3))), np.float64)
        active = np.asarray(tel.get(mask, np.ones(len(arr), bool)), bool)
        return [(i, arr[i]) for i in range(len(arr)) if active[i]]

    for i, (cx, cy, r) in active_rows("circles", "circle_active"):
        entities.append(entity(time_ns, f"circle_{i}", "static",
                               cylinders=[cylinder(cx, cy, r, "static")]))
    for i, b in active_rows("boxes", "box_active"):
        entities.append(entity(time_ns, f"box_{i}", "static", cubes=[
            cube(b[0], b[1], 2 * b[2], 2 * b[3], math.atan2(b[5], b[4]), "static")]))
    for i, (mx, my, r) in active_rows("movers", "mover_active"):
        entities.append(entity(time_ns, f"mover_{i}", "mover",
                               cylinders=[cylinder(mx, my, r, "mover")]))
    if "goal" in tel:
        g = np.asarray(tel["goal"], np.float64)
        entities.append(entity(time_ns, "goal", "goal", cylinders=[
            cylinder(g[0], g[1], goal_radius, "goal", height=0.02)]))
    robot = cylinder(x, y, robot_radius, "robot", height=0.2)
    robot["pose"]["orientation"] = quaternion(yaw)
    entities.append(entity(time_ns, "robot", "robot", cylinders=[robot]))
    return {"deletions": [{"timestamp": stamp(time_ns), "type": 1, "id": ""}], "entities": entities}
