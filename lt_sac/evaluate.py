"""``python -m lt_sac.evaluate RUN_DIR [RUN_DIR ...] [--trials N] [--record FILE.mcap] [--plot DIR]``:
the success and path-length tests, SPL, E_s and UEM of every run of each folder
(``lt_sac.evaluation``), printed as a Table-4 style Markdown table and written as JSON
(``evaluation.json`` of the first folder, or ``--json FILE``). ``--record`` writes a few
deterministic episodes of the first run to MCAP; ``--plot`` writes training curves, UEM bars and,
with ``--record``, the recorded trajectories. Bad input exits with status 2 and a message.
"""
from __future__ import annotations

import argparse
import importlib.util
import sys
from pathlib import Path
from typing import Optional, Sequence

import jax

from lt_sac import plots
from lt_sac.evaluation import evaluate_run, load_run, markdown_table, table_rows
from lt_sac.rollout import episode_paths, record_rollout
from lt_sac.runfolder import EVALUATION, write_json

RECORD_EPISODES, RECORD_SEED = 3, 777


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m lt_sac.evaluate", description=__doc__.split("\n")[0])
    p.add_argument("run_dirs", nargs="+", metavar="RUN_DIR")
    p.add_argument("--trials", type=int, default=100, help="trials per test (default 100)")
    p.add_argument("--record", metavar="FILE.mcap", help="record a few episodes of the first run")
    p.add_argument("--plot", metavar="DIR", help="write figures (PNG) into DIR")
    p.add_argument("--json", metavar="FILE", help="write the report here (default: "
                                                  "RUN_DIR/evaluation.json of the first folder)")
    return p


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
