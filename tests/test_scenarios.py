"""Scenarios: connected free space, valid episode starts/goals over many vmapped resets, mover
scripts against the scenarios.json text, and the fixed-start option."""
import math
import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import ndimage

import envs
from envs import scenarios, worlds
from envs.freespace import is_connected
from envs.scene import (Slots, build_scene, mover_positions, slots_of, static_clearance,
                        static_clearance_on_host)

ROBOT_RADIUS, CLEARANCE, MOVER_CLEARANCE, MIN_GOAL = 0.105, 0.35, 0.6, 2.0
POOL_ORDER = ("a", "b", "c", "d", "e", "f")  # the pool fixture is make("a,b,c,d,e,f")


def independent_connected(spec, ref, resolution=0.05):
    """Connectivity on the robot's free space with NumPy float64 distances and scipy labelling."""
    n = int(round(6.0 / resolution))
    c = -3.0 + resolution * (np.arange(n) + 0.5)
    gx, gy = np.meshgrid(c, c)
    d = ref.static_sdf(spec, gx, gy)
    labels, _ = ndimage.label(d > ROBOT_RADIUS)  # 4-connectivity by default
    valid = labels[d >= CLEARANCE]
    return valid.size > 0 and (valid == valid[0]).all() and valid[0] > 0


def _scene(spec):
    return build_scene(spec, slots_of([spec]))


# ------------------------------------------------------------------------- connectivity
@pytest.mark.parametrize("name", scenarios.NAMES)
def test_paper_scenarios_have_connected_free_space(name, specs, ref):
    assert is_connected(_scene(specs[name]), ROBOT_RADIUS, CLEARANCE)
    assert independent_connected(specs[name], ref)


@pytest.mark.parametrize("name, shape", [("c", (1,)), ("c", (7,)), ("f", (1000,)), ("d", (5, 3)),
                                         ("a", (120, 120))])
def test_host_clearance_is_the_traced_one_whatever_the_padding(name, shape, specs, ref):
    # the host call pads slots and points to powers of two ((c)'s 6 circles and 7 boxes -> 8
    # each, 7 points -> 8, a 120 x 120 grid -> 16384): every value stays the traced function's,
    # bit for bit, and the NumPy reference's to float32 rounding
    scene = _scene(specs[name])
    xy = np.random.default_rng(len(shape)).uniform(-3.2, 3.2, (2, *shape)).astype(np.float32)
    host = static_clearance_on_host(scene, xy[0], xy[1])
    assert host.shape == shape
    traced = jax.jit(static_clearance)(jax.tree_util.tree_map(jnp.asarray, scene), *xy)
    np.testing.assert_array_equal(host, np.asarray(traced))
    np.testing.assert_allclose(host, ref.static_sdf(specs[name], xy[0], xy[1]), atol=1e-5)
    # points of broadcastable shapes: a row of x against a column of y
    gx, gy = np.meshgrid(np.linspace(-3.2, 3.2, 3, dtype=np.float32),
                         np.linspace(-3.1, 3.1, 4, dtype=np.float32))
    grid = static_clearance_on_host(scene, gx[:1, :], gy[:, :1])
    assert grid.shape == (4, 3)
    np.testing.assert_allclose(grid, ref.static_sdf(specs[name], gx, gy), atol=1e-5)


def _wall_spec(gap):
    """A 0.3 m thick wall across the arena at x = 0 leaving a gap of ``gap`` m at the top."""
    height = 6.0 - gap
    return {"static": {"circles": [], "boxes": [[0.0, -3.0 + height / 2, 0.3, height, 0.0]]},
            "dynamic": []}


@pytest.mark.parametrize("gap, connected", [(0.0, False), (0.15, False), (0.5, True), (1.0, True)])
def test_is_connected_detects_a_dividing_wall(gap, connected, ref):
    # a 0.15 m gap is narrower than the robot (0.21 m): closed; 0.5 m lets it through
    spec = _wall_spec(gap)
    assert is_connected(_scene(spec), ROBOT_RADIUS, CLEARANCE) is connected
    assert bool(independent_connected(spec, ref)) is connected


def test_random_layouts_are_connected_and_sized(ref):
    layouts = worlds.random_specs(6, ("open",), 0.5, (4, 3, 2), seed=7, robot_radius=ROBOT_RADIUS,
                                  clearance=CLEARANCE)
    assert len(layouts) == 6
    for spec in layouts:
        assert len(spec["static"]["circles"]) == 4 and len(spec["static"]["boxes"]) == 3
        assert len(spec["dynamic"]) == 2
        assert independent_connected(spec, ref)
    # the pool is reproducible from its seed and differs across seeds
    again = worlds.random_specs(6, ("open",), 0.5, (4, 3, 2), seed=7, robot_radius=ROBOT_RADIUS,
                                clearance=CLEARANCE)
    assert again == layouts
    other = worlds.random_specs(6, ("open",), 0.5, (4, 3, 2), seed=8, robot_radius=ROBOT_RADIUS,
                                clearance=CLEARANCE)
    assert other != layouts


