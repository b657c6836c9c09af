"""Observations: hand-computed BIOM statistics on crafted scans, region membership (including the
+-180 degree seam), the documented dimensions, bounds on random states, and input errors."""
import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from envs import lidar
from envs.bounds import observation_bounds
from hypothesis import given, settings, strategies as st

from envs.observation import (DYNAMIC_REGIONS, STATIC_REGIONS, bitonic_sort, make_observer,
                              opening_pairs, opening_ranges, region_members, region_statistics,
                              scan_features)

# eight beams 45 degrees apart starting behind the robot: -180, -135, ..., 135 degrees
ANGLES8 = np.deg2rad(np.arange(-180, 180, 45.0))
# regions: two beams (-90, -45), one beam (0), two beams (45, 90), and three beams across the
# seam (135, -180, -135)
REGIONS = ((-100, -30), (-30, 30), (30, 100), (100, 260))
RANGES8 = jnp.array([1.0, 2.0, 0.5, 1.5, 3.0, 0.2, 0.6, 2.5])


def test_region_members_crafted():
    members = region_members(ANGLES8, REGIONS)
    assert [m.tolist() for m in members] == [[2, 3], [4], [5, 6], [0, 1, 7]]


def test_region_members_half_open_and_seam():
    # [lo, hi): a beam on an edge belongs to the region that starts there
    members = region_members(ANGLES8, ((-90, 0), (0, 90), (90, 270)))
    assert [m.tolist() for m in members] == [[2, 3], [4, 5], [0, 1, 6, 7]]
    # the same seam region written with negative degrees
    members = region_members(ANGLES8, ((-270, -90), (-90, 90)))
    assert [m.tolist() for m in members] == [[0, 1, 6, 7], [2, 3, 4, 5]]


def test_region_statistics_crafted():
    stats = np.asarray(region_statistics(RANGES8, region_members(ANGLES8, REGIONS)))
    r3 = np.array([1.0, 2.0, 2.5])  # the seam region, an odd count
    expected = np.array([
        [0.5, 1.0, 0.5, 1.0],  # [0.5, 1.5]: even count, median = mean of the middle two
        [3.0, 3.0, 0.0, 3.0],  # one beam: std 0, every statistic equals it
        [0.2, 0.4, 0.2, 0.4],  # [0.2, 0.6]
        [1.0, 5.5 / 3, math.sqrt(((r3 - 5.5 / 3) ** 2).mean()), 2.0],  # odd count: middle value
    ])
    np.testing.assert_allclose(stats, expected, atol=1e-6)


def test_region_statistics_even_median_of_four_and_population_std():
    # halves of the circle: [1, 2, 0.5, 1.5] and [3, 0.2, 0.6, 2.5]
    stats = np.asarray(region_statistics(RANGES8, region_members(ANGLES8, ((-180, 0), (0, 180)))))
    np.testing.assert_allclose(stats[0], [0.5, 1.25, math.sqrt(0.3125), 1.25], atol=1e-6)
    # [0.2, 0.6, 2.5, 3.0]: median (0.6 + 2.5) / 2, mean 1.575, population std
    v = np.array([3.0, 0.2, 0.6, 2.5])
    np.testing.assert_allclose(stats[1], [0.2, 1.575, math.sqrt(((v - 1.575) ** 2).mean()), 1.55], atol=1e-6)


def test_region_statistics_batched():
    batch = jnp.stack([RANGES8, RANGES8[::-1], jnp.full(8, 2.0)])
    members = region_members(ANGLES8, REGIONS)
    stats = np.asarray(region_statistics(batch, members))
    assert stats.shape == (3, 4, 4)
    np.testing.assert_allclose(stats[0], np.asarray(region_statistics(RANGES8, members)), atol=1e-7)
    np.testing.assert_allclose(stats[2], [[2.0, 2.0, 0.0, 2.0]] * 4, atol=1e-6)



