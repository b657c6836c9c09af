"""Privileged critic inputs (an asymmetric actor-critic): the env's features against what they
describe, their way through the buffer and n-step windows, and a probe whose value only the
privileged critic can learn.

The probe is a one-step bandit with a hidden context: every episode draws ``c`` in {-1, +1},
given in ``info["privileged"]`` and never in the observation (a constant), and pays ``c * a0``.
Its Q is ``c * a0``: a critic that sees ``c`` can fit it exactly, one that does not is left with
the loss of predicting ``E[c a0 | a] = 0``, ``2 E[a0^2]`` over the twin critics.
"""
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brax.envs.base import State

import envs
from envs import fidelity, privileged
from envs.bounds import observation_bounds
from lt_sac.config import make_config
from lt_sac.export import policy_arrays
from lt_sac.nstep import nstep_batch
from lt_sac.sac import critic_init
from lt_sac.trainer import make_train, make_trainer, privileged_size
from conftest import ProbeEnv
from test_nstep import Schedule, G


class HiddenContext(ProbeEnv):
    """One step per episode; context ``c`` drawn per episode, reward ``c * a0`` (terminated)."""
    OBS_SIZE, ACT_SIZE = 1, 2

    def __init__(self, show_critic: bool):
        self.show_critic = show_critic

    def _state(self, key, reward, done):
        c = jnp.where(jax.random.bernoulli(key), 1.0, -1.0)
        info = {"truncation": jnp.zeros(())}
        if self.show_critic:
            info["privileged"] = c[None]
        return State(pipeline_state=(c, key), obs=jnp.ones(1), reward=reward, done=done,
                     metrics={}, info=info)

    def reset(self, rng):
        return self._state(rng, jnp.zeros(()), jnp.zeros(()))

    def step(self, state, action):
        c, key = state.pipeline_state
        return self._state(jax.random.fold_in(key, 1), c * action[0], jnp.ones(()))


@pytest.mark.slow
def test_the_privileged_critic_learns_a_value_the_actor_cannot_see():
    config = make_config(hidden=(32, 32), num_envs=8, batch_size=128, buffer_size=4096,
                         learning_starts=256, chunk_iterations=250, total_steps=256 + 8 * 1500)
    losses = {}
    for show in (True, False):
        env = HiddenContext(show)
        state, metrics = jax.jit(make_train(config, env))(jax.random.PRNGKey(0))
        losses[show] = float(metrics["critic_loss"][-1])
        inputs = state.params.critic[0]["w"].shape[1]  # twin critics: (2, in, hidden)
        assert inputs == 1 + show + 2  # observation, the context when shown, action
        assert state.params.actor[0]["w"].shape[0] == 1  # the actor: the observation only
        assert ("state" in state.buffer.data) == show
        assert privileged_size(env) == int(show)
    assert losses[True] < 0.1 * losses[False], losses


def test_the_buffer_keeps_each_observations_features_and_windows_carry_them():
    class Tagged(Schedule):  # features 10 * position, for obs and next_obs alike
        def reset(self, rng):
            s = super().reset(rng)
            return s.replace(info={**s.info, "privileged": 10.0 * s.obs})

        def step(self, state, action):
            s = super().step(state, action)
            return s.replace(info={**s.info, "privileged": 10.0 * s.obs})

    config = make_config(hidden=(8,), num_envs=4, batch_size=8, buffer_size=128, learning_starts=80,
                         chunk_iterations=1, total_steps=84, n_step=3, gamma=G)
    buffer = jax.jit(make_trainer(config, Tagged()).init)(jax.random.PRNGKey(0), config.hyper()).buffer
    data, filled = buffer.data, int(buffer.size)
    np.testing.assert_array_equal(data["state"], 10.0 * data["obs"])
    np.testing.assert_array_equal(data["next_state"], 10.0 * data["next_obs"])
    rows = jnp.arange(filled - 8)[:, None] + 4 * jnp.arange(3)
    batch = nstep_batch(data, rows, jnp.float32(G))
    np.testing.assert_array_equal(batch["state"], 10.0 * batch["obs"])
    np.testing.assert_array_equal(batch["next_state"], 10.0 * batch["next_obs"])


@pytest.fixture(scope="module")
def walls():
    return envs.make("random", worlds="walls", reward="geodesic", random_layouts=2, episode_pairs=32,
                     heading_offset=math.pi, privileged=("geodesic", "fidelity"),
                     randomize=(("latency", 0, 1), ("lidar_noise", 0.0, 0.02), ("dropout", 0, 0.1)))


