"""A top-down RGB picture of one NavEnv state, drawn with NumPy alone (Gymnasium's ``rgb_array``).

The image shows the square arena from above, x to the right and y up, with a border of wall: the
floor, the walls, static circles and boxes, the movers where they are now, every LiDAR beam of
the full-resolution scan as a ray ending in its hit point, the goal disc (radius ``goal_radius``)
and the robot disc with a line along its heading. Everything is drawn to scale, painted in that
order, so later layers cover earlier ones.
"""
from __future__ import annotations

import numpy as np

COLOURS = {
    "floor": (236, 236, 236), "wall": (64, 64, 64), "static": (118, 118, 118),
    "mover": (232, 142, 32), "ray": (247, 180, 180), "hit": (214, 32, 32),
    "goal": (40, 168, 72), "robot": (36, 92, 220),
}
"""RGB of each layer."""
WALL = 0.15
"""Thickness of the wall border drawn outside the arena's inner faces (m)."""


def pixel_of(xy: np.ndarray, half: float, size: int) -> np.ndarray:
    """(..., 2) world points (m) -> (..., 2) integer (row, column) of the pixel holding them."""
    scale = size / (2 * (half + WALL))
    col = np.floor((np.asarray(xy)[..., 0] + half + WALL) * scale)
    row = np.floor((half + WALL - np.asarray(xy)[..., 1]) * scale)
    return np.stack([row, col], axis=-1).astype(np.int64)


def top_down_image(view: dict, half: float, goal_radius: float, robot_radius: float,
                   size: int = 256) -> np.ndarray:
    """(size, size, 3) uint8 picture of ``view``, ``NavEnv.telemetry`` of one state as NumPy
    arrays, in a square arena whose inner wall faces are at x, y = +-``half`` (m)."""
    scale = size / (2 * (half + WALL))
    centres = (np.arange(size) + 0.5) / scale - (half + WALL)
    x, y = centres[None, :], -centres[:, None]  # pixel centres (m), rows from the top
    image = np.empty((size, size, 3), np.uint8)
    image[:] = COLOURS["floor"]

    def disc(cx, cy, r):
        return (x - cx) ** 2 + (y - cy) ** 2 <= r ** 2

    image[(np.abs(x) > half) | (np.abs(y) > half)] = COLOURS["wall"]
    for (cx, cy, r), active in zip(view["circles"], view["circle_active"]):
        if active:
            image[disc(cx, cy, r)] = COLOURS["static"]
    for (cx, cy, hx, hy, c, s), active in zip(view["boxes"], view["box_active"]):
        if active:
            u, v = c * (x - cx) + s * (y - cy), -s * (x - cx) + c * (y - cy)
            image[(np.abs(u) <= hx) & (np.abs(v) <= hy)] = COLOURS["static"]
    for (cx, cy, r), active in zip(view["movers"], view["mover_active"]):
        if active:
            image[disc(cx, cy, r)] = COLOURS["mover"]

    px, py, yaw = view["pose"]
    world = yaw + np.asarray(view["angles"])
    ranges = np.asarray(view["ranges"])
    direction = np.stack([np.cos(world), np.sin(world)], axis=-1)  # (n, 2)
    samples = np.linspace(0.0, 1.0, int(np.ceil(2 * ranges.max() * scale)) + 1)
    along = ranges[:, None, None] * samples[None, :, None] * direction[:, None, :]
    _paint(image, pixel_of(np.array([px, py]) + along, half, size), COLOURS["ray"])
    _paint(image, pixel_of(np.array([px, py]) + ranges[:, None] * direction, half, size),
           COLOURS["hit"])

    image[disc(*view["goal"], goal_radius)] = COLOURS["goal"]
    image[disc(px, py, robot_radius)] = COLOURS["robot"]
    nose = np.linspace(0.0, 2.5 * robot_radius, 16)[:, None] * np.array([np.cos(yaw), np.sin(yaw)])
    _paint(image, pixel_of(np.array([px, py]) + nose, half, size), COLOURS["robot"])
    return image


def _paint(image: np.ndarray, pixels: np.ndarray, colour: tuple) -> None:
    """Set the in-image pixels among ``pixels`` (..., 2) (row, column) to ``colour``."""
    rows, cols = pixels.reshape(-1, 2).T
    inside = (rows >= 0) & (rows < image.shape[0]) & (cols >= 0) & (cols < image.shape[1])
    image[rows[inside], cols[inside]] = colour
