"""The many-env off-policy recipe, ingredient by ingredient: which of the published ingredients
pay on a 2-core CPU with 45-d LiDAR observations (issue 13). From scratch (plain SAC, raw scan) on
(c), (f) and (a), 5 seeds vmapped per cell, one cell at a time, an evaluation (100 trials per seed)
after every chunk:

- ``fast``: the ``fast`` preset as the experiments recorded it (``fast-v1``), the baseline;
- each ingredient alone on top of it: layer normalisation after every hidden layer of actor and
  critics (``layer_norm``, BRO / SimBa), running observation normalisation (``obs_norm``, SimBa /
  FastTD3), 3-step returns (``n_step``, FastTD3), the actor and temperature stepped on every second
  critic update (``actor_every``, TD3), 64 envs per iteration (update-to-data 1/64 instead of 1/16,
  the "many envs, few updates" lever), CrossQ (``crossq``: batch renormalisation in the critics,
  a joint batch, no target critics), and the reward of ``experiments.best`` (``potential``
  progress, collision -10);
- ``best``: the combination that won (``RECIPE`` below, also the ``recipe`` preset of
  ``lt_sac.config``), and on top of it, one at a time: layer normalisation, ``experiments.best``'s
  schedule (gamma 0.995, learning rate decayed to 5%), observation normalisation, a scan
  history of 3 (the movers of (f) have a velocity that one scan cannot show), the geodesic
  potential (``GEODESIC``; it helped the generalist, experiments/generalist.py), and the same with
  the path's length and direction given to the critics alone (``envs.privileged``: the reward is
  then a function of what the critics see), and on (f) the movers' positions and velocities too,
  or the last 2 scans in the policy's input (their difference shows the movers' motion); and a
  penalty for coming near any obstacle (``experiments.common.PROXIMITY``; on (f) also a stronger,
  wider one, ``PROXIMITY_WIDE``);
- where (f) levels off: the ``proximity`` preset for ``LONG_STEPS``, alone, with the learning rate
  decayed to 10%, with the movers' positions and velocities in the policy's input (the oracle
  inputs of ``envs.config``: no robot has them), with collision -30 (and that on (c) and (a) for
  ``STEPS``), and on top of collision -30: collision -50, 128 x 2 networks, a batch of 512, and
  the actor's running average acting at evaluation (``policy_average``; training is unchanged by
  it, so this cell trains what collision -30 trains and evaluates another policy), beside
  collision -30 measured again (a cell of its own, so that each row has its session); and the
  temperature's target entropy at -2 and -0.5 per action dimension instead of SAC's -1
  (``target_entropy_per_dim``: a narrower and a wider policy while training), beside collision
  -30 measured again in their session; and gamma 0.98 (a horizon of about 50 steps instead of
  100), beside collision -30 measured again; and prioritised replay (``priority_alpha``,
  ``lt_sac.priority``), alone and with gamma 0.98.

Per cell: final success (100 trials per seed, ``lt_sac.evaluation``), the success pooled over the
evaluations of the last ``HOLD_S`` seconds of training per seed (mean over seeds, and the lowest
seed), the strict minimum (the lowest single evaluation of that minute, any seed) and how many seeds
stayed >= 0.9 throughout it, the training wall-clock, env steps and updates at the first evaluation
>= 0.9 and >= 0.95 (mean over the seeds that got there, and how many did; training seconds,
compile excluded), the seconds before the first chunk (the chunk's compile, concurrent with the
init's compile and the prefill), the totals, and the 1-min load average before and after the
cell: other work on the CPUs slows every wall-clock figure, so compare cells of one run, and read
ratios. Intervals are 95% Student-t over seeds. Each cell trains in a fresh process, so nothing
one cell compiled or allocated outlives it.

    python -m experiments.recipe [--quick]   # full: 69 cells, ~3 h on 2 cores, one at a time
    python -m experiments.recipe --only proximity-400k-collision-50   # one variant's cells
"""
from __future__ import annotations

