"""Evaluation of a deterministic policy: N trials, each ending at its first episode's end.

``run_trials`` is jittable and vmappable (over a sweep's parameters): every trial is one env
reset with its own key, stepped with the deterministic action until its first episode ends (goal,
collision, stagnation or the step limit); afterwards the env keeps stepping under ``vmap`` but is
no longer counted.
"""
from __future__ import annotations

from typing import Any, Callable

import jax
import jax.numpy as jnp
from brax.envs.base import Env

from lt_sac.trainer import OUTCOME_NAMES


def run_trials(env: Env, act: Callable, actor_params: Any, hyper: Any, key: jax.Array,
               trials: int, max_steps: int) -> dict[str, jnp.ndarray]:
    """Per-trial ``outcome`` (int, envs.OUTCOMES codes; 0 if still running at ``max_steps``),
    ``return``, ``length`` (steps) and ``path_length`` (m), each (trials,)."""
    state = jax.vmap(env.reset)(jax.random.split(key, trials))
    zeros = jnp.zeros(trials)
    carry0 = (state, jnp.ones(trials, bool), jnp.zeros(trials, jnp.int32), zeros, zeros, zeros)

    def step(carry, _):
        state, active, outcome, ret, length, path = carry
        action = act(actor_params, state.obs, hyper)
        nxt = jax.vmap(env.step)(state, action)
        live = active.astype(jnp.float32)
        ret = ret + live * nxt.reward
        length = length + live
        path = path + live * nxt.metrics.get("step_length", zeros)
        ended = active & (nxt.done > 0)
        outcome = jnp.where(ended, nxt.info.get("outcome", jnp.ones(trials, jnp.int32)), outcome)
        return (nxt, active & ~ended, outcome, ret, length, path), None

    (_, _, outcome, ret, length, path), _ = jax.lax.scan(step, carry0, None, max_steps)
    return {"outcome": outcome, "return": ret, "length": length, "path_length": path}


def outcome_rates(outcome: jnp.ndarray) -> dict[str, float]:
    """Fraction of trials per outcome name (``OUTCOME_NAMES``)."""
    n = outcome.shape[-1]
    return {name: float(jnp.sum(outcome == code)) / n for code, name in enumerate(OUTCOME_NAMES, 1)}
