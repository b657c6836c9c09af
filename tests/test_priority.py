"""Prioritised replay: only the rows with ``span`` newer ones hold a priority (wrap-around and n-step
windows included), the sum tree's sums hold, the draw follows the priorities and never reaches a
zero row, the importance weights are ``(min p / p)^beta``, a row that becomes drawable gets the
largest priority so far, and in the trainer the priorities are written with every insert and set
from the replayed rows' TD errors; a short run with it learns the bandit."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from lt_sac.config import make_config
from lt_sac.priority import (EPSILON, PriorityTree, descend, leaves, priority_init,
                             priority_insert, priority_sample, priority_update, set_leaves)
from lt_sac.replay import replay_init, replay_insert
from lt_sac.policy import deterministic_action
from lt_sac.sac import critic_apply
from lt_sac.trainer import make_train, make_trainer
from conftest import Bandit
from test_nstep import EXPECTED, G, Schedule

CAPACITY = 12


def _filled(written: int, span: int, n: int = 1) -> tuple:
    """The priorities and buffer of ``CAPACITY`` rows after ``written`` inserts of ``n`` rows, as
    the trainer makes them (``span`` newer rows before a row can be drawn)."""
    buffer = replay_init({"i": jnp.zeros((), jnp.int32)}, CAPACITY)
    priorities = priority_init(CAPACITY)
    for i in range(written):
        before = buffer.index
        buffer = replay_insert(buffer, {"i": jnp.full((n,), i, jnp.int32)})
        priorities = priority_insert(priorities, before, n, CAPACITY, span, buffer.size)
    return priorities, buffer


def _sums_hold(tree):
    """Every node is the sum of its two children."""
    tree = np.asarray(tree)
    half = tree.shape[0] // 2
    np.testing.assert_allclose(tree[1:half], tree[2:2 * half:2] + tree[3:2 * half:2], rtol=1e-6)


@pytest.mark.parametrize("written, span, n", [(7, 0, 1), (7, 3, 1), (20, 0, 1), (20, 4, 1),
                                              (5, 4, 2), (9, 4, 2)])
def test_only_rows_with_span_newer_ones_can_be_drawn(written, span, n):
    """After each insert exactly the written rows with ``span`` or more newer rows after them hold
    a priority (the largest so far: 1), the others 0; the tree's sums hold."""
    priorities, buffer = _filled(written, span, n)
    age = (int(buffer.index) - 1 - np.arange(CAPACITY)) % CAPACITY
    allowed = (age >= span) & (age < int(buffer.size))
    np.testing.assert_array_equal(leaves(priorities, CAPACITY), allowed.astype(np.float32))
    np.testing.assert_array_equal(leaves(priorities, 16)[CAPACITY:], 0.0)  # past the capacity
    _sums_hold(priorities.tree)


@pytest.mark.parametrize("written, span", [(7, 3), (20, 4)])
def test_draws_follow_the_priorities(written, span):
    """Frequencies of 200,000 draws against ``p_r / sum p`` (a binomial's 5 standard deviations)
    after the eligible rows' priorities were set from errors; no other row is ever drawn."""
    priorities, buffer = _filled(written, span)
    allowed = np.asarray(leaves(priorities, CAPACITY)) > 0
    rows = np.flatnonzero(allowed)
    errors = np.linspace(0.1, 4.0, len(rows)).astype(np.float32)
    priorities = priority_update(priorities, jnp.asarray(rows), jnp.asarray(errors), 0.6)
    _sums_hold(priorities.tree)
    draws = 200_000
    drawn, _ = jax.jit(priority_sample, static_argnums=2)(priorities, jax.random.PRNGKey(0), draws,
                                                          0.5)
    counts = np.bincount(np.asarray(drawn), minlength=CAPACITY)
    p = np.zeros(CAPACITY)
    p[rows] = (errors + EPSILON) ** 0.6
    p = p / p.sum()
    assert counts[~allowed].sum() == 0 and len(counts) == CAPACITY
    sd = np.sqrt(draws * p * (1 - p))
    assert np.all(np.abs(counts - draws * p) <= 5 * sd + 1), (counts, draws * p)


def test_no_zero_row_is_ever_drawn_at_the_sums_boundaries():
    """A 100,000-row tree with 30% zero rows, descended at every row's cumulative sum (float32,
    as NumPy rounds it), one float32 step either side of it, at 0, at 1 and at a million uniform
    fractions: every row reached holds a positive priority, and the rows reached at the uniform
    fractions follow the priorities."""
    rng = np.random.default_rng(0)
    p = rng.uniform(0.02, 9.0, 100_000).astype(np.float32)
    p[rng.uniform(size=p.size) < 0.3] = 0.0
    tree = set_leaves(priority_init(p.size).tree, jnp.arange(p.size), jnp.asarray(p))
    at = np.cumsum(p, dtype=np.float32) / p.sum(dtype=np.float32)
    u = np.clip(np.concatenate([at, np.nextafter(at, 0), np.nextafter(at, 2), [0.0, 1.0],
                                rng.uniform(size=1_000_000)]), 0, 1).astype(np.float32)
    rows = np.asarray(jax.jit(descend)(tree, jnp.asarray(u)))
    assert rows.max() < p.size and np.all(p[rows] > 0)
    counts = np.bincount(rows[-1_000_000:], minlength=p.size)
    assert np.corrcoef(counts, p)[0, 1] > 0.9


