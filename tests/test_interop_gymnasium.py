"""The Gymnasium faces of NavEnv (``envs.gymnasium_env``): Gymnasium's own ``check_env``, seeding,
terminated vs truncated with the terminal observation (no auto-reset leak), the vector env against
single envs, registration, the observation bounds, and the top-down picture. Needs the
``interop`` extra (gymnasium).
"""
import math
import warnings

import gymnasium as gym
import jax
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import envs
from envs import topdown
from envs.bounds import observation_bounds
from envs.gymnasium_env import ENV_ID, NavGymnasiumEnv, NavVectorEnv

STILL = np.array([-1.0, 0.0], np.float32)  # v = 0, w = 0: the robot stands where it is
FORWARD = np.array([1.0, 0.0], np.float32)  # full speed straight on
OPTIONS = dict(scenario="a", time_limit=4.0, episode_pairs=64)  # 20 steps per episode


@pytest.fixture(scope="module")
def env():
    """One env for the module (its jitted reset, step and telemetry compile once), made through
    the registry so that it has a spec (check_env remakes it for each render mode)."""
    return gym.make(ENV_ID, render_mode="rgb_array", **OPTIONS).unwrapped


@pytest.mark.slow
def test_check_env_passes_without_a_warning(env):
    with warnings.catch_warnings():
        warnings.simplefilter("error", UserWarning)  # Gymnasium's checker warns with UserWarning
        check_env(env)


def test_reset_seed_gives_the_same_episode(env):
    first, _ = env.reset(seed=7)
    after_first = env.reset()[0]
    trajectory = [env.step(FORWARD)[0] for _ in range(3)]
    again, _ = env.reset(seed=7)
    np.testing.assert_array_equal(first, again)
    np.testing.assert_array_equal(after_first, env.reset()[0])  # reset() continues the stream
    np.testing.assert_array_equal(trajectory, [env.step(FORWARD)[0] for _ in range(3)])
    assert not np.array_equal(first, env.reset(seed=8)[0])
    assert not np.array_equal(first, after_first)


def _run_until_end(env, action, seed):
    obs, _ = env.reset(seed=seed)
    for _ in range(env.nav.config.max_steps):
        obs, reward, terminated, truncated, info = env.step(action)
        if terminated or truncated:
            return obs, terminated, truncated, info
    raise AssertionError("the episode did not end")


def test_truncation_returns_the_terminal_observation(env):
    """Standing still until the 20-step limit: truncated, not terminated, and the last observation
    is the first one (same pose, scan and goal, up to float32 rounding of the pose update), not
    a new episode's."""
    first, _ = env.reset(seed=3)
    obs, terminated, truncated, info = _run_until_end(env, STILL, seed=3)
    assert truncated and not terminated
    assert info["outcome"] == envs.OUTCOMES.index("timeout") and info["episode_length"] == 20
    np.testing.assert_allclose(obs, first, atol=1e-5)


def test_termination_returns_the_terminal_observation(env):
    """Driving straight into a wall: terminated; the last observation is taken touching the wall
    (a beam shorter than the robot's reach), where a new episode would start >= 0.35 m clear;
    its distance entry is the step's distance to the goal; ``reset`` starts afresh."""
    for seed in range(20):
        obs, terminated, truncated, info = _run_until_end(env, FORWARD, seed)
        if terminated:
            break
    assert terminated and not truncated
    assert info["outcome"] == envs.OUTCOMES.index("collision_static")
    cfg, beams = env.nav.config, env.nav.config.sparse_beams
    assert obs[:beams].min() * cfg.range_max < cfg.robot_radius + 0.05
    assert obs[beams + 1] * env.nav.diagonal == pytest.approx(info["distance"], abs=1e-5)
    fresh, reset_info = env.reset()
    assert fresh[:beams].min() * cfg.range_max >= cfg.start_clearance - 1e-3
    assert reset_info["episode_length"] == 0


