"""Generalisation (beyond the paper): SAC trained on ``random`` layouts (a pool of generated
arenas with connected free space), then tested zero-shot, without further training, on (a)-(f) and
on random layouts it never saw (another ``layout_seed``). The first row is the training pool itself.

    python -m experiments.generalisation [--quick] [--jobs 2]
"""
from __future__ import annotations

import sys

from experiments.common import Budget, Cell, cell, run_table

HELD_OUT_SEED = 1000
"""``layout_seed`` of the held-out layouts (training uses the default, 0)."""
COLUMNS = (("scenario", "test arena", 0), ("label", "policy", 0), ("seeds", "seeds", 0), ("S", "S", 2),
           ("SPL", "SPL", 2), ("collision_static", "coll. static", 2),
           ("collision_moving", "coll. moving", 2), ("timeout", "timeout", 2))


def cells(budget: Budget) -> list[Cell]:
    source = cell("random", "sac", label="training layouts")
    tests = [Cell(f"zero-shot-{s}-from-random", s, "zero-shot", source, label="zero-shot")
             for s in budget.scenarios]
    held_out = Cell("zero-shot-random-held-out", "random", "zero-shot", source,
                    env=(("layout_seed", HELD_OUT_SEED),), label="zero-shot, held-out layouts")
    return [source, held_out] + tests


def main(argv=None) -> int:
    run_table(argv, "generalisation", "Generalisation: trained on random layouts, tested zero-shot",
              cells, COLUMNS)
    return 0


if __name__ == "__main__":
    sys.exit(main())
