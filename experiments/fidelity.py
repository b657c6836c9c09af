"""Fidelity (beyond the paper): the main Table 4 cells, LT-SAC and SAC on (c) and (f), trained and
tested with the simulator's fidelity options on (LiDAR range noise sigma 0.01 m, one step of
actuation latency, wheel coupling |v| + 0.08 |w| <= v_max) beside the same cells with them off.

    python -m experiments.fidelity [--quick] [--jobs 2]
"""
from __future__ import annotations

import sys

from experiments.common import Budget, Cell, cell, run_table

ARENAS = ("b", "c", "f")
"""(b) stands in for (c) in the quick budget, which has no (c)."""
FIDELITY = (("lidar_noise", 0.01), ("latency", True), ("wheel_coupling", True))
COLUMNS = (("scenario", "arena", 0), ("algo", "algorithm", 0), ("label", "fidelity", 0),
           ("seeds", "seeds", 0), ("S", "S", 2), ("L", "L (m)", 2), ("E_s", "E_s", 0),
           ("R", "R", 2), ("UEM", "UEM", 3), ("collision_static", "coll. static", 2),
           ("collision_moving", "coll. moving", 2), ("timeout", "timeout", 2))


def cells(budget: Budget) -> list[Cell]:
    arenas = [s for s in ARENAS if s in budget.scenarios]
    arenas = [s for s in arenas if s != "b"] or arenas
    return [c for s in arenas for a in ("lt-sac", "sac")
            for c in (cell(s, a, label="off"), cell(s, a, "fidelity", env=FIDELITY, label="on"))]


def main(argv=None) -> int:
    run_table(argv, "fidelity", "Fidelity options off vs on", cells, COLUMNS)
    return 0


if __name__ == "__main__":
    sys.exit(main())