import json
import multiprocessing
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any, Optional, Sequence

import numpy as np

from experiments.common import (PROXIMITY, Budget, Cell, add_only, cell, check_only,
                                evaluate_rows, parser, replace_rows, setup, train_cells,
                                write_table, write_timing)
from lt_sac.runfolder import SUMMARY, is_finished, read_json, read_metrics
from lt_sac.scoring import mean_ci95

NAME = "recipe"
TITLE = "The recipe, ingredient by ingredient (sac from scratch, seeds vmapped per cell)"
ARENAS = ("c", "f", "a")
"""The hard arenas first (and first in the table), then (a)."""
STEPS = 160_000
"""Env steps per cell of the full budget: 10,000 updates, 2-4 minutes of a 5-seed cell on 2 cores."""
HOLD_S = 60.0
THRESHOLDS = (0.9, 0.95)
REWARD = (("reward", "potential"), ("collision_reward", -10.0))
MANY_ENVS = (("num_envs", 64), ("buffer_size", 102_400), ("learning_starts", 2_048))
SCHEDULE = (("gamma", 0.995), ("lr_end", 0.05))
"""``experiments.best``'s longer horizon and decayed learning rate."""
GEODESIC = (("reward", "geodesic"), ("goals_per_scene", 1024))
"""The shortest-path potential (``envs.geodesic``) with a goal point per pair, so that its goals,
and its evaluations' goals, are drawn as the other cells' are (1024 per arena)."""
PROXIMITY_WIDE = (("proximity_reward", -0.5), ("proximity_margin", 0.5))
"""The same, stronger and from further away (a mover at 0.2 m/s closes 0.5 m in 2.5 s)."""
LONG_STEPS = 400_000
"""Env steps of the cells that ask where (f) levels off (2.5x ``STEPS``)."""
PATH_PROXIMITY = REWARD + GEODESIC + (("privileged", ("geodesic",)),) + PROXIMITY
"""The env of the ``proximity`` preset of ``lt_sac.config``: the geodesic potential, its path
seen by the critics, the proximity penalty."""
RECIPE = (("n_step", 3),)
"""The winning combination's learner options (with ``REWARD``'s env options): the ``recipe``
preset of ``lt_sac.config``."""
CAUTIOUS_ENV = PATH_PROXIMITY + (("collision_reward", -30.0),)
"""The env of the ``cautious`` preset: ``proximity``'s with collision -30."""
LONG = RECIPE + (("total_steps", LONG_STEPS),)
"""The recipe's learner for ``LONG_STEPS``."""
VARIANTS = {
    # name: (label, TrainConfig fields, env options)
    "fast": ("fast-v1 (baseline)", (), ()),
    "layernorm": ("+ LayerNorm, actor and critics", (("layer_norm", "both"),), ()),
    "obsnorm": ("+ observation normalisation", (("obs_norm", True),), ()),
    "nstep3": ("+ 3-step returns", (("n_step", 3),), ()),
    "delay2": ("+ actor every 2nd update", (("actor_every", 2),), ()),
    "envs64": ("+ 64 envs (UTD 1/64)", MANY_ENVS, ()),
    "crossq": ("+ CrossQ (batch renorm, no target critics)", (("crossq", True),), ()),
    "reward": ("+ potential reward, collision -10", (), REWARD),
    "best": ("best: 3-step returns + potential reward, collision -10", RECIPE, REWARD),
    # what the best does not need: each measured on top of it
    "best-layernorm": ("best + LayerNorm, actor and critics", RECIPE + (("layer_norm", "both"),),
                       REWARD),
    "best-schedule": ("best + gamma 0.995, lr to 5%", RECIPE + SCHEDULE, REWARD),
    "best-obsnorm": ("best + observation normalisation", RECIPE + (("obs_norm", True),), REWARD),
    "best-history": ("best + the last 3 scans", RECIPE, REWARD + (("history", 3),)),
    "best-geodesic": ("best + geodesic potential", RECIPE, REWARD + GEODESIC),
    "best-geodesic-critic": ("best + geodesic potential, critics see the path", RECIPE,
                             REWARD + GEODESIC + (("privileged", ("geodesic",)),)),
    "best-geodesic-critic-movers": ("best + geodesic potential, critics see the path and movers",
                                    RECIPE, REWARD + GEODESIC
                                    + (("privileged", ("geodesic", "movers")),)),
    "best-geodesic-critic-history2": ("best + geodesic potential, critics see the path, the last "
                                      "2 scans", RECIPE, REWARD + GEODESIC + (("history", 2),)
                                      + (("privileged", ("geodesic",)),)),
    "best-geodesic-critic-proximity": ("best + geodesic potential, critics see the path, "
                                       "proximity penalty", RECIPE, PATH_PROXIMITY),
    "best-geodesic-critic-proximity-wide": ("best + geodesic potential, critics see the path, "
                                            "proximity penalty -0.5 within 0.5 m", RECIPE,
                                            REWARD + GEODESIC + (("privileged", ("geodesic",)),)
                                            + PROXIMITY_WIDE),
    # where (f) levels off: the proximity preset for LONG_STEPS, alone and with one change
    "proximity-400k": ("the proximity preset, 400 k steps", LONG, PATH_PROXIMITY),
    "proximity-400k-lr-decay": ("the proximity preset, 400 k steps, lr to 10%",
                                LONG + (("lr_end", 0.1),), PATH_PROXIMITY),
    "proximity-400k-oracle-movers": ("the proximity preset, 400 k steps, the policy sees the "
                                     "movers (oracle)", LONG,
                                     PATH_PROXIMITY + (("oracle_inputs", ("movers",)),)),
    "proximity-400k-collision-30": ("the proximity preset, 400 k steps, collision -30", LONG,
                                    CAUTIOUS_ENV),
    # what lifts (f) further on top of collision -30: a dearer collision, wider networks, a
    # larger batch
    "proximity-400k-collision-50": ("the proximity preset, 400 k steps, collision -50", LONG,
                                    PATH_PROXIMITY + (("collision_reward", -50.0),)),
    "proximity-400k-collision-30-wide": ("the proximity preset, 400 k steps, collision -30, "
                                         "128 x 2 networks", LONG + (("hidden", (128, 128)),),
                                         CAUTIOUS_ENV),
    "proximity-400k-collision-30-batch512": ("the proximity preset, 400 k steps, collision -30, "
                                             "batch 512", LONG + (("batch_size", 512),),
                                             CAUTIOUS_ENV),
    # collision -30 measured again beside the next cell, and what acts at evaluation: the running
    # average of the actor's parameters instead of the last
    "proximity-400k-collision-30-again": ("the proximity preset, 400 k steps, collision -30, "
                                          "measured again", LONG, CAUTIOUS_ENV),
    "proximity-400k-collision-30-average": ("the proximity preset, 400 k steps, collision -30, the "
                                            "actor's running average acting (0.999)",
                                            LONG + (("policy_average", 0.999),), CAUTIOUS_ENV),
    # the temperature's target entropy (SAC's -1 per action dimension): a narrower and a wider
    # policy in training, beside collision -30 measured again in their session
    "proximity-400k-collision-30-again-27": ("the proximity preset, 400 k steps, collision -30, "
                                             "measured again (session 27)", LONG, CAUTIOUS_ENV),
    "proximity-400k-collision-30-entropy-2": ("the proximity preset, 400 k steps, collision -30, "
                                              "target entropy -2 per action dimension",
                                              LONG + (("target_entropy_per_dim", -2.0),),
                                              CAUTIOUS_ENV),
    "proximity-400k-collision-30-entropy-0.5": ("the proximity preset, 400 k steps, collision "
                                                "-30, target entropy -0.5 per action dimension",
                                                LONG + (("target_entropy_per_dim", -0.5),),
                                                CAUTIOUS_ENV),
    # the discount: a 50-step horizon (gamma 0.98) instead of 100, beside collision -30 measured
    # again in its session
    "proximity-400k-collision-30-again-28": ("the proximity preset, 400 k steps, collision -30, "
                                             "measured again (session 28)", LONG, CAUTIOUS_ENV),
    "proximity-400k-collision-30-gamma-0.98": ("the proximity preset, 400 k steps, collision -30, "
                                               "gamma 0.98",
                                               LONG + (("gamma", 0.98),), CAUTIOUS_ENV),
    # prioritised replay (Schaul et al.'s alpha 0.6, beta 0.4), alone and with gamma 0.98
    "proximity-400k-collision-30-priority": ("the proximity preset, 400 k steps, collision -30, "
                                             "prioritised replay",
                                             LONG + (("priority_alpha", 0.6),), CAUTIOUS_ENV),
    "proximity-400k-collision-30-priority-gamma-0.98": (
        "the proximity preset, 400 k steps, collision -30, prioritised replay, gamma 0.98",
        LONG + (("priority_alpha", 0.6), ("gamma", 0.98)), CAUTIOUS_ENV),
    # and what collision -30, which lifted (f), does on (c) and (a)
    "proximity-collision-30": ("the proximity preset, collision -30", RECIPE, CAUTIOUS_ENV),
}
LONG_VARIANTS = tuple(name for name in VARIANTS if name.startswith("proximity-400k"))
"""The variants run for ``LONG_STEPS``, on (f) only."""
ARENAS_OF = {"best-geodesic-critic-movers": ("f",), "best-geodesic-critic-history2": ("f",),
             "best-geodesic-critic-proximity": ("c", "f", "a"),
             "best-geodesic-critic-proximity-wide": ("f",), **{n: ("f",) for n in LONG_VARIANTS},
             "proximity-collision-30": ("c", "a")}
