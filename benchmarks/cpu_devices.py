"""What splitting the host CPU into JAX devices buys a vmapped sweep (``TrainConfig.cpu_devices``):
the training chunk of one run configuration of ``python -m lt_sac.train`` (its own arguments, after
``--``), compiled for each device count of ``--devices`` in a process of its own (JAX fixes the
count when it starts). The processes warm up, then take turns: each round times one repeat of
every count, one process at a time, the others stopped (SIGSTOP), so a change of load hits them
alike (``harness.Cell``: seconds per chunk iteration, with the load). Ratios against the first
count, under the same load only (``harness.comparisons``).

    python benchmarks/cpu_devices.py [--devices 1,5] [--repeats 3] [--min-time 5] [--quick]
        [--out benchmarks/results/cpu_devices.json] [-- TRAIN_ARGS...]

TRAIN_ARGS default to ``--seeds 5`` (the CLI's preset and scenario); every count must divide the
sweep's runs.
"""
from __future__ import annotations

import argparse
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import harness
from lt_sac.sweep import Sweep, enable_cache, sweep_runs
from lt_sac.train import build_parser, config_from_args

DEFAULT_TRAIN_ARGS = ["--seeds", "5"]


def child(train_args: list[str], devices: int, min_time: float) -> None:
    """One device count's process: compile and warm the chunk, print ``ready``, then time a repeat
    per ``go`` line on stdin; at ``end`` print the cell's result (one JSON line)."""
    config, sweep = config_from_args(build_parser().parse_args(
        train_args + ["--set", f"cpu_devices={devices}"]))
    enable_cache()  # as the CLI: the compiles are not what is timed here
    compiled = Sweep(config, sweep_runs(config, sweep))
    state = compiled.start()
    t0 = time.perf_counter()
    chunk = compiled.compile_program("chunk")
    cell = harness.Cell(f"{devices} device(s)", lambda s: chunk(s, compiled.hyper)[0], state,
                        config.chunk_iterations, time.perf_counter() - t0,
                        devices=devices, sharded_over=compiled.n_devices, runs=len(compiled.runs),
                        env_steps_per_op=config.num_envs * len(compiled.runs))
    cell.warm(min_time)
    print("ready", flush=True)
    for line in sys.stdin:
        if line.strip() == "end":
            break
        cell.repeat()
        print("done", flush=True)
    print(json.dumps(cell.result()), flush=True)


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    train_args = argv[argv.index("--") + 1:] if "--" in argv else DEFAULT_TRAIN_ARGS
    own = argv[:argv.index("--")] if "--" in argv else argv
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--devices", type=harness.int_list, default=(1, 5))
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--min-time", type=float, default=5.0)
    p.add_argument("--quick", action="store_true", help="one short repeat")
    p.add_argument("--child", type=int, help=argparse.SUPPRESS)  # a device count's process
    p.add_argument("--out", type=Path, default=harness.ROOT / "benchmarks/results/cpu_devices.json")
    args = p.parse_args(own)
    if args.quick:
        args.repeats, args.min_time = 1, 0.5
    if args.repeats < 1 or not args.min_time > 0:
        p.error(f"--repeats {args.repeats} must be >= 1 and --min-time {args.min_time} > 0")
    if args.child is not None:
        child(train_args, args.child, args.min_time)
        return 0
    try:  # every count checked (as the CLI checks it) before any process starts
        for n in args.devices:
            config_from_args(build_parser().parse_args(train_args + ["--set", f"cpu_devices={n}"]))
    except (ValueError, TypeError) as e:
        p.error(str(e))
    procs = []
    for n in args.devices:  # one at a time: a compile beside another would skew its warm-up
        procs.append(subprocess.Popen([sys.executable, __file__, "--child", str(n), "--min-time",
                                       str(args.min_time), "--", *train_args],
                                      stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True))
        if procs[-1].stdout.readline().strip() != "ready":
            raise RuntimeError(f"the process of {n} device(s) failed (exit {procs[-1].wait()})")
    for proc in procs:  # stopped except while timed: an idle JAX process still spends CPU
        proc.send_signal(signal.SIGSTOP)
    for r in range(args.repeats):
        for proc in procs:
            proc.send_signal(signal.SIGCONT)
            proc.stdin.write("go\n")
            proc.stdin.flush()
            proc.stdout.readline()
            proc.send_signal(signal.SIGSTOP)
        print(f"  round {r + 1}/{args.repeats} done", flush=True)
    for proc in procs:
        proc.send_signal(signal.SIGCONT)
    cells = []
    for proc in procs:
        proc.stdin.write("end\n")
        proc.stdin.flush()
        cells.append(json.loads(proc.stdout.readline()))
        proc.wait()
    base = cells[0]
    print(f"{'devices':>7} {'s per iteration':>15} {'env steps/s':>11} {'cpu share':>9} "
          f"{'ratio to ' + str(args.devices[0]):>10}")
    ratios = harness.comparisons([({"devices": c["devices"], "against": base["devices"]}, base, c)
                                  for c in cells[1:]], "seconds_per_op")  # speed-ups
    for c in cells:
        ratio = next((x["ratio"] for x in ratios if x["devices"] == c["devices"]), None)
        print(f"{c['devices']:>7} {c['seconds_per_op']:>15.5f} "
              f"{c['env_steps_per_op'] / c['seconds_per_op']:>11.0f} {c['cpu_share']:>9.2f} "
              f"{'-' if ratio is None else f'{ratio:.2f}x':>10}")
    harness.write_json(args.out, {**harness.run_meta(train_args=train_args), "cells": cells,
                                  "speedups": ratios})
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