def test_random_layouts_with_too_many_obstacles_raise():
    # 100 circles leave the free space in pieces (seed 0, 2 tries): an error naming the count
    with pytest.raises(ValueError, match=r"no connected open layout \(counts \(100, 0, 0\)"):
        worlds.random_specs(1, ("open",), 0.5, (100, 0, 0), seed=0, robot_radius=ROBOT_RADIUS,
                            clearance=CLEARANCE, max_tries=2)


# ------------------------------------------------------------------- episode starts and goals
def test_pool_resets_draw_every_scene(pool_resets):
    sid = np.asarray(pool_resets.pipeline_state.scene_id)
    counts = np.bincount(sid, minlength=6)
    assert counts.sum() == 4096 and (counts > 4096 / 6 * 0.8).all()  # uniform over the 6 scenes


def test_reset_starts_and_goals_are_valid(pool, pool_resets, specs, ref):
    sim = pool_resets.pipeline_state
    sid = np.asarray(sim.scene_id)
    start = np.asarray(sim.pose, np.float64)
    goal = np.asarray(sim.goal, np.float64)
    offset = np.asarray(sim.mover_offset, np.float64)
    assert np.isfinite(start).all() and np.isfinite(goal).all()
    assert (np.abs(start[:, 2]) <= math.pi + 1e-6).all()
    # goal >= 2 m from the start
    assert (np.linalg.norm(goal - start[:, :2], axis=1) >= MIN_GOAL - 1e-5).all()
    # the state's distance is the start-goal distance; the episode counters start at 0
    np.testing.assert_allclose(np.asarray(sim.distance), np.linalg.norm(goal - start[:, :2], axis=1),
                               atol=1e-5)
    assert (np.asarray(sim.step) == 0).all() and (np.asarray(sim.episode) == 0).all()
    fits = []
    for k, name in enumerate(POOL_ORDER):
        sel = sid == k
        spec = specs[name]
        # static clearance >= 0.35 m at both ends (float32 coordinates: 1e-4 slack)
        assert ref.static_sdf(spec, start[sel, 0], start[sel, 1]).min() >= CLEARANCE - 1e-4, name
        assert ref.static_sdf(spec, goal[sel, 0], goal[sel, 1]).min() >= CLEARANCE - 1e-4, name
        if not spec["dynamic"]:
            continue
        # movers' surfaces >= 0.6 m from start and goal at t = 0, from the scripts + offsets
        room = np.full(sel.sum(), np.inf)
        for i, m in enumerate(spec["dynamic"]):
            centres = ref.mover_position(m, offset[sel, i], 0.0)
            for end in (start[sel, :2], goal[sel]):
                room = np.minimum(room, np.linalg.norm(centres - end, axis=1) - m["r"])
        fits.append(room >= MOVER_CLEARANCE - 1e-4)
    fits = np.concatenate(fits)
    assert fits.size > 1500
    assert fits.mean() >= 0.99, f"only {fits.mean():.3f} of resets keep movers 0.6 m away"


def test_episode_pairs_respect_the_rules(specs, ref):
    # the pairs generator directly, on the narrowest scenario (c)
    pairs = scenarios.episode_pairs(_scene(specs["c"]), 500, CLEARANCE, MIN_GOAL, False, seed=3)
    assert pairs.shape == (500, 5)
    assert ref.static_sdf(specs["c"], pairs[:, 0], pairs[:, 1]).min() >= CLEARANCE - 1e-5
    assert ref.static_sdf(specs["c"], pairs[:, 3], pairs[:, 4]).min() >= CLEARANCE - 1e-5
    assert np.linalg.norm(pairs[:, 3:] - pairs[:, :2], axis=1).min() >= MIN_GOAL
    assert len(np.unique(pairs[:, :2], axis=0)) > 400  # starts really vary
    # starts spread over the arena (not all in one corner): every quadrant is used
    quadrants = set(zip(np.sign(pairs[:, 0]).tolist(), np.sign(pairs[:, 1]).tolist()))
    assert len(quadrants) == 4


