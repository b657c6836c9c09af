"""The experiments' ``--quick`` mode: every entry point trains what it needs on tiny budgets (runs
are shared between entry points, as in the full grid) and writes its table and figures. Values are
not checked (these budgets are far too small to learn); what is checked is that each table has a
row per cell with every column, and the files exist and parse."""
import csv
import dataclasses
import importlib
import json
import os
import subprocess
import sys
from pathlib import Path

import shlex
from concurrent.futures import ThreadPoolExecutor

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from envs import fidelity
from envs.config import EnvConfig
from experiments import generalist, scripted
from experiments.common import (QUICK, cell, config_of, parser, read_table, setup, train_cells,
                                train_command, write_timing)
from lt_sac import train as train_cli
from lt_sac.fusion import observation_mismatch, observation_options
from lt_sac.runfolder import is_finished, read_config, write_json

ROOT = Path(__file__).resolve().parents[1]
COUPLING = fidelity.NAMES.index("coupling")

ENTRY_POINTS = [  # module, files it must write, rows of its table
    ("pretrain", ["pretrain.md", "pretrain.csv", "pretrain_curves_a.png"], 2),
    ("table2", ["table2.md", "table2.csv", "figure5_b.png"], 2),
    ("table3", ["table3.md", "table3.csv", "figure6_a.png", "figure6_b.png"], 4),
    ("table4", ["table4.md", "table4.csv", "figure7_b.png", "figure9.png"], 7),
    ("figure8", ["figure8.png", "figure8_lt-sac-b.mcap", "figure8_sac-b.mcap"], None),
    ("rewards", ["rewards.md", "rewards.csv", "rewards_curves_a.png"], 3),
    ("generalisation", ["generalisation.md", "generalisation.csv"], 4),
    ("fidelity", ["fidelity.md", "fidelity.csv"], 4),
    ("scripted", ["scripted.md", "scripted.csv"], 2),
    ("best", ["best.md", "best.csv", "best_curves_b.png"], 1),
    ("generalist", ["generalist.md", "generalist.csv", "generalist_zero_shot.md",
                    "generalist_sensitivity.csv", "generalist_families.md"], 1),
]


CHAINS = (("table2", "table3", "table4", "figure8", "fidelity"),
          ("best", "rewards", "generalisation", "scripted", "generalist"))
"""After ``pretrain``, two chains of entry points that share no cell (in each, later ones reuse
earlier runs: ``fidelity``'s baselines are ``table4``'s sac-b and lt-sac-b; ``best`` needs only
``pretrain``'s source), run side by side, one cell at a time each, to keep both cores busy without
spawning worker pools; balanced by the entry points' timings of a suite run."""
assert sorted(sum(CHAINS, ("pretrain",))) == sorted(e[0] for e in ENTRY_POINTS)


def _cell_names(module: str) -> set:
    """The names of the quick-mode cells ``experiments.<module>`` trains, sources included."""
    grid = importlib.import_module(f"experiments.{module}")
    made = grid.cells(True) if module == "generalist" else grid.cells(QUICK)
    names, todo = set(), list(made)
    while todo:
        c = todo.pop()
        names.add(c.name)
        todo += [c.pretrained] if c.pretrained is not None else []
    return names


def test_the_chains_share_no_cell_but_the_pretrained_ones():
    """Two chains that trained one cell at once would write one run folder from two processes."""
    pretrained = _cell_names("pretrain")
    trained = [set().union(*[_cell_names(m) for m in chain if hasattr(
        importlib.import_module(f"experiments.{m}"), "cells")]) - pretrained for chain in CHAINS]
    assert trained[0] and trained[1] and not trained[0] & trained[1], trained[0] & trained[1]


@pytest.fixture(scope="module")
def cache_env(tmp_path_factory):
    """The environment of the experiments' processes: one compile cache for all of them."""
    return {**os.environ, "LT_SAC_CACHE_DIR": str(tmp_path_factory.mktemp("jax-cache"))}


@pytest.fixture(scope="module")
def folders(tmp_path_factory, cache_env):
    """Run every entry point once as CI would, ``python -m experiments.<name> --quick``."""
    out, runs = tmp_path_factory.mktemp("results"), tmp_path_factory.mktemp("runs")
    env = cache_env

    def run(modules, jobs=1):
        for module in modules:
            done = subprocess.run([sys.executable, "-m", f"experiments.{module}", "--quick",
                                   "--jobs", str(jobs), "--out", str(out), "--runs", str(runs)],
                                  cwd=ROOT, env=env, capture_output=True, text=True)
            assert done.returncode == 0, f"{module}: {done.stderr[-3000:]}"

    run(["pretrain"], jobs=2)  # its two cells in worker processes, as --jobs N runs them
    with ThreadPoolExecutor(len(CHAINS)) as pool:
        for future in [pool.submit(run, chain) for chain in CHAINS]:
            future.result()
    return out, runs


