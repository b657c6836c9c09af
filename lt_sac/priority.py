"""Prioritised experience replay (Schaul et al., ICLR 2016), the proportional variant, over the flat
buffer of ``lt_sac.replay``, with its priorities in a sum tree.

Row ``r`` of a buffer of capacity ``C`` carries a priority ``p_r = (|delta_r| + EPSILON)^alpha``
(``delta_r``: the TD error of the transition, or n-step window, that starts there, at its last
replay), stored already raised to ``alpha``. A batch draws ``B`` rows with replacement, ``P(r) =
p_r / sum p``, and each row's importance weight corrects the bias: ``w_r = (C_e P(r))^-beta``
(``C_e`` the rows that can be drawn), divided by the batch's largest so that weights only scale
the loss down: ``w_r = (min_batch p / p_r)^beta`` (beta = 0: no correction, 1: the full one).

Only rows that can be drawn hold a priority: a row just written holds 0 until ``span`` newer rows
follow it (``(n - 1) * num_envs`` for n-step windows, whose later transitions must exist, as
``lt_sac.nstep`` draws them uniformly; 0 otherwise), then the largest priority set so far
(``PriorityTree.top``, 1 at the start), so that every transition is replayed soon after it can be.
An overwritten row's old priority goes with it.

The sum tree (``tree`` (2 L,), ``L`` the power of two >= C): leaf ``r`` at ``L + r``, node ``k``
the sum of nodes ``2k`` and ``2k + 1``, the total at node 1 (node 0 unused). A draw walks from the
root to a leaf, ``log2 L`` gathers for the whole batch; setting leaves rewrites their ancestors
level by level, each recomputed from its two children (never incremented), so the sums never
drift and a leaf set twice in one call is harmless. A walk steps only into a child whose sum is
positive, so no float rounding can end it on a zero leaf (whose weight would be 0 / 0). A plain
prefix sum (``cumsum`` and ``searchsorted``) costs 1.9 ms per batch of 256 from 100,000 rows on
this project's CPU, as much as the update itself, and XLA's parallel prefix rounds zero rows'
sums above their predecessors' now and then, which a draw can land on.
"""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

EPSILON = 1e-3
"""Added to |delta| so that a row whose error fell to 0 is still drawn now and then."""


class PriorityTree(NamedTuple):
    tree: jnp.ndarray  # (2 L,) float32 sums; leaves at [L, L + capacity)
    top: jnp.ndarray  # () float32, the largest priority set so far (1 at the start)


def priority_init(capacity: int) -> PriorityTree:
    """The priorities of an empty buffer of ``capacity`` rows: every leaf 0 (never drawn)."""
    leaves = 1 << max(capacity - 1, 0).bit_length()
    return PriorityTree(jnp.zeros((2 * leaves,), jnp.float32), jnp.ones((), jnp.float32))


def leaves(priorities: PriorityTree, capacity: int) -> jnp.ndarray:
    """The rows' priorities (capacity,)."""
    first = priorities.tree.shape[0] // 2
    return priorities.tree[first:first + capacity]


def set_leaves(tree: jnp.ndarray, rows: jnp.ndarray, values: jnp.ndarray) -> jnp.ndarray:
    """``tree`` with the leaves of ``rows`` (K,) set to ``values`` (K,) and their ancestors summed
    again (a row given twice keeps one of its values)."""
    first = tree.shape[0] // 2
    node = rows + first
    tree = tree.at[node].set(values)
    for _ in range(first.bit_length() - 1):
        node = node // 2
        tree = tree.at[node].set(tree[2 * node] + tree[2 * node + 1])
    return tree


def priority_insert(priorities: PriorityTree, index: jnp.ndarray, n: int, capacity: int,
                    span: int, size: jnp.ndarray) -> PriorityTree:
    """``priorities`` after ``replay_insert`` wrote ``n`` rows from ``index`` on (its ``index``
    before the insert; ``size`` the filled rows after it): those rows at 0, and the written rows
    that now have exactly ``span`` to ``span + n - 1`` newer rows after them at ``top``."""
    new = jnp.mod(index + jnp.arange(n), capacity)
    tree = set_leaves(priorities.tree, new, jnp.zeros(n))
    age = span + jnp.arange(n)
    ready = jnp.mod(index + n - 1 - age, capacity)
    tree = set_leaves(tree, ready, jnp.where(age < size, priorities.top, 0.0))
    return priorities._replace(tree=tree)


def descend(tree: jnp.ndarray, u: jnp.ndarray) -> jnp.ndarray:
    """Leaves (B,) at the fractions ``u`` (B,) in [0, 1] of the total: row r for ``u`` in
    [sum_{q<r} p_q, sum_{q<=r} p_q) / total, and always a row with ``p_r > 0`` (the tree must
    hold one)."""
    first = tree.shape[0] // 2
    mass = u * tree[1]
    node = jnp.ones(u.shape, jnp.int32)
    for _ in range(first.bit_length() - 1):
        left, right = tree[2 * node], tree[2 * node + 1]
        go_right = ((mass >= left) & (right > 0)) | (left <= 0)
        mass = jnp.where(go_right, mass - left, mass)
        node = 2 * node + go_right
    return node - first


def priority_sample(priorities: PriorityTree, key: jax.Array, batch_size: int,
                    beta: float) -> tuple[jnp.ndarray, jnp.ndarray]:
    """Rows (batch_size,) drawn with ``P(r)`` proportional to their priorities, and their
    importance weights (batch_size,) in (0, 1]."""
    rows = descend(priorities.tree, jax.random.uniform(key, (batch_size,)))
    drawn = priorities.tree[rows + priorities.tree.shape[0] // 2]
    return rows, (jnp.min(drawn) / drawn) ** beta


def priority_update(priorities: PriorityTree, rows: jnp.ndarray, abs_td: jnp.ndarray,
                    alpha: float) -> PriorityTree:
    """``priorities`` with the replayed ``rows`` (B,) set from their errors ``abs_td`` (B,) (a
    row drawn twice in a batch keeps one of its errors) and ``top`` raised to the largest."""
    values = (abs_td + EPSILON) ** alpha
    return PriorityTree(set_leaves(priorities.tree, rows, values),
                        jnp.maximum(priorities.top, jnp.max(values)))
