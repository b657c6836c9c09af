"""envs.lidar against an independent brute-force oracle: sphere tracing in NumPy float64 over
signed distances written here (not envs.geometry), on random scenes drawn by hypothesis.

Near-grazing rays are ill-conditioned (a float32 ray that grazes a circle may hit or miss it), so
the oracle marches twice, once with every shape grown by ``EPS`` and once shrunk by ``EPS``: the
first hit of the grown scene is a lower bound of the true range and that of the shrunk scene an
upper bound (growing shapes can only shorten a ray). The cast must lie in [lower - TOL,
upper + TOL]; for most rays the bracket is a few 1e-5 m wide, so this is a 1e-3 m comparison
everywhere except at grazing incidences. Both marches are written so that any shortcut they take
(an unconverged lower march, a skipped sliver in the upper one) only widens the bracket.
"""
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from envs import lidar
from envs.scene import Slots, build_scene

HALF = 3.0
RANGE_MIN, RANGE_MAX = 0.12, 3.5
EPS = 1e-5
TOL = 1e-3
N_BEAMS = 90
SLOTS = Slots(circles=4, boxes=3, movers=3, segments=2)


# ------------------------------------------------------------------------------ the oracle
def scene_sdf(shapes, px, py, grow):
    """Signed distance (float64) to the nearest wall / circle / box, every shape grown by
    ``grow`` (m; the walls move inwards by ``grow``). Positive in free space."""
    d = (HALF - np.maximum(np.abs(px), np.abs(py))) - grow
    for cx, cy, r in shapes["circles"]:
        d = np.minimum(d, np.sqrt((px - cx) ** 2 + (py - cy) ** 2) - r - grow)
    for bx, by, hx, hy, yaw in shapes["boxes"]:
        c, s = math.cos(yaw), math.sin(yaw)
        lx = (px - bx) * c + (py - by) * s
        ly = -(px - bx) * s + (py - by) * c
        qx, qy = np.abs(lx) - hx, np.abs(ly) - hy
        box = np.sqrt(np.maximum(qx, 0) ** 2 + np.maximum(qy, 0) ** 2) + np.minimum(np.maximum(qx, qy), 0)
        d = np.minimum(d, box - grow)
    return d


def march_lower(shapes, ox, oy, angles, grow, t_stop=RANGE_MAX + 0.05, hit_eps=1e-9,
                max_iter=5000):
    """Sphere tracing: a lower bound of the first hit of the (grown) scene along each ray. Each
    step is the distance to the nearest surface, so the march never passes a surface; a ray that
    has not converged after ``max_iter`` steps keeps its (still lower-bound) t. ``t_stop`` when
    nothing is hit before it. Only rays still marching are evaluated each iteration."""
    dx, dy = np.cos(angles), np.sin(angles)
    t = np.zeros(len(angles))
    active = np.arange(len(angles))
    for _ in range(max_iter):
        if active.size == 0:
            break
        f = scene_sdf(shapes, ox + t[active] * dx[active], oy + t[active] * dy[active], grow)
        f = np.maximum(f, 0.0)
        t[active] += f
        active = active[(f > hit_eps) & (t[active] < t_stop)]
    return np.minimum(t, t_stop)