@pytest.mark.slow
@pytest.mark.parametrize("module, files, rows", ENTRY_POINTS, ids=[e[0] for e in ENTRY_POINTS])
def test_quick_mode_writes_tables_and_figures(folders, module, files, rows):
    out, _ = folders
    for name in files:
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    if rows is not None:
        with open(out / f"{module}.csv") as f:
            table = list(csv.DictReader(f))
        assert len(table) == rows
        assert all(r["scenario"] for r in table)
        md = (out / f"{module}.md").read_text().splitlines()
        assert len([x for x in md if x.startswith("| ") and "---" not in x]) == rows + 1
    timings = json.loads((out / "timings.json").read_text())
    assert timings[module]["seconds"] > 0


@pytest.mark.slow
def test_table_rows_carry_the_papers_numbers(folders):
    out, _ = folders
    with open(out / "table4.csv") as f:
        rows = {r["algo"]: r for r in csv.DictReader(f)}
    assert float(rows["lt-sac"]["paper_UEM"]) == pytest.approx(0.420)
    assert float(rows["sac"]["paper_S"]) == pytest.approx(0.89)
    assert "paper_UEM" not in rows["residual"] or rows["residual"]["paper_UEM"] == ""


def test_bad_jobs_is_rejected(tmp_path):
    done = subprocess.run([sys.executable, "-m", "experiments.scripted", "--quick", "--jobs", "0",
                           "--out", str(tmp_path)], cwd=ROOT, capture_output=True, text=True)
    assert done.returncode == 2 and "argument --jobs: 0 must be >= 1" in done.stderr
    assert "Traceback" not in done.stderr


def test_paper_reward_reading_reaches_every_cell_and_its_source(tmp_path):
    args = parser("t").parse_args(["--quick", "--reward", "paper", "--out", str(tmp_path / "o"),
                                   "--runs", str(tmp_path / "r")])
    budget, out, runs = setup(args)
    assert (out, runs) == (tmp_path / "o" / "paper-reward", tmp_path / "r" / "paper-reward")
    target = cell("b", "sac")
    for c in (target, cell("b", "lt-sac").pretrained):  # a target cell and a source cell
        options = config_of(c, budget, runs).env_options()
        assert options["heading_offset"] == 0.0  # the fast preset's pi is overridden
    corrected = config_of(target, QUICK, runs).env_options()["heading_offset"]
    assert corrected == pytest.approx(3.141592653589793)
    # A cell that sets the heading term itself keeps it.
    own = cell("a", "sac", "x", env=(("heading_offset", 1.0),))
    assert config_of(own, budget, runs).env_options()["heading_offset"] == 1.0


def test_a_rerun_that_trained_nothing_keeps_the_recorded_timing(tmp_path):
    write_timing(tmp_path, "table2", 640.0)
    write_timing(tmp_path, "table2", 3.0, replace=False)  # every cell already finished
    write_timing(tmp_path, "table3", 4.0, replace=False)  # no entry yet: recorded
    timings = json.loads((tmp_path / "timings.json").read_text())
    assert (timings["table2"]["seconds"], timings["table3"]["seconds"]) == (640.0, 4.0)
    write_timing(tmp_path, "table2", 700.0)  # a run that trained replaces it
    assert json.loads((tmp_path / "timings.json").read_text())["table2"]["seconds"] == 700.0


def _experiment(*argv, env=None):
    done = subprocess.run([sys.executable, "-m", *argv], cwd=ROOT, env=env, capture_output=True,
                          text=True)
    assert done.returncode == 0, done.stderr[-3000:]
    return done.stdout


@pytest.mark.slow
def test_the_grid_one_cell_per_process_gives_the_local_table(folders, cache_env, tmp_path):
    """list -> each cell in its own process (as a scheduler's job array runs them) -> collect: the
    same table as the one local run of ``folders``."""
    env = cache_env
    where = ["--quick", "--out", str(tmp_path / "out"), "--runs", str(tmp_path / "runs")]
    listed = _experiment("experiments.pretrain", "--list", *where, env=env).splitlines()
    assert [line.split("\t")[:3] for line in listed] == [
        ["0", "sac-a-pretrain", "-"], ["1", "l-sac-a-pretrain", "-"]]
    done = subprocess.run([sys.executable, "-m", "experiments.pretrain", "--collect", *where],
                          cwd=ROOT, env=env, capture_output=True, text=True)
    assert done.returncode == 2 and "0 (sac-a-pretrain)" in done.stderr  # nothing trained yet
    with ThreadPoolExecutor(2) as pool:
        list(pool.map(lambda i: _experiment("experiments.pretrain", "--cell", str(i), *where, env=env),
                      range(len(listed))))
    _experiment("experiments.pretrain", "--collect", *where, env=env)
    local, _ = folders
    assert (tmp_path / "out" / "pretrain.csv").read_text() == (local / "pretrain.csv").read_text()


