"""What every experiment shares: budgets, cells, training them once, evaluation, tables, figures.

A *cell* is one training run of one algorithm on one arena with several seeds vmapped in one
compile (``python -m lt_sac.train --seeds N``): its folder is ``RUNS/<cell name>``. A finished
cell (``summary.json`` says so) is reused by every experiment that needs it, a killed one resumes
from its checkpoint, so the entry points can be run in any order and re-run for free.
Cells run one after another, or ``--jobs N`` at a time in worker processes (about 2 on a 2-core
CPU: compiles are single-threaded).

Budgets (``FULL``, ``QUICK``): the ``fast`` preset unless a budget names another (64 x 2 networks, lr 1e-3, 16 envs, one update
per vector step, so the update-to-data ratio is 1/16) with ``seeds`` seeds per cell. Pretraining
stops after ``pretrain_episodes`` finished episodes (over all 16 envs, like the paper's counts);
target cells train for ``steps`` env steps. ``QUICK`` is for CI: tiny networks and budgets on
(a) and (b) only, checking that tables and figures are produced, not their values.

Rewards: every entry point runs with the ``fast`` preset's corrected heading term by default, and
with the paper's reward exactly as written under ``--reward paper`` (its own run and result
folders, ``paper-reward/``, sources retrained with that reward too).
"""
from __future__ import annotations

import argparse
import csv
import dataclasses
import fcntl
import json
import multiprocessing
import os
import platform
import shlex
import sys
import time
from concurrent.futures import ProcessPoolExecutor, ThreadPoolExecutor
from pathlib import Path
from typing import Any, Callable, Optional, Sequence

import numpy as np

from lt_sac.checkpoint import write_atomic
from lt_sac.config import ALGO_ENV, PRESET_ENV, make_config
from lt_sac.evaluation import evaluate_run, path_length
from lt_sac.plots import plot_training_curves
from lt_sac.runfolder import (CHECKPOINT, EVALUATION, SUMMARY, is_finished, read_metrics,
                              with_source, write_json)
from lt_sac.scoring import mean_ci95
from lt_sac.sweep import enable_cache
from lt_sac.train import CLI_DEFAULTS
from lt_sac.training_loop import train_run

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results"
RUNS = HERE / "runs"
PAPER = json.loads((HERE / "paper_tables.json").read_text())
"""The paper's Tables 2-4 as data (``paper_tables.json``)."""
STATIC_TARGETS, DYNAMIC_TARGETS = ("b", "c"), ("e", "f")
TARGETS = STATIC_TARGETS + DYNAMIC_TARGETS
SOURCE = {"b": "a", "c": "a", "e": "d", "f": "d"}
"""Pretraining arena of each target (the paper: (a) for static, (d) for dynamic targets)."""


@dataclasses.dataclass(frozen=True)
class Budget:
    seeds: int
    steps: int
    pretrain_episodes: int
    pretrain_steps: int
    trials: int
    scenarios: tuple
    """Arenas the experiments cover (each keeps those of its own arenas that are listed)."""
    overrides: tuple = ()
    """``TrainConfig`` fields on top of the ``fast`` preset, as ((name, value), ...)."""
    env: tuple = ()
    """Env options of every cell, as ((name, value), ...)."""
    path_test: bool = True
    """Run the fixed start-goal path-length test (L); without it L is the success test's."""
    preset: str = "fast"
    """The ``TrainConfig`` preset every cell starts from (``lt_sac.config.PRESETS``)."""
    quick: bool = False
    """The CI budget (``--quick``): an entry point may train only some of its cells, enough to
    produce every table and figure; their values are not read."""


FULL = Budget(seeds=5, steps=100_000, pretrain_episodes=1500, pretrain_steps=150_000, trials=100,
              scenarios=("a", "b", "c", "d", "e", "f"))
