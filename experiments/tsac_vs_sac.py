"""T-SAC against SAC on (b), with an (a)-pretrained SAC source: Table 2's (b) row at our budget.

    python -m experiments.tsac_vs_sac            # 3 seeds, 200 k env steps per run
    python -m experiments.tsac_vs_sac --quick    # tiny budgets: checks the file is produced

Four commands, run in subprocesses from the repository root (``experiments.cli_runs``):

1. ``python -m lt_sac.train --algo sac --scenario a --steps STEPS`` (one seed): the source;
2. ``python -m lt_sac.train --algo t-sac --scenario b --pretrained SOURCE --seeds SEEDS --steps
   STEPS``: fusion transfer (the source's run 0 as prior);
3. ``python -m lt_sac.train --algo sac --scenario b --seeds SEEDS --steps STEPS``: from scratch;
4. ``python -m lt_sac.evaluate TSAC SAC --trials TRIALS --json RUNS/evaluation.json``.

Run folders go to ``experiments/runs/tsac_vs_sac/`` (``--runs``; quick: ``.../quick``), finished
ones are reused. The results file (``experiments/results/tsac_vs_sac_b.json``; quick:
``experiments/results/quick/``) holds: ``command`` (this script's), ``commands`` (the four, each
with wall-clock and load average), ``rows`` (the evaluation's table: S success, L path length of
the fixed start-goal test in m, E_s convergence episode, R final training return, UEM, SPL; means
over the runs), ``per_run`` (per seed: convergence episode, success with its Wilson 95% interval,
final return, UEM), ``tsac_fusion_w_mean_last_chunk`` (the mean fusion weight w(s) of each T-SAC
seed in its last chunk: 1 = the prior acts alone), and ``eval_success_by_env_steps`` (per run
folder, ``[env_steps, [success per seed]]`` of every training-time evaluation, 100 trials each).
"""
from __future__ import annotations

import json
import sys
from typing import Any, Sequence

from experiments.cli_runs import QUICK_OPTIONS, eval_curve, machine, metrics, parse_args, run, \
    train, write_result

FULL = dict(seeds=3, steps=200_000, trials=100)
QUICK = dict(seeds=2, steps=600, trials=4)


def per_run(evaluation: dict[str, Any]) -> list[dict[str, Any]]:
    """One row per (folder, seed) of an ``lt_sac.evaluate --json`` report."""
    return [dict(algo=report["algo"], seed=r["seed"], convergence_episode=r["convergence_episode"],
                 success=r["success_test"]["success"],
                 success_ci95=r["success_test"]["success_ci95"], final_return=r["final_return"],
                 uem=r["uem"])
            for report in evaluation["reports"] for r in report["runs"]]


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args("experiments.tsac_vs_sac", __doc__.split("\n")[0], "tsac_vs_sac_b.json",
                      argv)
    budget = QUICK if args.quick else FULL
    runs = args.runs
    extra = QUICK_OPTIONS if args.quick else ()
    steps = ("--steps", str(budget["steps"]))
    seeds = ("--seeds", str(budget["seeds"]))
    src, tsac, sac = runs / "src-a", runs / "tsac-b", runs / "sac-b"
    evaluation_file = runs / "evaluation.json"
    started = machine()
    commands = [
        train(src, ("--algo", "sac", "--scenario", "a", *steps, *extra)),
        train(tsac, ("--algo", "t-sac", "--scenario", "b", "--pretrained", str(src), *seeds,
                     *steps, *extra)),
        train(sac, ("--algo", "sac", "--scenario", "b", *seeds, *steps, *extra)),
        run([sys.executable, "-m", "lt_sac.evaluate", str(tsac), str(sac), "--trials",
             str(budget["trials"]), "--json", str(evaluation_file)]),
    ]
    evaluation = json.loads(evaluation_file.read_text())
    result = dict(
        command=args.command,
        commands=commands, machine=started, seeds=budget["seeds"], steps=budget["steps"],
        trials=budget["trials"], rows=evaluation["rows"], per_run=per_run(evaluation),
        tsac_fusion_w_mean_last_chunk=metrics(tsac)[-1]["fusion_w_mean"],
        eval_success_by_env_steps={d.name: [[c["env_steps"], c["eval_success"]]
                                            for c in eval_curve(d, ("eval_success",))]
                                   for d in (tsac, sac)})
    write_result(args.out, result)
    for row in result["rows"]:
        print("  ".join(f"{k} {v:.3g}" if isinstance(v, float) else f"{k} {v}"
                        for k, v in row.items()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
