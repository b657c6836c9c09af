"""Learning speed: wall-clock (compile included) and env steps to 0.9 success, from scratch, and the
targets of issue 13 checked.

Every run is a fresh Python process (``--worker``), started one at a time, so that no run reuses
another's compiled code and no two runs share the CPU; the JAX persistent compilation cache is
switched off in the worker (``jax_enable_compilation_cache = False``, no cache dir; the CLI's
``LT_SAC_CACHE_DIR`` / ``~/.cache/lt_sac/jax`` cache is never enabled here), so "compile
included" means every compile of the run is paid inside its wall-clock.

A run: ``lt_sac.sweep.Sweep(config, runs)``, what ``python -m lt_sac.train`` runs: the training
chunk compiled ahead of time while ``init`` (compile, then the prefill) runs, the evaluation
compiled in the background; then chunks from a host loop until the run's wall-clock budget is
spent. After every chunk the deterministic policy is evaluated with ``Sweep.evaluate``
(``lt_sac.rollout.run_trials``, ``--eval-trials`` trials, 100 by default, eval key ``10_000 +
chunk`` as in ``lt_sac.train``); success = share of trials whose outcome is the goal. The clock
starts before the ``Sweep`` is built (imports excluded, reported apart) and includes the compiles
of init, chunk and evaluation, the prefill, every chunk and every evaluation; the training-only
seconds (chunks) are reported too. Env steps count the prefill (``learning_starts``) and every env
of every iteration (``num_envs`` per iteration); updates are ``chunk_iterations x
updates_per_iteration`` per chunk.

Runs (budgets are flags; ``--preset``, default ``recipe``, the learner of the committed
``learning_recipe.json`` and ``learning_hold_transfer.json``, picks the learner of the (a), (c) and
(f) runs; ``--preset prioritised`` measures the CLI's default, ``--preset fast`` the ``fast`` preset;
the transfer runs' FT-SAC needs ``recipe``: its critics are its source's; ``--set FIELD=VALUE``
and ``--env OPTION=VALUE`` change every run's learner as in ``python -m lt_sac.train``, checked
before the first run (``total_steps`` is 10^9 unless set: ``run_config``); ``--arenas f`` keeps
the (c)/(f) groups to one arena):

- (a), seeds 0, 1, 2 one at a time (``--first-seed`` N: N, N + 1, N + 2; likewise for the
  vmapped (a) seeds and the (c)/(f) seeds below, not for ``paper`` and ``transfer``), each a
  ``--budget-a`` (360 s) run: the time / env steps / updates at the first evaluation with success
  >= 0.9 and >= 0.95, and whether it held: the minimum eval success over the evaluations after that
  one (strict reading: with 100 trials a policy of true success 0.95 still scores below 0.9 in
  about one evaluation in ninety, one of 0.93 in one of eleven), the success pooled over all of
  them (thousands of trials), and the minimum over the evaluations after the first minute.
- (a), 8 seeds vmapped in one compile (a sweep of 8 runs, as ``--seeds 8``), one ``--budget-a``
  run: the same per seed (wall-clock of the shared run), and when all 8 had reached 0.9.
- (c) and (f), seeds 0-4 vmapped in one compile, a ``--budget-cf`` (120 s) run each: per seed the
  time to 0.9 and 0.95 and the success pooled over the evaluations of the run's last minute.
- (c) and (f), seeds 0-4 one at a time (``cf_seeds``), a ``--budget-cf`` run each: the same
  readings, each seed with the whole CPU, as one ``python -m lt_sac.train`` run has it.
- (a), ``paper`` preset (256 x 2, lr 1e-4, one env, reward as written), seed 0: best eval success
  within ``--budget-paper`` (300 s); its chunks are 5,000 iterations (``--paper-chunk``).
- transfer, for comparison: FT-SAC, the best transfer method on (c) and (f) with the recipe
  (experiments/results/recipe/table4.md), on (c) from an L-SAC source trained on (a) and on (f)
  from one trained on (d), seeds 0-4 vmapped, a ``--budget-cf`` run each, read as the (c) / (f)
  runs. Each source is one ``python -m lt_sac.train --algo l-sac`` run of ``--source-episodes``
  (1500, the paper's pretraining) in a fresh process before the timed run; its wall-clock is
  reported apart (``sources``), not in the transfer run's.

Targets (issue 13; ``TARGETS``), checked on the full budgets and printed with the measured
figure: (a) every seed at 0.9 within 12 s of wall-clock including the cold compile, and no
evaluation below 0.9 after the first minute of a 5-minute run; (c) and (f) every one of the 5
seeds at 0.95 within 60 s including compile, and pooled >= 0.97 over the last minute of the 120 s
run. Vmapped seeds share the CPU, so the (c) / (f) wall-clock of ``cf`` is that of all 5 together;
``cf_seeds`` gives each seed the machine alone.

A chunk that starts before the budget runs to its end, so runs end up to one chunk (plus its
evaluation) after the budget; every run does at least one chunk, even when compiling took the
whole budget. The machine's 1-min load average and the process's CPU share
(CPU-seconds per wall second) are recorded per run: other work on the CPUs slows every figure.

    /work/venv/bin/python benchmarks/learning.py            # full: ~60 min on 2 cores
    /work/venv/bin/python benchmarks/learning.py --quick    # tiny budgets, ~5 min (compiles dominate)
    /work/venv/bin/python benchmarks/learning.py --runs a_seeds,cf --budget-a 120 --preset fast

Output: a table and the targets on stdout, JSON at ``benchmarks/results/learning.json``
(``--out``), the per-chunk history of every run included.
"""
from __future__ import annotations

