"""Analytic cases for envs.geometry: every expected value is worked out by hand in a comment."""
import math

import jax.numpy as jnp
import numpy as np
import pytest

from envs import geometry as g

INF = np.inf


def _f(x):
    return np.asarray(x, np.float64)


def _unit(angle):
    return math.cos(angle), math.sin(angle)


# ------------------------------------------------------------------------------------ circles
@pytest.mark.parametrize("origin, direction, circle, expected", [
    # from (-3, 0) along +x to the unit circle at the origin: first hit at x = -1, t = 2
    ((-3.0, 0.0), (1.0, 0.0), (0.0, 0.0, 1.0), 2.0),
    # offset chord: y = 0.6 meets x^2 + y^2 = 1 at x = -0.8, so t = 3 - 0.8 = 2.2
    ((-3.0, 0.6), (1.0, 0.0), (0.0, 0.0, 1.0), 2.2),
    # circle not at the origin, ray along -y: centre (2, 1) r 0.5, from (2, 5): t = 5 - 1.5 = 3.5
    ((2.0, 5.0), (0.0, -1.0), (2.0, 1.0, 0.5), 3.5),
    # diagonal: from (0, 0) towards (3, 4) (|.| = 5), circle at (3, 4) r 1: t = 4
    ((0.0, 0.0), (0.6, 0.8), (3.0, 4.0, 1.0), 4.0),
    # nearly tangent, just inside: y = 0.999 meets the circle at x = -sqrt(1 - 0.999^2)
    ((-3.0, 0.999), (1.0, 0.0), (0.0, 0.0, 1.0), 3.0 - math.sqrt(1 - 0.999 ** 2)),
    # miss: y = 1.001 passes above the unit circle
    ((-3.0, 1.001), (1.0, 0.0), (0.0, 0.0, 1.0), INF),
    # miss sideways: ray along +y at x = 2
    ((2.0, -5.0), (0.0, 1.0), (0.0, 0.0, 1.0), INF),
    # behind: the circle is at -x, the ray goes +x
    ((3.0, 0.0), (1.0, 0.0), (0.0, 0.0, 1.0), INF),
    # origin inside: zero range
    ((0.2, -0.3), (1.0, 0.0), (0.0, 0.0, 1.0), 0.0),
    ((0.2, -0.3), (0.0, -1.0), (0.0, 0.0, 1.0), 0.0),
])
def test_ray_circle(origin, direction, circle, expected):
    t = float(g.ray_circle(*origin, *direction, *circle))
    if expected == INF:
        assert t == INF
    else:
        assert t == pytest.approx(expected, abs=1e-5)


def test_ray_circle_exact_tangent_hits_at_the_touching_point():
    # y = 1 touches the unit circle at (0, 1): t = 3 (float64 inputs, disc exactly 0)
    t = float(g.ray_circle(_f(-3.0), _f(1.0), _f(1.0), _f(0.0), _f(0.0), _f(0.0), _f(1.0)))
    assert t == pytest.approx(3.0, abs=1e-4)


def test_ray_circle_broadcasts_over_beams():
    # 4 rays from (-3, 0) fanning out; only the two within asin(1/3) of +x hit the unit circle
    angles = np.array([0.0, 0.2, math.asin(1 / 3) + 0.01, math.pi / 2])
    t = np.asarray(g.ray_circle(-3.0, 0.0, np.cos(angles), np.sin(angles), 0.0, 0.0, 1.0))
    assert t.shape == (4,)
    assert t[0] == pytest.approx(2.0, abs=1e-5)
    # angle 0.2: t = 3 cos a - sqrt(1 - 9 sin^2 a)
    assert t[1] == pytest.approx(3 * math.cos(0.2) - math.sqrt(1 - 9 * math.sin(0.2) ** 2), abs=1e-5)
    assert np.isinf(t[2]) and np.isinf(t[3])


# -------------------------------------------------------------------------------------- boxes
def _box(bx, by, w, h, yaw):
    """geometry's box arguments from centre, full width/height and yaw (rad)."""
    return bx, by, w / 2, h / 2, math.cos(yaw), math.sin(yaw)


