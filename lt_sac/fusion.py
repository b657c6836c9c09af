"""Policy transfer from a pretrained run: FPTM action-level fusion (paper Sec. 3.1) and baselines.

- ``t-sac`` / ``lt-sac`` (FPTM): the frozen pretrained actor gives ``a_pre`` (its deterministic
  action); a new tanh-Gaussian actor gives ``a_new``; a fusion network (2 hidden ReLU layers of the
  config's width, sigmoid, then clamp to ``[w_min, w_max]``, one weight per action dimension) gives
  ``w(s)``; ``a = w a_pre + (1 - w) a_new`` is executed and stored. The actor loss
  ``alpha log pi(a_new|s) - min Q(s, a)`` reaches the new actor and the fusion network, never the
  pretrained parameters (they are constants of the compiled step, not part of the trained state).
  Defaults ``w_min = 0, w_max = 1``: the full range, so the learner decides how much to trust the
  prior; both are sweepable.
- ``residual`` (ours): ``a = clip(a_pre + a_res, -1, 1)`` with ``a_res`` the new tanh-Gaussian.
- ``ft-sac``: actor and critics initialised from the pretrained run, everything trained.
- ``f-sac``: the same with the first ``frozen_layers`` layers (default 1, the input layer: the
  LiDAR feature extractor) of actor and critics frozen.
- ``zero-shot``: the pretrained policy evaluated unchanged (fusion with ``w = 1``, no training).
- ``distill`` (ours): a new tanh-Gaussian actor and new critics, trained by SAC with the frozen
  pretrained actor as a teacher (``lt_sac.sac.distillation_loss``: the new actor's mode is pulled
  towards the teacher's action where the critics judge it better). The new actor acts alone, in
  training and after it, so what is exported is one plain network. With ``distill_init`` the
  student's actor and critics start as the source's (ft-sac's start), the teacher unchanged.
"""
from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from lt_sac.nn import mlp_apply, mlp_init
from lt_sac.policy import deterministic_action, sample_action
from lt_sac.sac import Agent, gaussian_agent

FUSION_ALGOS = ("t-sac", "lt-sac", "zero-shot")
TRANSFER_ALGOS = FUSION_ALGOS + ("ft-sac", "f-sac", "residual", "distill")
OBSERVATION_FIELDS = ("observation", "regions", "region_edges", "history", "action_history",
                      "progress_memory", "trail_memory", "openings", "obs_beams", "n_beams", "fov",
                      "range_max")
"""Env options that shape the observation: a pretrained actor only fits a target that matches."""


class Pretrained(NamedTuple):
    """One run of a finished training folder (``lt_sac.runfolder.load_pretrained``)."""

    run_dir: str
    env_options: dict  # the source run's env options
    hidden: tuple
    actor: Any  # parameters of the source actor
    critic: Any  # twin critics, leaves stacked on a leading axis of 2


def observation_options(env_options: dict) -> dict:
    """The observation-shaping options (``OBSERVATION_FIELDS``) of a run's env options."""
    return {k: env_options[k] for k in OBSERVATION_FIELDS if k in env_options}


STACKING_ALGOS = FUSION_ALGOS + ("residual", "distill")
"""Algorithms whose pretrained actor acts beside the new one, so the target may stack more scans
(``history``) than the source, and may add memories (``MEMORIES``) and ``openings`` the source
lacks: the source actor sees the newest scans and only its own inputs (``source_view``)."""
MEMORIES = ("progress_memory", "trail_memory")
"""The observation's memories, two entries each, last and in this order (``envs.observation``)."""
ADDABLE = MEMORIES + ("openings",)
"""Inputs a ``STACKING_ALGOS`` target may have that its source lacks."""


def observation_mismatch(source: dict, target: dict, algo: str) -> dict:
    """The observation options (``OBSERVATION_FIELDS``) that keep a pretrained actor from acting
    in the target, as {option: (source, target)}; empty when it fits. For ``STACKING_ALGOS`` a
    target ``history`` at least the source's is allowed, and each of ``ADDABLE`` where the
    source has none."""
    diff = {k: (source.get(k), target.get(k)) for k in OBSERVATION_FIELDS
            if source.get(k) != target.get(k)}
    if algo in STACKING_ALGOS and "history" in diff:
        src, dst = (x if x is not None else 1 for x in diff["history"])
        if dst >= src:
            del diff["history"]
    for option in ADDABLE:
        if algo in STACKING_ALGOS and option in diff and not source.get(option):
            del diff[option]
    return diff


