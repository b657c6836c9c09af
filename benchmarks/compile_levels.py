"""What XLA's backend optimisation level 0 buys and costs per program of a run (the choice behind
``TrainConfig.quick_compile`` and the CLI's ``quick_compile=("init",)``).

The programs of ``lt_sac.sweep.Sweep`` for one run of ``--preset`` on ``--scenario``, or for the
sweep of a saved run folder (``--run``: its ``config.json``, e.g. a generalist cell's) (init: the
networks, envs and the replay prefill; chunk: ``chunk_iterations`` iterations of env step and
update; evaluation: ``eval_trials`` deterministic trials), each lowered once and compiled
``--rounds`` times at XLA's default level (the process's ``XLA_FLAGS``) and at level 0
(``lt_sac.sweep.QUICK_OPTIONS``), alternately, one compile at a time, so each figure is the median
compile seconds of one program alone on the machine. Then each compiled chunk and evaluation is
timed as a ``harness.Cell`` (both levels interleaved, with their load): seconds per chunk
iteration and per evaluation. Init runs once per run, so only its compile is reported.

    python benchmarks/compile_levels.py [--preset cautious] [--scenario a] [--run DIR] [--rounds 2]
        [--repeats 3] [--min-time 1.0] [--quick] [--out benchmarks/results/compile_levels.json]
"""
from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import jax

import harness
from lt_sac.config import PRESETS, PROGRAMS, make_config
from lt_sac.runfolder import read_config
from lt_sac.sweep import QUICK_OPTIONS, Sweep, sweep_runs
from lt_sac.train import validate_env
from lt_sac.trainer import policy_params

LEVELS = {"default": {}, "0": QUICK_OPTIONS}


def compile_times(lowered: dict, rounds: int) -> tuple[dict, dict]:
    """(program -> level -> median compile seconds, program -> level -> the last executable)."""
    seconds = {p: {lv: [] for lv in LEVELS} for p in lowered}
    executables = {p: {} for p in lowered}
    for _ in range(rounds):
        for program, low in lowered.items():
            for level, options in LEVELS.items():
                t0 = time.perf_counter()
                executables[program][level] = low.compile(options)
                seconds[program][level].append(time.perf_counter() - t0)
    medians = {p: {lv: statistics.median(s) for lv, s in per.items()} for p, per in seconds.items()}
    return medians, executables


def run_cells(compiled: Sweep, executables: dict, iterations: int) -> list[harness.Cell]:
    """Cells timing the chunk (per iteration) and the evaluation (per call) at each level."""
    state = jax.block_until_ready(executables["init"]["default"](compiled.keys, compiled.hyper))
    params, hyper, key = policy_params(state), compiled.hyper, jax.random.PRNGKey(1)
    cells = []
    for level in LEVELS:
        chunk, evaluate = executables["chunk"][level], executables["evaluation"][level]
        cells.append(harness.Cell(f"chunk, level {level}", lambda s, f=chunk: f(s, hyper)[0],
                                  harness.fresh(state), iterations, 0.0, program="chunk",
                                  level=level))
        cells.append(harness.Cell(f"evaluation, level {level}",
                                  lambda _, f=evaluate: f(params, hyper, key), None, 1, 0.0,
                                  program="evaluation", level=level))
    return cells


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--preset", default="cautious", choices=sorted(PRESETS))
    p.add_argument("--scenario", default="a")
    p.add_argument("--run", type=Path, help="a run folder: its config and runs instead of --preset "
                                            "and --scenario")
    p.add_argument("--rounds", type=int, default=2, help="compiles per program and level")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--min-time", type=float, default=1.0)
    p.add_argument("--quick", action="store_true", help="one round, one short repeat")
    p.add_argument("--out", type=Path, default=harness.ROOT / "benchmarks/results/compile_levels.json")
    args = p.parse_args(argv)
    if args.quick:
        args.rounds, args.repeats, args.min_time = 1, 1, 0.1
    if min(args.rounds, args.repeats) < 1 or not args.min_time > 0:
        p.error(f"--rounds {args.rounds} and --repeats {args.repeats} must be >= 1 and --min-time "
                f"{args.min_time} > 0")
    try:
        if args.run is not None:
            saved = read_config(args.run)
            config, sweep = saved.config, saved.runs
        else:
            config = make_config(args.preset, scenario=args.scenario)
            sweep = sweep_runs(config, {})
        validate_env(config)
    except ValueError as e:
        p.error(str(e))
    compiled = Sweep(config, sweep)
    medians, executables = compile_times({p: compiled.lower(p) for p in PROGRAMS}, args.rounds)
    cells = run_cells(compiled, executables, config.chunk_iterations)
    harness.run_interleaved(cells, args.repeats, args.min_time, "chunk and evaluation")
    runs = [c.result() for c in cells]
    print(f"{'program':<11} {'compile s, default':>18} {'compile s, level 0':>18} "
          f"{'run s, default':>14} {'run s, level 0':>14}")
    run_s = {(r["program"], r["level"]): r["seconds_per_op"] * r["ops_per_call"] for r in runs}
    for program, per in medians.items():
        cost = [f"{run_s[(program, lv)]:>14.3f}" if (program, lv) in run_s else f"{'-':>14}"
                for lv in LEVELS]
        print(f"{program:<11} {per['default']:>18.2f} {per['0']:>18.2f} {cost[0]} {cost[1]}")
    source = {"run": str(args.run)} if args.run is not None else \
        {"preset": args.preset, "scenario": args.scenario}
    harness.write_json(args.out, {**harness.run_meta(**source, rounds=args.rounds),
                                  "compile_s": medians, "runs": runs})
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
