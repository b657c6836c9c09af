"""The tanh-Gaussian policy of SAC: a Gaussian in pre-squash space, squashed by tanh to [-1, 1].

The actor network outputs ``(mean, raw_log_std)`` per action dimension; the log standard
deviation is mapped smoothly into ``[LOG_STD_MIN, LOG_STD_MAX] = [-5, 2]`` by a scaled tanh
(CleanRL's choice: wide enough for near-deterministic and for uniform-like behaviour, narrow
enough that exp() stays well conditioned). The log-probability of ``a = tanh(u)`` uses the stable
form ``log|d tanh(u)/du| = 2 (log 2 - u - softplus(-2u))``.
"""
from __future__ import annotations

import math

import jax
import jax.numpy as jnp

from lt_sac.nn import Params, mlp_apply

LOG_STD_MIN, LOG_STD_MAX = -5.0, 2.0


def gaussian_params(params: Params, obs: jnp.ndarray) -> tuple[jnp.ndarray, jnp.ndarray]:
    """Mean and log standard deviation (..., A) of the pre-squash Gaussian."""
    out = mlp_apply(params, obs)
    mean, raw = jnp.split(out, 2, axis=-1)
    log_std = LOG_STD_MIN + 0.5 * (LOG_STD_MAX - LOG_STD_MIN) * (jnp.tanh(raw) + 1.0)
    return mean, log_std


def squashed_log_prob(u: jnp.ndarray, mean: jnp.ndarray, log_std: jnp.ndarray) -> jnp.ndarray:
    """log density (...,) of ``tanh(u)`` where ``u ~ N(mean, exp(log_std))`` per dimension."""
    z = (u - mean) * jnp.exp(-log_std)
    gauss = -0.5 * jnp.square(z) - log_std - 0.5 * math.log(2 * math.pi)
    log_det = 2.0 * (math.log(2.0) - u - jax.nn.softplus(-2.0 * u))
    return jnp.sum(gauss - log_det, axis=-1)


def sample_action(params: Params, obs: jnp.ndarray, key: jax.Array) -> tuple[jnp.ndarray, jnp.ndarray]:
    """A reparameterised sample ``a`` (..., A) in (-1, 1) and its log-probability (...,)."""
    mean, log_std = gaussian_params(params, obs)
    u = mean + jnp.exp(log_std) * jax.random.normal(key, mean.shape)
    return jnp.tanh(u), squashed_log_prob(u, mean, log_std)


def deterministic_action(params: Params, obs: jnp.ndarray) -> jnp.ndarray:
    """The policy's mode after squashing, ``tanh(mean)``: the evaluation action."""
    return jnp.tanh(gaussian_params(params, obs)[0])
