"""Rewards: every branch of envs.reward.reward_terms on crafted transitions, the IBRM
invalid-step test and counter, the stagnation rule through the env, and input errors."""
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from envs import OUTCOMES
from envs.reward import TERMS, RewardParams, invalid_step, reward_terms, stagnation_counter, \
    term_names
from envs.scene import mover_clearance, mover_positions

PLAIN = RewardParams()
F, T = False, True


def terms(params=PLAIN, d_prev=2.0, d_now=2.0, heading=0.0, reached=F, collided=F, stuck=F):
    out = reward_terms(params, jnp.float32(d_prev), jnp.float32(d_now), jnp.float32(heading),
                       jnp.bool_(reached), jnp.bool_(collided), jnp.bool_(stuck))
    assert all(v.dtype == jnp.float32 for v in out.values())
    return {k: float(v) for k, v in out.items()}


def total(t):
    return sum(t.values())


# ------------------------------------------------------------------------------ plain (Eq. 13-16)
def test_goal_branch():
    t = terms(d_prev=0.25, d_now=0.15, heading=0.3, reached=T)
    assert t == {"progress": 0.0, "heading": 0.0, "goal": 8.0, "collision": 0.0, "stagnation": 0.0}


def test_collision_branch_beats_goal_and_stagnation():
    t = terms(d_prev=0.25, d_now=0.15, reached=T, collided=T, stuck=T)
    assert total(t) == -4.0 and t["collision"] == -4.0


def test_progress_branch():
    # moved 4 cm closer with the goal 0.5 rad off: 0.04 + 0.1 (pi - 0.5)
    t = terms(d_prev=2.0, d_now=1.96, heading=0.5)
    assert t["progress"] == pytest.approx(0.04, abs=1e-6)
    assert t["heading"] == pytest.approx(0.1 * (math.pi - 0.5), abs=1e-6)
    assert total(t) == pytest.approx(0.04 + 0.1 * (math.pi - 0.5), abs=1e-6)


@pytest.mark.parametrize("d_now", [2.0, 2.03])  # no change, or further away
def test_no_progress_branch(d_now):
    t = terms(d_prev=2.0, d_now=d_now, heading=-math.pi / 2)
    assert t["progress"] == -0.5
    assert t["heading"] == pytest.approx(0.1 * math.pi / 2, abs=1e-6)


def test_heading_term_is_symmetric_and_zero_when_facing_away():
    assert terms(heading=1.2)["heading"] == pytest.approx(terms(heading=-1.2)["heading"], abs=1e-7)
    assert terms(heading=0.0)["heading"] == pytest.approx(0.1 * math.pi, abs=1e-6)
    assert terms(heading=-math.pi)["heading"] == pytest.approx(0.0, abs=1e-6)


@pytest.mark.parametrize("h", [0.0, 0.7, -2.0, -math.pi])
def test_heading_offset_pi_makes_the_term_minus_tenth_abs_heading(h):
    t = terms(RewardParams(heading_offset=math.pi), heading=h, d_prev=2.0, d_now=1.99)
    assert t["heading"] == pytest.approx(-0.1 * abs(h), abs=1e-6)
    assert t["heading"] <= 0.0


def test_weights_come_from_params():
    p = RewardParams(goal=10.0, collision=-7.0, heading_weight=0.2, no_progress=-1.0)
    assert terms(p, reached=T)["goal"] == 10.0
    assert terms(p, collided=T)["collision"] == -7.0
    t = terms(p, d_prev=1.0, d_now=1.5, heading=1.0)
    assert t["progress"] == -1.0 and t["heading"] == pytest.approx(0.2 * (math.pi - 1.0), abs=1e-6)


def test_stagnation_branch():
    t = terms(d_prev=2.0, d_now=2.0, heading=0.4, stuck=T)
    assert t == {"progress": 0.0, "heading": 0.0, "goal": 0.0, "collision": 0.0, "stagnation": -2.0}
    # reaching the goal on the stuck step is a success, not a stagnation
    assert total(terms(stuck=T, reached=T)) == 8.0


