"""A learnability curriculum over the layouts of a training pool (as "No Regrets" / SFL for JaxNav).

Per layout the trainer keeps decayed counts of finished episodes and of successes
(``SceneCounts``, in ``TrainState``); the success estimate is ``p = (successes + 1) / (attempts +
2)`` (a uniform prior, so an unseen layout reads p = 0.5) and its learnability ``p (1 - p)``: high
for layouts the policy solves about half the time, low for those it always or never solves.
Resets draw layout s with probability

    P(s) = (1 - mix) * learnability(s) / sum(learnability) + mix / S

(``mix`` keeps every layout in play, so the counts of solved and unsolved ones stay current).
Counts decay by ``decay`` per iteration: an effective memory of 1 / (1 - decay) iterations, so
the estimates follow the policy as it learns.
"""
from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp

CURRICULA = ("uniform", "learnability")


class SceneCounts(NamedTuple):
    """Decayed per-layout counts (S,) of finished training episodes and of successes."""

    attempts: jnp.ndarray
    successes: jnp.ndarray


def init_counts(n_scenes: int) -> SceneCounts:
    return SceneCounts(jnp.zeros(n_scenes), jnp.zeros(n_scenes))


def update_counts(counts: SceneCounts, done: jnp.ndarray, scene: jnp.ndarray,
                  success: jnp.ndarray, decay: float) -> SceneCounts:
    """``counts`` decayed once and then credited with the episodes that ended this step: ``done``,
    ``success`` (envs,) in {0, 1}, ``scene`` (envs,) int the layout each ended in."""
    n = counts.attempts.shape[0]
    hits = (scene[:, None] == jnp.arange(n)[None, :]).astype(jnp.float32)  # (envs, S)
    return SceneCounts(decay * counts.attempts + done @ hits,
                       decay * counts.successes + (done * success) @ hits)


def learnability(counts: SceneCounts) -> jnp.ndarray:
    """p (1 - p) per layout, p = (successes + 1) / (attempts + 2)."""
    p = (counts.successes + 1.0) / (counts.attempts + 2.0)
    return p * (1.0 - p)


def scene_probabilities(counts: SceneCounts, mix: float) -> jnp.ndarray:
    """(S,) the probability a reset draws each layout."""
    score = learnability(counts)
    n = score.shape[0]
    return (1.0 - mix) * score / jnp.sum(score) + mix / n