@pytest.mark.slow
def test_region_statistics_under_vmap_match_one_scan_at_a_time():
    """The custom_vmap rule (batch computed with the scans innermost) under one and two vmaps,
    and a vmap over something else with the scan unbatched, equal scan-by-scan results."""
    ranges = jnp.asarray(np.random.default_rng(0).uniform(0.12, 3.5, (2, 3, 60)), jnp.float32)
    members = region_members(lidar.beam_angles(60, 2 * math.pi), STATIC_REGIONS)
    one = np.stack([[np.asarray(region_statistics(r, members)) for r in row] for row in ranges])
    stats = functools.partial(region_statistics, members=members)
    np.testing.assert_allclose(np.asarray(jax.vmap(stats)(ranges[0])), one[0], atol=1e-6)
    np.testing.assert_allclose(np.asarray(jax.jit(jax.vmap(jax.vmap(stats)))(ranges)), one, atol=1e-6)
    scaled = jax.vmap(lambda s: stats(ranges[0, 1]) * s)(jnp.arange(2.0))
    np.testing.assert_allclose(np.asarray(scaled)[1], one[0, 1], atol=1e-6)

@pytest.mark.slow
@settings(max_examples=30, deadline=None)
@given(st.integers(0, 5), st.integers(0, 2**31 - 1))
def test_bitonic_sort_matches_numpy_with_ties(log_n, seed):
    rng = np.random.default_rng(seed)
    x = rng.integers(0, 4, (3, 2 ** log_n)).astype(np.float32)  # few values: many ties
    np.testing.assert_array_equal(np.asarray(bitonic_sort(jnp.asarray(x))), np.sort(x, axis=-1))
    np.testing.assert_array_equal(np.asarray(bitonic_sort(jnp.asarray(x.T), axis=0)), np.sort(x.T, axis=0))


def test_bitonic_sort_rejects_other_lengths():
    with pytest.raises(ValueError, match="power-of-two length, got 6"):
        bitonic_sort(jnp.zeros(6))


DEFAULT_MEMBERS = [region_members(lidar.beam_angles(60, 2 * math.pi), layout)
                   for layout in (STATIC_REGIONS, DYNAMIC_REGIONS)]
DEFAULT_STATISTICS = [jax.jit(functools.partial(region_statistics, members=m))
                      for m in DEFAULT_MEMBERS]
"""The default layouts on 60 beams, each compiled once for every example of the test below."""


@settings(max_examples=20, deadline=None)
@given(st.integers(0, 2**31 - 1))
def test_region_statistics_match_numpy_on_the_default_layouts(seed):
    ranges = np.random.default_rng(seed).uniform(0.12, 3.5, (4, 60)).astype(np.float32)
    for members, statistics in zip(DEFAULT_MEMBERS, DEFAULT_STATISTICS):
        expect = np.stack([np.stack([f(ranges[:, m], axis=-1) for f in (np.min, np.mean, np.std,
                                                                        np.median)], -1)
                           for m in members], -2)
        np.testing.assert_allclose(np.asarray(statistics(jnp.asarray(ranges))), expect,
                                   rtol=1e-5, atol=1e-6)


def test_scan_features_normalise_and_order():
    obs = make_observer("biom", ANGLES8, regions=REGIONS)
    assert obs.scan_size == 16 and obs.size == 20
    feat = np.asarray(scan_features(obs, RANGES8, 3.5))
    # region-major [min, mean, 2 std, median] / range_max
    np.testing.assert_allclose(feat[:8], np.array([0.5, 1.0, 1.0, 1.0, 3.0, 3.0, 0.0, 3.0]) / 3.5, atol=1e-6)
    raw = make_observer("raw", ANGLES8)
    assert raw.scan_size == 8 and raw.size == 12
    np.testing.assert_allclose(np.asarray(scan_features(raw, RANGES8, 3.5)), np.asarray(RANGES8) / 3.5, atol=1e-7)


def _default_sparse_angles(n):
    return lidar.beam_angles(360, 2 * math.pi)[lidar.sparse_indices(360, n, 2 * math.pi)]