def test_importance_weights_scale_down_by_the_priorities():
    priorities = priority_init(CAPACITY)
    priorities = priority_update(priorities, jnp.arange(CAPACITY), jnp.arange(1.0, CAPACITY + 1), 1.0)
    for beta in (0.0, 0.4, 1.0):
        rows, weight = priority_sample(priorities, jax.random.PRNGKey(1), 64, beta)
        drawn = np.asarray(leaves(priorities, CAPACITY))[np.asarray(rows)]
        np.testing.assert_allclose(weight, (drawn.min() / drawn) ** beta, rtol=1e-6)
        assert float(jnp.max(weight)) == 1.0


def test_updates_set_the_errors_and_raise_the_top_that_new_rows_get():
    priorities, buffer = _filled(8, 0)
    priorities = priority_update(priorities, jnp.array([0, 4, 4]), jnp.array([2.0, 0.0, 0.0]), 0.5)
    expected = np.r_[np.sqrt(2 + EPSILON), 1, 1, 1, np.sqrt(EPSILON), 1, 1, 1, 0, 0, 0, 0]
    np.testing.assert_allclose(leaves(priorities, CAPACITY), expected, rtol=1e-6)
    assert float(priorities.top) == pytest.approx(np.sqrt(2 + EPSILON))
    _sums_hold(priorities.tree)
    assert float(priorities.tree[1]) == pytest.approx(expected.sum(), rel=1e-6)
    buffer2 = replay_insert(buffer, {"i": jnp.zeros(2, jnp.int32)})
    priorities = priority_insert(priorities, buffer.index, 2, CAPACITY, 0, buffer2.size)
    np.testing.assert_allclose(leaves(priorities, CAPACITY)[8:10], [np.sqrt(2 + EPSILON)] * 2,
                               rtol=1e-6)


@pytest.fixture(scope="module")
def schedule():
    """A trainer on the n-step probe (4 envs, 3-step windows) and its state after the prefill."""
    config = make_config(hidden=(8,), num_envs=4, batch_size=8, buffer_size=128,
                         learning_starts=30 * 4, chunk_iterations=1, total_steps=32 * 4, n_step=3,
                         gamma=G, priority_alpha=0.6)
    trainer = make_trainer(config, Schedule())
    hyper = config.hyper()
    return trainer, hyper, jax.jit(trainer.init)(jax.random.PRNGKey(0), hyper), jax.jit(trainer.chunk)


@pytest.mark.parametrize("position", [0, 2, 4, 5, 6])
def test_the_trainer_replays_only_what_its_priorities_allow(schedule, position):
    """With every priority 0 but one complete window's, and the top at 0 (so that the rows the
    chunk's insert makes drawable get 0), the chunk's update replays that window alone:
    afterwards its priority is ``(|delta| + eps)^alpha`` of its error and no other row moved.
    After the prefill, the rows with two newer iterations after them held the top, 1.
    Where the window's target has no bootstrap (it ends at the goal or the IBRM stop) the error is
    against the hand-computed return of ``test_nstep``; a timeout's own window is dropped from the
    loss: no error."""
    trainer, hyper, state, chunk = schedule
    written, index = int(state.buffer.size), int(state.buffer.index)
    age = (index - 1 - np.arange(128)) % 128
    np.testing.assert_array_equal(leaves(state.priorities, 128), (age >= 8) & (age < written))
    obs = np.asarray(state.buffer.data["obs"][:, 0]).astype(int)
    row = int(np.flatnonzero((obs == position) & (age >= 8) & (age < written))[0])
    only = PriorityTree(set_leaves(priority_init(128).tree, jnp.array([row]), jnp.ones(1)),
                        jnp.zeros(()))
    after, metrics = chunk(state._replace(priorities=only), hyper)
    td = float(metrics["priority_td"])
    got = np.asarray(leaves(after.priorities, 128))
    expected = np.zeros(128)  # the rows that became drawable took the top, 0
    ret, _, terminated, truncated, _ = EXPECTED[position]
    q = np.asarray(critic_apply(state.params.critic, state.buffer.data["obs"][row:row + 1],
                                state.buffer.data["action"][row:row + 1]))[:, 0]
    if truncated:
        assert td == 0.0
    elif terminated:
        assert td == pytest.approx(np.mean(np.abs(q - ret)), rel=1e-4)
    else:  # each of the batch's copies bootstraps with its own a' ~ pi(.|s'): one of them is kept
        assert td > 0.0 and got[row] > EPSILON ** 0.6
        expected[row] = got[row]
    if terminated or truncated:  # every copy of the window has the same error
        expected[row] = (td + EPSILON) ** 0.6
    np.testing.assert_allclose(got, expected, rtol=1e-5)


def test_a_short_run_with_priorities_learns_the_bandit():
    bandit = Bandit()
    config = make_config(hidden=(32, 32), num_envs=4, batch_size=64, buffer_size=4096,
                         learning_starts=256, chunk_iterations=500, total_steps=256 + 4 * 2000,
                         priority_alpha=0.6)
    state, metrics = jax.jit(make_train(config, bandit))(jax.random.PRNGKey(0))
    np.testing.assert_allclose(deterministic_action(state.params.actor, jnp.ones(1)),
                               bandit.target, atol=0.05)
    td = np.asarray(metrics["priority_td"])
    assert td[-1] < 0.5 * td[0]
    assert np.all(np.asarray(leaves(state.priorities, 4096))[:int(state.buffer.size)] > 0)


@pytest.mark.parametrize("field, value, message", [
    ("priority_alpha", -0.1, "priority_alpha = -0.1 must be a number >= 0"),
    ("priority_beta", 1.5, "priority_beta = 1.5 must be in [0, 1]")])
def test_bad_priority_options_are_refused(field, value, message):
    with pytest.raises(ValueError, match=message.replace("[", r"\[").replace("]", r"\]")):
        make_config(**{field: value})