QUICK = Budget(seeds=2, steps=600, pretrain_episodes=4, pretrain_steps=600, trials=4,
               scenarios=("a", "b"),
               overrides=(("hidden", (8,)), ("num_envs", 4), ("chunk_iterations", 25),
                          ("learning_starts", 100), ("batch_size", 16), ("buffer_size", 1000),
                          ("eval_every", 0), ("record_episodes", 0)),
               env=(("episode_pairs", 16), ("random_layouts", 4)), path_test=False, quick=True)


@dataclasses.dataclass(frozen=True)
class Cell:
    """One multi-seed training run: ``algo`` on ``scenario`` with extra env options ``env``."""

    name: str
    scenario: str
    algo: str
    pretrained: Optional["Cell"] = None
    """The source cell (transfer algorithms)."""
    env: tuple = ()
    pretrain: bool = False
    """Stop by the pretraining episode budget instead of the step budget."""
    label: str = ""
    """What distinguishes the cell in its table (e.g. its reward)."""
    config: tuple = ()
    """``TrainConfig`` fields of this cell, on top of the budget's, as ((name, value), ...)."""


def cell(scenario: str, algo: str, tag: str = "", **kw: Any) -> Cell:
    """A cell named ``<algo>-<scenario>[-<tag>]``; transfer algorithms get their source cell."""
    name = f"{algo}-{scenario}" + (f"-{tag}" if tag else "")
    if "pretrained" not in kw and algo not in ("sac", "l-sac"):
        kw["pretrained"] = pretrain_cell(SOURCE[scenario], source_algo(algo))
    return Cell(name, scenario, algo, **kw)


def source_algo(algo: str) -> str:
    """The pretrained algorithm a transfer algorithm starts from: T-SAC transfers SAC (raw scan);
    LT-SAC, FT-SAC, F-SAC, residual and zero-shot transfer L-SAC (BIOM), as in the paper's Sec. 4.4,
    so that the transfer mechanisms of Table 4 start from the same policy."""
    return "sac" if algo == "t-sac" else "l-sac"


def pretrain_cell(scenario: str, algo: str) -> Cell:
    return Cell(f"{algo}-{scenario}-pretrain", scenario, algo, pretrain=True)


def config_of(c: Cell, budget: Budget, runs: Path):
    """The ``TrainConfig`` of cell ``c`` under ``budget`` with run folders in ``runs``."""
    env = {**dict(budget.env), **dict(c.env)}
    if ALGO_ENV[c.algo].get("reward") == "ibrm" and "reward" in PRESET_ENV[budget.preset]:
        env.setdefault("reward", "ibrm")  # the method keeps its own reward (LT-SAC's IBRM)
    kw: dict[str, Any] = dict(scenario=c.scenario, algo=c.algo, seeds=budget.seeds,
                              eval_trials=budget.trials, env=tuple(sorted(env.items())))
    if c.pretrain:
        kw.update(episodes=budget.pretrain_episodes, total_steps=budget.pretrain_steps)
    else:
        kw.update(total_steps=budget.steps)
    if c.pretrained:
        kw["pretrained"] = str(runs / c.pretrained.name)
    kw.update(dict(budget.overrides))
    kw.update(dict(c.config))
    return make_config(budget.preset, **kw)


def _train(args: tuple) -> tuple[str, float]:
    """Train one cell and evaluate it (worker-process entry; the evaluation reuses the training's
    compiled programs); returns (name, seconds)."""
    c, budget, runs = args
    enable_cache()  # as python -m lt_sac.train: cells with the same programs compile once
    run_dir = runs / c.name
    t0 = time.time()
    trained = train_run(with_source(config_of(c, budget, runs)), {}, run_dir,
                        resume=(run_dir / CHECKPOINT).is_file(), progress=False)
    if trained.summary["status"] != "finished":
        raise RuntimeError(f"cell {c.name}: {trained.summary['message']}")
    evaluate_cell((c, runs, budget), compiled=trained.sweep)
    return c.name, time.time() - t0