import argparse
import itertools
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from datetime import datetime, timezone
from pathlib import Path

from harness import git_commit, write_json  # benchmarks/ is on sys.path when run as a script

T_PROCESS = time.perf_counter()
ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

DEFAULT_OUT = ROOT / "benchmarks" / "results" / "learning.json"
THRESHOLD = 0.9
HIGH = 0.95
MINUTE = 60.0
RUN_GROUPS = ("a_seeds", "a_vmap", "cf", "cf_seeds", "paper", "transfer")
FULL = dict(budget_a=360.0, budget_cf=120.0, budget_paper=300.0, seeds=3, vmap_seeds=8,
            cf_seeds=5, eval_trials=100, paper_chunk=None, fast_chunk=None, source_episodes=1500)
QUICK = dict(budget_a=25.0, budget_cf=15.0, budget_paper=30.0, seeds=1, vmap_seeds=2,
             cf_seeds=2, eval_trials=20, paper_chunk=300, fast_chunk=200, source_episodes=30)
TRANSFER = dict(algo="ft-sac", source_algo="l-sac", sources=(("c", "a"), ("f", "d")))
"""The transfer runs: FT-SAC (best on (c) and (f) in experiments/results/recipe/table4.md) from
L-SAC sources, (target, source arena)."""
TARGETS = dict(a_wall_s_to_090=12.0, a_min_after_first_minute=0.9, cf_wall_s_to_095=60.0,
               cf_pooled_last_minute=0.97)
"""Issue 13's targets: (a) every seed at 0.9 within 12 s (cold compile included) and never below
0.9 after the first minute; (c), (f): every seed at 0.95 within 60 s, pooled >= 0.97 over the
last minute of the 120 s run."""


