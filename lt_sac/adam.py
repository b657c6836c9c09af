"""Adam (Kingma & Ba, 2015), written for lt-sac: a pure update over parameter pytrees.

Matches ``optax.adam``: ``m = b1 m + (1 - b1) g``, ``v = b2 v + (1 - b2) g^2``, the step count
``t`` incremented *before* bias correction (so the first update uses t = 1), and the update
``lr * m_hat / (sqrt(v_hat) + eps)`` with eps outside the square root. Each optimiser state has its
own step count. ``max_grad_norm`` clips gradients by their global norm first (optax's
``clip_by_global_norm``). The learning rate may be a traced array, so a sweep can vmap over it.
"""
from __future__ import annotations

from typing import Any, NamedTuple, Optional

import jax
import jax.numpy as jnp


class AdamState(NamedTuple):
    step: jnp.ndarray  # () int32, updates taken
    mu: Any  # first moments, like the parameters
    nu: Any  # second moments, like the parameters


def adam_init(params: Any) -> AdamState:
    zeros = jax.tree_util.tree_map(jnp.zeros_like, params)
    return AdamState(jnp.zeros((), jnp.int32), zeros, jax.tree_util.tree_map(jnp.zeros_like, params))


def global_norm(tree: Any) -> jnp.ndarray:
    return jnp.sqrt(sum(jnp.sum(jnp.square(x)) for x in jax.tree_util.tree_leaves(tree)))


def adam_update(grads: Any, state: AdamState, params: Any, lr: jnp.ndarray | float,
                b1: float = 0.9, b2: float = 0.999, eps: float = 1e-8,
                max_grad_norm: Optional[float] = None) -> tuple[Any, AdamState]:
    """New parameters and optimiser state after one Adam step on ``grads``."""
    if max_grad_norm is not None:
        scale = jnp.minimum(1.0, max_grad_norm / jnp.maximum(global_norm(grads), 1e-12))
        grads = jax.tree_util.tree_map(lambda g: g * scale, grads)
    step = state.step + 1
    mu = jax.tree_util.tree_map(lambda m, g: b1 * m + (1 - b1) * g, state.mu, grads)
    nu = jax.tree_util.tree_map(lambda v, g: b2 * v + (1 - b2) * jnp.square(g), state.nu, grads)
    t = step.astype(jnp.float32)
    c1, c2 = 1 - b1 ** t, 1 - b2 ** t
    new = jax.tree_util.tree_map(
        lambda p, m, v: p - lr * (m / c1) / (jnp.sqrt(v / c2) + eps), params, mu, nu)
    return new, AdamState(step, mu, nu)