def test_fixed_start_gives_the_same_start_every_episode(specs, ref):
    env = envs.make("a", fixed_start=True, episode_pairs=64)
    reset = jax.jit(jax.vmap(env.reset))
    states = reset(jax.random.split(jax.random.key(0), 32))
    poses = np.asarray(states.pipeline_state.pose)
    np.testing.assert_array_equal(poses, np.broadcast_to(poses[0], poses.shape))
    goals = np.asarray(states.pipeline_state.goal)
    assert len(np.unique(goals, axis=0)) > 10  # goals still vary
    # every episode of the pool starts there: the pairs table is all one start
    pairs = np.asarray(env.pairs)
    np.testing.assert_array_equal(pairs[..., :3], np.broadcast_to(poses[0], pairs[..., :3].shape))
    # near (-2.4, -2.4), valid, facing the arena centre
    x, y, yaw = poses[0]
    assert math.hypot(x + 2.4, y + 2.4) <= 0.05
    assert ref.static_sdf(specs["a"], x, y) >= CLEARANCE - 1e-5
    assert yaw == pytest.approx(math.atan2(-y, -x), abs=1e-6)


# ------------------------------------------------------------------------------ mover scripts
@pytest.fixture(scope="module")
def positions():
    """jitted mover centres (T, M, 2) of a scene at times ``ts`` and arc offsets ``offset``."""
    return jax.jit(jax.vmap(mover_positions, in_axes=(None, None, 0)))


def _movers(spec, slots=Slots(circles=1, boxes=1, movers=6, segments=5)):
    scene = build_scene(spec, slots)
    return jax.tree_util.tree_map(jnp.asarray, scene.movers)


@pytest.mark.parametrize("name", ["d", "e", "f"])
def test_mover_positions_follow_the_scripts(name, specs, ref, positions):
    spec = specs[name]
    movers = _movers(spec)
    ts = np.linspace(0.0, 120.0, 241)
    rng = np.random.default_rng(0)
    for offset in (np.zeros(6), rng.uniform(0, 10, 6)):
        got = np.asarray(positions(movers, jnp.asarray(offset, jnp.float32), jnp.asarray(ts, jnp.float32)))
        for i, m in enumerate(spec["dynamic"]):
            want = ref.mover_position(m, offset[i], ts)
            np.testing.assert_allclose(got[:, i], want, atol=2e-4, err_msg=f"{name} mover {i}")
        # padded slots are parked far away
        assert (np.abs(got[:, len(spec["dynamic"]):]) >= 1e3).all()


def test_pingpong_endpoints_and_speed(specs, positions):
    # (d) mover 0: A = (-2.3, 0.5) <-> B = (2.3, 0.5) at 0.12 m/s, phase 0 (starts at A)
    m = specs["d"]["dynamic"][0]
    movers = _movers(specs["d"])
    dt = 0.05
    ts = np.arange(0.0, 2 * 4.6 / 0.12 + 1.0, dt)
    p = np.asarray(positions(movers, jnp.zeros(6), jnp.asarray(ts, jnp.float32)))[:, 0]
    np.testing.assert_allclose(p[0], m["a"], atol=1e-5)
    np.testing.assert_allclose(p[:, 1], 0.5, atol=1e-5)  # stays on the segment
    assert p[:, 0].min() >= -2.3 - 1e-4 and p[:, 0].max() <= 2.3 + 1e-4
    assert p[:, 0].min() <= -2.3 + 0.12 * dt and p[:, 0].max() >= 2.3 - 0.12 * dt  # reaches both
    # at B after |AB| / v = 38.33 s, back at A after twice that
    at = lambda t: np.asarray(positions(movers, jnp.zeros(6), jnp.array([t], jnp.float32)))[0, 0]
    np.testing.assert_allclose(at(4.6 / 0.12), m["b"], atol=1e-4)
    np.testing.assert_allclose(at(2 * 4.6 / 0.12), m["a"], atol=1e-4)
    speed = np.linalg.norm(np.diff(p, axis=0), axis=1) / dt
    # constant 0.12 m/s except in the two intervals that contain a turn
    assert np.sum(np.abs(speed - 0.12) > 1e-3) <= 2
    assert np.median(speed) == pytest.approx(0.12, abs=1e-4)
    # (d) mover 1 has phase 0.5: it starts at its B end
    np.testing.assert_allclose(at_mover(movers, 1, 0.0, positions), specs["d"]["dynamic"][1]["b"], atol=1e-5)


def at_mover(movers, i, t, positions):
    return np.asarray(positions(movers, jnp.zeros(6), jnp.array([t], jnp.float32)))[0, i]


