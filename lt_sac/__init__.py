"""lt-sac's learner: pure-JAX SAC (our own Adam, replay buffer and tanh-Gaussian policy) trained
inside ``lax.scan``, with vmapped sweeps.

    from lt_sac import make_config, make_train
    state, metrics = jax.jit(make_train(make_config("fast", scenario="a")))(jax.random.PRNGKey(0))
"""
from lt_sac.adam import AdamState, adam_init, adam_update
from lt_sac.config import PRESETS, TrainConfig, make_config
from lt_sac.fusion import fusion_agent, fusion_weights, load_pretrained
from lt_sac.replay import ReplayBuffer, replay_init, replay_insert, replay_sample
from lt_sac.sac import Agent, Hyper, SACParams, gaussian_agent, sac_update
from lt_sac.scoring import convergence_episode, spl, uem, wilson_interval
from lt_sac.trainer import TrainState, Trainer, make_train, make_trainer

_EVALUATE = ("evaluate_run", "outcome_rates", "run_trials", "summarize_trials")


def __getattr__(name):
    # lt_sac.evaluate is also a `python -m` entry point: import it on first use, not with the
    # package, so that running it as __main__ does not find it already imported.
    if name in _EVALUATE:
        from lt_sac import evaluate

        return getattr(evaluate, name)
    raise AttributeError(f"module 'lt_sac' has no attribute {name!r}")

__all__ = ["AdamState", "Agent", "Hyper", "PRESETS", "ReplayBuffer", "SACParams", "TrainConfig",
           "TrainState", "Trainer", "adam_init", "adam_update", "convergence_episode",
           "fusion_agent", "fusion_weights", "gaussian_agent", "load_pretrained", "make_config",
           "make_train", "make_trainer", "replay_init", "replay_insert", "replay_sample",
           "sac_update", "spl", "uem", "wilson_interval", *_EVALUATE]