def test_default_region_layouts_on_sixty_beams():
    angles = _default_sparse_angles(60)  # every 6 degrees
    static = make_observer("biom", angles, "static")
    # (-90,-54): -90..-60 (6), (-54,-30): 4, (-30,-12): 3, (-12,12): 4, (12,30): 3, (30,54): 4,
    # (54,90): 6, behind (90,270): 30
    assert [len(m) for m in static.regions] == [6, 4, 3, 4, 3, 4, 6, 30]
    dynamic = make_observer("biom", angles, "dynamic")
    # 45-degree sectors centred at 0, 45, ...: 7 beams (-18..18) around multiples of 90, else 8
    assert [len(m) for m in dynamic.regions] == [7, 8, 7, 8, 7, 8, 7, 8]
    assert DYNAMIC_REGIONS[0] == (-22.5, 22.5)  # the first sector is centred ahead
    assert static.size == dynamic.size == 36
    assert len(STATIC_REGIONS) == 8


# ------------------------------------------------------------------------------ dimensions
def test_documented_dimensions(env_a, env_biom):
    assert env_a.env.observation_size == 45
    assert env_a.reset(jax.random.key(0)).obs.shape == (45,)
    assert envs.make("c", observation="biom", episode_pairs=8).observation_size == 36
    assert envs.make("f", observation="biom", episode_pairs=8).observation_size == 36
    assert envs.make("a", history=3, episode_pairs=8).observation_size == 3 * 41 + 4
    # BIOM with 2 scans: 2 x 32 + 4 (the observation's shape: test_biom_observation_...)
    assert env_biom.env.observation_size == 68
    # the custom region layout sets the size: 3 regions -> 12 features + 4
    env = envs.make("a", observation="biom", region_edges=((-60, 60), (60, 180), (180, 300)),
                    episode_pairs=8)
    assert env.observation_size == 16


def test_auto_layout_follows_movers():
    static = envs.make("c", observation="biom", episode_pairs=8)
    dynamic = envs.make("f", observation="biom", episode_pairs=8)
    assert [len(m) for m in static.observer.regions] == [6, 4, 3, 4, 3, 4, 6, 30]
    assert [len(m) for m in dynamic.observer.regions] == [7, 8, 7, 8, 7, 8, 7, 8]


# ------------------------------------------------------------------------------ bounds
@pytest.fixture(scope="module")
def biom_rollout(env_biom):
    """16 BIOM envs reset and stepped 60 times with random actions in one jitted lax.scan
    (which also checks that step keeps the state's structure): first obs, (obs, done) per step,
    and the final state."""
    env, n_envs, n_steps = env_biom.env, 16, 60

    def run(key):
        k_reset, k_act = jax.random.split(key)
        state = jax.vmap(env.reset)(jax.random.split(k_reset, n_envs))

        def body(s, k):
            a = jax.random.uniform(k, (n_envs, 2), minval=-1.0, maxval=1.0)
            s = jax.vmap(env.step)(s, a)
            return s, (s.obs, s.done)

        last, out = jax.lax.scan(body, state, jax.random.split(k_act, n_steps))
        return state.obs, out, last

    return jax.jit(run)(jax.random.key(0))


def _check_bounds(obs):
    obs = np.asarray(obs)
    assert np.isfinite(obs).all()
    assert obs.min() >= -1.01 and obs.max() <= 1.01, (obs.min(), obs.max())
    assert (obs[..., -4] >= -1.0).all() and (obs[..., -4] < 1.0 + 1e-6).all()  # heading / pi
    assert (obs[..., -3] >= 0.0).all() and (obs[..., -3] <= 1.0).all()  # distance / diagonal
    assert (obs[..., -2] >= 0.0).all()  # v / v_max


def test_biom_observation_stays_bounded_and_history_shifts(biom_rollout):
    first, (obs, done), _ = biom_rollout
    assert first.shape == (16, 68) and obs.shape == (60, 16, 68)
    _check_bounds(first)
    _check_bounds(obs)
    obs, done = np.asarray(obs), np.asarray(done)
    # a fresh episode fills its history with one scan; later the older block is the previous scan
    np.testing.assert_allclose(np.asarray(first)[:, :32], np.asarray(first)[:, 32:64])
    prev, cur = obs[:-1], obs[1:]
    running = done[1:] == 0
    np.testing.assert_allclose(cur[running][:, 32:64], prev[running][:, :32], atol=1e-6)
    assert running.mean() > 0.5
    # the scan features actually vary (not a constant vector)
    assert obs[..., :32].std() > 0.05