# ------------------------------------------------------------------------------------ worker
def worker(spec: dict) -> dict:
    """One run in this (fresh) process; ``spec`` from ``plan``."""
    # Lazy imports below: the worker times its own imports (import_s) and must turn the persistent
    # compilation cache off before jax compiles anything.
    import jax

    jax.config.update("jax_enable_compilation_cache", False)
    jax.config.update("jax_compilation_cache_dir", None)
    import numpy as np

    from envs.config import OUTCOMES
    from lt_sac.sweep import Sweep

    import_s = time.perf_counter() - T_PROCESS
    cfg = run_config(spec)
    n_seeds = spec["vmap_seeds"]
    budget = spec["budget_s"]
    load0, cpu0 = os.getloadavg()[0], time.process_time()
    t0 = time.perf_counter()

    runs = [{"seed": cfg.seed + i} for i in range(max(n_seeds, 1))]
    run = Sweep(cfg, runs)  # what python -m lt_sac.train compiles and runs
    tc = time.perf_counter()
    timed = {}

    def init():
        tp = time.perf_counter()
        state = run.start()
        timed["init_s"] = time.perf_counter() - tp
        return state

    state = run.compile(alongside=init)  # the chunk compile overlaps the init
    compile_s = time.perf_counter() - tc
    hyper = run.hyper

    env_steps = cfg.prefill_iterations * cfg.num_envs
    history, train_s, eval_s = [], 0.0, 0.0
    c = 0
    while c == 0 or time.perf_counter() - t0 < budget:  # at least one chunk
        tk = time.perf_counter()
        state, m = run.chunk(state, hyper)
        m = jax.tree_util.tree_map(np.asarray, m)  # blocks
        dt = time.perf_counter() - tk
        train_s += dt
        env_steps += cfg.steps_per_chunk
        te = time.perf_counter()
        outcome = run.evaluate(state, 10_000 + c)["outcome"]
        eval_s += time.perf_counter() - te
        outcome = outcome.reshape(-1, cfg.eval_trials)  # (seeds or 1, trials)
        success = (outcome == 1).mean(-1)
        finite = all(np.isfinite(m[k]).all() for k in ("critic_loss", "actor_loss"))
        row = dict(chunk=c, env_steps=env_steps,
                   updates=(c + 1) * cfg.chunk_iterations * cfg.updates_per_iteration,
                   wall_s=round(time.perf_counter() - t0, 3), train_s=round(train_s, 3),
                   chunk_s=round(dt, 3), eval_success=success.round(4).tolist(),
                   eval_outcomes={name: (outcome == code).mean(-1).round(4).tolist()
                                  for code, name in enumerate(OUTCOMES[1:], 1)},
                   train_episodes=np.asarray(m["episodes"]).reshape(-1).tolist(),
                   train_success=np.asarray(m.get("success", 0)).reshape(-1).tolist(),
                   finite=bool(finite))
        history.append(row)
        print(f"[{spec['name']}] chunk {c} env_steps {env_steps} wall {row['wall_s']:.1f}s "
              f"(chunk {dt:.2f}s) eval success {' '.join(f'{s:.2f}' for s in success)}",
              flush=True)
        c += 1
        if not finite:
            break
    wall = time.perf_counter() - t0
    return dict(spec=spec, import_s=import_s, compile_s=compile_s, init_s=timed["init_s"],
                train_s=train_s, eval_s=eval_s, wall_s=wall, chunks=c,
                env_steps=env_steps, updates_per_s=(c * cfg.chunk_iterations * cfg.updates_per_iteration
                                                    * max(n_seeds, 1) / train_s) if train_s else None,
                cpu_share=(time.process_time() - cpu0) / wall, loadavg_1min=[load0, os.getloadavg()[0]],
                config=cfg.to_dict(), history=history, summary=summarise(history, max(n_seeds, 1)))


