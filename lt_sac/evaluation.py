"""Evaluation of run folders: the success and path-length tests, SPL, E_s and the UEM (paper Sec. 4.4).

- Success test: N trials (default 100) of the deterministic policy (``lt_sac.rollout.run_trials``),
  random starts and goals; outcome rates with Wilson 95% intervals and the mean return.
- Path-length test (Figure 8): the same with the scene's fixed start and goal
  (``fixed_start=True, fixed_goal=True``); mean path length of the successful trials.
- Beyond the paper: SPL against the shortest grid path on the robot-inflated free space (minus the
  goal radius), time to goal, minimum clearance, smoothness (sum of |w_t - w_(t-1)|, rad/s).
- UEM (``lt_sac.scoring.uem``) per run from S (success test), L (``path_length``), R (the mean
  training return over the last 10% of chunks, the level the paper's curves converge to) and E_s
  (``lt_sac.scoring.convergence_episode`` on the run's metrics).

L, one rule for the table's column and the UEM: the path test's mean path length over its
successful trials; when the path test was not run or none of its trials succeeded, the success
test's; NaN (and so UEM NaN) when neither has a success.
"""
from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any, Optional, Sequence

import jax
import numpy as np

from envs.config import OUTCOMES, SUCCESS
from envs.geodesic import shortest_path_lengths
from lt_sac.checkpoint import load_checkpoint, read_meta
from lt_sac.runfolder import CHECKPOINT, read_config, read_metrics, training_curve
from lt_sac.scoring import convergence_episode, spl, uem, wilson_interval
from lt_sac.sweep import Sweep
from lt_sac.trainer import TrainState

OUTCOME_NAMES = OUTCOMES[1:]
"""The outcomes that end an episode (codes 1..5), the rates of every report."""
FIXED_ENDS = (("fixed_start", True), ("fixed_goal", True))
"""Env options of the path-length test."""


def outcome_rates(outcome: np.ndarray) -> dict[str, float]:
    """Fraction of trials (last axis) per outcome name (``OUTCOME_NAMES``)."""
    outcome = np.asarray(outcome)
    n = outcome.shape[-1]
    return {name: float(np.sum(outcome == OUTCOMES.index(name))) / n for name in OUTCOME_NAMES}


def summarize_trials(result: dict[str, np.ndarray], dt: float = 0.2,
                     shortest: Optional[np.ndarray] = None) -> dict[str, Any]:
    """Statistics of one run's trials (arrays (trials,)): rates with Wilson intervals, mean
    return, and, over successful trials, path length (m), time to goal (s), clearance (m),
    smoothness (rad/s); SPL when ``shortest`` path lengths (m) are given."""
    outcome = np.asarray(result["outcome"])
    n = len(outcome)
    out: dict[str, Any] = {"trials": n}
    for name in OUTCOME_NAMES:
        k = int((outcome == OUTCOMES.index(name)).sum())
        out[name] = k / n
        out[f"{name}_ci95"] = list(wilson_interval(k, n))
    ok = outcome == SUCCESS
    out["mean_return"] = float(np.mean(result["return"]))

    def over_success(x):
        return float(np.mean(np.asarray(x)[ok])) if ok.any() else float("nan")

    out["path_length"] = over_success(result["path_length"])
    out["time_to_goal"] = over_success(np.asarray(result["length"]) * dt)
    out["min_clearance"] = over_success(result["min_clearance"])
    out["smoothness"] = over_success(result["smoothness"])
    if shortest is not None:
        out["spl"] = spl(ok, shortest, result["path_length"])
    return out


def sweep_summary(result: dict[str, np.ndarray], dt: float) -> dict[str, list]:
    """Per-run success-test statistics of a sweep's trials (leading axis over runs), each a flat
    list over runs, keys prefixed ``eval_`` (intervals as ``_low`` / ``_high``), as metrics lines
    and summary.json hold them."""
    per_run = [summarize_trials({k: v[i] for k, v in result.items()}, dt)
               for i in range(len(result["outcome"]))]
    out = {}
    for k in per_run[0]:
        if k.endswith("_ci95"):
            out[f"eval_{k}_low"] = [r[k][0] for r in per_run]
            out[f"eval_{k}_high"] = [r[k][1] for r in per_run]
        elif k != "trials":
            out[f"eval_{k}"] = [r[k] for r in per_run]
    return out


def final_return(episodes: np.ndarray, returns: np.ndarray, tail: float = 0.1) -> float:
    """Mean episode return over the last ``tail`` of a run's chunks."""
    n = max(1, int(np.ceil(tail * len(episodes))))
    return float(returns[-n:].sum() / max(episodes[-n:].sum(), 1.0))


def path_length(run: dict) -> float:
    """L of one run of an ``evaluate_run`` report (the rule of the module docstring); a report
    read back from its strict JSON file holds None where it held NaN."""
    path = (run.get("path_test") or {}).get("path_length")
    return path if path is not None and np.isfinite(path) else run["success_test"]["path_length"]