def parallel_map(f: Callable, items: Sequence, jobs: int, fresh: bool = False) -> list:
    """``[f(x) for x in items]``, in ``jobs`` spawned worker processes when ``jobs > 1``; with
    ``fresh``, each item in a spawned process of its own, ``jobs`` of them at a time."""
    spawn = multiprocessing.get_context("spawn")
    if fresh:
        def alone(x):
            with ProcessPoolExecutor(1, mp_context=spawn) as pool:
                return pool.submit(f, x).result()

        with ThreadPoolExecutor(max(1, min(jobs, len(items)))) as threads:
            return list(threads.map(alone, items))
    if jobs > 1 and len(items) > 1:
        with ProcessPoolExecutor(min(jobs, len(items)), mp_context=spawn) as pool:
            return list(pool.map(f, items))
    return [f(x) for x in items]


def with_sources(cells: Sequence[Cell]) -> list[Cell]:
    """``cells`` and the source cells they transfer from, each once, every source before the cells
    that need it: the grid of an entry point, in the order ``--list`` numbers it."""
    grid: dict[str, Cell] = {}

    def add(c: Cell):
        if c.pretrained is not None:
            add(c.pretrained)
        grid.setdefault(c.name, c)

    for c in cells:
        add(c)
    return list(grid.values())


def train_cells(cells: Sequence[Cell], budget: Budget, runs: Path, jobs: int = 1,
                log: Callable[[str], None] = print) -> int:
    """Train every cell of ``cells`` (and the source cells they transfer from) that has not
    finished, sources first; ``jobs`` cells at a time. JAX fixes its CPU device count when it
    starts, so when a cell sets ``cpu_devices`` every cell trains in a process of its own. Returns
    how many cells it trained."""
    pending = [c for c in with_sources(cells) if not is_finished(runs / c.name)]
    trained = len(pending)
    while pending:
        ready = [c for c in pending if c.pretrained is None or is_finished(runs / c.pretrained.name)]
        log(f"training {len(ready)} cell(s): {', '.join(c.name for c in ready)}")
        fresh = any(config_of(c, budget, runs).cpu_devices for c in ready)
        for name, seconds in parallel_map(_train, [(c, budget, runs) for c in ready], jobs, fresh):
            log(f"  {name}: {seconds:.0f} s")
        pending = [c for c in pending if c not in ready]
    return trained


CLI_FLAGS = {"scenario": "--scenario", "algo": "--algo", "seeds": "--seeds",
             "pretrained": "--pretrained"}
"""Config fields with a flag of their own in ``python -m lt_sac.train``; others go as ``--set``."""


def train_command(c: Cell, budget: Budget, runs: Path) -> list[str]:
    """The ``python -m lt_sac.train`` command (argv) that trains cell ``c`` into ``runs/<name>``:
    its config (``config_of``) as flags, ``--set`` for every field off the CLI's defaults for the
    preset and ``--env`` for every env option."""
    config = config_of(c, budget, runs)
    base = make_config(config.preset, **CLI_DEFAULTS)
    argv = [sys.executable.rsplit("/", 1)[-1], "-m", "lt_sac.train", "--preset", config.preset]
    for field in dataclasses.fields(config):
        value = getattr(config, field.name)
        if field.name in ("preset", "env", "source_env") or value is None:
            continue
        if field.name in CLI_FLAGS:
            argv += [CLI_FLAGS[field.name], str(value)]
        elif value != getattr(base, field.name):
            argv += ["--set", f"{field.name}={json.dumps(value)}"]
    for name, value in config.env:
        argv += ["--env", f"{name}={json.dumps(value)}"]
    return argv + ["--out", str(runs / c.name), "--quiet"]


def cached_evaluation(c: Cell, runs: Path, budget: Budget) -> Optional[dict[str, Any]]:
    """The cell's evaluation.json when it is newer than its run's summary and made with the
    budget's trials and path test."""
    run_dir = runs / c.name
    cache = run_dir / EVALUATION
    if cache.is_file() and cache.stat().st_mtime >= (run_dir / SUMMARY).stat().st_mtime:
        report = json.loads(cache.read_text())
        if report.get("trials") == budget.trials and \
                report.get("path_tested", True) == budget.path_test:
            return report
    return None


