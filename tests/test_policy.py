"""The tanh-Gaussian policy against densities computed independently in NumPy (float64)."""
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from lt_sac.policy import (LOG_STD_MAX, LOG_STD_MIN, deterministic_action, gaussian_params,
                           sample_action, squashed_log_prob)


def _np_density(a, mean, std):
    """Density of a = tanh(u), u ~ N(mean, std) per dimension, in float64: the Gaussian pdf at
    atanh(a) times the Jacobian |du/da| = 1 / (1 - a^2), multiplied over dimensions."""
    a = np.asarray(a, np.float64)
    u = np.arctanh(a)
    pdf = np.exp(-0.5 * ((u - mean) / std) ** 2) / (std * np.sqrt(2 * np.pi))
    return np.prod(pdf / (1.0 - a ** 2), axis=-1)


def _constant_actor(mean, raw_log_std):
    """A one-layer actor whose output ignores the observation: (mean, raw log std)."""
    b = jnp.asarray(np.concatenate([mean, raw_log_std]), jnp.float32)
    return [{"w": jnp.zeros((1, b.shape[0])), "b": b}]


def _raw_for(log_std):
    """The raw network output that gaussian_params maps to ``log_std`` (inverse of its tanh)."""
    x = 2 * (np.asarray(log_std) - LOG_STD_MIN) / (LOG_STD_MAX - LOG_STD_MIN) - 1
    return np.arctanh(x)


CASES = [  # (mean, log_std) per action dimension
    (np.array([0.3, -0.5]), np.array([-0.5, 0.2])),
    (np.array([1.2, 0.0]), np.array([-1.5, -0.3])),
    (np.array([-0.4, 0.8]), np.array([0.5, -1.0])),
]


@pytest.mark.parametrize("mean, log_std", CASES)
def test_log_prob_equals_change_of_variables(mean, log_std):
    rng = np.random.default_rng(0)
    a = rng.uniform(-0.995, 0.995, size=(500, 2))
    u = np.arctanh(a)
    ours = squashed_log_prob(jnp.asarray(u, jnp.float32), jnp.asarray(mean, jnp.float32),
                             jnp.asarray(log_std, jnp.float32))
    ref = np.log(_np_density(a, mean, np.exp(log_std)))
    np.testing.assert_allclose(ours, ref, rtol=1e-4, atol=1e-4)


@pytest.mark.parametrize("mean, log_std", CASES)
def test_density_integrates_to_one_over_the_square(mean, log_std):
    # Midpoint rule in theta with a = -cos(theta), da = sin(theta) dtheta: the nodes crowd towards
    # +-1, where a wide Gaussian piles its squashed mass.
    n = 1200
    theta = (np.arange(n) + 0.5) * np.pi / n
    nodes, weights = -np.cos(theta), np.sin(theta) * np.pi / n
    ga, gb = np.meshgrid(nodes, nodes, indexing="ij")
    a = np.stack([ga, gb], axis=-1).reshape(-1, 2)
    w = np.outer(weights, weights).reshape(-1)
    u = jnp.asarray(np.arctanh(a), jnp.float32)
    logp = squashed_log_prob(u, jnp.asarray(mean, jnp.float32), jnp.asarray(log_std, jnp.float32))
    mass = float(np.sum(np.exp(np.asarray(logp, np.float64)) * w))
    assert mass == pytest.approx(1.0, abs=1e-3)
    # Without the Jacobian 1 / (1 - a^2), or with it twice, the mass is far from 1.


@pytest.mark.parametrize("mean, log_std", CASES[:2])
def test_samples_follow_the_density(mean, log_std):
    actor = _constant_actor(mean, _raw_for(log_std))
    obs = jnp.zeros((200_000, 1))
    a, logp = jax.jit(sample_action)(actor, obs, jax.random.PRNGKey(0))
    a, logp = np.asarray(a, np.float64), np.asarray(logp, np.float64)
    assert a.shape == (200_000, 2) and logp.shape == (200_000,)
    assert np.all(np.abs(a) <= 1.0)
    # The returned log-probability is the density of the returned action.
    inside = np.all(np.abs(a) < 0.999, axis=-1)
    np.testing.assert_allclose(logp[inside], np.log(_np_density(a[inside], mean, np.exp(log_std))),
                               rtol=1e-3, atol=2e-3)
    # A 2-d histogram agrees with the density integrated over each bin (Simpson in each dim).
    bins = np.linspace(-1, 1, 11)
    hist, _, _ = np.histogram2d(a[:, 0], a[:, 1], bins=[bins, bins])
    hist = hist / len(a)
    fine = 40
    expected = np.zeros((10, 10))
    for i in range(10):
        for j in range(10):
            xs = np.linspace(bins[i], bins[i + 1], fine + 1)[:-1] + 0.5 * (bins[1] - bins[0]) / fine
            ys = np.linspace(bins[j], bins[j + 1], fine + 1)[:-1] + 0.5 * (bins[1] - bins[0]) / fine
            gx, gy = np.meshgrid(xs, ys, indexing="ij")
            dens = _np_density(np.stack([gx, gy], -1), mean, np.exp(log_std))
            expected[i, j] = dens.sum() * ((bins[1] - bins[0]) / fine) ** 2
    assert expected.sum() == pytest.approx(1.0, abs=5e-3)
    sigma = np.sqrt(expected * (1 - expected) / len(a)) + 1e-4
    assert np.max(np.abs(hist - expected) / sigma) < 6.0


