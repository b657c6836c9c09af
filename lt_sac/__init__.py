"""lt-sac's learner: pure-JAX SAC (our own Adam, replay buffer and tanh-Gaussian policy) trained
inside ``lax.scan``, with vmapped sweeps.

    from lt_sac import make_config, make_train
    state, metrics = jax.jit(make_train(make_config("fast", scenario="a")))(jax.random.PRNGKey(0))
"""
from lt_sac.adam import AdamState, adam_init, adam_update
from lt_sac.config import PRESETS, TrainConfig, make_config
from lt_sac.evaluate import outcome_rates, run_trials
from lt_sac.replay import ReplayBuffer, replay_init, replay_insert, replay_sample
from lt_sac.sac import Agent, Hyper, SACParams, gaussian_agent, sac_update
from lt_sac.trainer import TrainState, Trainer, make_train, make_trainer

__all__ = ["AdamState", "Agent", "Hyper", "PRESETS", "ReplayBuffer", "SACParams", "TrainConfig",
           "TrainState", "Trainer", "adam_init", "adam_update", "gaussian_agent", "make_config",
           "make_train", "make_trainer", "outcome_rates", "replay_init", "replay_insert",
           "replay_sample", "run_trials", "sac_update"]