def evaluate_cell(args: tuple, compiled=None) -> dict[str, Any]:
    """``lt_sac.evaluation.evaluate_run`` of the cell of ``args = (cell, runs, budget)`` (reusing
    the ``compiled`` sweep that trained it, if given), cached in its folder as evaluation.json."""
    c, runs, budget = args
    report = cached_evaluation(c, runs, budget)
    if report is not None:
        return report
    enable_cache()
    run_dir = runs / c.name
    report = evaluate_run(run_dir, budget.trials, path_test=budget.path_test, compiled=compiled)
    report["trials"], report["path_tested"] = budget.trials, budget.path_test
    write_json(run_dir / EVALUATION, report)
    return report


def convergence_steps(run_dir: Path, e_s: Sequence[float]) -> list[float]:
    """Env steps (per env batch, as ``metrics.jsonl`` counts them) at which each run's convergence
    episode ``e_s`` was reached."""
    lines = read_metrics(run_dir)
    out = []
    for i, e in enumerate(e_s):
        cum = np.cumsum([np.atleast_1d(x["episodes"])[i] for x in lines])
        k = int(np.searchsorted(cum, e, side="left"))
        out.append(float(lines[min(k, len(lines) - 1)]["env_steps"]) if e > 0 else 0.0)
    return out


COLUMNS = ("S", "L", "E_s", "E_s_steps", "R", "UEM", "SPL", "collision_static",
           "collision_moving", "timeout", "stagnation")


def cell_values(c: Cell, report: dict[str, Any], runs: Path) -> dict[str, list[float]]:
    """Per-seed values of every column of ``COLUMNS`` for one evaluated cell."""
    rs = report["runs"]
    get = lambda f: [float("nan") if f(r) is None else float(f(r)) for r in rs]
    values = {"S": get(lambda r: r["success_test"]["success"]),
              "L": get(path_length),
              "E_s": get(lambda r: r["convergence_episode"]),
              "R": get(lambda r: r["final_return"]),
              "UEM": get(lambda r: r["uem"]),
              "SPL": get(lambda r: r["success_test"].get("spl")),
              "collision_static": get(lambda r: r["success_test"]["collision_static"]),
              "collision_moving": get(lambda r: r["success_test"]["collision_moving"]),
              "timeout": get(lambda r: r["success_test"]["timeout"]),
              "stagnation": get(lambda r: r["success_test"]["stagnation"])}
    if read_metrics(runs / c.name):
        values["E_s_steps"] = convergence_steps(runs / c.name, values["E_s"])
    else:  # nothing was trained (zero-shot): no convergence to speak of
        values["E_s"] = values["E_s_steps"] = [float("nan")] * len(rs)
    return values


def summary_row(c: Cell, values: dict[str, list[float]]) -> dict[str, Any]:
    """Mean and 95% half-width (Student t over seeds) of every column, plus the cell's name."""
    row: dict[str, Any] = {"scenario": c.scenario, "algo": c.algo, "cell": c.name,
                           "label": c.label, "seeds": len(values["S"])}
    for k in COLUMNS:
        row[k], row[f"{k}_ci95"] = mean_ci95(values[k])
    return row


def evaluate_rows(cells: Sequence[Cell], budget: Budget, runs: Path, jobs: int = 1) -> list[dict[str, Any]]:
    """One ``summary_row`` per cell, evaluating ``jobs`` cells at a time."""
    reports = {c.name: cached_evaluation(c, runs, budget) for c in cells}
    todo = [c for c in cells if reports[c.name] is None]
    done = parallel_map(evaluate_cell, [(c, runs, budget) for c in todo], jobs)
    reports.update({c.name: report for c, report in zip(todo, done)})
    return [summary_row(c, cell_values(c, reports[c.name], runs)) for c in cells]


def fmt(x: float, ci: Optional[float] = None, digits: int = 2) -> str:
    if x is None or not np.isfinite(x):
        return "n/a"
    s = f"{x:.{digits}f}"
    return s if ci is None or not np.isfinite(ci) else f"{s} ± {ci:.{digits}f}"


