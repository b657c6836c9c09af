"""``python -m lt_sac.evaluate RUN_DIR [RUN_DIR ...] [--trials N] [--record FILE.mcap] [--plot DIR]``:
the success and path-length tests, SPL, E_s and UEM of every run of each folder
(``lt_sac.evaluation``), printed as a Table-4 style Markdown table and written as JSON
(``evaluation.json`` of the first folder, or ``--json FILE``). ``--record`` writes a few
deterministic episodes of the first run to MCAP; ``--plot`` writes training curves, UEM bars and,
with ``--record``, the recorded trajectories.

``--pool SCENARIO [--env NAME=VALUE ...] [--trials-per-layout K]`` instead applies the policies to
a pool they may never have seen (``lt_sac.pool_evaluation``), e.g. ``--pool random --env
layout_seed=1000`` (held-out layouts) or ``--pool c --env
'randomize=[["latency",0,1]]'`` (zero-shot with randomisation): success and CVaR-10% per run
and over runs, each with a 95% interval, written to ``pool_evaluation.json`` of the first folder
(or ``--json``). Bad input exits with status 2 and a message.
"""
from __future__ import annotations

import argparse
import importlib.util
import sys
from pathlib import Path
from typing import Optional, Sequence

import jax

import envs
from lt_sac import plots
from lt_sac.cli_options import option_pairs
from lt_sac.evaluation import evaluate_run, load_run, markdown_table, table_rows
from lt_sac.pool_evaluation import evaluate_pool
from lt_sac.rollout import episode_paths, record_rollout
from lt_sac.runfolder import EVALUATION, write_json

RECORD_EPISODES, RECORD_SEED = 3, 777
POOL_EVALUATION = "pool_evaluation.json"


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m lt_sac.evaluate", description=__doc__.split("\n")[0])
    p.add_argument("run_dirs", nargs="+", metavar="RUN_DIR")
    p.add_argument("--trials", type=int, default=100, help="trials per test (default 100)")
    p.add_argument("--record", metavar="FILE.mcap", help="record a few episodes of the first run")
    p.add_argument("--plot", metavar="DIR", help="write figures (PNG) into DIR")
    p.add_argument("--json", metavar="FILE", help="write the report here (default: "
                                                  "RUN_DIR/evaluation.json of the first folder)")
    p.add_argument("--pool", metavar="SCENARIO", help="evaluate on this pool (a-f, random, ...) "
                                                      "instead: success and CVaR per layout")
    p.add_argument("--env", action="append", default=[], metavar="OPTION=VALUE",
                   help="with --pool: env option on top of the run's (JSON values)")
    p.add_argument("--trials-per-layout", type=int, default=10,
                   help="with --pool: trials in every layout (default 10)")
    return p


def pool_table(reports: Sequence[dict]) -> str:
    """Markdown: one row per run folder, success and CVaR-10% with their 95% intervals."""
    lines = ["| run folder | pool | layouts | runs | success | CVaR-10% |", "|---|---|---|---|---|---|"]
    for r in reports:
        lines.append(f"| {r['run_dir']} | {r['scenario']} | {r['layouts']} | {len(r['runs'])} | "
                     f"{r['success']:.3f} ± {r['success_ci95']:.3f} | "
                     f"{r['cvar']:.3f} ± {r['cvar_ci95']:.3f} |")
    return "\n".join(lines)


def main_pool(parser: argparse.ArgumentParser, args: argparse.Namespace) -> int:
    if args.trials_per_layout < 1:
        parser.error(f"--trials-per-layout {args.trials_per_layout} must be >= 1")
    try:
        env = tuple(option_pairs(args.env, "--env").items())
        envs.EnvConfig(scenario=args.pool, **dict(env))  # a bad scenario or option: before compiling
        reports = [evaluate_pool(d, args.pool, env, args.trials_per_layout) for d in args.run_dirs]
    except ValueError as e:
        parser.error(str(e))
    print(pool_table(reports))
    out = Path(args.json) if args.json else Path(args.run_dirs[0]) / POOL_EVALUATION
    write_json(out, {"reports": reports})
    print(f"report: {out}")
    return 0


def main(argv: Optional[Sequence[str]] = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.trials < 1:
        parser.error(f"--trials {args.trials} must be >= 1")
    for d in args.run_dirs:
        if not Path(d).is_dir():
            parser.error(f"run folder {d} does not exist")
    if args.plot and importlib.util.find_spec("matplotlib") is None:
        parser.error("--plot needs matplotlib: pip install 'lt-sac[plot]'")
    if args.pool:
        return main_pool(parser, args)
    if args.env:
        parser.error("--env needs --pool")
    try:
        first, first_state = load_run(args.run_dirs[0], args.trials)
        reports = [evaluate_run(d, args.trials, compiled=first) for d in args.run_dirs]
    except ValueError as e:
        parser.error(str(e))
    rows = table_rows(reports)
    print(markdown_table(rows))
    out = Path(args.json) if args.json else Path(args.run_dirs[0]) / EVALUATION
    write_json(out, {"rows": rows, "reports": reports})
    print(f"report: {out}")
    records = None
    if args.record:
        records = record_rollout(first.trainer.env, first.policy(first_state, 0),
                                 jax.random.PRNGKey(RECORD_SEED), RECORD_EPISODES, args.record)
        print(f"recording: {args.record}")
    if args.plot:
        plots.plot_training_curves(args.run_dirs, Path(args.plot) / "training_curves.png")
        plots.plot_uem_bars(rows, Path(args.plot) / "uem.png")
        if records is not None:
            poses, goals = episode_paths(records)
            plots.plot_trajectories(first.trainer.env, poses, Path(args.plot) / "trajectories.png",
                                    goals)
    return 0


if __name__ == "__main__":
    sys.exit(main())
