"""Analytic 2-D LiDAR: exact ranges from ray casts against walls, static shapes and movers.

Beam ``i`` of ``n`` points at ``2 pi (i - n // 2) / n`` (radians, counter-clockwise from the robot's
heading; ``-pi + 2 pi i / n`` for even ``n``) for a full circle, so beam ``n // 2`` looks straight
ahead for every ``n``; a partial field of view spans
``[-fov/2, fov/2]`` with both ends included. The policy sees a sparse subset (``sparse_indices``)
and only those beams are cast each step; ``cast_rays`` takes precomputed beam directions and
rotates them by the yaw, so there is no trig per ray. Obstacle slots are a Python loop over
(few, static) slots with beams as the last array axis: the layout that vectorises best on CPU.
The sensor sits at the robot's centre.
"""
from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from envs import geometry
from envs.scene import Scene


def is_full_circle(fov: float) -> bool:
    return abs(fov - 2 * math.pi) < 1e-9


def beam_angles(n_beams: int, fov: float) -> np.ndarray:
    """Angles (rad, robot frame) of the ``n_beams`` beams of a LiDAR with field of view ``fov``."""
    if is_full_circle(fov):
        return 2 * math.pi * (np.arange(n_beams) - n_beams // 2) / n_beams
    return np.linspace(-fov / 2, fov / 2, n_beams)


def sparse_indices(n_beams: int, n_sparse: int, fov: float) -> np.ndarray:
    """Indices of ``n_sparse`` evenly spaced beams out of ``n_beams``, in increasing angle; for a
    full circle the forward beam is always among them."""
    if is_full_circle(fov):
        idx = (n_beams // 2 + np.round(np.arange(n_sparse) * n_beams / n_sparse).astype(int)) % n_beams
        return np.sort(idx)
    return np.round(np.linspace(0, n_beams - 1, n_sparse)).astype(int)


def cast_rays(scene: Scene, mover_centres: jnp.ndarray, pose: jnp.ndarray, beam_cos: jnp.ndarray,
              beam_sin: jnp.ndarray, range_min: float, range_max: float) -> jnp.ndarray:
    """Ranges (m), clipped to ``[range_min, range_max]``, of the beams with robot-frame directions
    ``(beam_cos, beam_sin)`` (n,) from ``pose`` = (x, y, yaw) in ``scene`` with movers at
    ``mover_centres`` (M, 2). Returns (n,)."""
    ox, oy = pose[0], pose[1]
    cy, sy = jnp.cos(pose[2]), jnp.sin(pose[2])
    dx = beam_cos * cy - beam_sin * sy
    dy = beam_sin * cy + beam_cos * sy
    t = geometry.ray_walls(ox, oy, dx, dy, scene.half)
    for i in range(scene.circles.shape[0]):
        c = scene.circles[i]
        t = jnp.minimum(t, geometry.ray_circle(ox, oy, dx, dy, c[0], c[1], c[2]))
    for i in range(scene.boxes.shape[0]):
        b = scene.boxes[i]
        t = jnp.minimum(t, geometry.ray_box(ox, oy, dx, dy, b[0], b[1], b[2], b[3], b[4], b[5]))
    for i in range(mover_centres.shape[0]):
        m = mover_centres[i]
        t = jnp.minimum(t, geometry.ray_circle(ox, oy, dx, dy, m[0], m[1], scene.movers.radius[i]))
    return jnp.clip(t, range_min, range_max)


def add_range_noise(key: jax.Array, ranges: jnp.ndarray, sigma: float, range_min: float,
                    range_max: float) -> jnp.ndarray:
    """Gaussian range noise of standard deviation ``sigma`` (m), clipped back to the valid range."""
    noisy = ranges + sigma * jax.random.normal(key, ranges.shape, ranges.dtype)
    return jnp.clip(noisy, range_min, range_max)