def write_table(rows: Sequence[dict[str, Any]], columns: Sequence[tuple[str, str, int]],
                stem: Path, title: str = "") -> tuple[Path, Path]:
    """``stem``.csv (every field of ``rows``) and ``stem``.md (``columns`` = (key, header,
    digits), each as mean ± 95% half-width when the row has ``<key>_ci95``)."""
    stem.parent.mkdir(parents=True, exist_ok=True)
    keys = list(dict.fromkeys(k for r in rows for k in r))
    with open(stem.with_suffix(".csv"), "w", newline="") as f:
        w = csv.DictWriter(f, keys)
        w.writeheader()
        w.writerows(rows)
    lines = [f"# {title}\n"] if title else []
    lines += ["| " + " | ".join(h for _, h, _ in columns) + " |", "|" + "---|" * len(columns)]
    for r in rows:
        cells_ = []
        for key, _, digits in columns:
            v = r.get(key)
            cells_.append(fmt(v, r.get(f"{key}_ci95"), digits) if isinstance(v, (int, float))
                          and not isinstance(v, bool) else str(v if v is not None else "n/a"))
        lines.append("| " + " | ".join(cells_) + " |")
    stem.with_suffix(".md").write_text("\n".join(lines) + "\n")
    return stem.with_suffix(".csv"), stem.with_suffix(".md")


def read_table(stem: Path) -> list[dict[str, Any]]:
    """The rows ``write_table`` wrote to ``stem``.csv, numbers parsed back (empty fields: None),
    so that a table can be rewritten with some of its rows replaced."""
    def value(text: str) -> Any:
        if text == "":
            return None
        for kind in (int, float):
            try:
                return kind(text)
            except ValueError:
                pass
        return text

    with open(stem.with_suffix(".csv"), newline="") as f:
        return [{k: value(v) for k, v in r.items()} for r in csv.DictReader(f)]


def replace_rows(stem: Path, rows: Sequence[dict[str, Any]], order: Sequence[str],
                 key: str) -> list[dict[str, Any]]:
    """``rows`` and the rows of the table at ``stem`` (``read_table``) that they do not replace
    (by ``row[key]``), those whose key is in ``order`` only, in the order of ``order``."""
    rank = {name: i for i, name in enumerate(order)}
    new = {r[key] for r in rows}
    kept = [r for r in read_table(stem) if r[key] in rank and r[key] not in new]
    return sorted(kept + list(rows), key=lambda r: rank[r[key]])


def add_only(p: argparse.ArgumentParser, what: str) -> None:
    """``--only NAME,...``: an entry point trains and evaluates only the named ``what`` and
    replaces their rows in the tables already in ``--out`` (``replace_rows``); the run folders of
    a grid measured over many sessions need not all be at hand. The recorded timing of the whole
    grid (``write_timing``) stays; each row has its cell's own seconds."""
    p.add_argument("--only", metavar="NAME,...", type=lambda text: [
        x.strip() for x in text.split(",") if x.strip()],
                   help=f"train and evaluate only these {what} and replace their rows in the "
                        "tables already in --out, keeping the other rows as they are")


def check_only(p: argparse.ArgumentParser, only: Sequence[str], allowed: Sequence[str],
               table: Path) -> None:
    """Exit 2 (``p.error``) naming an ``--only`` name not in ``allowed``, or a missing ``table``."""
    bad = sorted(set(only) - set(allowed))
    if bad:
        p.error(f"--only: unknown name(s) {bad}; allowed: {', '.join(allowed)}")
    if not table.with_suffix(".csv").is_file():
        p.error(f"--only: no table {table.with_suffix('.csv')} to replace rows in")


