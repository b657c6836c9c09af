"""NavEnv's brax face: API facts, auto-reset, episode ends (timeout, static and moving
collisions), mixed-scenario batches, brax's training wrappers, telemetry, and input errors."""
import brax.envs
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brax.envs.base import Env

import envs
from envs import OUTCOMES


def place(state, pose, goal):
    """``state`` with the robot moved to ``pose`` and the goal to ``goal``, at episode step 0."""
    pose = jnp.asarray(pose, jnp.float32)
    goal = jnp.asarray(goal, jnp.float32)
    sim = state.pipeline_state._replace(
        pose=pose, goal=goal, distance=jnp.linalg.norm(goal - pose[:2]),
        step=jnp.zeros((), jnp.int32))
    return state.replace(pipeline_state=sim)


def run_until_done(compiled, state, action, max_steps):
    """Steps with a fixed action until done (at most ``max_steps``); returns every state seen."""
    action = jnp.asarray(action, jnp.float32)
    seen = []
    for _ in range(max_steps):
        state = compiled.step(state, action)
        seen.append(state)
        if float(state.done):
            return seen
    return seen


# ------------------------------------------------------------------------------ brax API
def test_make_returns_a_brax_env_with_the_documented_sizes(env_a):
    env = env_a.env
    assert isinstance(env, Env) and isinstance(env, envs.NavEnv)
    assert env.observation_size == 45 and env.action_size == 2
    state = env_a.reset(jax.random.key(0))
    assert state.obs.shape == (45,) and state.obs.dtype == jnp.float32
    for s in (state, env_a.step(state, jnp.zeros(2))):
        assert s.reward.dtype == jnp.float32 and s.reward.shape == ()
        assert s.done.dtype == jnp.float32 and s.done.shape == ()
        assert sorted(s.metrics) == sorted(envs.METRIC_KEYS)  # (jit returns dicts key-sorted)
        assert isinstance(s.pipeline_state, envs.SimState)
    s = env_a.step(state, jnp.array([0.3, -0.2]))
    # the reward is the sum of its reported terms
    terms = sum(float(s.metrics[k]) for k in envs.METRIC_KEYS if k.startswith("reward_"))
    assert float(s.reward) == pytest.approx(terms, abs=1e-6)


def test_registered_with_brax():
    env = brax.envs.get_environment("lt_sac_nav", scenario="b", episode_pairs=8)
    assert isinstance(env, envs.NavEnv) and env.config.scenario == "b"


def test_resets_differ_across_keys_and_repeat_for_a_key(env_a):
    a = env_a.reset(jax.random.key(1))
    b = env_a.reset(jax.random.key(2))
    a2 = env_a.reset(jax.random.key(1))
    np.testing.assert_array_equal(np.asarray(a.pipeline_state.pose), np.asarray(a2.pipeline_state.pose))
    assert not np.array_equal(np.asarray(a.pipeline_state.goal), np.asarray(b.pipeline_state.goal))


# ------------------------------------------------------------------------------ episode ends
def test_driving_into_a_wall_is_a_static_collision_then_a_new_episode(env_a):
    # facing the +x wall from x = 2.5 at full speed (0.044 m per step): the disc (r 0.105)
    # touches the wall face x = 3 once x > 2.895, i.e. at step 9 (x = 2.896)
    start = env_a.reset(jax.random.key(7))
    state = place(start, [2.5, 0.0, 0.0], [-2.0, 0.0])
    seen = run_until_done(env_a, state, [1.0, 0.0], 30)
    assert len(seen) == 9
    last = seen[-1]
    assert OUTCOMES[int(last.info["outcome"])] == "collision_static"
    assert float(last.info["terminated"]) == 1.0 and float(last.info["truncation"]) == 0.0
    assert float(last.reward) == pytest.approx(-4.0)
    # driving away from the goal: every earlier step is "no progress" (-0.5) with the goal
    # straight behind (heading term 0.1 (pi - pi) = 0)
    for s in seen[:-1]:
        assert float(s.done) == 0.0 and OUTCOMES[int(s.info["outcome"])] == "running"
        assert float(s.reward) == pytest.approx(-0.5, abs=1e-5)
    assert float(last.info["episode_return"]) == pytest.approx(8 * -0.5 - 4.0, abs=1e-4)
    assert int(last.info["episode_length"]) == 9
    # auto-reset: the returned state is the first of a NEW episode
    sim = last.pipeline_state
    assert int(sim.episode) == int(start.pipeline_state.episode) + 1
    assert int(sim.step) == 0 and int(sim.stuck) == 0 and float(sim.episode_return) == 0.0
    assert not np.allclose(np.asarray(sim.goal), [-2.0, 0.0])
    assert not np.allclose(np.asarray(sim.pose)[:2], np.asarray(seen[-2].pipeline_state.pose)[:2], atol=0.1)
    assert float(sim.distance) == pytest.approx(float(np.linalg.norm(sim.goal - sim.pose[:2])), abs=1e-5)
    assert float(sim.distance) >= 2.0 - 1e-5
    # ... and the returned observation is the new episode's (its scan at the new pose, and the
    # velocities of a robot at rest)
    tel = env_a.telemetry(last)
    np.testing.assert_allclose(np.asarray(last.obs[:41]), np.asarray(tel["ranges"])[env_a.env.sparse] / 3.5,
                               atol=1e-5)
    np.testing.assert_allclose(np.asarray(last.obs[-2:]), [0.0, 0.0])
    # the next step continues the new episode normally
    nxt = env_a.step(last, jnp.zeros(2))
    assert int(nxt.pipeline_state.step) == 1 and int(nxt.pipeline_state.episode) == int(sim.episode)


