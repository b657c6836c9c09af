"""The one rollout of a deterministic policy, used by evaluation, recording and the figures.

``run_trials(env, policy, key, trials=N)`` resets ``N`` envs, each with its own key (random start,
goal and mover phases), and steps them together with the policy's deterministic action until each
trial's first episode ends (goal, collision, stagnation, the env's own timeout) or ``max_steps``
steps have passed (outcome 0, "running": the trial was cut). A trial that has ended keeps being
stepped (under ``vmap`` every env steps) but nothing it does is counted. With ``telemetry=True``
it also returns every step's telemetry, from which ``trial_records`` builds the records a
recording is made of (``lt_sac.recording.writer``): trial ``i``'s steps ``0 .. length_i - 1``, one
after another, as episodes ``0 .. N - 1``.
"""
from __future__ import annotations

from typing import Any, Callable, NamedTuple, Optional

import jax
import jax.numpy as jnp
import numpy as np
from envs.brax_api import Env

from lt_sac.recording.messages import dt_ns
from lt_sac.recording.writer import write_rollout

INFO_KEYS = ("outcome", "episode_return", "episode_length")


class Policy(NamedTuple):
    """A deterministic policy: ``act(params, obs, hyper)`` maps observations (B, obs_size) to
    actions (B, action_size) in [-1, 1] (e.g. ``Agent.act`` with the actor's parameters)."""

    act: Callable[..., jnp.ndarray]
    params: Any
    hyper: Any = None

    def __call__(self, obs: jnp.ndarray) -> jnp.ndarray:
        return self.act(self.params, obs, self.hyper)


def default_max_steps(env: Env) -> int:
    """The env's episode step limit (``NavEnv``), else 1000 (brax's episode length)."""
    config = getattr(env, "config", None)
    return int(config.max_steps) if config is not None else 1000


def run_trials(env: Env, policy: Policy, key: jax.Array, *, trials: int = 100,
               max_steps: Optional[int] = None, telemetry: bool = False,
               scene_ids: Optional[jnp.ndarray] = None) -> dict[str, Any]:
    """Per-trial (trials,) ``outcome`` (``envs.OUTCOMES`` code; 0 if cut at ``max_steps``),
    ``return``, ``length`` (steps), ``path_length`` (m), ``min_clearance`` (m), ``smoothness``
    (sum |w_t - w_(t-1)|, rad/s), and ``start``, ``goal`` (trials, 2) when the env exposes them.
    With ``telemetry``: ``steps``, a dict of (max_steps, trials, ...) arrays: ``env.telemetry`` of
    the state acted in, ``action``, ``reward``, ``metrics/<key>``, ``outcome``,
    ``episode_return``, ``episode_length`` of the transition. ``scene_ids`` (trials,) puts trial
    i in scene ``scene_ids[i]`` of a ``NavEnv``'s pool (``reset_in``); ``scene_id`` (trials,) is
    returned for a ``NavEnv`` either way. Jittable (``trials``, ``max_steps``, ``telemetry``
    static) and vmappable over the policy's parameters."""
    max_steps = default_max_steps(env) if max_steps is None else int(max_steps)
    keys = jax.random.split(key, trials)
    state = jax.vmap(env.reset)(keys) if scene_ids is None else \
        jax.vmap(env.reset_in)(keys, jnp.asarray(scene_ids, jnp.int32))
    zeros = jnp.zeros(trials)
    sim = state.pipeline_state
    ends = {"start": sim.pose[:, :2], "goal": sim.goal, "scene_id": sim.scene_id} \
        if hasattr(sim, "goal") else {}
    observe = jax.vmap(env.telemetry) if telemetry else None
    carry0 = (state, jnp.ones(trials, bool), jnp.zeros(trials, jnp.int32), zeros, zeros, zeros,
              jnp.full(trials, jnp.inf), zeros, zeros)

    def step(carry, _):
        state, active, outcome, ret, length, path, clear, smooth, prev_w = carry
        action = policy(state.obs)
        nxt = jax.vmap(env.step)(state, action)
        live = active.astype(jnp.float32)
        get = lambda name, default: nxt.metrics.get(name, default)
        w = get("angular_velocity", zeros)
        ret, length = ret + live * nxt.reward, length + live
        path = path + live * get("step_length", zeros)
        clear = jnp.where(active, jnp.minimum(clear, get("clearance", clear)), clear)
        smooth = smooth + live * jnp.abs(w - prev_w)
        ended = active & (nxt.done > 0)
        codes = nxt.info.get("outcome", jnp.ones(trials, jnp.int32))
        outcome = jnp.where(ended, codes, outcome)
        record = None
        if telemetry:
            record = {**{k: v for k, v in observe(state).items() if k != "angles"},  # constant
                      "action": action, "reward": nxt.reward,
                      "outcome": jnp.where(ended, codes, 0),
                      **{k: nxt.info[k] for k in INFO_KEYS[1:] if k in nxt.info},
                      **{f"metrics/{k}": v for k, v in nxt.metrics.items()}}
        return (nxt, active & ~ended, outcome, ret, length, path, clear, smooth, w), record

    carry, steps = jax.lax.scan(step, carry0, None, max_steps)
    _, _, outcome, ret, length, path, clear, smooth, _ = carry
    out = {"outcome": outcome, "return": ret, "length": length, "path_length": path,
           "min_clearance": clear, "smoothness": smooth, **ends}
    if telemetry:
        out["steps"] = steps
    return out


