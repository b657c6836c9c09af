"""``make_train(config) -> train(key)``: SAC training as one pure, jittable function.

The whole run is ``init`` (networks, optimisers, envs, an empty replay buffer, then
``prefill_iterations`` of uniformly random actions) followed by ``lax.scan`` over chunks of
``chunk_iterations`` iterations; one iteration steps every env once, inserts the ``num_envs``
transitions, and takes ``updates_per_iteration`` gradient updates. The carry is one typed
``TrainState``. ``make_trainer`` exposes ``init`` and ``chunk`` separately, so the CLI can run the
compiled chunks from a host loop that only reports, evaluates and checkpoints.

Learner options of the config (README, "Recipe"): ``layer_norm`` (carried by the networks'
parameters, ``lt_sac.nn``); ``obs_norm``: running statistics of the observations
(``lt_sac.normalize``) in ``TrainState.obs_stats``, updated with every batch of observations
before it is acted on (the prefill's included) and written, each time, into the actor, critics and
target critics as their first layer's ``input_norm``, so that every network normalises its raw
input itself: the buffer holds raw observations, each update replays them with the current
statistics (the target critics' copy follows through the Polyak average, equal up to rounding),
and the evaluation (``agent.act`` on ``policy_params``) uses the statistics as they were last
written, never updating them; ``n_step`` returns sampled by ``lt_sac.nstep``;
``crossq``: CrossQ's critics and targets (``lt_sac.sac``); ``priority_alpha``: a prioritised
replay (``lt_sac.priority``) whose priorities ``TrainState.priorities`` are written with every
insert and set from every batch's errors after its update (chunk metric ``priority_td``, their
mean), drawn from a snapshot made before every update or, with ``priority_every`` k, every k-th
(``TrainState.drawable``); ``actor_every``: the actor and
temperature step on every k-th update of a chunk (its position in
the chunk is not batched under ``vmap``, so ``lax.cond`` stays a branch and the skipped steps cost
nothing); ``curriculum``: per-layout counts in ``TrainState.scene_counts``, credited after every
env step (the prefill's included) with the episodes that ended, from which the envs' scene
distribution is rewritten for the next resets (``lt_sac.curriculum``); ``policy_average``: a
running average of the actor's parameters in ``TrainState.actor_average``, updated after every
iteration's updates, which evaluation, recording and export act with (``policy_params``).

An env whose states carry ``info["privileged"]`` (``EnvConfig.privileged``) has those features
stored with every transition (``state``, ``next_state``) and seen by the critics only
(``lt_sac.sac``), for every algorithm whose critics are its own (not FT-SAC's or F-SAC's, which
start from a source's without them; ``distill_init`` starts from a source's with the same ones).

Algo ``distill`` with ``distill_where='movers'`` stores with every transition ``teach``, whether
the layout its observation belongs to has a moving obstacle (``distill_scenes``), and the
distillation term applies to those rows only (``lt_sac.sac.distillation_loss``);
``distill_within`` keeps it, besides, to the states within that clearance of a mover, and
``distill_statics_beyond`` to those with every static obstacle beyond that clearance
(``teach_rule``). With ``teacher_envs`` the first envs act with the teacher's action where the
term applies (everywhere without either); the replay stores the executed action.

Any brax ``Env`` with a flat observation trains: ``terminated = done * (1 - truncation)`` uses
``info["truncation"]`` when the env has it; outcome counts use ``info["outcome"]`` when present
(``envs.OUTCOMES`` codes).
"""
from __future__ import annotations

from typing import Any, Callable, NamedTuple, Optional

import jax
import jax.numpy as jnp
from brax.envs.base import Env, State

