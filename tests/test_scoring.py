"""Scores (lt_sac.scoring), the evaluation harness (lt_sac.evaluate) and the plots."""
import json
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from envs.geodesic import shortest_path_lengths
from lt_sac.config import make_config
from lt_sac.evaluation import evaluate_run, path_length, summarize_trials, table_rows
from lt_sac.recording import read
from lt_sac.runfolder import strict_json
from lt_sac.rollout import Policy, run_trials
from lt_sac.sweep import Sweep
from lt_sac.scoring import (convergence_episode, mean_ci95, spl, student_t_quantile, uem,
                            wilson_interval)
from lt_sac.training_loop import train_run

# Table 4 of the paper: (S, L, E_s, R, UEM)
TABLE4 = [(0.99, 5.66, 1250, 22.75, 0.420), (0.91, 5.72, 3000, 19.12, 0.402),
          (0.90, 5.47, 1500, 20.52, 0.402), (0.74, 5.93, 6000, 15.56, 0.365),
          (0.88, 4.72, 2000, 13.75, 0.398)]


@pytest.mark.parametrize("s,l,e,r,expected", TABLE4)
def test_uem_reproduces_table4(s, l, e, r, expected):
    assert uem(s, l, r, e) == pytest.approx(expected, abs=6e-4)


def test_uem_weights_are_checked():
    with pytest.raises(ValueError, match="summing to 1"):
        uem(1.0, 1.0, 1.0, 1.0, weights=(0.5, 0.5, 0.5, 0.5))


@pytest.mark.parametrize("k,n,lo,hi", [(50, 100, 0.4038, 0.5962), (0, 100, 0.0, 0.0370),
                                       (100, 100, 0.9630, 1.0), (9, 10, 0.5958, 0.9821)])
def test_wilson_interval_known_values(k, n, lo, hi):
    got = wilson_interval(k, n)
    assert got == pytest.approx((lo, hi), abs=2e-4)


def test_wilson_rejects_bad_counts():
    with pytest.raises(ValueError, match="trials"):
        wilson_interval(1, 0)
    with pytest.raises(ValueError, match="successes"):
        wilson_interval(5, 4)


def _counts(rates, per_chunk=50):
    episodes = np.full(len(rates), per_chunk)
    return episodes, np.round(np.asarray(rates) * per_chunk)


@pytest.mark.parametrize("df, t", [(1, 12.7062), (4, 2.7764), (9, 2.2622), (30, 2.0423)])
def test_student_t_quantile_matches_tables(df, t):
    assert student_t_quantile(0.975, df) == pytest.approx(t, abs=2e-4)


def test_mean_ci95_against_a_hand_computed_interval():
    x = [0.8, 0.9, 1.0, 0.7, 0.6]  # mean 0.8, sample std sqrt(0.025)
    mean, half = mean_ci95(x + [float("nan")])
    assert mean == pytest.approx(0.8)
    assert half == pytest.approx(2.7764 * np.sqrt(0.025) / np.sqrt(5), rel=1e-4)
    assert np.isnan(mean_ci95([0.5])[1]) and np.isnan(mean_ci95([])[0])
    with pytest.raises(ValueError, match="df = 0"):
        student_t_quantile(0.975, 0)


def test_convergence_of_a_rising_curve():
    rates = [0.1, 0.2, 0.4, 0.6, 0.85, 0.95, 0.95, 0.96, 0.95, 0.95, 0.96, 0.95]
    e_s, ok = convergence_episode(*_counts(rates), window=50)
    assert ok and e_s == 5 * 50  # enters the band [F - 0.1, ...] at chunk 5 for good


def test_never_converging_curve_gets_the_maximum():
    rates = [0.1, 0.2, 0.1, 0.3, 0.2, 0.1, 0.2, 0.3]
    e_s, ok = convergence_episode(*_counts(rates), window=50, max_episodes=6000)
    assert not ok and e_s == 6000


def test_noisy_curve_converges_after_its_last_excursion():
    rng = np.random.default_rng(0)
    rates = np.clip(np.r_[np.linspace(0.1, 0.9, 10), 0.92 + 0.03 * rng.standard_normal(30)], 0, 1)
    rates[20] = 0.5  # one late collapse: convergence begins after it
    e_s, ok = convergence_episode(*_counts(rates), window=50)
    assert ok and e_s == 21 * 50


def test_spl_weights_success_by_path_efficiency():
    assert spl([1, 1, 0], [2.0, 2.0, 2.0], [2.0, 4.0, 1.0]) == pytest.approx((1 + 0.5) / 3)


@pytest.fixture(scope="module")
def empty_env():
    return envs.make("random", random_circles=0, random_boxes=0, random_movers=0,
                     random_layouts=1, episode_pairs=64)


def _go_to_goal(params, obs, hyper):
    """Turn in place to the goal, then drive straight (a path as short as the geometry allows)."""
    heading = obs[..., -4] * jnp.pi
    w = jnp.clip(heading / (0.2 * 2.84), -1.0, 1.0)
    v = jnp.where(jnp.abs(heading) < 0.02, 1.0, -1.0)
    return jnp.stack([v, w], axis=-1)


