"""Shared fixtures and settings of the suite: the compile setting, the learner's probe
environments (``ProbeEnv``, ``Bandit``), and each env made once per session with its jitted
functions shared, so every JAX compile happens at most once. ``jax.jit`` compiles lazily on first
call, so a fixture costs only the env's construction until a test actually uses a function.

Every compile of the suite (ours and the library's, in this process and in the subprocesses it
starts, which inherit the environment) runs at XLA's backend optimisation level 0: the same maths
in about a third of the compile time, slower code that the tests' short runs do not notice. It is
set in ``XLA_FLAGS`` before JAX is imported, because XLA reads the flags once, when its CPU
backend starts.

Also NumPy float64 reference implementations (an MLP with optional LayerNorm, scene signed
distance, mover scripts), the scene and mover ones written from
``envs/data/scenarios.json``'s format, independently of ``envs``: tests compare against them.
"""
from __future__ import annotations

import os

os.environ["XLA_FLAGS"] = " ".join(filter(None, (os.environ.get("XLA_FLAGS"),
                                                 "--xla_backend_optimization_level=0")))

import math  # noqa: E402  (below the flags: see the module docstring)
from types import SimpleNamespace  # noqa: E402

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from brax.envs.base import Env, State  # noqa: E402

import envs  # noqa: E402
from envs.scenarios import load_specs  # noqa: E402
from lt_sac.nn import LN_EPS  # noqa: E402


class ProbeEnv(Env):
    """Base of the learner's probe environments: a brax ``Env`` with ``OBS_SIZE``-d observations
    and ``ACT_SIZE``-d actions on the JAX backend; subclasses give ``reset`` and ``step``."""
    OBS_SIZE = 1
    ACT_SIZE = 2

    @property
    def observation_size(self):
        return self.OBS_SIZE

    @property
    def action_size(self):
        return self.ACT_SIZE

    @property
    def backend(self):
        return "jax"


class Bandit(ProbeEnv):
    """A one-step bandit (observation 1, actions 2): reward ``-|a - target|^2``, every step ends
    the episode (``truncate``: by a timeout, else by a termination); ``nan_after``: the reward of
    an env turns NaN after that many of its steps. ``Bandit.value(a)``: the reward, in NumPy."""

    def __init__(self, target=(0.5, -0.3), truncate: bool = False, nan_after=None):
        self.target = np.asarray(target, np.float32)
        self.truncate = truncate
        self.nan_after = nan_after

    def reset(self, rng):
        z = jnp.zeros(())
        return State(pipeline_state=jnp.zeros((), jnp.int32), obs=jnp.ones(1), reward=z, done=z,
                     metrics={}, info={"truncation": z})

    def step(self, state, action):
        n = state.pipeline_state + 1
        reward = -jnp.sum(jnp.square(action - jnp.asarray(self.target)))
        if self.nan_after is not None:
            reward = jnp.where(n > self.nan_after, jnp.nan, reward)
        return state.replace(pipeline_state=n, reward=reward, done=jnp.ones(()),
                             info={"truncation": jnp.full((), float(self.truncate))})

    def value(self, action):
        return -np.sum((np.asarray(action) - self.target) ** 2, axis=-1)


def _compiled(env):
    """An env with its jitted functions (compiled on first use, then shared)."""
    return SimpleNamespace(
        env=env,
        reset=jax.jit(env.reset),
        step=jax.jit(env.step),
        vreset=jax.jit(jax.vmap(env.reset)),
        vstep=jax.jit(jax.vmap(env.step)),
        telemetry=jax.jit(env.telemetry),
    )


@pytest.fixture(scope="session")
def specs():
    return load_specs()


@pytest.fixture(scope="session")
def env_a():
    """Scenario (a), raw observation, plain reward: the workhorse for single-env checks."""
    return _compiled(envs.make("a", episode_pairs=256))


@pytest.fixture(scope="session")
def env_a_ibrm():
    return _compiled(envs.make("a", reward="ibrm", episode_pairs=64))


@pytest.fixture(scope="session")
def env_d_scripted():
    """Scenario (d) with the scripted mover phases (no random phase): movers are predictable."""
    return _compiled(envs.make("d", random_phase=False, episode_pairs=64))


@pytest.fixture(scope="session")
def pool():
    """All six paper scenarios in one pool: one compiled reset/step serves every scene."""
    return _compiled(envs.make("a,b,c,d,e,f", episode_pairs=256))


@pytest.fixture(scope="session")
def pool_resets(pool):
    """4096 vmapped resets of the pool (shared by the scenario and env tests)."""
    return pool.vreset(jax.random.split(jax.random.key(1234), 4096))


@pytest.fixture(scope="session")
def env_biom():
    """Scenario (e) (statics and movers), BIOM with the auto (dynamic) layout, 2 scans stacked."""
    return _compiled(envs.make("e", observation="biom", history=2, episode_pairs=64))