def memory_entries(source: dict, target: dict) -> tuple[int, tuple[int, ...]]:
    """How many entries the memories (``MEMORIES``) of a ``target`` observation take at its end,
    and, within them, where each memory the ``source`` has too begins (its two entries)."""
    present = [m for m in MEMORIES if target.get(m)]
    return 2 * len(present), tuple(2 * i for i, m in enumerate(present) if source.get(m))


def source_view(source: dict, target: dict, obs_size: int):
    """``view(obs)``: what the pretrained actor sees of a target observation of ``obs_size``
    values, ``[scan features x k, actions x m, heading, distance, v, w, memories]``: the newest
    ``k_source`` scans' features (they lead; each scan's ranges without their openings where the
    source has none), everything after the scans up to the memories, and the memories' entries
    the source has too (``memory_entries``); the observation itself when the source has the
    target's inputs."""
    k_src, k_dst = source.get("history") or 1, target.get("history") or 1
    size, kept = memory_entries(source, target)
    halve = bool(target.get("openings")) and not source.get("openings")
    if k_src == k_dst and 2 * len(kept) == size and not halve:
        return lambda obs: obs
    scans = obs_size - 4 - 2 * (target.get("action_history") or 0) - size
    per_scan = scans // k_dst
    seen = per_scan // 2 if halve else per_scan  # the ranges lead each scan's features
    newest = [(0, k_src * per_scan)] if not halve else \
        [(i * per_scan, i * per_scan + seen) for i in range(k_src)]
    spans = newest + [(scans, obs_size - size)] + [(obs_size - size + i, obs_size - size + i + 2)
                                                   for i in kept]
    return lambda obs: jnp.concatenate([obs[..., a:b] for a, b in spans], axis=-1)


def check_compatible(pre: Pretrained, obs_size: int, action_size: int, env_options: dict,
                     algo: str = "t-sac") -> None:
    """Raise ValueError naming both sides when the pretrained actor of ``pre`` cannot act in the
    target of ``algo``."""
    src_obs = pre.actor[0]["w"].shape[0]
    src_act = pre.actor[-1]["w"].shape[1] // 2
    diff = observation_mismatch(pre.env_options, env_options, algo)
    seen = jax.eval_shape(source_view(pre.env_options, env_options, obs_size),
                          jax.ShapeDtypeStruct((obs_size,), jnp.float32)).shape[0]
    if seen != src_obs or src_act != action_size or diff:
        raise ValueError(
            f"pretrained run {pre.run_dir} does not fit the target: observation size {src_obs} vs "
            f"{obs_size}, action size {src_act} vs {action_size}; differing options "
            f"(pretrained, target): {diff}")


def fusion_weights(params: Any, obs: jnp.ndarray, w_min, w_max) -> jnp.ndarray:
    """w(s) (..., A): sigmoid of the fusion network, clamped to [w_min, w_max]."""
    return jnp.clip(jax.nn.sigmoid(mlp_apply(params, obs)), w_min, w_max)


def fusion_agent(pre_actor: Any, obs_size: int, action_size: int, hidden: tuple,
                 fixed_weight: float | None = None, view=lambda obs: obs) -> Agent:
    """The FPTM policy; ``fixed_weight`` replaces w(s) by a constant (1.0: zero-shot); the
    pretrained actor acts on ``view(obs)`` (``source_view``)."""
    sizes_new = (obs_size, *hidden, 2 * action_size)
    sizes_w = (obs_size, hidden[0], hidden[0], action_size)

    def init(key):
        k_new, k_w = jax.random.split(key)
        return {"new": mlp_init(k_new, sizes_new), "fusion": mlp_init(k_w, sizes_w)}

    def weights(p, obs, hyper):
        if fixed_weight is not None:
            return jnp.full(obs.shape[:-1] + (action_size,), fixed_weight)
        return fusion_weights(p["fusion"], obs, hyper.w_min, hyper.w_max)

    def blend(p, obs, hyper, a_new):
        w = weights(p, obs, hyper)
        return w * deterministic_action(pre_actor, view(obs)) + (1.0 - w) * a_new

    def sample(p, obs, key, hyper):
        a_new, logp = sample_action(p["new"], obs, key)
        return blend(p, obs, hyper, a_new), logp

    def act(p, obs, hyper):
        return blend(p, obs, hyper, deterministic_action(p["new"], obs))

    return Agent(init, sample, act, weights=weights)


