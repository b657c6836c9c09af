"""Soft Actor-Critic (Haarnoja et al., 2018) as pure functions: twin critics with Polyak targets,
automatic temperature, and an actor given as an ``Agent`` so that plain SAC and the fusion policy
of FPTM (``lt_sac.fusion``) share one update.

Per update, on a batch ``(s, a, r, s', terminated, truncated)`` (and, for n-step returns,
``steps``: ``lt_sac.nstep``):

- critic: ``y = r + gamma^steps (1 - terminated) (min_i Q'_i(s', a') - alpha log pi(a'|s'))`` with
  ``a' ~ pi(.|s')`` (``steps = 1`` when the batch has none), loss ``sum_i mean (Q_i(s, a) - y)^2``.
  A timeout is not terminal (no cut of the bootstrap); the one transition per timeout whose ``s'``
  is already the next episode's first observation (auto-reset) is left out of the critic loss, as
  brax's SAC does. A prioritised replay's batch (``lt_sac.priority``) carries ``weight``, each
  row's importance weight, which scales that row's squared errors.
- actor: ``mean(alpha log pi(a_new|s) - min_i Q_i(s, a))`` with ``a`` the executed action (for
  plain SAC ``a = a_new``), on the critics just updated.
- temperature: ``-log_alpha * mean(log pi(a_new|s) + target_entropy)``, target entropy
  ``hyper.target_entropy_per_dim * dim(A)`` (-dim(A) by default).
- targets: ``Q' <- tau Q + (1 - tau) Q'``.

CrossQ (Bhatt et al., ICLR 2024; ``crossq=True``, critics made with ``batch_renorm``): no target
critics; the critics see ``(s, a)`` and ``(s', a')`` as one joint batch through batch
renormalisation in training mode, ``[Q(s, a), Q(s', a')] = Q_train([s; s'], [a; a'])``, and the
target is built from the second half, ``y = r + gamma^steps (1 - terminated) (min_i Q_i(s', a')
- alpha log pi(a'|s'))`` with the gradient stopped; the critics' running statistics move with that
batch; the actor's loss applies the critics with their running statistics. ``target_critic`` is
kept equal to the critics (no Polyak average), so the state has one shape for both variants.

Distillation (``agent.teacher``, the ``distill`` algorithm of ``lt_sac.fusion``): the actor loss
gains ``distill * mean|Q| * mean(1[Q(s, a_teacher) > Q(s, a_new)] ||mode(s) - a_teacher||^2)``
(``distillation_loss``): the student's deterministic action is pulled towards the frozen
teacher's only where the critics judge the teacher's action better (the Q-filter of Nair et al.,
ICRA 2018, on the kickstarting loss of Schmitt et al., 2018), scaled by the critics' mean |Q| as
TD3+BC scales its behaviour-cloning term (Fujimoto and Gu, 2021), so that ``distill`` does not
depend on the reward's scale. Without the filter (``q_filter=False``, ``distill_filter``) the
term is behaviour cloning on every row where it applies. The student acts alone (beside the
teacher in the envs of ``teacher_envs``, ``lt_sac.trainer``); the teacher is a constant of the
compiled step, never trained.

Privileged critic inputs (an asymmetric actor-critic, Pinto et al., RSS 2018;
``envs.privileged``): when the batch holds ``state`` and ``next_state``, every ``Q(s, .)`` above
reads ``concat(s, state)`` and every ``Q(s', .)`` ``concat(s', next_state)`` (``critic_input``),
while the actor still sees ``s`` alone, so the policy needs nothing the robot does not have.

``update_actor`` (a traced bool) gates the actor and temperature steps with ``lax.cond`` (TD3's
delayed policy update, FastTD3's ``policy_frequency``): the critics and targets step every update,
the actor and temperature only when it is true; skipped, their parameters and Adam states are left
exactly as they were (no momentum step) and their diagnostics are NaN ("not measured"). Layer
normalisation of actor or critics is carried by their parameters (``lt_sac.nn``), so the update
is the same function for every architecture and every ``Agent``.
"""
from __future__ import annotations

from typing import Any, Callable, NamedTuple, Optional

import jax
import jax.numpy as jnp

from lt_sac.adam import AdamState, adam_init, adam_update
from lt_sac.nn import mlp_apply, mlp_apply_train, mlp_init, with_input_norm
from lt_sac.normalize import RunningStats
from lt_sac.policy import deterministic_action, sample_action