def test_second_auto_reset_draws_yet_another_goal(env_a):
    goals = []
    state = env_a.reset(jax.random.key(11))
    for _ in range(3):
        goals.append(np.asarray(state.pipeline_state.goal))
        state = place(state, [2.5, 0.0, 0.0], [-2.0, 0.0])
        state = run_until_done(env_a, state, [1.0, 0.0], 30)[-1]
    goals.append(np.asarray(state.pipeline_state.goal))
    assert int(state.pipeline_state.episode) == 3
    assert len({tuple(g.round(4)) for g in goals}) == 4


def test_timeout_after_500_steps(env_a):
    # standing still (v action -1) in (a) from a valid start: nothing happens until step 500
    state = env_a.reset(jax.random.key(3))
    episode = int(state.pipeline_state.episode)
    still = jnp.array([-1.0, 0.0])
    for k in range(1, 500):
        state = env_a.step(state, still)
        if float(state.done):
            pytest.fail(f"episode ended at step {k} with {OUTCOMES[int(state.info['outcome'])]}")
    assert int(state.pipeline_state.step) == 499
    state = env_a.step(state, still)
    assert float(state.done) == 1.0
    assert float(state.info["truncation"]) == 1.0 and float(state.info["terminated"]) == 0.0
    assert OUTCOMES[int(state.info["outcome"])] == "timeout"
    assert int(state.info["episode_length"]) == 500 == env_a.env.config.max_steps
    assert int(state.pipeline_state.episode) == episode + 1 and int(state.pipeline_state.step) == 0


def test_mover_collision_is_reported_as_moving(env_d_scripted):
    # (d) with scripted phases: mover 0 (r 0.15) starts at A = (-2.3, 0.5) heading +x at
    # 0.12 m/s, i.e. 0.024 m per step. A robot standing at (-1.5, 0.5) is hit when the centres are
    # closer than 0.105 + 0.15 = 0.255 m: 0.8 - 0.024 k < 0.255 first at k = 23. The nearest static
    # shape (the box spanning y in [1, 2] at x = -1.5) is 0.5 m away.
    env = env_d_scripted
    start = env.reset(jax.random.key(0))
    np.testing.assert_array_equal(np.asarray(start.pipeline_state.mover_offset), 0.0)
    state = place(start, [-1.5, 0.5, 0.0], [2.0, -2.5])
    seen = run_until_done(env, state, [-1.0, 0.0], 60)
    assert len(seen) == 23
    last = seen[-1]
    assert OUTCOMES[int(last.info["outcome"])] == "collision_moving"
    assert float(last.reward) == pytest.approx(-4.0)
    assert float(last.info["terminated"]) == 1.0


# ------------------------------------------------------------------------------ batches
def _take(tree, i):
    return jax.tree_util.tree_map(lambda x: x[i], tree)


@pytest.mark.slow
def test_one_vmapped_batch_steps_different_scenarios(pool, pool_resets):
    batch = jax.tree_util.tree_map(lambda x: x[:64], pool_resets)
    sid = np.asarray(batch.pipeline_state.scene_id)
    assert len(set(sid.tolist())) >= 4  # (b) and (f) and others share one batch
    keys = jax.random.split(jax.random.key(5), 6)
    state = batch
    for k in keys:
        actions = jax.random.uniform(k, (64, 2), minval=-1.0, maxval=1.0)
        state = pool.vstep(state, actions)
        assert state.obs.shape == (64, 45) and state.reward.shape == (64,)
        assert np.isfinite(np.asarray(state.obs)).all()
    # no cross-talk: env i stepped alone (its state tiled over the batch) gives the same result
    actions = jnp.tile(jnp.array([[0.5, 0.3]]), (64, 1))
    together = pool.vstep(batch, actions)
    assert (sid == 1).any() and (sid == 5).any()
    tile = jax.jit(lambda tree, i: jax.tree_util.tree_map(lambda x: jnp.repeat(x[i][None], 64, 0), tree))
    for i in (int(np.argmax(sid == 1)), int(np.argmax(sid == 5))):  # a (b) env and an (f) env
        alone = pool.vstep(tile(batch, i), actions)
        np.testing.assert_allclose(np.asarray(alone.obs[0]), np.asarray(together.obs[i]), atol=1e-6)
        np.testing.assert_allclose(np.asarray(alone.pipeline_state.pose[0]),
                                   np.asarray(together.pipeline_state.pose[i]), atol=1e-6)
    # the two scenes really differ in what the robot sees: (f) has no static shapes
    tel = pool.telemetry(together)
    active = np.asarray(tel["circle_active"]).sum(axis=1) + np.asarray(tel["box_active"]).sum(axis=1)
    sid_after = np.asarray(together.pipeline_state.scene_id)
    static_counts = {0: 4, 1: 8, 2: 13, 3: 2, 4: 2, 5: 0}
    np.testing.assert_array_equal(active, [static_counts[s] for s in sid_after.tolist()])


