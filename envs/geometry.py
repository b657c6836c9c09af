"""Exact 2-D ray intersections and signed distances for circles, oriented boxes and the arena walls.

Every function is elementwise and broadcasts, so one call serves a single ray, the beams of one
robot ``(n_beams,)``, or a batch ``(n_envs, n_beams)``. Units are metres. Rays are unit direction
vectors ``(dx, dy)`` from an origin ``(ox, oy)``; a ray that misses returns ``inf`` and a ray whose
origin lies inside a shape returns ``0`` (a robot inside an obstacle sees it at zero range).
Signed distances are negative inside a shape.
"""
from __future__ import annotations

import jax.numpy as jnp

_TINY = 1e-12


def _nonzero(d: jnp.ndarray) -> jnp.ndarray:
    """``d`` pushed away from zero, keeping its sign, so that ``1 / d`` is finite and signed."""
    return jnp.where(d >= 0.0, jnp.maximum(d, _TINY), jnp.minimum(d, -_TINY))


def ray_circle(ox, oy, dx, dy, cx, cy, r) -> jnp.ndarray:
    """Distance (m) along the ray to the circle of centre ``(cx, cy)`` and radius ``r``."""
    mx, my = ox - cx, oy - cy
    b = mx * dx + my * dy
    c = mx * mx + my * my - r * r
    disc = b * b - c
    t = -b - jnp.sqrt(jnp.maximum(disc, 0.0))
    hit = (disc >= 0.0) & (t >= 0.0)
    return jnp.where(c <= 0.0, 0.0, jnp.where(hit, t, jnp.inf))


def _to_box_frame(px, py, bx, by, cos_b, sin_b):
    qx, qy = px - bx, py - by
    return qx * cos_b + qy * sin_b, -qx * sin_b + qy * cos_b


def ray_box(ox, oy, dx, dy, bx, by, hx, hy, cos_b, sin_b) -> jnp.ndarray:
    """Distance (m) along the ray to the box of centre ``(bx, by)``, half extents ``(hx, hy)``
    along its own axes, and orientation given by ``cos_b, sin_b`` of its yaw (slab method)."""
    lx, ly = _to_box_frame(ox, oy, bx, by, cos_b, sin_b)
    ldx = dx * cos_b + dy * sin_b
    ldy = -dx * sin_b + dy * cos_b
    inv_x, inv_y = 1.0 / _nonzero(ldx), 1.0 / _nonzero(ldy)
    tx1, tx2 = (-hx - lx) * inv_x, (hx - lx) * inv_x
    ty1, ty2 = (-hy - ly) * inv_y, (hy - ly) * inv_y
    t_near = jnp.maximum(jnp.minimum(tx1, tx2), jnp.minimum(ty1, ty2))
    t_far = jnp.minimum(jnp.maximum(tx1, tx2), jnp.maximum(ty1, ty2))
    inside = (jnp.abs(lx) <= hx) & (jnp.abs(ly) <= hy)
    hit = (t_far >= t_near) & (t_near >= 0.0)
    return jnp.where(inside, 0.0, jnp.where(hit, t_near, jnp.inf))


def ray_walls(ox, oy, dx, dy, half) -> jnp.ndarray:
    """Distance (m) from a point inside the square arena ``|x|, |y| <= half`` to its walls."""
    tx = (jnp.where(dx >= 0.0, half, -half) - ox) / _nonzero(dx)
    ty = (jnp.where(dy >= 0.0, half, -half) - oy) / _nonzero(dy)
    return jnp.maximum(jnp.minimum(tx, ty), 0.0)


def sdf_circle(px, py, cx, cy, r) -> jnp.ndarray:
    """Signed distance (m) from ``(px, py)`` to a circle's boundary; negative inside."""
    return jnp.hypot(px - cx, py - cy) - r


def sdf_box(px, py, bx, by, hx, hy, cos_b, sin_b) -> jnp.ndarray:
    """Signed distance (m) from ``(px, py)`` to an oriented box's boundary; negative inside."""
    lx, ly = _to_box_frame(px, py, bx, by, cos_b, sin_b)
    qx, qy = jnp.abs(lx) - hx, jnp.abs(ly) - hy
    outside = jnp.hypot(jnp.maximum(qx, 0.0), jnp.maximum(qy, 0.0))
    return outside + jnp.minimum(jnp.maximum(qx, qy), 0.0)


def sdf_walls(px, py, half) -> jnp.ndarray:
    """Distance (m) from ``(px, py)`` to the nearest wall face of the arena; negative outside."""
    return half - jnp.maximum(jnp.abs(px), jnp.abs(py))
