"""The benchmarks' shared harness (``benchmarks/harness.py``), how ``env_throughput`` groups
and compares its cells (ratios only under the same load, interleaved timing, the results file),
how ``learning`` plans its transfer runs and reads their targets, how ``compile_levels``
alternates its compiles, and what ``checkpoint_overlap`` writes in each mode.
No timing is asserted (speed lives in the benchmarks themselves)."""
import argparse
import json
import os
import statistics
import sys
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

from lt_sac.checkpoint import CheckpointWriter, load_checkpoint

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))  # run as scripts

import checkpoint_overlap  # noqa: E402
import compile_levels  # noqa: E402
import cpu_devices  # noqa: E402
import env_throughput  # noqa: E402
import harness  # noqa: E402
import learning  # noqa: E402
import replay_cost  # noqa: E402


def row(rate, loadavg=(1.0, 1.0), other=0.0):
    return dict(steps_per_s=rate, loadavg_1min=list(loadavg), other_cores_busy=other)


def test_comparisons_takes_the_ratio_under_the_same_load():
    (c,) = harness.comparisons([(dict(n=4), row(300.0, (1.0, 1.2)), row(100.0, (1.3, 1.1)))],
                               "steps_per_s")
    assert c["ratio"] == pytest.approx(3.0)
    assert c["refused"] is None and c["n"] == 4
    assert (c["a"], c["b"]) == (300.0, 100.0)


@pytest.mark.parametrize("a, b, why", [
    (row(300.0, (1.0, 1.0)), row(100.0, (1.6, 1.6)), "load average"),
    (row(300.0, other=0.0), row(100.0, other=1.0), "cores busy"),
    (row(300.0), None, "not measured"),
    (row(300.0), dict(error="XlaRuntimeError: OOM"), "failed"),
    (row(300.0), dict(steps_per_s=100.0), "not recorded"),
])
def test_comparisons_refuses_a_pair_timed_under_different_loads(a, b, why):
    (c,) = harness.comparisons([({}, a, b)], "steps_per_s")
    assert c["ratio"] is None
    assert why in c["refused"]


def test_loads_are_compared_as_means_over_repeats():
    # interleaved under a falling load: a short cell and a long one share the repeats' moments,
    # so their per-repeat means agree though their first-start/last-end pairs do not
    a = dict(row(2.0, (10.4, 6.8)), loadavg_1min_mean=8.0, other_cores_busy_mean=1.3)
    b = dict(row(1.0, (9.0, 6.8)), loadavg_1min_mean=8.1, other_cores_busy_mean=1.4)
    (c,) = harness.comparisons([({}, a, b)], "steps_per_s")
    assert c["ratio"] == pytest.approx(2.0)
    assert c["a_load"] == dict(loadavg_1min=8.0, other_cores_busy=1.3)
    b["loadavg_1min_mean"] = 8.6
    assert "8.00 vs 8.60" in harness.load_difference(a, b)


def test_load_tolerance_edges():
    tol = harness.LOAD_TOLERANCE
    inside = row(1.0, (1.0 + tol["loadavg_1min"] * 0.99,) * 2, tol["other_cores_busy"] * 0.99)
    outside = row(1.0, (1.0,) * 2, tol["other_cores_busy"] * 1.01)
    assert harness.load_difference(row(1.0), inside) is None
    assert harness.load_difference(row(1.0), outside) is not None


def test_peer_comparison_pairs_ours_b41_with_both_jaxnav_steps_and_refuses_other_loads():
    ours = [dict(row(1e6), scenario="b", obs_beams=41, num_envs=n, observation="raw",
                 reward="plain") for n in (1024, 4096)]
    peer = [dict(row(1e4), num_envs=1024, reset=True), dict(row(5e4), num_envs=1024, reset=False),
            dict(row(1e4, (3.0, 3.0)), num_envs=4096, reset=True)]
    rows = {(c["num_envs"], c["jaxnav"]): c for c in env_throughput.peer_comparisons(ours, peer)}
    assert rows[1024, "step (with reset)"]["ratio"] == pytest.approx(100.0)
    assert rows[1024, "step_env (no reset)"]["ratio"] == pytest.approx(20.0)
    assert rows[4096, "step (with reset)"]["ratio"] is None
    assert (4096, "step_env (no reset)") not in rows


