"""Gymnasium faces of ``NavEnv`` for PyTorch users (Stable-Baselines3, CleanRL): ``NavGymnasiumEnv``
(one ``gymnasium.Env``) and ``NavVectorEnv`` (a ``gymnasium.vector.VectorEnv`` whose N envs step in
one jitted call, NumPy out), registered as ``lt_sac/Nav-v0`` when this module is imported.

    import gymnasium as gym
    env = gym.make("envs.gymnasium_env:lt_sac/Nav-v0", scenario="c", render_mode="rgb_array")
    obs, info = env.reset(seed=0)
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    frame = env.render()                                     # (256, 256, 3) uint8, top-down
    vec = gym.make_vec("envs.gymnasium_env:lt_sac/Nav-v0", num_envs=64, scenario="f")

(``gym.make("lt_sac/Nav-v0", ...)`` works once ``envs.gymnasium_env`` is imported; the
``module:id`` form imports it.) ``scenario`` picks the arena ('a'-'f', 'random', 'b,c', ...);
other keyword arguments besides ``render_mode``, ``image_size`` (pixels) and ``num_envs`` are
``EnvConfig`` options.

- Observations are float32 (obs_size,) in the box of ``envs.bounds.observation_bounds``
  (within [-1, 1] per entry but for float32 rounding); actions float32 (2,) in [-1, 1]; rewards
  float; ``terminated`` (goal, collision, stagnation) and ``truncated`` (NavEnv's own time limit,
  ``time_limit / dt`` steps, 500 by default; no TimeLimit wrapper is registered) are kept apart.
- ``info``: the ``outcome`` code (``envs.OUTCOMES``; 0 while the episode runs), ``episode_return``,
  ``episode_length`` and the step metrics (``envs.METRIC_KEYS``: reward terms, distance, ...).
- The single env never resets by itself: its last step returns the terminal observation and the
  next episode starts at ``reset()`` (stepping past the end continues from the terminal state,
  which Gymnasium leaves undefined).
- The vector env resets a finished env in the same step (``AutoresetMode.SAME_STEP``, as NavEnv
  does): the returned row is the new episode's first observation, and ``info["final_obs"]`` (an
  object array, None where not done) and ``info["final_info"]`` hold the finished episode's, with
  the ``_key`` masks of Gymnasium's vector info. The terminal observation costs a second LiDAR
  cast per env and step (NavEnv's own auto-reset casts once, at the selected pose).
- Seeding: ``reset(seed=s)`` seeds ``np_random`` and draws NavEnv's JAX key from it, so a seed gives
  the same episode every time, and ``reset()`` continues the stream. The vector env's
  ``reset(seed=s)`` gives env i the episode that the single env gives for ``seed=s + i`` (a list
  of seeds: one per env), as ``SyncVectorEnv`` does.
"""
from __future__ import annotations

import functools
from typing import Any, Optional, Sequence

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space

from envs.bounds import observation_bounds
from envs.brax_api import State
from envs.nav_env import NavEnv, make as make_nav
from envs.topdown import top_down_image

ENV_ID = "lt_sac/Nav-v0"
RENDER_MODES = ("rgb_array",)


def _spaces(nav: NavEnv) -> tuple[gymnasium.spaces.Box, gymnasium.spaces.Box]:
    """(observation space, action space) of one env."""
    return (gymnasium.spaces.Box(*observation_bounds(nav), dtype=np.float32),
            gymnasium.spaces.Box(-1.0, 1.0, (nav.action_size,), np.float32))


def _check_render_mode(render_mode: Optional[str]) -> None:
    if render_mode is not None and render_mode not in RENDER_MODES:
        raise ValueError(f"render_mode {render_mode!r} is not supported; allowed: None, "
                         f"{', '.join(RENDER_MODES)}")


def _check_no_options(options: Optional[dict]) -> None:
    if options:
        raise ValueError(f"reset options {sorted(options)} are not supported: NavEnv takes its "
                         "options when made, e.g. gymnasium.make(..., scenario='c', reward='ibrm')")


def _jax_key(rng: np.random.Generator) -> jax.Array:
    """NavEnv's JAX key, drawn from a NumPy generator (an env's ``np_random``)."""
    return jax.random.PRNGKey(int(rng.integers(2 ** 31)))