import envs
from envs.config import OUTCOMES, SUCCESS
from lt_sac.config import TrainConfig
from lt_sac.curriculum import SceneCounts, init_counts, scene_probabilities, update_counts
from lt_sac.fusion import TRANSFER_ALGOS, Pretrained, check_compatible, transfer_agent
from lt_sac.nn import with_input_norm
from lt_sac.normalize import RunningStats, init_stats, update_stats
from lt_sac.nstep import nstep_batch, nstep_sample, windows
from lt_sac.priority import (Snapshot, priority_init, priority_insert, priority_sample,
                             priority_update, snapshot)
from lt_sac.runfolder import load_pretrained, with_source
from lt_sac.replay import ReplayBuffer, replay_init, replay_insert, replay_sample
from lt_sac.sac import (ACTOR_DIAGNOSTICS, DISTILL_KEYS, Agent, Hyper, SACOptState, SACParams,
                        gaussian_agent, sac_init, sac_update, with_obs_stats)

LOSS_KEYS = ("critic_loss", "actor_loss", "alpha_loss", "alpha", "q", "entropy")
MEAN_KEYS = LOSS_KEYS + ("fusion_w_mean", "fusion_w_std", "priority_td") + DISTILL_KEYS
"""Chunk metrics averaged over iterations (the others are summed)."""
ACTOR_KEYS = ACTOR_DIAGNOSTICS + DISTILL_KEYS
"""Diagnostics of the actor step: NaN on updates that skip it (``actor_every``), averaged over
the updates that took it."""


class TrainState(NamedTuple):
    """The carry of training: everything needed to continue a run bit for bit."""

    params: SACParams
    opt: SACOptState
    env_state: State  # batched over num_envs
    episode_return: jnp.ndarray  # (num_envs,) return of each env's running episode
    buffer: ReplayBuffer
    key: jax.Array
    iteration: jnp.ndarray  # () int32, learning iterations done (prefill excluded)
    obs_stats: Optional[RunningStats] = None  # running observation statistics (obs_norm); the
    # networks hold copies as their first layer's ``input_norm`` (``sac.with_obs_stats``)
    scene_counts: Optional[SceneCounts] = None  # per-layout counts of the curriculum
    actor_average: Optional[Any] = None  # running average of params.actor (policy_average)
    priorities: Optional[jnp.ndarray] = None  # (buffer_size,) of a prioritised replay
    # (priority_alpha > 0; lt_sac.priority), already raised to alpha
    drawable: Optional[Snapshot] = None  # what its draws read, with priority_every > 1


def policy_params(state: TrainState) -> Any:
    """What the deterministic policy (``Trainer.act``) acts with: the actor's parameters, or with
    ``policy_average`` their running average, which carry the observation statistics of an
    ``obs_norm`` run (their first layer's ``input_norm``) as they were last written (an average's
    own copy is replaced by them). Batched states give batched parameters."""
    if state.actor_average is None:
        return state.params.actor
    if state.obs_stats is None:
        return state.actor_average
    return with_input_norm(state.actor_average, state.obs_stats)


def moving_average(average: Any, params: Any, weight: float) -> Any:
    """``average + (1 - weight) (params - average)`` leaf by leaf: a leaf equal to its average
    (a frozen one) stays bit for bit what it was."""
    return jax.tree_util.tree_map(lambda m, x: m + (1.0 - weight) * (x - m), average, params)


class Trainer(NamedTuple):
    config: TrainConfig
    env: Env
    agent: Agent
    init: Callable[[jax.Array, Hyper], TrainState]
    chunk: Callable[[TrainState, Hyper], tuple[TrainState, dict]]
    act: Callable[[Any, jnp.ndarray, Hyper], jnp.ndarray]
    """``act(policy_params(state), obs, hyper)``: the deterministic action (..., A) on raw
    observations (..., obs_size), as evaluation, recording and export apply it (the agent's
    ``act``; every normalisation is carried by the parameters, only read)."""


