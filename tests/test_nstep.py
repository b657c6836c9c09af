"""n-step returns against hand-computed 3-step targets on a probe env whose episodes end at known
steps, through the trainer's own buffer (its row layout, auto-resets and wrap-around included).

The probe walks a fixed schedule of ``PERIOD = 10`` positions, one per step, each env starting at
a random position; the observation is the position. Episodes (positions):

    0 1 2   goal at 2 (terminated, +8)
    3 4     timeout at 4 (truncated: the transition's s' is already position 5's)
    5       IBRM stop at 5 (terminated, -2)
    6 7 8 9 timeout at 9

and the reward of position p is 0.1 (p + 1) except at the goal and the stop.
"""
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brax.envs.base import State

from lt_sac.config import make_config
from lt_sac.nstep import nstep_batch, nstep_sample, window_rows
from lt_sac.trainer import make_trainer
from conftest import ProbeEnv

PERIOD = 10
REWARD = np.array([0.1, 0.2, 8.0, 0.4, 0.5, -2.0, 0.7, 0.8, 0.9, 1.0], np.float32)
TERMINATED = np.array([0, 0, 1, 0, 0, 1, 0, 0, 0, 0], np.float32)
TRUNCATED = np.array([0, 0, 0, 0, 1, 0, 0, 0, 0, 1], np.float32)
G = 0.9
# Hand-computed 3-step targets per start position: (reward sum, steps, terminated, truncated,
# position of the bootstrap observation s').
EXPECTED = {
    0: (0.1 + G * 0.2 + G * G * 8.0, 3, 1, 0, 3),  # the goal ends the window: no bootstrap
    1: (0.2 + G * 8.0, 2, 1, 0, 3),
    2: (8.0, 1, 1, 0, 3),
    3: (0.4, 1, 0, 0, 4),  # timeout at the 2nd step: bootstrap from position 4, r_4 left out
    4: (0.0, 0, 0, 1, 5),  # the timeout itself: dropped by the critic loss
    5: (-2.0, 1, 1, 0, 6),  # the IBRM stop ends it
    6: (0.7 + G * 0.8 + G * G * 0.9, 3, 0, 0, 9),  # three steps, bootstrap from position 9
    7: (0.8 + G * 0.9, 2, 0, 0, 9),  # timeout at the 3rd step: bootstrap from position 9
    8: (0.9, 1, 0, 0, 9),
    9: (0.0, 0, 0, 1, 0),
}


class Schedule(ProbeEnv):
    """Position p cycles 0..PERIOD-1; step p pays REWARD[p] and ends the episode as
    TERMINATED / TRUNCATED say (an episode's positions are known, so are its n-step targets)."""
    OBS_SIZE = 1
    ACT_SIZE = 1

    def reset(self, rng):
        p = jax.random.randint(rng, (), 0, PERIOD)
        z = jnp.zeros(())
        return State(pipeline_state=p, obs=p.astype(jnp.float32)[None], reward=z, done=z,
                     metrics={}, info={"truncation": z})

    def step(self, state, action):
        p = state.pipeline_state
        nxt = (p + 1) % PERIOD
        done = jnp.asarray(TERMINATED + TRUNCATED)[p]
        return state.replace(pipeline_state=nxt, obs=nxt.astype(jnp.float32)[None],
                             reward=jnp.asarray(REWARD)[p], done=done,
                             info={"truncation": jnp.asarray(TRUNCATED)[p]})


def _buffer(buffer_size, iterations, num_envs=4):
    config = make_config(hidden=(8,), num_envs=num_envs, batch_size=8, buffer_size=buffer_size,
                         learning_starts=iterations * num_envs, chunk_iterations=1,
                         total_steps=(iterations + 1) * num_envs, n_step=3, gamma=G)
    trainer = make_trainer(config, Schedule())
    state = jax.jit(trainer.init)(jax.random.PRNGKey(0), config.hyper())
    return state.buffer


