"""Multilayer perceptrons as pure functions over parameter pytrees (no flax in our code).

Parameters are a list of ``{"w": (in, out), "b": (out,)}`` dicts. Initialisation is PyTorch's
default for linear layers, ``U(-1/sqrt(fan_in), 1/sqrt(fan_in))`` for weights and biases, which the
SAC implementations of this lineage (and the paper's, in PyTorch) start from.

Optional entries make a network's architecture part of its parameters, so that whoever applies
them (the trainer, a transfer method holding a frozen source actor) needs no flag:

- ``"norm": LayerNorm()`` on a hidden layer: a parameter-free layer normalisation of that layer's
  pre-activation, ``(h - mean(h)) / sqrt(var(h) + LN_EPS)`` over its units, before the activation
  (Linear -> LayerNorm -> ReLU, as BRO and SimBa place it; without gain and bias, so the leaves and
  their checkpoint key paths are those of a plain MLP). ``LayerNorm`` is a pytree with no leaves.
- ``"norm": BatchRenorm(mean, var)`` on a hidden layer: batch renormalisation (Ioffe, 2017) of the
  pre-activation, parameter-free, as CrossQ puts it in its critics. Applied (``mlp_apply``) it uses
  the running statistics, ``(h - mean) / sqrt(var + BRN_EPS)``; in training (``mlp_apply_train``)
  the batch's, ``(h - mu_B) / sigma_B * r + d`` with ``r = clip(sigma_B / sigma, 1/R_MAX, R_MAX)``
  and ``d = clip((mu_B - mean) / sigma, -D_MAX, D_MAX)`` held constant, and it returns the running
  statistics moved ``BRN_MOMENTUM`` of the way to the batch's (no gradient reaches them).
- ``"input_norm": RunningStats`` on the first layer: the input's leading ``D`` entries (``D`` =
  the statistics' size: the observation part of a critic's ``concat(obs, action)``) are normalised
  with ``lt_sac.normalize.normalize`` before the first matmul, the statistics held constant (no
  gradient reaches them, so Adam leaves them as they are). The trainer writes a run's running
  statistics there (``obs_norm``), and ``lt_sac.runfolder.load_pretrained`` a source run's, so a
  network acts on raw observations wherever it is applied: evaluation, transfer, export.
"""
from __future__ import annotations

from typing import Callable, NamedTuple, Sequence

import jax
import jax.numpy as jnp

from lt_sac.normalize import RunningStats, normalize

Params = list
LN_EPS = 1e-5
BRN_EPS, BRN_MOMENTUM, R_MAX, D_MAX = 1e-3, 0.01, 3.0, 5.0
"""Batch renormalisation: CrossQ's epsilon and momentum, Ioffe's final clips of r and d."""


class LayerNorm(NamedTuple):
    """Marks a hidden layer as layer-normalised (no parameters, no leaves)."""


class BatchRenorm(NamedTuple):
    """A hidden layer's batch renormalisation: running statistics of its pre-activation."""

    mean: jnp.ndarray  # (units,)
    var: jnp.ndarray  # (units,)


def mlp_init(key: jax.Array, sizes: Sequence[int], layer_norm: bool = False,
             batch_renorm: bool = False) -> Params:
    """Parameters of an MLP with layer widths ``sizes`` = (inputs, hidden..., outputs); with
    ``layer_norm`` every hidden layer carries the ``LayerNorm`` marker, with ``batch_renorm`` its
    ``BatchRenorm`` statistics (mean 0, variance 1); the weights are the same, drawn from the same
    keys, either way."""
    if layer_norm and batch_renorm:
        raise ValueError("a layer takes layer_norm or batch_renorm, not both")
    params = []
    n_layers = len(sizes) - 1
    for i, (k, (n_in, n_out)) in enumerate(zip(jax.random.split(key, n_layers),
                                               zip(sizes[:-1], sizes[1:]))):
        kw, kb = jax.random.split(k)
        bound = 1.0 / jnp.sqrt(n_in)
        layer = {"w": jax.random.uniform(kw, (n_in, n_out), jnp.float32, -bound, bound),
                 "b": jax.random.uniform(kb, (n_out,), jnp.float32, -bound, bound)}
        if i < n_layers - 1 and layer_norm:
            layer["norm"] = LayerNorm()
        if i < n_layers - 1 and batch_renorm:
            layer["norm"] = BatchRenorm(jnp.zeros(n_out, jnp.float32), jnp.ones(n_out, jnp.float32))
        params.append(layer)
    return params