def _transition(state: State, action, next_state: State,
                teach: Optional[Callable[[State], jnp.ndarray]] = None) -> dict:
    """The replay row of one step; with the env's ``info["privileged"]`` also ``state`` and
    ``next_state``, the critics' extra inputs of ``obs`` and ``next_obs``; with ``teach``
    (``teach_rule``) also ``teach``, its value at ``state``."""
    truncated = next_state.info.get("truncation", jnp.zeros_like(next_state.done))
    truncated = truncated.astype(jnp.float32) * next_state.done
    row = {"obs": state.obs, "action": action, "reward": next_state.reward,
           "next_obs": next_state.obs, "terminated": next_state.done * (1.0 - truncated),
           "truncated": truncated}
    if "privileged" in state.info:
        row.update(state=state.info["privileged"], next_state=next_state.info["privileged"])
    if teach is not None:
        row["teach"] = teach(state)
    return row


def distill_scenes(env: Env, config: TrainConfig) -> Optional[jnp.ndarray]:
    """(S,) 1.0 for the layouts of ``env``'s pool where distillation applies
    (``config.distill_where``): 'movers', those with a moving obstacle; None for 'everywhere'.
    Raises ValueError for an env without a pool of scenes (a NavEnv's)."""
    if config.distill_where == "everywhere":
        return None
    if not hasattr(env, "scenes"):
        raise ValueError(f"distill_where = {config.distill_where!r} reads the layouts of an "
                         f"envs.NavEnv pool; {type(env).__name__} has none")
    active = jnp.asarray(env.scenes.movers.active)
    return jnp.any(active.reshape(active.shape[0], -1), axis=-1).astype(jnp.float32)


def teach_rule(env: Env, config: TrainConfig) -> Optional[Callable[[State], jnp.ndarray]]:
    """``teach(state) -> ()`` 1.0 where the distillation term applies to the transition from an
    unbatched ``state``, else 0.0: on the layouts of ``distill_scenes`` and, with
    ``config.distill_within``, within that clearance (m) of a mover (``NavEnv.mover_clearance``),
    and with ``config.distill_statics_beyond``, beyond that clearance of every wall and static
    shape (``NavEnv.static_clearance``); None when it applies everywhere."""
    scenes, within, beyond = (distill_scenes(env, config), config.distill_within,
                              config.distill_statics_beyond)
    if scenes is None and within is None and beyond is None:
        return None
    for name, value, reads in (("distill_within", within, "mover_clearance"),
                               ("distill_statics_beyond", beyond, "static_clearance")):
        if value is not None and not hasattr(env, reads):
            raise ValueError(f"{name} = {value} reads the scene of an envs.NavEnv; "
                             f"{type(env).__name__} has none")

    def teach(state: State) -> jnp.ndarray:
        flag = jnp.ones((), jnp.float32)
        if scenes is not None:
            flag = flag * scenes[state.pipeline_state.scene_id]
        if within is not None:
            flag = flag * (env.mover_clearance(state) < within)
        if beyond is not None:
            flag = flag * (env.static_clearance(state) >= beyond)
        return flag

    return teach


def privileged_size(env: Env) -> int:
    """Features of ``env``'s ``info["privileged"]`` (``envs.privileged``), 0 when it has none."""
    info = jax.eval_shape(env.reset, jax.random.PRNGKey(0)).info
    return int(info["privileged"].shape[-1]) if "privileged" in info else 0


def _episode_stats(next_state: State, returns: jnp.ndarray) -> dict:
    done = next_state.done
    stats = {"episodes": jnp.sum(done), "return_sum": jnp.sum(done * returns)}
    if "outcome" in next_state.info:
        outcome = next_state.info["outcome"]
        for code, name in enumerate(OUTCOMES[1:], start=1):  # 0, "running", never ends one
            stats[name] = jnp.sum(done * (outcome == code))
    return stats


def _pool_size(env: Env, config: TrainConfig) -> int:
    """Layouts in ``env``'s pool; raises ValueError when a curriculum has no pool to weigh."""
    size = int(env.pairs.shape[0]) if hasattr(env, "pairs") else 0
    if config.curriculum != "uniform" and not getattr(getattr(env, "config", None),
                                                      "weighted_scenes", False):
        raise ValueError(f"curriculum {config.curriculum!r} weighs the layouts of a NavEnv made "
                         f"with weighted_scenes=True (TrainConfig.env_options sets it)")
    return size