def trial_records(env: Env, result: dict[str, Any]) -> dict[str, np.ndarray]:
    """The records of a ``run_trials(..., telemetry=True)`` result, trial after trial: per record
    (leading axis T = sum of the trials' lengths) every ``steps`` field, ``done`` (1 on each
    trial's last record), ``cut`` (the trial did not end within ``max_steps``), ``outcome``,
    ``episode`` (the trial's index) and ``time_ns`` (``k * dt``); plus ``angles`` (n_beams,)."""
    result = jax.device_get(result)
    steps = {k: np.asarray(v) for k, v in result["steps"].items()}
    lengths = np.asarray(result["length"]).astype(int)
    outcome = np.asarray(result["outcome"]).astype(np.int32)
    parts = []
    for i, n in enumerate(lengths):
        part = {k: v[:n, i] for k, v in steps.items()}
        done = np.zeros(n, bool)
        done[-1] = True
        part.update(done=done, cut=done & (outcome[i] == 0),
                    outcome=np.where(done, outcome[i], 0).astype(np.int32),
                    episode=np.full(n, i, np.int32))
        parts.append(part)
    records = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    records["time_ns"] = np.arange(int(lengths.sum()), dtype=np.int64) * dt_ns(env.config.dt)
    records["angles"] = np.asarray(env.angles)
    return records


def record_rollout(env: Env, policy: Policy, key: jax.Array, episodes: int, path,
                   max_steps: Optional[int] = None, **options: Any) -> dict[str, np.ndarray]:
    """``episodes`` trials of ``policy`` on ``env`` (a ``NavEnv``) written to the MCAP file
    ``path`` (``options`` go to ``McapRecorder.for_env``); returns their ``trial_records``."""
    if episodes < 1:
        raise ValueError(f"episodes = {episodes} must be >= 1")
    run = jax.jit(lambda p, k: run_trials(env, policy._replace(params=p), k, trials=episodes,
                                          max_steps=max_steps, telemetry=True))
    records = trial_records(env, run(policy.params, key))
    write_rollout(env, records, path, **options)
    return records


def episode_paths(records: dict[str, np.ndarray]) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Per recorded episode of ``trial_records``, its poses (T, 3) and its goal (2,)."""
    episodes = np.unique(records["episode"])
    return ([records["pose"][records["episode"] == e] for e in episodes],
            [records["goal"][records["episode"] == e][0] for e in episodes])