def run_config(spec: dict):
    """The ``TrainConfig`` of the run ``spec`` (from ``plan``): its preset with ``--set`` and
    ``--env`` on top, its arena, seed and trials; ``total_steps`` 10^9 unless set (no end: runs
    stop by wall-clock; a set one places the end of ``lr_end``'s schedule)."""
    # lazy, as everywhere in this script: the worker times its imports and sets JAX's flags first
    from lt_sac.cli_options import option_pairs
    from lt_sac.config import make_config

    overrides = {"total_steps": 10 ** 9, **option_pairs(spec["set"], "--set"),
                 "scenario": spec["scenario"], "seed": spec["seed"],
                 "eval_trials": spec["eval_trials"],
                 "env": tuple(sorted(option_pairs(spec["env"], "--env").items()))}
    if spec.get("chunk_iterations"):
        overrides["chunk_iterations"] = spec["chunk_iterations"]
    if spec.get("pretrained"):
        overrides.update(algo=spec["algo"], pretrained=spec["pretrained"])
    return make_config(spec["preset"], **overrides)


def first_at(history: list, succ: list, threshold: float) -> dict:
    """Wall, training seconds, env steps and updates at the first evaluation >= ``threshold``
    (None each when it never came)."""
    first = next((j for j, x in enumerate(succ) if x >= threshold), None)
    return {k: history[first][k] if first is not None else None
            for k in ("wall_s", "train_s", "env_steps", "updates")}


def summarise(history: list, n: int) -> dict:
    """Per seed: the first evaluation at >= THRESHOLD and at >= HIGH (wall, training seconds,
    env steps, updates); the min success after the first at THRESHOLD and pooled over the
    evaluations after it; the min over the evaluations after the first minute; the success
    pooled over the evaluations of the run's last minute; best and final success. Plus when
    every seed had reached THRESHOLD."""
    per = []
    end = history[-1]["wall_s"] if history else 0.0
    for i in range(n):
        succ = [h["eval_success"][i] for h in history]
        first = next((j for j, s in enumerate(succ) if s >= THRESHOLD), None)
        rest = succ[first + 1:] if first is not None else []
        pooled = sum(rest) / len(rest) if rest else None
        later = [x for h, x in zip(history, succ) if h["wall_s"] >= MINUTE]
        last = [x for h, x in zip(history, succ) if h["wall_s"] >= end - MINUTE]
        to, high = first_at(history, succ, THRESHOLD), first_at(history, succ, HIGH)
        per.append(dict(
            seed_index=i, best_success=max(succ) if succ else None,
            final_success=succ[-1] if succ else None,
            reached=first is not None,
            wall_s_to_threshold=to["wall_s"], train_s_to_threshold=to["train_s"],
            env_steps_to_threshold=to["env_steps"], updates_to_threshold=to["updates"],
            reached_high=high["wall_s"] is not None, wall_s_to_high=high["wall_s"],
            env_steps_to_high=high["env_steps"], updates_to_high=high["updates"],
            evals_after=len(rest), min_success_after=min(rest) if rest else None,
            pooled_success_after=pooled,
            held=(min(rest) >= THRESHOLD) if rest else None,
            held_pooled=(pooled >= THRESHOLD) if rest else None,
            min_after_first_minute=min(later) if later else None,
            pooled_last_minute=sum(last) / len(last) if last else None,
            evals_last_minute=len(last)))
    out = dict(per_seed=per, threshold=THRESHOLD, high=HIGH)
    if per and all(p["reached"] for p in per):
        idx = max(next(j for j, h in enumerate(history) if h["eval_success"][i] >= THRESHOLD)
                  for i in range(n))
        out["all_reached_wall_s"] = history[idx]["wall_s"]
        out["all_reached_env_steps"] = history[idx]["env_steps"]
    return out


