"""Soft Actor-Critic (Haarnoja et al., 2018) as pure functions: twin critics with Polyak targets,
automatic temperature, and an actor given as an ``Agent`` so that plain SAC and the fusion policy
of FPTM (``lt_sac.fusion``) share one update.

Per update, on a batch ``(s, a, r, s', terminated, truncated)``:

- critic: ``y = r + gamma (1 - terminated) (min_i Q'_i(s', a') - alpha log pi(a'|s'))`` with
  ``a' ~ pi(.|s')``, loss ``sum_i mean (Q_i(s, a) - y)^2``. A timeout is not terminal (no cut of
  the bootstrap); the one transition per timeout whose ``s'`` is already the next episode's first
  observation (auto-reset) is left out of the critic loss, as brax's SAC does.
- actor: ``mean(alpha log pi(a_new|s) - min_i Q_i(s, a))`` with ``a`` the executed action (for
  plain SAC ``a = a_new``).
- temperature: ``-log_alpha * mean(log pi(a_new|s) + target_entropy)``, target entropy -dim(A).
- targets: ``Q' <- tau Q + (1 - tau) Q'``.
"""
from __future__ import annotations

from typing import Any, Callable, NamedTuple, Optional

import jax
import jax.numpy as jnp

from lt_sac.adam import AdamState, adam_init, adam_update
from lt_sac.nn import mlp_apply, mlp_init
from lt_sac.policy import deterministic_action, sample_action


class Hyper(NamedTuple):
    """Numeric hyperparameters that may be traced, so that a sweep vmaps over them."""

    lr: jnp.ndarray  # Adam learning rate of actor, critics and temperature
    gamma: jnp.ndarray  # discount
    tau: jnp.ndarray  # Polyak coefficient of the target critics
    init_alpha: jnp.ndarray  # initial temperature
    w_min: jnp.ndarray  # fusion weight clamp (FPTM only)
    w_max: jnp.ndarray


class Agent(NamedTuple):
    """How an actor is made and acts. ``sample(params, obs, key, hyper) -> (executed action,
    log pi(a_new|s))``; ``act(params, obs, hyper) -> deterministic executed action``;
    ``weights(params, obs, hyper) -> w(s)`` for fusion policies (None otherwise);
    ``init_params(params) -> params`` replaces freshly initialised ``SACParams`` (transfer by
    initialisation); ``trainable`` / ``critic_trainable``: None, or pytrees of 0/1 like the
    actor's / critics' parameters (0 = frozen)."""

    init: Callable[[jax.Array], Any]
    sample: Callable[..., tuple[jnp.ndarray, jnp.ndarray]]
    act: Callable[..., jnp.ndarray]
    weights: Optional[Callable[..., jnp.ndarray]] = None
    init_params: Optional[Callable[[Any], Any]] = None
    trainable: Optional[Any] = None
    critic_trainable: Optional[Any] = None


class SACParams(NamedTuple):
    actor: Any
    critic: Any  # twin critics, leaves stacked on a leading axis of 2
    target_critic: Any
    log_alpha: jnp.ndarray


class SACOptState(NamedTuple):
    actor: AdamState
    critic: AdamState
    alpha: AdamState


def gaussian_agent(obs_size: int, action_size: int, hidden: tuple[int, ...]) -> Agent:
    """The plain SAC actor: an MLP giving a tanh-Gaussian."""
    sizes = (obs_size, *hidden, 2 * action_size)
    return Agent(init=lambda key: mlp_init(key, sizes),
                 sample=lambda p, obs, key, hyper: sample_action(p, obs, key),
                 act=lambda p, obs, hyper: deterministic_action(p, obs))


def critic_init(key: jax.Array, obs_size: int, action_size: int, hidden: tuple[int, ...]) -> Any:
    sizes = (obs_size + action_size, *hidden, 1)
    return jax.vmap(lambda k: mlp_init(k, sizes))(jax.random.split(key))


def critic_apply(params: Any, obs: jnp.ndarray, action: jnp.ndarray) -> jnp.ndarray:
    """Q-values (2, ...) of the twin critics."""
    x = jnp.concatenate([obs, action], axis=-1)
    return jax.vmap(lambda p: mlp_apply(p, x)[..., 0])(params)


