"""The gymnax-style face of NavEnv (``envs.gymnax_env``), checked against real clients nobody here
wrote: gymnax's own Pendulum (the contract: what each of reset/step returns), rejax's SAC
training on scenario (a), and rejax's brax compatibility layer stepping NavEnv through brax's
registry. Needs the ``interop`` extra (gymnax < 1.0: rejax 0.1.3 unpacks the 5-tuple step that
gymnax 1.0 replaced). Every test here compiles a rollout (5-50 s of CPU each): all are slow.
"""
import math

import gymnax
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import rejax
from rejax.compat import create as rejax_create

from envs import gymnax_env



@pytest.fixture(scope="module")
def nav_a():
    env, params = gymnax_env.make("a", heading_offset=math.pi, episode_pairs=256)
    return env, params


def _vmapped_rollout(env, params, actions, key):
    """reset + step N envs as rejax does it (``vmap(step, in_axes=(0, 0, 0, None))``), one
    ``(T, N, A)`` action sequence; returns the reset output and each step's 5-tuple, stacked."""
    n = actions.shape[1]
    reset = jax.vmap(env.reset, in_axes=(0, None))(jax.random.split(key, n), params)

    def body(state, inputs):
        action, k = inputs
        out = jax.vmap(env.step, in_axes=(0, 0, 0, None))(jax.random.split(k, n), state, action,
                                                         params)
        return out[1], out

    keys = jax.random.split(jax.random.fold_in(key, 1), actions.shape[0])
    return reset, jax.lax.scan(body, reset[1], (actions, keys))[1]


_compiled_rollout = jax.jit(_vmapped_rollout, static_argnums=0)


def _rollout(env, params, actions, key):
    return jax.device_get(_compiled_rollout(env, params, actions, key))


RANDOM_ACTIONS = jax.random.uniform(jax.random.PRNGKey(5), (300, 8, 2), minval=-1.0, maxval=1.0)
"""300 steps of 8 envs under uniformly random actions."""


@pytest.fixture(scope="module")
def random_rollout(nav_a):
    env, params = nav_a
    return _rollout(env, params, RANDOM_ACTIONS, jax.random.PRNGKey(6))


def _contract(rollout, env, params) -> dict:
    """The shapes and dtypes a gymnax client relies on."""
    (obs0, _), (obs, _, reward, done, info) = rollout
    return {"reset_obs": (obs0.dtype, obs0.shape[1:]), "obs": (obs.dtype, obs.shape[2:]),
            "reward": (reward.dtype, reward.ndim), "done": (done.dtype, done.ndim),
            "discount": info["discount"].ndim,
            "spaces": (type(env.observation_space(params)), type(env.action_space(params)))}


@pytest.mark.slow
def test_reset_and_step_return_what_gymnax_envs_return(nav_a, random_rollout):
    """Oracle: gymnax's own Pendulum-v1 (a continuous-action gymnax env), rolled out the same way;
    everything but the observation and action sizes must agree."""
    env, params = nav_a
    pendulum, pendulum_params = gymnax.make("Pendulum-v1")
    actions = jax.random.uniform(jax.random.PRNGKey(0), (3, 2, 1), minval=-1.0, maxval=1.0)
    ours = _contract(random_rollout, env, params)
    theirs = _contract(_rollout(pendulum, pendulum_params, actions, jax.random.PRNGKey(0)),
                       pendulum, pendulum_params)
    size = env.observation_space(params).shape
    assert ours["obs"] == ours["reset_obs"] == (jnp.float32, size)
    assert theirs["obs"] == theirs["reset_obs"] == (jnp.float32, (3,))
    for entry in ("reward", "done", "discount", "spaces"):
        assert ours[entry] == theirs[entry], entry
    assert params.max_steps_in_episode == 500  # 100 s at dt = 0.2
    assert gymnax_env.make("a", dt=0.1)[1].max_steps_in_episode == 1000


@pytest.mark.slow
def test_observations_lie_in_the_observation_space(nav_a, random_rollout):
    env, params = nav_a
    (obs0, _), (obs, _, _, done, _) = random_rollout
    low, high = (np.asarray(b) for b in (env.observation_space(params).low,
                                          env.observation_space(params).high))
    assert ((obs0 >= low) & (obs0 <= high)).all()
    assert ((obs >= low) & (obs <= high)).all()
    assert done.sum() >= 2  # the rollout crossed episode ends (auto-resets) too
    samples = jax.vmap(env.action_space(params).sample)(jax.random.split(jax.random.PRNGKey(7), 64))
    assert samples.shape == (64, 2) and float(jnp.abs(samples).max()) <= 1.0