def targets(result: dict) -> list:
    """Each target of ``TARGETS`` that the runs of ``result`` measure: its name, the measured
    figure (the worst seed's), the bound, and whether every seed met it (None when a seed never
    got there)."""
    out = []

    def check(name, runs, reading, bound, higher_is_better):
        values = [reading(p) for r in runs for p in r["summary"]["per_seed"]]
        if not values:
            return
        missing = any(v is None for v in values)
        worst = None if missing else (min(values) if higher_is_better else max(values))
        met = False if missing else (worst >= bound if higher_is_better else worst <= bound)
        out.append(dict(target=name, worst_seed=worst, bound=bound, met=met,
                        seeds=len(values), runs=[r["spec"]["name"] for r in runs]))

    ok = [r for r in result["runs"] if "error" not in r]
    a_runs = [r for r in ok if r["spec"]["group"] == "a_seeds"]
    check("(a) s to 0.9, compile included", a_runs, lambda p: p["wall_s_to_threshold"],
          TARGETS["a_wall_s_to_090"], False)
    check("(a) min eval after the first minute", a_runs, lambda p: p["min_after_first_minute"],
          TARGETS["a_min_after_first_minute"], True)
    hows = {"cf": "", "cf_seeds": ", one seed at a time",
            "transfer": f", {TRANSFER['algo']} from its source"}
    for (group, how), arena in itertools.product(hows.items(), ("c", "f")):
        runs = [r for r in ok if r["spec"]["group"] == group and r["spec"]["scenario"] == arena]
        check(f"({arena}) s to 0.95, compile included{how}", runs, lambda p: p["wall_s_to_high"],
              TARGETS["cf_wall_s_to_095"], False)
        check(f"({arena}) pooled, last minute{how}", runs, lambda p: p["pooled_last_minute"],
              TARGETS["cf_pooled_last_minute"], True)
    return out


# ------------------------------------------------------------------------------------ parent
def plan(args) -> list:
    specs = []
    base = dict(eval_trials=args.eval_trials, set=args.set, env=args.env)
    if "a_seeds" in args.runs:
        for s in range(args.first_seed, args.first_seed + args.seeds):
            specs.append(dict(base, name=f"a-{args.preset}-seed{s}", group="a_seeds", scenario="a",
                              preset=args.preset, seed=s, vmap_seeds=0, budget_s=args.budget_a,
                              chunk_iterations=args.fast_chunk))
    if "a_vmap" in args.runs:
        specs.append(dict(base, name=f"a-{args.preset}-vmap{args.vmap_seeds}", group="a_vmap",
                          scenario="a", preset=args.preset, seed=args.first_seed,
                          vmap_seeds=args.vmap_seeds, budget_s=args.budget_a,
                          chunk_iterations=args.fast_chunk))
    if "cf" in args.runs:
        for sc in args.arenas:
            specs.append(dict(base, name=f"{sc}-{args.preset}-vmap{args.cf_seeds}", group="cf",
                              scenario=sc, preset=args.preset, seed=args.first_seed,
                              vmap_seeds=args.cf_seeds, budget_s=args.budget_cf,
                              chunk_iterations=args.fast_chunk))
    if "cf_seeds" in args.runs:
        for sc in args.arenas:
            for s in range(args.first_seed, args.first_seed + args.cf_seeds):
                specs.append(dict(base, name=f"{sc}-{args.preset}-seed{s}", group="cf_seeds",
                                  scenario=sc, preset=args.preset, seed=s, vmap_seeds=0,
                                  budget_s=args.budget_cf, chunk_iterations=args.fast_chunk))
    if "paper" in args.runs:
        specs.append(dict(base, name="a-paper-seed0", group="paper", scenario="a", preset="paper",
                          seed=0, vmap_seeds=0, budget_s=args.budget_paper,
                          chunk_iterations=args.paper_chunk))
    if "transfer" in args.runs:
        for sc, source in [x for x in TRANSFER["sources"] if x[0] in args.arenas]:
            specs.append(dict(base, name=f"{sc}-{TRANSFER['algo']}-vmap{args.cf_seeds}",
                              group="transfer", scenario=sc, preset=args.preset, seed=0,
                              vmap_seeds=args.cf_seeds, budget_s=args.budget_cf,
                              chunk_iterations=args.fast_chunk, algo=TRANSFER["algo"],
                              source=source))
    return specs