def test_raw_observation_stays_bounded_across_scenarios(pool, pool_resets):
    state = jax.tree_util.tree_map(lambda x: x[:64], pool_resets)
    _check_bounds(state.obs)
    key = jax.random.key(9)
    for _ in range(20):
        key, k = jax.random.split(key)
        state = pool.vstep(state, jax.random.uniform(k, (64, 2), minval=-1.0, maxval=1.0))
        _check_bounds(state.obs)
        ranges = np.asarray(state.obs[:, :41]) * 3.5
        assert ranges.min() >= 0.12 - 1e-5 and ranges.max() <= 3.5 + 1e-5


def test_biom_features_come_from_the_sparse_scan(env_biom, biom_rollout):
    *_, last = biom_rollout
    tel = env_biom.telemetry(last)
    sparse = np.asarray(tel["ranges"])[:, env_biom.env.sparse]
    want = jax.vmap(lambda r: scan_features(env_biom.env.observer, r, 3.5))(jnp.asarray(sparse))
    np.testing.assert_allclose(np.asarray(last.obs[:, :32]), np.asarray(want), atol=1e-5)
    # 60 beams, dynamic (auto) layout for a scene with movers
    assert len(env_biom.env.sparse) == 60
    assert [len(m) for m in env_biom.env.observer.regions] == [7, 8, 7, 8, 7, 8, 7, 8]


# ------------------------------------------------------------------------------ bad input
@pytest.mark.parametrize("regions, pattern", [
    (((-90, 90),), "cover the field of view"),  # the back half is missing
    (((-180, 0), (-50, 180)), "cover the field of view"),  # overlap: -45 is in both
    (((-180, 180), (10, 11)), "no beam|cover"),  # an extra region that holds nothing
    (((30, 10), (10, 390)), r"\(30, 10\)"),  # hi <= lo
])
def test_bad_regions_raise_value_error(regions, pattern):
    with pytest.raises(ValueError, match=pattern):
        region_members(ANGLES8, regions)


def test_empty_region_raises_value_error_naming_it():
    # the regions cover the circle once, but (1, 2) falls between two beams
    with pytest.raises(ValueError, match=r"\(1, 2\)"):
        region_members(ANGLES8, ((-180, 1), (1, 2), (2, 180)))


@pytest.mark.parametrize("options, pattern", [
    ({"observation": "rgb"}, "'rgb'"),
    ({"regions": "diagonal"}, "'diagonal'"),
    ({"observation": "biom", "region_edges": ((-90, 90),)}, r"-90, 90"),
    ({"history": 0}, "history = 0"),
    ({"progress_memory": -1}, "progress_memory = -1"),
    ({"trail_memory": -3}, "trail_memory = -3"),
    ({"trail_memory": 2.5}, "trail_memory = 2.5 must be whole control steps"),
    ({"openings": True, "observation": "biom"}, "openings = True needs observation = 'raw'"),
    ({"openings": True, "fov": 3.0}, "openings = True needs a full circle"),
])
def test_bad_observation_options_raise_value_error(options, pattern):
    with pytest.raises(ValueError, match=pattern):
        envs.make("a", episode_pairs=4, **options)


def test_make_observer_rejects_unknown_mode_and_layout():
    with pytest.raises(ValueError, match="'depth'"):
        make_observer("depth", ANGLES8)
    with pytest.raises(ValueError, match="'spiral'"):
        make_observer("biom", ANGLES8, layout="spiral")


def test_past_actions_sit_between_the_scans_and_the_tail_newest_first():
    env = envs.make("a", action_history=2, episode_pairs=8)
    plain = envs.make("a", episode_pairs=8)
    assert env.observation_size == plain.observation_size + 4
    actions = jnp.array([[0.5, -0.25], [1.0, 0.75], [7.0, jnp.nan]])  # the last one is sanitised

    def run(e):
        first = e.reset(jax.random.key(0))
        return first.obs, jax.lax.scan(lambda s, a: (e.step(s, a), None), first, actions)[0]

    first, state = jax.jit(lambda: run(env))()
    base = jax.jit(lambda: run(plain))()[1]
    np.testing.assert_array_equal(np.asarray(first[41:45]), [-1.0, 0.0, -1.0, 0.0])  # stops
    np.testing.assert_allclose(np.asarray(state.obs[41:45]), [1.0, 0.0, 1.0, 0.75])
    other = np.delete(np.asarray(state.obs), np.s_[41:45])
    np.testing.assert_allclose(other, np.asarray(base.obs), atol=1e-6)  # the rest unchanged
    low, high = observation_bounds(env)
    assert (low[41:45] == -1).all() and (high[41:45] == 1).all() and low[-4] == -1


