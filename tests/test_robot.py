"""envs.robot: exact unicycle integration against the closed form, the action mapping, the
actuator options, and sanitising of non-finite actions (also through env.step)."""
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from envs import robot

V_MAX, W_MAX = 0.22, 2.84
KEY = jax.random.key(0)


def closed_form(pose, v, w, dt):
    """Unicycle at constant (v, w) from (x, y, yaw) for dt, textbook formulas, float64."""
    x, y, yaw = pose
    if abs(w) < 1e-12:
        return np.array([x + v * dt * math.cos(yaw), y + v * dt * math.sin(yaw), yaw])
    return np.array([x + v / w * (math.sin(yaw + w * dt) - math.sin(yaw)),
                     y - v / w * (math.cos(yaw + w * dt) - math.cos(yaw)),
                     yaw + w * dt])


def wrap(a):
    return (a + math.pi) % (2 * math.pi) - math.pi


def integrate(pose, v, w, dt):
    return np.asarray(robot.integrate(jnp.asarray(pose, jnp.float32), jnp.array([v, w], jnp.float32), dt),
                      np.float64)


def test_straight_line():
    # v = 0.2 for 0.5 s along yaw 30 deg: 0.1 m along (cos 30, sin 30)
    p = integrate([1.0, -1.0, math.pi / 6], 0.2, 0.0, 0.5)
    np.testing.assert_allclose(p, [1.0 + 0.1 * math.cos(math.pi / 6), -1.0 + 0.05, math.pi / 6], atol=1e-6)


def test_pure_rotation_keeps_position():
    p = integrate([0.5, 0.25, 0.0], 0.0, 2.0, 0.2)
    np.testing.assert_allclose(p, [0.5, 0.25, 0.4], atol=1e-6)


def test_quarter_circle_arc():
    # v = w R with R = 1: a quarter turn (w dt = pi/2) from (0, 0) facing +x ends at (1, 1)
    # facing +y (the centre of the turn is (0, 1))
    p = integrate([0.0, 0.0, 0.0], 0.5, 0.5, math.pi)
    np.testing.assert_allclose(p, [1.0, 1.0, math.pi / 2], atol=1e-5)


def test_clockwise_half_circle_wraps_yaw():
    # w < 0: half a clockwise circle of radius 0.5 from (0, 0) facing +y ends at (1, 0) facing -y
    p = integrate([0.0, 0.0, math.pi / 2], 0.5, -1.0, math.pi)
    np.testing.assert_allclose(p[:2], [1.0, 0.0], atol=1e-5)
    assert wrap(p[2] + math.pi / 2) == pytest.approx(0.0, abs=1e-5)


@settings(max_examples=60, deadline=None)
@given(x=st.floats(-2.5, 2.5), y=st.floats(-2.5, 2.5), yaw=st.floats(-math.pi, math.pi),
       v=st.floats(0.0, V_MAX), w=st.floats(-W_MAX, W_MAX), dt=st.sampled_from([0.1, 0.2]))
def test_integrate_matches_closed_form(x, y, yaw, v, w, dt):
    got = integrate([x, y, yaw], v, w, dt)
    want = closed_form([x, y, yaw], v, w, dt)
    np.testing.assert_allclose(got[:2], want[:2], atol=2e-6)
    assert abs(wrap(got[2] - want[2])) < 2e-6
    assert -math.pi - 1e-6 <= got[2] <= math.pi + 1e-6  # yaw is wrapped (float32 pi is 1 ulp > pi)


def test_tiny_turn_rate_is_the_straight_line_limit():
    # w -> 0 must not divide by zero: 1e-7 rad/s is a straight line to float32 precision
    p = integrate([0.0, 0.0, 0.3], 0.22, 1e-7, 0.2)
    np.testing.assert_allclose(p, closed_form([0.0, 0.0, 0.3], 0.22, 0.0, 0.2), atol=1e-6)
    assert np.isfinite(integrate([0.0, 0.0, 0.3], 0.22, 0.0, 0.2)).all()


