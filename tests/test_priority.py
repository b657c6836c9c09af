"""Prioritised replay: the draw follows the priorities over the eligible rows only (wrap-around and
n-step windows included), the importance weights are ``(min p / p)^beta``, a new row gets the
largest priority, and in the trainer the priorities are written with every insert and set from
the replayed rows' TD errors; a short run with it learns the bandit."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from lt_sac.config import make_config
from lt_sac.priority import (EPSILON, eligible, inverse_cdf, priority_init, priority_insert,
                             priority_sample, priority_update, snapshot)
from lt_sac.replay import replay_init, replay_insert
from lt_sac.policy import deterministic_action
from lt_sac.sac import critic_apply
from lt_sac.trainer import make_train, make_trainer
from conftest import Bandit
from test_nstep import EXPECTED, G, Schedule

CAPACITY = 12


def _buffer(written: int):
    """A buffer of ``CAPACITY`` rows after ``written`` one-row inserts (row r holds the number of
    its insert)."""
    buffer = replay_init({"i": jnp.zeros((), jnp.int32)}, CAPACITY)
    for i in range(written):
        buffer = replay_insert(buffer, {"i": jnp.array([i], jnp.int32)})
    return buffer


@pytest.mark.parametrize("written, span, reserve", [(7, 0, 0), (7, 3, 0), (20, 0, 0), (20, 4, 0),
                                                    (7, 3, 4), (20, 4, 3)])
def test_draws_follow_the_priorities_over_the_eligible_rows(written, span, reserve):
    """Frequencies of 200,000 draws against ``p_r / sum p`` over the written rows with ``span``
    newer ones after them, the ``reserve`` oldest of a full buffer left out (a binomial's 5
    standard deviations); no other row is ever drawn."""
    buffer = _buffer(written)
    priorities = jnp.asarray(np.linspace(0.2, 3.0, CAPACITY), jnp.float32)
    age = (int(buffer.index) - 1 - np.arange(CAPACITY)) % CAPACITY
    allowed = (age >= span) & (age < min(written, CAPACITY)) & (age < CAPACITY - reserve)
    np.testing.assert_array_equal(eligible(buffer, span, reserve), allowed)
    draws = 200_000
    rows, _ = jax.jit(priority_sample, static_argnums=2)(
        snapshot(priorities, buffer, span, reserve), jax.random.PRNGKey(0), draws, 0.5)
    counts = np.bincount(np.asarray(rows), minlength=CAPACITY)
    p = np.where(allowed, np.asarray(priorities), 0.0)
    p = p / p.sum()
    assert counts[~allowed].sum() == 0
    sd = np.sqrt(draws * p * (1 - p))
    assert np.all(np.abs(counts - draws * p) <= 5 * sd + 1), (counts, draws * p)


def test_a_draw_on_a_zero_row_is_drawn_again():
    """u at 1 (past the last positive row's sum) lands on a zero row: the second fraction decides,
    and where it lands on one too, the row of the largest priority."""
    p = jnp.array([0.0, 2.0, 0.0, 1.0, 0.0, 0.0])
    u = jnp.array([0.0, 0.5, 0.66, 0.67, 1.0, 1.0])
    again = jnp.array([0.9, 0.9, 0.9, 0.9, 0.1, 1.0])
    np.testing.assert_array_equal(inverse_cdf(p, jnp.cumsum(p), u, again), [1, 1, 1, 3, 1, 1])


def test_no_zero_row_is_ever_drawn_at_the_sums_boundaries():
    """A 100,000-row buffer with 30% zero rows, drawn at every row's cumulative sum (as NumPy
    rounds it), one float32 step either side of it and at a million uniform fractions: XLA's
    parallel prefix sum leaves some zero rows' sums a rounding step above their predecessors'
    (a single draw lands on hundreds of them here); with the second draw, none is drawn, and
    the uniform fractions' rows follow the priorities."""
    rng = np.random.default_rng(0)
    p = rng.uniform(0.02, 9.0, 100_000).astype(np.float32)
    p[rng.uniform(size=p.size) < 0.3] = 0.0
    at = np.cumsum(p, dtype=np.float32) / p.sum(dtype=np.float32)
    u = np.clip(np.concatenate([at, np.nextafter(at, 0), np.nextafter(at, 2),
                                rng.uniform(size=1_000_000)]), 0, 1).astype(np.float32)
    cdf = jnp.cumsum(jnp.asarray(p))
    once = jax.jit(lambda u: jnp.searchsorted(cdf, u * cdf[-1], side="right"))(jnp.asarray(u))
    assert int(np.sum(p[np.minimum(np.asarray(once), p.size - 1)] == 0)) > 0  # the gaps are there
    rows = np.asarray(jax.jit(inverse_cdf)(jnp.asarray(p), cdf, jnp.asarray(u),
                                           jnp.asarray(rng.uniform(size=u.size), jnp.float32)))
    assert np.all(p[rows] > 0)
    counts = np.bincount(rows[-1_000_000:], minlength=p.size)
    assert np.corrcoef(counts, p)[0, 1] > 0.9


def test_importance_weights_scale_down_by_the_priorities():
    buffer = _buffer(CAPACITY)
    priorities = jnp.asarray(np.arange(1, CAPACITY + 1), jnp.float32)
    for beta in (0.0, 0.4, 1.0):
        rows, weight = priority_sample(snapshot(priorities, buffer, 0), jax.random.PRNGKey(1), 64,
                                       beta)
        drawn = np.asarray(priorities)[np.asarray(rows)]
        np.testing.assert_allclose(weight, (drawn.min() / drawn) ** beta, rtol=1e-6)
        assert float(jnp.max(weight)) == 1.0


