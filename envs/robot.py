"""TurtleBot3 Burger kinematics: action mapping, actuator options and exact unicycle integration.

Action ``a`` in [-1, 1]^2 maps to ``v = (a0 + 1) / 2 * v_max`` in [0, v_max] m/s and
``w = a1 * w_max`` in [-w_max, w_max] rad/s (v_max 0.22 m/s, w_max 2.84 rad/s: the Burger's data
sheet); or, ``wheel_limited``, to ``v = (a0 + 1) / 2 * max(v_max - (track / 2) |w|, 0)``: no
action then asks for a speed the wheel-speed limit below takes away (at full turn the robot turns
on the spot). Optional actuator effects, all off by default:

- wheel coupling: the wheel-speed limit of a differential drive, ``|v| + (track / 2) |w| <= v_max``
  with track 0.16 m; ``v`` is reduced to fit (the turn is kept, as the ROS velocity smoother does);
- acceleration limits ``(a_v m/s^2, a_w rad/s^2)`` on the change of (v, w) per control period;
- motor noise: multiplicative Gaussian noise of relative standard deviation ``motor_noise``.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

V_MAX, W_MAX, HALF_TRACK, RADIUS = 0.22, 2.84, 0.08, 0.105


def sanitize_action(action: jnp.ndarray) -> jnp.ndarray:
    """Non-finite entries become 0, the rest is clipped to [-1, 1]."""
    return jnp.clip(jnp.where(jnp.isfinite(action), action, 0.0), -1.0, 1.0)


def action_to_velocity(action: jnp.ndarray, v_max: float = V_MAX, w_max: float = W_MAX,
                       wheel_limited: bool = False) -> jnp.ndarray:
    """(v m/s, w rad/s) commanded by a sanitised action in [-1, 1]^2 (any leading batch axes)."""
    w = action[..., 1] * w_max
    top = jnp.maximum(v_max - HALF_TRACK * jnp.abs(w), 0.0) if wheel_limited else v_max
    return jnp.stack([(action[..., 0] + 1.0) * 0.5 * top, w], axis=-1)


def apply_actuators(cmd: jnp.ndarray, prev: jnp.ndarray, key: jax.Array, dt: float, v_max: float,
                    wheel_coupling: bool | jnp.ndarray = False,
                    accel_limits: tuple[float, float] | jnp.ndarray | None = None,
                    motor_noise: float | jnp.ndarray = 0.0) -> jnp.ndarray:
    """The (v, w) the robot actually drives given the command ``cmd`` and last period's ``prev``.
    ``wheel_coupling`` may be a weight in [0, 1] of the wheel-speed limit (True = 1), and the
    options may be traced values (a per-episode ``envs.fidelity.Fidelity``); a Python False, None
    or 0 compiles the effect out."""
    vel = cmd
    if accel_limits is not None:
        step = jnp.asarray(accel_limits, cmd.dtype) * dt
        vel = prev + jnp.clip(vel - prev, -step, step)
    if not _is_off(motor_noise):
        vel = vel * (1.0 + motor_noise * jax.random.normal(key, (2,), cmd.dtype))
    v = jnp.clip(vel[0], 0.0, v_max)
    if not _is_off(wheel_coupling):
        v = jnp.clip(v, 0.0, jnp.maximum(v_max - wheel_coupling * HALF_TRACK * jnp.abs(vel[1]), 0.0))
    return jnp.stack([v, vel[1]])


def _is_off(option) -> bool:
    return isinstance(option, (bool, int, float)) and not option


def integrate(pose: jnp.ndarray, vel: jnp.ndarray, dt: float) -> jnp.ndarray:
    """Exact unicycle motion over ``dt`` at constant (v, w) from pose (x, y, yaw): the chord of the
    arc, ``v dt sinc(w dt / 2)`` long, taken along the mid-arc heading ``yaw + w dt / 2``."""
    v, w = vel[0], vel[1]
    half_turn = 0.5 * w * dt
    chord = v * dt * jnp.sinc(half_turn / jnp.pi)
    heading = pose[2] + half_turn
    yaw = jnp.mod(pose[2] + w * dt + jnp.pi, 2 * jnp.pi) - jnp.pi
    return jnp.stack([pose[0] + chord * jnp.cos(heading), pose[1] + chord * jnp.sin(heading), yaw])