def test_potential_mode_adds_terms():
    p = RewardParams(mode="potential")
    # moving away is not clipped: progress = d_prev - d_now, heading always -0.1 |h|
    t = terms(p, d_prev=2.0, d_now=2.03, heading=-1.5)
    assert t["progress"] == pytest.approx(-0.03, abs=1e-6)
    assert t["heading"] == pytest.approx(-0.15, abs=1e-6)
    # arriving adds the goal on top of the step's progress and heading terms
    t = terms(p, d_prev=0.3, d_now=0.18, heading=0.2, reached=T)
    assert t["goal"] == 8.0
    assert total(t) == pytest.approx(8.0 + 0.12 - 0.02, abs=1e-6)
    # a collision adds -4 to them
    t = terms(p, d_prev=1.0, d_now=0.96, heading=0.0, collided=T)
    assert total(t) == pytest.approx(-4.0 + 0.04, abs=1e-6)


def test_reward_terms_vectorise():
    out = reward_terms(PLAIN, jnp.array([2.0, 2.0, 0.3, 1.0]), jnp.array([1.9, 2.1, 0.1, 0.9]),
                       jnp.zeros(4), jnp.array([F, F, T, F]), jnp.array([F, F, F, T]), jnp.zeros(4, bool))
    r = np.asarray(sum(out.values()))
    np.testing.assert_allclose(r, [0.1 + 0.1 * math.pi, -0.5 + 0.1 * math.pi, 8.0, -4.0], atol=1e-5)


# ------------------------------------------------------------------------------ IBRM (Eq. 17-18)
@pytest.mark.parametrize("displacement, vel, unit, invalid", [
    (0.0, (0.0, 0.0), "step", T),
    (0.004, (0.02, 0.05), "step", T),  # |v| + |w| = 0.07 < 0.1
    (0.044, (0.22, 0.0), "step", F),  # full speed is a valid step
    (0.0, (0.0, 0.5), "step", F),  # turning on the spot is valid
    (0.0, (0.06, -0.06), "step", F),  # |v| + |w| = 0.12: absolute values add
    (0.03, (0.05, 0.0), "step", T),  # 0.03 m < eps_p = 0.1 m per step
    (0.03, (0.05, 0.0), "second", F),  # 0.03 m > eps_p dt = 0.02 m
    (0.01, (0.05, 0.0), "second", T),
])
def test_invalid_step(displacement, vel, unit, invalid):
    p = RewardParams(mode="ibrm", eps_p_unit=unit)
    assert bool(invalid_step(jnp.float32(displacement), jnp.array(vel), p, 0.2)) is invalid


def test_stagnation_counter_counts_consecutive_invalid_steps():
    counter = jnp.int32(0)
    seen = []
    for inv in [T, T, F, T, T, T, F, F, T]:
        counter = stagnation_counter(counter, jnp.bool_(inv))
        seen.append(int(counter))
    assert seen == [1, 2, 0, 1, 2, 3, 0, 0, 1]


# ------------------------------------------------------------------------------ through the env
STILL = jnp.array([-1.0, 0.0])  # v = 0, w = 0


def test_stagnation_fires_exactly_at_n(env_a, env_a_ibrm):
    env = env_a_ibrm
    state = env_a.reset(jax.random.key(21))  # same scene and state layout: saves a compile
    episode = int(state.pipeline_state.episode)
    for k in (1, 2, 3):
        state = env.step(state, STILL)
        assert float(state.done) == 0.0, k
        assert float(state.metrics["stagnation_count"]) == k
        # a standing step is an ordinary no-progress step until the N-th
        h = float(state.obs[-4]) * math.pi
        assert float(state.reward) == pytest.approx(-0.5 + 0.1 * (math.pi - abs(h)), abs=1e-5)
    state = env.step(state, STILL)
    assert float(state.done) == 1.0
    assert OUTCOMES[int(state.info["outcome"])] == "stagnation"
    assert float(state.reward) == pytest.approx(-2.0)
    assert float(state.info["terminated"]) == 1.0 and float(state.info["truncation"]) == 0.0
    assert int(state.info["episode_length"]) == 4
    assert float(state.metrics["stagnation_count"]) == 4
    # the next episode starts with a clear counter
    assert int(state.pipeline_state.stuck) == 0
    assert int(state.pipeline_state.episode) == episode + 1


