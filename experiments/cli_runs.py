"""Train and evaluate through the command line (``python -m lt_sac.train``, ``python -m
lt_sac.evaluate``) in subprocesses, and read the run folders those commands write.

For the experiments whose results file must say exactly which commands made it
(``experiments.tsac_vs_sac``, ``experiments.heading_offset``): each command is recorded as a user
would type it from the repository root (``python`` for the interpreter, paths relative to the
root), with its wall-clock and the machine's 1-min load average before and after it (other work on
the CPUs slows every figure). The run folders are read as files, by their documented formats:
``config.json``, ``metrics.jsonl`` (one JSON object per chunk; the chunks that evaluated carry
``eval_*`` lists, one value per vmapped run) and ``summary.json`` (``status`` is ``finished`` once
the run ended normally).

A finished run folder is reused (its command is recorded with ``reused: true`` and no timing); an
unfinished one (a killed run) is deleted and trained again from scratch.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import subprocess
import sys
import time
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Sequence

ROOT = Path(__file__).resolve().parents[1]
QUICK_OPTIONS = ("--num-envs", "4", "--set", "hidden=[8]", "--set", "chunk_iterations=25",
                 "--set", "learning_starts=100", "--set", "batch_size=16", "--set",
                 "buffer_size=1000", "--set", "eval_every=1", "--set", "eval_trials=4",
                 "--set", "record_episodes=0")
"""``python -m lt_sac.train`` options of every ``--quick`` run: tiny networks, envs and chunks,
an evaluation of 4 trials after every chunk (so a curve exists), no recorded episodes."""


def parse_args(module: str, description: str, results_name: str,
               argv: Sequence[str] | None) -> argparse.Namespace:
    """The options every such experiment takes (``--quick``, ``--out FILE``, ``--runs DIR``),
    parsed, with their defaults filled in: run folders under ``experiments/runs/<name>/`` and
    the results file ``experiments/results/<results_name>`` (quick: in a ``quick/`` folder of
    each); ``command`` is the experiment's command as the results file records it."""
    name = module.rsplit(".", 1)[-1]
    p = argparse.ArgumentParser(prog=f"python -m {module}", description=description)
    p.add_argument("--quick", action="store_true", help="tiny budgets (CI): checks that the "
                                                        "results file is produced, not its values")
    p.add_argument("--out", type=Path, help=f"results file (default experiments/results/"
                                            f"{results_name}; quick: experiments/results/quick/)")
    p.add_argument("--runs", type=Path, help=f"run folders (default experiments/runs/{name}; "
                                             f"quick: experiments/runs/{name}/quick)")
    args = p.parse_args(argv)
    quick = ("quick",) if args.quick else ()
    args.runs = args.runs or ROOT.joinpath("experiments", "runs", name, *quick)
    args.out = args.out or ROOT.joinpath("experiments", "results", *quick, results_name)
    args.command = shown([sys.executable, "-m", module,
                          *(sys.argv[1:] if argv is None else argv)])
    return args


def shown(cmd: Sequence[str]) -> str:
    """``cmd`` as recorded: ``python`` for this interpreter, paths under the root made relative."""
    words = ["python" if w == sys.executable else w for w in cmd]
    root = str(ROOT) + os.sep
    return " ".join(w.replace(root, "") for w in words)


def machine() -> dict[str, Any]:
    """The CPU this runs on, the time it started (UTC) and the checkout's commit (``-dirty``:
    with uncommitted changes to tracked files), for the results file."""
    cpuinfo = Path("/proc/cpuinfo")
    models = [x.split(":", 1)[1].strip() for x in cpuinfo.read_text().splitlines()
              if x.startswith("model name")] if cpuinfo.is_file() else []
    git = subprocess.run(["git", "describe", "--always", "--dirty"], cwd=ROOT,
                         capture_output=True, text=True).stdout.strip()
    return dict(cpus=os.cpu_count(), cpu=models[0] if models else platform.machine(),
                date=datetime.now(timezone.utc).isoformat(timespec="seconds"), git=git or None,
                note="other processes may share these CPUs: each command records the 1-min "
                     "load average before and after it")


def run(cmd: Sequence[str]) -> dict[str, Any]:
    """Run ``cmd`` from the repository root; its record (command, wall-clock seconds, 1-min load
    average before and after). Raises ``RuntimeError`` with the end of its stderr if it fails."""
    print("$", shown(cmd), flush=True)
    load0, t0 = os.getloadavg()[0], time.perf_counter()
    proc = subprocess.run(list(cmd), cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                          text=True)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise RuntimeError(f"`{shown(cmd)}` exited with status {proc.returncode}:\n"
                           f"{proc.stderr[-3000:]}")
    return dict(command=shown(cmd), wall_s=round(wall, 1),
                loadavg_1min=[round(load0, 2), round(os.getloadavg()[0], 2)], reused=False)


def is_finished(run_dir: Path) -> bool:
    path = run_dir / "summary.json"
    return path.is_file() and json.loads(path.read_text()).get("status") == "finished"


def train(run_dir: Path, options: Sequence[str]) -> dict[str, Any]:
    """``python -m lt_sac.train OPTIONS --out RUN_DIR --quiet``, unless ``run_dir`` holds a finished
    run (then it is reused); the command's record (see ``run``)."""
    cmd = [sys.executable, "-m", "lt_sac.train", *options, "--out", str(run_dir), "--quiet"]
    if is_finished(run_dir):
        return dict(command=shown(cmd), reused=True)
    if run_dir.exists():
        shutil.rmtree(run_dir)
    run_dir.parent.mkdir(parents=True, exist_ok=True)
    return run(cmd)


def metrics(run_dir: Path) -> list[dict[str, Any]]:
    """The chunks of ``run_dir/metrics.jsonl``, in order."""
    with open(run_dir / "metrics.jsonl") as f:
        return [json.loads(line) for line in f if line.strip()]


def eval_curve(run_dir: Path, keys: Sequence[str]) -> list[dict[str, Any]]:
    """``{"env_steps": n, key: [one value per run], ...}`` for every chunk that evaluated."""
    return [dict(env_steps=m["env_steps"], **{k: m[k] for k in keys})
            for m in metrics(run_dir) if "eval_success" in m]


def summary(run_dir: Path) -> dict[str, Any]:
    return json.loads((run_dir / "summary.json").read_text())


def write_result(path: Path, result: dict[str, Any]) -> None:
    """``result`` as indented JSON at ``path`` (its folder made)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(result, indent=1) + "\n")
    print(f"wrote {path}", flush=True)
