"""Rewards: the paper's plain reward (Eq. 13-16), its IBRM stagnation rule (Eq. 17-18), and a
potential-based alternative.

``plain`` (Eq. 13, one branch per step, checked in this order): collision -> r_collision (-4);
goal -> r_goal (+8); otherwise R_d + w_a R_a with R_d = d_prev - d_now if positive else -0.5 and
R_a = pi - |heading| - heading_offset. ``heading_offset`` is our correction, 0 in the paper: with
0 the heading term is never negative, so creeping toward the goal earns about +0.31 per step
forever, more than the +8 of arriving, and SAC learns to creep until the timeout; ``pi`` makes it
``-|heading|`` (never positive), which removes that optimum.

``ibrm`` is ``plain`` with the invalid-behaviour mechanism: a step is invalid when the Manhattan
displacement ``|dx| + |dy| < eps_p`` and ``|v| + |w| < eps_a`` (executed v in m/s, w in rad/s);
after ``stagnation_steps`` (N = 4) consecutive invalid steps the step's reward is r_stuck (-2) and
the episode ends with outcome "stagnation". Table 1 gives eps_p = 0.1, but a step moves at most
0.044 m at dt = 0.2 s, so read literally (``eps_p_unit="step"``, the default, the paper's text) the
displacement test always passes and only the action test matters; ``eps_p_unit="second"`` reads
eps_p as a speed (m/s), i.e. eps_p * dt metres per step.

``potential`` adds every term instead of choosing one: progress d_prev - d_now unclipped (the
potential-based shaping of Phi = -distance, which cannot change the optimal policy), plus
``-w_a |heading|`` (never positive), plus r_goal / r_collision on arrival / collision.

``geodesic`` is ``potential`` with Phi = -(shortest-path distance on the robot's free space,
``envs.geodesic``) and the heading measured from the direction of that path instead of the
straight line to the goal: a detour round a wall to its gap is then progress, not a loss. The
distance is the env's to give (``reward_terms`` takes distances and a heading, whichever they are).

``proximity`` (every mode, off by default: weight 0) adds ``w_p max(0, 1 - c / margin)`` per step,
with ``c`` the clearance between the robot's disc and the nearest obstacle, mover or wall (m): a
penalty that grows linearly from 0 at ``margin`` to ``w_p`` at contact, the obstacle-proximity term
of many LiDAR-navigation rewards (e.g. Long et al., ICRA 2018). The movers ignore the robot, so the
berth it keeps is what avoids them. ``mover_proximity`` is the same term on the clearance to the
nearest mover alone, with a margin of its own (default 0.5 m): the discomfort distance of crowd
navigation (e.g. Chen et al., "Crowd-Robot Interaction", ICRA 2019), a wider berth for what moves.
"""
from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp

MODES = ("plain", "ibrm", "potential", "geodesic")
TERMS = ("progress", "heading", "goal", "collision", "stagnation")
"""The terms of every reward; ``proximity`` and ``mover_proximity`` join them when their weights
are not 0 (``term_names``)."""


class RewardParams(NamedTuple):
    """Constants of the reward (Table 1 defaults; see the module docstring)."""

    mode: str = "plain"
    goal: float = 8.0
    collision: float = -4.0
    stuck: float = -2.0
    heading_weight: float = 0.1
    heading_offset: float = 0.0
    no_progress: float = -0.5
    eps_p: float = 0.1
    eps_a: float = 0.1
    eps_p_unit: str = "step"
    stagnation_steps: int = 4
    proximity: float = 0.0
    proximity_margin: float = 0.3
    mover_proximity: float = 0.0
    mover_proximity_margin: float = 0.5


def term_names(params: RewardParams) -> tuple[str, ...]:
    """The keys of ``reward_terms`` under ``params``: ``TERMS``, then each proximity term whose
    weight is not 0."""
    return TERMS + tuple(name for name, weight in (("proximity", params.proximity),
                                                   ("mover_proximity", params.mover_proximity))
                         if weight)


def invalid_step(displacement: jnp.ndarray, vel: jnp.ndarray, params: RewardParams,
                 dt: float) -> jnp.ndarray:
    """Eq. 17: the step moved less than eps_p (Manhattan, m) and commanded |v| + |w| < eps_a."""
    eps_p = params.eps_p * (dt if params.eps_p_unit == "second" else 1.0)
    return (displacement < eps_p) & (jnp.abs(vel[0]) + jnp.abs(vel[1]) < params.eps_a)


def stagnation_counter(counter: jnp.ndarray, invalid: jnp.ndarray) -> jnp.ndarray:
    """Eq. 18: consecutive invalid steps; any valid step resets it to 0."""
    return jnp.where(invalid, counter + 1, 0)


def reward_terms(params: RewardParams, d_prev, d_now, heading, reached, collided,
                 stuck, clearance=jnp.inf, mover_clearance=jnp.inf) -> dict[str, jnp.ndarray]:
    """Each term of this step's reward (their sum is the reward), keyed by ``term_names(params)``;
    ``clearance`` and ``mover_clearance`` (m) are the robot's to the nearest obstacle and to the
    nearest mover after the step (only the proximity terms read them)."""
    terms = _task_terms(params, d_prev, d_now, heading, reached, collided, stuck)
    for name, weight, margin, c in (
            ("proximity", params.proximity, params.proximity_margin, clearance),
            ("mover_proximity", params.mover_proximity, params.mover_proximity_margin,
             mover_clearance)):
        if weight:
            near = jnp.clip(1.0 - jnp.asarray(c) / margin, 0.0, 1.0)
            terms[name] = (weight * near).astype(jnp.float32)
    return terms


def _task_terms(params: RewardParams, d_prev, d_now, heading, reached, collided,
                stuck) -> dict[str, jnp.ndarray]:
    """The terms of ``params.mode`` (all but proximity)."""
    f32 = jnp.float32
    if params.mode in ("potential", "geodesic"):
        return {"progress": (d_prev - d_now).astype(f32),
                "heading": (-params.heading_weight * jnp.abs(heading)).astype(f32),
                "goal": jnp.where(reached, params.goal, 0.0).astype(f32),
                "collision": jnp.where(collided, params.collision, 0.0).astype(f32),
                "stagnation": jnp.where(stuck, params.stuck, 0.0).astype(f32)}
    gain = d_prev - d_now
    task = ~(collided | reached | stuck)
    r_d = jnp.where(gain > 0, gain, params.no_progress)
    r_a = jnp.pi - jnp.abs(heading) - params.heading_offset
    return {"progress": jnp.where(task, r_d, 0.0).astype(f32),
            "heading": jnp.where(task, params.heading_weight * r_a, 0.0).astype(f32),
            "goal": jnp.where(reached & ~collided, params.goal, 0.0).astype(f32),
            "collision": jnp.where(collided, params.collision, 0.0).astype(f32),
            "stagnation": jnp.where(stuck & ~(collided | reached), params.stuck, 0.0).astype(f32)}
