"""Pretraining (paper Sec. 4.4): SAC and L-SAC for 1500 episodes on (a) and on (d), the sources of
every transfer cell. These runs are also Table 3's (a) and (d) cells.

    python -m experiments.pretrain [--quick] [--jobs 2]
"""
from __future__ import annotations

import sys

from experiments.common import Budget, Cell, pretrain_cell, run_table

SOURCES = ("a", "d")
COLUMNS = (("scenario", "arena", 0), ("algo", "algorithm", 0), ("seeds", "seeds", 0),
           ("S", "S", 2), ("E_s", "E_s (episodes)", 0), ("E_s_steps", "E_s (env steps)", 0),
           ("R", "R", 2))


def cells(budget: Budget) -> list[Cell]:
    return [pretrain_cell(s, a) for s in SOURCES if s in budget.scenarios for a in ("sac", "l-sac")]


def main(argv=None) -> int:
    run_table(argv, "pretrain", "Pretraining: SAC and L-SAC on the source arenas", cells, COLUMNS,
              figure="pretrain_curves")
    return 0


if __name__ == "__main__":
    sys.exit(main())
