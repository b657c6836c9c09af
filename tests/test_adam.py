"""lt_sac.adam against optax as an oracle: trajectories, clipping, step count, traced lr, zero grads."""
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from lt_sac.adam import adam_init, adam_update, global_norm

STEPS = 100


def _tree(key, shapes):
    keys = jax.random.split(key, len(shapes))
    leaves = [jax.random.normal(k, s) for k, s in zip(keys, shapes)]
    # A nested pytree: a list of layer dicts and a bare scalar, like SAC's parameters.
    return {"layers": [{"w": leaves[0], "b": leaves[1]}, {"w": leaves[2], "b": leaves[3]}],
            "log_alpha": leaves[4]}


SHAPES = [[(3, 5), (5,), (5, 2), (2,), ()], [(7, 1), (1,), (1, 4), (4,), ()]]


def _grads(params, centre, step):
    """Gradients that depend on the parameters (a quadratic bowl around ``centre``) plus per-step
    noise whose scale varies over three orders of magnitude; every 7th step the gradient is
    exactly zero (momentum must still move the parameters, as optax's does)."""
    g = jax.tree_util.tree_map(lambda p, c: 2.0 * (p - c), params, centre)
    leaves, treedef = jax.tree_util.tree_flatten(g)
    keys = jax.random.split(jax.random.fold_in(jax.random.PRNGKey(7), step), len(leaves))
    scale = 10.0 ** (1.5 * jnp.sin(0.3 * step.astype(jnp.float32)))
    leaves = [scale * (x + jax.random.normal(k, x.shape)) for x, k in zip(leaves, keys)]
    zero = (step % 7) == 3
    return jax.tree_util.tree_unflatten(treedef, [jnp.where(zero, 0.0, x) for x in leaves])


def _zero_grads(params, centre, step):
    return jax.tree_util.tree_map(jnp.zeros_like, params)


@partial(jax.jit, static_argnames=("grads", "clip"))
def run_ours(params, centre, lr, max_grad_norm=1.0, grads=_grads, clip=False):
    """STEPS of our Adam; lr and max_grad_norm are traced (clip=False: no clipping). Returns the
    final (params, state) and per step (params, global norm of the unclipped gradient)."""
    def body(carry, step):
        p, s = carry
        g = grads(p, centre, step)
        p, s = adam_update(g, s, p, lr, max_grad_norm=max_grad_norm if clip else None)
        return (p, s), (p, global_norm(g))

    return jax.lax.scan(body, (params, adam_init(params)), jnp.arange(STEPS))


@partial(jax.jit, static_argnames=("clip",))
def run_optax(params, centre, lr, max_grad_norm=1.0, clip=False):
    tx = optax.adam(lr)
    if clip:
        tx = optax.chain(optax.clip_by_global_norm(max_grad_norm), tx)

    def body(carry, step):
        p, s = carry
        updates, s = tx.update(_grads(p, centre, step), s, p)
        return (optax.apply_updates(p, updates), s), optax.apply_updates(p, updates)

    return jax.lax.scan(body, (params, tx.init(params)), jnp.arange(STEPS))


def _leaves(tree):
    return jax.tree_util.tree_leaves(tree)


@pytest.mark.parametrize("shapes", SHAPES)
@pytest.mark.parametrize("lr", [1e-3, 3e-2])
def test_matches_optax_adam_over_100_steps(shapes, lr):
    params = _tree(jax.random.PRNGKey(0), shapes)
    centre = _tree(jax.random.PRNGKey(1), shapes)
    (p_ours, s_ours), (traj_ours, _) = run_ours(params, centre, lr)
    (p_ref, s_ref), traj_ref = run_optax(params, centre, lr)
    # Every intermediate parameter vector, not just the last one.
    for a, b in zip(_leaves(traj_ours), _leaves(traj_ref)):
        np.testing.assert_allclose(a, b, rtol=2e-5, atol=2e-6 * max(lr / 1e-3, 1))
    moved = max(float(jnp.max(jnp.abs(a - b))) for a, b in zip(_leaves(p_ours), _leaves(params)))
    assert moved > 10 * lr  # the comparison is not between two unmoved copies
    assert int(s_ours.step) == STEPS
    adam_ref = s_ref[0]
    assert int(adam_ref.count) == STEPS
    for a, b in zip(_leaves(s_ours.mu), _leaves(adam_ref.mu)):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6)
    for a, b in zip(_leaves(s_ours.nu), _leaves(adam_ref.nu)):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-8)


