"""Prioritised experience replay (Schaul et al., ICLR 2016), the proportional variant, over the flat
buffer of ``lt_sac.replay``.

Row ``r`` of a buffer of capacity ``C`` carries a priority ``p_r = (|delta_r| + EPSILON)^alpha``
(``delta_r``: the TD error of the transition, or n-step window, that starts there, at its last
replay), stored already raised to ``alpha``. A row just written gets the largest priority of the
buffer (1 in an empty one), so every transition is replayed soon after it arrives. A batch draws
``B`` rows with replacement, ``P(r) = p_r / sum_e p_e`` over the eligible rows ``e`` (written, and
for n-step windows with ``n - 1`` newer iterations after them, as ``lt_sac.nstep`` draws them
uniformly), by the inverse of the cumulative sum. Each row's importance weight corrects the bias:
``w_r = (C_e P(r))^-beta`` (``C_e`` the number of eligible rows), divided by the batch's largest
so that weights only scale the loss down: ``w_r = (min_batch p / p_r)^beta`` (beta = 0: no
correction, 1: the full one). ``alpha = 0`` is uniform replay (every stored priority is 1).

One vectorised ``O(C)`` prefix sum per batch, no sum tree: a binary sum tree's ``log2 C``
dependent gathers and scatters per draw and per update, tried on (f) with 100,000 rows, cost as
much per training chunk in XLA's CPU runtime (an ad hoc timing in turns, session 29). Float32
sums over 10^5 rows round at about 10^-7 of the total: a priority below that share is drawn a
little more or less often than it should be.
XLA's parallel prefix sum rounds each entry along its own path, so a zero row's sum can sit a
rounding step above its predecessor's, a gap that a draw can land in (about once in 10^7 draws,
on (f)): its weight would be 0 / 0. Such a draw is drawn again (``inverse_cdf``).

A ``Snapshot`` of the drawable rows' priorities and their sum serves the draws; made before every
update it is the method as written, made every k-th update (``TrainConfig.priority_every``) it
spreads the one pass over k updates, and the draws between read priorities up to k - 1 updates
old (the rows the next inserts will overwrite left out of it).
"""
from __future__ import annotations

from typing import NamedTuple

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


class Snapshot(NamedTuple):
    """What draws read: the drawable rows' priorities (others 0) and their cumulative sum."""

    p: jnp.ndarray  # (capacity,)
    cdf: jnp.ndarray  # (capacity,)


def eligible(buffer: ReplayBuffer, span: int, reserve: int = 0) -> jnp.ndarray:
    """(capacity,) bool: rows written with at least ``span`` newer rows after them, and not among
    the ``reserve`` oldest rows of a full buffer (the next inserts overwrite those)."""
    age = jnp.mod(buffer.index - 1 - jnp.arange(buffer.capacity), buffer.capacity)
    return (age >= span) & (age < buffer.size) & (age < buffer.capacity - reserve)


def snapshot(priorities: jnp.ndarray, buffer: ReplayBuffer, span: int,
             reserve: int = 0) -> Snapshot:
    """The ``Snapshot`` of ``priorities`` over the rows ``eligible(buffer, span, reserve)``: draws
    from it stay valid while fewer than ``reserve`` rows are inserted after it."""
    p = jnp.where(eligible(buffer, span, reserve), priorities, 0.0)
    return Snapshot(p, jnp.cumsum(p))


def inverse_cdf(p: jnp.ndarray, cdf: jnp.ndarray, u: jnp.ndarray,
                again: jnp.ndarray) -> jnp.ndarray:
    """Rows (B,) of ``p`` (C,) >= 0 at the fractions ``u`` (B,) in [0, 1) of its cumulative sum
    ``cdf`` (row r for ``u`` in [cdf_{r-1}, cdf_r) / total), always rows with ``p_r > 0``: a draw
    that lands on a zero row (a rounding gap, or ``u * total`` rounded up to the total) is drawn
    again at ``again`` (B,), and the rare one that lands on a zero row twice takes the row of the
    largest priority."""
    total = cdf[-1]

    def at(fraction):
        return jnp.minimum(jnp.searchsorted(cdf, fraction * total, side="right"), p.shape[0] - 1)

    rows = at(u)
    rows = jnp.where(p[rows] > 0, rows, at(again))
    return jnp.where(p[rows] > 0, rows, jnp.argmax(p))


def priority_sample(drawable: Snapshot, key: jax.Array, batch_size: int,
                    beta: float) -> tuple[jnp.ndarray, jnp.ndarray]:
    """Rows (batch_size,) drawn with ``P(r)`` proportional to the snapshot's priorities, and their
    importance weights (batch_size,) in (0, 1]."""
    again = jax.random.uniform(jax.random.fold_in(key, 1), (batch_size,))
    rows = inverse_cdf(drawable.p, drawable.cdf, jax.random.uniform(key, (batch_size,)), again)
    drawn = drawable.p[rows]
    return rows, (jnp.min(drawn) / drawn) ** beta


def priority_update(priorities: jnp.ndarray, rows: jnp.ndarray, abs_td: jnp.ndarray,
                    alpha: float) -> jnp.ndarray:
    """``priorities`` with the replayed ``rows`` (B,) set from their errors ``abs_td`` (B,);
    a row drawn twice in a batch keeps one of its two errors."""
    return priorities.at[rows].set((abs_td + EPSILON) ** alpha)