@pytest.mark.slow  # a spawned process that compiles: about 15 s
def test_a_cell_that_splits_the_cpu_trains_in_a_process_of_its_own(tmp_path):
    """JAX fixes its CPU device count when it starts (this process: one device, JAX already
    running), so a cell with ``cpu_devices=2`` can only train in a fresh process."""
    args = parser("t").parse_args(["--quick", "--out", str(tmp_path / "o"), "--runs", str(tmp_path / "r")])
    budget, _, runs = setup(args)
    split = cell("a", "sac", "split", config=(("cpu_devices", 2),))
    assert len(jax.devices()) == 1
    assert train_cells([split], budget, runs) == 1
    assert is_finished(runs / split.name)
    assert read_config(runs / split.name).config.cpu_devices == 2
    assert len(jax.devices()) == 1


def test_listed_commands_make_the_cells_config(tmp_path):
    """The train command ``--list`` prints parses (``python -m lt_sac.train``'s own parser) to the
    config the cell trains with."""
    args = parser("t").parse_args(["--quick", "--out", str(tmp_path / "o"), "--runs", str(tmp_path / "r")])
    budget, _, runs = setup(args)
    for c in (cell("b", "sac"), cell("a", "sac", "x", env=(("heading_offset", 1.0),)),
              cell("b", "lt-sac").pretrained):
        argv = shlex.split(shlex.join(train_command(c, budget, runs)))
        assert argv[1:3] == ["-m", "lt_sac.train"]
        parsed, sweep = train_cli.config_from_args(train_cli.build_parser().parse_args(argv[3:]))
        assert parsed == config_of(c, budget, runs) and sweep == {}


def test_geodesic_cells_are_tested_on_the_goals_of_every_other_cell():
    budget = generalist.FULL
    geodesic = [c for c in generalist.cells() if dict(c.env).get("reward") == "geodesic"]
    assert geodesic
    assert any("privileged" in dict(c.env) for c in geodesic)
    plain = generalist.tests(budget, False)
    for c in geodesic:
        shaped = generalist.tests(budget, False, generalist.unshaped(c))
        assert [t[0] for t in shaped] == [t[0] for t in plain]
        for (_, scenario, env, _) in shaped:
            trained = EnvConfig(scenario=scenario, **dict(c.env))
            tested = EnvConfig(scenario=scenario, **dict(tuple(c.env) + tuple(env)))
            assert trained.goal_points > 0 and tested.goal_points == 0
            assert tested.reward == "potential" and "geodesic" not in tested.privileged
            # what the critics alone saw of the fidelity, they still see (the policy never does)
            assert ("fidelity" in tested.privileged) == ("fidelity" in trained.privileged)
    assert generalist.unshaped(generalist.cells()[1]) == ()  # an unshaped cell: its own options


def test_a_cell_trained_with_wheel_coupling_meets_each_tests_own_randomisation():
    coupled = [c for c in generalist.cells() if "randomize" in dict(c.env)
               and fidelity.spec_of(EnvConfig(**dict(c.env))).ranges[COUPLING] == (1.0, 1.0)]
    assert coupled
    for c in coupled:
        for name, scenario, env, _ in generalist.tests(generalist.FULL, False, generalist.unshaped(c)):
            tested = fidelity.spec_of(EnvConfig(scenario=scenario, **dict(tuple(c.env) + tuple(env))))
            drawn = dict((n, (lo, hi)) for n, lo, hi in dict(env)["randomize"])
            assert tested.ranges[COUPLING] == drawn.get("coupling", (0.0, 0.0)), name


def test_a_cell_trained_on_harder_layouts_is_held_out_on_the_pool_of_every_other_cell():
    harder = [c for c in generalist.cells() if {"difficulty", "family_difficulty"} & set(dict(c.env))]
    assert {"difficulty", "family_difficulty"} <= set().union(*(dict(c.env) for c in harder))
    for c in harder:
        for name, scenario, env, _ in generalist.tests(generalist.FULL, False, generalist.unshaped(c)):
            tested = EnvConfig(scenario=scenario, **dict(tuple(c.env) + tuple(env)))
            if name.startswith("held-out"):
                assert tested.difficulty == generalist.HELD_OUT_DIFFICULTY == EnvConfig().difficulty
                assert tested.family_difficulty == ()


