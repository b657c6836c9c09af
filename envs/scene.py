"""A scene as padded arrays: static circles and boxes, and moving circles on closed-form scripts.

One compiled step serves every scenario because geometry is data, not Python constants. Arrays are
padded to fixed slot counts (``Slots``); a padded slot is a zero-size shape parked ``FAR`` away, so
the hot loops need no mask (its rays miss or hit beyond the LiDAR range, its clearance is huge),
while ``*_active`` says which slots are real for viewers and tests.

Motion scripts (``envs/data/scenarios.json``, ``_motions``): every mover follows a closed path parameterised by
arc length ``s`` (metres), ``s(t) = (s0 + u + v t) mod L``, where ``u`` is the per-episode random
offset. A ping-pong A<->B is the closed polyline A->B->A (``L = 2|AB|``), a loop is a closed
polyline, and an orbit is a circle of radius ``|R|`` (``R < 0`` turns clockwise).
"""
from __future__ import annotations

import math
from typing import NamedTuple, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from envs import geometry

FAR = 1.0e4
"""Where padded slots are parked (m): far outside the 3.5 m LiDAR range and any clearance test."""

KIND_POLYLINE, KIND_ORBIT = 0, 1


class Slots(NamedTuple):
    """Static padding sizes of a scene: the shapes one compiled step can hold."""

    circles: int
    boxes: int
    movers: int
    segments: int  # polyline segments per mover


class Movers(NamedTuple):
    """Moving circles, each a pytree leaf with leading axis ``movers``."""

    radius: jnp.ndarray  # (M,) m
    speed: jnp.ndarray  # (M,) m/s along the path
    kind: jnp.ndarray  # (M,) int32, KIND_POLYLINE or KIND_ORBIT
    s0: jnp.ndarray  # (M,) m, the scripted phase as arc length
    length: jnp.ndarray  # (M,) m, the closed path's length L
    seg_start: jnp.ndarray  # (M, S, 2) polyline segment starts
    seg_delta: jnp.ndarray  # (M, S, 2) segment end minus start
    seg_cum: jnp.ndarray  # (M, S) arc length at each segment's start (padding: L)
    orbit: jnp.ndarray  # (M, 4) centre x, centre y, radius |R|, direction (+1 ccw, -1 cw)
    active: jnp.ndarray  # (M,) bool


class Scene(NamedTuple):
    """Static and moving obstacles of one arena (leading axes may be batched)."""

    circles: jnp.ndarray  # (C, 3) x, y, r
    boxes: jnp.ndarray  # (B, 6) x, y, half width, half height, cos(yaw), sin(yaw)
    circle_active: jnp.ndarray  # (C,) bool
    box_active: jnp.ndarray  # (B,) bool
    movers: Movers
    half: jnp.ndarray  # () half side of the square arena, m (inner wall faces at +-half)


def slots_of(specs: Sequence[dict]) -> Slots:
    """The smallest slot counts that hold every scenario spec in ``specs``."""
    def segments(m: dict) -> int:
        return {"pingpong": 2, "orbit": 1, "loop": len(m.get("pts", ()))}[m["kind"]]

    return Slots(
        circles=max(1, max(len(s["static"]["circles"]) for s in specs)),
        boxes=max(1, max(len(s["static"]["boxes"]) for s in specs)),
        movers=max(1, max(len(s["dynamic"]) for s in specs)),
        segments=max([2] + [segments(m) for s in specs for m in s["dynamic"]]),
    )


def _polyline(points: np.ndarray, n_seg: int):
    starts = points
    ends = np.roll(points, -1, axis=0)
    delta = ends - starts
    lengths = np.linalg.norm(delta, axis=1)
    cum = np.concatenate([[0.0], np.cumsum(lengths)[:-1]])
    total = float(lengths.sum())
    pad = n_seg - len(points)
    starts = np.concatenate([starts, np.tile(points[:1], (pad, 1))])
    delta = np.concatenate([delta, np.zeros((pad, 2))])
    cum = np.concatenate([cum, np.full(pad, total)])
    return starts, delta, cum, total


