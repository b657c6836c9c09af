"""``NavGymnaxEnv``: the gymnax-style face of ``NavEnv`` for purejaxrl, rejax and Stoix.

    from envs import gymnax_env
    env, params = gymnax_env.make("a", heading_offset=math.pi)
    obs, state = env.reset(key, params)                                # obs (obs_size,) float32
    obs, state, reward, done, info = env.step(key, state, action, params)

This is the classic gymnax contract (gymnax <= 0.0.9, and what rejax 0.1.3, purejaxrl and Stoix
call): a 5-tuple from ``step``, ``done`` a bool, the episode auto-reset inside ``step``. gymnax 1.x
changed its own ``Environment.step`` to a 6-tuple ``(obs, state, reward, terminated, truncated,
info)``; this class is not a subclass of it and keeps the 5-tuple its clients unpack.

- ``state`` is NavEnv's brax ``State``; every random draw comes from the key NavEnv keeps in it,
  seeded by ``reset``'s key, so ``step``'s ``key`` is not used (the same state and action always
  give the same step).
- After ``done`` the returned ``obs`` and ``state`` already belong to the next episode (NavEnv's
  auto-reset: a new goal, start and mover phases). ``info`` carries NavEnv's ``terminated`` and
  ``truncation`` (timeout) flags, the finished episode's ``outcome`` (``envs.OUTCOMES`` code),
  ``episode_return`` and ``episode_length``, and gymnax's ``discount`` (0 on termination, 1
  otherwise): a learner that bootstraps must not cut it on a timeout.
- ``EnvParams`` holds only ``max_steps_in_episode``, read from the env's ``time_limit / dt``:
  every NavEnv option (reward weights included) is fixed when the env is made, because
  ``NavEnv.step`` reads them from the env, not from an argument. Passing params with another value
  changes nothing; rejax reads the field to bound its evaluation rollouts.
- The spaces are gymnax's ``Box``: actions in [-1, 1]^2, observations in the box of
  ``envs.bounds.observation_bounds``.
"""
from __future__ import annotations

import functools
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
from gymnax.environments import spaces

from envs.bounds import observation_bounds
from envs.brax_api import State
from envs.nav_env import NavEnv, make as make_nav


class EnvParams(NamedTuple):
    """The gymnax ``EnvParams`` pytree of a ``NavEnv`` (informational: see the module docstring)."""

    max_steps_in_episode: int


Step = tuple[jax.Array, State, jax.Array, jax.Array, dict]
"""What ``step`` returns: obs (obs_size,), the next state, reward () float32, done () bool, info."""


class NavGymnaxEnv:
    """``NavEnv`` behind gymnax's ``reset(key, params)`` / ``step(key, state, action, params)``."""

    def __init__(self, nav: NavEnv):
        self.nav = nav

    @property
    def default_params(self) -> EnvParams:
        return EnvParams(max_steps_in_episode=self.nav.config.max_steps)

    @functools.partial(jax.jit, static_argnums=0)
    def reset(self, key: jax.Array, params: EnvParams | None = None) -> tuple[jax.Array, State]:
        """The first observation (obs_size,) and state of an episode drawn with ``key``."""
        state = self.nav.reset(key)
        return state.obs, state

    @functools.partial(jax.jit, static_argnums=0)
    def step(self, key: jax.Array, state: State, action: jax.Array,
             params: EnvParams | None = None) -> Step:
        """One control period with ``action`` (2,) in [-1, 1]: ``(obs, state, reward, done,
        info)``; ``key`` is unused (NavEnv draws from its state's key)."""
        del key, params
        state = self.nav.step(state, action)
        info = {**state.info, "discount": 1.0 - state.info["terminated"]}
        return state.obs, state, state.reward, state.done > 0, info

    def observation_space(self, params: EnvParams | None = None) -> spaces.Box:
        low, high = observation_bounds(self.nav)
        return spaces.Box(jnp.asarray(low), jnp.asarray(high), low.shape, jnp.float32)

    def action_space(self, params: EnvParams | None = None) -> spaces.Box:
        return spaces.Box(-1.0, 1.0, (self.nav.action_size,), jnp.float32)


def make(name: str = "a", **options: Any) -> tuple[NavGymnaxEnv, EnvParams]:
    """``(env, default params)`` for scenario ``name`` with ``EnvConfig`` ``options``, as
    ``gymnax.make`` returns them; raises ValueError naming a bad option."""
    env = NavGymnaxEnv(make_nav(name, **options))
    return env, env.default_params