def test_envs_with_equal_slots_have_identical_state_layouts():
    slots = (6, 7, 6, 5)  # the six-scenario pool's slots (its eager set-up work is cached)
    env_b = envs.make("b", slots=slots, episode_pairs=8)
    env_f = envs.make("f", slots=slots, episode_pairs=8)
    shape_b = jax.eval_shape(env_b.reset, jax.random.key(0))
    shape_f = jax.eval_shape(env_f.reset, jax.random.key(0))
    assert jax.tree_util.tree_structure(shape_b) == jax.tree_util.tree_structure(shape_f)
    for x, y in zip(jax.tree_util.tree_leaves(shape_b), jax.tree_util.tree_leaves(shape_f)):
        assert x.shape == y.shape and x.dtype == y.dtype
    assert env_b.scenes.circles.shape == env_f.scenes.circles.shape == (1, 6, 3)


def test_brax_training_wrappers_jit_and_step(env_a):
    # brax.envs.training.wrap = VmapWrapper -> EpisodeWrapper -> AutoResetWrapper; the
    # EpisodeWrapper's lax.scan needs step() to keep the info keys that the wrappers add
    wrapped = brax.envs.training.wrap(env_a.env, episode_length=5)
    reset, step = jax.jit(wrapped.reset), jax.jit(wrapped.step)
    state = reset(jax.random.split(jax.random.PRNGKey(0), 4))
    assert state.obs.shape == (4, 45)
    for _ in range(5):
        state = step(state, jnp.zeros((4, 2)))
        assert state.obs.shape == (4, 45) and np.isfinite(np.asarray(state.obs)).all()
    np.testing.assert_array_equal(np.asarray(state.done), 1.0)  # the wrapper's 5-step episodes


# ------------------------------------------------------------------------------ telemetry
def test_telemetry_single_state(env_a):
    state = env_a.reset(jax.random.key(4))
    tel = env_a.telemetry(state)
    assert tel["ranges"].shape == (360,) and tel["angles"].shape == (360,)
    assert tel["pose"].shape == (3,) and tel["goal"].shape == (2,)
    assert tel["circles"].shape == (2, 3) and tel["boxes"].shape == (2, 6)
    np.testing.assert_allclose(np.asarray(tel["angles"]), env_a.env.angles, atol=1e-6)
    ranges = np.asarray(tel["ranges"])
    assert ranges.min() >= 0.12 and ranges.max() <= 3.5
    # the full scan agrees with the observation's sparse beams
    np.testing.assert_allclose(np.asarray(state.obs[:41]) * 3.5, ranges[env_a.env.sparse], atol=1e-5)
    assert float(tel["time"]) == 0.0 and int(tel["episode"]) == 0


def test_telemetry_batched_state(pool, pool_resets):
    batch = jax.tree_util.tree_map(lambda x: x[:64], pool_resets)  # 64: one compile, shared
    tel = pool.telemetry(batch)
    assert tel["ranges"].shape == (64, 360)
    assert tel["angles"].shape[-1] == 360 and tel["pose"].shape == (64, 3)
    assert tel["movers"].shape == (64, 6, 3)
    np.testing.assert_allclose(np.asarray(batch.obs[:, :41]) * 3.5,
                               np.asarray(tel["ranges"])[:, pool.env.sparse], atol=1e-5)
    # each element shows its own scene
    sid = np.asarray(batch.pipeline_state.scene_id)
    np.testing.assert_array_equal(np.asarray(tel["circles"]), np.asarray(pool.env.scenes.circles)[sid])


# ------------------------------------------------------------------------------ bad input
@pytest.mark.parametrize("name, options, pattern", [
    ("z", {}, "'z'"),
    ("b,zz", {}, "'zz'"),
    ("a", {"n_beams": 0}, "n_beams = 0"),
    ("a", {"n_beams": 40, "obs_beams": 50}, "obs_beams = 50"),
    ("a", {"obs_beams": 0}, "obs_beams = 0"),
    ("a", {"colour": "red"}, "colour"),
    ("a", {"dt": 0.0}, "dt = 0"),
    ("a", {"collision": "sonar"}, "'sonar'"),
])
def test_bad_input_raises_value_error_naming_the_value(name, options, pattern):
    with pytest.raises(ValueError, match=pattern):
        envs.make(name, episode_pairs=4, **options)