def plan_args(**kw):
    base = dict(scenarios=("b", "f"), beams=(41,), envs=(256,), observations=("raw",),
                rewards=("plain",), no_peer=False, peer_envs=(256, 1024),
                peer_modes=("reset", "noreset"))
    return argparse.Namespace(**dict(base, **kw))


def test_plan_times_jaxnav_in_one_group_with_ours(monkeypatch):
    monkeypatch.setattr(env_throughput, "JaxNav", object())  # as if jaxmarl were installed
    groups = env_throughput.plan(plan_args())
    with_peer = [g for g in groups if any(c[0] == "peer" for c in g)]
    assert len(with_peer) == 2  # one per --peer-envs value
    for g in with_peer:
        n = g[0][3]
        assert g[0] == ("ours", "b", 41, n, "raw", "plain")
        assert g[1:] == [("peer", n, True), ("peer", n, False)]
    assert sum(len(g) for g in groups) == 2 + 1 + 2 * 2  # b/256 and f/256, 1024 added for peer


def test_plan_groups_the_variants_of_one_cell():
    groups = env_throughput.plan(plan_args(scenarios=("b",), observations=("raw", "biom"),
                                           rewards=("plain", "ibrm"), no_peer=True))
    assert groups == [[("ours", "b", 41, 256, o, r) for o in ("raw", "biom")
                       for r in ("plain", "ibrm")]]


def test_variant_costs_slowdown_against_raw_plain():
    def r(obs, rew, n, rates):
        return dict(row(statistics.median(rates)), observation=obs, reward=rew, num_envs=n,
                    steps_per_s_repeats=rates)

    ours = [r("raw", "plain", 64, [100.0, 120.0, 110.0]), r("biom", "plain", 64, [50.0, 60.0, 55.0])]
    costs = env_throughput.variant_costs(ours)
    assert costs["env_steps_per_s"] == {"raw_plain": {"64": 110.0}, "biom_plain": {"64": 55.0}}
    assert costs["repeats"]["biom_plain"] == [{"64": 50.0}, {"64": 60.0}, {"64": 55.0}]
    assert costs["slowdown_vs_raw_plain"] == {"biom_plain": {"64": pytest.approx(2.0)}}
    assert env_throughput.variant_costs(ours[:1]) is None


def test_interleaved_cells_visit_round_robin_and_record_every_repeat():
    log = []

    def counting(name):
        def call(carry):
            log.append(name)
            return carry + 1
        return call

    cells = [harness.Cell(name, counting(name), jnp.zeros(()), 10, 0.0, tag=name)
             for name in ("a", "b")]
    harness.run_interleaved(cells, repeats=3, min_time=0.0, label="test")
    assert log == ["a", "b"] * 4  # warm-up, then 3 rounds of one call each
    for c in cells:
        res = c.result()
        assert res["repeats"] == 3 and len(res["seconds_per_op_repeats"]) == 3
        assert res["seconds_per_op"] == statistics.median(res["seconds_per_op_repeats"])
        assert res["rate_per_s"] == pytest.approx(1 / res["seconds_per_op"])
        assert res["seconds_per_op_min"] <= res["seconds_per_op"] <= res["seconds_per_op_max"]
        assert res["loadavg_1min"][0] >= 0 and res["tag"] == c.name
        assert len(res["loadavg_1min_repeats"]) == 3
        assert res["loadavg_1min_mean"] == pytest.approx(
            statistics.fmean(x for pair in res["loadavg_1min_repeats"] for x in pair))
        assert float(c.carry) == 4.0  # the carry went through every call
        if harness.cpu_seconds()[0] is not None:  # Linux
            assert len(res["stolen_cores_repeats"]) == 3
            assert all(x >= 0 for x in res["stolen_cores_repeats"])


