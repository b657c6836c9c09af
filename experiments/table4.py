"""Table 4 / Figures 7 and 9: LT-SAC (fusion transfer + BIOM + IBRM), L-SAC, FT-SAC (fine-tune
the pretrained networks), F-SAC (fine-tune with the first layer frozen) and SAC on (b), (c), (e),
(f), scored by S, L, E_s, R and UEM; plus ours: zero-shot (the pretrained L-SAC policy, no
training), residual (lt_sac.fusion.residual_agent), SPL and the collision split. Every transfer
cell starts from the L-SAC pretrained on (a) (static targets) or (d) (dynamic targets).

    python -m experiments.table4 [--quick] [--jobs 2]
"""
from __future__ import annotations

import sys
from pathlib import Path

from experiments.common import TARGETS, Budget, Cell, cell, run_table
from lt_sac.plots import plot_uem_bars

ALGOS = ("lt-sac", "l-sac", "ft-sac", "f-sac", "sac")
OURS = ("zero-shot", "residual")
COLUMNS = (("scenario", "arena", 0), ("algo", "algorithm", 0), ("seeds", "seeds", 0),
           ("S", "S", 2), ("paper_S", "paper S", 2), ("L", "L (m)", 2), ("paper_L", "paper L", 2),
           ("E_s", "E_s", 0), ("paper_E_s", "paper E_s", 0), ("R", "R", 2),
           ("paper_R", "paper R", 2), ("UEM", "UEM", 3), ("paper_UEM", "paper UEM", 3),
           ("SPL", "SPL", 2), ("collision_static", "coll. static", 2),
           ("collision_moving", "coll. moving", 2), ("timeout", "timeout", 2),
           ("stagnation", "stagnation", 2))


def cells(budget: Budget) -> list[Cell]:
    return [cell(s, a) for s in TARGETS if s in budget.scenarios for a in ALGOS + OURS]


def uem_bars(rows: list, out: Path) -> None:
    """Figure 9: UEM of the paper's five algorithms per arena."""
    plot_uem_bars([r for r in rows if r["algo"] in ALGOS], out / "figure9.png")


def main(argv=None) -> int:
    run_table(argv, "table4", "Table 4: transfer methods on the target arenas", cells, COLUMNS,
              paper="table4", figure="figure7", after=uem_bars)
    return 0


if __name__ == "__main__":
    sys.exit(main())