def train_source(arena: str, args, folder: Path) -> dict:
    """One ``python -m lt_sac.train`` source run (``TRANSFER['source_algo']`` on ``arena``, seed
    0, ``--source-episodes`` episodes, the compilation cache off) into ``folder``; its wall-clock
    with the process start."""
    cmd = [sys.executable, "-m", "lt_sac.train", "--scenario", arena, "--algo",
           TRANSFER["source_algo"], "--preset", args.preset, "--episodes", str(args.source_episodes),
           "--steps", str(100 * args.source_episodes), "--out", str(folder), "--no-cache", "--quiet"]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"source run {' '.join(cmd)} failed:\n{proc.stderr[-2000:]}")
    return dict(scenario=arena, algo=TRANSFER["source_algo"], episodes=args.source_episodes,
                process_s=round(time.perf_counter() - t0, 3), command=" ".join(cmd[1:]))


def launch(spec: dict) -> dict:
    with tempfile.TemporaryDirectory(prefix="lt_sac_learning_") as tmp:
        out = Path(tmp) / "result.json"
        env = dict(os.environ)
        env.pop("JAX_COMPILATION_CACHE_DIR", None)
        cmd = [sys.executable, str(Path(__file__).resolve()), "--worker", json.dumps(spec),
               "--worker-out", str(out)]
        t0 = time.perf_counter()
        proc = subprocess.run(cmd, env=env, stdout=None, stderr=subprocess.PIPE, text=True)
        elapsed = time.perf_counter() - t0
        if proc.returncode != 0 or not out.is_file():
            tail = "\n".join(l for l in proc.stderr.splitlines() if "warp" not in l)[-3000:]
            print(tail, file=sys.stderr, flush=True)
            return dict(spec=spec, error=f"worker exited with status {proc.returncode}",
                        stderr_tail=tail, process_s=elapsed)
        res = json.loads(out.read_text())
        res["process_s"] = elapsed
        return res