def test_the_progress_memory_counts_the_steps_since_the_closest_approach():
    env = envs.make("a", progress_memory=4, episode_pairs=8)
    plain = envs.make("a", episode_pairs=8)
    assert env.observation_size == plain.observation_size + 2
    step, plain_step = jax.jit(env.step), jax.jit(plain.step)
    state = jax.jit(env.reset)(jax.random.key(3))
    base = jax.jit(plain.reset)(jax.random.key(3))
    np.testing.assert_array_equal(np.asarray(state.obs[-2:]), [0.0, 0.0])
    best, since = float(state.pipeline_state.distance), 0
    counts = []
    # stand still (the count climbs past the horizon), turn away, then steer at the goal
    for t in range(40):
        heading = float(state.obs[41]) * np.pi
        action = ([-1.0, 0.0] if t < 6 else [-1.0, 1.0] if t < 9
                  else [1.0, float(np.clip(2.0 * heading, -1, 1))] if t < 30 else [1.0, 1.0])
        state, base = step(state, jnp.array(action)), plain_step(base, jnp.array(action))
        assert not state.done, "the episode ended: the test needs one episode"
        d = float(state.metrics["distance"])
        best, since = (d, 0) if d < best else (best, since + 1)
        counts.append(since)
        np.testing.assert_allclose(np.asarray(state.obs[-2:]),
                                   [min(since / 4, 1.0), (d - best) / env.diagonal], atol=1e-6)
        np.testing.assert_array_equal(np.asarray(state.obs[:-2]), np.asarray(base.obs))
    assert max(counts) > 4 and counts.count(0) >= 5, counts  # clipped, and restarted
    low, high = observation_bounds(env)
    assert (low[-2:] == 0).all() and (high[-2:] == 1).all() and low[-6] == -1


def test_the_trail_memory_is_the_average_of_past_positions_seen_from_the_robot():
    """A float64 recurrence over the poses the env reports, rotated into the robot's frame, in
    every step of a drive with a turn, across an auto-reset (where the trail restarts at the new
    start), and the rest of the observation unchanged."""
    horizon = 5
    env = envs.make("a", trail_memory=horizon, progress_memory=4, episode_pairs=8, time_limit=6.0)
    plain = envs.make("a", progress_memory=4, episode_pairs=8, time_limit=6.0)
    assert env.observation_size == plain.observation_size + 2
    step, plain_step = jax.jit(env.step), jax.jit(plain.step)
    state = jax.jit(env.reset)(jax.random.key(5))
    base = jax.jit(plain.reset)(jax.random.key(5))
    trail = np.asarray(state.pipeline_state.pose[:2], np.float64)
    np.testing.assert_array_equal(np.asarray(state.obs[-2:]), [0.0, 0.0])  # it starts at the start
    seen, restarts = [], 0
    for t in range(45):  # 30-step episodes: one auto-reset
        action = [0.0, 0.0] if t % 30 < 10 else [0.5, 0.8]  # straight on, then a left turn
        state, base = step(state, jnp.array(action)), plain_step(base, jnp.array(action))
        pose = np.asarray(state.pipeline_state.pose, np.float64)
        if state.done:  # the observation is the new episode's first
            trail, restarts = pose[:2].copy(), restarts + 1
        else:
            trail = trail + (pose[:2] - trail) / horizon
        c, s = math.cos(pose[2]), math.sin(pose[2])
        d = trail - pose[:2]
        expected = np.clip(np.array([c * d[0] + s * d[1], c * d[1] - s * d[0]]) / 3.5, -1, 1)
        np.testing.assert_allclose(np.asarray(state.obs[-2:]), expected, atol=1e-5)
        np.testing.assert_array_equal(np.asarray(state.obs[:-2]), np.asarray(base.obs))
        seen.append(expected)
    seen = np.array(seen)
    assert restarts == 1
    assert seen[5, 0] < -0.01 and abs(seen[5, 1]) < 1e-6, seen[5]  # straight on: behind
    assert seen[20, 1] > 0.005, seen[20]  # turning left: the past lies inside the turn, left
    low, high = observation_bounds(env)
    assert (low[-2:] == -1).all() and (high[-2:] == 1).all() and (low[-4:-2] == 0).all()


