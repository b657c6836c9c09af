"""What every benchmark shares: timing compiled calls under the machine's load, pairing two
timings for a ratio only when they were timed under the same load, and the results file.

The benchmarks run as scripts (``python benchmarks/NAME.py``), so this folder is on ``sys.path``
and they ``import harness``. How each one times and why: ``benchmarks/README.md``.

Timing (``Cell``, ``run_interleaved``): a cell is one compiled call ``carry -> carry`` (its
carry donated from call to call) doing ``ops`` operations (updates, inserts, env steps). It is
called once untimed (warm-up), then timed ``repeats`` times; a repeat is as many back-to-back
calls as fill ``min_time`` seconds, and the figure is the median over repeats of the seconds per
operation. Cells timed together are interleaved: every repeat visits every cell once, round
robin, so that a change of background load hits all of them alike.

Load: per repeat, the 1-min load average before and after it, the CPU seconds this process got
per wall second (``cpu_share``: about the cores it used), and the cores that OTHER processes kept
busy (``other_cores_busy``: the machine's busy CPU time from /proc/stat, less this process's, per
wall second; None off Linux; the hypervisor's steal counts, ``stolen_cores_repeats`` is that part
alone). A low ``cpu_share`` alone is not contention: XLA runs some ops on one thread.

Ratios (``comparisons``): the two cells of a pair must have been timed under the same load, within
``LOAD_TOLERANCE``: the means over their repeats of the 1-min load average (each repeat's start
and end) within 0.5, and of ``other_cores_busy`` within 0.25 core. Means over repeats, not over
time: interleaved cells take their repeats at the same moments however long each repeat lasts.
Otherwise the ratio is refused: ``ratio`` is None and ``refused`` says why.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import platform
import statistics
import subprocess
import sys
import time
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Callable, Iterable

import jax
import jaxlib
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
LOAD_TOLERANCE = dict(other_cores_busy=0.25, loadavg_1min=0.5)
"""Largest difference of two cells' loads for which their ratio is taken (see the docstring)."""


