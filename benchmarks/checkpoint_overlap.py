"""What a checkpoint every chunk costs a training run, written as the loop did before session 18
(``save_checkpoint`` between chunks) and as it does now (``CheckpointWriter``: on a worker thread
while the next chunk runs), against chunks with no checkpoint at all.

One compiled sweep (``lt_sac.sweep.Sweep``, the default 5 seeds vmapped on (f) with the recipe's
100 k-transition replay buffers, about the size of a generalist cell's 244 MB checkpoint) runs
``--rounds`` rounds; each round runs ``--chunks`` chunks in each mode, the modes in turn (so a
change of the machine's load hits all three alike): ``none`` (the chunk only), ``sync`` (the chunk,
then its checkpoint written before the next) and ``background`` (the chunk, then its checkpoint
handed to the writer). A mode's figure is the median over rounds of its seconds per chunk, the
cost its excess over ``none``'s, with the load of every round.

    python benchmarks/checkpoint_overlap.py [--chunks 4] [--rounds 3] [--seeds 5]
        [--out benchmarks/results/checkpoint_overlap.json]
"""
from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import jax

import harness
from lt_sac.checkpoint import CheckpointWriter, save_checkpoint
from lt_sac.config import make_config
from lt_sac.sweep import Sweep, sweep_runs, to_host

MODES = ("none", "sync", "background")


def time_mode(mode: str, sweep: Sweep, state, chunks: int, path: Path, writer: CheckpointWriter):
    """Run ``chunks`` chunks in ``mode``; the state after them and the seconds per chunk (the last
    background write included: it is waited for before the clock stops)."""
    t0 = time.perf_counter()
    for c in range(chunks):
        state, metrics = sweep.chunk(state, sweep.hyper)
        jax.block_until_ready(metrics)
        if mode == "sync":
            save_checkpoint(path, to_host(state), {"chunk": c})
        elif mode == "background":
            writer.submit(path, to_host(state), {"chunk": c})
    writer.wait()
    return state, (time.perf_counter() - t0) / chunks


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--chunks", type=int, default=4, help="chunks per mode and round (default 4)")
    p.add_argument("--rounds", type=int, default=3, help="rounds of the three modes (default 3)")
    p.add_argument("--seeds", type=int, default=5, help="seeds vmapped (default 5)")
    p.add_argument("--out", type=Path,
                   default=harness.ROOT / "benchmarks/results/checkpoint_overlap.json")
    args = p.parse_args(argv)
    for name in ("chunks", "rounds", "seeds"):
        if getattr(args, name) < 1:
            p.error(f"--{name} {getattr(args, name)} must be >= 1")
    config = make_config("recipe", scenario="f", seeds=args.seeds)
    sweep = Sweep(config, sweep_runs(config, {}))
    state = sweep.compile(True, alongside=sweep.start)
    state, _ = sweep.chunk(state, sweep.hyper)  # warm-up
    size_mb = sum(x.nbytes for x in jax.tree_util.tree_leaves(to_host(state))) / 2 ** 20
    writer = CheckpointWriter()
    rounds = []
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "checkpoint.npz"
        for _ in range(args.rounds):
            row = {"loadavg_1min_before": round(os.getloadavg()[0], 2)}
            for mode in MODES:
                state, row[mode] = time_mode(mode, sweep, state, args.chunks, path, writer)
            row["loadavg_1min_after"] = round(os.getloadavg()[0], 2)
            rounds.append(row)
    median = {m: statistics.median(r[m] for r in rounds) for m in MODES}
    cost = {m: median[m] - median["none"] for m in MODES[1:]}
    result = {**harness.run_meta(), "checkpoint_mb": round(size_mb, 1), "seeds": args.seeds,
              "steps_per_chunk": config.steps_per_chunk, "chunks_per_mode": args.chunks,
              "rounds": rounds, "median_s_per_chunk": median, "cost_s_per_chunk": cost,
              "background_over_sync_cost": cost["background"] / cost["sync"] if cost["sync"] > 0
              else None}
    for m in MODES:
        extra = f", +{cost[m]:.3f} s for its checkpoint" if m in cost else ""
        print(f"{m:>10}: {median[m]:.3f} s per chunk{extra}")
    print(f"checkpoint {size_mb:.0f} MB; background costs {result['background_over_sync_cost']} "
          f"of what a synchronous write costs")
    harness.write_json(args.out, result)
    return 0


if __name__ == "__main__":
    sys.exit(main())