def print_report(result: dict) -> None:
    m = result["meta"]
    print()
    print(f"learning from scratch; jax {m['jax']} on {m['device']} ({m['cpu_count']} CPUs); "
          f"success = deterministic eval, {m['eval_trials']} trials after every chunk; persistent "
          f"compilation cache off; wall = from building the run (lt_sac.sweep.Sweep), compile included")
    head = (f"{'run':<16} {'seed':>4} | {'t->0.9':>7} {'train':>6} {'steps->0.9':>10} {'upd->0.9':>8} "
            f"| {'min after':>9} {'pooled':>6} {'#ev':>3} {'best':>5} {'final':>5} | {'compile':>7} {'wall':>6} "
            f"{'upd/s':>6} {'cpu':>4} {'load':>9}")
    print(head)
    print("-" * len(head))
    for r in result["runs"]:
        name = r["spec"]["name"]
        if "error" in r:
            print(f"{name:<16}      | error: {r['error']}")
            continue
        seeds = r["summary"]["per_seed"]
        for i, p in enumerate(seeds):
            seed = r["spec"]["seed"] + i
            reach = p["reached"]
            cells = (f"{p['wall_s_to_threshold']:6.1f}s {p['train_s_to_threshold']:5.1f}s "
                     f"{p['env_steps_to_threshold']:>10,} {p['updates_to_threshold']:>8,}") if reach \
                else f"{'never':>7} {'-':>6} {'-':>10} {'-':>8}"
            after = "-" if p["min_success_after"] is None else f"{p['min_success_after']:.2f}"
            pooled = "-" if p.get("pooled_success_after") is None else f"{p['pooled_success_after']:.3f}"
            ups = "-" if r["updates_per_s"] is None else f"{r['updates_per_s']:.0f}"
            tail = (f"{r['compile_s']:6.1f}s {r['wall_s']:5.0f}s {ups:>6} "
                    f"{r['cpu_share']:4.2f} {r['loadavg_1min'][0]:4.1f}-{r['loadavg_1min'][1]:<4.1f}") \
                if i == 0 else ""
            print(f"{name if i == 0 else '':<16} {seed:>4} | {cells} | {after:>9} {pooled:>6} {p['evals_after']:>3} "
                  f"{p['best_success']:5.2f} {p['final_success']:5.2f} | {tail}")
        if "all_reached_wall_s" in r["summary"] and len(seeds) > 1:
            print(f"{'':<16}  all | {r['summary']['all_reached_wall_s']:6.1f}s (all {len(seeds)} seeds "
                  f">= 0.9, {r['summary']['all_reached_env_steps']:,} env steps each)")
    print()
    print("t->0.9: wall-clock from building the run to the first eval >= 0.9 (compile, prefill, chunks "
          "and evals included); train: chunk seconds only; min after: lowest eval success over "
          "the later evals (#ev) of the run; pooled: their mean; upd/s: updates (all vmapped seeds) per training second;"
          " cpu: CPU-seconds per wall second; load: 1-min load average at start-end")
    for src in result.get("sources", []):
        print(f"source: {src['algo']} on ({src['scenario']}), {src['episodes']} episodes, "
              f"{src['process_s']:.0f} s (in no run's wall-clock)")
    if result.get("targets"):
        print()
        print("targets (issue 13; the worst seed's figure; full budgets only):")
        for t in result["targets"]:
            worst = "never" if t["worst_seed"] is None else f"{t['worst_seed']:.3f}"
            print(f"  {'met    ' if t['met'] else 'NOT met'} {t['target']:<40} {worst:>8} "
                  f"(bound {t['bound']}, {t['seeds']} seeds)")
    print(f"total wall {m['wall_s']:.0f} s; JSON: {m['out']}")


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true", help="tiny budgets (explicit flags override)")
    p.add_argument("--runs", default=",".join(RUN_GROUPS),
                   help=f"groups to run, from {','.join(RUN_GROUPS)} (default all)")
    p.add_argument("--budget-a", type=float, help=f"seconds per (a) run, default {FULL['budget_a']}")
    p.add_argument("--budget-cf", type=float, help=f"seconds per (c)/(f) run, default {FULL['budget_cf']}")
    p.add_argument("--budget-paper", type=float, help=f"seconds for the paper preset, default "
                                                      f"{FULL['budget_paper']}")
    p.add_argument("--seeds", type=int, help=f"one-at-a-time seeds on (a), default {FULL['seeds']}")
    p.add_argument("--vmap-seeds", type=int, help=f"vmapped seeds on (a), default {FULL['vmap_seeds']}")
    p.add_argument("--cf-seeds", type=int, help=f"seeds on (c) and (f) (vmapped in cf, one process "
                                                f"each in cf_seeds), default {FULL['cf_seeds']}")
    p.add_argument("--first-seed", type=int, default=0,
                   help="the first seed of every group but paper and transfer (default 0)")
    p.add_argument("--preset", default="recipe", help="learner of the (a), (c), (f) runs (default "
                                                      "recipe; prioritised: the CLI's default)")
    p.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                   help="TrainConfig field over the preset's in every run (JSON values), as in "
                        "python -m lt_sac.train")
    p.add_argument("--env", action="append", default=[], metavar="OPTION=VALUE",
                   help="env option over the preset's in every run (JSON values), as in "
                        "python -m lt_sac.train")
    p.add_argument("--arenas", default="c,f", help="arenas of the cf, cf_seeds and transfer "
                                                   "groups, from c,f (default both)")
    p.add_argument("--eval-trials", type=int, help=f"trials per evaluation, default {FULL['eval_trials']}")
    p.add_argument("--paper-chunk", type=int, help="chunk_iterations of the paper run (default the preset's 5000)")
    p.add_argument("--fast-chunk", type=int, help="chunk_iterations of fast runs (default the preset's 500)")
    p.add_argument("--source-episodes", type=int, help=f"episodes of each transfer source run, "
                                                       f"default {FULL['source_episodes']}")
    p.add_argument("--out", type=Path, default=DEFAULT_OUT, help=f"JSON path, default {DEFAULT_OUT}")
    p.add_argument("--worker", help=argparse.SUPPRESS)
    p.add_argument("--worker-out", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.worker:
        return args
    base = QUICK if args.quick else FULL
    for name, v in base.items():
        if getattr(args, name) is None:
            setattr(args, name, v)
    args.runs = tuple(r.strip() for r in args.runs.split(",") if r.strip())
    bad = sorted(set(args.runs) - set(RUN_GROUPS))
    if bad:
        p.error(f"--runs: unknown group(s) {bad}; allowed: {', '.join(RUN_GROUPS)}")
    for flag, value, least in (("--seeds", args.seeds, 0), ("--first-seed", args.first_seed, 0),
                               ("--vmap-seeds", args.vmap_seeds, 2),
                               ("--cf-seeds", args.cf_seeds, 2),
                               ("--eval-trials", args.eval_trials, 1),
                               ("--source-episodes", args.source_episodes, 1)):
        if value < least:
            p.error(f"{flag} {value} must be >= {least}")
    args.arenas = tuple(a.strip() for a in args.arenas.split(",") if a.strip())
    if not args.arenas or set(args.arenas) - {"c", "f"}:
        p.error(f"--arenas {','.join(args.arenas)!r}: allowed c, f or c,f")
    # lazy, as everywhere in this script: JAX after the flags
    from lt_sac.cli_options import option_pairs
    from lt_sac.config import PRESETS, make_config
    from lt_sac.train import validate_env

    if args.preset not in PRESETS:
        p.error(f"--preset {args.preset!r} is unknown; allowed: {', '.join(sorted(PRESETS))}")
    try:  # every run's config, checked before any run starts
        env = tuple(sorted(option_pairs(args.env, "--env").items()))
        validate_env(make_config(args.preset, **option_pairs(args.set, "--set"), env=env))
    except (ValueError, TypeError) as e:
        p.error(f"--set / --env: {e}")
    return args


def main(argv=None) -> int:
    args = parse_args(argv)
    if args.worker:
        res = worker(json.loads(args.worker))
        Path(args.worker_out).write_text(json.dumps(res))
        return 0
    import jax  # lazy, as in worker: the parent process imports it only when it is not a worker

    t0 = time.perf_counter()
    meta = dict(jax=jax.__version__, device=str(jax.devices()[0]), cpu_count=os.cpu_count(),
                python=platform.python_version(), commit=git_commit(), argv=sys.argv[1:],
                date=datetime.now(timezone.utc).isoformat(timespec="seconds"), quick=args.quick,
                eval_trials=args.eval_trials, budgets=dict(a=args.budget_a, cf=args.budget_cf,
                                                           paper=args.budget_paper),
                persistent_compilation_cache="disabled in every worker process",
                loadavg_start=list(os.getloadavg()), out=str(args.out))
    runs = []
    result = dict(meta=meta, runs=runs)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="lt_sac_sources_") as sources:
        for spec in plan(args):
            if spec.get("source"):
                folder = Path(sources) / f"{TRANSFER['source_algo']}-{spec['source']}"
                print(f"=== source of {spec['name']}: {folder.name}", flush=True)
                result.setdefault("sources", []).append(train_source(spec["source"], args, folder))
                spec["pretrained"] = str(folder)
            print(f"=== {spec['name']}: budget {spec['budget_s']:.0f}s, load "
                  f"{os.getloadavg()[0]:.1f}", flush=True)
            runs.append(launch(spec))
            meta["wall_s"] = time.perf_counter() - t0
            write_json(args.out, result)  # partial results survive a kill
    meta["loadavg_end"] = list(os.getloadavg())
    meta["wall_s"] = time.perf_counter() - t0
    if not args.quick:
        result["targets"] = targets(result)
    write_json(args.out, result)
    print_report(result)
    return 0


if __name__ == "__main__":
    sys.exit(main())
