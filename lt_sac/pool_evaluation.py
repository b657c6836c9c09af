"""A run's policies on a pool of layouts they never trained on: success per layout, mean and CVaR.

``evaluate_pool(run_dir, scenario, env)`` applies every run's deterministic policy (the
checkpoint, read with the run's own shapes) to ``scenario`` made with the run's env options and
``env`` on top (e.g. ``layout_seed`` of a held-out ``random`` pool, another ``worlds`` family,
``randomize``): ``trials_per_layout`` trials in every layout of the pool (``NavEnv.reset_in``).
Per run it reports the success rate with its Wilson 95% interval over all trials, the success of
each layout, and the CVaR at ``alpha`` (the mean success of the worst ``ceil(alpha S)`` layouts)
with a 95% percentile-bootstrap interval over layouts; across runs, mean and Student-t 95%
half-width of both. The arenas (a)-(f) are pools of one layout: there CVaR is the success itself.
"""
from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any, Optional

import jax
import jax.numpy as jnp
import numpy as np

import envs
from envs.config import OUTCOMES, SUCCESS
from lt_sac.checkpoint import load_checkpoint
from lt_sac.rollout import Policy, run_trials
from lt_sac.runfolder import CHECKPOINT, read_config
from lt_sac.scoring import cvar, mean_ci95, wilson_interval
from lt_sac.sweep import Sweep
from lt_sac.trainer import policy_params

BOOTSTRAP = 1000


def bootstrap_cvar(per_layout: np.ndarray, alpha: float, seed: int = 0) -> tuple[float, float]:
    """95% percentile-bootstrap interval of ``cvar(per_layout, alpha)`` over resampled layouts."""
    rng = np.random.default_rng(seed)
    n = len(per_layout)
    draws = [cvar(per_layout[rng.integers(0, n, n)], alpha) for _ in range(BOOTSTRAP)]
    return float(np.percentile(draws, 2.5)), float(np.percentile(draws, 97.5))


def run_summary(outcome: np.ndarray, scene_id: np.ndarray, n_scenes: int,
                alpha: float) -> dict[str, Any]:
    """One run's pool statistics from its trials' ``outcome`` and ``scene_id`` (trials,)."""
    ok = outcome == SUCCESS
    per_layout = np.array([ok[scene_id == s].mean() for s in range(n_scenes)])
    out: dict[str, Any] = {"success": float(ok.mean()),
                           "success_ci95": list(wilson_interval(int(ok.sum()), len(ok))),
                           "cvar": cvar(per_layout, alpha),
                           "cvar_ci95": list(bootstrap_cvar(per_layout, alpha)),
                           "per_layout": per_layout.tolist()}
    for code, name in enumerate(OUTCOMES[2:], start=2):
        out[name] = float(np.mean(outcome == code))
    return out


def evaluate_pool(run_dir: str | Path, scenario: str, env: tuple = (), trials_per_layout: int = 10,
                  seed: int = 4321, alpha: float = 0.1,
                  trained: Optional[Sweep] = None) -> dict[str, Any]:
    """The pool report (JSON data) of every run of ``run_dir`` on ``scenario`` with extra env
    options ``env`` ((name, value), ...). ``trained``: the run's compiled sweep, when at hand.
    Raises ValueError when the pool's observation does not fit the policies."""
    if trials_per_layout < 1:
        raise ValueError(f"trials_per_layout = {trials_per_layout} must be >= 1")
    saved = read_config(run_dir)
    trained = trained or Sweep(saved.config, saved.runs)
    state, _ = load_checkpoint(Path(run_dir) / CHECKPOINT, trained.template)
    params, hyper = policy_params(state), trained.hyper
    pool_config = dataclasses.replace(saved.config, scenario=scenario, curriculum="uniform",
                                      env=tuple(saved.config.env) + tuple(env))
    pool = envs.make(scenario, **pool_config.env_options())
    if pool.observation_size != trained.trainer.env.observation_size:
        raise ValueError(f"pool {scenario!r} with {dict(env)} observes {pool.observation_size} "
                         f"values; the policies of {run_dir} take "
                         f"{trained.trainer.env.observation_size}")
    n_scenes = int(pool.pairs.shape[0])
    ids = jnp.repeat(jnp.arange(n_scenes), trials_per_layout)
    act = trained.trainer.act

    def trials(p, h):
        return run_trials(pool, Policy(act, p, h), jax.random.PRNGKey(seed), trials=len(ids),
                          scene_ids=ids)

    result = jax.device_get(jax.jit(jax.vmap(trials))(params, hyper))
    runs = [run_summary(np.asarray(result["outcome"][i]), np.asarray(result["scene_id"][i]),
                        n_scenes, alpha) for i in range(len(saved.runs))]
    report: dict[str, Any] = {"run_dir": str(run_dir), "scenario": scenario,
                              "env": [list(kv) for kv in env], "layouts": n_scenes,
                              "trials_per_layout": trials_per_layout, "alpha": alpha,
                              "seed": seed, "runs": runs}
    for key in ("success", "cvar"):
        report[key], report[f"{key}_ci95"] = mean_ci95([r[key] for r in runs])
    return report
