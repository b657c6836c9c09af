"""The reward question: SAC on (a), (c) and (f) with the paper's reward as written (``plain``,
heading term 0.1 (pi - |heading|)), the paper's IBRM on it, the corrected heading term
(``heading_offset = pi``: -0.1 |heading|, the ``fast`` preset's default), IBRM with the corrected
term, and the ``potential`` reward (unclipped progress, never-positive heading term). Success,
timeouts and stagnation endings tell whether IBRM fixes creeping, as the paper says it does.

    python -m experiments.rewards [--quick] [--jobs 2]
"""
from __future__ import annotations

import sys

from experiments.common import Budget, Cell, cell, run_table

ARENAS = ("a", "c", "f")
REWARDS = {  # tag: (label, env options)
    "paper": ("plain, as written", (("heading_offset", 0.0),)),
    "paper-ibrm": ("IBRM, as written", (("heading_offset", 0.0), ("reward", "ibrm"))),
    "": ("plain, corrected heading", ()),
    "ibrm": ("IBRM, corrected heading", (("reward", "ibrm"),)),
    "potential": ("potential", (("reward", "potential"),)),
}
QUICK_TAGS = ("paper-ibrm", "", "potential")
"""The quick budget's rewards: one of each mode (plain, IBRM, potential)."""
COLUMNS = (("scenario", "arena", 0), ("label", "reward", 0), ("seeds", "seeds", 0),
           ("S", "S", 2), ("timeout", "timeout", 2), ("stagnation", "stagnation", 2),
           ("collision_static", "coll. static", 2), ("collision_moving", "coll. moving", 2),
           ("E_s", "E_s", 0), ("R", "R", 2))


def cells(budget: Budget) -> list[Cell]:
    return [cell(s, "sac", tag, env=env, label=label) for s in ARENAS if s in budget.scenarios
            for tag, (label, env) in REWARDS.items() if tag in QUICK_TAGS or not budget.quick]


def main(argv=None) -> int:
    run_table(argv, "rewards", "Reward study: SAC with five rewards", cells, COLUMNS,
              figure="rewards_curves")
    return 0


if __name__ == "__main__":
    sys.exit(main())
