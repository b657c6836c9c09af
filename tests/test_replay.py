"""The circular replay buffer: wrap-around, sampling from the filled part only, oversize inserts."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from lt_sac.replay import replay_init, replay_insert, replay_sample

EXAMPLE = {"obs": jnp.zeros(3), "action": jnp.zeros(2), "reward": jnp.zeros(()),
           "step": jnp.zeros((), jnp.int32)}


def _batch(start, n):
    """n items numbered start, start + 1, ...; every leaf carries the number."""
    i = jnp.arange(start, start + n)
    return {"obs": jnp.tile(i[:, None], (1, 3)).astype(jnp.float32),
            "action": jnp.tile(-i[:, None], (1, 2)).astype(jnp.float32),
            "reward": i.astype(jnp.float32), "step": i.astype(jnp.int32)}


def test_init_shapes_and_dtypes():
    buf = replay_init(EXAMPLE, 7)
    assert buf.capacity == 7 and int(buf.index) == 0 and int(buf.size) == 0
    assert buf.data["obs"].shape == (7, 3) and buf.data["reward"].shape == (7,)
    assert buf.data["step"].dtype == jnp.int32 and buf.data["obs"].dtype == jnp.float32


@pytest.mark.parametrize("jit", [False, True])
def test_wrap_around_keeps_the_newest(jit):
    capacity, n = 10, 4
    insert = jax.jit(replay_insert) if jit else replay_insert
    buf = replay_init(EXAMPLE, capacity)
    total = 0
    for k in range(7):  # 28 items into 10 slots
        buf = insert(buf, _batch(total, n))
        total += n
        assert int(buf.index) == total % capacity
        assert int(buf.size) == min(total, capacity)
        held = sorted(np.asarray(buf.data["step"][: int(buf.size)]).tolist())
        assert held == list(range(max(0, total - capacity), total))  # the newest, nothing older
        # Every leaf of a slot belongs to the same item.
        np.testing.assert_array_equal(buf.data["obs"][:, 0], buf.data["step"])
        np.testing.assert_array_equal(buf.data["action"][:, 1], -buf.data["step"])
        np.testing.assert_array_equal(buf.data["reward"], buf.data["step"])
    # Item j sits in slot j % capacity.
    np.testing.assert_array_equal(np.asarray(buf.data["step"]) % capacity, np.arange(capacity))


def test_insert_of_exactly_capacity_items():
    buf = replay_insert(replay_init(EXAMPLE, 5), _batch(0, 3))
    buf = replay_insert(buf, _batch(3, 5))
    assert int(buf.index) == 3 and int(buf.size) == 5
    assert sorted(np.asarray(buf.data["step"]).tolist()) == [3, 4, 5, 6, 7]


def test_batch_larger_than_capacity_raises():
    buf = replay_init(EXAMPLE, 5)
    with pytest.raises(ValueError, match="6.*capacity 5"):
        replay_insert(buf, _batch(0, 6))


def test_sampling_draws_only_from_the_filled_part():
    buf = replay_init(EXAMPLE, 1000)
    buf = replay_insert(buf, _batch(1, 5))  # items 1..5 in slots 0..4; slots 5.. hold zeros
    sample = jax.jit(replay_sample, static_argnums=2)(buf, jax.random.PRNGKey(0), 20_000)
    steps = np.asarray(sample["step"])
    assert set(steps.tolist()) == {1, 2, 3, 4, 5}
    counts = np.bincount(steps, minlength=6)[1:]
    np.testing.assert_allclose(counts / len(steps), 0.2, atol=0.015)  # uniform
    np.testing.assert_array_equal(sample["obs"][:, 2], steps)  # leaves stay together
    # Different keys give different batches.
    other = replay_sample(buf, jax.random.PRNGKey(1), 64)["step"]
    assert not np.array_equal(np.asarray(other), steps[:64])


def test_sampling_after_wrap_covers_the_whole_buffer():
    buf = replay_init(EXAMPLE, 8)
    buf = replay_insert(replay_insert(buf, _batch(0, 6)), _batch(6, 6))  # items 4..11 held
    steps = np.asarray(replay_sample(buf, jax.random.PRNGKey(2), 4000)["step"])
    assert set(steps.tolist()) == set(range(4, 12))
