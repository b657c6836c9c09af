"""Helpers of the deployment tests (test_export, test_ros): run folders written in-process in the
layout of ``python -m lt_sac.train``, simulator recordings of a jitted policy, a goal-seeking
actor built by hand, and the TurtleBot3 scan convention written here independently of
``envs.ros_bridge``, so that each side is checked against the other.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from lt_sac.checkpoint import save_checkpoint
from lt_sac.trainer import make_trainer

ROBOT_PYTHON = "/usr/bin/python3"
"""Debian's system Python: the robot side (rospy, NumPy 1.24, no JAX)."""


def write_run_folder(path: Path, config, seeds=(0, 1)):
    """A run folder for ``config`` with one run per seed, as the training CLI lays it out
    (config.json, checkpoint.npz with the sweep axis first), holding freshly initialised
    networks. Returns the trainer and the (batched) TrainState."""
    path.mkdir(parents=True, exist_ok=True)
    trainer = make_trainer(config)
    keys = jnp.stack([jax.random.PRNGKey(s) for s in seeds])
    hypers = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (len(seeds),)), config.hyper())
    state = jax.device_get(jax.jit(jax.vmap(trainer.init))(keys, hypers))
    save_checkpoint(path / "checkpoint.npz", state, {"chunk": 0, "env_steps": 0})
    (path / "config.json").write_text(json.dumps(
        {"config": config.to_dict(), "sweep": {}, "runs": [{"seed": s} for s in seeds]}))
    return trainer, state


def run_of(tree, i: int):
    """Run ``i`` of a sweep-batched pytree."""
    return jax.tree_util.tree_map(lambda x: jnp.asarray(x)[i], tree)


def record_states(env, act, key, n_envs: int, n_steps: int) -> dict[str, np.ndarray]:
    """``n_envs`` envs stepped ``n_steps`` times by the jitted ``act(obs batch) -> actions``;
    per step (leading axes (n_steps, n_envs)): the full-resolution ``ranges`` (sim order),
    ``pose``, ``vel`` (driven over the last period), ``goal``, ``obs``, ``action`` and ``first``
    (the step starts an episode)."""
    def body(state, _):
        tel = jax.vmap(env.telemetry)(state)
        sim = state.pipeline_state
        action = act(state.obs)
        out = {"ranges": tel["ranges"], "pose": sim.pose, "vel": sim.vel, "goal": sim.goal,
               "obs": state.obs, "action": action, "first": sim.step == 0}
        return jax.vmap(env.step)(state, action), out

    def rollout(key):
        state = jax.vmap(env.reset)(jax.random.split(key, n_envs))
        return jax.lax.scan(body, state, None, n_steps)[1]

    out = jax.jit(rollout)(key)
    return {k: np.asarray(v) for k, v in jax.device_get(out).items()}


def turtlebot_scan(ranges: np.ndarray, range_max: float, chronological: bool = False,
                   no_return: float = math.inf) -> tuple[np.ndarray, float, float]:
    """A simulator scan (n,) (beam ``i`` at ``-pi + 2 pi i / n``, n even) as the LDS-01 driver
    sends it: ``(ranges, angle_min, angle_increment)`` with beam ``j`` at ``angle_min + j *
    angle_increment``, angle_min 0, counter-clockwise (``chronological``: clockwise), nothing hit
    reading ``no_return``; the ranges as float32, as a LaserScan carries them."""
    n = len(ranges)
    step = 2 * math.pi / n * (-1 if chronological else 1)
    sim_index = np.round((np.arange(n) * step + math.pi) / (2 * math.pi / n)).astype(int) % n
    out = np.asarray(ranges, np.float32)[sim_index]
    return np.where(out >= np.float32(range_max), np.float32(no_return), out), 0.0, float(np.float32(step))


def goal_seeking_actor(env, key, turn_gain: float = 4.0, speed: float = 1.0, slow_down: float = 3.0,
                       scan_weight: float = 0.3) -> list[dict]:
    """A tanh-Gaussian actor (hidden 8) for ``env``'s raw observation that turns toward the goal
    (mean of w = turn_gain heading / pi through two ReLUs), drives slower the larger the heading,
    and leans on the scan through six hidden units of random weights (``scan_weight``)."""
    obs_size = env.observation_size
    scan_size = env.observer.scan_size
    heading = obs_size - 4  # index of heading / pi
    k1, k2, k3 = jax.random.split(key, 3)
    w1 = np.zeros((obs_size, 8), np.float32)
    w1[heading, 0], w1[heading, 1] = 1.0, -1.0
    w1[:scan_size, 2:] = scan_weight * np.asarray(jax.random.uniform(k1, (scan_size, 6), minval=-1, maxval=1))
    b1 = np.zeros(8, np.float32)
    b1[2:] = scan_weight * np.asarray(jax.random.uniform(k2, (6,), minval=-1, maxval=1))
    w2 = np.zeros((8, 4), np.float32)
    w2[0, 1], w2[1, 1] = turn_gain, -turn_gain
    w2[0, 0], w2[1, 0] = -slow_down, -slow_down
    w2[2:, :2] = np.asarray(jax.random.uniform(k3, (6, 2), minval=-1, maxval=1))
    b2 = np.array([speed, 0.0, 0.0, 0.0], np.float32)
    return [{"w": jnp.asarray(w1), "b": jnp.asarray(b1)}, {"w": jnp.asarray(w2), "b": jnp.asarray(b2)}]