def march_upper(shapes, ox, oy, angles, grow, t_stop=RANGE_MAX + 0.05, min_step=1e-3):
    """An upper bound of the first hit of the (shrunk) scene along each ray: sphere tracing with
    steps of at least ``min_step`` (so it ends within 3.55 m / min_step steps); once a step lands
    inside a shape, bisection finds the surface crossing in that last step. Skipping a sliver
    thinner than ``min_step`` can only make the bound larger, never smaller."""
    dx, dy = np.cos(angles), np.sin(angles)
    t = np.zeros(len(angles))
    result = np.full(len(angles), t_stop)
    active = np.arange(len(angles))
    prev = np.zeros(len(angles))  # t before the last step, aligned with ``active``
    sdf = lambda idx, tt: scene_sdf(shapes, ox + tt * dx[idx], oy + tt * dy[idx], grow)
    while active.size:
        f = sdf(active, t[active])
        hit = f <= 0.0
        if hit.any():  # bisect [t - last step, t] for the rays that just entered a shape
            idx = active[hit]
            lo_t, hi_t = prev[hit], t[idx]
            for _ in range(60):
                mid = 0.5 * (lo_t + hi_t)
                inside = sdf(idx, mid) <= 0.0
                hi_t = np.where(inside, mid, hi_t)
                lo_t = np.where(inside, lo_t, mid)
            result[idx] = hi_t
        go = ~hit & (t[active] < t_stop)
        active, f = active[go], f[go]
        prev = t[active].copy()
        t[active] += np.maximum(f, min_step)
    return result


def oracle_bracket(shapes, pose, angles):
    """(lower, upper) bounds of the clipped range of each beam (robot-frame ``angles``)."""
    world = pose[2] + angles
    lo = march_lower(shapes, pose[0], pose[1], world, +EPS)
    hi = march_upper(shapes, pose[0], pose[1], world, -EPS)
    return np.clip(lo, RANGE_MIN, RANGE_MAX), np.clip(hi, RANGE_MIN, RANGE_MAX)


# ------------------------------------------------------------------------------ the system
def build(shapes):
    """envs Scene (padded to SLOTS) and mover centres for an oracle scene description. Static
    circles and movers both become circles for the oracle; the envs scene keeps them apart."""
    spec = {
        "static": {"circles": [list(c) for c in shapes["static_circles"]],
                   "boxes": [[bx, by, 2 * hx, 2 * hy, math.degrees(yaw)]
                             for bx, by, hx, hy, yaw in shapes["boxes"]]},
        "dynamic": [{"kind": "pingpong", "a": [x, y], "b": [x + 1.0, y], "v": 0.1, "r": r,
                     "phase": 0.0} for x, y, r in shapes["movers"]],
    }
    scene = build_scene(spec, SLOTS)
    centres = np.full((SLOTS.movers, 2), 1.0e4)
    for i, (x, y, _) in enumerate(shapes["movers"]):
        centres[i] = (x, y)
    return jax.tree_util.tree_map(lambda a: jnp.asarray(a), scene), jnp.asarray(centres, jnp.float32)


@jax.jit
def _cast(scene, centres, pose, beam_cos, beam_sin):
    return lidar.cast_rays(scene, centres, pose, beam_cos, beam_sin, RANGE_MIN, RANGE_MAX)


def cast(shapes, pose, angles):
    scene, centres = build(shapes)
    return np.asarray(_cast(scene, centres, jnp.asarray(pose, jnp.float32),
                            jnp.asarray(np.cos(angles), jnp.float32),
                            jnp.asarray(np.sin(angles), jnp.float32)), np.float64)


# ------------------------------------------------------------------------------ strategies
coord = st.floats(-2.7, 2.7, allow_nan=False)
circle = st.tuples(coord, coord, st.floats(0.1, 0.6))
box = st.tuples(coord, coord, st.floats(0.05, 0.8), st.floats(0.05, 0.8),
                st.floats(-math.pi, math.pi))
mover = st.tuples(coord, coord, st.floats(0.1, 0.25))