@pytest.mark.parametrize("origin, direction, box, expected", [
    # axis-aligned 2 x 1 box at the origin: faces x = +-1, y = +-0.5
    ((-3.0, 0.0), (1.0, 0.0), _box(0, 0, 2, 1, 0), 2.0),
    ((0.0, 4.0), (0.0, -1.0), _box(0, 0, 2, 1, 0), 3.5),
    ((3.0, 0.4), (-1.0, 0.0), _box(0, 0, 2, 1, 0), 2.0),
    # rotated 90 degrees: now faces x = +-0.5, y = +-1
    ((-3.0, 0.0), (1.0, 0.0), _box(0, 0, 2, 1, math.pi / 2), 2.5),
    ((0.0, -3.0), (0.0, 1.0), _box(0, 0, 2, 1, math.pi / 2), 2.0),
    # a unit square rotated 45 degrees is a diamond with vertices at +-sqrt(0.5) on the axes
    ((-2.0, 0.0), (1.0, 0.0), _box(0, 0, 1, 1, math.pi / 4), 2.0 - math.sqrt(0.5)),
    # same diamond (edges |x| + |y| = sqrt(0.5)), ray at y = 0.2: enters at x = 0.2 - sqrt(0.5),
    # so t = 2 + x
    ((-2.0, 0.2), (1.0, 0.0), _box(0, 0, 1, 1, math.pi / 4), 2.0 + 0.2 - math.sqrt(0.5)),
    # off-centre box at (1, 2), 1 x 0.4, yaw 30 deg, hit head-on along its own -x axis:
    # from 3 m out along the box's +x direction, the face is 0.5 m from the centre: t = 2.5
    ((1 + 3 * math.cos(math.pi / 6), 2 + 3 * math.sin(math.pi / 6)),
     (-math.cos(math.pi / 6), -math.sin(math.pi / 6)), _box(1, 2, 1, 0.4, math.pi / 6), 2.5),
    # miss above, parallel to a face
    ((-3.0, 0.6), (1.0, 0.0), _box(0, 0, 2, 1, 0), INF),
    # graze-miss past the diamond's top vertex (0, sqrt(0.5)) along +x
    ((-2.0, math.sqrt(0.5) + 1e-3), (1.0, 0.0), _box(0, 0, 1, 1, math.pi / 4), INF),
    # behind
    ((3.0, 0.0), (1.0, 0.0), _box(0, 0, 2, 1, 0), INF),
    ((0.0, -3.0), (0.0, -1.0), _box(0, 0, 2, 1, math.pi / 2), INF),
    # origin inside (also for a rotated box)
    ((0.9, 0.4), (1.0, 0.0), _box(0, 0, 2, 1, 0), 0.0),
    ((0.0, 0.9), (0.0, 1.0), _box(0, 0, 2, 1, math.pi / 2), 0.0),
])
def test_ray_box(origin, direction, box, expected):
    t = float(g.ray_box(*origin, *direction, *box))
    if expected == INF:
        assert t == INF
    else:
        assert t == pytest.approx(expected, abs=1e-5)


def test_ray_box_diagonal_ray_into_corner():
    # axis-aligned unit square at (2, 2); ray from the origin along the diagonal hits the corner
    # (1.5, 1.5): t = 1.5 sqrt(2)
    d = 1 / math.sqrt(2)
    t = float(g.ray_box(0.0, 0.0, d, d, *_box(2, 2, 1, 1, 0)))
    assert t == pytest.approx(1.5 * math.sqrt(2), abs=1e-5)


def test_ray_box_oblique_entry_through_side_face():
    # box |x| <= 1, |y| <= 0.5; ray from (-1.8, -1.5) at 45 degrees reaches y = -0.5 at
    # x = -0.8, inside the bottom face, after t = sqrt(2)
    d = 1 / math.sqrt(2)
    t = float(g.ray_box(-1.8, -1.5, d, d, *_box(0, 0, 2, 1, 0)))
    assert t == pytest.approx(math.sqrt(2), abs=1e-5)


# -------------------------------------------------------------------------------------- walls
@pytest.mark.parametrize("origin, angle, expected", [
    ((0.0, 0.0), 0.0, 3.0),
    ((0.0, 0.0), math.pi, 3.0),
    ((0.0, 0.0), math.pi / 2, 3.0),
    ((0.0, 0.0), -math.pi / 2, 3.0),
    ((1.0, -2.0), 0.0, 2.0),
    ((1.0, -2.0), -math.pi / 2, 1.0),
    # into the corner along the diagonal: 3 sqrt(2)
    ((0.0, 0.0), math.pi / 4, 3 * math.sqrt(2)),
    # 30 degrees from +x from the centre: x-wall at 3 / cos 30 = 3.4641 (y there is 1.732 < 3)
    ((0.0, 0.0), math.pi / 6, 3 / math.cos(math.pi / 6)),
    # 60 degrees: y-wall first, 3 / sin 60
    ((0.0, 0.0), math.pi / 3, 3 / math.sin(math.pi / 3)),
    # from (2.5, 2.5) at 135 degrees: y-wall hit after 0.5 / sin 45
    ((2.5, 2.5), 3 * math.pi / 4, 0.5 * math.sqrt(2)),
])
def test_ray_walls(origin, angle, expected):
    t = float(g.ray_walls(*origin, *_unit(angle), 3.0))
    assert t == pytest.approx(expected, abs=1e-5)