def test_features_are_the_path_and_the_drawn_fidelity_of_the_new_state(walls):
    assert walls.privileged_size == 9 == privileged_size(walls)
    assert walls.observation_size == envs.make("a").observation_size  # the actor's view unchanged
    state = jax.jit(jax.vmap(walls.reset))(jax.random.split(jax.random.PRNGKey(0), 32))
    step = jax.jit(jax.vmap(walls.step))
    path = jax.jit(jax.vmap(lambda sim: walls._geodesic(sim, sim.pose)))
    rng = np.random.default_rng(0)
    resets = 0
    for _ in range(30):
        state = step(state, jnp.asarray(rng.uniform(-1, 1, (32, 2)), jnp.float32))
        resets += int(np.sum(np.asarray(state.done)))
        sim, got = state.pipeline_state, np.asarray(state.info["privileged"])
        d, heading = path(sim)  # of the state that obs is of
        np.testing.assert_allclose(got[:, 0], np.clip(np.asarray(d) / walls.diagonal, 0, 2), atol=1e-6)
        np.testing.assert_allclose(got[:, 1:3], np.stack([np.cos(heading), np.sin(heading)], 1),
                                   atol=1e-6)
        fid = sim.fidelity
        np.testing.assert_allclose(got[:, 3], np.asarray(fid.lidar_noise) / 0.02, atol=1e-6)
        np.testing.assert_allclose(got[:, 4], np.asarray(fid.dropout) / 0.1, atol=1e-6)
        np.testing.assert_array_equal(got[:, 5], np.asarray(fid.latency, np.float32))
        np.testing.assert_array_equal(got[:, 6:8], 0.0)  # motor noise, coupling: off
        np.testing.assert_array_equal(got[:, 8], 1.0)  # no acceleration limits
    assert resets > 0  # auto-resets happened: their features are the new episode's
    assert set(np.unique(got[:, 5])) == {0.0, 1.0}


def test_mover_features_are_where_the_movers_are_and_go_in_the_robots_frame():
    env = envs.make("f", privileged=("movers",))
    m = env.slots.movers
    assert env.privileged_size == 4 * m and m >= 6
    step = jax.jit(lambda s, a: env.step(s, a, auto_reset=False))
    state = jax.jit(env.reset)(jax.random.PRNGKey(4))
    for _ in range(5):
        seen = np.asarray(state.info["privileged"]).reshape(m, 4)
        now = env.telemetry(state)
        after = env.telemetry(step(state, jnp.zeros(2)))
        x, y, yaw = np.asarray(now["pose"], np.float64)
        back = np.array([[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]])  # robot -> world
        active = np.asarray(now["mover_active"])
        world = seen[:, :2] @ back.T * env.config.range_max + [x, y]
        np.testing.assert_allclose(world[active], np.asarray(now["movers"])[active, :2], atol=1e-4)
        moved = seen[:, 2:] @ back.T * env.config.v_max * env.config.dt
        np.testing.assert_allclose(moved[active], np.asarray(after["movers"] - now["movers"])[active, :2],
                                   atol=1e-4)
        np.testing.assert_array_equal(seen[~active], 0.0)
        state = step(state, jnp.array([0.5, 0.3]))


def test_fidelity_features_scale_each_value_by_its_range():
    spec = fidelity.spec_of(envs.EnvConfig(randomize=(("motor_noise", 0.0, 0.2), ("accel", 1.0, 2.0))))
    fid = fidelity.Fidelity(jnp.float32(0), jnp.float32(0), jnp.int32(0), jnp.float32(0.05),
                            jnp.float32(0), jnp.array([1.5, 19.4]))
    np.testing.assert_allclose(privileged.fidelity_features(fid, spec), [0, 0, 0, 0.25, 0, 0.75])


@pytest.mark.parametrize("option, message", [
    (("geodesic",), "reads the fields of reward='geodesic'"),
    (("speed",), "privileged 'speed' is unknown; allowed: geodesic, fidelity, movers"),
    (("fidelity", "fidelity"), "names a feature twice"),
    ("fidelity", "must be a list of names"),
])
@pytest.mark.parametrize("field", ["privileged", "oracle_inputs"])
def test_bad_privileged_options_are_named(field, option, message):
    with pytest.raises(ValueError, match=message.replace("privileged", field)
                       .replace("(", r"\(").replace(")", r"\)")):
        envs.EnvConfig(**{field: option})