def test_cpu_devices_refuses_a_count_that_does_not_divide_the_runs_before_any_process():
    with pytest.raises(SystemExit) as exit_info:
        cpu_devices.main(["--devices", "1,3", "--", "--seeds", "2"])
    assert exit_info.value.code == 2


def test_cpu_seconds_reads_busy_and_stolen_time(tmp_path):
    stat = tmp_path / "stat"  # user nice system idle iowait irq softirq steal guest guest_nice
    stat.write_text("cpu  100 1 50 300 10 2 5 20 0 0\ncpu0 1 2 3 4 5 6 7 8 9 10\n")
    tick = os.sysconf("SC_CLK_TCK")
    assert harness.cpu_seconds(str(stat)) == (178 / tick, 20 / tick)  # idle and iowait left out
    assert harness.cpu_seconds(str(tmp_path / "absent")) == (None, None)


def test_a_cell_whose_warm_up_fails_is_reported_and_the_others_go_on():
    def boom(carry):
        raise RuntimeError("out of memory\nmore lines")

    good = harness.Cell("good", lambda c: c + 1, jnp.zeros(()), 1, 0.0)
    bad = harness.Cell("bad", boom, jnp.zeros(()), 1, 0.0, impl="x")
    harness.run_interleaved([bad, good], repeats=2, min_time=0.0, label="test")
    assert bad.result() == dict(name="bad", error="RuntimeError: out of memory", impl="x")
    assert good.result()["repeats"] == 2


def test_write_json_records_the_command_first(tmp_path):
    path = tmp_path / "sub" / "out.json"
    harness.write_json(path, dict(command="stale", x=np.float32(0.5), a=np.arange(3)))
    data = json.loads(path.read_text())
    assert list(data) == ["command", "x", "a"]
    assert data["command"] == harness.command_line() and data["command"] != "stale"
    assert data["x"] == 0.5 and data["a"] == [0, 1, 2]


@pytest.mark.parametrize("text", ["", "1,x", "0,4", "-3"])
def test_int_list_rejects_bad_input(text):
    with pytest.raises(argparse.ArgumentTypeError, match=repr(text)):
        harness.int_list(text)


def test_env_throughput_cli_names_a_bad_mode(capsys):
    with pytest.raises(SystemExit) as exc:
        env_throughput.parse_args(["--observations", "raw,lidar"])
    assert exc.value.code == 2
    assert "lidar" in capsys.readouterr().err


def _seed_reading(wall_s_to_high, pooled_last_minute):
    return dict(wall_s_to_high=wall_s_to_high, pooled_last_minute=pooled_last_minute)


def test_learning_plans_a_transfer_run_per_target_with_its_source():
    args = learning.parse_args(["--runs", "transfer", "--cf-seeds", "3"])
    specs = learning.plan(args)
    assert [(s["scenario"], s["source"], s["algo"], s["vmap_seeds"]) for s in specs] == \
        [("c", "a", "ft-sac", 3), ("f", "d", "ft-sac", 3)]
    assert all(s["budget_s"] == args.budget_cf for s in specs)


@pytest.mark.parametrize("first", [0, 5])
def test_learning_plans_cf_seeds_one_process_each(first):
    args = learning.parse_args(["--runs", "cf_seeds,cf", "--cf-seeds", "2", "--budget-cf", "30",
                                "--first-seed", str(first)])
    specs = learning.plan(args)
    assert [(s["scenario"], s["seed"], s["vmap_seeds"], s["group"]) for s in specs] == \
        [("c", first, 2, "cf"), ("f", first, 2, "cf"), ("c", first, 0, "cf_seeds"),
         ("c", first + 1, 0, "cf_seeds"), ("f", first, 0, "cf_seeds"),
         ("f", first + 1, 0, "cf_seeds")]
    assert len({s["name"] for s in specs}) == 6 and all(s["budget_s"] == 30 for s in specs)
    assert [learning.run_config(s).seed for s in specs] == [s["seed"] for s in specs]