class Hyper(NamedTuple):
    """Numeric hyperparameters that may be traced, so that a sweep vmaps over them."""

    lr: jnp.ndarray  # Adam learning rate of actor, critics and temperature
    gamma: jnp.ndarray  # discount
    tau: jnp.ndarray  # Polyak coefficient of the target critics
    init_alpha: jnp.ndarray  # initial temperature
    w_min: jnp.ndarray  # fusion weight clamp (FPTM only)
    w_max: jnp.ndarray
    distill: jnp.ndarray  # weight of the distillation term (``distillation_loss``; teacher only)
    target_entropy_per_dim: jnp.ndarray  # the temperature's target entropy per action dimension


class Agent(NamedTuple):
    """How an actor is made and acts. ``sample(params, obs, key, hyper) -> (executed action,
    log pi(a_new|s))``; ``act(params, obs, hyper) -> deterministic executed action``;
    ``weights(params, obs, hyper) -> w(s)`` for fusion policies (None otherwise);
    ``init_params(params) -> params`` replaces freshly initialised ``SACParams`` (transfer by
    initialisation); ``trainable`` / ``critic_trainable``: None, or pytrees of 0/1 like the
    actor's / critics' parameters (0 = frozen); ``teacher(obs) -> action``: a frozen policy whose
    actions the actor is distilled towards (``distillation_loss``; None: no distillation)."""

    init: Callable[[jax.Array], Any]
    sample: Callable[..., tuple[jnp.ndarray, jnp.ndarray]]
    act: Callable[..., jnp.ndarray]
    weights: Optional[Callable[..., jnp.ndarray]] = None
    init_params: Optional[Callable[[Any], Any]] = None
    trainable: Optional[Any] = None
    critic_trainable: Optional[Any] = None
    teacher: Optional[Callable[[jnp.ndarray], jnp.ndarray]] = None


class SACParams(NamedTuple):
    actor: Any
    critic: Any  # twin critics, leaves stacked on a leading axis of 2
    target_critic: Any
    log_alpha: jnp.ndarray


class SACOptState(NamedTuple):
    actor: AdamState
    critic: AdamState
    alpha: AdamState


def gaussian_agent(obs_size: int, action_size: int, hidden: tuple[int, ...],
                   layer_norm: bool = False) -> Agent:
    """The plain SAC actor: an MLP giving a tanh-Gaussian (``layer_norm``: after every hidden
    layer)."""
    sizes = (obs_size, *hidden, 2 * action_size)
    return Agent(init=lambda key: mlp_init(key, sizes, layer_norm),
                 sample=lambda p, obs, key, hyper: sample_action(p, obs, key),
                 act=lambda p, obs, hyper: deterministic_action(p, obs))


def critic_init(key: jax.Array, obs_size: int, action_size: int, hidden: tuple[int, ...],
                layer_norm: bool = False, batch_renorm: bool = False) -> Any:
    """Twin critics on ``concat(obs, action)`` (``layer_norm`` / ``batch_renorm``: after every
    hidden layer)."""
    sizes = (obs_size + action_size, *hidden, 1)
    return jax.vmap(lambda k: mlp_init(k, sizes, layer_norm, batch_renorm))(jax.random.split(key))


def critic_input(batch: dict, obs: str = "obs", state: str = "state") -> jnp.ndarray:
    """What the critics see of ``batch[obs]``: the observation, followed by the privileged
    features ``batch[state]`` when the batch has them (an asymmetric actor-critic)."""
    if state not in batch:
        return batch[obs]
    return jnp.concatenate([batch[obs], batch[state]], axis=-1)


def critic_apply(params: Any, obs: jnp.ndarray, action: jnp.ndarray) -> jnp.ndarray:
    """Q-values (2, ...) of the twin critics."""
    x = jnp.concatenate([obs, action], axis=-1)
    return jax.vmap(lambda p: mlp_apply(p, x)[..., 0])(params)


def critic_apply_train(params: Any, obs: jnp.ndarray, action: jnp.ndarray) -> tuple[jnp.ndarray, Any]:
    """Q-values (2, B) of the twin critics in training (batch renormalisation over the batch of
    B), and the critics with their running statistics moved."""
    x = jnp.concatenate([obs, action], axis=-1)
    q, moved = jax.vmap(lambda p: mlp_apply_train(p, x))(params)
    return q[..., 0], moved


def with_obs_stats(params: SACParams, stats: RunningStats) -> SACParams:
    """``params`` whose actor (an MLP: ``gaussian_agent``), critics and target critics normalise
    their observation input with ``stats`` (``lt_sac.nn``'s ``input_norm``)."""
    twins = jax.tree_util.tree_map(lambda x: jnp.stack([x, x]), stats)
    return params._replace(actor=with_input_norm(params.actor, stats),
                           critic=with_input_norm(params.critic, twins),
                           target_critic=with_input_norm(params.target_critic, twins))