def sac_init(key: jax.Array, agent: Agent, obs_size: int, action_size: int,
             hidden: tuple[int, ...], hyper: Hyper) -> tuple[SACParams, SACOptState]:
    k_actor, k_critic = jax.random.split(key)
    actor = agent.init(k_actor)
    critic = critic_init(k_critic, obs_size, action_size, hidden)
    log_alpha = jnp.log(jnp.asarray(hyper.init_alpha, jnp.float32))
    params = SACParams(actor, critic, critic, log_alpha)
    if agent.init_params is not None:
        params = agent.init_params(params)
        actor, critic = params.actor, params.critic
    return params, SACOptState(adam_init(actor), adam_init(critic), adam_init(log_alpha))


def sac_update(params: SACParams, opt: SACOptState, batch: dict, key: jax.Array, hyper: Hyper,
               agent: Agent, target_entropy: float, max_grad_norm: Optional[float] = None):
    """One gradient step of critics, actor and temperature, then the target update.

    ``batch`` holds ``obs``, ``action``, ``reward``, ``next_obs``, ``terminated``, ``truncated``
    with leading axis B. Returns new params, optimiser state and a dict of scalar diagnostics."""
    k_next, k_actor = jax.random.split(key)
    alpha = jnp.exp(params.log_alpha)

    next_action, next_logp = agent.sample(params.actor, batch["next_obs"], k_next, hyper)
    next_q = jnp.min(critic_apply(params.target_critic, batch["next_obs"], next_action), axis=0)
    target = batch["reward"] + hyper.gamma * (1.0 - batch["terminated"]) * (next_q - alpha * next_logp)
    target = jax.lax.stop_gradient(target)
    keep = 1.0 - batch["truncated"]

    def critic_loss(c):
        q = critic_apply(c, batch["obs"], batch["action"])
        err = jnp.sum(jnp.square(q - target[None]), axis=0)
        return jnp.sum(keep * err) / jnp.maximum(jnp.sum(keep), 1.0), jnp.mean(q)

    (c_loss, q_mean), c_grads = jax.value_and_grad(critic_loss, has_aux=True)(params.critic)
    if agent.critic_trainable is not None:
        c_grads = jax.tree_util.tree_map(lambda g, m: g * m, c_grads, agent.critic_trainable)
    critic, critic_opt = adam_update(c_grads, opt.critic, params.critic, hyper.lr,
                                     max_grad_norm=max_grad_norm)

    def actor_loss(a):
        action, logp = agent.sample(a, batch["obs"], k_actor, hyper)
        q = jnp.min(critic_apply(critic, batch["obs"], action), axis=0)
        return jnp.mean(alpha * logp - q), logp

    (a_loss, logp), a_grads = jax.value_and_grad(actor_loss, has_aux=True)(params.actor)
    if agent.trainable is not None:
        a_grads = jax.tree_util.tree_map(lambda g, m: g * m, a_grads, agent.trainable)
    actor, actor_opt = adam_update(a_grads, opt.actor, params.actor, hyper.lr,
                                   max_grad_norm=max_grad_norm)

    entropy_gap = jax.lax.stop_gradient(jnp.mean(logp) + target_entropy)
    alpha_loss, alpha_grad = jax.value_and_grad(lambda la: -la * entropy_gap)(params.log_alpha)
    log_alpha, alpha_opt = adam_update(alpha_grad, opt.alpha, params.log_alpha, hyper.lr)

    target_critic = jax.tree_util.tree_map(lambda t, c: hyper.tau * c + (1 - hyper.tau) * t,
                                           params.target_critic, critic)
    diagnostics = {"critic_loss": c_loss, "actor_loss": a_loss, "alpha_loss": alpha_loss,
                   "alpha": alpha, "q": q_mean, "entropy": -jnp.mean(logp)}
    return (SACParams(actor, critic, target_critic, log_alpha),
            SACOptState(actor_opt, critic_opt, alpha_opt), diagnostics)