@pytest.mark.parametrize("u", [-100.0, -30.0, -12.0, 12.0, 30.0, 100.0])
def test_log_prob_is_finite_and_accurate_for_large_u(u):
    mean = jnp.full((2,), u, jnp.float32)
    log_std = jnp.full((2,), LOG_STD_MIN, jnp.float32)
    x = jnp.full((2,), u, jnp.float32)
    logp = float(squashed_log_prob(x, mean, log_std))
    assert math.isfinite(logp)
    # log(1 - tanh(u)^2) = log 4 - 2|u| - 2 log1p(exp(-2|u|)), in float64: 1 - tanh^2 underflows
    # to 0 in float32 already at |u| ~ 9 (log would give -inf).
    log_det = math.log(4.0) - 2 * abs(u) - 2 * math.log1p(math.exp(-2 * abs(u)))
    gauss = -LOG_STD_MIN - 0.5 * math.log(2 * math.pi)
    assert logp == pytest.approx(2 * (gauss - log_det), rel=1e-5)
    grads = jax.grad(lambda x, m: squashed_log_prob(x, m, log_std), argnums=(0, 1))(x, mean)
    assert all(np.all(np.isfinite(g)) for g in grads)


def test_sample_action_at_saturation_is_finite():
    actor = _constant_actor(np.array([40.0, -40.0]), np.array([0.0, 0.0]))
    a, logp = sample_action(actor, jnp.zeros((64, 1)), jax.random.PRNGKey(1))
    assert np.all(np.isfinite(np.asarray(logp)))
    assert np.all(np.abs(np.asarray(a)) <= 1.0)
    g = jax.grad(lambda p: jnp.sum(sample_action(p, jnp.zeros((64, 1)), jax.random.PRNGKey(1))[1]))(actor)
    assert all(np.all(np.isfinite(x)) for x in jax.tree_util.tree_leaves(g))


def test_log_std_bounds():
    raw = jnp.asarray(np.concatenate([np.linspace(-1e4, 1e4, 101), [0.0]]), jnp.float32)
    out = jnp.concatenate([jnp.zeros((raw.shape[0], 1)), raw[:, None]], axis=-1)  # (mean, raw)
    actor = [{"w": jnp.eye(2), "b": jnp.zeros(2)}]
    mean, log_std = gaussian_params(actor, out)
    log_std = np.asarray(log_std)[:, 0]
    assert np.all(log_std >= LOG_STD_MIN) and np.all(log_std <= LOG_STD_MAX)
    assert log_std[0] == pytest.approx(LOG_STD_MIN) and log_std[100] == pytest.approx(LOG_STD_MAX)
    assert log_std[-1] == pytest.approx(0.5 * (LOG_STD_MIN + LOG_STD_MAX))
    assert np.all(np.diff(log_std[:101]) >= 0)
    # Random networks with huge outputs stay inside the bounds too.
    big = [{"w": 1e3 * jax.random.normal(jax.random.PRNGKey(2), (3, 4)), "b": jnp.zeros(4)}]
    _, ls = gaussian_params(big, jax.random.normal(jax.random.PRNGKey(3), (1000, 3)))
    assert float(ls.min()) >= LOG_STD_MIN and float(ls.max()) <= LOG_STD_MAX
    assert float(ls.min()) < LOG_STD_MIN + 0.01 and float(ls.max()) > LOG_STD_MAX - 0.01


def test_deterministic_action_is_tanh_of_mean():
    mean = np.array([0.7, -2.0])
    actor = _constant_actor(mean, np.array([0.3, -0.3]))
    np.testing.assert_allclose(deterministic_action(actor, jnp.zeros((3, 1))),
                               np.tile(np.tanh(mean), (3, 1)), rtol=1e-6)
