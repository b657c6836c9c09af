"""``make_train(config, env=...)`` on an env we did not write: brax's own ``inverted_pendulum``,
wrapped as brax's trainers wrap it (``EpisodeWrapper`` for the time limit and ``truncation``,
``AutoResetWrapper``), checks the claim that the trainer trains any brax ``Env`` with a flat
observation: after a short run the deterministic policy's return beats the untrained policy's on
the same episodes. The env runs brax's ``spring`` pipeline, whose compile takes about 30% less
CPU time than the default ``generalized`` one (16.6 s vs 23.3 s); with this budget the mean return
went from 23 to 113 on spring and from 8 to 90 on generalized.
"""
import jax
import jax.numpy as jnp
import pytest
from brax.envs import get_environment
from brax.envs.wrappers.training import AutoResetWrapper, EpisodeWrapper

from lt_sac import make_config, make_train, make_trainer

EPISODE = 200
"""Steps per episode (the time limit): the best return is 200 (+1 per upright step)."""


def _first_episode_returns(env, act, key, n=16):
    """Return of each of ``n`` envs' first episode (it ends when the pole falls or at the limit)."""
    state = jax.vmap(env.reset)(jax.random.split(key, n))

    def body(carry, _):
        state, total, alive = carry
        state = jax.vmap(env.step)(state, act(state.obs))
        return (state, total + alive * state.reward, alive * (1.0 - state.done)), None

    init = (state, jnp.zeros(n), jnp.ones(n))
    return jax.lax.scan(body, init, None, EPISODE)[0][1]


@pytest.mark.slow
def test_make_train_learns_brax_inverted_pendulum():
    pendulum = get_environment("inverted_pendulum", backend="spring")
    env = AutoResetWrapper(EpisodeWrapper(pendulum, EPISODE, action_repeat=1))
    config = make_config("fast", num_envs=8, total_steps=16_000, learning_starts=1_000,
                         chunk_iterations=500)
    trainer = make_trainer(config, env)
    hyper = config.hyper()
    state, metrics = jax.jit(make_train(config, env))(
        jax.random.PRNGKey(0))
    score = jax.jit(lambda actor, key: _first_episode_returns(
        env, lambda obs: trainer.agent.act(actor, obs, hyper), key))
    untrained = score(trainer.agent.init(jax.random.PRNGKey(42)), jax.random.PRNGKey(7))
    trained = score(state.params.actor, jax.random.PRNGKey(7))
    assert int(metrics["episodes"].sum()) > 0  # episodes ended and were counted
    assert float(trained.mean()) >= float(untrained.mean()) + 50.0, (untrained, trained)