@pytest.mark.parametrize("max_norm", [0.5, 5.0])
def test_clipping_matches_optax_chain(max_norm):
    shapes = SHAPES[0]
    params = _tree(jax.random.PRNGKey(2), shapes)
    centre = _tree(jax.random.PRNGKey(3), shapes)
    lr = 1e-2
    _, (traj_ours, norms) = run_ours(params, centre, lr, max_norm, clip=True)
    _, traj_ref = run_optax(params, centre, lr, max_norm, clip=True)
    for a, b in zip(_leaves(traj_ours), _leaves(traj_ref)):
        np.testing.assert_allclose(a, b, rtol=2e-5, atol=2e-5)
    # The clip was active on some steps and idle on others, so both branches were compared.
    norms = np.asarray(norms)
    assert (norms > max_norm).any() and ((norms < max_norm) & (norms > 0)).any()
    _, (traj_plain, _) = run_ours(params, centre, lr)
    diff = max(float(jnp.max(jnp.abs(a - b))) for a, b in zip(_leaves(traj_ours), _leaves(traj_plain)))
    assert diff > 1e-4  # clipping changed the trajectory


def test_global_norm():
    tree = {"a": jnp.array([3.0, 0.0]), "b": [jnp.array([[4.0]]), jnp.array(12.0)]}
    assert float(global_norm(tree)) == pytest.approx(13.0)
    assert float(global_norm(tree)) == pytest.approx(float(optax.global_norm(tree)))


def test_step_count_starts_at_one():
    params = {"w": jnp.array([1.0, -2.0, 3.0])}
    state = adam_init(params)
    assert int(state.step) == 0
    g = {"w": jnp.array([0.5, -4.0, 1e-3])}
    lr = 0.1
    new, state = adam_update(g, state, params, lr)
    assert int(state.step) == 1
    # With t = 1 the bias corrections undo (1 - b1) and (1 - b2) exactly: the first step is
    # lr * g / (|g| + eps), i.e. lr * sign(g). t = 0 would divide by zero; an uncorrected
    # first step would be ~lr * 0.1 / 0.0316 * sign(g) = 3.16 lr.
    np.testing.assert_allclose(new["w"], params["w"] - lr * np.sign(g["w"]), rtol=1e-5, atol=1e-6)
    for k in range(2, 6):
        new, state = adam_update(g, state, new, lr)
        assert int(state.step) == k
    # Each optimiser state counts its own steps.
    other = adam_init(params)
    _, other = adam_update(g, other, params, lr)
    assert int(other.step) == 1 and int(state.step) == 5


def test_traced_lr_under_vmap_equals_separate_runs():
    shapes = SHAPES[0]
    params = _tree(jax.random.PRNGKey(4), shapes)
    centre = _tree(jax.random.PRNGKey(5), shapes)
    lrs = [1e-4, 1e-3, 1e-2]
    (p_swept, s_swept), _ = jax.vmap(lambda lr: run_ours(params, centre, lr))(jnp.array(lrs))
    finals = []
    for i, lr in enumerate(lrs):
        (p_one, _), _ = run_ours(params, centre, lr)
        finals.append(p_one)
        for a, b in zip(_leaves(p_swept), _leaves(p_one)):
            np.testing.assert_allclose(a[i], b, rtol=1e-6, atol=1e-7)
        assert int(s_swept.step[i]) == STEPS
    # The three learning rates gave three different results.
    w = [np.asarray(f["layers"][0]["w"]) for f in finals]
    assert not np.allclose(w[0], w[1]) and not np.allclose(w[1], w[2])


@pytest.mark.parametrize("clip", [False, True])
def test_zero_gradients_from_the_start_leave_parameters_unchanged(clip):
    params = _tree(jax.random.PRNGKey(6), SHAPES[1])
    (p, s), _ = run_ours(params, params, 0.1, 1.0, grads=_zero_grads, clip=clip)
    for a, b in zip(_leaves(p), _leaves(params)):
        np.testing.assert_array_equal(a, b)
    assert int(s.step) == STEPS
    assert all(not np.any(x) for x in _leaves((s.mu, s.nu)))