def sac_init(key: jax.Array, agent: Agent, obs_size: int, action_size: int,
             hidden: tuple[int, ...], hyper: Hyper, critic_layer_norm: bool = False,
             obs_stats: Optional[RunningStats] = None, critic_batch_renorm: bool = False,
             state_size: int = 0) -> tuple[SACParams, SACOptState]:
    """Fresh parameters and Adam states; ``obs_stats``: the networks normalise their
    observations with them (``with_obs_stats``); ``critic_batch_renorm``: CrossQ's critics;
    ``state_size``: privileged features the critics see after the observation."""
    k_actor, k_critic = jax.random.split(key)
    actor = agent.init(k_actor)
    critic = critic_init(k_critic, obs_size + state_size, action_size, hidden, critic_layer_norm,
                         critic_batch_renorm)
    log_alpha = jnp.log(jnp.asarray(hyper.init_alpha, jnp.float32))
    params = SACParams(actor, critic, critic, log_alpha)
    if agent.init_params is not None:
        params = agent.init_params(params)
    if obs_stats is not None:
        params = with_obs_stats(params, obs_stats)
    return params, SACOptState(adam_init(params.actor), adam_init(params.critic),
                               adam_init(log_alpha))


ACTOR_DIAGNOSTICS = ("actor_loss", "alpha_loss", "entropy")
"""Diagnostics of the actor and temperature step (NaN when ``update_actor`` skips it)."""
DISTILL_KEYS = ("distill_share", "distill_gap")
"""Diagnostics of distillation: the share of the batch where the teacher's action is judged better,
and the mean squared distance (over the action's dimensions, summed) of the student's mode to it."""


def distillation_loss(q: jnp.ndarray, q_teacher: jnp.ndarray, mode: jnp.ndarray,
                      teacher_action: jnp.ndarray, where: Optional[jnp.ndarray] = None,
                      q_filter: bool = True) -> tuple[jnp.ndarray, dict]:
    """The Q-filtered distillation term of a batch of B: ``mean|q| * mean(1[q_teacher > q]
    ||mode - teacher_action||^2)`` with ``q`` (B,) the critics' value of the actor's sampled
    action, ``q_teacher`` (B,) of the teacher's, ``mode`` and ``teacher_action`` (B, A); ``where``
    (B,) of 0/1, when given, keeps the term to the rows marked 1 (the teacher's domain); without
    ``q_filter`` every row counts (behaviour cloning, scaled alike). The filter and the scale are
    constants of the gradient, which reaches ``mode`` only. Returns the term and
    ``DISTILL_KEYS``."""
    better = (q_teacher > q).astype(jnp.float32) if q_filter else jnp.ones_like(q)
    if where is not None:
        better = better * where
    better = jax.lax.stop_gradient(better)
    gap = jnp.sum(jnp.square(mode - jax.lax.stop_gradient(teacher_action)), axis=-1)
    scale = jax.lax.stop_gradient(jnp.mean(jnp.abs(q)))
    return scale * jnp.mean(better * gap), {"distill_share": jnp.mean(better),
                                            "distill_gap": jnp.mean(jax.lax.stop_gradient(gap))}