def _info(state: State) -> dict:
    """The Gymnasium info of ``state``: outcome, episode return and length, step metrics (arrays
    keep a leading env axis when ``state`` is batched)."""
    info = {k: v for k, v in state.info.items() if k not in ("terminated", "truncation")}
    return {**info, **state.metrics}


def _flags(state: State) -> tuple[jax.Array, jax.Array]:
    """(terminated, truncated) as bools."""
    return state.info["terminated"] > 0, state.info["truncation"] > 0


def _render(nav: NavEnv, view: dict, size: int) -> np.ndarray:
    """The top-down image of one env's telemetry ``view`` (NumPy)."""
    half = float(np.asarray(nav.scenes.half)[int(view["scene_id"])])
    cfg = nav.config
    return top_down_image(view, half, cfg.goal_radius, cfg.robot_radius, size)


class NavGymnasiumEnv(gymnasium.Env):
    """One ``NavEnv`` as a ``gymnasium.Env`` (see the module docstring)."""

    metadata = {"render_modes": list(RENDER_MODES), "render_fps": 5}  # 1 / dt; set per env

    def __init__(self, scenario: str = "a", render_mode: Optional[str] = None,
                 image_size: int = 256, **options: Any):
        _check_render_mode(render_mode)
        self.nav = nav = make_nav(scenario, **options)
        self.render_mode, self.image_size = render_mode, image_size
        self.metadata = {**self.metadata, "render_fps": 1.0 / nav.config.dt}
        self.observation_space, self.action_space = _spaces(nav)
        self._reset = jax.jit(lambda key: self._host_view(nav.reset(key)))
        self._step = jax.jit(lambda s, a: self._host_view(nav.step(s, a, auto_reset=False)))
        self._telemetry = jax.jit(nav.telemetry)
        self._state: Optional[State] = None

    @staticmethod
    def _host_view(state: State) -> tuple[State, tuple]:
        """``state``, and what Gymnasium returns of it: obs, reward, terminated, truncated, info."""
        return state, (state.obs, state.reward, *_flags(state), _info(state))

    def reset(self, *, seed: Optional[int] = None,
              options: Optional[dict] = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        _check_no_options(options)
        self._state, (obs, _, _, _, info) = self._reset(_jax_key(self.np_random))
        obs, info = jax.device_get((obs, info))
        return obs, {k: v.item() for k, v in info.items()}

    def step(self, action) -> tuple[np.ndarray, float, bool, bool, dict]:
        if self._state is None:
            raise gymnasium.error.ResetNeeded("call reset() before step()")
        action = np.asarray(action, np.float32)
        if action.shape != self.action_space.shape:
            raise ValueError(f"action shape {action.shape} is not the action space's "
                             f"{self.action_space.shape}")
        self._state, out = self._step(self._state, action)
        obs, reward, terminated, truncated, info = jax.device_get(out)
        return (obs, float(reward), bool(terminated), bool(truncated),
                {k: v.item() for k, v in info.items()})

    def render(self) -> Optional[np.ndarray]:
        """(image_size, image_size, 3) uint8 top-down view with ``render_mode="rgb_array"``."""
        if self.render_mode is None:
            return None
        if self._state is None:
            raise gymnasium.error.ResetNeeded("call reset() before render()")
        return _render(self.nav, jax.device_get(self._telemetry(self._state)), self.image_size)


def _where_rows(done: jax.Array, a, b):
    """Per env (leading axis), ``a`` where ``done`` else ``b``, over matching pytrees."""
    return jax.tree_util.tree_map(
        lambda x, y: jnp.where(done.reshape(done.shape + (1,) * (x.ndim - 1)), x, y), a, b)


def _vector_step(nav: NavEnv, state: State, action: jax.Array) -> tuple[State, State]:
    """(state to continue from, the step's own state): N envs step without resetting, and the
    finished ones restart from a reset drawn with their next key (SAME_STEP autoreset)."""
    stepped = jax.vmap(functools.partial(nav.step, auto_reset=False))(state, action)
    fresh = jax.vmap(nav.reset)(stepped.pipeline_state.key)
    return _where_rows(stepped.done > 0, fresh, stepped), stepped


class NavVectorEnv(gymnasium.vector.VectorEnv):
    """``num_envs`` NavEnvs stepped in one jitted, vmapped call (see the module docstring)."""

    metadata = {"render_modes": list(RENDER_MODES), "render_fps": 5,  # 1 / dt; set per env
                "autoreset_mode": AutoresetMode.SAME_STEP}

    def __init__(self, num_envs: int, scenario: str = "a", render_mode: Optional[str] = None,
                 image_size: int = 256, **options: Any):
        if not (isinstance(num_envs, (int, np.integer)) and num_envs >= 1):
            raise ValueError(f"num_envs = {num_envs!r} must be an integer >= 1")
        _check_render_mode(render_mode)
        self.nav = nav = make_nav(scenario, **options)
        self.num_envs, self.render_mode, self.image_size = int(num_envs), render_mode, image_size
        self.metadata = {**self.metadata, "render_fps": 1.0 / nav.config.dt}
        self.single_observation_space, self.single_action_space = _spaces(nav)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._reset = jax.jit(jax.vmap(nav.reset))
        self._step = jax.jit(functools.partial(_vector_step, nav))
        self._telemetry = jax.jit(nav.telemetry)
        self._state: Optional[State] = None

    def reset(self, *, seed: Optional[int | Sequence[int]] = None,
              options: Optional[dict] = None) -> tuple[np.ndarray, dict]:
        _check_no_options(options)
        if seed is None:
            keys = jax.random.split(_jax_key(self.np_random), self.num_envs)
        else:
            if isinstance(seed, (int, np.integer)):
                super().reset(seed=int(seed))
                seed = [int(seed) + i for i in range(self.num_envs)]
            if len(seed) != self.num_envs:
                raise ValueError(f"reset got {len(seed)} seeds for {self.num_envs} envs; give one "
                                 "seed, or one per env")
            keys = jnp.stack([_jax_key(seeding.np_random(int(s))[0]) for s in seed])
        self._state = self._reset(keys)
        obs, info = jax.device_get((self._state.obs, _info(self._state)))
        return obs, self._with_masks(info, np.ones(self.num_envs, bool))

    def step(self, actions) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict]:
        if self._state is None:
            raise gymnasium.error.ResetNeeded("call reset() before step()")
        actions = np.asarray(actions, np.float32)
        if actions.shape != self.action_space.shape:
            raise ValueError(f"actions shape {actions.shape} is not the action space's "
                             f"{self.action_space.shape}")
        self._state, stepped = self._step(self._state, actions)
        obs, info, reward, (terminated, truncated), final_obs, final_info = jax.device_get(
            (self._state.obs, _info(self._state), stepped.reward, _flags(stepped), stepped.obs,
             _info(stepped)))
        infos = self._with_masks(info, np.ones(self.num_envs, bool))
        done = terminated | truncated
        if done.any():
            rows = np.full(self.num_envs, None, dtype=object)
            for i in np.flatnonzero(done):
                rows[i] = final_obs[i]
            infos.update(final_obs=rows, _final_obs=done,
                         final_info=self._with_masks(final_info, done), _final_info=done)
        return obs, reward.astype(np.float64), terminated, truncated, infos

    @staticmethod
    def _with_masks(info: dict, mask: np.ndarray) -> dict:
        """Gymnasium's vector info: beside every key, a boolean ``_key`` mask of the envs that
        have it."""
        return {**info, **{f"_{k}": mask for k in info}}

    def render(self) -> Optional[tuple[np.ndarray, ...]]:
        """One top-down image per env (a tuple, as ``SyncVectorEnv`` renders)."""
        if self.render_mode is None:
            return None
        if self._state is None:
            raise gymnasium.error.ResetNeeded("call reset() before render()")
        views = jax.device_get(self._telemetry(self._state))
        return tuple(_render(self.nav, {k: v[i] for k, v in views.items()}, self.image_size)
                     for i in range(self.num_envs))


gymnasium.register(id=ENV_ID, entry_point="envs.gymnasium_env:NavGymnasiumEnv",
                   vector_entry_point="envs.gymnasium_env:NavVectorEnv", kwargs={"scenario": "a"})