@st.composite
def scenes_and_poses(draw):
    static_circles = draw(st.lists(circle, max_size=SLOTS.circles))
    boxes = draw(st.lists(box, max_size=SLOTS.boxes))
    movers = draw(st.lists(mover, max_size=SLOTS.movers))
    shapes = {"static_circles": static_circles, "boxes": boxes, "movers": movers,
              "circles": static_circles + movers}
    x = draw(st.floats(-2.95, 2.95))
    y = draw(st.floats(-2.95, 2.95))
    yaw = draw(st.floats(-math.pi, math.pi))
    fov = draw(st.sampled_from([2 * math.pi, math.pi, 1.0]))
    # the robot stands outside every shape (with 1 cm to spare)
    assume(scene_sdf(shapes, np.array([x]), np.array([y]), 0.0)[0] > 0.01)
    return shapes, np.array([x, y, yaw]), fov


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                 HealthCheck.filter_too_much])
@given(scenes_and_poses())
def test_cast_rays_matches_brute_force_oracle(case):
    shapes, pose, fov = case
    angles = lidar.beam_angles(N_BEAMS, fov)
    got = cast(shapes, pose, angles)
    lo, hi = oracle_bracket(shapes, pose, angles)
    assert got.shape == (N_BEAMS,)
    bad = (got < lo - TOL) | (got > hi + TOL)
    assert not bad.any(), (f"beams {np.nonzero(bad)[0].tolist()}: cast {got[bad]} vs oracle "
                           f"[{lo[bad]}, {hi[bad]}]")
    # the bracket is tight for most beams (it widens as EPS / sin(grazing angle)), so this
    # really is a 1e-3 m comparison
    assert np.median(hi - lo) < 2e-4


def test_oracle_agrees_with_hand_values():
    # the oracle itself on an empty arena and a single circle (guards the guard)
    empty = {"circles": [], "boxes": []}
    lo, hi = oracle_bracket(empty, np.array([0.0, 0.0, 0.0]), np.array([0.0, math.pi / 2, math.pi / 4]))
    np.testing.assert_allclose(lo, [3.0, 3.0, 3.5], atol=1e-4)
    np.testing.assert_allclose(hi, [3.0, 3.0, 3.5], atol=1e-4)
    one = {"circles": [(1.0, 0.0, 0.5)], "boxes": []}
    lo, hi = oracle_bracket(one, np.array([-1.0, 0.0, 0.0]), np.array([0.0, math.pi]))
    np.testing.assert_allclose(lo, [1.5, 2.0], atol=1e-4)


def test_cast_rays_hand_scene():
    # robot at the origin facing +y; a circle r 0.5 at (2, 0) (right of the robot, beam -90 deg),
    # a 1 x 1 box at (0, -1.5) rotated 45 deg (behind, vertex at y = -1.5 + sqrt(0.5)), a mover
    # r 0.2 at (-1, 0) (left, beam +90 deg); ahead only the wall at 3 m; range_max clips diagonals.
    shapes = {"static_circles": [(2.0, 0.0, 0.5)], "boxes": [(0.0, -1.5, 0.5, 0.5, math.pi / 4)],
              "movers": [(-1.0, 0.0, 0.2)]}
    angles = np.array([0.0, -math.pi / 2, math.pi, math.pi / 2, math.pi / 4])
    got = cast(shapes, np.array([0.0, 0.0, math.pi / 2]), angles)
    np.testing.assert_allclose(got, [3.0, 1.5, 1.5 - math.sqrt(0.5), 0.8, RANGE_MAX], atol=1e-5)


def test_cast_rays_clips_to_range_min_when_inside_or_touching():
    # origin inside a circle: every beam reads range_min (the geometry says 0)
    shapes = {"static_circles": [(0.0, 0.0, 0.5)], "boxes": [], "movers": []}
    got = cast(shapes, np.array([0.1, 0.0, 0.3]), lidar.beam_angles(N_BEAMS, 2 * math.pi))
    np.testing.assert_allclose(got, RANGE_MIN)
    # a wall 5 cm ahead reads range_min too
    empty = {"static_circles": [], "boxes": [], "movers": []}
    got = cast(empty, np.array([2.95, 0.0, 0.0]), np.array([0.0]))
    np.testing.assert_allclose(got, RANGE_MIN)


