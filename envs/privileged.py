"""What the critics alone see: features of the simulator's state that the robot's sensors do not
give, for an asymmetric actor-critic (Pinto et al., "Asymmetric Actor Critic for Image-Based
Robot Learning", RSS 2018; the privileged critics of sim-to-real locomotion and navigation).

The actor, and so the exported policy, acts on the observation only; the critics are trained on
``concat(observation, privileged)``. Each name of ``EnvConfig.privileged`` adds its features, in
the order given, to ``info["privileged"]`` of every ``State`` (the reset's and each step's, the
next episode's after an auto-reset, as ``obs`` is):

- ``geodesic`` (3): the shortest-path distance to the goal over the arena's diagonal, clipped to
  [0, 2] (``envs.geodesic``: blocked cells read far), and the cosine and sine of the path's
  heading relative to the robot's yaw. With the geodesic reward this is the potential the reward
  is made of, so the critics see a reward that is a function of what they are given.
- ``fidelity`` (6): this episode's drawn imperfections (``envs.fidelity``), each over the top of
  its range (0 where that top is 0): LiDAR noise, dropout rate, latency, motor noise, coupling,
  and the linear acceleration limit (1 without limits); what a delayed, noisy system's value
  depends on and a single observation cannot show;
- ``movers`` (4 per mover slot): each mover's position relative to the robot, in the robot's frame
  over ``range_max``, and its velocity over the period to come, in the same frame over ``v_max``
  (0 for empty slots): what one scan cannot show of (f)'s traffic.

Measured (experiments/README.md, "The recipe" and "Generalist"): the path is what pays (from
scratch on (c), pooled success 0.864 -> 0.969; held-out layouts 0.829 -> 0.895); the fidelity
alone did not help, nor did the movers, on the (f) specialist or on the generalist (held-out 0.952
-> 0.932, (f) 0.85 -> 0.75).
"""
from __future__ import annotations

from typing import Sequence

import jax.numpy as jnp

from envs import fidelity

NAMES = ("geodesic", "fidelity", "movers")
SIZES = {"geodesic": 3, "fidelity": len(fidelity.NAMES), "movers": 4}
"""Features per name (``movers``: per mover slot)."""
MAX_DISTANCE = 2.0
"""Clip of the geodesic distance in diagonals: a blocked cell's value (``geodesic.UNREACHED``)
reads as far, not as 50 m."""


def size(names: Sequence[str], mover_slots: int) -> int:
    """Features of ``names`` (0 for none) in an env of ``mover_slots`` mover slots."""
    return sum(SIZES[n] * (mover_slots if n == "movers" else 1) for n in names)


def geodesic_features(distance: jnp.ndarray, path_heading: jnp.ndarray,
                      diagonal: float) -> jnp.ndarray:
    """(3,): ``distance`` (m) over ``diagonal`` (m) clipped to [0, ``MAX_DISTANCE``], and the
    cosine and sine of ``path_heading`` (rad, relative to the robot's yaw)."""
    return jnp.stack([jnp.clip(distance / diagonal, 0.0, MAX_DISTANCE), jnp.cos(path_heading),
                      jnp.sin(path_heading)])


def fidelity_features(fid: fidelity.Fidelity, spec: fidelity.Spec) -> jnp.ndarray:
    """(6,): ``fid``'s values in ``fidelity.NAMES``' order, each over its range's top (0 where the
    top is 0); the acceleration's linear limit only."""
    values = (fid.lidar_noise, fid.dropout, fid.latency, fid.motor_noise, fid.coupling,
              fid.accel[0])
    tops = [hi for _, hi in spec.ranges]
    return jnp.stack([jnp.asarray(v, jnp.float32) / top if top > 0 else jnp.zeros((), jnp.float32)
                      for v, top in zip(values, tops)])


def mover_features(now: jnp.ndarray, later: jnp.ndarray, active: jnp.ndarray, pose: jnp.ndarray,
                   dt: float, range_max: float, v_max: float) -> jnp.ndarray:
    """(4 M,): per mover, (x, y) / ``range_max`` and (vx, vy) / ``v_max`` in the frame of ``pose``
    (x m, y m, yaw rad), from its centres ``now`` and ``later`` (M, 2) m, ``dt`` s apart; 0 where
    not ``active`` (M,)."""
    c, s = jnp.cos(pose[2]), jnp.sin(pose[2])

    def robot_frame(v):
        return jnp.stack([c * v[:, 0] + s * v[:, 1], c * v[:, 1] - s * v[:, 0]], axis=-1)

    position = robot_frame(now - pose[:2]) / range_max
    velocity = robot_frame((later - now) / dt) / v_max
    return jnp.where(active[:, None], jnp.concatenate([position, velocity], axis=-1), 0.0).reshape(-1)
