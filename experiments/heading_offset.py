"""The heading term on (a): the paper's reward as written against the corrected term, SAC with the
``fast`` preset, success and timeouts along training.

    python -m experiments.heading_offset            # 3 seeds, 400 k env steps per run
    python -m experiments.heading_offset --quick    # tiny budgets: checks the file is produced

The paper's heading term ``0.1 (pi - |heading|)`` is never negative, so standing still near the
goal pays; ``heading_offset = pi`` makes it ``-0.1 |heading|`` (``envs.EnvConfig``). Two commands,
run in subprocesses from the repository root (``experiments.cli_runs``), one per offset:
``python -m lt_sac.train --scenario a --seeds SEEDS --steps STEPS --env heading_offset=OFFSET``.

Run folders go to ``experiments/runs/heading_offset/`` (``--runs``; quick: ``.../quick``),
finished ones are reused. The results file (``experiments/results/heading_offset_a.json``; quick:
``experiments/results/quick/``) holds ``command`` (this script's), ``commands`` (each training
command with its wall-clock and load average), and per offset (``"0 (paper)"``, ``"pi
(corrected)"``): ``runs`` (every training-time evaluation, ``env_steps`` with ``eval_success``
and ``eval_timeout``, one value per seed, 100 deterministic trials each) and ``final`` (the
evaluation after the last chunk, from ``summary.json``).
"""
from __future__ import annotations

import math
import sys
from typing import Sequence

from experiments.cli_runs import QUICK_OPTIONS, eval_curve, machine, parse_args, summary, \
    train, write_result

FULL = dict(seeds=3, steps=400_000)
QUICK = dict(seeds=2, steps=600)
OFFSETS = {"0 (paper)": 0.0, "pi (corrected)": math.pi}
"""``heading_offset`` of each reading (label in the results file: value)."""


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args("experiments.heading_offset", __doc__.split("\n")[0],
                      "heading_offset_a.json", argv)
    budget = QUICK if args.quick else FULL
    extra = QUICK_OPTIONS if args.quick else ()
    started = machine()
    commands, curves, final = [], {}, {}
    for label, offset in OFFSETS.items():
        run_dir = args.runs / f"offset-{offset:.4f}"
        commands.append(train(run_dir, ("--algo", "sac", "--scenario", "a", "--seeds",
                                        str(budget["seeds"]), "--steps", str(budget["steps"]),
                                        "--env", f"heading_offset={offset!r}", *extra)))
        curves[label] = eval_curve(run_dir, ("eval_success", "eval_timeout"))
        s = summary(run_dir)
        final[label] = dict(env_steps=s["env_steps"], eval_success=s["eval_success"],
                            eval_timeout=s["eval_timeout"])
    result = dict(
        command=args.command,
        commands=commands, scenario="a", algo="sac", preset="fast", machine=started,
        seeds=budget["seeds"], steps=budget["steps"], runs=curves, final=final)
    write_result(args.out, result)
    for label, f in final.items():
        print(f"{label}: final success {f['eval_success']}, timeouts {f['eval_timeout']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