@pytest.mark.slow
def test_vector_env_rows_are_single_envs(env):
    """``reset(seed=s)`` gives row i the single env's ``seed = s + i`` episode; the rows step as
    the single envs do; a finished row's ``final_obs`` / ``final_info`` are the single env's
    terminal ones, and its returned row is a new episode (SAME_STEP autoreset)."""
    n, seed = 3, 11
    vec = NavVectorEnv(n, **OPTIONS)
    assert vec.metadata["autoreset_mode"] == gym.vector.AutoresetMode.SAME_STEP
    obs, infos = vec.reset(seed=seed)
    assert obs.shape == (n, env.nav.observation_size) and obs.dtype == np.float32
    assert infos["_outcome"].all()
    singles = [env.reset(seed=seed + i)[0] for i in range(n)]
    np.testing.assert_array_equal(obs, singles)
    actions = np.random.default_rng(0).uniform(-1, 1, (20, n, 2)).astype(np.float32)
    finished = np.zeros(n, bool)
    rows = [[] for _ in range(n)]
    for t in range(20):
        obs, rewards, terminated, truncated, infos = vec.step(actions[t])
        for i in np.flatnonzero(~finished):
            rows[i].append((obs[i], rewards[i], terminated[i], truncated[i], infos, t))
        finished |= terminated | truncated
    assert finished.all()  # 20 steps is the time limit
    for i in range(n):
        env.reset(seed=seed + i)
        for obs_i, reward_i, term_i, trunc_i, infos, t in rows[i]:
            single_obs, single_reward, single_term, single_trunc, single_info = env.step(
                actions[t, i])
            assert (term_i, trunc_i) == (single_term, single_trunc)
            assert reward_i == pytest.approx(single_reward, abs=1e-6)
            if term_i or trunc_i:
                assert infos["_final_obs"][i] and infos["_final_info"][i]
                np.testing.assert_array_equal(infos["final_obs"][i], single_obs)
                assert infos["final_info"]["outcome"][i] == single_info["outcome"] != 0
                assert infos["outcome"][i] == 0 and infos["episode_length"][i] == 0  # new episode
                assert not np.array_equal(obs_i, single_obs)
            else:  # vmapped and single steps may round differently
                np.testing.assert_allclose(obs_i, single_obs, atol=1e-5)


def test_registered_with_the_scenario_as_an_option():
    single = gym.make(ENV_ID, scenario="c", reward="ibrm", episode_pairs=16)
    config = single.unwrapped.nav.config
    assert config.scenario == "c" and config.reward == "ibrm"
    assert single.spec.max_episode_steps is None  # NavEnv truncates itself
    vec = gym.make_vec(ENV_ID, num_envs=4, scenario="b", episode_pairs=16)
    assert isinstance(vec.unwrapped, NavVectorEnv) and vec.num_envs == 4
    assert vec.unwrapped.nav.config.scenario == "b"
    assert gym.make("envs.gymnasium_env:" + ENV_ID, episode_pairs=16).spec.id == ENV_ID


def test_bad_input_is_refused_naming_the_value(env):
    with pytest.raises(ValueError, match="warp"):
        gym.make(ENV_ID, warp=1)
    with pytest.raises(ValueError, match="'human'"):
        NavGymnasiumEnv(render_mode="human")
    with pytest.raises(ValueError, match=r"\(3,\)"):
        env.reset(seed=0)
        env.step(np.zeros(3))
    with pytest.raises(ValueError, match="goal"):
        env.reset(options={"goal": (1.0, 1.0)})
    with pytest.raises(ValueError, match="num_envs"):
        NavVectorEnv(0)
    with pytest.raises(gym.error.ResetNeeded):
        NavGymnasiumEnv(**OPTIONS).step(FORWARD)


@pytest.mark.slow
def test_observations_stay_in_the_declared_bounds():
    """Random actions in every paper scene (statics and movers), BIOM statistics over a two-scan
    history with range noise (the raw observation's rollout is in test_interop_gymnax)."""
    nav = envs.make("a,b,c,d,e,f", observation="biom", history=2, lidar_noise=0.01,
                    episode_pairs=64)
    low, high = observation_bounds(nav)
    n, steps = 32, 400
    actions = jax.random.uniform(jax.random.PRNGKey(0), (steps, n, 2), minval=-1.0, maxval=1.0)

    def run(key):
        state = jax.vmap(nav.reset)(jax.random.split(key, n))
        return state.obs, jax.lax.scan(lambda s, a: (jax.vmap(nav.step)(s, a),) * 2, state,
                                       actions)[1].obs

    first, obs = jax.device_get(jax.jit(run)(jax.random.PRNGKey(1)))
    assert ((first >= low) & (first <= high)).all() and ((obs >= low) & (obs <= high)).all()
    assert obs[..., -1].min() < -0.9 and obs[..., -1].max() > 0.9  # w reaches both ends
    assert math.isinf(observation_bounds(envs.make("a", motor_noise=0.05))[1][-1])