def test_learning_first_seed_moves_the_a_runs_but_not_paper_or_transfer():
    args = learning.parse_args(["--runs", "a_seeds,a_vmap,paper,transfer", "--seeds", "2",
                                "--first-seed", "3"])
    assert [(s["group"], s["seed"]) for s in learning.plan(args)] == \
        [("a_seeds", 3), ("a_seeds", 4), ("a_vmap", 3), ("paper", 0), ("transfer", 0),
         ("transfer", 0)]


def test_learning_targets_read_transfer_runs_apart_from_the_scratch_runs():
    def run(group, scenario, seeds):
        return dict(spec=dict(group=group, scenario=scenario, name=f"{scenario}-{group}"),
                    summary=dict(per_seed=[_seed_reading(*s) for s in seeds]))
    result = dict(runs=[run("cf", "c", [(50.0, 0.98), (70.0, 0.99)]),
                        run("transfer", "c", [(20.0, 0.97), (30.0, 0.975)]),
                        run("cf_seeds", "c", [(40.0, 0.97), (55.0, 0.98)]),
                        run("transfer", "f", [(None, 0.90), (40.0, 0.99)])])
    by_name = {t["target"]: t for t in learning.targets(result)}
    scratch = by_name["(c) s to 0.95, compile included"]
    assert (scratch["worst_seed"], scratch["met"]) == (70.0, False)
    transfer = by_name["(c) s to 0.95, compile included, ft-sac from its source"]
    assert (transfer["worst_seed"], transfer["met"]) == (30.0, True)
    assert by_name["(c) pooled, last minute, ft-sac from its source"]["worst_seed"] == 0.97
    never = by_name["(f) s to 0.95, compile included, ft-sac from its source"]
    assert (never["worst_seed"], never["met"]) == (None, False)
    alone = by_name["(c) pooled, last minute, one seed at a time"]
    assert (alone["worst_seed"], alone["met"], alone["seeds"]) == (0.97, True, 2)
    assert by_name["(c) s to 0.95, compile included, one seed at a time"]["met"]
    assert "(f) s to 0.95, compile included" not in by_name  # no scratch run on (f)


@pytest.mark.parametrize("flag, value, least", [("--source-episodes", 0, 1), ("--first-seed", -1, 0),
                                               ("--cf-seeds", 1, 2)])
def test_learning_refuses_bad_counts(flag, value, least, capsys):
    with pytest.raises(SystemExit) as exc:
        learning.parse_args([flag, str(value)])
    assert exc.value.code == 2 and f"{flag} {value} must be >= {least}" in capsys.readouterr().err


def test_learning_carries_set_and_env_to_every_run_of_the_arenas_asked():
    args = learning.parse_args(["--runs", "cf_seeds,transfer", "--cf-seeds", "2", "--arenas", "f",
                                "--set", "hidden=[128, 128]", "--env", "collision_reward=-30"])
    specs = learning.plan(args)
    assert [(s["group"], s["scenario"]) for s in specs] == \
        [("cf_seeds", "f"), ("cf_seeds", "f"), ("transfer", "f")]
    assert all(s["set"] == ["hidden=[128, 128]"] and s["env"] == ["collision_reward=-30"]
               for s in specs)


@pytest.mark.parametrize("extra, total_steps", [([], 10 ** 9),
                                                 (["--set", "total_steps=600000"], 600_000)])
def test_learning_runs_stop_by_wall_clock_unless_total_steps_is_set(extra, total_steps):
    args = learning.parse_args(["--runs", "cf_seeds", "--cf-seeds", "2", "--arenas", "f",
                                "--set", "lr_end=0.1"] + extra)
    configs = [learning.run_config(s) for s in learning.plan(args)]
    assert [(c.scenario, c.seed, c.lr_end, c.total_steps) for c in configs] == \
        [("f", 0, 0.1, total_steps), ("f", 1, 0.1, total_steps)]


