"""Pool evaluation (lt_sac.pool_evaluation, ``python -m lt_sac.evaluate --pool``): CVaR by hand,
trials placed in the layouts asked for, a tiny run's report consistent with itself, and bad input
named before any compile."""
import json
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import TINY

import envs
from lt_sac.config import make_config
from lt_sac.pool_evaluation import evaluate_pool, run_summary
from lt_sac.rollout import Policy, run_trials
from lt_sac.scoring import cvar
from lt_sac.training_loop import train_run


def test_cvar_is_the_mean_of_the_worst_share():
    assert cvar([1.0, 0.2, 0.9, 0.0, 0.5], 0.4) == pytest.approx(0.1)  # worst 2 of 5
    assert cvar([0.3, 0.7], 0.1) == pytest.approx(0.3)  # ceil(0.1 * 2) = 1
    assert cvar([0.6, 0.8], 1.0) == pytest.approx(0.7)
    with pytest.raises(ValueError, match="alpha"):
        cvar([0.5], 0.0)


def test_run_summary_per_layout_rates_and_their_worst_tenth():
    outcome = np.array([1, 1, 2, 1, 4, 4, 1, 1, 1, 1, 1, 3])  # layouts 0..3, 3 trials each
    scene = np.repeat(np.arange(4), 3)
    out = run_summary(outcome, scene, 4, alpha=0.25)
    np.testing.assert_allclose(out["per_layout"], [2 / 3, 1 / 3, 1.0, 2 / 3])
    assert out["cvar"] == pytest.approx(1 / 3) and out["success"] == pytest.approx(8 / 12)
    assert out["collision_static"] == pytest.approx(1 / 12) and out["timeout"] == pytest.approx(2 / 12)
    lo, hi = out["cvar_ci95"]
    assert 0 <= lo <= out["cvar"] <= hi <= 1


def test_trials_start_in_the_layouts_asked_for():
    env = envs.make("random", random_layouts=5, episode_pairs=8)
    ids = jnp.array([4, 0, 0, 3, 1, 2, 4, 4])
    stop = Policy(lambda p, obs, h: jnp.tile(jnp.array([-1.0, 0.0]), (obs.shape[0], 1)), None)
    result = jax.jit(lambda k: run_trials(env, stop, k, trials=8, max_steps=3, scene_ids=ids))(
        jax.random.key(0))
    np.testing.assert_array_equal(np.asarray(result["scene_id"]), np.asarray(ids))
    starts = np.asarray(result["start"])
    for i, s in enumerate(np.asarray(ids)):  # every start is one of that layout's pairs
        assert np.isclose(np.asarray(env.pairs[s, :, :2]), starts[i]).all(axis=1).any()


@pytest.fixture(scope="module")
def pool_run(tmp_path_factory):
    run_dir = tmp_path_factory.mktemp("pool-run")
    config = make_config("fast", scenario="random", total_steps=64 + 80, seeds=2,
                         **{**TINY, "env": (("episode_pairs", 16), ("random_layouts", 3),
                                            ("worlds", "walls,open"))})
    assert train_run(config, {}, run_dir, progress=False).summary["status"] == "finished"
    return run_dir


@pytest.mark.slow
def test_a_held_out_pool_report_is_consistent(pool_run):
    report = evaluate_pool(pool_run, "random", (("layout_seed", 1000), ("random_layouts", 5),
                                                ("randomize", (("latency", 0, 1),))), 4)
    assert report["layouts"] == 5 and len(report["runs"]) == 2
    for run in report["runs"]:
        per = np.array(run["per_layout"])
        assert len(per) == 5 and np.allclose(per * 4, np.round(per * 4))  # 4 trials per layout
        assert run["success"] == pytest.approx(per.mean())
        assert run["cvar"] == pytest.approx(per.min())  # ceil(0.1 * 5) = 1 layout
        assert run["cvar"] <= run["success"]
    assert report["success"] == pytest.approx(np.mean([r["success"] for r in report["runs"]]))
    with pytest.raises(ValueError, match="observes 127 values; the policies of .* take 45"):
        evaluate_pool(pool_run, "a", (("history", 3),), 1)


@pytest.mark.slow
def test_pool_cli_writes_its_report_and_names_bad_input(pool_run, tmp_path):
    run = lambda *a: subprocess.run([sys.executable, "-m", "lt_sac.evaluate", str(pool_run), *a],
                                    capture_output=True, text=True, timeout=600)
    out = run("--pool", "c", "--trials-per-layout", "3", "--json", str(tmp_path / "p.json"))
    assert out.returncode == 0, out.stderr
    report = json.loads((tmp_path / "p.json").read_text())["reports"][0]
    assert report["scenario"] == "c" and report["layouts"] == 1 and "| c | 1 | 2 |" in out.stdout
    for bad, message in [(("--pool", "z"), "scenario 'z' is unknown"),
                         (("--pool", "c", "--env", "dropout=2"), "dropout = 2 must be in"),
                         (("--pool", "c", "--trials-per-layout", "0"), "must be >= 1"),
                         (("--env", "dropout=0.1"), "--env needs --pool")]:
        out = run(*bad)
        assert out.returncode == 2 and message in out.stderr and "Traceback" not in out.stderr