TINY = dict(hidden=(16, 16), num_envs=4, chunk_iterations=20, batch_size=32, buffer_size=2_048,
            learning_starts=64, eval_trials=4, eval_every=0, record_episodes=0,
            env=(("episode_pairs", 16),))
"""A tiny learner on (a): 16-wide networks, 4 envs, 16 prefill iterations, chunks of 20."""


# ------------------------------------------------------------------ NumPy float64 references
def numpy_mlp(params, x, layer_norm):
    """Float64 reference: Linear -> (LayerNorm) -> ReLU per hidden layer, Linear at the end."""
    x = np.asarray(x, np.float64)
    for i, layer in enumerate(params):
        x = x @ np.asarray(layer["w"], np.float64) + np.asarray(layer["b"], np.float64)
        if i < len(params) - 1:
            if layer_norm:
                x = (x - x.mean(-1, keepdims=True)) / np.sqrt(x.var(-1, keepdims=True) + LN_EPS)
            x = np.maximum(x, 0.0)
    return x


def ref_static_sdf(spec: dict, x, y, half: float = 3.0) -> np.ndarray:
    """Distance from points to the nearest wall, static circle or static box (negative inside a
    shape), from a scenarios.json spec (box = [x, y, width, height, yaw_deg])."""
    x = np.asarray(x, np.float64)
    y = np.asarray(y, np.float64)
    d = half - np.maximum(np.abs(x), np.abs(y))
    for cx, cy, r in spec["static"]["circles"]:
        d = np.minimum(d, np.sqrt((x - cx) ** 2 + (y - cy) ** 2) - r)
    for bx, by, w, h, yaw_deg in spec["static"]["boxes"]:
        d = np.minimum(d, ref_box_sdf(x, y, bx, by, w / 2, h / 2, math.radians(yaw_deg)))
    return d


def ref_box_sdf(x, y, bx, by, hx, hy, yaw):
    c, s = math.cos(yaw), math.sin(yaw)
    lx = (x - bx) * c + (y - by) * s
    ly = -(x - bx) * s + (y - by) * c
    qx, qy = np.abs(lx) - hx, np.abs(ly) - hy
    outside = np.sqrt(np.maximum(qx, 0.0) ** 2 + np.maximum(qy, 0.0) ** 2)
    return outside + np.minimum(np.maximum(qx, qy), 0.0)


def _walk_closed_polyline(points: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Point at arc length s (any shape, taken mod the length) along the closed polyline."""
    seg = np.roll(points, -1, axis=0) - points
    lengths = np.linalg.norm(seg, axis=1)
    total = lengths.sum()
    s = np.mod(s, total)
    out = np.empty(s.shape + (2,))
    flat_s, flat_out = s.reshape(-1), out.reshape(-1, 2)
    for k, sk in enumerate(flat_s):
        acc = 0.0
        for i in range(len(points)):
            if sk < acc + lengths[i] or i == len(points) - 1:
                frac = (sk - acc) / lengths[i]
                flat_out[k] = points[i] + min(max(frac, 0.0), 1.0) * seg[i]
                break
            acc += lengths[i]
    return out


def ref_mover_position(mover: dict, offset: float, t) -> np.ndarray:
    """Centre of one scripted mover at times ``t`` with an extra arc-length offset (m), read from
    the scenarios.json ``_motions`` text: pingpong phase in [0, 1) of the A->B->A cycle, orbit
    phase in radians (R < 0 clockwise), loop phase in metres."""
    t = np.asarray(t, np.float64)
    if mover["kind"] == "pingpong":
        a, b = np.array(mover["a"], float), np.array(mover["b"], float)
        length = np.linalg.norm(b - a)
        s = np.mod(mover["phase"] * 2 * length + offset + mover["v"] * t, 2 * length)
        frac = np.where(s <= length, s / length, 2.0 - s / length)  # triangle wave A->B->A
        return a + frac[..., None] * (b - a)
    if mover["kind"] == "orbit":
        radius, sign = abs(mover["R"]), math.copysign(1.0, mover["R"])
        angle = mover["phase"] + sign * (offset + mover["v"] * t) / radius
        c = np.array(mover["c"], float)
        return c + radius * np.stack([np.cos(angle), np.sin(angle)], axis=-1)
    if mover["kind"] == "loop":
        pts = np.array(mover["pts"], float)
        return _walk_closed_polyline(pts, mover["phase"] + offset + mover["v"] * t)
    raise AssertionError(mover["kind"])


@pytest.fixture(scope="session")
def ref():
    return SimpleNamespace(static_sdf=ref_static_sdf, box_sdf=ref_box_sdf,
                           mover_position=ref_mover_position)
