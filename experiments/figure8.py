"""Figure 8: example trajectories of LT-SAC and SAC on (b), (c), (e), (f) from each arena's fixed
start to its fixed goal (the path-length test's setting), recorded to MCAP
(``figure8_<cell>.mcap``, open in Foxglove) and drawn in ``figure8.png``. Uses the Table 4 cells
(trained if missing).

    python -m experiments.figure8 [--quick] [--jobs 2]
"""
from __future__ import annotations

import dataclasses
import json
import sys
import time

from experiments.common import (TARGETS, cell, config_of, parser, setup, train_cells,
                                write_timing)

ALGOS = ("lt-sac", "sac")
EPISODES = 2
"""Episodes recorded per cell (they differ by the movers' phases and the policy's seed run)."""


def record(c, budget, runs, path):
    """Record ``EPISODES`` deterministic episodes of run 0 of cell ``c`` with the fixed start and
    goal; returns (env, rollout arrays)."""
    import jax

    from lt_sac.checkpoint import load_checkpoint
    from lt_sac.evaluate import record_policy
    from lt_sac.train import Run

    config = config_of(c, budget, runs)
    config = dataclasses.replace(config, env=config.env + (("fixed_goal", True), ("fixed_start", True)))
    saved = json.loads((runs / c.name / "config.json").read_text())
    run = Run(config, saved["runs"])
    state, _ = load_checkpoint(runs / c.name / "checkpoint.npz", run.template)
    data = record_policy(run.trainer, jax.device_put(state.params), run.hyper, path, EPISODES)
    return run.trainer.env, data


def main(argv=None) -> int:
    args = parser(__doc__.split("\n")[0]).parse_args(argv)
    budget, out, runs = setup(args)
    t0 = time.time()
    arenas = [s for s in TARGETS if s in budget.scenarios]
    cells = [cell(s, a) for a in ALGOS for s in arenas]
    trained = train_cells(cells, budget, runs, args.jobs)

    from lt_sac.evaluate import episode_paths
    from lt_sac.plots import plot_trajectory_grid

    panels = []
    for c in cells:
        env, data = record(c, budget, runs, out / f"figure8_{c.name}.mcap")
        panels.append((env, *episode_paths(data), f"{c.algo.upper()} ({c.scenario})"))
    plot_trajectory_grid(panels, out / "figure8.png", columns=len(arenas))
    write_timing(out, "figure8", time.time() - t0, replace=trained > 0)
    print(f"figure8: {out / 'figure8.png'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