def build_scene(spec: dict, slots: Slots, half: float = 3.0) -> Scene:
    """A NumPy ``Scene`` from one scenario spec (the format of ``scenarios.json``), padded to ``slots``."""
    circles = np.array(spec["static"]["circles"], dtype=np.float64).reshape(-1, 3)
    raw_boxes = np.array(spec["static"]["boxes"], dtype=np.float64).reshape(-1, 5)
    dynamic = spec["dynamic"]
    if len(circles) > slots.circles or len(raw_boxes) > slots.boxes or len(dynamic) > slots.movers:
        raise ValueError(f"scene needs more slots than {slots}")
    yaw = np.deg2rad(raw_boxes[:, 4])
    boxes = np.stack([raw_boxes[:, 0], raw_boxes[:, 1], raw_boxes[:, 2] / 2, raw_boxes[:, 3] / 2,
                      np.cos(yaw), np.sin(yaw)], axis=1)
    pad_c = np.tile([[FAR, FAR, 0.0]], (slots.circles - len(circles), 1))
    pad_b = np.tile([[FAR, FAR, 0.0, 0.0, 1.0, 0.0]], (slots.boxes - len(boxes), 1))

    m, s = slots.movers, slots.segments
    mv = dict(radius=np.zeros(m), speed=np.zeros(m), kind=np.zeros(m, np.int32), s0=np.zeros(m),
              length=np.ones(m), seg_start=np.full((m, s, 2), FAR), seg_delta=np.zeros((m, s, 2)),
              seg_cum=np.ones((m, s)), orbit=np.tile([[FAR, FAR, 1.0, 1.0]], (m, 1)),
              active=np.zeros(m, bool))
    for i, d in enumerate(dynamic):
        mv["radius"][i], mv["speed"][i], mv["active"][i] = d["r"], d["v"], True
        if d["kind"] == "orbit":
            radius, direction = abs(d["R"]), math.copysign(1.0, d["R"])
            mv["kind"][i] = KIND_ORBIT
            mv["orbit"][i] = [d["c"][0], d["c"][1], radius, direction]
            mv["length"][i] = 2 * math.pi * radius
            mv["s0"][i] = direction * d["phase"] * radius  # angle = direction * s / radius
        elif d["kind"] in ("pingpong", "loop"):
            pts = np.array([d["a"], d["b"]] if d["kind"] == "pingpong" else d["pts"], np.float64)
            start, delta, cum, total = _polyline(pts, s)
            mv["seg_start"][i], mv["seg_delta"][i], mv["seg_cum"][i] = start, delta, cum
            mv["length"][i] = total
            mv["s0"][i] = d["phase"] * total if d["kind"] == "pingpong" else d["phase"]
        else:
            raise ValueError(f"unknown motion kind {d['kind']!r}; allowed: pingpong, orbit, loop")
    return Scene(
        circles=np.concatenate([circles, pad_c]), boxes=np.concatenate([boxes, pad_b]),
        circle_active=np.arange(slots.circles) < len(circles),
        box_active=np.arange(slots.boxes) < len(boxes),
        movers=Movers(**mv), half=np.float64(half))


def stack_scenes(scenes: Sequence[Scene]) -> Scene:
    """Scenes of equal slots stacked along a new leading axis, as float32/int32/bool jnp arrays."""
    def stack(*leaves):
        arr = np.stack(leaves)
        return jnp.asarray(arr.astype(np.float32) if arr.dtype == np.float64 else arr)

    return jax.tree_util.tree_map(stack, *scenes)