"""Variants measured on some of ``ARENAS`` only (the movers' features on the arena with movers)."""
QUICK_VARIANTS = ("fast", "delay2", "best")
"""The quick budget (CI) checks that the table is produced, on (a) with three variants."""
COLUMNS = (("scenario", "arena", 0), ("label", "learner", 0), ("seeds", "seeds", 0),
           ("S", "S (final)", 2),
           ("pooled", "S pooled, last minute", 3), ("pooled_min", "lowest seed, pooled", 3),
           ("strict_min", "lowest eval, last minute", 2), ("held", "seeds >= 0.9 all minute", 0),
           ("t90", "s to 0.9", 0), ("reached90", "seeds at 0.9", 0),
           ("steps90", "env steps to 0.9", 0), ("updates90", "updates to 0.9", 0),
           ("t95", "s to 0.95", 0), ("reached95", "seeds at 0.95", 0),
           ("wall_s", "train s", 0), ("start_s", "start s", 0), ("env_steps", "env steps", 0),
           ("updates", "updates", 0), ("load", "load before-after", 0))


def cells(budget: Budget, variants: Optional[Sequence[str]] = None) -> list[Cell]:
    """Every variant (or those of ``variants``) on every arena of ``ARENAS`` it is measured on,
    in the grid's order (the quick budget: ``QUICK_VARIANTS`` on (a), its only arena of the
    three)."""
    arenas = [s for s in ARENAS if s in budget.scenarios]
    names = QUICK_VARIANTS if budget.quick else VARIANTS
    names = [n for n in names if variants is None or n in variants]
    chunk = dict(budget.overrides).get("chunk_iterations", 500)
    out = []
    for s in arenas:
        for name in [n for n in names if s in ARENAS_OF.get(n, ARENAS)]:
            label, config, env = VARIANTS[name]
            config = dict(config, eval_every=1)
            if not budget.quick:
                config.setdefault("total_steps", STEPS)
            if config.get("actor_every", 1) > 1 and chunk % config["actor_every"]:
                config["chunk_iterations"] = chunk + config["actor_every"] - chunk % config["actor_every"]
            out.append(cell(s, "sac", name, env=env, config=tuple(sorted(config.items())), label=label))
    return out