def test_render_is_the_picture_of_the_state(env):
    obs, _ = env.reset(seed=5)
    image = env.render()
    view = jax.device_get(env._telemetry(env._state))
    np.testing.assert_array_equal(image, topdown.top_down_image(view, 3.0, 0.2, 0.105, 256))
    assert image.shape == (256, 256, 3) and image.dtype == np.uint8
    for xy, colour in ((view["pose"][:2], "robot"), (view["goal"], "goal"),
                       ((1.2, 1.2), "static"), ((-1.2, 1.2), "static")):
        row, col = topdown.pixel_of(np.asarray(xy), 3.0, 256)
        assert tuple(image[row, col]) == topdown.COLOURS[colour], colour
    assert NavGymnasiumEnv(**OPTIONS).render() is None  # no render_mode


def _view(**scene):
    """A hand-made telemetry view: the robot at the origin facing +x, beams at 0 and 90 degrees."""
    base = dict(pose=np.array([0.0, 0.0, 0.0]), goal=np.array([-2.0, -2.0]),
                ranges=np.array([2.0, 1.0]), angles=np.array([0.0, math.pi / 2]),
                circles=np.zeros((1, 3)), circle_active=np.zeros(1, bool),
                boxes=np.array([[0.0, 0.0, 0.0, 0.0, 1.0, 0.0]]), box_active=np.zeros(1, bool),
                movers=np.zeros((1, 3)), mover_active=np.zeros(1, bool), scene_id=0)
    return {**base, **scene}


def _colour_at(image, xy, half=3.0):
    row, col = topdown.pixel_of(np.asarray(xy, float), half, image.shape[0])
    return tuple(image[row, col])


def test_top_down_image_draws_every_layer_to_scale():
    c = topdown.COLOURS
    view = _view(circles=np.array([[2.0, -2.0, 0.3]]), circle_active=np.array([True]),
                 boxes=np.array([[-2.0, 2.0, 0.5, 0.1, 0.0, 1.0]]), box_active=np.array([True]),
                 movers=np.array([[2.0, 2.0, 0.25]]), mover_active=np.array([True]))
    image = topdown.top_down_image(view, 3.0, 0.2, 0.105, size=401)  # odd: no pixel edge at 0
    assert _colour_at(image, (0.0, 0.0)) == c["robot"]
    assert _colour_at(image, (0.2, 0.0)) == c["robot"]  # the heading line, along +x
    assert _colour_at(image, (-0.2, 0.0)) == c["floor"]
    assert _colour_at(image, (-2.0, -2.0)) == _colour_at(image, (-2.0, -1.85)) == c["goal"]
    assert _colour_at(image, (-2.0, -1.75)) == c["floor"]  # goal radius 0.2
    assert _colour_at(image, (1.0, 0.0)) == _colour_at(image, (0.0, 0.5)) == c["ray"]
    assert _colour_at(image, (2.0, 0.0)) == _colour_at(image, (0.0, 1.0)) == c["hit"]
    assert _colour_at(image, (2.5, 0.0)) == _colour_at(image, (0.0, 1.5)) == c["floor"]
    assert _colour_at(image, (2.0, -2.25)) == c["static"]  # the circle: r = 0.3 at (2, -2)
    assert _colour_at(image, (2.0, -2.4)) == c["floor"]
    assert _colour_at(image, (-2.0, 2.4)) == c["static"]  # the box, 1.0 x 0.2 m turned 90 degrees
    assert _colour_at(image, (-2.4, 2.0)) == c["floor"]
    assert _colour_at(image, (2.0, 2.2)) == c["mover"]  # the mover: r = 0.25 at (2, 2)
    assert _colour_at(image, (2.0, 2.3)) == c["floor"]
    assert _colour_at(image, (3.05, 0.0)) == _colour_at(image, (0.0, -3.05)) == c["wall"]
    assert _colour_at(image, (2.95, 0.0)) == c["floor"]
    idle = topdown.top_down_image(_view(), 3.0, 0.2, 0.105, size=401)  # inactive slots: not drawn
    for xy in ((2.0, -2.0), (-2.0, 2.4), (2.0, 2.2)):
        assert _colour_at(idle, xy) == c["floor"]
