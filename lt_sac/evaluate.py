"""Evaluation: tests of a deterministic policy, UEM scoring of run folders, and the CLI
``python -m lt_sac.evaluate RUN_DIR [RUN_DIR ...] [--trials N] [--record FILE.mcap] [--plot DIR]``
(``--record`` writes a few deterministic episodes of the first run to MCAP; ``--plot`` writes
training curves, UEM bars and, with ``--record``, the recorded trajectories).

- Success test: N trials (default 100), each one env reset with its own key (random start and
  goal), stepped with the deterministic action until its first episode ends (goal, collision,
  stagnation or the 500-step limit); outcome rates with Wilson 95% intervals and the mean return.
- Path-length test (Figure 8): the same with the scene's fixed start and fixed goal
  (``fixed_start=True, fixed_goal=True``); mean path length of the successful trials.
- Beyond the paper: SPL against the shortest grid path on the robot-inflated free space (minus the
  goal radius), time to goal, minimum clearance, smoothness (sum of |w_t - w_{t-1}|, rad/s).
- UEM (``lt_sac.scoring.uem``) per run from S (success test), L (path-length test), R (the mean
  training return over the last 10% of chunks, the level the paper's curves converge to) and E_s
  (``lt_sac.scoring.convergence_episode`` on the run's metrics).
``run_trials`` is jittable and vmappable over a sweep's parameters.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path
from typing import Any, Callable, Optional, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from brax.envs.base import Env

from lt_sac.scoring import convergence_episode, spl, uem, wilson_interval
from lt_sac.trainer import OUTCOME_NAMES


def run_trials(env: Env, act: Callable, actor_params: Any, hyper: Any, key: jax.Array,
               trials: int, max_steps: int) -> dict[str, jnp.ndarray]:
    """Per-trial (trials,) ``outcome`` (envs.OUTCOMES code; 0 if still running at ``max_steps``),
    ``return``, ``length`` (steps), ``path_length`` (m), ``min_clearance`` (m), ``smoothness``
    (sum |dw|, rad/s) and ``start``, ``goal`` (trials, 2) when the env exposes them."""
    state = jax.vmap(env.reset)(jax.random.split(key, trials))
    zeros = jnp.zeros(trials)
    sim = state.pipeline_state
    ends = {"start": sim.pose[:, :2], "goal": sim.goal} if hasattr(sim, "goal") else {}
    carry0 = (state, jnp.ones(trials, bool), jnp.zeros(trials, jnp.int32), zeros, zeros, zeros,
              jnp.full(trials, jnp.inf), zeros, zeros)

    def step(carry, _):
        state, active, outcome, ret, length, path, clear, smooth, prev_w = carry
        nxt = jax.vmap(env.step)(state, act(actor_params, state.obs, hyper))
        live = active.astype(jnp.float32)
        get = lambda name, default: nxt.metrics.get(name, default)
        w = get("angular_velocity", zeros)
        ret, length = ret + live * nxt.reward, length + live
        path = path + live * get("step_length", zeros)
        clear = jnp.where(active, jnp.minimum(clear, get("clearance", clear)), clear)
        smooth = smooth + live * jnp.abs(w - prev_w)
        ended = active & (nxt.done > 0)
        outcome = jnp.where(ended, nxt.info.get("outcome", jnp.ones(trials, jnp.int32)), outcome)
        return (nxt, active & ~ended, outcome, ret, length, path, clear, smooth, w), None

    carry, _ = jax.lax.scan(step, carry0, None, max_steps)
    _, _, outcome, ret, length, path, clear, smooth, _ = carry
    return {"outcome": outcome, "return": ret, "length": length, "path_length": path,
            "min_clearance": clear, "smoothness": smooth, **ends}


def outcome_rates(outcome: jnp.ndarray) -> dict[str, float]:
    """Fraction of trials per outcome name (``OUTCOME_NAMES``)."""
    n = outcome.shape[-1]
    return {name: float(jnp.sum(outcome == code)) / n for code, name in enumerate(OUTCOME_NAMES, 1)}


def summarize_trials(result: dict[str, np.ndarray], dt: float = 0.2,
                     shortest: Optional[np.ndarray] = None) -> dict[str, Any]:
    """Statistics of one run's trials (arrays (trials,)): rates with Wilson intervals, mean
    return, and, over successful trials, path length, time to goal, clearance, smoothness; SPL
    when ``shortest`` path lengths are given."""
    outcome = np.asarray(result["outcome"])
    n = len(outcome)
    out: dict[str, Any] = {"trials": n}
    for code, name in enumerate(OUTCOME_NAMES, 1):
        k = int((outcome == code).sum())
        out[name] = k / n
        out[f"{name}_ci95"] = list(wilson_interval(k, n))
    ok = outcome == 1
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


def training_curve(lines: Sequence[dict], run: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per chunk, (episodes, successes, return sum) of run ``run`` from metrics.jsonl lines."""
    def col(key):
        return np.array([np.atleast_1d(x.get(key, 0.0))[run] for x in lines], float)

    return col("episodes"), col("success"), col("return_sum")