def first_reaching(evals: list[dict], success: np.ndarray, threshold: float) -> list[Optional[dict]]:
    """Per seed, the first evaluation (a metrics line) with success >= ``threshold``, or None."""
    out = []
    for s in range(success.shape[1]):
        hit = np.nonzero(success[:, s] >= threshold)[0]
        out.append(evals[hit[0]] if len(hit) else None)
    return out


def annotate(rows: list[dict[str, Any]], runs: Path, loads: dict[str, list]) -> None:
    """Add the recipe's columns (module docstring) to every row, from the cell's metrics."""
    for row in rows:
        run_dir = runs / row["cell"]
        lines = read_metrics(run_dir)
        summary = read_json(run_dir / SUMMARY)
        evals = [x for x in lines if "eval_success" in x]
        end = lines[-1]["wall_time"]
        final = dict(lines[-1], wall_time=end, eval_success=summary["eval_success"])
        evals.append(final)
        success = np.array([x["eval_success"] for x in evals], float)  # (evaluations, seeds)
        last = success[[x["wall_time"] >= end - HOLD_S for x in evals]]
        per_seed = last.mean(axis=0)
        row["pooled"], row["pooled_ci95"] = mean_ci95(per_seed)
        row["pooled_min"] = float(per_seed.min())
        row["strict_min"] = float(last.min())
        row["held"] = int((last >= 0.9).all(axis=0).sum())
        row["hold_evaluations"] = len(last)
        for threshold in THRESHOLDS:
            tag = str(round(threshold * 100))
            hits = [x for x in first_reaching(evals, success, threshold) if x is not None]
            row[f"reached{tag}"] = len(hits)
            for key, field in (("t", "wall_time"), ("steps", "env_steps"), ("updates", "updates")):
                row[f"{key}{tag}"], row[f"{key}{tag}_ci95"] = mean_ci95([x[field] for x in hits])
        row["wall_s"], row["env_steps"], row["updates"] = end, lines[-1]["env_steps"], lines[-1]["updates"]
        compiles = summary.get("compile_s", {})  # chunk compile and init + prefill run together
        row["start_s"] = max((compiles.get(k, 0.0) for k in ("chunk", "alongside")), default=0.0)
        load = loads.get(row["cell"])
        row["load"] = f"{load[0]:.1f}-{load[1]:.1f}" if load else "n/a"