@pytest.mark.parametrize("name, index", [("e", 2), ("f", 3), ("f", 4)])
def test_orbit_radius_and_angular_speed(name, index, specs, positions):
    m = specs[name]["dynamic"][index]
    c, radius, v = np.array(m["c"]), abs(m["R"]), m["v"]
    movers = _movers(specs[name])
    ts = np.arange(0.0, 60.0, 0.1)
    p = np.asarray(positions(movers, jnp.zeros(6), jnp.asarray(ts, jnp.float32)))[:, index]
    np.testing.assert_allclose(np.linalg.norm(p - c, axis=1), radius, atol=1e-4)
    angle = np.unwrap(np.arctan2(p[:, 1] - c[1], p[:, 0] - c[0]))
    # the scripted phase (radians) at t = 0, and omega = sign(R) v / |R|
    assert angle[0] == pytest.approx(m["phase"], abs=1e-4)
    omega = np.diff(angle) / 0.1
    np.testing.assert_allclose(omega, math.copysign(v / radius, m["R"]), atol=1e-3)


def _distance_to_polyline(p, pts):
    best = np.full(len(p), np.inf)
    for a, b in zip(pts, np.roll(pts, -1, axis=0)):
        ab = b - a
        u = np.clip(((p - a) @ ab) / (ab @ ab), 0.0, 1.0)
        best = np.minimum(best, np.linalg.norm(p - (a + u[:, None] * ab), axis=1))
    return best


@pytest.mark.parametrize("name, index", [("e", 3), ("f", 5)])
def test_loop_lies_on_its_polyline(name, index, specs, positions):
    m = specs[name]["dynamic"][index]
    pts = np.array(m["pts"])
    movers = _movers(specs[name])
    dt = 0.1
    ts = np.arange(0.0, 150.0, dt)
    p = np.asarray(positions(movers, jnp.zeros(6), jnp.asarray(ts, jnp.float32)))[:, index]
    assert _distance_to_polyline(p, pts).max() < 1e-4
    np.testing.assert_allclose(p[0], pts[0], atol=1e-5)  # phase 0 m: at the first point
    # it visits every vertex (within one step) and moves at v except across corners
    for vertex in pts:
        assert np.linalg.norm(p - vertex, axis=1).min() <= m["v"] * dt
    speed = np.linalg.norm(np.diff(p, axis=0), axis=1) / dt
    assert np.median(speed) == pytest.approx(m["v"], abs=1e-4)
    assert speed.max() <= m["v"] + 1e-3
    # one lap takes perimeter / v
    perimeter = np.linalg.norm(np.roll(pts, -1, axis=0) - pts, axis=1).sum()
    lap = np.asarray(positions(movers, jnp.zeros(6), jnp.array([perimeter / m["v"]], jnp.float32)))[0, index]
    np.testing.assert_allclose(lap, pts[0], atol=1e-4)


# ------------------------------------------------------------------- world families
@pytest.mark.parametrize("family", worlds.NAMES)
@pytest.mark.parametrize("difficulty", [0.0, 1.0])
def test_world_families_are_connected_by_an_independent_check(family, difficulty, ref):
    layouts = worlds.random_specs(4, (family,), difficulty, (3, 3, 2), seed=11,
                                  robot_radius=ROBOT_RADIUS, clearance=CLEARANCE)
    assert [s["description"] for s in layouts] == [family if family != "open" else "random"] * 4
    for spec in layouts:
        assert independent_connected(spec, ref)


def _wall_gaps(spec):
    """Widths (m) of the openings between collinear wall boxes of a ``walls`` layout."""
    boxes = np.array(spec["static"]["boxes"])
    gaps = []
    for horizontal in (True, False):
        walls = boxes[(boxes[:, 2] > boxes[:, 3]) == horizontal]
        at, along, length = (walls[:, 1], walls[:, 0], walls[:, 2]) if horizontal else \
            (walls[:, 0], walls[:, 1], walls[:, 3])
        for level in np.unique(np.round(at, 6)):
            on = np.isclose(at, level)
            lo, hi = np.sort(along[on] - length[on] / 2), np.sort(along[on] + length[on] / 2)
            gaps += list(lo[1:] - hi[:-1])
    return np.array(gaps)


@pytest.mark.parametrize("difficulty, lo, hi", [(0.0, 0.9, 1.1), (1.0, 0.4, 0.5)])
def test_wall_gaps_narrow_with_difficulty_down_to_those_of_c(difficulty, lo, hi):
    layouts = worlds.random_specs(8, ("walls",), difficulty, (0, 0, 0), seed=3,
                                  robot_radius=ROBOT_RADIUS, clearance=CLEARANCE)
    gaps = np.concatenate([_wall_gaps(s) for s in layouts])
    assert len(gaps) >= 8 and gaps.min() >= lo - 1e-9 and gaps.max() <= hi + 1e-9
    walls = [len(s["static"]["boxes"]) for s in layouts]
    assert (min(walls) >= 6) if difficulty == 1.0 else (max(walls) <= 3)