def with_input_norm(params: Params, stats: RunningStats) -> Params:
    """``params`` normalising their input's leading entries with ``stats`` (their first layer's
    ``input_norm``, replaced if there was one)."""
    return [{**params[0], "input_norm": stats}, *params[1:]]


def layer_norm(h: jnp.ndarray) -> jnp.ndarray:
    """``h`` (..., units) normalised over its last axis, without gain or bias."""
    mean = jnp.mean(h, axis=-1, keepdims=True)
    var = jnp.mean(jnp.square(h - mean), axis=-1, keepdims=True)
    return (h - mean) * jax.lax.rsqrt(var + LN_EPS)


def batch_renorm(h: jnp.ndarray, stats: BatchRenorm, train: bool) -> tuple[jnp.ndarray, BatchRenorm]:
    """``h`` (..., units) renormalised, and the running statistics after it (moved only in
    training, over every leading axis of ``h``)."""
    sigma = jnp.sqrt(stats.var + BRN_EPS)
    if not train:
        return (h - stats.mean) / sigma, stats
    axes = tuple(range(h.ndim - 1))
    mu_b, var_b = jnp.mean(h, axis=axes), jnp.var(h, axis=axes)
    sigma_b = jnp.sqrt(var_b + BRN_EPS)
    r = jax.lax.stop_gradient(jnp.clip(sigma_b / sigma, 1.0 / R_MAX, R_MAX))
    d = jax.lax.stop_gradient(jnp.clip((mu_b - stats.mean) / sigma, -D_MAX, D_MAX))
    moved = jax.tree_util.tree_map(
        lambda old, new: jax.lax.stop_gradient(old + BRN_MOMENTUM * (new - old)), stats,
        BatchRenorm(mu_b, var_b))
    return (h - mu_b) / sigma_b * r + d, moved


def _forward(params: Params, x: jnp.ndarray, activation: Callable, train: bool):
    if "input_norm" in params[0]:
        stats = jax.tree_util.tree_map(jax.lax.stop_gradient, params[0]["input_norm"])
        d = stats.mean.shape[-1]
        x = jnp.concatenate([normalize(stats, x[..., :d]), x[..., d:]], axis=-1)
    out = []
    for layer in params[:-1]:
        h = x @ layer["w"] + layer["b"]
        norm = layer.get("norm")
        if isinstance(norm, BatchRenorm):
            h, norm = batch_renorm(h, norm, train)
            layer = {**layer, "norm": norm}
        elif norm is not None:
            h = layer_norm(h)
        x = activation(h)
        out.append(layer)
    return x @ params[-1]["w"] + params[-1]["b"], out + [params[-1]]


def mlp_apply(params: Params, x: jnp.ndarray,
              activation: Callable[[jnp.ndarray], jnp.ndarray] = jax.nn.relu) -> jnp.ndarray:
    """``x`` (..., inputs) through the MLP; ``activation`` between layers, none after the last;
    layer, input and batch normalisation (running statistics) where the parameters carry them."""
    return _forward(params, x, activation, False)[0]


def mlp_apply_train(params: Params, x: jnp.ndarray,
                    activation: Callable[[jnp.ndarray], jnp.ndarray] = jax.nn.relu
                    ) -> tuple[jnp.ndarray, Params]:
    """``mlp_apply`` in training: batch renormalisation with the batch ``x``'s statistics; also
    returns the parameters with the running statistics moved (the same ``params`` without
    batch renormalisation)."""
    return _forward(params, x, activation, True)