def test_stagnation_counter_resets_on_movement(env_a, env_a_ibrm):
    env = env_a_ibrm
    state = env_a.reset(jax.random.key(22))
    counts = []
    creep = jnp.array([-1.0 + 2 * 0.02 / 0.22, 0.05 / 2.84])  # v = 0.02, w = 0.05: still invalid
    for action in [STILL, STILL, jnp.array([1.0, 0.0]), STILL, creep, STILL,
                   jnp.array([-1.0, 0.5]), STILL]:
        state = env.step(state, action)
        assert float(state.done) == 0.0
        counts.append(int(state.metrics["stagnation_count"]))
    # driving (v = 0.22) and turning on the spot (w = 1.42) reset it; creeping does not
    assert counts == [1, 2, 0, 1, 2, 3, 0, 1]


def test_plain_reward_never_ends_for_stagnation(env_a):
    assert not env_a.env.config.uses_stagnation
    state = env_a.reset(jax.random.key(23))
    for _ in range(12):
        state = env_a.step(state, STILL)
        assert float(state.done) == 0.0
        assert float(state.metrics["stagnation_count"]) == 0.0
        assert float(state.metrics["reward_stagnation"]) == 0.0
    assert int(state.pipeline_state.step) == 12


def test_ibrm_is_plain_plus_stagnation_on_a_moving_step(env_a, env_a_ibrm):
    # on a step that moves, IBRM's reward is the plain one (the robot is placed explicitly: the
    # two envs' pair tables differ)
    def placed():
        s = env_a.reset(jax.random.key(0))
        sim = s.pipeline_state._replace(pose=jnp.array([0.0, -2.0, 0.3]), goal=jnp.array([0.0, 2.0]),
                                        distance=jnp.float32(4.0))
        return s.replace(pipeline_state=sim)

    a = env_a.step(placed(), jnp.array([0.8, 0.2]))
    b = env_a_ibrm.step(placed(), jnp.array([0.8, 0.2]))
    assert float(a.reward) == pytest.approx(float(b.reward), abs=1e-6)
    np.testing.assert_allclose(np.asarray(a.pipeline_state.pose), np.asarray(b.pipeline_state.pose))


# ------------------------------------------------------------------------------ bad input
@pytest.mark.parametrize("options, pattern", [
    ({"reward": "sparse"}, "'sparse'"),
    ({"stagnation_steps": 0}, "stagnation_steps = 0"),
    ({"reward": "ibrm", "stagnation_steps": -3}, "stagnation_steps = -3"),
    ({"eps_p_unit": "minute"}, "'minute'"),
])
def test_bad_reward_options_raise_value_error(options, pattern):
    with pytest.raises(ValueError, match=pattern):
        envs.make("a", episode_pairs=4, **options)


# ------------------------------------------------------------------------------ proximity
@pytest.mark.parametrize("mode", ["plain", "potential"])
def test_proximity_term_rises_linearly_from_the_margin_to_contact(mode):
    p = RewardParams(mode=mode, proximity=-0.4, proximity_margin=0.3)
    clearances = jnp.array([0.0, 0.15, 0.3, 1.0, -0.01])
    out = reward_terms(p, jnp.float32(2.0), jnp.float32(1.99), jnp.float32(0.5), jnp.bool_(F),
                       jnp.bool_(F), jnp.bool_(F), clearances)
    np.testing.assert_allclose(out["proximity"], [-0.4, -0.2, 0.0, 0.0, -0.4], atol=1e-6)
    without = terms(RewardParams(mode=mode), d_prev=2.0, d_now=1.99, heading=0.5)
    assert "proximity" not in without  # off: no term, no metric
    assert {k: float(v) for k, v in out.items() if k != "proximity"} == pytest.approx(without)


@pytest.mark.slow
def test_proximity_in_the_env_reads_the_reported_clearance():
    env = envs.make("f", reward="potential", proximity_reward=-0.5, proximity_margin=0.4,
                    episode_pairs=8)
    assert "reward_proximity" in env.metric_keys and "reward_proximity" not in envs.METRIC_KEYS
    step = jax.jit(jax.vmap(env.step))
    state = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.key(3), 256))
    near = []
    for t in range(40):
        state = step(state, jnp.tile(jnp.array([0.5, 0.3]), (256, 1)))
        m = state.metrics
        expected = -0.5 * np.clip(1 - np.asarray(m["clearance"]) / 0.4, 0, 1)
        np.testing.assert_allclose(m["reward_proximity"], expected, atol=1e-6)
        parts = sum(np.asarray(m[k]) for k in env.metric_keys if k.startswith("reward_"))
        np.testing.assert_allclose(state.reward, parts, atol=1e-5)
        near.append(np.asarray(m["reward_proximity"]) < 0)
    assert np.mean(near) > 0.01  # the term did fire