def learning_rate(lr: jnp.ndarray, lr_end: float, iteration: jnp.ndarray,
                  iterations: int) -> jnp.ndarray:
    """The learning rate at learning iteration ``iteration`` (0-based) of ``iterations``: linear
    from ``lr`` at the first to ``lr_end * lr`` at the last (constant when ``lr_end == 1``)."""
    if lr_end == 1.0:
        return lr
    frac = jnp.minimum(iteration / max(iterations - 1, 1), 1.0)
    return lr * (1.0 - (1.0 - lr_end) * frac)


def check_started_critics(agent: Agent, obs_size: int, action_size: int, hidden: tuple,
                          state_size: int, config: TrainConfig) -> None:
    """Raise ValueError when ``agent`` starts from critics (``Agent.init_params``: a source's)
    that do not take this target's inputs: observation, ``state_size`` privileged features and
    action."""
    if agent.init_params is None:
        return
    inputs = obs_size + state_size + action_size
    started = jax.eval_shape(lambda key: sac_init(key, agent, obs_size, action_size, hidden,
                                                  config.hyper(), state_size=state_size)[0],
                             jax.random.PRNGKey(0))
    theirs = started.critic[0]["w"].shape[-2]
    if theirs != inputs:
        raise ValueError(f"privileged critic inputs ({state_size} features) need critics of their "
                         f"own size: algo {config.algo!r} starts from critics of {theirs} inputs, "
                         f"this target's take {inputs} (observation {obs_size}, privileged "
                         f"{state_size}, action {action_size})")


