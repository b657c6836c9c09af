"""Prioritised experience replay (Schaul et al., ICLR 2016), the proportional variant, over the flat
buffer of ``lt_sac.replay``.

Row ``r`` of a buffer of capacity ``C`` carries a priority ``p_r = (|delta_r| + EPSILON)^alpha``
(``delta_r``: the TD error of the transition, or n-step window, that starts there, at its last
replay), stored already raised to ``alpha``. A row just written gets the largest priority of the
buffer (1 in an empty one), so every transition is replayed soon after it arrives. A batch draws
``B`` rows with replacement, ``P(r) = p_r / sum_e p_e`` over the eligible rows ``e`` (written, and
for n-step windows with ``n - 1`` newer iterations after them, as ``lt_sac.nstep`` draws them
uniformly), by the inverse of the cumulative sum: one ``O(C)`` pass per batch, no sum tree (on
a CPU a 100,000-row cumsum costs about as much as one small network's update, and it vectorises;
a sum tree's ``O(B log C)`` walks would be serial gathers). Each row's importance weight corrects
the bias: ``w_r = (C_e P(r))^-beta`` (``C_e`` the number of eligible rows), divided by the batch's
largest so that weights only scale the loss down: ``w_r = (min_batch p / p_r)^beta`` (beta = 0:
no correction, 1: full).

``alpha = 0`` is uniform replay (every stored priority is 1) up to the sampler's draws. Float32
cumulative sums over 10^5 rows round at about 10^-7 of the total: a priority below that share is
drawn a little more or less often than it should be.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from lt_sac.replay import ReplayBuffer

EPSILON = 1e-3
"""Added to |delta| so that a row whose error fell to 0 is still drawn now and then."""


def priority_init(capacity: int) -> jnp.ndarray:
    """The priorities (capacity,) of an empty buffer: 0 (never drawn until written)."""
    return jnp.zeros((capacity,), jnp.float32)


def priority_insert(priorities: jnp.ndarray, index: jnp.ndarray, n: int) -> jnp.ndarray:
    """``priorities`` with the ``n`` rows written from ``index`` on (``replay_insert``'s, before
    it moves ``index``) at the largest priority so far, 1 in an empty buffer."""
    rows = jnp.mod(index + jnp.arange(n), priorities.shape[0])
    return priorities.at[rows].set(jnp.maximum(jnp.max(priorities), 1.0))


def eligible(buffer: ReplayBuffer, span: int) -> jnp.ndarray:
    """(capacity,) bool: rows written with at least ``span`` newer rows after them."""
    age = jnp.mod(buffer.index - 1 - jnp.arange(buffer.capacity), buffer.capacity)
    return (age >= span) & (age < buffer.size)


def priority_sample(priorities: jnp.ndarray, buffer: ReplayBuffer, key: jax.Array,
                    batch_size: int, beta: float, span: int = 0) -> tuple[jnp.ndarray, jnp.ndarray]:
    """Rows (batch_size,) drawn with ``P(r)`` proportional to ``priorities`` among the rows with
    ``span`` newer ones after them (``(n - 1) * num_envs`` for n-step windows, 0 otherwise), and
    their importance weights (batch_size,) in (0, 1]."""
    p = jnp.where(eligible(buffer, span), priorities, 0.0)
    cdf = jnp.cumsum(p)
    total = cdf[-1]
    u = jax.random.uniform(key, (batch_size,)) * total
    rows = jnp.minimum(jnp.searchsorted(cdf, u, side="right"), buffer.capacity - 1)
    drawn = p[rows]
    return rows, (jnp.min(drawn) / drawn) ** beta


def priority_update(priorities: jnp.ndarray, rows: jnp.ndarray, abs_td: jnp.ndarray,
                    alpha: float) -> jnp.ndarray:
    """``priorities`` with the replayed ``rows`` (B,) set from their errors ``abs_td`` (B,);
    a row drawn twice in a batch keeps one of its two (equal-aged) errors."""
    return priorities.at[rows].set((abs_td + EPSILON) ** alpha)