def openings_by_definition(ranges: np.ndarray, angles: np.ndarray,
                           sparse: np.ndarray) -> np.ndarray:
    """The oracle, one pair and one sector at a time: per sparse beam, the largest min of two
    neighbouring beams (the last and the first too) over the pairs with a beam in its sector."""
    n = len(ranges)

    def gap(j, k):
        return abs((angles[j] - angles[sparse[k]] + math.pi) % (2 * math.pi) - math.pi)

    def in_sector(j, k):
        return gap(j, k) <= min(gap(j, q) for q in range(len(sparse))) + 1e-4

    return np.array([max(min(ranges[j], ranges[(j + 1) % n]) for j in range(n)
                         if in_sector(j, k) or in_sector((j + 1) % n, k))
                     for k in range(len(sparse))])


@settings(max_examples=25, deadline=None)
@given(layout=st.sampled_from([(72, 9), (360, 41), (40, 40)]), seed=st.integers(0, 2 ** 16))
def test_openings_are_the_widest_gap_two_neighbouring_beams_see(layout, seed):
    n, m = layout
    angles, sparse = lidar.beam_angles(n, 2 * math.pi), lidar.sparse_indices(n, m, 2 * math.pi)
    rng = np.random.default_rng(seed)
    ranges = rng.uniform(0.12, 3.5, n).astype(np.float32)
    ranges[rng.random(n) < 0.1] = 3.5  # dropouts
    got = np.asarray(opening_ranges(jnp.asarray(ranges), opening_pairs(angles, sparse)))
    np.testing.assert_array_equal(got, openings_by_definition(ranges, angles, sparse))


def test_a_gap_between_two_sparse_beams_opens_and_one_dropped_beam_does_not():
    angles, sparse = lidar.beam_angles(360, 2 * math.pi), lidar.sparse_indices(360, 41, 2 * math.pi)
    ranges = np.full(360, 1.0, np.float32)
    between = (sparse[10] + sparse[11]) // 2
    ranges[between - 1:between + 2] = 3.5  # a gap of three beams, seen by no sparse beam
    ranges[sparse[30] + 2] = 3.5  # one beam dropped
    assert (ranges[sparse] == 1.0).all()
    got = np.asarray(opening_ranges(jnp.asarray(ranges), opening_pairs(angles, sparse)))
    opened = np.nonzero(got > 1.0)[0]
    assert 10 in opened or 11 in opened, got
    assert set(opened) <= {10, 11} and got[30] == 1.0


def test_the_openings_follow_the_ranges_in_a_real_scan():
    env = envs.make("c", openings=True, episode_pairs=4)
    plain = envs.make("c", episode_pairs=4)
    assert env.observation_size == plain.observation_size + 41
    keys = jax.random.split(jax.random.key(2), 6)
    states = jax.jit(jax.vmap(env.reset))(keys)
    obs, base = np.asarray(states.obs), np.asarray(jax.jit(jax.vmap(plain.reset))(keys).obs)
    full = np.asarray(jax.vmap(env.telemetry)(states)["ranges"])
    np.testing.assert_allclose(obs[:, :41], base[:, :41], atol=1e-6)  # the same sparse ranges
    np.testing.assert_array_equal(obs[:, 82:], base[:, 41:])  # and the same tail
    for o, r in zip(obs, full):
        expected = openings_by_definition(r, env.angles, env.sparse)
        np.testing.assert_allclose(o[41:82] * 3.5, expected, atol=1e-5)
    assert (obs[:, 41:82] > obs[:, :41] + 0.05).any()  # (c)'s walls have gaps the beams miss