def parser(description: str) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=description)
    p.add_argument("--quick", action="store_true", help="tiny budgets (CI): checks that the "
                                                        "outputs are produced, not their values")
    p.add_argument("--out", type=Path, default=None,
                   help=f"results folder (default {RESULTS.relative_to(HERE.parent)}; "
                        "quick: <out>/quick)")
    p.add_argument("--runs", type=Path, default=None,
                   help=f"run folders (default {RUNS.relative_to(HERE.parent)}; quick: <runs>/quick)")
    p.add_argument("--jobs", type=_positive, default=1, help="cells trained at a time (default 1)")
    p.add_argument("--preset", choices=("fast", "recipe"), default=None,
                   help="the learner every cell starts from (default fast, as recorded); recipe: "
                        "the lt_sac.train default, each method keeping its own reward where it "
                        "defines one (LT-SAC's IBRM); runs and results in <runs>/recipe, <out>/recipe")
    p.add_argument("--reward", choices=REWARD_READINGS, default="corrected",
                   help="corrected (default): the fast preset's heading term -0.1|heading|; "
                        "paper: the reward exactly as written, for every cell and its sources "
                        "(runs and results in <runs>/paper-reward and <out>/paper-reward)")
    return p


def _positive(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"{value} must be >= 1")
    return value


REWARD_READINGS = ("corrected", "paper")
PROXIMITY = (("proximity_reward", -0.2), ("proximity_margin", 0.3))
"""A penalty per step near any obstacle: -0.2 at contact, 0 from 0.3 m of clearance on
(``envs.reward``), so that the policy keeps its distance from movers it cannot predict."""
PAPER_REWARD = (("heading_offset", 0.0),)
"""Env options of the paper's reward as written (Eq. 13-16: heading term 0.1 (pi - |heading|));
a cell that sets ``heading_offset`` itself (the reward study) keeps its own."""


def setup(args: argparse.Namespace) -> tuple[Budget, Path, Path]:
    """(budget, results folder, runs folder) of parsed ``args``."""
    budget = QUICK if args.quick else FULL
    out = args.out or (RESULTS / "quick" if args.quick else RESULTS)
    runs = args.runs or (RUNS / "quick" if args.quick else RUNS)
    if args.reward == "paper":
        budget = dataclasses.replace(budget, env=budget.env + PAPER_REWARD)
        out, runs = out / "paper-reward", runs / "paper-reward"
    if args.preset not in (None, "fast"):
        budget = dataclasses.replace(budget, preset=args.preset)
        out, runs = out / args.preset, runs / args.preset
    if args.quick:
        os.environ.setdefault("XLA_FLAGS", "--xla_backend_optimization_level=0")
    out.mkdir(parents=True, exist_ok=True)
    runs.mkdir(parents=True, exist_ok=True)
    return budget, out, runs


def write_timing(out: Path, name: str, seconds: float, replace: bool = True) -> None:
    """Record the wall-clock of an experiment (and the machine) in ``out``/timings.json, under an
    exclusive lock, so that entry points run side by side do not drop each other's entries.
    ``replace=False`` keeps an existing entry (a re-run that trained nothing, only re-read its
    finished runs, says nothing about the experiment's cost)."""
    cpuinfo = Path("/proc/cpuinfo")
    models = [x.split(":", 1)[1].strip() for x in cpuinfo.read_text().splitlines()
              if x.startswith("model name")] if cpuinfo.is_file() else []
    path = out / "timings.json"
    with open(out / ".timings.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        timings = json.loads(path.read_text()) if path.is_file() else {}
        if not replace and name in timings:
            return
        timings[name] = {"seconds": round(seconds, 1), "cpus": os.cpu_count(),
                         "machine": models[0] if models else platform.machine(),
                         "date": time.strftime("%Y-%m-%d")}
        write_atomic(path, (json.dumps(timings, indent=2, sort_keys=True) + "\n").encode())


def plot_curves(cells: Sequence[Cell], runs: Path, path: Path) -> Path:
    """Training curves (success and return against episodes) of ``cells`` in one figure."""
    return plot_training_curves([runs / c.name for c in cells], path)


def attach_paper(rows: list[dict[str, Any]], table: str) -> None:
    """Add the paper's value of every column it reports as ``paper_<column>`` (None where the
    paper has no number)."""
    for row in rows:
        ref = next((p for p in PAPER[table] if p["scenario"] == row["scenario"]
                    and p["algo"] == row["algo"]), None)
        for k in ("S", "L", "E_s", "R", "UEM"):
            if ref is not None and k in ref:
                row[f"paper_{k}"] = ref[k]


def grid_parser(description: str) -> argparse.ArgumentParser:
    """``parser`` plus the flags that run an entry point's grid one cell at a time (a cluster
    scheduler's job array): ``--list``, ``--cell I``, ``--collect``."""
    p = parser(description)
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--list", action="store_true",
                      help="print the grid's cells (index, name, the cell it needs first, the "
                           "exact train command) and exit")
    mode.add_argument("--cell", type=int, metavar="I",
                      help="train (unless finished) and evaluate cell I of --list, nothing else")
    mode.add_argument("--collect", action="store_true",
                      help="write the tables from finished cells, training nothing")
    return p