# -------------------------------------------------------------------------- action mapping
@pytest.mark.parametrize("action, vel", [
    ((-1.0, 0.0), (0.0, 0.0)), ((1.0, 0.0), (V_MAX, 0.0)), ((0.0, 0.0), (V_MAX / 2, 0.0)),
    ((0.5, 1.0), (0.75 * V_MAX, W_MAX)), ((-0.5, -1.0), (0.25 * V_MAX, -W_MAX)),
    ((1.0, -0.25), (V_MAX, -0.25 * W_MAX)),
])
def test_action_to_velocity(action, vel):
    got = np.asarray(robot.action_to_velocity(jnp.array(action)))
    np.testing.assert_allclose(got, vel, atol=1e-6)


@settings(max_examples=50, deadline=None)
@given(a0=st.floats(allow_nan=True, allow_infinity=True, width=32),
       a1=st.floats(allow_nan=True, allow_infinity=True, width=32))
def test_any_action_maps_into_the_velocity_box(a0, a1):
    act = robot.sanitize_action(jnp.array([a0, a1], jnp.float32))
    v, w = np.asarray(robot.action_to_velocity(act))
    assert 0.0 <= v <= V_MAX + 1e-7
    assert -W_MAX - 1e-6 <= w <= W_MAX + 1e-6


@pytest.mark.parametrize("action, vel", [
    ((1.0, 0.0), (V_MAX, 0.0)), ((1.0, 1.0), (0.0, W_MAX)),  # at full turn: on the spot
    ((0.0, 0.5), (0.5 * (V_MAX - 0.08 * 0.5 * W_MAX), 0.5 * W_MAX)),
    ((1.0, -0.25), (V_MAX - 0.08 * 0.25 * W_MAX, -0.25 * W_MAX)), ((-1.0, 0.7), (0.0, 0.7 * W_MAX)),
])
def test_wheel_limited_actions_map_into_what_the_wheels_drive(action, vel):
    got = np.asarray(robot.action_to_velocity(jnp.array(action), V_MAX, W_MAX, wheel_limited=True))
    np.testing.assert_allclose(got, vel, atol=1e-6)


@settings(max_examples=50, deadline=None)
@given(a0=st.floats(-1, 1, width=32), a1=st.floats(-1, 1, width=32),
       coupling=st.floats(0, 1, width=32))
def test_wheel_coupling_never_binds_on_a_wheel_limited_action(a0, a1, coupling):
    cmd = robot.action_to_velocity(jnp.array([a0, a1], jnp.float32), V_MAX, W_MAX, True)
    v, w = np.asarray(cmd)
    assert v <= max(V_MAX - 0.08 * abs(w), 0.0) + 1e-6
    np.testing.assert_array_equal(actuate(cmd, coupling=jnp.float32(coupling)), np.asarray(cmd))


def test_sanitize_action():
    got = np.asarray(robot.sanitize_action(jnp.array([jnp.nan, jnp.inf, -jnp.inf, 3.0, -7.0, 0.3])))
    np.testing.assert_array_equal(got, np.array([0.0, 0.0, 0.0, 1.0, -1.0, 0.3], np.float32))


# -------------------------------------------------------------------------- actuator options
def actuate(cmd, prev=(0.0, 0.0), dt=0.2, coupling=False, accel=None, noise=0.0, key=KEY):
    return np.asarray(robot.apply_actuators(jnp.array(cmd), jnp.array(prev), key, dt, V_MAX,
                                            coupling, accel, noise))


def test_actuators_default_pass_the_command_through():
    np.testing.assert_allclose(actuate([0.2, -1.5]), [0.2, -1.5], atol=1e-7)


@pytest.mark.parametrize("cmd, expected", [
    # |v| + 0.08 |w| <= 0.22: the turn is kept, v is reduced to fit
    ((0.22, 0.0), (0.22, 0.0)),
    ((0.22, 1.0), (0.14, 1.0)),
    ((0.10, 1.0), (0.10, 1.0)),  # already fits
    ((0.22, -2.0), (0.06, -2.0)),
    ((0.22, 2.84), (0.0, 2.84)),  # 0.08 * 2.84 = 0.2272 > 0.22: no forward speed left
])
def test_wheel_coupling(cmd, expected):
    got = actuate(cmd, coupling=True)
    np.testing.assert_allclose(got, expected, atol=1e-6)
    assert abs(got[0]) + 0.08 * abs(got[1]) <= V_MAX + 1e-6 or got[0] == 0.0


