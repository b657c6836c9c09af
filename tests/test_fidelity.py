"""Per-episode fidelity (envs.fidelity): ranges from the static options and ``randomize``, the draw,
the action queue against a hand-shifted action sequence, dropouts and noise through the env, and
the static options' old meaning kept."""
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from envs import fidelity, robot
from envs.config import EnvConfig

RANGE_MAX = 3.5


def spec(**options):
    return EnvConfig(**options).fidelity_spec()


def test_static_options_fix_every_episode_and_defaults_compile_everything_out():
    default = spec()
    assert not any(default.on(n) for n in fidelity.NAMES) and default.max_latency == 0
    fixed = spec(lidar_noise=0.01, dropout=0.1, latency=True, motor_noise=0.05, wheel_coupling=True,
                 accel_limits=(0.5, 3.2))
    assert dict(zip(fidelity.NAMES, fixed.ranges)) == {
        "lidar_noise": (0.01, 0.01), "dropout": (0.1, 0.1), "latency": (1.0, 1.0),
        "motor_noise": (0.05, 0.05), "coupling": (1.0, 1.0), "accel": (0.5, 0.5)}
    assert fixed.accel_ratio == pytest.approx(6.4) and fixed.max_latency == 1
    f = fidelity.draw(jax.random.key(0), fixed)
    assert int(f.latency) == 1 and float(f.coupling) == 1.0
    np.testing.assert_allclose(np.asarray(f.accel), [0.5, 3.2], rtol=1e-6)


def test_draws_cover_their_ranges_and_latency_is_uniform_over_whole_steps():
    s = spec(randomize=(("lidar_noise", 0.0, 0.02), ("latency", 0, 2), ("accel", 0.5, 1.0)))
    draws = jax.vmap(lambda k: fidelity.draw(k, s))(jax.random.split(jax.random.key(1), 6000))
    noise, latency = np.asarray(draws.lidar_noise), np.asarray(draws.latency)
    assert noise.min() >= 0 and noise.max() <= 0.02 and noise.std() > 0.005
    np.testing.assert_allclose(np.bincount(latency, minlength=3) / 6000, [1 / 3] * 3, atol=0.03)
    accel = np.asarray(draws.accel)
    assert accel[:, 0].min() >= 0.5 and accel[:, 0].max() <= 1.0
    np.testing.assert_allclose(accel[:, 1] / accel[:, 0], 2.84 / 0.22, rtol=1e-5)


@pytest.mark.parametrize("entry, pattern", [
    (("speed", 0, 1), "name one of lidar_noise"),
    (("dropout", 0.2, 0.1), r"range \(0.2, 0.1\)"),
    (("dropout", 0, 1.5), "hi = 1.5 must be <= 1"),
    (("latency", 0, 1.5), "whole control steps"),
    (("accel", 0, 1), "lo must be > 0"),
    (("lidar_noise", 0.1), "must be \\(name, lo, hi\\)"),
])
def test_bad_randomize_entries_raise_naming_them(entry, pattern):
    with pytest.raises(ValueError, match=pattern):
        EnvConfig(randomize=(entry,))


def test_queue_executes_the_action_of_k_steps_ago():
    s = spec(randomize=(("latency", 0, 3),))
    queue = jnp.zeros((3, 2))
    actions = [jnp.full(2, float(i + 1)) for i in range(6)]
    for k in (0, 1, 2, 3):
        q, executed = queue, []
        for a in actions:
            out, q = fidelity.delay(q, a, jnp.asarray(k), s)
            executed.append(float(out[0]))
        assert executed == [0.0] * k + [float(i + 1) for i in range(6 - k)]


def _drive(env, actions, keys):
    """Poses (keys, T, 3) after each of ``actions`` from resets with ``keys`` (ints), and each
    run's drawn latency; one compile per env."""
    def run(key):
        state = env.reset(key)
        final, poses = jax.lax.scan(lambda s, a: (env.step(s, a),) * 2, state,
                                    jnp.asarray(actions, jnp.float32))
        return poses.pipeline_state.pose, state.pipeline_state.fidelity.latency
    poses, latency = jax.jit(jax.vmap(run))(jax.vmap(jax.random.key)(jnp.asarray(keys)))
    return np.asarray(poses), np.asarray(latency)


ACTIONS = [(1.0, 0.5), (0.5, -1.0), (1.0, 1.0), (-0.2, 0.3), (0.8, 0.0), (1.0, -0.6)]
STOP = (-1.0, 0.0)


def test_latency_of_two_steps_drives_the_actions_two_steps_late():
    got, _ = _drive(envs.make("a", latency=2, episode_pairs=8), ACTIONS, [0])
    want, _ = _drive(envs.make("a", episode_pairs=8), [STOP, STOP] + ACTIONS[:-2], [0])
    np.testing.assert_allclose(got, want, atol=1e-6)


