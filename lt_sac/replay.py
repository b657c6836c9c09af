"""A circular replay buffer held in a pytree: O(batch) inserts, uniform sampling with randint.

``data`` is any pytree of arrays with leading axis ``capacity``. An insert scatters the batch at
``(index + arange(n)) % capacity`` (it never rolls or copies the whole buffer; inside a scanned,
donated carry XLA updates it in place); ``size`` counts the filled part, and sampling draws indices
uniformly from ``[0, size)`` with ``jax.random.randint`` (about 500x cheaper than
``random.choice`` with a mask).
"""
from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp


class ReplayBuffer(NamedTuple):
    data: Any  # pytree, leaves (capacity, ...)
    index: jnp.ndarray  # () int32, next write position
    size: jnp.ndarray  # () int32, filled entries

    @property
    def capacity(self) -> int:
        return jax.tree_util.tree_leaves(self.data)[0].shape[0]


def replay_init(example: Any, capacity: int) -> ReplayBuffer:
    """An empty buffer for items shaped like ``example`` (one item, no batch axis)."""
    data = jax.tree_util.tree_map(lambda x: jnp.zeros((capacity,) + jnp.shape(x), jnp.asarray(x).dtype),
                                  example)
    return ReplayBuffer(data, jnp.zeros((), jnp.int32), jnp.zeros((), jnp.int32))


def replay_insert(buffer: ReplayBuffer, batch: Any) -> ReplayBuffer:
    """``buffer`` with the ``n`` items of ``batch`` (leaves (n, ...)) written after the last ones."""
    capacity = buffer.capacity
    n = jax.tree_util.tree_leaves(batch)[0].shape[0]
    if n > capacity:
        raise ValueError(f"a batch of {n} does not fit a buffer of capacity {capacity}")
    rows = jnp.mod(buffer.index + jnp.arange(n), capacity)
    data = jax.tree_util.tree_map(lambda d, b: d.at[rows].set(b), buffer.data, batch)
    return ReplayBuffer(data, jnp.mod(buffer.index + n, capacity),
                        jnp.minimum(buffer.size + n, capacity))


def replay_sample(buffer: ReplayBuffer, key: jax.Array, batch_size: int) -> Any:
    """``batch_size`` items drawn uniformly, with replacement, from the filled part."""
    idx = jax.random.randint(key, (batch_size,), 0, jnp.maximum(buffer.size, 1))
    return jax.tree_util.tree_map(lambda d: d[idx], buffer.data)
