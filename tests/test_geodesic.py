"""The geodesic potential (envs.geodesic, reward='geodesic') and SPL's shortest paths: distances
against the straight line in an empty arena, the way round a wall against its analytic bound and
an independent oracle (NumPy relaxation of a distance field to its fixed point), the direction of
the path, walls read from the robot's side, and the env's reward as a telescoping potential over
pairs whose goals are the fields' goal points."""
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from envs import geodesic
from envs.freespace import clearance_grid
from envs.scene import build_scene, slots_of

R = 0.105
GRID_STRETCH = 1 / math.cos(math.pi / 8) - 1 + 1e-3
"""An 8-connected grid path is at most 8.2% longer than the straight line (at 22.5 degrees)."""
GOAL = np.array([[1.47, -1.98]])  # off the cell boundaries of the 0.1 and 0.05 m grids


def _scene(boxes):
    spec = {"static": {"circles": [], "boxes": boxes}, "dynamic": []}
    return build_scene(spec, slots_of([spec]))


WALL = _scene([[0.0, -0.5, 0.3, 5.0, 0.0]])
"""A 0.3 m thick wall on x = 0 from y = -3 to 2, its gap 1 m wide at the top."""


def relaxed_lengths(scene, starts, goals, resolution=0.05):
    """Oracle: per pair, relax a distance field from the goal over 8-connected free cells with
    NumPy until nothing changes, then read the start's cell."""
    centres, grid = clearance_grid(scene, resolution)
    free = grid > R
    cell = lambda xy: np.clip(np.round((np.asarray(xy) - centres[0]) / resolution).astype(int), 0,
                              len(centres) - 1)
    out = []
    for start, goal in zip(starts, goals):
        (gx, gy), (sx, sy) = cell(goal), cell(start)
        dist = np.full(free.shape, np.inf)
        dist[gy, gx] = 0.0
        while True:
            best = dist.copy()
            for dy in (-1, 0, 1):
                for dx in (-1, 0, 1):
                    if dy or dx:
                        best = np.minimum(best, np.roll(dist, (dy, dx), axis=(0, 1))
                                          + resolution * math.hypot(dy, dx))
            best[~free] = np.inf
            best[gy, gx] = 0.0
            if np.array_equal(best, dist):
                break
            dist = best
        out.append(dist[sy, sx])
    return np.array(out)


def _read(field, x, y):
    d, g = geodesic.read(jnp.asarray(field), jnp.array([x, y], jnp.float32), geodesic.grid_origin(3.0))
    return float(d), np.asarray(g)


def test_empty_arena_reads_the_straight_line_within_the_grids_stretch():
    field = geodesic.distance_fields(_scene([]), np.array([[0.0, 0.0]]), R)[0]
    for x, y in [(2.0, 1.0), (-2.5, 0.3), (0.4, -2.2), (1.0, 1.0)]:
        d, g = _read(field, x, y)
        straight = math.hypot(x, y)
        assert straight - geodesic.RESOLUTION <= d <= straight * (1 + GRID_STRETCH) + geodesic.RESOLUTION
        assert np.dot(-g / np.linalg.norm(g), [-x / straight, -y / straight]) > 0.9  # toward 0


def test_the_way_round_a_wall_against_its_bound_and_the_grid_oracle():
    field = geodesic.distance_fields(WALL, GOAL, R)[0]
    start = (-1.53, -2.02)
    d, _ = _read(field, *start)
    # the disc's centre crosses the wall's top at y >= 2 + R: a lower bound of any path
    corner_l, corner_r = np.array([-0.15, 2.0 + R]), np.array([0.15, 2.0 + R])
    bound = np.linalg.norm(corner_l - start) + 0.3 + np.linalg.norm(GOAL[0] - corner_r)
    assert bound <= d <= bound * (1 + GRID_STRETCH)
    oracle = relaxed_lengths(WALL, [start], GOAL)[0]  # at 0.05 m
    assert d == pytest.approx(oracle, rel=0.03)
    assert _read(field, *GOAL[0])[0] < geodesic.RESOLUTION


def test_shortest_path_lengths_equal_the_relaxation_oracle(specs):
    scene = build_scene(specs["c"], slots_of([specs["c"]]))
    pairs = envs.scenarios.episode_pairs(scene, 6, 0.35, 2.0, False, 5)
    starts, goals = pairs[:, :2], pairs[:, 3:5]
    found = geodesic.shortest_path_lengths(scene, starts, goals, R)
    np.testing.assert_allclose(found, relaxed_lengths(scene, starts, goals), rtol=1e-9)
    assert (found >= np.linalg.norm(goals - starts, axis=1) - 0.1).all()
    walled = geodesic.shortest_path_lengths(_scene([[0.0, 0.0, 0.3, 6.0, 0.0]]), [[-1.0, 0.0]],
                                            [[1.0, 0.0]], R)
    assert np.isinf(walled).all()  # a wall from side to side: no path


