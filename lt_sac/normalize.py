"""Running observation statistics and the normalisation a policy sees (SimBa, FastTD3, brax).

``RunningStats(mean (D,), var (D,), count ())`` (float32) are the mean and population variance of
every observation seen so far. ``update_stats`` folds in a batch ``x`` (B, D) with Chan et al.'s
parallel formula (exact for any split of the data into batches):

    n = count + B,  delta = mean_B - mean,  mean' = mean + delta B / n,
    var' = (var count + var_B B + delta^2 count B / n) / n

with ``mean_B``, ``var_B`` the batch's mean and population variance; the empty statistics
(``init_stats``: mean 0, var 1, count 0) give way to the first batch's own. ``normalize`` is

    normalize(stats, obs) = clip((obs - mean) / sqrt(var + VAR_EPS), -CLIP, CLIP)

``VAR_EPS = 1e-4`` bounds the gain of an entry that barely varies at 100 (the observation's
entries are already scaled to about [-1, 1], so a standard deviation under 0.01 is noise, e.g. a
beam that always reads the maximum range in one arena); ``CLIP = 10`` keeps a reading never seen
in training from saturating the first layer. A NumPy controller reproduces it with the same
float32 formula (``np.clip((obs - mean) / np.sqrt(var + 1e-4), -10, 10)``) to within rounding.
"""
from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp

VAR_EPS = 1e-4
CLIP = 10.0


class RunningStats(NamedTuple):
    mean: jnp.ndarray  # (D,) float32
    var: jnp.ndarray  # (D,) float32, population variance
    count: jnp.ndarray  # () float32, observations folded in


def init_stats(size: int) -> RunningStats:
    """Statistics of no observation yet (normalising with them is the identity up to VAR_EPS)."""
    return RunningStats(jnp.zeros(size, jnp.float32), jnp.ones(size, jnp.float32),
                        jnp.zeros((), jnp.float32))


def update_stats(stats: RunningStats, x: jnp.ndarray) -> RunningStats:
    """``stats`` with the batch ``x`` (B, D) folded in."""
    b = jnp.float32(x.shape[0])
    mean_b = jnp.mean(x, axis=0)
    var_b = jnp.mean(jnp.square(x - mean_b), axis=0)
    n = stats.count + b
    delta = mean_b - stats.mean
    mean = stats.mean + delta * (b / n)
    var = (stats.var * stats.count + var_b * b + jnp.square(delta) * (stats.count * b / n)) / n
    return RunningStats(mean, var, n)


def normalize(stats: RunningStats, obs: jnp.ndarray) -> jnp.ndarray:
    """``obs`` (..., D) standardised by ``stats`` and clipped to [-CLIP, CLIP]."""
    return jnp.clip((obs - stats.mean) / jnp.sqrt(stats.var + VAR_EPS), -CLIP, CLIP)