@pytest.mark.slow
def test_step_is_navenv_step_with_gymnax_flags(nav_a):
    """The face adds nothing: obs, reward and the next state are NavEnv's (whose step takes no
    key, so the step keys, a fresh one each step, are unused); ``done`` is its flag as a bool;
    ``discount`` is 0 exactly on termination; an episode end auto-resets to a new episode, as
    gymnax envs do."""
    env, params = nav_a
    nav = env.nav
    forward = jnp.array([1.0, 0.0])  # full speed straight on: into a wall of (a) within 140 steps

    def body(state, k):
        out = env.step(k, state, forward, params)
        return out[1], (out, nav.step(state, forward), state.pipeline_state.episode)

    obs0, state = env.reset(jax.random.PRNGKey(3), params)
    run = jax.jit(lambda s: jax.lax.scan(body, s, jax.random.split(jax.random.PRNGKey(4), 200)))
    out, ref, episode = jax.device_get(run(state)[1])
    np.testing.assert_array_equal(obs0, jax.jit(nav.reset)(jax.random.PRNGKey(3)).obs)
    obs, next_state, reward, done, info = out
    for a, b in zip(jax.tree_util.tree_leaves(next_state), jax.tree_util.tree_leaves(ref)):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(obs, ref.obs)
    np.testing.assert_array_equal(reward, ref.reward)
    np.testing.assert_array_equal(done, ref.done > 0)
    np.testing.assert_array_equal(info["discount"], 1.0 - ref.info["terminated"])
    ends = np.flatnonzero(done)
    assert len(ends) >= 1
    assert (info["outcome"][ends] == 2).all() and (info["discount"][ends] == 0.0).all()  # walls
    assert (next_state.pipeline_state.episode[ends] == episode[ends] + 1).all()
    assert (next_state.pipeline_state.step[ends] == 0).all()


def _first_episodes(env, params, act, key, n=64, horizon=500):
    """(success rate, mean return) of the first episode of ``n`` envs under ``act(obs, key)``."""
    k_reset, k_run = jax.random.split(key)
    obs, state = jax.vmap(env.reset, in_axes=(0, None))(jax.random.split(k_reset, n), params)

    def body(carry, k):
        obs, state, outcome, ret = carry
        k_act, k_step = jax.random.split(k)
        action = jax.vmap(act)(obs, jax.random.split(k_act, n))
        obs, state, reward, done, info = jax.vmap(env.step, in_axes=(0, 0, 0, None))(
            jax.random.split(k_step, n), state, action, params)
        running = outcome == 0
        ret = ret + jnp.where(running, reward, 0.0)
        outcome = jnp.where(running & done, info["outcome"], outcome)
        return (obs, state, outcome, ret), None

    init = (obs, state, jnp.zeros(n, jnp.int32), jnp.zeros(n))
    (_, _, outcome, ret), _ = jax.lax.scan(body, init, jax.random.split(k_run, horizon))
    return jnp.mean(outcome == 1), jnp.mean(ret)


@pytest.mark.slow
def test_rejax_sac_learns_scenario_a(nav_a):
    """rejax's SAC (its own networks, buffer and losses) on the adapter, 24 k env steps: the
    untrained and the trained policy scored on the same 64 first episodes."""
    env, params = nav_a
    algo = rejax.SAC.create(env=env, env_params=params, num_envs=16, total_timesteps=24_000,
                            eval_freq=24_000, learning_rate=1e-3, batch_size=256,
                            buffer_size=100_000, fill_buffer=2_000, hidden_layer_sizes=(64, 64),
                            skip_initial_evaluation=True)
    algo = algo.replace(eval_callback=lambda algo, ts, key: ())  # scored below instead
    untrained = algo.init_state(jax.random.PRNGKey(0))
    trained, _ = jax.jit(lambda ts: algo.train(train_state=ts))(
        untrained)
    score = jax.jit(lambda ts, k: _first_episodes(env, params, algo.make_act(ts), k))
    success_before, return_before = map(float, score(untrained, jax.random.PRNGKey(1)))
    success_after, return_after = map(float, score(trained, jax.random.PRNGKey(1)))
    assert int(trained.global_step) >= 24_000
    assert success_after >= success_before + 0.3, (success_before, success_after)
    assert return_after > return_before + 20.0, (return_before, return_after)


@pytest.mark.slow
def test_rejax_brax_layer_steps_navenv_like_the_adapter(nav_a, random_rollout):
    """rejax's own brax compatibility layer (``rejax.compat.create("brax/...")``) reaches NavEnv
    through brax's registry (``lt_sac_nav``, registered when ``envs`` is imported): until the first
    episode ends, it sees exactly what the adapter sees."""
    env, params = nav_a
    braxed, braxed_params = rejax_create("brax/lt_sac_nav", scenario="a", heading_offset=math.pi,
                                         episode_pairs=256)
    (ours0, _), (ours, _, our_reward, our_done, _) = random_rollout
    (theirs0, _), (theirs, _, their_reward, their_done, _) = _rollout(
        braxed, braxed_params, RANDOM_ACTIONS, jax.random.PRNGKey(6))
    np.testing.assert_array_equal(ours0, theirs0)
    running = ~np.cumsum(our_done, axis=0).astype(bool)  # (T, N) before the first episode end
    assert running.sum() > 100
    np.testing.assert_allclose(ours[running], theirs[running], atol=1e-6)
    np.testing.assert_allclose(our_reward[running], their_reward[running], atol=1e-6)
    np.testing.assert_array_equal(our_done[running], their_done[running])