@pytest.mark.slow
def test_a_robot_standing_still_is_hit_only_by_movers():
    f = scripted.scripted_success("f", 200, controller=scripted.stand_still, seconds=scripted.STILL_S)
    a = scripted.scripted_success("a", 50, controller=scripted.stand_still, seconds=scripted.STILL_S)
    assert f["collision_moving"] > 0.05 and f["collision_static"] == 0 and f["success"] == 0
    assert a["collision_moving"] == a["collision_static"] == a["success"] == 0  # (a): no movers


@pytest.mark.slow
def test_the_planner_that_sees_the_movers_avoids_what_the_blind_controller_hits():
    """On (f), whose failures are the movers: the planner against the go-to-goal controller, on the
    same trials; and it refuses to drive into a mover parked across its path."""
    blind = scripted.scripted_success("f", 100)
    planned = scripted.scripted_success("f", 100, controller=scripted.oracle_planner,
                                        oracle_inputs=("movers",))
    assert blind["collision_moving"] > 0.2  # a third of the trials (scripted.md)
    assert planned["collision_moving"] <= 0.05 and planned["success"] >= 0.9
    env = envs.make("f", oracle_inputs=("movers",))
    act = scripted.oracle_planner(env)
    obs = np.zeros(env.observation_size, np.float32)
    beams = env.observer.scan_size
    obs[:beams] = 1.0  # nothing in range
    obs[beams:beams + 2] = (0.0, 2.0 / env.diagonal)  # the goal 2 m straight ahead
    ahead = np.asarray(act(None, jnp.asarray(obs), None))
    assert ahead[0] == 1.0 and abs(ahead[1]) < 1e-6  # full speed, straight on
    obs[beams + 4:beams + 8] = (0.4 / env.config.range_max, 0.0, 0.0, 0.0)  # a mover 0.4 m ahead
    blocked = np.asarray(act(None, jnp.asarray(obs), None))
    assert blocked[0] == -1.0 or abs(blocked[1]) > 0.2  # it stops or turns, never drives on


def test_every_generalist_cell_is_a_valid_config_and_its_source_fits_it():
    """Each cell's ``TrainConfig`` passes its own checks (a combination it refuses would fail only
    after the source trained); a transfer cell's source is a cell of the grid, listed before it,
    whose observation its actor can act on."""
    grid = generalist.cells()
    assert len({c.name for c in grid}) == len({c.label for c in grid}) == len(grid)
    transfers = [c for c in grid if c.pretrained is not None]
    assert transfers
    for c in grid:
        config_of(c, generalist.FULL, Path("runs"))
    for c in transfers:
        assert grid.index(c.pretrained) < grid.index(c)
        source = config_of(c.pretrained, generalist.FULL, Path("runs")).env_options()
        target = dataclasses.replace(  # as lt_sac.runfolder.with_source makes it for training
            config_of(c, generalist.FULL, Path("runs")),
            source_env=tuple(sorted(observation_options(source).items()))).env_options()
        assert observation_mismatch(source, target, c.algo) == {}, c.name


def test_generalist_only_replaces_the_named_cells_rows_in_every_table(tmp_path, monkeypatch):
    """``--only``: each of the four tables gets the named cell's new row, and keeps every other
    row it had, in the grid's order."""
    grid = generalist.cells()
    for c in grid:  # every cell finished: nothing to train
        (tmp_path / "runs" / c.name).mkdir(parents=True)
        write_json(tmp_path / "runs" / c.name / "summary.json", {"status": "finished"})
    names = [t[0] for t in generalist.tests(generalist.FULL, False)]

    def reports(value):
        run = {"success": value, "cvar": value, "per_layout": [value] * len(generalist.FAMILIES)}
        return {name: {"runs": [run, run]} for name in names}

    monkeypatch.setattr(generalist, "pool_reports", lambda c, *args: reports(0.25))
    where = ["--out", str(tmp_path / "out"), "--runs", str(tmp_path / "runs")]
    assert generalist.main(where) == 0  # every cell "evaluated" at 0.25
    target = grid[3]
    monkeypatch.setattr(generalist, "pool_reports", lambda c, *args: reports(0.75))
    assert generalist.main(["--only", target.name] + where) == 0
    for stem in ("generalist", "generalist_families", "generalist_zero_shot",
                 "generalist_sensitivity"):
        table = read_table(tmp_path / "out" / stem)
        assert [r["label"] for r in table] == [c.label for c in grid], stem
        numbers = [{v for k, v in r.items() if k.startswith(tuple(names))
                    and not k.endswith("_ci95")} for r in table]
        assert all(n == ({0.75} if r["label"] == target.label else {0.25})
                   for n, r in zip(numbers, table)), stem