def test_ray_walls_exactly_axis_aligned_rays_are_finite():
    # dx = 0 or dy = 0 exactly (no division by zero, no NaN)
    t = np.asarray(g.ray_walls(0.5, -1.0, jnp.array([0.0, 0.0, 1.0, -1.0]),
                               jnp.array([1.0, -1.0, 0.0, 0.0]), 3.0))
    np.testing.assert_allclose(t, [4.0, 2.0, 2.5, 3.5], atol=1e-5)


# ----------------------------------------------------------------------------- signed distances
@pytest.mark.parametrize("p, circle, expected", [
    ((3.0, 4.0), (0.0, 0.0, 1.0), 4.0),
    ((0.0, 0.0), (0.0, 0.0, 1.0), -1.0),
    ((0.5, 0.0), (0.0, 0.0, 1.0), -0.5),
    ((1.0, 0.0), (0.0, 0.0, 1.0), 0.0),
    ((2.0, 1.0), (2.0, 3.0, 0.5), 1.5),
])
def test_sdf_circle(p, circle, expected):
    assert float(g.sdf_circle(*p, *circle)) == pytest.approx(expected, abs=1e-6)


@pytest.mark.parametrize("p, box, expected", [
    # box |x| <= 1, |y| <= 0.5
    ((3.0, 0.0), _box(0, 0, 2, 1, 0), 2.0),  # face
    ((0.0, -2.0), _box(0, 0, 2, 1, 0), 1.5),  # face
    ((4.0, 4.5), _box(0, 0, 2, 1, 0), 5.0),  # corner (1, 0.5): (3, 4) -> 5
    ((0.0, 0.0), _box(0, 0, 2, 1, 0), -0.5),  # centre: nearest face y = +-0.5
    ((0.8, 0.1), _box(0, 0, 2, 1, 0), -0.2),  # inside, nearest x face
    ((1.0, 0.2), _box(0, 0, 2, 1, 0), 0.0),  # on the boundary
    # rotated 90 deg: faces x = +-0.5, y = +-1
    ((3.0, 0.0), _box(0, 0, 2, 1, math.pi / 2), 2.5),
    ((0.0, 3.0), _box(0, 0, 2, 1, math.pi / 2), 2.0),
    # diamond (unit square at 45 deg): from (2, 0) to the vertex (sqrt(0.5), 0)
    ((2.0, 0.0), _box(0, 0, 1, 1, math.pi / 4), 2.0 - math.sqrt(0.5)),
    # diamond, point on the diagonal (1, 1): the edge x + y = sqrt(0.5) is at (2 - sqrt .5)/sqrt 2
    ((1.0, 1.0), _box(0, 0, 1, 1, math.pi / 4), (2 - math.sqrt(0.5)) / math.sqrt(2)),
    # off-centre box (1, 2) 1 x 0.4 yaw 30: a point 1 m out along its local +y axis -> 0.8
    ((1 - math.sin(math.pi / 6), 2 + math.cos(math.pi / 6)), _box(1, 2, 1, 0.4, math.pi / 6), 0.8),
])
def test_sdf_box(p, box, expected):
    assert float(g.sdf_box(*p, *box)) == pytest.approx(expected, abs=1e-6)


@pytest.mark.parametrize("p, expected", [
    ((0.0, 0.0), 3.0), ((2.5, 0.0), 0.5), ((0.0, -2.9), 0.1), ((2.0, -2.5), 0.5),
    ((3.0, 1.0), 0.0), ((3.5, 0.0), -0.5), ((-1.0, 4.0), -1.0),
])
def test_sdf_walls(p, expected):
    assert float(g.sdf_walls(*p, 3.0)) == pytest.approx(expected, abs=1e-6)


def test_sdf_broadcasts_to_a_grid():
    x, y = np.meshgrid(np.linspace(-2, 2, 5), np.linspace(-2, 2, 4))
    d = np.asarray(g.sdf_circle(x, y, 0.0, 0.0, 1.0))
    assert d.shape == (4, 5)
    np.testing.assert_allclose(d, np.hypot(x, y) - 1.0, atol=1e-6)


def test_ray_hits_where_sdf_is_zero():
    # consistency: along a rotated box's ray hit, the hit point lies on the boundary (sdf = 0)
    box = _box(0.3, -0.7, 1.3, 0.45, 0.9)
    for angle in np.linspace(-0.4, 0.4, 9):
        ox, oy = -2.5, -1.0
        dx, dy = _unit(angle)
        t = float(g.ray_box(ox, oy, dx, dy, *box))
        if np.isfinite(t):
            assert float(g.sdf_box(ox + t * dx, oy + t * dy, *box)) == pytest.approx(0.0, abs=1e-5)