def main(argv: Optional[Sequence[str]] = None) -> int:
    p = parser(TITLE)
    add_only(p, "variants")
    args = p.parse_args(argv)
    budget, out, runs = setup(args)
    t0 = time.time()
    order = cells(budget)
    if args.only:
        check_only(p, args.only, list(VARIANTS), out / NAME)
    grid = cells(budget, args.only)
    load_path = out / f"{NAME}_load.json"
    loads = json.loads(load_path.read_text()) if load_path.is_file() else {}
    trained = 0
    for c in grid:  # one at a time, each in a fresh process, with the load average it ran under
        if is_finished(runs / c.name):
            continue
        before = os.getloadavg()[0]
        with ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn")) as pool:
            pool.submit(train_cells, [c], budget, runs).result()
        loads[c.name] = [before, os.getloadavg()[0]]
        load_path.write_text(json.dumps(loads, indent=2) + "\n")
        trained += 1
    rows = evaluate_rows(grid, budget, runs, args.jobs)
    annotate(rows, runs, loads)
    if args.only:
        rows = replace_rows(out / NAME, rows, [c.name for c in order], "cell")
    write_table(rows, COLUMNS, out / NAME, TITLE)
    write_timing(out, NAME, time.time() - t0, replace=trained > 0 and not args.only)
    print(f"{NAME}: {out / NAME}.md ({time.time() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