def final_return(episodes: np.ndarray, returns: np.ndarray, tail: float = 0.1) -> float:
    n = max(1, int(np.ceil(tail * len(episodes))))
    return float(returns[-n:].sum() / max(episodes[-n:].sum(), 1.0))


def evaluate_run(run_dir: str | Path, trials: int = 100, seed: int = 12345,
                 path_test: bool = True) -> dict[str, Any]:
    """Success test, path-length test (unless ``path_test`` is False: then ``path_test`` is None
    and L is the success test's mean path length), SPL and UEM for every run of ``run_dir``.

    Raises ValueError naming the file when the folder has no config or checkpoint, or they are
    corrupt."""
    from envs.freespace import shortest_path_lengths
    from lt_sac.checkpoint import load_checkpoint
    from lt_sac.config import TrainConfig
    from lt_sac.train import CHECKPOINT, CONFIG, METRICS, Run

    run_dir = Path(run_dir)
    if not (run_dir / CONFIG).is_file():
        raise ValueError(f"{run_dir / CONFIG} does not exist: not a run folder")
    try:
        saved = json.loads((run_dir / CONFIG).read_text())
        config = TrainConfig.from_dict(saved["config"])
    except (json.JSONDecodeError, KeyError, TypeError) as e:
        raise ValueError(f"{run_dir / CONFIG} is corrupt: {e}") from None
    runs = saved["runs"]
    config = dataclasses.replace(config, eval_trials=trials)
    lines = [json.loads(x) for x in (run_dir / METRICS).read_text().splitlines() if x.strip()] \
        if (run_dir / METRICS).is_file() else []

    report: dict[str, Any] = {"run_dir": str(run_dir), "scenario": config.scenario,
                              "algo": config.algo, "runs": []}
    tests = {}
    fixed = (("fixed_start", True), ("fixed_goal", True))
    for test, extra in (("success", ()),) + ((("path", fixed),) if path_test else ()):
        cfg = dataclasses.replace(config, env=tuple(config.env) + extra)
        run = Run.evaluator(cfg, runs)
        state, _ = load_checkpoint(run_dir / CHECKPOINT, run.template)
        state = jax.device_put(state, run.sharding)
        tests[test] = (run, run.evaluate(state, seed), state)
    env = tests["success"][0].trainer.env
    dt = env.config.dt if hasattr(env, "config") else 1.0
    for i, r in enumerate(runs):
        per = {k: v[i] for k, v in tests["success"][1].items()}
        shortest = None
        if "start" in per and hasattr(env, "scenes"):
            scene = jax.tree_util.tree_map(lambda x: np.asarray(x[0]), env.scenes)
            if env.pairs.shape[0] == 1:
                shortest = np.maximum(shortest_path_lengths(
                    scene, per["start"], per["goal"], env.config.robot_radius)
                    - env.config.goal_radius, 0.0)
        success = summarize_trials(per, dt, shortest)
        path = summarize_trials({k: v[i] for k, v in tests["path"][1].items()}, dt) \
            if path_test else None
        episodes, successes, returns = training_curve(lines, i) if lines else (np.zeros(0),) * 3
        e_s, converged = convergence_episode(episodes, successes)
        ret = final_return(episodes, returns) if len(episodes) else float("nan")
        length = path["path_length"] if path and np.isfinite(path["path_length"]) \
            else success["path_length"]
        score = uem(success["success"], length, ret, e_s) if np.isfinite(length) and np.isfinite(ret) \
            else float("nan")
        report["runs"].append({**r, "success_test": success, "path_test": path,
                               "convergence_episode": e_s, "converged": converged,
                               "final_return": ret, "uem": score})
    report["_success_run"] = tests["success"][0], tests["success"][2]
    return report