def test_mover_proximity_reads_the_mover_clearance_alone_with_its_own_margin():
    p = RewardParams(mode="potential", proximity=-0.2, proximity_margin=0.3, mover_proximity=-0.6,
                     mover_proximity_margin=0.5)
    movers = jnp.array([0.0, 0.25, 0.5, 2.0, 0.1])
    walls = jnp.array([0.1, 0.1, 0.1, 0.1, 0.6])
    out = reward_terms(p, jnp.float32(2.0), jnp.float32(1.99), jnp.float32(0.5), jnp.bool_(F),
                       jnp.bool_(F), jnp.bool_(F), jnp.minimum(walls, movers), movers)
    np.testing.assert_allclose(out["mover_proximity"], [-0.6, -0.3, 0.0, 0.0, -0.48], atol=1e-6)
    np.testing.assert_allclose(out["proximity"], -0.2 * np.clip(1 - np.minimum(walls, movers) / 0.3,
                                                                0, 1), atol=1e-6)
    assert term_names(p) == TERMS + ("proximity", "mover_proximity")
    assert term_names(p._replace(proximity=0.0)) == TERMS + ("mover_proximity",)
    assert "mover_proximity" not in terms(RewardParams(mode="potential"), d_prev=2.0, d_now=1.99,
                                          heading=0.5)


@pytest.mark.slow
def test_mover_proximity_in_the_env_fires_near_movers_only():
    """On (f) the term is the margin's penalty on each robot's clearance to its nearest mover
    (recomputed from the scene, steps that did not end an episode); on (a), which has no movers,
    it never fires."""
    f = envs.make("f", reward="potential", mover_proximity_reward=-0.5, mover_proximity_margin=0.6,
                  episode_pairs=8)
    assert "reward_mover_proximity" in f.metric_keys and "reward_proximity" not in f.metric_keys

    def mover_gap(state):
        sim = state.pipeline_state
        centres = mover_positions(f.scene(sim).movers, sim.mover_offset, sim.step * f.config.dt)
        return mover_clearance(f.scene(sim).movers, centres, sim.pose[0], sim.pose[1]) \
            - f.config.robot_radius

    step, gap = jax.jit(jax.vmap(f.step)), jax.jit(jax.vmap(mover_gap))
    state = jax.jit(jax.vmap(f.reset))(jax.random.split(jax.random.key(5), 256))
    fired = []
    for t in range(40):
        state = step(state, jnp.tile(jnp.array([0.5, 0.3]), (256, 1)))
        m, going = state.metrics, np.asarray(state.done) == 0
        expected = -0.5 * np.clip(1 - np.asarray(gap(state)) / 0.6, 0, 1)
        np.testing.assert_allclose(np.asarray(m["reward_mover_proximity"])[going],
                                   expected[going], atol=1e-5)
        parts = sum(np.asarray(m[k]) for k in f.metric_keys if k.startswith("reward_"))
        np.testing.assert_allclose(state.reward, parts, atol=1e-5)
        fired.append(expected[going] < 0)
    assert np.mean(np.concatenate(fired)) > 0.01
    a = envs.make("a", reward="potential", mover_proximity_reward=-0.5, episode_pairs=8)
    state, step = jax.jit(jax.vmap(a.reset))(jax.random.split(jax.random.key(5), 64)), \
        jax.jit(jax.vmap(a.step))
    for t in range(20):
        state = step(state, jnp.tile(jnp.array([0.5, 0.3]), (64, 1)))
        assert np.all(np.asarray(state.metrics["reward_mover_proximity"]) == 0)


@pytest.mark.parametrize("options, needle", [
    (dict(proximity_reward=0.1), "proximity_reward = 0.1 must be <= 0"),
    (dict(proximity_margin=0.0), "proximity_margin = 0.0 must be > 0"),
    (dict(mover_proximity_reward=0.2), "mover_proximity_reward = 0.2 must be <= 0"),
    (dict(mover_proximity_margin=-1.0), "mover_proximity_margin = -1.0 must be > 0"),
])
def test_bad_proximity_options_are_named(options, needle):
    with pytest.raises(ValueError, match=needle):
        envs.make("a", **options)
