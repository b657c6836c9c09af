"""Our best configuration on the hard arenas: does it reach and hold 0.9 success? The goal: eval
success >= 0.9 (100 trials) over the last minute of a 5-minute run on (c) and on (f), for each of
5 seeds. The configuration combines the best of Table 4 (the residual policy on the pretrained
L-SAC: best success on (b) and (c)) and of the reward study (``potential``: best on (c) and (f)),
with the learning rate decayed linearly to ``LR_END`` of its start (``lr_end``: a constant 1e-3
left the policy changing by up to 0.2 success between evaluations 10 s apart, all through the
run), a longer horizon (``GAMMA``: paths through the gaps of (c) take 150-300 steps, beyond the
100-step horizon of gamma = 0.99) and a collision penalty of ``COLLISION`` instead of -4 (every
failure on (c) and (f) is a collision). Stacking 3 scans (``history = 3``, the pretrained
single-scan actor seeing the newest through ``lt_sac.fusion.source_view``) was tried too: it made
each update 1.6x dearer (the 64-wide networks' input layer dominates) for +0.01 on (f) at equal
steps, so it is left out.

Each run evaluates after every chunk. The table reports, per arena, two readings of "held": the
lowest single evaluation in the last ``HOLD_S`` seconds and how many seeds stayed >= 0.9 at every
one (strict: with 100 trials a policy of true success 0.93 still falls below 0.9 in about one
evaluation in eleven), and each seed's success pooled over those evaluations (over a thousand
trials), its lowest over seeds and how many seeds pooled >= 0.9.

    python -m experiments.best [--quick]   # one run at a time, as measured
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from experiments.common import Budget, Cell, cell, run_table

ARENAS = ("c", "f")
ALGO = "residual"
COLLISION = -10.0
ENV = (("reward", "potential"), ("collision_reward", COLLISION))
STEPS = 600_000
"""About 5 minutes of one 5-seed run alone on a 2-core CPU (``--jobs 1``)."""
LR_END = 0.05
GAMMA = 0.995
HOLD_S = 60.0
COLUMNS = (("scenario", "arena", 0), ("algo", "algorithm", 0), ("seeds", "seeds", 0),
           ("S", "S (final)", 2), ("hold_min", "min S, last minute", 2),
           ("hold_seeds", "seeds >= 0.9 all last minute", 0),
           ("hold_pooled", "min over seeds of pooled S, last minute", 3),
           ("hold_pooled_seeds", "seeds with pooled S >= 0.9", 0),
           ("hold_trials", "trials pooled per seed", 0), ("wall_s", "wall (s)", 0))


def cells(budget: Budget) -> list[Cell]:
    """The best configuration on (c) and (f); the quick budget has neither, so it uses (b)."""
    arenas = [s for s in ARENAS if s in budget.scenarios] or ["b"]
    steps = budget.steps if budget.quick else STEPS
    return [cell(s, ALGO, "best", env=ENV, config=(("total_steps", steps), ("eval_every", 1),
                                                        ("lr_end", LR_END), ("gamma", GAMMA)),
                 label="best") for s in arenas]


def hold(rows: list, runs: Path) -> None:
    """Add, per row, the lowest eval success in the last ``HOLD_S`` s of its run (all seeds), how
    many seeds stayed >= 0.9 at every evaluation of that minute, the lowest over seeds of the
    success pooled over that minute's evaluations, and how many seeds pooled >= 0.9."""
    for row in rows:
        lines = [json.loads(x) for x in (runs / row["cell"] / "metrics.jsonl").read_text().splitlines() if x]
        end = lines[-1]["wall_time"]
        final = json.loads((runs / row["cell"] / "summary.json").read_text())["eval_success"]
        last = np.array([x["eval_success"] for x in lines
                         if "eval_success" in x and x["wall_time"] >= end - HOLD_S] + [final])
        row["wall_s"] = end
        row["hold_min"] = float(last.min()) if len(last) else float("nan")
        row["hold_seeds"] = int((last >= 0.9).all(axis=0).sum()) if len(last) else 0
        row["hold_pooled"] = float(last.mean(axis=0).min()) if len(last) else float("nan")
        row["hold_pooled_seeds"] = int((last.mean(axis=0) >= 0.9).sum()) if len(last) else 0
        config = json.loads((runs / row["cell"] / "config.json").read_text())["config"]
        row["hold_trials"] = len(last) * config["eval_trials"]


def main(argv=None) -> int:
    run_table(argv, "best", "Best configuration: does it hold 0.9?", cells, COLUMNS,
              figure="best_curves", annotate=hold)
    return 0


if __name__ == "__main__":
    sys.exit(main())