def test_acceleration_limits_ramp_up_and_down():
    # (0.5 m/s^2, 3.2 rad/s^2) at dt = 0.2: at most 0.1 m/s and 0.64 rad/s change per step
    limits = (0.5, 3.2)
    vel = np.zeros(2)
    seen = []
    for _ in range(4):
        vel = actuate([0.22, -2.84], prev=vel, accel=limits)
        seen.append(vel)
    np.testing.assert_allclose(seen, [[0.1, -0.64], [0.2, -1.28], [0.22, -1.92], [0.22, -2.56]], atol=1e-6)
    # braking from full speed to zero is limited too
    np.testing.assert_allclose(actuate([0.0, 0.0], prev=[0.22, 2.0], accel=limits), [0.12, 1.36], atol=1e-6)
    # small changes pass unchanged
    np.testing.assert_allclose(actuate([0.15, 0.5], prev=[0.1, 0.2], accel=limits), [0.15, 0.5], atol=1e-6)


def test_motor_noise_is_multiplicative_and_keeps_v_in_range():
    keys = jax.random.split(KEY, 2000)
    vel = np.asarray(jax.jit(jax.vmap(lambda k: robot.apply_actuators(
        jnp.array([0.2, 1.0]), jnp.zeros(2), k, 0.2, V_MAX, False, None, 0.1)))(keys))
    assert vel[:, 0].min() >= 0.0 and vel[:, 0].max() <= V_MAX + 1e-7
    assert np.std(vel[:, 1]) == pytest.approx(0.1, rel=0.1)  # sigma 0.1 relative on w = 1
    assert np.mean(vel[:, 1]) == pytest.approx(1.0, abs=0.01)


# -------------------------------------------------------------------------- through the env
def test_non_finite_actions_are_sanitised_in_env_step(env_a):
    state = env_a.reset(jax.random.key(3))
    # NaN -> 0 (half speed), +-inf -> 0 as well, then clipped: same as the clean action
    for bad, clean in [((np.nan, np.nan), (0.0, 0.0)), ((np.inf, -np.inf), (0.0, 0.0)),
                       ((5.0, np.nan), (1.0, 0.0)), ((-np.inf, -9.0), (0.0, -1.0))]:
        s_bad = env_a.step(state, jnp.array(bad, jnp.float32))
        s_clean = env_a.step(state, jnp.array(clean, jnp.float32))
        np.testing.assert_array_equal(np.asarray(s_bad.pipeline_state.pose),
                                      np.asarray(s_clean.pipeline_state.pose))
        np.testing.assert_array_equal(np.asarray(s_bad.obs), np.asarray(s_clean.obs))
        assert float(s_bad.reward) == float(s_clean.reward)
    # and a whole episode of garbage stays finite
    s = state
    garbage = jnp.array([np.nan, np.inf], jnp.float32)
    for _ in range(30):
        s = env_a.step(s, garbage)
        assert np.isfinite(np.asarray(s.obs)).all() and np.isfinite(float(s.reward))
        assert np.isfinite(np.asarray(s.pipeline_state.pose)).all()
        assert np.isfinite(np.asarray(s.pipeline_state.vel)).all()


def test_env_step_moves_the_robot_by_the_closed_form(env_a):
    # from a reset state, action (1, 0.5) -> v = 0.22, w = 1.42 for dt = 0.2
    state = env_a.reset(jax.random.key(5))
    pose0 = np.asarray(state.pipeline_state.pose, np.float64)
    s = env_a.step(state, jnp.array([1.0, 0.5]))
    if float(s.done):  # a new episode began (cannot happen from a valid start in one step)
        pytest.fail("one step from a valid start ended the episode")
    got = np.asarray(s.pipeline_state.pose, np.float64)
    want = closed_form(pose0, V_MAX, 0.5 * W_MAX, 0.2)
    np.testing.assert_allclose(got[:2], want[:2], atol=1e-5)
    assert abs(wrap(got[2] - want[2])) < 1e-5
    np.testing.assert_allclose(np.asarray(s.pipeline_state.vel), [V_MAX, 0.5 * W_MAX], atol=1e-6)
    # the observation's last two entries are the executed (v / v_max, w / w_max)
    np.testing.assert_allclose(np.asarray(s.obs[-2:]), [1.0, 0.5], atol=1e-6)
