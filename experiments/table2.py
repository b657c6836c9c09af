"""Table 2 / Figure 5: T-SAC (fusion transfer of SAC pretrained on (a) or (d)) against SAC from
scratch on (b), (c), (e), (f).

    python -m experiments.table2 [--quick] [--jobs 2]
"""
from __future__ import annotations

import sys

from experiments.common import TARGETS, Budget, Cell, cell, run_table

COLUMNS = (("scenario", "arena", 0), ("algo", "algorithm", 0), ("seeds", "seeds", 0),
           ("E_s", "E_s (episodes)", 0), ("paper_E_s", "paper E_s", 0),
           ("E_s_steps", "E_s (env steps)", 0), ("R", "R", 2), ("paper_R", "paper R", 2),
           ("S", "S", 2))


def cells(budget: Budget) -> list[Cell]:
    return [cell(s, a) for s in TARGETS if s in budget.scenarios for a in ("t-sac", "sac")]


def main(argv=None) -> int:
    run_table(argv, "table2", "Table 2: T-SAC vs SAC", cells, COLUMNS, paper="table2",
              figure="figure5")
    return 0


if __name__ == "__main__":
    sys.exit(main())