def test_harder_worlds_hold_more_traps_and_movers():
    def count(family, d, what):
        layouts = worlds.random_specs(6, (family,), d, (0, 0, 0), seed=5,
                                      robot_radius=ROBOT_RADIUS, clearance=CLEARANCE)
        return [len(s["dynamic"]) if what == "movers" else len(s["static"]["boxes"]) for s in layouts]
    assert count("deadends", 0.0, "boxes") == [3] * 6 and count("deadends", 1.0, "boxes") == [9] * 6
    assert count("movers", 0.0, "movers") == [2] * 6 and count("movers", 1.0, "movers") == [6] * 6


def test_a_difficulty_range_gives_each_layout_its_own_draw():
    layouts = worlds.random_specs(12, ("movers",), (0.0, 1.0), (0, 0, 0), seed=5,
                                  robot_radius=ROBOT_RADIUS, clearance=CLEARANCE)
    drawn = np.array([s["difficulty"] for s in layouts])
    assert drawn.min() >= 0 and drawn.max() <= 1 and len(np.unique(drawn)) == 12
    assert [len(s["dynamic"]) for s in layouts] == [int(round(2 + 4 * d)) for d in drawn]
    assert len({len(s["dynamic"]) for s in layouts}) >= 3
    hard = worlds.random_specs(6, ("walls",), (0.9, 1.0), (0, 0, 0), seed=3,
                               robot_radius=ROBOT_RADIUS, clearance=CLEARANCE)
    gaps = np.concatenate([_wall_gaps(s) for s in hard])
    assert gaps.min() >= 0.40 - 1e-9 and gaps.max() <= 0.55 + 1e-9
    one = worlds.random_specs(4, ("walls", "movers"), 0.3, (0, 0, 0), seed=3,
                              robot_radius=ROBOT_RADIUS, clearance=CLEARANCE)
    assert one == worlds.random_specs(4, ("walls", "movers"), (0.3, 0.3), (0, 0, 0), seed=3,
                                      robot_radius=ROBOT_RADIUS, clearance=CLEARANCE)
    assert {s["difficulty"] for s in one} == {0.3}
    own = worlds.random_specs(8, ("walls", "movers", "open"), 0.0, (1, 1, 1), seed=3,
                              robot_radius=ROBOT_RADIUS, clearance=CLEARANCE,
                              per_family=(("movers", 1.0),))
    assert [s["difficulty"] for s in own] == [0.0, 1.0, None] * 2 + [0.0, 1.0]
    assert [len(s["dynamic"]) for s in own if s["description"] == "movers"] == [6] * 3
    assert max(len(s["static"]["boxes"]) for s in own if s["description"] == "walls") <= 3


def test_a_mixed_pool_cycles_families_and_a_held_out_seed_shares_no_layout():
    train = envs.make("random", worlds="walls,rooms,movers", random_layouts=6, episode_pairs=4)
    held = envs.make("random", worlds="walls,rooms,movers", random_layouts=6, layout_seed=1000,
                     episode_pairs=4)
    assert [s["description"] for s in train.specs] == ["walls", "rooms", "movers"] * 2
    assert not any(s == t for s in train.specs for t in held.specs)


def test_bad_world_options_raise_naming_them():
    with pytest.raises(ValueError, match="worlds 'maze' is unknown; allowed: open, walls"):
        envs.make("random", worlds="walls,maze")
    for bad in (1.5, (0.8, 0.2), (0.0, 1.5), (0.1, 0.2, 0.3), "hard", (0.1, "x"), True):
        with pytest.raises(ValueError, match=re.escape(f"difficulty = {bad!r} must be a number in")):
            envs.make("random", difficulty=bad)
        with pytest.raises(ValueError, match=re.escape(f"difficulty = {bad!r} must be a number in")):
            envs.make("random", family_difficulty=(("movers", bad),))
    for bad in (("maze", 1.0), ("open", 1.0), ("movers",)):
        with pytest.raises(ValueError, match=re.escape(f"family_difficulty entry {bad!r} must be")):
            envs.make("random", family_difficulty=(bad,))
    with pytest.raises(ValueError, match=re.escape("family_difficulty entry 'movers' must be")):
        envs.make("random", family_difficulty=("movers", 1.0))  # one pair, not a tuple of pairs