def test_the_path_leads_to_the_gap_not_through_the_wall():
    field = geodesic.distance_fields(WALL, GOAL, R)[0]
    _, g = _read(field, -0.6, 0.0)
    along = -g / np.linalg.norm(g)
    assert along[1] > 0.9  # up along the wall to the gap, though the goal lies right and down


def test_a_wall_is_read_from_the_robots_side():
    field = geodesic.distance_fields(WALL, GOAL, R)[0]
    near, far = _read(field, -(0.15 + R + 0.01), -1.0)[0], _read(field, -0.5, -1.0)[0]
    other_side = _read(field, 0.15 + R + 0.01, -1.0)[0]
    assert abs(near - far) < 0.3  # next to the wall: this side's value, continuous
    assert near - other_side > 4.0  # not the other side's, 0.5 m away through the wall


def test_a_goal_in_blocked_space_raises():
    with pytest.raises(ValueError, match="blocked"):
        geodesic.distance_fields(WALL, np.array([[0.0, 0.0]]), R)


@pytest.fixture(scope="module")
def env_walls():
    return envs.make("random", worlds="walls", reward="geodesic", random_layouts=3,
                     episode_pairs=64, heading_offset=math.pi)


def test_every_pair_goal_is_a_goal_point_far_enough(env_walls):
    pairs, points = np.asarray(env_walls.pairs), np.asarray(env_walls.goal_points)
    assert points.shape == (3, envs.config.GEODESIC_GOALS, 2)
    gap = np.linalg.norm(pairs[:, :, None, 3:5] - points[:, None], axis=-1).min(axis=-1)
    assert gap.max() < 1e-6
    assert (np.linalg.norm(pairs[..., 3:5] - pairs[..., :2], axis=-1) >= 2.0 - 1e-6).all()


def test_every_episode_carries_the_index_of_its_goal_point(env_walls):
    """Resets and auto-resets: the carried goal point is the episode's goal, so the potential
    reads the field of that goal and of no other."""
    reset = jax.jit(jax.vmap(env_walls.reset))
    sims = reset(jax.random.split(jax.random.PRNGKey(1), 256)).pipeline_state
    points = np.asarray(env_walls.goal_points)[np.asarray(sims.scene_id), np.asarray(sims.goal_id)]
    np.testing.assert_array_equal(points, np.asarray(sims.goal))
    assert len(np.unique(np.asarray(sims.goal_id))) > 10  # not one index for every episode
    state = reset(jax.random.split(jax.random.PRNGKey(2), 256))
    step = jax.jit(jax.vmap(env_walls.step))
    for k in range(40):  # random actions: many collisions, so many auto-resets
        state = step(state, jnp.asarray(np.random.default_rng(k).uniform(-1, 1, (256, 2)), jnp.float32))
    sim = state.pipeline_state
    points = np.asarray(env_walls.goal_points)[np.asarray(sim.scene_id), np.asarray(sim.goal_id)]
    np.testing.assert_array_equal(points, np.asarray(sim.goal))
    assert int(np.sum(np.asarray(sim.episode) > 0)) > 0  # some of them reset


def test_goals_per_scene_restricts_the_goals_of_any_reward():
    env = envs.make("a", goals_per_scene=4, episode_pairs=64)
    assert len(np.unique(np.asarray(env.pairs)[0, :, 3:5], axis=0)) <= 4
    with pytest.raises(ValueError, match="goals_per_scene = 0"):
        envs.make("a", goals_per_scene=0)


def test_progress_telescopes_and_heading_follows_the_path(env_walls):
    step = jax.jit(lambda s, a: env_walls.step(s, a, auto_reset=False))
    state = jax.jit(env_walls.reset)(jax.random.PRNGKey(3))
    start = env_walls._geodesic(state.pipeline_state, state.pipeline_state.pose)[0]
    rng = np.random.default_rng(0)
    total = 0.0
    for _ in range(60):
        before = state.pipeline_state
        state = step(state, jnp.asarray(rng.uniform(-1, 1, 2), jnp.float32))
        total += float(state.metrics["reward_progress"])
        d_now, heading = env_walls._geodesic(before, state.pipeline_state.pose)
        assert float(state.metrics["reward_heading"]) == pytest.approx(-0.1 * abs(float(heading)), abs=1e-5)
        if float(state.done):
            break
    end = env_walls._geodesic(state.pipeline_state, state.pipeline_state.pose)[0]
    assert total == pytest.approx(float(start - end), abs=1e-4)