def test_a_randomised_latency_behaves_like_the_static_option_of_its_value():
    keys = list(range(12))
    got, latency = _drive(envs.make("a", randomize=(("latency", 0, 2),), episode_pairs=8), ACTIONS,
                          keys)
    assert set(latency.tolist()) == {0, 1, 2}
    for k in (0, 1, 2):
        want, _ = _drive(envs.make("a", latency=k, episode_pairs=8), ACTIONS, keys)
        np.testing.assert_allclose(got[latency == k], want[latency == k], atol=1e-6)


def test_dropouts_read_range_max_at_their_rate():
    ranges = jnp.full((20000,), 1.0)
    f = fidelity.draw(jax.random.key(0), spec(dropout=0.3))
    out = np.asarray(fidelity.corrupt_scan(jax.random.key(5), ranges, f, spec(dropout=0.3), 0.12,
                                           RANGE_MAX))
    assert set(np.unique(out)) == {1.0, RANGE_MAX}
    assert np.mean(out == RANGE_MAX) == pytest.approx(0.3, abs=0.015)
    every = envs.make("a", dropout=1.0, episode_pairs=8)  # raw scan / range_max: all ones
    state = every.step(every.reset(jax.random.key(0)), jnp.zeros(2))
    np.testing.assert_array_equal(np.asarray(state.obs[:41]), 1.0)


def test_noise_level_is_drawn_per_episode():
    env = envs.make("b", randomize=(("lidar_noise", 0.0, 0.05),), episode_pairs=8)
    clean = envs.make("b", episode_pairs=8)
    levels, spreads = [], []
    for key in range(8):
        state = env.reset(jax.random.key(key))
        a = env.step(state, jnp.array(STOP))
        b = clean.step(clean.reset(jax.random.key(key)), jnp.array(STOP))
        diff = (np.asarray(a.obs[:41]) - np.asarray(b.obs[:41])) * RANGE_MAX
        inside = (np.asarray(b.obs[:41]) < 0.9) & (np.asarray(b.obs[:41]) > 0.1)  # not clipped
        levels.append(float(state.pipeline_state.fidelity.lidar_noise))
        spreads.append(diff[inside].std())
    assert np.corrcoef(levels, spreads)[0, 1] > 0.9


def test_coupling_weight_scales_the_wheel_speed_limit():
    v = robot.apply_actuators(jnp.array([0.22, 2.0]), jnp.zeros(2), jax.random.key(0), 0.2, 0.22,
                              jnp.asarray(0.5))
    np.testing.assert_allclose(np.asarray(v), [0.22 - 0.5 * 0.08 * 2.0, 2.0], atol=1e-6)


def test_wheel_limited_actions_drive_what_full_coupling_leaves_at_full_speed():
    """Through env.step: full speed ahead while turning drives what the wheel limit at full strength
    leaves, whatever coupling the episode drew; a half-speed action is half of that limit."""
    limited = envs.make("b", wheel_limited_actions=True, randomize=(("coupling", 0.0, 1.0),),
                        episode_pairs=8)
    coupled = envs.make("b", wheel_coupling=True, episode_pairs=8)
    top = 0.22 - 0.08 * 0.5 * 2.84
    couplings = []
    for seed in range(4):
        key = jax.random.key(seed)
        state = limited.reset(key)
        couplings.append(float(state.pipeline_state.fidelity.coupling))
        for env, start in ((limited, state), (coupled, coupled.reset(key))):
            vel = env.step(start, jnp.array([1.0, 0.5])).pipeline_state.vel
            np.testing.assert_allclose(np.asarray(vel), [top, 0.5 * 2.84], atol=1e-6)
        half = limited.step(state, jnp.array([0.0, 0.5])).pipeline_state.vel
        np.testing.assert_allclose(float(half[0]), 0.5 * top, atol=1e-6)
    assert np.ptp(couplings) > 0.1  # the episodes drew different couplings


def test_static_noise_keeps_its_stream():
    """The static option draws the same noise as before per-episode fidelity existed: the scan
    noise of a step is ``lidar.add_range_noise`` with the step's noise key."""
    env = envs.make("b", lidar_noise=0.01, episode_pairs=8)
    clean = envs.make("b", episode_pairs=8)
    state, base = env.reset(jax.random.key(3)), clean.reset(jax.random.key(3))
    a, b = env.step(state, jnp.zeros(2)), clean.step(base, jnp.zeros(2))
    k_noise = jax.random.fold_in(jax.random.split(state.pipeline_state.key)[1], 2)
    want = np.clip(np.asarray(b.obs[:41]) * RANGE_MAX + 0.01 * np.asarray(
        jax.random.normal(k_noise, (41,))), 0.12, RANGE_MAX) / RANGE_MAX
    np.testing.assert_allclose(np.asarray(a.obs[:41]), want, atol=1e-5)
    assert math.isclose(float(state.pipeline_state.fidelity.lidar_noise), 0.01, rel_tol=1e-6)
