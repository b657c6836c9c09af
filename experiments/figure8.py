"""Figure 8: example trajectories of LT-SAC and SAC on (b), (c), (e), (f) from each arena's fixed
start to its fixed goal (the path-length test's setting), recorded to MCAP
(``figure8_<cell>.mcap``, open in Foxglove) and drawn in ``figure8.png``. Uses the Table 4 cells
(trained if missing).

    python -m experiments.figure8 [--quick] [--jobs 2]
"""
from __future__ import annotations

import sys
import time

import jax

from experiments.common import TARGETS, cell, parser, setup, train_cells, write_timing
from lt_sac.evaluation import FIXED_ENDS, load_run
from lt_sac.plots import plot_trajectory_grid
from lt_sac.rollout import episode_paths, record_rollout

ALGOS = ("lt-sac", "sac")
EPISODES = 2
"""Episodes recorded per cell (they differ by the movers' phases and the policy's seed run)."""


RECORD_SEED = 777


def record(c, runs, path):
    """Record ``EPISODES`` deterministic episodes of run 0 of cell ``c`` with the fixed start and
    goal; returns (env, rollout records)."""
    compiled, state = load_run(runs / c.name, env=FIXED_ENDS)
    env = compiled.trainer.env
    records = record_rollout(env, compiled.policy(state, 0), jax.random.PRNGKey(RECORD_SEED),
                             EPISODES, path)
    return env, records


def main(argv=None) -> int:
    args = parser(__doc__.split("\n")[0]).parse_args(argv)
    budget, out, runs = setup(args)
    t0 = time.time()
    arenas = [s for s in TARGETS if s in budget.scenarios]
    cells = [cell(s, a) for a in ALGOS for s in arenas]
    trained = train_cells(cells, budget, runs, args.jobs)
    panels = []
    for c in cells:
        env, data = record(c, runs, out / f"figure8_{c.name}.mcap")
        panels.append((env, *episode_paths(data), f"{c.algo.upper()} ({c.scenario})"))
    plot_trajectory_grid(panels, out / "figure8.png", columns=len(arenas))
    write_timing(out, "figure8", time.time() - t0, replace=trained > 0)
    print(f"figure8: {out / 'figure8.png'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
