"""Sensor and actuator fidelity drawn per episode, so that one compiled step serves a distribution.

A ``Fidelity`` is this episode's imperfections, carried in ``SimState`` and drawn at every reset:

- ``lidar_noise``: Gaussian range noise, sigma in m (the LDS-01's accuracy is about 0.01 m);
- ``dropout``: probability that a beam returns nothing. The LDS-01 driver reports a missing return
  as 0 and Gazebo as inf; ROBOTIS' TurtleBot3 code and our controller (``lt_sac.controller``) map
  both to ``range_max`` (inf -> 3.5, NaN -> 0), so a dropped beam reads ``range_max`` here;
- ``latency``: control steps (int) between an action and its execution (0: none; each env keeps a
  queue of the last ``max_latency`` actions);
- ``motor_noise``: relative sigma of the executed (v, w);
- ``coupling``: weight in [0, 1] of the wheel-speed limit ``|v| + 0.08 |w| <= v_max`` (1: the
  Burger's track, ``envs.robot``);
- ``accel``: (linear m/s^2, angular rad/s^2) limits on the change of (v, w) per second.

Where they come from (``spec_of``): the static options of ``EnvConfig`` (``lidar_noise``,
``dropout``, ``latency``, ``motor_noise``, ``wheel_coupling``, ``accel_limits``) fix a value for
every episode, and ``EnvConfig.randomize`` = ((name, lo, hi), ...) replaces a value by a uniform
draw per episode from [lo, hi] (latency: an integer in lo..hi; accel: the linear limit, the angular
one in the ratio of the static ``accel_limits`` when given, else of w_max / v_max, i.e. the same
time to full speed). An effect that no episode can have
is compiled out (``Spec.on``), so the defaults cost nothing.
"""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from envs import lidar

NAMES = ("lidar_noise", "dropout", "latency", "motor_noise", "coupling", "accel")
"""What ``EnvConfig.randomize`` may draw per episode."""
NO_LIMIT = 1.0e6
"""Acceleration limit (per s^2) that never binds: the value of an episode without limits."""


class Fidelity(NamedTuple):
    """One episode's imperfections (leading axes when batched)."""

    lidar_noise: jnp.ndarray  # () m
    dropout: jnp.ndarray  # () probability per beam and step
    latency: jnp.ndarray  # () int32 control steps
    motor_noise: jnp.ndarray  # () relative sigma
    coupling: jnp.ndarray  # () weight of the wheel-speed limit
    accel: jnp.ndarray  # (2,) m/s^2, rad/s^2


class Spec(NamedTuple):
    """Static: per name, the (lo, hi) range an episode's value is drawn from (lo = hi: fixed)."""

    ranges: tuple  # ((lo, hi), ...) in the order of NAMES; accel's are linear limits
    accel_ratio: float  # angular over linear acceleration limit
    max_latency: int  # length of the action queue

    def on(self, name: str) -> bool:
        """Whether any episode can have effect ``name`` (otherwise it is compiled out)."""
        lo, hi = self.ranges[NAMES.index(name)]
        if name == "accel":
            return lo < NO_LIMIT
        return hi > 0


def spec_of(config) -> Spec:
    """The ``Spec`` of an ``EnvConfig``: its static values, with ``randomize``'s ranges on top.
    Raises ValueError naming a bad entry of ``randomize``."""
    accel = config.accel_limits
    fixed = {"lidar_noise": config.lidar_noise, "dropout": config.dropout,
             "latency": int(config.latency), "motor_noise": config.motor_noise,
             "coupling": float(config.wheel_coupling),
             "accel": accel[0] if accel is not None else NO_LIMIT}
    ratio = accel[1] / accel[0] if accel is not None else config.w_max / config.v_max
    ranges = {k: (float(v), float(v)) for k, v in fixed.items()}
    for entry in config.randomize:
        if len(entry) != 3 or entry[0] not in NAMES:
            raise ValueError(f"randomize entry {entry!r} must be (name, lo, hi) with name one of "
                             f"{', '.join(NAMES)}")
        name, lo, hi = entry
        if not 0 <= lo <= hi:
            raise ValueError(f"randomize {name}: range ({lo}, {hi}) must have 0 <= lo <= hi")
        if name in ("dropout", "coupling") and hi > 1:
            raise ValueError(f"randomize {name}: hi = {hi} must be <= 1")
        if name == "latency" and (lo != int(lo) or hi != int(hi)):
            raise ValueError(f"randomize latency: ({lo}, {hi}) must be whole control steps")
        if name == "accel" and lo == 0:
            raise ValueError("randomize accel: lo must be > 0 (m/s^2)")
        ranges[name] = (float(lo), float(hi))
    return Spec(tuple(ranges[k] for k in NAMES), float(ratio), int(ranges["latency"][1]))


def draw(key: jax.Array, spec: Spec) -> Fidelity:
    """This episode's ``Fidelity``: each value uniform in its range (one draw of six numbers)."""
    u = jax.random.uniform(key, (len(NAMES),))
    lo = jnp.array([r[0] for r in spec.ranges], jnp.float32)
    hi = jnp.array([r[1] for r in spec.ranges], jnp.float32)
    value = lo + (hi - lo) * u
    i = NAMES.index
    k_lo, k_hi = spec.ranges[i("latency")]
    latency = jnp.minimum(jnp.floor(k_lo + (k_hi - k_lo + 1) * u[i("latency")]), k_hi)
    accel = value[i("accel")]
    return Fidelity(lidar_noise=value[i("lidar_noise")], dropout=value[i("dropout")],
                    latency=latency.astype(jnp.int32), motor_noise=value[i("motor_noise")],
                    coupling=value[i("coupling")],
                    accel=jnp.stack([accel, accel * spec.accel_ratio]))


def actuator_options(fidelity: Fidelity, spec: Spec) -> tuple:
    """(coupling, accel limits, motor noise) for ``envs.robot.apply_actuators``: this episode's
    values, or the Python False / None / 0.0 that compile an effect out when no episode has it."""
    return (fidelity.coupling if spec.on("coupling") else False,
            fidelity.accel if spec.on("accel") else None,
            fidelity.motor_noise if spec.on("motor_noise") else 0.0)


def corrupt_scan(key: jax.Array, ranges: jnp.ndarray, fidelity: Fidelity, spec: Spec,
                 range_min: float, range_max: float) -> jnp.ndarray:
    """``ranges`` (m, any shape) with this episode's noise (clipped back to [range_min,
    range_max]) and dropouts (read as ``range_max``)."""
    if spec.on("lidar_noise"):  # ``key`` itself: the noise of the static option as it always was
        ranges = lidar.add_range_noise(key, ranges, fidelity.lidar_noise, range_min, range_max)
    if spec.on("dropout"):
        dropped = jax.random.uniform(jax.random.fold_in(key, 1), ranges.shape) < fidelity.dropout
        ranges = jnp.where(dropped, range_max, ranges)
    return ranges


def delay(queue: jnp.ndarray, action: jnp.ndarray, latency: jnp.ndarray,
          spec: Spec) -> tuple[jnp.ndarray, jnp.ndarray]:
    """(the action executed now, the new queue): ``queue`` (K, 2) holds the last K actions, newest
    first; with ``latency`` k > 0 the action of k steps ago is executed, else ``action``."""
    executed = action
    if spec.max_latency > 0:
        delayed = queue[jnp.clip(latency - 1, 0, queue.shape[0] - 1)]
        executed = jnp.where(latency > 0, delayed, action)
    return executed, jnp.concatenate([action[None], queue[:-1]], axis=0)
