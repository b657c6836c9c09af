"""``make_train(config) -> train(key)``: SAC training as one pure, jittable function.

The whole run is ``init`` (networks, optimisers, envs, an empty replay buffer, then
``prefill_iterations`` of uniformly random actions) followed by ``lax.scan`` over chunks of
``chunk_iterations`` iterations; one iteration steps every env once, inserts the ``num_envs``
transitions, and takes ``updates_per_iteration`` gradient updates. The carry is one typed
``TrainState``. ``make_trainer`` exposes ``init`` and ``chunk`` separately, so the CLI can run the
compiled chunks from a host loop that only reports, evaluates and checkpoints.

Any brax ``Env`` with a flat observation trains: ``terminated = done * (1 - truncation)`` uses
``info["truncation"]`` when the env has it; outcome counts use ``info["outcome"]`` when present
(``envs.OUTCOMES`` codes).
"""
from __future__ import annotations

from typing import Callable, NamedTuple, Optional

import jax
import jax.numpy as jnp
from brax.envs.base import Env, State

from lt_sac.config import TrainConfig
from lt_sac.fusion import TRANSFER_ALGOS, check_compatible, load_pretrained, transfer_agent
from lt_sac.replay import ReplayBuffer, replay_init, replay_insert, replay_sample
from lt_sac.sac import Agent, Hyper, SACOptState, SACParams, gaussian_agent, sac_init, sac_update

OUTCOME_NAMES = ("success", "collision_static", "collision_moving", "timeout", "stagnation")
"""Outcome codes 1..5 of ``envs.OUTCOMES``, counted per chunk."""
LOSS_KEYS = ("critic_loss", "actor_loss", "alpha_loss", "alpha", "q", "entropy")
MEAN_KEYS = LOSS_KEYS + ("fusion_w_mean", "fusion_w_std")
"""Chunk metrics averaged over iterations (the others are summed)."""


class TrainState(NamedTuple):
    """The carry of training: everything needed to continue a run bit for bit."""

    params: SACParams
    opt: SACOptState
    env_state: State  # batched over num_envs
    episode_return: jnp.ndarray  # (num_envs,) return of each env's running episode
    buffer: ReplayBuffer
    key: jax.Array
    iteration: jnp.ndarray  # () int32, learning iterations done (prefill excluded)


class Trainer(NamedTuple):
    config: TrainConfig
    env: Env
    agent: Agent
    init: Callable[[jax.Array, Hyper], TrainState]
    chunk: Callable[[TrainState, Hyper], tuple[TrainState, dict]]


def _transition(state: State, action, next_state: State) -> dict:
    truncated = next_state.info.get("truncation", jnp.zeros_like(next_state.done))
    truncated = truncated.astype(jnp.float32) * next_state.done
    return {"obs": state.obs, "action": action, "reward": next_state.reward,
            "next_obs": next_state.obs, "terminated": next_state.done * (1.0 - truncated),
            "truncated": truncated}


def _episode_stats(next_state: State, returns: jnp.ndarray) -> dict:
    done = next_state.done
    stats = {"episodes": jnp.sum(done), "return_sum": jnp.sum(done * returns)}
    if "outcome" in next_state.info:
        outcome = next_state.info["outcome"]
        for code, name in enumerate(OUTCOME_NAMES, start=1):
            stats[name] = jnp.sum(done * (outcome == code))
    return stats


def learning_rate(lr: jnp.ndarray, lr_end: float, iteration: jnp.ndarray,
                  iterations: int) -> jnp.ndarray:
    """The learning rate at learning iteration ``iteration`` (0-based) of ``iterations``: linear
    from ``lr`` at the first to ``lr_end * lr`` at the last (constant when ``lr_end == 1``)."""
    if lr_end == 1.0:
        return lr
    frac = jnp.minimum(iteration / max(iterations - 1, 1), 1.0)
    return lr * (1.0 - (1.0 - lr_end) * frac)