def print_grid(grid: Sequence[Cell], budget: Budget, runs: Path) -> None:
    """One tab-separated line per cell: index, name, index of the cell it needs first (or -), the
    train command."""
    index = {c.name: i for i, c in enumerate(grid)}
    for i, c in enumerate(grid):
        after = str(index[c.pretrained.name]) if c.pretrained is not None else "-"
        print(f"{i}\t{c.name}\t{after}\t{shlex.join(train_command(c, budget, runs))}")


def run_table(argv: Optional[Sequence[str]], name: str, title: str,
              make_cells: Callable[[Budget], list[Cell]], columns: Sequence[tuple[str, str, int]],
              paper: Optional[str] = None, figure: Optional[str] = None,
              annotate: Optional[Callable[[list, Path], None]] = None,
              after: Optional[Callable[[list, Path], None]] = None) -> list[dict[str, Any]]:
    """The common entry point: train ``make_cells(budget)``, evaluate them, write the table
    ``<out>/<name>.{csv,md}`` (with the paper's values of Table ``paper``), when ``figure`` one
    training-curve figure per arena, ``<out>/<figure>_<scenario>.png``, then ``after(rows, out)``.
    ``annotate(rows, runs)`` may add columns before the table is written. ``--list``, ``--cell``
    and ``--collect`` run the same grid one cell per process (``grid_parser``)."""
    p = grid_parser(title)
    args = p.parse_args(argv)
    budget, out, runs = setup(args)
    t0 = time.time()
    cells = make_cells(budget)
    grid = with_sources(cells)
    if args.list:
        print_grid(grid, budget, runs)
        return []
    if args.cell is not None:
        if not 0 <= args.cell < len(grid):
            p.error(f"--cell {args.cell} is out of range: the grid has cells 0..{len(grid) - 1} "
                    f"(--list)")
        c = grid[args.cell]
        if c.pretrained is not None and not is_finished(runs / c.pretrained.name):
            p.error(f"--cell {args.cell} ({c.name}) transfers from {c.pretrained.name}: run cell "
                    f"{grid.index(c.pretrained)} first")
        train_cells([c], budget, runs)
        evaluate_cell((c, runs, budget))
        print(f"{name}: cell {args.cell} ({c.name}) done in {time.time() - t0:.0f} s")
        return []
    if args.collect:
        missing = [f"{i} ({c.name})" for i, c in enumerate(grid) if not is_finished(runs / c.name)]
        if missing:
            p.error(f"--collect: cells not finished yet: {', '.join(missing)}")
    trained = train_cells(cells, budget, runs, args.jobs)
    rows = evaluate_rows(cells, budget, runs, args.jobs)
    if paper:
        attach_paper(rows, paper)
    if annotate is not None:
        annotate(rows, runs)
    write_table(rows, columns, out / name, title)
    if figure:
        for scenario in dict.fromkeys(c.scenario for c in cells):
            plot_curves([c for c in cells if c.scenario == scenario], runs,
                        out / f"{figure}_{scenario}.png")
    if after is not None:
        after(rows, out)
    write_timing(out, name, time.time() - t0, replace=trained > 0)
    print(f"{name}: {out / name}.md ({time.time() - t0:.0f} s)")
    return rows