def mover_positions(movers: Movers, offset: jnp.ndarray, t: jnp.ndarray) -> jnp.ndarray:
    """Centres (M, 2) of the movers at time ``t`` (s) with per-episode arc offsets ``offset`` (M,)."""
    s = jnp.mod(movers.s0 + offset + movers.speed * t, movers.length)
    seg = jnp.sum(movers.seg_cum[:, 1:] <= s[:, None], axis=1)
    start = jnp.take_along_axis(movers.seg_start, seg[:, None, None], axis=1)[:, 0]
    delta = jnp.take_along_axis(movers.seg_delta, seg[:, None, None], axis=1)[:, 0]
    cum = jnp.take_along_axis(movers.seg_cum, seg[:, None], axis=1)[:, 0]
    seg_len = jnp.maximum(jnp.linalg.norm(delta, axis=-1), 1e-9)
    on_line = start + delta * ((s - cum) / seg_len)[:, None]
    cx, cy, radius, direction = (movers.orbit[:, k] for k in range(4))
    angle = direction * s / radius
    on_orbit = jnp.stack([cx + radius * jnp.cos(angle), cy + radius * jnp.sin(angle)], axis=-1)
    pos = jnp.where((movers.kind == KIND_ORBIT)[:, None], on_orbit, on_line)
    return jnp.where(movers.active[:, None], pos, FAR)


def static_clearance(scene: Scene, px: jnp.ndarray, py: jnp.ndarray) -> jnp.ndarray:
    """Distance (m) from points ``(px, py)`` (any shape) to the nearest wall or static shape."""
    # Every slot at once, (..., C) and (..., B), then a min over slots: XLA computes the reduction
    # once, where the chain of minimums of a loop over slots was copied into each fusion reading it.
    qx, qy = jnp.asarray(px)[..., None], jnp.asarray(py)[..., None]
    c, b = scene.circles, scene.boxes
    to_circles = geometry.sdf_circle(qx, qy, c[..., 0], c[..., 1], c[..., 2])
    to_boxes = geometry.sdf_box(qx, qy, *(b[..., k] for k in range(6)))
    d = jnp.minimum(geometry.sdf_walls(px, py, scene.half),
                    jnp.min(to_circles, axis=-1, initial=jnp.inf))
    return jnp.minimum(d, jnp.min(to_boxes, axis=-1, initial=jnp.inf))


_static_clearance_jit = jax.jit(static_clearance)


def _bucket(n: int) -> int:
    """The power of two >= ``n`` (>= 1): the padded length of a host clearance call's axis."""
    return 1 << max(n - 1, 0).bit_length()


def _pad_rows(rows: np.ndarray, pad: list[float]) -> np.ndarray:
    """``rows`` (K, F) padded with rows ``pad`` to ``_bucket(K)``."""
    rows = np.asarray(rows, np.float32)
    return np.concatenate([rows, np.tile(np.float32(pad), (_bucket(len(rows)) - len(rows), 1))])


def static_clearance_on_host(scene: Scene, px: np.ndarray, py: np.ndarray) -> np.ndarray:
    """``static_clearance`` of host arrays as one compiled call (NumPy, the points' broadcast
    shape): run op by op it costs seconds when an env is built. The slots (padded as
    ``build_scene`` pads them) and the points are padded to powers of two, so the many layouts of
    a pool share a few compiles; padding changes no value (a far slot is never the nearest, each
    point is computed alone)."""
    px, py = np.broadcast_arrays(np.asarray(px, np.float32), np.asarray(py, np.float32))
    x, y = np.ravel(px), np.ravel(py)
    n = _bucket(x.size)
    padded = scene._replace(circles=_pad_rows(scene.circles, [FAR, FAR, 0.0]),
                            boxes=_pad_rows(scene.boxes, [FAR, FAR, 0.0, 0.0, 1.0, 0.0]),
                            circle_active=None, box_active=None, movers=None,
                            half=np.float32(scene.half))
    d = _static_clearance_jit(padded, np.pad(x, (0, n - x.size)), np.pad(y, (0, n - y.size)))
    return np.asarray(d)[:x.size].reshape(np.shape(px))


def mover_clearance(movers: Movers, centres: jnp.ndarray, px, py) -> jnp.ndarray:
    """Distance (m) from points ``(px, py)`` to the nearest mover surface (inf without movers);
    ``centres`` is (M, 2). A min over the mover axis, as ``static_clearance``."""
    d = geometry.sdf_circle(jnp.asarray(px)[..., None], jnp.asarray(py)[..., None],
                            centres[..., 0], centres[..., 1], movers.radius)
    return jnp.min(d, axis=-1, initial=jnp.inf)