def make_trainer(config: TrainConfig, env: Optional[Env] = None, agent: Optional[Agent] = None,
                 pretrained: Optional[Pretrained] = None) -> Trainer:
    """A ``Trainer`` for ``config``; ``env`` defaults to ``envs.make(config.scenario, ...)`` and
    ``agent`` to the plain SAC actor, or for a transfer algorithm to its agent on ``pretrained``
    (default: loaded from ``config.pretrained``)."""
    if config.algo in TRANSFER_ALGOS and not config.source_env:
        config = with_source(config)
    if env is None:
        env = envs.make(config.scenario, **config.env_options())
    obs_size, action_size = int(env.observation_size), int(env.action_size)
    hidden = tuple(config.hidden)
    if agent is None and config.algo in TRANSFER_ALGOS:
        pre = pretrained or load_pretrained(config.pretrained, config.pretrained_run)
        options = config.env_options()
        check_compatible(pre, obs_size, action_size, options, config.algo)
        agent = transfer_agent(config.algo, pre, obs_size, action_size, hidden, config.frozen_layers,
                               options, config.distill_init)
    if config.obs_norm and agent is not None:
        raise ValueError("obs_norm writes the statistics into the plain SAC actor's first layer: "
                         "it cannot be combined with a custom agent")
    agent = agent or gaussian_agent(obs_size, action_size, hidden, config.actor_layer_norm)
    state_size = privileged_size(env)
    check_started_critics(agent, obs_size, action_size, hidden, state_size, config)
    n = config.num_envs
    n_scenes = _pool_size(env, config)
    teach = teach_rule(env, config)
    teach_batch = None if teach is None else jax.vmap(teach)
    step_envs = jax.vmap(env.step)

    def observed(state: TrainState) -> TrainState:
        """``state`` with its statistics (and its networks' copies) updated by the envs'
        observations, before they are acted on."""
        if state.obs_stats is None:
            return state
        stats = update_stats(state.obs_stats, state.env_state.obs)
        return state._replace(obs_stats=stats, params=with_obs_stats(state.params, stats))

    span, every = (config.n_step - 1) * n, config.priority_every
    reserve = 0 if every == 1 else -(-every // config.updates_per_iteration) * n

    def drawable_at(state: TrainState, priorities: jnp.ndarray, drawable: Optional[Snapshot],
                    step: jnp.ndarray) -> Snapshot:
        """What update ``step`` of a chunk draws from: a new snapshot on every ``priority_every``-th
        update (the step is not batched under ``vmap``: the cond stays a branch)."""
        if every == 1:
            return snapshot(priorities, state.buffer, span)
        return jax.lax.cond(step % every == 0,
                            lambda: snapshot(priorities, state.buffer, span, reserve),
                            lambda: drawable)

    def sample_batch(state: TrainState, drawable: Optional[Snapshot], key: jax.Array,
                     hyper: Hyper) -> tuple[dict, Optional[jnp.ndarray]]:
        """A batch and, from a prioritised replay's ``drawable`` rows, the rows (B,) it starts at
        (its ``weight`` the rows' importance weights)."""
        buffer, batch_size = state.buffer, config.batch_size
        if drawable is None:
            if config.n_step == 1:
                return replay_sample(buffer, key, batch_size), None
            return nstep_sample(buffer, key, batch_size, config.n_step, n, hyper.gamma), None
        rows, weight = priority_sample(drawable, key, batch_size, config.priority_beta)
        if config.n_step == 1:
            batch = jax.tree_util.tree_map(lambda d: d[rows], buffer.data)
        else:
            batch = nstep_batch(buffer.data, windows(rows, config.n_step, n, buffer.capacity),
                                hyper.gamma)
        return {**batch, "weight": weight}, rows

    def env_step(state: TrainState, action) -> tuple[TrainState, dict, dict]:
        next_env = step_envs(state.env_state, action)
        returns = state.episode_return + next_env.reward
        stats = _episode_stats(next_env, returns)
        transition = _transition(state.env_state, action, next_env, teach_batch)
        if state.priorities is not None:
            state = state._replace(priorities=priority_insert(state.priorities, state.buffer.index, n))
        state = state._replace(env_state=next_env, buffer=replay_insert(state.buffer, transition),
                               episode_return=jnp.where(next_env.done > 0, 0.0, returns))
        return with_curriculum(state), transition, stats

    def with_curriculum(state: TrainState) -> TrainState:
        """``state`` with the episodes that just ended counted and the envs' scene distribution
        (``SimState.scene_cdf``) rewritten from the counts, for the resets of the next step."""
        if state.scene_counts is None:
            return state
        env_state = state.env_state
        success = (env_state.info["outcome"] == SUCCESS).astype(jnp.float32)
        counts = update_counts(state.scene_counts, env_state.done, env_state.info["episode_scene"],
                               success, config.curriculum_decay)
        cdf = jnp.cumsum(scene_probabilities(counts, config.curriculum_mix))
        sim = env_state.pipeline_state._replace(scene_cdf=jnp.broadcast_to(cdf, (n,) + cdf.shape))
        return state._replace(scene_counts=counts, env_state=env_state.replace(pipeline_state=sim))

    def guided(env_state: State) -> jnp.ndarray:
        """(num_envs,) whether the teacher acts in each env (``config.teacher_envs``)."""
        first = jnp.arange(n) < config.teacher_envs
        return first if teach is None else first & (teach_batch(env_state) > 0)

    def init(key: jax.Array, hyper: Hyper) -> TrainState:
        k_sac, k_env, k_prefill, key = jax.random.split(key, 4)
        stats = init_stats(obs_size) if config.obs_norm else None
        params, opt = sac_init(k_sac, agent, obs_size, action_size, hidden, hyper,
                               config.critic_layer_norm, stats, config.crossq, state_size)
        env_state = jax.vmap(env.reset)(jax.random.split(k_env, n))
        first = jax.tree_util.tree_map(lambda x: x[0], env_state)
        example = _transition(first, jnp.zeros(action_size), first, teach)
        counts = init_counts(n_scenes) if config.curriculum != "uniform" else None
        priorities = drawable = None
        if config.priority_alpha > 0:
            priorities = priority_init(config.buffer_size)
            if every > 1:
                drawable = Snapshot(priorities, priorities)
        state = TrainState(params, opt, env_state, jnp.zeros(n), replay_init(example, config.buffer_size),
                           key, jnp.zeros((), jnp.int32), stats, counts, priorities=priorities,
                           drawable=drawable)

        def prefill(state, k):
            action = jax.random.uniform(k, (n, action_size), minval=-1.0, maxval=1.0)
            return env_step(observed(state), action)[0], None

        keys = jax.random.split(k_prefill, config.prefill_iterations)
        state = jax.lax.scan(prefill, state, keys)[0]
        return state._replace(actor_average=state.params.actor) if config.policy_average else state

    u_per_it, delay = config.updates_per_iteration, config.actor_every

    def mean(key: str, v: jnp.ndarray) -> jnp.ndarray:
        return jnp.nanmean(v) if delay > 1 and key in ACTOR_KEYS else jnp.mean(v)

    def iteration(state: TrainState, i: jnp.ndarray, hyper: Hyper) -> tuple[TrainState, dict]:
        """Iteration ``i`` (0-based, unbatched) of a chunk."""
        key, k_act, k_upd = jax.random.split(state.key, 3)
        update_hyper = hyper._replace(lr=learning_rate(hyper.lr, config.lr_end, state.iteration,
                                                       config.learning_iterations))
        state = observed(state)
        obs = state.env_state.obs
        action, _ = agent.sample(state.params.actor, obs, k_act, hyper)
        if config.teacher_envs:
            action = jnp.where(guided(state.env_state)[:, None], agent.teacher(obs), action)
        state, _, stats = env_step(state._replace(key=key), action)
        if agent.weights is not None:
            w = agent.weights(state.params.actor, obs, hyper)
            stats.update(fusion_w_mean=jnp.mean(w), fusion_w_std=jnp.std(w))

        def update(carry, xs):
            params, opt, priorities, drawable = carry
            k, u = xs
            k_batch, k_loss = jax.random.split(k)
            if priorities is not None:
                drawable = drawable_at(state, priorities, drawable, i * u_per_it + u)
            batch, rows = sample_batch(state, drawable, k_batch, update_hyper)
            update_actor = True if delay == 1 else (i * u_per_it + u) % delay == 0
            params, opt, diag = sac_update(params, opt, batch, k_loss, update_hyper, agent,
                                           config.max_grad_norm, update_actor, config.crossq,
                                           config.distill_filter)
            if priorities is not None:
                abs_td = diag.pop("abs_td")
                priorities = priority_update(priorities, rows, abs_td, config.priority_alpha)
                diag["priority_td"] = jnp.mean(abs_td)
            return (params, opt, priorities, drawable if every > 1 else None), diag

        (params, opt, priorities, drawable), diag = jax.lax.scan(
            update, (state.params, state.opt, state.priorities, state.drawable),
            (jax.random.split(k_upd, u_per_it), jnp.arange(u_per_it)))
        stats.update({k: mean(k, v) for k, v in diag.items()})
        average = state.actor_average
        if average is not None:
            average = moving_average(average, params.actor, config.policy_average)
        return state._replace(params=params, opt=opt, iteration=state.iteration + 1,
                              actor_average=average, priorities=priorities,
                              drawable=drawable), stats

    def chunk(state: TrainState, hyper: Hyper) -> tuple[TrainState, dict]:
        state, stats = jax.lax.scan(lambda s, i: iteration(s, i, hyper), state,
                                    jnp.arange(config.chunk_iterations))
        out = {k: (mean(k, v) if k in MEAN_KEYS else jnp.sum(v)) for k, v in stats.items()}
        return state, out

    return Trainer(config, env, agent, init, chunk, agent.act)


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