def test_inserts_take_the_largest_priority_and_updates_the_error():
    priorities = priority_init(6)
    priorities = priority_insert(priorities, jnp.int32(4), 3)  # an empty buffer: 1, wrapping
    np.testing.assert_array_equal(priorities, [1, 0, 0, 0, 1, 1])
    priorities = priority_update(priorities, jnp.array([0, 4]), jnp.array([2.0, 0.0]), 0.5)
    np.testing.assert_allclose(priorities, [np.sqrt(2 + EPSILON), 0, 0, 0, np.sqrt(EPSILON), 1],
                               rtol=1e-6)
    priorities = priority_insert(priorities, jnp.int32(1), 2)
    np.testing.assert_allclose(priorities[1:3], [np.sqrt(2 + EPSILON)] * 2, rtol=1e-6)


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
    """With every priority 0 but one complete window's, the chunk's update replays that window
    alone: afterwards its priority is ``(|delta| + eps)^alpha`` of its error, the
    rows just written hold the largest priority (1: nothing was above it), and no other row moved.
    Where the window's target has no bootstrap (it ends at the goal or the IBRM stop) the error is
    against the hand-computed return of ``test_nstep``; a timeout's own window is dropped from the
    loss: no error."""
    trainer, hyper, state, chunk = schedule
    written = int(state.buffer.size)
    np.testing.assert_array_equal(state.priorities, np.arange(128) < written)  # all at 1
    obs = np.asarray(state.buffer.data["obs"][:, 0]).astype(int)
    row = int(np.flatnonzero(obs[:written - 8] == position)[0])  # two newer iterations after it
    after, metrics = chunk(state._replace(priorities=jnp.zeros(128).at[row].set(1.0)), hyper)
    td = float(metrics["priority_td"])
    expected = np.zeros(128)
    expected[(int(state.buffer.index) + np.arange(4)) % 128] = 1.0
    ret, _, terminated, truncated, _ = EXPECTED[position]
    q = np.asarray(critic_apply(state.params.critic, state.buffer.data["obs"][row:row + 1],
                                state.buffer.data["action"][row:row + 1]))[:, 0]
    if truncated:
        assert td == 0.0
    elif terminated:
        assert td == pytest.approx(np.mean(np.abs(q - ret)), rel=1e-4)
    else:  # each of the batch's copies bootstraps with its own a' ~ pi(.|s'): one of them is kept
        assert td > 0.0 and float(after.priorities[row]) > EPSILON ** 0.6
        expected[row] = float(after.priorities[row])
    if terminated or truncated:  # every copy of the window has the same error
        expected[row] = (td + EPSILON) ** 0.6
    np.testing.assert_allclose(after.priorities, expected, rtol=1e-5)


@pytest.mark.parametrize("every", [1, 3])
def test_draws_read_a_snapshot_made_every_kth_update(every):
    """Three iterations from priorities that are 0 but one window's and the 12 rows the chunk's
    inserts overwrite first: the rows of the first insert (at the top, 1) become drawable after
    the third. With a snapshot per update the third update draws them too; with one per 3 updates
    every update draws from the first snapshot, which leaves the rows about to be overwritten out:
    that window alone, so they keep 1, and the state carries that snapshot."""
    config = make_config(hidden=(8,), num_envs=4, batch_size=64, buffer_size=128,
                         learning_starts=32 * 4, chunk_iterations=3, total_steps=35 * 4,
                         n_step=3, gamma=G, priority_alpha=0.6, priority_every=every)
    trainer = make_trainer(config, Schedule())
    hyper = config.hyper()
    state = jax.jit(trainer.init)(jax.random.PRNGKey(0), hyper)
    assert (state.drawable is None) == (every == 1)
    index, row = int(state.buffer.index), 40
    doomed = (index + 4 + np.arange(12)) % 128  # the oldest after the first insert
    priorities = jnp.zeros(128).at[row].set(1.0).at[doomed].set(1.0)
    after, _ = jax.jit(trainer.chunk)(state._replace(priorities=priorities), hyper)
    first = (index + np.arange(4)) % 128  # the first iteration's rows
    got = np.asarray(after.priorities)
    if every == 1:
        assert np.all(got[first] != 1.0)  # 64 draws from 5 rows: each of the 4 replayed
    else:
        np.testing.assert_array_equal(got[first], 1.0)
        np.testing.assert_array_equal(after.drawable.p, np.arange(128) == row)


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
    written = int(state.buffer.size)
    assert np.all(np.asarray(state.priorities)[:written] > 0)


@pytest.mark.parametrize("fields, message", [
    ({"priority_alpha": -0.1}, "priority_alpha = -0.1 must be a number >= 0"),
    ({"priority_beta": 1.5}, "priority_beta = 1.5 must be in [0, 1]"),
    ({"priority_every": 0}, "priority_every = 0 must be an integer >= 1"),
    ({"priority_alpha": 0.6, "priority_every": 8, "n_step": 3, "num_envs": 16, "buffer_size": 160,
      "learning_starts": 64}, "buffer_size = 160 leaves no row to draw: prioritised replay keeps 160")])
def test_bad_priority_options_are_refused(fields, message):
    with pytest.raises(ValueError, match=message.replace("[", r"\[").replace("]", r"\]")):
        make_config(**fields)