def int_list(text: str) -> tuple[int, ...]:
    """``"1,64,256"`` -> ``(1, 64, 256)`` (an argparse type: positive integers joined by ',')."""
    try:
        vals = tuple(int(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected integers joined by ','")
    if not vals or min(vals) < 1:
        raise argparse.ArgumentTypeError(f"{text!r}: expected positive integers")
    return vals


# ------------------------------------------------------------------------------------ timing
def cpu_seconds(stat: str = "/proc/stat") -> tuple[float, float] | tuple[None, None]:
    """(CPU seconds busy, of which stolen by the hypervisor) since boot, all processes (Linux
    ``/proc/stat``'s first line), or (None, None)."""
    try:
        with open(stat) as f:
            fields = [int(v) for v in f.readline().split()[1:]]
    except (OSError, ValueError):
        return None, None
    idle = fields[3] + (fields[4] if len(fields) > 4 else 0)  # idle + iowait
    tick = os.sysconf("SC_CLK_TCK")
    return (sum(fields[:8]) - idle) / tick, (fields[7] if len(fields) > 7 else 0) / tick


def compile_ahead(fn: Callable, *args, donate: tuple[int, ...] = (0,)) -> tuple[Callable, float]:
    """``jax.jit(fn)`` lowered and compiled for ``args`` (arguments ``donate`` donated), and the
    seconds that took."""
    t0 = time.perf_counter()
    compiled = jax.jit(fn, donate_argnums=donate).lower(*args).compile()
    return compiled, time.perf_counter() - t0


def fresh(tree: Any) -> Any:
    """A copy of ``tree`` with every leaf in its own buffer, on its own sharding (a sweep's state
    split over devices stays split): a donated carry must not hold one buffer twice (an init that
    sets target networks to the networks' own arrays does)."""
    return jax.tree_util.tree_map(lambda x: jax.device_put(x, x.sharding, may_alias=False), tree)


class Cell:
    """One timed thing: ``call(carry) -> carry`` (compiled, donating) doing ``ops`` operations per
    call, compiled in ``compile_s`` seconds; ``meta`` goes into its result as it is. A cell whose
    set-up failed has ``call = None`` and ``error`` set."""

    def __init__(self, name: str, call: Callable | None, carry: Any, ops: int, compile_s: float,
                 **meta: Any):
        self.name, self.call, self.carry, self.ops = name, call, carry, ops
        self.compile_s = compile_s
        self.meta = meta
        self.error: str | None = None
        self.calls, self.warm_s = 1, None
        self.per_op: list[float] = []
        self.loadavg: list[tuple[float, float]] = []
        self.other_busy: list[float | None] = []
        self.stolen: list[float | None] = []
        self.cpu_s = self.wall_s = 0.0

    @classmethod
    def failed(cls, name: str, exc: BaseException, **meta: Any) -> "Cell":
        cell = cls(name, None, None, 0, 0.0, **meta)
        cell.error = error_text(exc)
        return cell

    def warm(self, min_time: float) -> None:
        """One untimed call; sets how many calls fill ``min_time`` seconds."""
        t0 = time.perf_counter()
        self.carry = jax.block_until_ready(self.call(self.carry))
        self.warm_s = time.perf_counter() - t0
        self.calls = max(1, math.ceil(min_time / max(self.warm_s, 1e-6)))

    def repeat(self) -> None:
        """One timed repeat: ``calls`` back-to-back calls, with the load while they ran."""
        load0, (busy0, steal0) = os.getloadavg()[0], cpu_seconds()
        cpu0, t0 = time.process_time(), time.perf_counter()
        for _ in range(self.calls):
            self.carry = self.call(self.carry)
        jax.block_until_ready(self.carry)
        wall, cpu = time.perf_counter() - t0, time.process_time() - cpu0
        busy1, steal1 = cpu_seconds()
        self.per_op.append(wall / (self.calls * self.ops))
        self.loadavg.append((load0, os.getloadavg()[0]))
        self.cpu_s += cpu
        self.wall_s += wall
        known = busy0 is not None and busy1 is not None
        self.other_busy.append(max(0.0, busy1 - busy0 - cpu) / wall if known else None)
        self.stolen.append((steal1 - steal0) / wall if known else None)

    def result(self) -> dict[str, Any]:
        """Seconds per op (median, min, max and each repeat's, in order), the median's rate,
        the load (see the module docstring; ``loadavg_1min`` is [at the first repeat's start, at
        the last one's end], the ``_mean`` fields are means over repeats) and ``meta``; or the
        error."""
        if self.error:
            return dict(name=self.name, error=self.error, **self.meta)
        per = sorted(self.per_op)
        timed_ops = self.ops * self.calls * len(self.per_op)
        others = None if None in self.other_busy else self.other_busy
        walls = [t * self.calls * self.ops for t in self.per_op]
        return dict(
            name=self.name, seconds_per_op=statistics.median(per), seconds_per_op_min=per[0],
            seconds_per_op_max=per[-1], seconds_per_op_repeats=list(self.per_op),
            rate_per_s=1.0 / statistics.median(per), ops_per_call=self.ops,
            calls_per_repeat=self.calls, repeats=len(self.per_op), compile_s=self.compile_s,
            warmup_s=self.warm_s, ops_per_cpu_s=timed_ops / max(self.cpu_s, 1e-9),
            cpu_share=self.cpu_s / self.wall_s,
            other_cores_busy=others and sum(o * w for o, w in zip(others, walls)) / sum(walls),
            other_cores_busy_mean=others and statistics.fmean(others),
            other_cores_busy_repeats=others,
            stolen_cores_repeats=None if None in self.stolen else self.stolen,
            loadavg_1min=[self.loadavg[0][0], self.loadavg[-1][1]],
            loadavg_1min_mean=statistics.fmean(a + b for a, b in self.loadavg) / 2,
            loadavg_1min_repeats=[list(x) for x in self.loadavg], **self.meta)


def run_interleaved(cells: list[Cell], repeats: int, min_time: float, label: str) -> None:
    """Warm up every cell, then ``repeats`` rounds in which each cell is timed once. A cell whose
    warm-up fails gets ``error`` and is left out of the rounds; the others go on."""
    live = []
    for c in cells:
        if c.error:
            continue
        try:
            c.warm(min_time)
            live.append(c)
        except Exception as exc:  # an OOM or a failing op in one cell: keep the others
            c.error = error_text(exc)
            print(f"  {c.name}: warm-up failed: {c.error}", flush=True)
    for r in range(repeats):
        for c in live:
            c.repeat()
        print(f"  {label}: repeat {r + 1}/{repeats} done", flush=True)


def error_text(exc: BaseException) -> str:
    """``Type: first line of the message`` (at most 300 characters)."""
    first = str(exc).splitlines()[0] if str(exc) else ""
    return f"{type(exc).__name__}: {first}"[:300]


# ------------------------------------------------------------------------------------ ratios
def mean_load(row: dict[str, Any]) -> tuple[float | None, float | None]:
    """(1-min load average, cores other processes kept busy) of a result, each a mean over its
    repeats; for a result that has no ``_mean`` fields (one not timed by a ``Cell``, e.g. brax's
    own ``train()``): the mean of its ``loadavg_1min`` pair, and its ``other_cores_busy``."""
    load = row.get("loadavg_1min")
    loadavg = row.get("loadavg_1min_mean", sum(load) / len(load) if load else None)
    return loadavg, row.get("other_cores_busy_mean", row.get("other_cores_busy"))


def load_difference(a: dict[str, Any], b: dict[str, Any]) -> str | None:
    """Why the loads under which results ``a`` and ``b`` were timed differ by more than
    ``LOAD_TOLERANCE``, or None where they agree."""
    (la, oa), (lb, ob) = mean_load(a), mean_load(b)
    if la is None or lb is None:
        return "load average not recorded"
    if abs(la - lb) > LOAD_TOLERANCE["loadavg_1min"]:
        return (f"1-min load average {la:.2f} vs {lb:.2f} (tolerance "
                f"{LOAD_TOLERANCE['loadavg_1min']})")
    if oa is not None and ob is not None and abs(oa - ob) > LOAD_TOLERANCE["other_cores_busy"]:
        return (f"other processes kept {oa:.2f} vs {ob:.2f} cores busy (tolerance "
                f"{LOAD_TOLERANCE['other_cores_busy']} core)")
    return None


def comparisons(pairs: Iterable[tuple[dict[str, Any], dict | None, dict | None]],
                key: str) -> list[dict[str, Any]]:
    """One row per ``(labels, a, b)``: the labels, ``a[key]``, ``b[key]``, each one's load, and
    ``ratio = a[key] / b[key]``, or ``ratio`` None with ``refused`` saying why: one of them was
    not measured (absent or failed), or their loads differ (``load_difference``)."""
    rows = []
    for labels, a, b in pairs:
        row = dict(labels, a=None, b=None, ratio=None, refused=None)
        if a is None or b is None or key not in a or key not in b:
            row["refused"] = "not measured" if a is None or b is None else "a cell failed"
        else:
            row.update(a=a[key], b=b[key],
                       a_load=dict(zip(("loadavg_1min", "other_cores_busy"), mean_load(a))),
                       b_load=dict(zip(("loadavg_1min", "other_cores_busy"), mean_load(b))))
            row["refused"] = load_difference(a, b)
            if row["refused"] is None:
                row["ratio"] = a[key] / b[key]
        rows.append(row)
    return rows


# ------------------------------------------------------------------------------------ results
def git_commit() -> str | None:
    """``HEAD``'s commit, with ``+dirty: FOLDERS`` where ``envs/``, ``lt_sac/`` or
    ``benchmarks/`` have uncommitted changes; None outside a git checkout."""
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True,
                              text=True, timeout=10).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--", "envs", "lt_sac",
                                "benchmarks"], cwd=ROOT, capture_output=True, text=True,
                               timeout=10).stdout.split("\n")
    except (OSError, subprocess.SubprocessError):
        return None
    folders = sorted({line[3:].split("/")[0] + "/" for line in dirty if line.strip()})
    return (head + (f"+dirty: {' '.join(folders)}" if folders else "")) or None