def sac_update(params: SACParams, opt: SACOptState, batch: dict, key: jax.Array, hyper: Hyper,
               agent: Agent, max_grad_norm: Optional[float] = None,
               update_actor: bool | jnp.ndarray = True, crossq: bool = False,
               q_filter: bool = True):
    """One gradient step of critics, actor and temperature (the last two when ``update_actor``),
    then the target update (CrossQ with ``crossq``: no target critics; ``q_filter``: the critics
    filter a teacher's distillation term, ``distillation_loss``).

    ``batch`` holds ``obs``, ``action``, ``reward``, ``next_obs``, ``terminated``, ``truncated``
    (and optionally ``steps``; ``state`` / ``next_state``: privileged features that the critics
    see after the observation, ``critic_input``, and the actor never does; ``teach``: 0/1 per
    row, where a teacher's distillation term applies; ``weight``: each row's importance weight
    in the critics' loss, from a prioritised replay, ``lt_sac.priority``) with leading axis B.
    Returns new params, optimiser state and a dict of scalar diagnostics, with ``weight`` also
    ``abs_td`` (B,): each row's |Q_i(s, a) - y| averaged over the twins, 0 on a dropped timeout
    row, the errors the replay's priorities are set from."""
    k_next, k_actor = jax.random.split(key)
    alpha = jnp.exp(params.log_alpha)

    next_action, next_logp = agent.sample(params.actor, batch["next_obs"], k_next, hyper)
    seen, next_seen = critic_input(batch), critic_input(batch, "next_obs", "next_state")
    discount = hyper.gamma ** batch["steps"] if "steps" in batch else hyper.gamma

    def soft_target(next_q):
        v = jnp.min(next_q, axis=0) - alpha * next_logp
        return jax.lax.stop_gradient(batch["reward"] + discount * (1.0 - batch["terminated"]) * v)

    if not crossq:
        target = soft_target(critic_apply(params.target_critic, next_seen, next_action))
    keep = 1.0 - batch["truncated"]

    def critic_loss(c):
        if crossq:
            both, moved = critic_apply_train(c, jnp.concatenate([seen, next_seen]),
                                             jnp.concatenate([batch["action"], next_action]))
            q, y = both[:, :keep.shape[0]], soft_target(both[:, keep.shape[0]:])
        else:
            q, y, moved = critic_apply(c, seen, batch["action"]), target, None
        err = jnp.sum(jnp.square(q - y[None]), axis=0) * batch.get("weight", 1.0)
        abs_td = keep * jnp.mean(jnp.abs(q - y[None]), axis=0)
        return jnp.sum(keep * err) / jnp.maximum(jnp.sum(keep), 1.0), (jnp.mean(q), moved, abs_td)

    (c_loss, (q_mean, moved, abs_td)), c_grads = jax.value_and_grad(
        critic_loss, has_aux=True)(params.critic)
    if agent.critic_trainable is not None:
        c_grads = jax.tree_util.tree_map(lambda g, m: g * m, c_grads, agent.critic_trainable)
    critic, critic_opt = adam_update(c_grads, opt.critic, params.critic, hyper.lr,
                                     max_grad_norm=max_grad_norm)
    if crossq:  # the stepped weights with the statistics the joint batch moved
        critic = [{**layer, "norm": m["norm"]} if "norm" in m else layer
                  for layer, m in zip(critic, moved)]

    def actor_loss(a):
        action, logp = agent.sample(a, batch["obs"], k_actor, hyper)
        q = jnp.min(critic_apply(critic, seen, action), axis=0)
        loss = jnp.mean(alpha * logp - q)
        if agent.teacher is None:
            return loss, (logp, {})
        teacher_action = agent.teacher(batch["obs"])
        q_teacher = jnp.min(critic_apply(critic, seen, teacher_action), axis=0)
        distill, diag = distillation_loss(q, q_teacher, agent.act(a, batch["obs"], hyper),
                                          teacher_action, batch.get("teach"), q_filter)
        return loss + hyper.distill * distill, (logp, diag)

    def actor_step(operand):
        actor, actor_opt, log_alpha, alpha_opt = operand
        (a_loss, (logp, distilled)), a_grads = jax.value_and_grad(actor_loss, has_aux=True)(actor)
        if agent.trainable is not None:
            a_grads = jax.tree_util.tree_map(lambda g, m: g * m, a_grads, agent.trainable)
        actor, actor_opt = adam_update(a_grads, actor_opt, actor, hyper.lr,
                                       max_grad_norm=max_grad_norm)
        target_entropy = hyper.target_entropy_per_dim * batch["action"].shape[-1]
        entropy_gap = jax.lax.stop_gradient(jnp.mean(logp) + target_entropy)
        alpha_loss, alpha_grad = jax.value_and_grad(lambda la: -la * entropy_gap)(log_alpha)
        log_alpha, alpha_opt = adam_update(alpha_grad, alpha_opt, log_alpha, hyper.lr)
        return (actor, actor_opt, log_alpha, alpha_opt), {
            "actor_loss": a_loss, "alpha_loss": alpha_loss, "entropy": -jnp.mean(logp),
            **distilled}

    def actor_skip(operand):
        keys = ACTOR_DIAGNOSTICS + (DISTILL_KEYS if agent.teacher is not None else ())
        return operand, {k: jnp.float32(jnp.nan) for k in keys}

    operand = (params.actor, opt.actor, params.log_alpha, opt.alpha)
    if update_actor is True:
        out = actor_step(operand)
    else:
        out = jax.lax.cond(update_actor, actor_step, actor_skip, operand)
    (actor, actor_opt, log_alpha, alpha_opt), actor_diagnostics = out

    target_critic = critic if crossq else jax.tree_util.tree_map(
        lambda t, c: hyper.tau * c + (1 - hyper.tau) * t, params.target_critic, critic)
    diagnostics = {"critic_loss": c_loss, "alpha": alpha, "q": q_mean, **actor_diagnostics}
    if "weight" in batch:
        diagnostics["abs_td"] = abs_td
    return (SACParams(actor, critic, target_critic, log_alpha),
            SACOptState(actor_opt, critic_opt, alpha_opt), diagnostics)
