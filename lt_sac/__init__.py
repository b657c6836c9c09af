"""lt-sac's learner: pure-JAX SAC (our own Adam, replay buffer and tanh-Gaussian policy) trained
inside ``lax.scan``, with vmapped sweeps.

    from lt_sac import make_config, make_train
    state, metrics = jax.jit(make_train(make_config("fast", scenario="a")))(jax.random.PRNGKey(0))

The names below are imported on first use (PEP 562 ``__getattr__``), because the robot side of
this package (``lt_sac.controller``, ``lt_sac.ros``) runs under a Python that has numpy but no
JAX, and importing ``lt_sac`` must not need JAX. Type checkers and IDEs read the plain imports of
the ``TYPE_CHECKING`` block.
"""
from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from lt_sac.adam import AdamState, adam_init, adam_update
    from lt_sac.config import PRESETS, TrainConfig, make_config
    from lt_sac.evaluation import evaluate_run, outcome_rates, summarize_trials
    from lt_sac.fusion import fusion_agent, fusion_weights
    from lt_sac.pool_evaluation import evaluate_pool
    from lt_sac.replay import ReplayBuffer, replay_init, replay_insert, replay_sample
    from lt_sac.rollout import Policy, run_trials
    from lt_sac.runfolder import load_pretrained
    from lt_sac.sac import Agent, Hyper, SACParams, gaussian_agent, sac_update
    from lt_sac.scoring import convergence_episode, cvar, spl, uem, wilson_interval
    from lt_sac.trainer import TrainState, Trainer, make_train, make_trainer, policy_params

_EXPORTS = {
    "lt_sac.adam": ("AdamState", "adam_init", "adam_update"),
    "lt_sac.config": ("PRESETS", "TrainConfig", "make_config"),
    "lt_sac.evaluation": ("evaluate_run", "outcome_rates", "summarize_trials"),
    "lt_sac.fusion": ("fusion_agent", "fusion_weights"),
    "lt_sac.pool_evaluation": ("evaluate_pool",),
    "lt_sac.replay": ("ReplayBuffer", "replay_init", "replay_insert", "replay_sample"),
    "lt_sac.rollout": ("Policy", "run_trials"),
    "lt_sac.runfolder": ("load_pretrained",),
    "lt_sac.sac": ("Agent", "Hyper", "SACParams", "gaussian_agent", "sac_update"),
    "lt_sac.scoring": ("convergence_episode", "cvar", "spl", "uem", "wilson_interval"),
    "lt_sac.trainer": ("TrainState", "Trainer", "make_train", "make_trainer", "policy_params"),
}
_MODULE_OF = {name: module for module, names in _EXPORTS.items() for name in names}
__all__ = sorted(_MODULE_OF)


def __getattr__(name: str):
    if name not in _MODULE_OF:
        raise AttributeError(f"module 'lt_sac' has no attribute {name!r}")
    value = getattr(importlib.import_module(_MODULE_OF[name]), name)
    globals()[name] = value  # later lookups skip __getattr__
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