def test_spl_is_one_for_straight_paths_in_an_empty_arena(empty_env):
    result = jax.tree_util.tree_map(np.asarray, jax.jit(
        lambda k: run_trials(empty_env, Policy(_go_to_goal, None), k, trials=32, max_steps=500))(jax.random.PRNGKey(0)))
    assert (result["outcome"] == envs.SUCCESS).all()
    scene = jax.tree_util.tree_map(lambda x: np.asarray(x[0]), empty_env.scenes)
    shortest = np.maximum(shortest_path_lengths(scene, result["start"], result["goal"], 0.105) - 0.2, 0)
    stats = summarize_trials(result, 0.2, shortest)
    assert stats["spl"] >= 0.98
    straight = np.linalg.norm(result["goal"] - result["start"], axis=1) - 0.2
    np.testing.assert_allclose(result["path_length"], straight, atol=0.05)
    assert stats["success_ci95"][0] > 0.85


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    run_dir = tmp_path_factory.mktemp("run")
    config = make_config("fast", hidden=(16, 16), num_envs=4, chunk_iterations=25, batch_size=32,
                         buffer_size=2_000, learning_starts=64, total_steps=64 + 3 * 100,
                         eval_trials=4, eval_every=0, seeds=2)
    trained = train_run(config, {}, run_dir, progress=False)
    assert trained.summary["status"] == "finished"
    return run_dir, trained.sweep


@pytest.mark.slow
def test_every_run_ends_with_recorded_episodes(tiny_run):
    tiny_run, _ = tiny_run
    episodes = read(tiny_run / "episodes.mcap")
    done = episodes["/metrics"]["done"] == 1
    assert done.sum() == 2 and {"/tf", "/scan", "/scene", "/trajectory"} <= set(episodes)
    training = read(tiny_run / "metrics.mcap")["/training"]
    lines = (tiny_run / "metrics.jsonl").read_text().splitlines()
    assert len(training["chunk"]) == len(lines) == 3


@pytest.mark.slow
def test_evaluating_a_run_just_trained_reuses_its_compiled_evaluation(tiny_run, monkeypatch):
    tiny_run, trained = tiny_run
    compiles = []
    original = Sweep.compile
    monkeypatch.setattr(Sweep, "compile", lambda self, *a, **kw: compiles.append(1) or original(self, *a, **kw))
    reused = evaluate_run(tiny_run, trials=4, compiled=trained)
    assert len(compiles) == 1  # the path test only: the success test is the training's program
    fresh = evaluate_run(tiny_run, trials=4)
    assert len(compiles) == 3
    assert json.dumps(reused) == json.dumps(fresh)
    for run in fresh["runs"]:  # the UEM's L is the table's (path_length)
        expected = uem(run["success_test"]["success"], path_length(run), run["final_return"],
                       run["convergence_episode"])
        assert run["uem"] == pytest.approx(expected, nan_ok=True)


@pytest.mark.slow
def test_evaluate_cli_reports_and_plots(tiny_run, tmp_path):
    tiny_run, _ = tiny_run
    out = subprocess.run([sys.executable, "-m", "lt_sac.evaluate", str(tiny_run), "--trials", "8",
                          "--plot", str(tmp_path / "plots"), "--json", str(tmp_path / "r.json")],
                         capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr
    assert "| a | sac | 2 |" in out.stdout
    report = json.loads((tmp_path / "r.json").read_text())
    runs = report["reports"][0]["runs"]
    assert len(runs) == 2 and all(0 <= r["success_test"]["success"] <= 1 for r in runs)
    assert all(r["success_test"]["trials"] == 8 for r in runs)
    for name in ("training_curves.png", "uem.png"):
        png = tmp_path / "plots" / name
        assert png.stat().st_size > 1000 and png.read_bytes()[:4] == b"\x89PNG"


@pytest.mark.slow
def test_evaluate_cli_bad_input_names_the_file(tiny_run, tmp_path):
    tiny_run, _ = tiny_run
    empty = tmp_path / "empty"
    empty.mkdir()
    (empty / "config.json").write_text((tiny_run / "config.json").read_text())
    out = subprocess.run([sys.executable, "-m", "lt_sac.evaluate", str(empty)],
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 2 and "checkpoint.npz" in out.stderr and "Traceback" not in out.stderr
    (empty / "checkpoint.npz").write_bytes(b"not a zip file")
    out = subprocess.run([sys.executable, "-m", "lt_sac.evaluate", str(empty)],
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 2 and "corrupt" in out.stderr and str(empty) in out.stderr


@pytest.mark.slow
def test_plot_arenas_and_trajectories(empty_env, tmp_path):
    from lt_sac.plots import plot_arenas, plot_trajectories

    for png in (plot_arenas(tmp_path / "arenas.png"),
                plot_trajectories(empty_env, [np.array([[0, 0], [1, 1]])], tmp_path / "t.png",
                                  goals=[(1, 1)])):
        assert png.stat().st_size > 1000


def test_one_rule_for_l_in_the_table_and_the_uem():
    """L is the path test's mean path length, or the success test's when the path test has no
    success or did not run; table_rows' L column and evaluate_run's UEM both read path_length."""
    with_path = {"path_test": {"path_length": 3.0}, "success_test": {"path_length": 4.0}}
    no_success = {"path_test": {"path_length": float("nan")}, "success_test": {"path_length": 4.0}}
    not_run = {"path_test": None, "success_test": {"path_length": 4.5}}
    assert [path_length(r) for r in (with_path, no_success, not_run)] == [3.0, 4.0, 4.5]
    read_back = json.loads(json.dumps(strict_json(no_success)))  # as an evaluation file holds it
    assert read_back["path_test"]["path_length"] is None and path_length(read_back) == 4.0
    run = {**no_success, "convergence_episode": 10.0, "final_return": 2.0, "uem": 0.0}
    run["success_test"].update(success=0.5, spl=0.4)
    row = table_rows([{"scenario": "a", "algo": "sac", "runs": [run]}])[0]
    assert row["L"] == 4.0
