"""The learnability curriculum (lt_sac.curriculum): counts by hand, probabilities that follow the
counts (hypothesis invariants), weighted resets at those probabilities, and the trainer's counts
equal to the episodes it reports, its envs' distribution equal to the counts'."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import TINY, Bandit
from hypothesis import given, settings
from hypothesis import strategies as st

import envs
from lt_sac import curriculum
from lt_sac.config import make_config
from lt_sac.trainer import make_trainer


def test_counts_decay_then_credit_the_episodes_that_ended():
    counts = curriculum.SceneCounts(jnp.array([2.0, 0.0, 4.0]), jnp.array([1.0, 0.0, 4.0]))
    done = jnp.array([1.0, 0.0, 1.0, 1.0])
    scene = jnp.array([1, 1, 2, 1])
    success = jnp.array([1.0, 1.0, 0.0, 0.0])
    out = curriculum.update_counts(counts, done, scene, success, decay=0.5)
    np.testing.assert_allclose(np.asarray(out.attempts), [1.0, 2.0, 3.0])
    np.testing.assert_allclose(np.asarray(out.successes), [0.5, 1.0, 2.0])


def test_probabilities_favour_the_layouts_solved_half_the_time():
    # unseen (p = 0.5), always solved, never solved, half solved
    counts = curriculum.SceneCounts(jnp.array([0.0, 50.0, 50.0, 50.0]),
                                    jnp.array([0.0, 50.0, 0.0, 25.0]))
    p = np.asarray(curriculum.scene_probabilities(counts, mix=0.2))
    score = np.array([0.25, (51 / 52) * (1 / 52), (1 / 52) * (51 / 52), 0.25])
    np.testing.assert_allclose(p, 0.8 * score / score.sum() + 0.05, rtol=1e-5)
    assert p[0] == pytest.approx(p[3]) and p[1] == pytest.approx(p[2]) and p[3] > 5 * p[1]


@settings(max_examples=50, deadline=None)
@given(st.lists(st.tuples(st.floats(0, 100), st.floats(0, 1)), min_size=1, max_size=20),
       st.floats(0.01, 1.0))
def test_probabilities_are_a_distribution_with_a_uniform_floor(rows, mix):
    attempts = np.array([a for a, _ in rows])
    counts = curriculum.SceneCounts(jnp.asarray(attempts, jnp.float32),
                                    jnp.asarray(attempts * np.array([f for _, f in rows]), jnp.float32))
    p = np.asarray(curriculum.scene_probabilities(counts, mix))
    assert p.sum() == pytest.approx(1.0, abs=1e-5)
    assert (p >= mix / len(rows) - 1e-6).all()
    # learnability orders them: the closer p_hat to 1/2, the likelier
    p_hat = (np.asarray(counts.successes) + 1) / (attempts + 2)
    closer = np.argsort(np.abs(p_hat - 0.5), kind="stable")
    assert (np.diff(p[closer]) <= 1e-6).all()


def test_weighted_resets_draw_scenes_at_the_written_probabilities():
    env = envs.make("random", random_layouts=4, episode_pairs=8, weighted_scenes=True)
    probs = jnp.array([0.1, 0.0, 0.6, 0.3])
    first = env.reset(jax.random.key(0))
    sim = first.pipeline_state._replace(scene_cdf=jnp.cumsum(probs))
    # every step of a 1-step episode (time_limit 0.2 s = one control period) resets
    short = envs.make("random", random_layouts=4, episode_pairs=8, weighted_scenes=True,
                      time_limit=0.2)
    step = jax.jit(jax.vmap(short.step))
    state = jax.vmap(lambda k: first.replace(pipeline_state=sim._replace(key=k)))(
        jax.random.split(jax.random.key(1), 4000))
    state = step(state, jnp.zeros((4000, 2)))
    freq = np.bincount(np.asarray(state.pipeline_state.scene_id), minlength=4) / 4000
    np.testing.assert_allclose(freq, np.asarray(probs), atol=0.025)
    assert freq[1] == 0.0


def test_trainer_counts_every_episode_and_writes_the_counts_distribution():
    config = make_config("fast", scenario="random", curriculum="learnability", curriculum_decay=1.0,
                         total_steps=4 * 40, **{**TINY, "learning_starts": 0,
                                                 "env": (("episode_pairs", 8), ("random_layouts", 3),
                                                         ("time_limit", 2.0))})
    trainer = make_trainer(config)
    hyper = config.hyper()
    state = jax.jit(trainer.init)(jax.random.key(0), hyper)
    state, metrics = jax.jit(trainer.chunk)(state, hyper)
    counts = state.scene_counts
    assert float(metrics["episodes"]) > 4
    assert float(counts.attempts.sum()) == pytest.approx(float(metrics["episodes"]))
    assert float(counts.successes.sum()) == pytest.approx(float(metrics["success"]))
    cdf = np.cumsum(np.asarray(curriculum.scene_probabilities(counts, config.curriculum_mix)))
    np.testing.assert_allclose(np.asarray(state.env_state.pipeline_state.scene_cdf),
                               np.broadcast_to(cdf, (4, 3)), rtol=1e-6)


def test_a_curriculum_needs_a_pool_of_layouts():
    with pytest.raises(ValueError, match="curriculum = 'hard' is unknown; allowed: uniform, learnability"):
        make_config("fast", curriculum="hard")
    with pytest.raises(ValueError, match="weighs the layouts of a NavEnv"):
        make_trainer(make_config("fast", curriculum="learnability", **TINY), env=Bandit())
