"""What a run compiles before its first env step, cold and warm: ``python -m lt_sac.train`` as a
user runs it, three times one after another: with the persistent compilation cache off (cold),
with an empty cache folder (cold, filling it), and again with that folder (warm).

Each run's ``summary.json`` says how long the run took to reach its first chunk (``startup_s``:
building the env and networks, the compiles, init and the replay prefill) and how long each
ahead-of-time step took (``compile_s``: ``chunk``, ``alongside`` = init's compile and the prefill,
``evaluation``, which compiles in the background while the first chunks train); the process's
whole wall-clock (imports included) is measured here. The default run is the CLI's default (its
default preset on (a), init compiled at level 0: ``lt_sac.train.CLI_DEFAULTS``) cut to a few
chunks; ``--set FIELD=VALUE`` is passed to each run (``--set quick_compile=[]``: every program
compiled at XLA's default level, the CLI before session 16).

    python benchmarks/first_compile.py [--steps N] [--set FIELD=VALUE ...]
        [--out benchmarks/results/first_compile.json]
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import harness

MODES = ("no-cache", "empty-cache", "warm-cache")


def run_cli(steps: int, mode: str, cache: Path, out: Path, settings: list[str]) -> dict:
    """One CLI run in ``mode`` with ``--set`` ``settings``; its summary's start-up figures and the
    process's wall-clock."""
    argv = [sys.executable, "-m", "lt_sac.train", "--steps", str(steps), "--quiet", "--out", str(out)]
    argv += [x for item in settings for x in ("--set", item)]
    argv += ["--no-cache"] if mode == "no-cache" else ["--cache-dir", str(cache)]
    load = os.getloadavg()[0]
    t0 = time.time()
    done = subprocess.run(argv, cwd=harness.ROOT, capture_output=True, text=True)
    wall = time.time() - t0
    if done.returncode != 0:
        raise SystemExit(f"{mode}: python -m lt_sac.train failed:\n{done.stderr[-3000:]}")
    summary = json.loads((out / "summary.json").read_text())
    return {"mode": mode, "process_s": round(wall, 2), "startup_s": summary["startup_s"],
            "compile_s": summary["compile_s"], "train_s": summary["wall_time"],
            "loadavg_1min_before": round(load, 2), "loadavg_1min_after": round(os.getloadavg()[0], 2)}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--steps", type=int, default=18_000, help="env steps of each run (default "
                                                             "18000: the prefill and 2 chunks)")
    p.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                   help="passed to every run's python -m lt_sac.train")
    p.add_argument("--out", type=Path, default=harness.ROOT / "benchmarks/results/first_compile.json")
    args = p.parse_args(argv)
    if args.steps < 1:
        p.error(f"--steps {args.steps} must be >= 1")
    with tempfile.TemporaryDirectory() as tmp:
        rows = [run_cli(args.steps, mode, Path(tmp) / "cache", Path(tmp) / mode, args.set)
                for mode in MODES]
    print(f"{'mode':<12} {'process s':>9} {'start-up s':>10} {'chunk':>7} {'init+prefill':>12} "
          f"{'evaluation':>10} {'load':>9}")
    for r in rows:
        c = r["compile_s"]
        print(f"{r['mode']:<12} {r['process_s']:>9.1f} {r['startup_s']:>10.1f} {c.get('chunk', 0):>7.1f} "
              f"{c.get('alongside', 0):>12.1f} {c.get('evaluation', 0):>10.1f} "
              f"{r['loadavg_1min_before']:>4.1f}-{r['loadavg_1min_after']:.1f}")
    harness.write_json(args.out, {**harness.run_meta(steps=args.steps, settings=args.set), "runs": rows})
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