def test_padded_slots_are_invisible():
    # an empty padded scene sees only the walls: from (1, 0) facing +x, 2 m ahead, 4 m behind
    empty = {"static_circles": [], "boxes": [], "movers": []}
    got = cast(empty, np.array([1.0, 0.0, 0.0]), np.array([0.0, math.pi, math.pi / 2]))
    np.testing.assert_allclose(got, [2.0, RANGE_MAX, 3.0], atol=1e-5)


def test_range_noise_is_gaussian_and_clipped():
    key = jax.random.key(0)
    ranges = jnp.full((20000,), 2.0)
    noisy = np.asarray(lidar.add_range_noise(key, ranges, 0.01, RANGE_MIN, RANGE_MAX))
    assert abs(noisy.mean() - 2.0) < 1e-3
    assert noisy.std() == pytest.approx(0.01, rel=0.05)
    edge = np.asarray(lidar.add_range_noise(key, jnp.full((1000,), RANGE_MAX), 0.05, RANGE_MIN, RANGE_MAX))
    assert edge.max() <= RANGE_MAX and edge.min() < RANGE_MAX


# ------------------------------------------------------------------------------ beam layout
def test_beam_angles_full_circle():
    a = lidar.beam_angles(360, 2 * math.pi)
    assert a.shape == (360,)
    assert a[0] == pytest.approx(-math.pi)
    assert a[180] == pytest.approx(0.0, abs=1e-12)  # beam n // 2 looks straight ahead
    np.testing.assert_allclose(np.diff(a), math.radians(1.0), atol=1e-12)
    assert a.max() < math.pi  # -pi and +pi are the same beam: not repeated


def test_beam_angles_odd_count_still_has_a_forward_beam():
    # 5 beams 72 degrees apart, one of them straight ahead (beam 5 // 2)
    a = lidar.beam_angles(5, 2 * math.pi)
    np.testing.assert_allclose(a, np.deg2rad([-144.0, -72.0, 0.0, 72.0, 144.0]), atol=1e-12)


def test_beam_angles_partial_fov_includes_both_ends():
    a = lidar.beam_angles(181, math.pi)
    assert a[0] == pytest.approx(-math.pi / 2) and a[-1] == pytest.approx(math.pi / 2)
    assert a[90] == pytest.approx(0.0, abs=1e-12)
    np.testing.assert_allclose(np.diff(a), math.radians(1.0), atol=1e-12)


@pytest.mark.parametrize("n_beams, n_sparse", [(360, 41), (360, 60), (360, 360), (360, 1),
                                               (720, 41), (100, 7), (64, 64), (360, 24),
                                               (45, 9), (361, 41), (5, 3)])
def test_sparse_indices_full_circle(n_beams, n_sparse):
    idx = lidar.sparse_indices(n_beams, n_sparse, 2 * math.pi)
    assert len(idx) == n_sparse
    assert len(np.unique(idx)) == n_sparse
    assert (np.diff(idx) > 0).all()  # sorted = increasing angle
    assert idx.min() >= 0 and idx.max() < n_beams
    assert n_beams // 2 in idx  # the forward beam
    assert lidar.beam_angles(n_beams, 2 * math.pi)[n_beams // 2] == pytest.approx(0.0, abs=1e-12)
    # evenly spaced around the circle: every gap (including the wrap) within one beam of n / k
    gaps = np.diff(np.concatenate([idx, [idx[0] + n_beams]]))
    assert np.abs(gaps - n_beams / n_sparse).max() <= 1.0


def test_sparse_indices_sixty_of_360_are_six_degrees_apart():
    idx = lidar.sparse_indices(360, 60, 2 * math.pi)
    np.testing.assert_array_equal(idx, np.arange(0, 360, 6))


def test_sparse_indices_partial_fov():
    idx = lidar.sparse_indices(181, 5, math.pi)
    np.testing.assert_array_equal(idx, [0, 45, 90, 135, 180])
    idx = lidar.sparse_indices(100, 10, 1.5)
    assert idx[0] == 0 and idx[-1] == 99 and len(np.unique(idx)) == 10
    assert (np.diff(idx) > 0).all()