def command_line() -> str:
    """This process's command as run from the repository root (paths under it made relative)."""
    root = str(ROOT) + os.sep
    return " ".join(w.replace(root, "") for w in (sys.executable, *sys.argv))


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def run_meta(**extra: Any) -> dict[str, Any]:
    """What every results file records about its run: when, where (versions, device, CPU,
    commit) and the load average at the start; plus ``extra``."""
    dev = jax.devices()[0]
    return dict(date=datetime.now(timezone.utc).isoformat(timespec="seconds"),
                python=platform.python_version(), jax=jax.__version__, jaxlib=jaxlib.__version__,
                backend=jax.default_backend(), device=f"{dev.platform}:{dev.device_kind}",
                cpu_count=os.cpu_count(), processor=cpu_model(), git=git_commit(),
                loadavg_start=list(os.getloadavg()), **extra)


def write_json(path: Path, result: dict[str, Any]) -> None:
    """``result`` as indented JSON at ``path``, after a first field ``command``: the command that
    made it (``command_line``). Its folder is made; numpy scalars and arrays become numbers and
    lists."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fields = {k: v for k, v in result.items() if k != "command"}
    text = json.dumps(dict(command=command_line(), **fields), indent=1, default=_json_default)
    path.write_text(text + "\n")


def _json_default(o: Any) -> Any:
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)