def residual_agent(pre_actor: Any, obs_size: int, action_size: int, hidden: tuple,
                   view=lambda obs: obs) -> Agent:
    """``a = clip(a_pre + a_res, -1, 1)``; the log-probability is that of ``a_res``; the
    pretrained actor acts on ``view(obs)``."""
    sizes = (obs_size, *hidden, 2 * action_size)

    def sample(p, obs, key, hyper):
        a_res, logp = sample_action(p, obs, key)
        return jnp.clip(deterministic_action(pre_actor, view(obs)) + a_res, -1.0, 1.0), logp

    def act(p, obs, hyper):
        return jnp.clip(deterministic_action(pre_actor, view(obs)) + deterministic_action(p, obs),
                        -1.0, 1.0)

    return Agent(lambda key: mlp_init(key, sizes), sample, act)


def layer_mask(params: Any, frozen_layers: int) -> Any:
    """0 for the leaves of the first ``frozen_layers`` layers of an MLP (list of layers), else 1;
    works for stacked twin critics too (the layer list is the outermost structure)."""
    return [jax.tree_util.tree_map(lambda x: jnp.full(x.shape, float(i >= frozen_layers)), layer)
            for i, layer in enumerate(params)]


def transfer_agent(algo: str, pre: Pretrained, obs_size: int, action_size: int, hidden: tuple,
                   frozen_layers: int, env_options: dict | None = None,
                   distill_init: bool = False) -> Agent:
    """The ``Agent`` of transfer algorithm ``algo`` (``TRANSFER_ALGOS``) from ``pre`` in a target
    with ``env_options`` (default: the source's); ``distill_init``: the distilled student starts
    as the source's networks."""
    view = source_view(pre.env_options, pre.env_options if env_options is None else env_options,
                       obs_size)
    if algo in ("t-sac", "lt-sac"):
        return fusion_agent(pre.actor, obs_size, action_size, hidden, view=view)
    if algo == "zero-shot":
        return fusion_agent(pre.actor, obs_size, action_size, hidden, fixed_weight=1.0, view=view)
    if algo == "residual":
        return residual_agent(pre.actor, obs_size, action_size, hidden, view=view)
    if algo not in ("ft-sac", "f-sac", "distill"):
        raise ValueError(f"algo {algo!r} is not a transfer algorithm; allowed: {', '.join(TRANSFER_ALGOS)}")
    base = gaussian_agent(obs_size, action_size, tuple(hidden))
    if algo == "distill":
        base = base._replace(teacher=lambda obs: deterministic_action(pre.actor, view(obs)))
        if not distill_init:
            return base
    what = "distill with distill_init" if algo == "distill" else algo
    if tuple(hidden) != tuple(pre.hidden):
        raise ValueError(f"{what} starts from the pretrained networks, so hidden = "
                         f"{tuple(hidden)} must equal the pretrained run's {tuple(pre.hidden)}")
    if pre.actor[0]["w"].shape[0] != obs_size:
        raise ValueError(f"{what} starts from the pretrained networks, so the observation size "
                         f"{obs_size} must equal the pretrained run's {pre.actor[0]['w'].shape[0]}")
    theirs, ours = (tuple(o.get("privileged", ())) for o in (pre.env_options, env_options or {}))
    if env_options is not None and theirs != ours:
        raise ValueError(f"{what} starts from the pretrained critics, so the env option "
                         f"privileged = {list(ours)} must be the pretrained run's {list(theirs)}")

    def init_params(params):
        return params._replace(actor=pre.actor, critic=pre.critic, target_critic=pre.critic)

    if algo in ("ft-sac", "distill"):
        return base._replace(init_params=init_params)
    if not 1 <= frozen_layers < len(pre.actor):
        raise ValueError(f"frozen_layers = {frozen_layers} must be in [1, {len(pre.actor) - 1}] "
                         f"for networks of {len(pre.actor)} layers")
    return base._replace(init_params=init_params, trainable=layer_mask(pre.actor, frozen_layers),
                         critic_trainable=layer_mask(pre.critic, frozen_layers))