@pytest.mark.parametrize("argv, needle", [
    (["--set", "hiden=3"], "unknown config field(s) ['hiden']"),
    (["--env", "nope=1"], "unknown env option(s) ['nope']"),
    (["--set", "hidden=[0]"], "hidden = (0,)"),
    (["--arenas", "c,g"], "--arenas 'c,g'")])
def test_learning_refuses_a_bad_override_before_any_run(argv, needle, capsys):
    with pytest.raises(SystemExit) as exc:
        learning.parse_args(argv)
    assert exc.value.code == 2 and needle in capsys.readouterr().err


def test_compile_levels_alternates_the_levels_and_keeps_each_levels_executable():
    class Lowered:
        def __init__(self):
            self.asked = []

        def compile(self, options):
            self.asked.append(dict(options))
            return ("executable", len(self.asked), tuple(options.items()))

    lowered = {"init": Lowered(), "chunk": Lowered()}
    medians, executables = compile_levels.compile_times(lowered, rounds=3)
    quick = compile_levels.LEVELS["0"]
    for low in lowered.values():
        assert low.asked == [{}, quick] * 3  # one compile at a time, the levels alternating
    assert executables["chunk"]["default"] == ("executable", 5, ())
    assert executables["chunk"]["0"] == ("executable", 6, tuple(quick.items()))
    assert set(medians) == {"init", "chunk"}
    assert all(set(m) == set(compile_levels.LEVELS) and min(m.values()) >= 0 for m in medians.values())


@pytest.mark.parametrize("bench, argv, needle", [
    (compile_levels, ["--rounds", "0"], "--rounds 0"), (compile_levels, ["--scenario", "z"], "'z'"),
    (compile_levels, ["--run", "no/such/run"], "no/such/run is not a run folder"),
    (checkpoint_overlap, ["--chunks", "0"], "--chunks 0"),
    (checkpoint_overlap, ["--seeds", "-1"], "--seeds -1")])
def test_benchmarks_refuse_bad_input_before_compiling(bench, argv, needle, capsys):
    with pytest.raises(SystemExit) as info:
        bench.main(argv)
    assert info.value.code == 2 and needle in capsys.readouterr().err


class _CountingSweep:
    """A stand-in for ``lt_sac.sweep.Sweep``: each chunk adds 1 to the state."""

    hyper = None

    def chunk(self, state, hyper):
        return {"x": state["x"] + 1}, {}


@pytest.mark.parametrize("mode", checkpoint_overlap.MODES)
def test_checkpoint_overlap_runs_the_chunks_and_writes_each_state_in_its_mode(tmp_path, mode):
    path = tmp_path / "c.npz"
    state, seconds = checkpoint_overlap.time_mode(mode, _CountingSweep(), {"x": np.zeros(3)}, 4,
                                                  path, CheckpointWriter())
    np.testing.assert_array_equal(state["x"], np.full(3, 4.0))
    assert seconds >= 0
    if mode == "none":
        assert not path.exists()
    else:  # the last chunk's state, on disk when time_mode returns
        loaded, meta = load_checkpoint(path, {"x": np.zeros(3)})
        assert meta == {"chunk": 3}
        np.testing.assert_array_equal(loaded["x"], np.full(3, 4.0))


@pytest.mark.parametrize("alphas, needle", [("0,-1", "priority_alpha = -1.0 must be a number >= 0"),
                                            ("0,x", "could not convert string to float: 'x'")])
def test_replay_cost_refuses_a_bad_alpha_before_any_compile(alphas, needle, capsys, monkeypatch):
    monkeypatch.setattr(replay_cost, "chunk_cell", lambda *a: pytest.fail("compiled"))
    with pytest.raises(SystemExit) as exit_:
        replay_cost.main(["--alphas", alphas])
    assert exit_.value.code == 2 and needle in capsys.readouterr().err