def make_trainer(config: TrainConfig, env: Optional[Env] = None,
                 agent: Optional[Agent] = None) -> Trainer:
    """A ``Trainer`` for ``config``; ``env`` defaults to ``envs.make(config.scenario, ...)`` and
    ``agent`` to the plain SAC actor."""
    if env is None:
        import envs

        env = envs.make(config.scenario, **config.env_options())
    obs_size, action_size = int(env.observation_size), int(env.action_size)
    hidden = tuple(config.hidden)
    if agent is None and config.algo in TRANSFER_ALGOS:
        pre = load_pretrained(config.pretrained, config.pretrained_run)
        options = config.env_options()
        check_compatible(pre, obs_size, action_size, options, config.algo)
        agent = transfer_agent(config.algo, pre, obs_size, action_size, hidden, config.frozen_layers,
                               options)
    agent = agent or gaussian_agent(obs_size, action_size, hidden)
    target_entropy = -float(action_size)
    n = config.num_envs
    step_envs = jax.vmap(env.step)

    def env_step(state: TrainState, action) -> tuple[TrainState, dict, dict]:
        next_env = step_envs(state.env_state, action)
        returns = state.episode_return + next_env.reward
        stats = _episode_stats(next_env, returns)
        transition = _transition(state.env_state, action, next_env)
        state = state._replace(env_state=next_env, buffer=replay_insert(state.buffer, transition),
                               episode_return=jnp.where(next_env.done > 0, 0.0, returns))
        return state, transition, stats

    def init(key: jax.Array, hyper: Hyper) -> TrainState:
        k_sac, k_env, k_prefill, key = jax.random.split(key, 4)
        params, opt = sac_init(k_sac, agent, obs_size, action_size, hidden, hyper)
        env_state = jax.vmap(env.reset)(jax.random.split(k_env, n))
        example = _transition(jax.tree_util.tree_map(lambda x: x[0], env_state),
                              jnp.zeros(action_size), jax.tree_util.tree_map(lambda x: x[0], env_state))
        state = TrainState(params, opt, env_state, jnp.zeros(n), replay_init(example, config.buffer_size),
                           key, jnp.zeros((), jnp.int32))

        def prefill(state, k):
            action = jax.random.uniform(k, (n, action_size), minval=-1.0, maxval=1.0)
            return env_step(state, action)[0], None

        keys = jax.random.split(k_prefill, config.prefill_iterations)
        return jax.lax.scan(prefill, state, keys)[0]

    def iteration(state: TrainState, hyper: Hyper) -> tuple[TrainState, dict]:
        key, k_act, k_upd = jax.random.split(state.key, 3)
        update_hyper = hyper._replace(lr=learning_rate(hyper.lr, config.lr_end, state.iteration,
                                                       config.learning_iterations))
        obs = state.env_state.obs
        action, _ = agent.sample(state.params.actor, obs, k_act, hyper)
        state, _, stats = env_step(state._replace(key=key), action)
        if agent.weights is not None:
            w = agent.weights(state.params.actor, obs, hyper)
            stats.update(fusion_w_mean=jnp.mean(w), fusion_w_std=jnp.std(w))

        def update(carry, k):
            params, opt = carry
            k_batch, k_loss = jax.random.split(k)
            batch = replay_sample(state.buffer, k_batch, config.batch_size)
            params, opt, diag = sac_update(params, opt, batch, k_loss, update_hyper, agent,
                                           target_entropy, config.max_grad_norm)
            return (params, opt), diag

        (params, opt), diag = jax.lax.scan(update, (state.params, state.opt),
                                           jax.random.split(k_upd, config.updates_per_iteration))
        stats.update({k: jnp.mean(v) for k, v in diag.items()})
        return state._replace(params=params, opt=opt, iteration=state.iteration + 1), stats

    def chunk(state: TrainState, hyper: Hyper) -> tuple[TrainState, dict]:
        state, stats = jax.lax.scan(lambda s, _: iteration(s, hyper), state, None,
                                    config.chunk_iterations)
        out = {k: (jnp.mean(v) if k in MEAN_KEYS else jnp.sum(v)) for k, v in stats.items()}
        return state, out

    return Trainer(config, env, agent, init, chunk)


def make_train(config: TrainConfig, env: Optional[Env] = None,
               agent: Optional[Agent] = None) -> Callable[..., tuple[TrainState, dict]]:
    """``train(key, hyper=None) -> (final TrainState, metrics per chunk)``, pure and jittable;
    ``jax.vmap(train)`` over keys (and hypers) runs a sweep in one compile."""
    trainer = make_trainer(config, env, agent)

    def train(key: jax.Array, hyper: Optional[Hyper] = None) -> tuple[TrainState, dict]:
        hyper = config.hyper() if hyper is None else hyper
        state = trainer.init(key, hyper)
        return jax.lax.scan(lambda s, _: trainer.chunk(s, hyper), state, None, config.num_chunks)

    return train

