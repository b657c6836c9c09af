"""Multilayer perceptrons as pure functions over parameter pytrees (no flax in our code).

Parameters are a list of ``{"w": (in, out), "b": (out,)}`` dicts. Initialisation is PyTorch's
default for linear layers, ``U(-1/sqrt(fan_in), 1/sqrt(fan_in))`` for weights and biases, which the
SAC implementations of this lineage (and the paper's, in PyTorch) start from.
"""
from __future__ import annotations

from typing import Callable, Sequence

import jax
import jax.numpy as jnp

Params = list


def mlp_init(key: jax.Array, sizes: Sequence[int]) -> Params:
    """Parameters of an MLP with layer widths ``sizes`` = (inputs, hidden..., outputs)."""
    params = []
    for k, (n_in, n_out) in zip(jax.random.split(key, len(sizes) - 1), zip(sizes[:-1], sizes[1:])):
        kw, kb = jax.random.split(k)
        bound = 1.0 / jnp.sqrt(n_in)
        params.append({"w": jax.random.uniform(kw, (n_in, n_out), jnp.float32, -bound, bound),
                       "b": jax.random.uniform(kb, (n_out,), jnp.float32, -bound, bound)})
    return params


def mlp_apply(params: Params, x: jnp.ndarray,
              activation: Callable[[jnp.ndarray], jnp.ndarray] = jax.nn.relu) -> jnp.ndarray:
    """``x`` (..., inputs) through the MLP; ``activation`` between layers, none after the last."""
    for layer in params[:-1]:
        x = activation(x @ layer["w"] + layer["b"])
    return x @ params[-1]["w"] + params[-1]["b"]
