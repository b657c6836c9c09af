"""Table 3 / Figure 6: L-SAC (BIOM region statistics) against SAC (raw scan) on (a)-(f). The (a)
and (d) cells are the pretraining runs (1500 episodes), the others train for the step budget.

    python -m experiments.table3 [--quick] [--jobs 2]
"""
from __future__ import annotations

import sys

from experiments.common import Budget, Cell, cell, pretrain_cell, run_table
from experiments.pretrain import SOURCES
from experiments.table2 import COLUMNS


def cells(budget: Budget) -> list[Cell]:
    return [pretrain_cell(s, a) if s in SOURCES else cell(s, a)
            for s in budget.scenarios for a in ("l-sac", "sac")]


def main(argv=None) -> int:
    run_table(argv, "table3", "Table 3: L-SAC vs SAC", cells, COLUMNS, paper="table3",
              figure="figure6")
    return 0


if __name__ == "__main__":
    sys.exit(main())