@pytest.mark.slow
def test_oracle_inputs_end_the_observation_with_the_critics_features():
    """The diagnostic: the policy sees the movers as the critics do, after its own inputs."""
    plain = envs.make("f")
    oracle = envs.make("f", privileged=("movers",), oracle_inputs=("movers",))
    assert oracle.observation_size == plain.observation_size + oracle.privileged_size
    keys = jax.random.split(jax.random.PRNGKey(2), 16)
    a, b = jax.jit(jax.vmap(plain.reset))(keys), jax.jit(jax.vmap(oracle.reset))(keys)
    step_a, step_b = jax.jit(jax.vmap(plain.step)), jax.jit(jax.vmap(oracle.step))
    resets = 0
    for i in range(40):
        n = plain.observation_size
        np.testing.assert_array_equal(b.obs[:, :n], a.obs)  # its own inputs unchanged
        np.testing.assert_array_equal(b.obs[:, n:], b.info["privileged"])
        action = jnp.tile(jnp.array([1.0, 0.4 * np.sin(i)]), (16, 1))
        a, b = step_a(a, action), step_b(b, action)
        resets += int(np.sum(np.asarray(b.done)))
    assert resets > 0  # the new episode's features after an auto-reset
    low, high = observation_bounds(oracle)
    assert np.isinf(high[plain.observation_size:]).all() and (high[:plain.observation_size] <= 2).all()


def test_a_run_with_oracle_inputs_is_not_exported():
    env = envs.make("f", privileged=("movers",), oracle_inputs=("movers",))
    actor = [{"w": np.zeros((env.observation_size, 4)), "b": np.zeros(4)}]
    with pytest.raises(ValueError, match=r"oracle_inputs = \['movers'\].*not exported"):
        policy_arrays(env, actor)


def test_privileged_critics_need_critics_of_their_own():
    """An agent that starts from a source's critics without the privileged inputs (FT-SAC, F-SAC:
    ``init_params``) is refused; one that only brings its actor (T-SAC, LT-SAC, the residual
    policy) gets the wider critics, and so does one whose source critics take them
    (``distill_init`` from a source with the same ``privileged``)."""
    config = make_config(hidden=(8,), num_envs=2, total_steps=64, learning_starts=16, batch_size=8)
    actor_only = make_trainer(config, HiddenContext(False)).agent
    trainer = make_trainer(config, HiddenContext(True), actor_only)
    params = jax.eval_shape(trainer.init, jax.random.PRNGKey(0), config.hyper()).params
    assert params.critic[0]["w"].shape[1] == 1 + 1 + 2
    narrow = critic_init(jax.random.PRNGKey(1), 1, 2, (8,))  # a source without the feature
    with pytest.raises(ValueError, match="privileged critic inputs \\(1 features\\) need critics"
                                         ".*critics of 3 inputs, this target's take 4"):
        make_trainer(config, HiddenContext(True), actor_only._replace(
            init_params=lambda p: p._replace(critic=narrow, target_critic=narrow)))
    wide = make_trainer(config, HiddenContext(True), actor_only._replace(init_params=lambda p: p))
    assert wide.agent.init_params is not None


@pytest.mark.parametrize("preset", ["geodesic", "proximity", "cautious", "prioritised"])
def test_presets_with_privileged_critics_refuse_the_source_critics_of_ft_and_f_sac(preset):
    for algo in ("ft-sac", "f-sac"):
        with pytest.raises(ValueError, match="needs critics of their own.*use preset 'recipe'"):
            make_config(preset, algo=algo, pretrained="src")
        cleared = make_config(preset, algo=algo, pretrained="src", env=(("privileged", ()),))
        assert cleared.env_options()["privileged"] == ()
    assert make_config(preset, algo="t-sac", pretrained="src").env_options()["privileged"] == ("geodesic",)


@pytest.mark.parametrize("preset, base, change", [
    ("proximity", "geodesic", {"proximity_reward": -0.2, "proximity_margin": 0.3}),
    ("cautious", "proximity", {"collision_reward": -30.0})])
def test_a_preset_is_its_base_with_its_change(preset, base, change):
    made, under = (make_config(p).env_options() for p in (preset, base))
    assert {k: v for k, v in made.items() if k not in under or under[k] != v} == change
    assert set(under) <= set(made)
    assert make_config(preset).to_dict() | {"preset": base, "env": None} == \
        make_config(base).to_dict() | {"env": None}


def test_prioritised_is_cautious_with_its_replay_and_discount():
    made, under = make_config("prioritised"), make_config("cautious")
    assert made.env_options() == under.env_options()
    changed = {k: v for k, v in made.to_dict().items() if under.to_dict()[k] != v}
    assert changed == {"preset": "prioritised", "gamma": 0.98, "priority_alpha": 0.6,
                       "priority_every": 8}