def load_run(run_dir: str | Path, trials: int = 100, env: tuple = (),
             compiled: Optional[Sweep] = None) -> tuple[Sweep, TrainState]:
    """The compiled evaluation (``trials`` per run; extra env options ``env``) and the
    checkpointed state of the sweep in ``run_dir``; ``compiled`` is reused when it was built for
    the same config and runs (e.g. the sweep that has just trained them)."""
    saved = read_config(run_dir)
    read_meta(Path(run_dir) / CHECKPOINT)  # a missing or corrupt checkpoint fails before compiling
    config = dataclasses.replace(saved.config, eval_trials=trials,
                                 env=tuple(saved.config.env) + tuple(env))
    if compiled is None or not compiled.matches(config, saved.runs):
        compiled = Sweep(config, saved.runs)
        compiled.compile(training=False)
    state, _ = load_checkpoint(Path(run_dir) / CHECKPOINT, compiled.template)
    return compiled, compiled.place(state)


def shortest_paths(env: Any, start: np.ndarray, goal: np.ndarray) -> Optional[np.ndarray]:
    """Shortest robot paths (m, minus the goal radius) from ``start`` to ``goal`` (trials, 2) in
    a one-scene ``NavEnv``; None for other envs."""
    if not hasattr(env, "scenes") or env.pairs.shape[0] != 1:
        return None
    scene = jax.tree_util.tree_map(lambda x: np.asarray(x[0]), env.scenes)
    lengths = shortest_path_lengths(scene, start, goal, env.config.robot_radius)
    return np.maximum(lengths - env.config.goal_radius, 0.0)


def evaluate_run(run_dir: str | Path, trials: int = 100, seed: int = 12345,
                 path_test: bool = True, compiled: Optional[Sweep] = None) -> dict[str, Any]:
    """The report (JSON data) of every run of ``run_dir``: success test, path-length test (None
    unless ``path_test``), SPL, E_s, final return and UEM. ``compiled`` as in ``load_run``.
    Raises ValueError naming the file when the folder has no config or checkpoint, or they are
    corrupt."""
    saved = read_config(run_dir)
    lines = read_metrics(run_dir)
    success_sweep, state = load_run(run_dir, trials, compiled=compiled)
    success = success_sweep.evaluate(state, seed)
    path = None
    if path_test:
        path_sweep, path_state = load_run(run_dir, trials, env=FIXED_ENDS)
        path = path_sweep.evaluate(path_state, seed)
    env, dt = success_sweep.trainer.env, success_sweep.dt
    report: dict[str, Any] = {"run_dir": str(run_dir), "scenario": saved.config.scenario,
                              "algo": saved.config.algo, "runs": []}
    for i, r in enumerate(saved.runs):
        trial = {k: v[i] for k, v in success.items()}
        shortest = shortest_paths(env, trial["start"], trial["goal"]) if "start" in trial else None
        run: dict[str, Any] = {
            **r, "success_test": summarize_trials(trial, dt, shortest),
            "path_test": summarize_trials({k: v[i] for k, v in path.items()}, dt) if path else None}
        episodes, successes, returns = training_curve(lines, i) if lines else (np.zeros(0),) * 3
        run["convergence_episode"], run["converged"] = convergence_episode(episodes, successes)
        run["final_return"] = final_return(episodes, returns) if len(episodes) else float("nan")
        length, ret = path_length(run), run["final_return"]
        run["uem"] = uem(run["success_test"]["success"], length, ret, run["convergence_episode"]) \
            if np.isfinite(length) and np.isfinite(ret) else float("nan")
        report["runs"].append(run)
    return report


def table_rows(reports: Sequence[dict]) -> list[dict[str, Any]]:
    """Table-4 style rows (mean over a folder's runs): scenario, algorithm, S, L, E_s, R, UEM, SPL."""
    rows = []
    for rep in reports:
        runs = rep["runs"]

        def mean(f):
            vals = np.array([f(r) for r in runs], float)
            return float(np.nanmean(vals)) if np.isfinite(vals).any() else float("nan")

        rows.append({"scenario": rep["scenario"], "algo": rep["algo"], "runs": len(runs),
                     "S": mean(lambda r: r["success_test"]["success"]),
                     "L": mean(path_length),
                     "E_s": mean(lambda r: r["convergence_episode"]),
                     "R": mean(lambda r: r["final_return"]),
                     "UEM": mean(lambda r: r["uem"]),
                     "SPL": mean(lambda r: r["success_test"].get("spl", float("nan")))})
    return rows


TABLE_NOTE = ("L: the path test's mean path length over its successful trials, or the success "
              "test's when the path test has none (lt_sac.evaluation.path_length); the UEM uses "
              "the same L.")


def markdown_table(rows: Sequence[dict]) -> str:
    """``table_rows`` as a Markdown table, with the note on L below it."""
    head = ["scenario", "algo", "runs", "S", "L", "E_s", "R", "UEM", "SPL"]
    fmt = {"S": "{:.2f}", "L": "{:.2f}", "E_s": "{:.0f}", "R": "{:.2f}", "UEM": "{:.3f}", "SPL": "{:.2f}"}
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for row in rows:
        lines.append("| " + " | ".join(fmt.get(h, "{}").format(row[h]) for h in head) + " |")
    return "\n".join(lines) + f"\n\n{TABLE_NOTE}"
