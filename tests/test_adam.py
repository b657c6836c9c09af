"""lt_sac.adam against optax as an oracle: trajectories, clipping, step count, traced lr, zero grads."""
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


def _grad_fn(centre):
    """Gradients that depend on the parameters (a quadratic bowl) plus per-step noise whose scale
    varies over three orders of magnitude; every 7th step the gradient is exactly zero (momentum
    must still move the parameters, as optax's does)."""

    def grads(params, step):
        g = jax.grad(lambda p: sum(jnp.sum(jnp.square(a - c)) for a, c in zip(
            jax.tree_util.tree_leaves(p), jax.tree_util.tree_leaves(centre))))(params)
        leaves, treedef = jax.tree_util.tree_flatten(g)
        keys = jax.random.split(jax.random.fold_in(jax.random.PRNGKey(7), step), len(leaves))
        scale = 10.0 ** (1.5 * jnp.sin(0.3 * step.astype(jnp.float32)))
        leaves = [scale * (x + jax.random.normal(k, x.shape)) for x, k in zip(leaves, keys)]
        zero = (step % 7) == 3
        return jax.tree_util.tree_unflatten(treedef, [jnp.where(zero, 0.0, x) for x in leaves])

    return grads


def _ours(params, grads, lr, max_grad_norm=None):
    def body(carry, step):
        p, s = carry
        p, s = adam_update(grads(p, step), s, p, lr, max_grad_norm=max_grad_norm)
        return (p, s), p

    return jax.lax.scan(body, (params, adam_init(params)), jnp.arange(STEPS))


def _optax(params, grads, tx):
    def body(carry, step):
        p, s = carry
        updates, s = tx.update(grads(p, step), s, p)
        p = optax.apply_updates(p, updates)
        return (p, s), p

    return jax.lax.scan(body, (params, tx.init(params)), jnp.arange(STEPS))


@pytest.mark.parametrize("shapes", SHAPES)
@pytest.mark.parametrize("lr", [1e-3, 3e-2])
def test_matches_optax_adam_over_100_steps(shapes, lr):
    params = _tree(jax.random.PRNGKey(0), shapes)
    grads = _grad_fn(_tree(jax.random.PRNGKey(1), shapes))
    (p_ours, s_ours), traj_ours = jax.jit(lambda p: _ours(p, grads, lr))(params)
    (p_ref, s_ref), traj_ref = jax.jit(lambda p: _optax(p, grads, optax.adam(lr)))(params)
    # Every intermediate parameter vector, not just the last one.
    for a, b in zip(jax.tree_util.tree_leaves(traj_ours), jax.tree_util.tree_leaves(traj_ref)):
        np.testing.assert_allclose(a, b, rtol=2e-5, atol=2e-6 * max(lr / 1e-3, 1))
    moved = max(float(jnp.max(jnp.abs(a - b))) for a, b in zip(
        jax.tree_util.tree_leaves(p_ours), jax.tree_util.tree_leaves(params)))
    assert moved > 10 * lr  # the comparison is not between two unmoved copies
    assert int(s_ours.step) == STEPS
    adam_ref = s_ref[0]
    for a, b in zip(jax.tree_util.tree_leaves(s_ours.mu), jax.tree_util.tree_leaves(adam_ref.mu)):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-7)
    for a, b in zip(jax.tree_util.tree_leaves(s_ours.nu), jax.tree_util.tree_leaves(adam_ref.nu)):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-9)


@pytest.mark.parametrize("max_norm", [0.5, 5.0])
def test_clipping_matches_optax_chain(max_norm):
    shapes = SHAPES[0]
    params = _tree(jax.random.PRNGKey(2), shapes)
    grads = _grad_fn(_tree(jax.random.PRNGKey(3), shapes))
    lr = 1e-2
    (_, _), traj_ours = jax.jit(lambda p: _ours(p, grads, lr, max_norm))(params)
    tx = optax.chain(optax.clip_by_global_norm(max_norm), optax.adam(lr))
    (_, _), traj_ref = jax.jit(lambda p: _optax(p, grads, tx))(params)
    for a, b in zip(jax.tree_util.tree_leaves(traj_ours), jax.tree_util.tree_leaves(traj_ref)):
        np.testing.assert_allclose(a, b, rtol=2e-5, atol=2e-5)
    # The clip was active on some steps and idle on others, so both branches were compared.
    (_, _), traj_plain = jax.jit(lambda p: _ours(p, grads, lr))(params)
    before = jax.tree_util.tree_map(lambda p0, t: jnp.concatenate([p0[None], t[:-1]]), params, traj_ours)
    norms = np.asarray(jax.jit(jax.vmap(lambda p, i: global_norm(grads(p, i))))(before, jnp.arange(STEPS)))
    assert (norms > max_norm).any() and ((norms < max_norm) & (norms > 0)).any()
    diff = max(float(jnp.max(jnp.abs(a - b))) for a, b in zip(
        jax.tree_util.tree_leaves(traj_ours), jax.tree_util.tree_leaves(traj_plain)))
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
    grads = _grad_fn(_tree(jax.random.PRNGKey(5), shapes))
    lrs = jnp.array([1e-4, 1e-3, 1e-2])
    (p_swept, s_swept), _ = jax.jit(jax.vmap(lambda lr: _ours(params, grads, lr)))(lrs)
    finals = []
    for i, lr in enumerate([1e-4, 1e-3, 1e-2]):
        (p_one, s_one), _ = jax.jit(lambda p: _ours(p, grads, lr))(params)
        finals.append(p_one)
        for a, b in zip(jax.tree_util.tree_leaves(p_swept), jax.tree_util.tree_leaves(p_one)):
            np.testing.assert_allclose(a[i], b, rtol=1e-6, atol=1e-7)
        assert int(s_swept.step[i]) == STEPS
    # The three learning rates gave three different results.
    w = [np.asarray(f["layers"][0]["w"]) for f in finals]
    assert not np.allclose(w[0], w[1]) and not np.allclose(w[1], w[2])


@pytest.mark.parametrize("max_grad_norm", [None, 1.0])
def test_zero_gradients_from_the_start_leave_parameters_unchanged(max_grad_norm):
    params = _tree(jax.random.PRNGKey(6), SHAPES[1])
    zeros = lambda p, step: jax.tree_util.tree_map(jnp.zeros_like, p)
    (p, s), _ = jax.jit(lambda p: _ours(p, zeros, 0.1, max_grad_norm))(params)
    for a, b in zip(jax.tree_util.tree_leaves(p), jax.tree_util.tree_leaves(params)):
        np.testing.assert_array_equal(a, b)
    assert int(s.step) == STEPS
    assert all(not np.any(x) for x in jax.tree_util.tree_leaves((s.mu, s.nu)))