def record_policy(trainer: Any, params: Any, hyper: Any, path: str | Path, episodes: int = 3,
                  run_index: int = 0, seed: int = 777) -> dict[str, np.ndarray]:
    """Record ``episodes`` deterministic episodes of run ``run_index`` of a sweep (``params`` and
    ``hyper`` with a leading sweep axis) to the MCAP file ``path``; returns the rollout arrays."""
    from lt_sac.recording import record_rollout

    pick = lambda tree: jax.tree_util.tree_map(lambda x: jnp.asarray(x)[run_index], tree)
    return record_rollout(trainer.env, trainer.agent.act, pick(params.actor), pick(hyper),
                          jax.random.PRNGKey(seed), episodes, path)


def episode_paths(data: dict[str, np.ndarray]) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Per recorded episode of a rollout (``recording.rollout``), its poses (T, 3) and its goal."""
    episodes = np.unique(data["episode"])
    return ([data["pose"][data["episode"] == e] for e in episodes],
            [data["goal"][data["episode"] == e][0] for e in episodes])


def plot_rollout(trainer: Any, data: dict[str, np.ndarray], path: str | Path) -> Path:
    """Figure 8: the recorded episodes' paths over the arena."""
    from lt_sac.plots import plot_trajectories

    poses, goals = episode_paths(data)
    return plot_trajectories(trainer.env, poses, path, goals)


def run_path_length(run: dict) -> float:
    """L of one run of an ``evaluate_run`` report: the path test's mean path length, or the
    success test's when the path test was not run."""
    return (run["path_test"] or run["success_test"])["path_length"]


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
                     "L": mean(run_path_length),
                     "E_s": mean(lambda r: r["convergence_episode"]),
                     "R": mean(lambda r: r["final_return"]),
                     "UEM": mean(lambda r: r["uem"]),
                     "SPL": mean(lambda r: r["success_test"].get("spl", float("nan")))})
    return rows


def markdown_table(rows: Sequence[dict]) -> str:
    head = ["scenario", "algo", "runs", "S", "L", "E_s", "R", "UEM", "SPL"]
    fmt = {"S": "{:.2f}", "L": "{:.2f}", "E_s": "{:.0f}", "R": "{:.2f}", "UEM": "{:.3f}", "SPL": "{:.2f}"}
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for row in rows:
        lines.append("| " + " | ".join(fmt.get(h, "{}").format(row[h]) for h in head) + " |")
    return "\n".join(lines)


def main(argv: Optional[Sequence[str]] = None) -> int:
    p = argparse.ArgumentParser(prog="python -m lt_sac.evaluate", description=__doc__.split("\n")[0])
    p.add_argument("run_dirs", nargs="+", metavar="RUN_DIR")
    p.add_argument("--trials", type=int, default=100, help="trials per test (default 100)")
    p.add_argument("--record", metavar="FILE.mcap", help="record a few episodes of the first run")
    p.add_argument("--plot", metavar="DIR", help="write figures (PNG) into DIR")
    p.add_argument("--json", metavar="FILE", help="write the report here (default: "
                                                  "RUN_DIR/evaluation.json for one folder)")
    args = p.parse_args(argv)
    if args.trials < 1:
        p.error(f"--trials {args.trials} must be >= 1")
    if args.plot:
        try:
            import matplotlib  # noqa: F401
        except ImportError:
            p.error("--plot needs matplotlib: pip install 'lt-sac[plot]'")
    for d in args.run_dirs:
        if not Path(d).is_dir():
            p.error(f"run folder {d} does not exist")
    try:
        reports = [evaluate_run(d, args.trials) for d in args.run_dirs]
    except ValueError as e:
        p.error(str(e))
    first_run, first_state = reports[0]["_success_run"]
    reports = [{k: v for k, v in r.items() if k != "_success_run"} for r in reports]
    rows = table_rows(reports)
    print(markdown_table(rows))
    out = Path(args.json) if args.json else Path(args.run_dirs[0]) / "evaluation.json"
    from lt_sac.checkpoint import write_atomic
    from lt_sac.train import strict_json

    write_atomic(out, (json.dumps(strict_json({"rows": rows, "reports": reports}), indent=2)
                       + "\n").encode())
    print(f"report: {out}")
    data = None
    if args.record:
        data = record_policy(first_run.trainer, first_state.params, first_run.hyper, args.record)
        print(f"recording: {args.record}")
    if args.plot:
        from lt_sac.plots import plot_training_curves, plot_uem_bars

        plot_training_curves(args.run_dirs, Path(args.plot) / "training_curves.png")
        plot_uem_bars(rows, Path(args.plot) / "uem.png")
        if data is not None:
            plot_rollout(first_run.trainer, data, Path(args.plot) / "trajectories.png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