@pytest.fixture(scope="module")
def buffers():
    """One buffer still filling (30 iterations of 4 envs: 120 of 128 rows), one that has wrapped
    (capacity 32, 50 iterations written)."""
    return _buffer(128, 30), _buffer(32, 50)


def position(buffer, rows):
    return np.asarray(buffer.data["obs"][rows, 0]).astype(int)


def test_three_step_targets_match_the_hand_computed_ones(buffers):
    buffer = buffers[0]
    n_envs, newest = 4, int(buffer.index) - 1
    starts = {}
    for r in range(newest - 2 * n_envs, -1, -1):  # rows with two newer iterations after them
        starts.setdefault(int(position(buffer, r)), r)
    assert sorted(starts) == list(range(PERIOD))
    rows = jnp.asarray([[starts[p] + n_envs * k for k in range(3)] for p in range(PERIOD)])
    # The next transition of an env is num_envs rows later: positions advance by one.
    np.testing.assert_array_equal(position(buffer, rows),
                                  (np.arange(PERIOD)[:, None] + np.arange(3)) % PERIOD)
    batch = jax.jit(nstep_batch)(buffer.data, rows, jnp.float32(G))
    for p, (ret, steps, term, trunc, boot) in EXPECTED.items():
        assert float(batch["reward"][p]) == pytest.approx(ret, rel=1e-6), p
        assert float(batch["steps"][p]) == steps, p
        assert float(batch["terminated"][p]) == term, p
        assert float(batch["truncated"][p]) == trunc, p
        assert float(batch["obs"][p, 0]) == p
        if not trunc:
            assert float(batch["next_obs"][p, 0]) == boot, p


def test_sampled_windows_follow_one_env_across_the_wrap(buffers):
    for buffer in buffers:
        rows = jax.jit(window_rows, static_argnums=(2, 3, 4))(buffer, jax.random.PRNGKey(1), 512, 3, 4)
        pos = position(buffer, rows)
        np.testing.assert_array_equal(pos, (pos[:, :1] + np.arange(3)) % PERIOD)
        # never the two newest iterations as a start (their windows are not complete)
        newest = int(buffer.index) - 1
        age = (newest - np.asarray(rows[:, 0])) % buffer.capacity
        assert age.min() >= 8 and age.max() < int(buffer.size)
        assert len(np.unique(np.asarray(rows[:, 0]))) > int(buffer.size) // 2  # spread out


def test_sampled_batches_agree_with_the_table(buffers):
    batch = jax.jit(nstep_sample, static_argnums=(2, 3, 4))(buffers[1], jax.random.PRNGKey(2),
                                                            256, 3, 4, jnp.float32(G))
    for i in range(256):
        ret, steps, term, trunc, boot = EXPECTED[int(batch["obs"][i, 0])]
        assert float(batch["reward"][i]) == pytest.approx(ret, rel=1e-6)
        assert (float(batch["steps"][i]), float(batch["terminated"][i]),
                float(batch["truncated"][i])) == (steps, term, trunc)
        if not trunc:
            assert float(batch["next_obs"][i, 0]) == boot


def test_one_step_windows_are_the_replayed_transitions(buffers):
    buffer = buffers[1]
    rows = jnp.arange(int(buffer.size))[:, None]
    batch = nstep_batch(buffer.data, rows, jnp.float32(G))
    kept = np.asarray(buffer.data["truncated"]) == 0  # a timeout's window is dropped whole
    assert 0 < kept.sum() < len(kept)
    for k in ("obs", "action", "reward", "next_obs", "terminated", "truncated"):
        np.testing.assert_array_equal(np.asarray(batch[k])[kept], np.asarray(buffer.data[k])[kept])
    np.testing.assert_array_equal(batch["truncated"], buffer.data["truncated"])
    np.testing.assert_array_equal(batch["steps"], kept.astype(np.float32))
