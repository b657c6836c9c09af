"""The trainer end to end: seeds, vmapped sweeps, sharding, resume, NaN handling, and one real run.

Compiles are the cost here, so they are shared: one subprocess (two host devices, made by its
config's ``cpu_devices``; started first and left running in the background while this process
compiles) runs the CLI's ``train_run`` three times on a tiny 4-run sweep: once uninterrupted, once
stopped after its first chunk and once resumed. This process runs the same sweep with
``jax.vmap(make_train(config))`` on one CPU device, and two of its runs one at a time. Everything
here compiles at XLA's backend optimisation level 0 (``conftest``; the subprocess inherits its
XLA_FLAGS).
"""
import json
import math
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
import lt_sac.sweep
from lt_sac.checkpoint import load_checkpoint
from lt_sac.config import SWEEPABLE, make_config
from lt_sac.rollout import Policy, run_trials
from lt_sac.sac import Hyper
from lt_sac.sweep import sweep_runs
from lt_sac.trainer import make_train, make_trainer
from lt_sac.training_loop import train_run
from conftest import Bandit

REPO = Path(__file__).resolve().parents[1]
# 3 chunks of 25 iterations after 16 prefill iterations, 4 envs, 16-wide nets: a few seconds of
# running, so the cost is the compiles.
TINY = dict(hidden=(16, 16), num_envs=4, batch_size=32, buffer_size=512, learning_starts=64,
            chunk_iterations=25, total_steps=364, eval_trials=4, eval_every=2, seeds=2,
            record_episodes=0, policy_average=0.9)
"""``policy_average`` on: the running average of the actor rides along in the state, so the
sweep, sharding and resume comparisons cover it (and the evaluations act with it)."""
SWEEP = {"lr": [1e-3, 3e-3]}  # with seeds=2: runs (0, 1e-3), (1, 1e-3), (0, 3e-3), (1, 3e-3)
TIMING_KEYS = {"wall_time", "env_steps_per_s", "updates_per_s"}
SUMMARY_TIMING_KEYS = {"wall_time", "startup_s", "compile_s"}

SCRIPT = textwrap.dedent("""
    import json, sys
    from pathlib import Path

    import jax
    from lt_sac import sweep, training_loop
    from lt_sac.config import make_config

    root = Path(sys.argv[1])
    sweep.enable_cache(str(root / "cache"))
    runs = []

    class Recording(sweep.Sweep):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            self.record = {"n_devices": self.n_devices,
                           "key_devices": len(self.keys.sharding.device_set), "starts": 0}
            runs.append(self.record)

        def start(self):
            self.record["starts"] += 1
            return super().start()

    training_loop.Sweep = Recording
    config = make_config(**json.loads(sys.argv[2]))
    values = json.loads(sys.argv[3])
    train_run = lambda *a, **kw: training_loop.train_run(*a, **kw).summary
    out = {"whole": train_run(config, values, root / "whole", progress=False)}
    out["first"] = train_run(config, values, root / "split", progress=False, stop_after=1)
    out["first_lines"] = len((root / "split" / "metrics.jsonl").read_text().splitlines())
    out["first_has_summary"] = (root / "split" / "summary.json").exists()
    out["rest"] = train_run(config, values, root / "split", resume=True, progress=False)
    out["runs"] = runs
    out["device_count"] = jax.device_count()  # after the runs: the first one set the count
    print(json.dumps(out))
""")


def _config():
    return make_config(**TINY)


@pytest.fixture(scope="module")
def two_devices(tmp_path_factory):
    """Start the two-device subprocess; the value is a function that waits for its results."""
    root = tmp_path_factory.mktemp("two_devices")
    env = dict(os.environ, XLA_FLAGS=f"{os.environ.get('XLA_FLAGS', '')} "
                                     "--xla_backend_optimization_level=0", JAX_PLATFORMS="cpu")
    tiny = dict(TINY, hidden=list(TINY["hidden"]), cpu_devices=2)  # the runs' config splits the CPU
    proc = subprocess.Popen([sys.executable, "-c", SCRIPT, str(root), json.dumps(tiny), json.dumps(SWEEP)],
                            cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    result = {}

    def wait():
        if not result:
            out, err = proc.communicate(timeout=600)
            assert proc.returncode == 0, err[-4000:]
            result.update(json.loads(out.strip().splitlines()[-1]), root=root)
        return result

    yield wait
    if proc.poll() is None:
        proc.kill()
        proc.communicate()


def _sweep_inputs(config):
    """Keys and Hyper of each run of the sweep, built as ``lt_sac.sweep.Sweep`` builds them."""
    runs = sweep_runs(config, SWEEP)
    base = config.hyper()
    hyper = Hyper(*(jnp.array([r.get(f, float(getattr(base, f))) for r in runs], jnp.float32)
                    for f in SWEEPABLE))
    keys = jnp.stack([jax.random.PRNGKey(r["seed"]) for r in runs])
    return runs, keys, hyper


@pytest.fixture(scope="module")
def sweep():
    """The sweep vmapped in this process on one CPU device, and two of its runs one at a time."""
    config = _config()
    runs, keys, hyper = _sweep_inputs(config)
    with jax.default_device(jax.devices("cpu")[0]):
        train = make_train(config)
        batched = jax.jit(jax.vmap(train))(keys, hyper)
        one = jax.jit(train)
        singles = {i: one(keys[i], jax.tree_util.tree_map(lambda x: x[i], hyper)) for i in (1, 2)}
    return config, runs, jax.device_get(batched), jax.device_get(singles)


def _leaves_close(a, b, rtol=1e-3, atol=1e-4):
    """Float leaves allclose (runs compiled differently round differently, and 75 updates of RL
    amplify that to ~3e-5 here; a wrong seed or lr differs by O(1)); other leaves equal."""
    flat_a, _ = jax.tree_util.tree_flatten_with_path(a)
    flat_b = jax.tree_util.tree_leaves(b)
    assert len(flat_a) == len(flat_b)
    for (path, x), y in zip(flat_a, flat_b):
        x, y = np.asarray(x), np.asarray(y)
        assert x.shape == y.shape, jax.tree_util.keystr(path)
        if x.dtype.kind == "f":
            np.testing.assert_allclose(x, y, rtol=rtol, atol=atol, err_msg=jax.tree_util.keystr(path))
        else:
            np.testing.assert_array_equal(x, y, err_msg=jax.tree_util.keystr(path))


def _run(tree, i):
    return jax.tree_util.tree_map(lambda x: x[i], tree)


# ------------------------------------------------------------------------------ seeds and sweeps
def test_sweep_runs_enumerates_seeds_and_values():
    runs = sweep_runs(make_config(seeds=2, seed=5), {"lr": [1e-3, 3e-3], "tau": [0.01]})
    assert runs == [{"seed": 5, "lr": 1e-3, "tau": 0.01}, {"seed": 6, "lr": 1e-3, "tau": 0.01},
                    {"seed": 5, "lr": 3e-3, "tau": 0.01}, {"seed": 6, "lr": 3e-3, "tau": 0.01}]


@pytest.mark.slow
def test_different_seeds_give_different_runs(sweep):
    config, runs, (state, metrics), _ = sweep
    assert runs[0]["seed"] != runs[1]["seed"] and runs[0]["lr"] == runs[1]["lr"]
    a, b = _run(state, 0), _run(state, 1)
    # Network initialisation, env starts/goals and the collected data all differ ...
    assert not np.allclose(a.params.actor[0]["w"], b.params.actor[0]["w"])
    assert not np.allclose(a.env_state.pipeline_state.pose, b.env_state.pipeline_state.pose)
    assert not np.allclose(a.buffer.data["obs"], b.buffer.data["obs"])
    assert not np.array_equal(a.key, b.key)
    # ... and so do the training curves.
    assert not np.allclose(metrics["critic_loss"][0], metrics["critic_loss"][1])
    # The envs of one run differ from each other too (one key per env, not one shared).
    pose = np.asarray(a.env_state.pipeline_state.pose)
    assert len({tuple(np.round(p, 4)) for p in pose}) == config.num_envs


@pytest.mark.slow
def test_vmapped_sweep_equals_runs_one_at_a_time(sweep):
    config, runs, (state, metrics), singles = sweep
    assert metrics["critic_loss"].shape == (4, config.num_chunks)
    for i, (s, m) in singles.items():
        _leaves_close(_run(state, i), s)
        _leaves_close(_run(metrics, i), m)
    # The learning rate really is per run: same seed, different lr, different results.
    assert runs[0]["seed"] == runs[2]["seed"] and runs[0]["lr"] != runs[2]["lr"]
    assert not np.allclose(state.params.actor[0]["w"][0], state.params.actor[0]["w"][2])
    assert int(state.iteration[0]) == config.num_chunks * config.chunk_iterations


@pytest.mark.slow
def test_a_cpu_device_count_that_jax_did_not_start_with_is_refused():
    started = len(jax.devices("cpu"))  # JAX runs: its count is fixed for this process
    lt_sac.sweep.use_cpu_devices(started)
    lt_sac.sweep.use_cpu_devices(None)
    with pytest.raises(ValueError, match=f"cpu_devices = {started + 2}, but JAX has started with "
                                         f"{started} CPU device"):
        lt_sac.sweep.use_cpu_devices(started + 2)


@pytest.mark.slow
def test_sharding_over_two_devices_gives_the_same_results(sweep, two_devices):
    config, runs, (state, metrics), _ = sweep
    out = two_devices()
    assert out["device_count"] == 2
    assert all(r["n_devices"] == 2 and r["key_devices"] == 2 for r in out["runs"])
    assert out["whole"]["status"] == "finished" and out["whole"]["runs"] == runs
    saved, meta = load_checkpoint(out["root"] / "whole" / "checkpoint.npz", state)
    assert meta["chunk"] == config.num_chunks
    _leaves_close(saved, state)
    lines = [json.loads(x) for x in (out["root"] / "whole" / "metrics.jsonl").read_text().splitlines()]
    assert [x["chunk"] for x in lines] == list(range(config.num_chunks))
    for c, line in enumerate(lines):
        for k, v in metrics.items():
            np.testing.assert_allclose(line[k], np.asarray(v)[:, c], rtol=1e-3, atol=1e-4, err_msg=k)


# ------------------------------------------------------------------------------ lr schedule
def test_learning_rate_decays_linearly_to_lr_end():
    lr = jnp.float32(1e-3)
    rate = lambda it, end=0.1, n=101: float(lt_sac.trainer.learning_rate(lr, end, jnp.int32(it), n))
    assert rate(0) == pytest.approx(1e-3)
    assert rate(50) == pytest.approx(1e-3 * (1 - 0.9 * 0.5))
    assert rate(100) == pytest.approx(1e-4)
    assert rate(500) == pytest.approx(1e-4)  # past the end (a resumed, extended run): held
    assert rate(100, end=1.0) == rate(0, end=1.0) == pytest.approx(1e-3)
    assert rate(0, end=0.0, n=1) == pytest.approx(1e-3)  # a one-iteration run
    assert make_config(total_steps=50_000, learning_starts=2_000, chunk_iterations=500,
                       num_envs=16).learning_iterations == 6 * 500


# ------------------------------------------------------------------------------ compile options
@pytest.mark.slow
def test_quick_compile_compiles_the_named_programs_at_level_0():
    """The named program is compiled at level 0 whatever XLA_FLAGS say (here level 0 too, so
    level 2 is the compile it must differ from); the others keep the process's defaults."""
    config = make_config(**dict(TINY, seeds=1, quick_compile=("init",)))
    compiled = lt_sac.sweep.Sweep(config, sweep_runs(config, {}))
    assert compiled.compile_options("init") == {"xla_backend_optimization_level": 0}
    assert compiled.compile_options("chunk") == compiled.compile_options("evaluation") == {}
    quick = jax.device_get(compiled.start())

    def init_at(level):
        init = compiled.lower("init").compile({"xla_backend_optimization_level": level})
        return jax.device_get(init(compiled.keys, compiled.hyper))

    same = lambda a, b: all(np.array_equal(x, y) for x, y in
                            zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)))
    assert same(quick, init_at(0))
    assert not same(quick, init_at(2))


# ------------------------------------------------------------------------------ resume
@pytest.mark.slow
def test_resume_equals_an_uninterrupted_run(two_devices):
    out = two_devices()
    root, config = out["root"], _config()
    assert out["first"]["status"] == "stopped" and out["first_lines"] == 1
    assert not out["first_has_summary"]
    assert out["rest"]["status"] == "finished"
    assert [r["starts"] for r in out["runs"]] == [1, 1, 0]  # the resumed run did not restart
    template = jax.eval_shape(jax.vmap(make_trainer(config).init), *(_sweep_inputs(config)[1:]))
    whole, meta_whole = load_checkpoint(root / "whole" / "checkpoint.npz", template)
    split, meta_split = load_checkpoint(root / "split" / "checkpoint.npz", template)
    assert meta_whole == meta_split == {"chunk": config.num_chunks, "env_steps": config.total_steps}
    for (path, a), b in zip(jax.tree_util.tree_flatten_with_path(whole)[0], jax.tree_util.tree_leaves(split)):
        np.testing.assert_array_equal(a, b, err_msg=jax.tree_util.keystr(path))  # bit for bit
    read = lambda d: [json.loads(x) for x in (root / d / "metrics.jsonl").read_text().splitlines()]
    lines_whole, lines_split = read("whole"), read("split")
    assert len(lines_whole) == len(lines_split) == config.num_chunks
    assert any("eval_success" in x for x in lines_whole)  # the mid-run evaluation is compared too
    for x, y in zip(lines_whole, lines_split):
        assert {k: v for k, v in x.items() if k not in TIMING_KEYS} == \
               {k: v for k, v in y.items() if k not in TIMING_KEYS}
    strip = lambda s: {k: v for k, v in s.items() if k not in SUMMARY_TIMING_KEYS}
    # NaN path lengths (no success) compare equal through their JSON text.
    assert json.dumps(strip(out["whole"])) == json.dumps(strip(out["rest"]))


# ------------------------------------------------------------------------------ NaN
NAN_BANDIT = Bandit((0.5, 0.5), nan_after=17)
"""A bandit whose rewards turn NaN after 17 steps of each env."""


@pytest.mark.slow
def test_nan_loss_stops_the_run_and_keeps_the_last_good_checkpoint(tmp_path, monkeypatch):
    config = make_config(hidden=(8, 8), num_envs=2, batch_size=16, buffer_size=256,
                         learning_starts=8, chunk_iterations=10, total_steps=8 + 2 * 10 * 3,
                         eval_every=0, eval_trials=2, record_episodes=0)
    assert config.prefill_iterations == 4 and config.num_chunks == 3
    # Chunk 0 covers env steps 5-14 of each env, chunk 1 steps 15-24: NaN rewards from step 18.
    real = make_trainer
    monkeypatch.setattr(lt_sac.sweep, "make_trainer", lambda c, *a, **kw: real(c, NAN_BANDIT))
    summary = train_run(config, {}, tmp_path, progress=False).summary
    assert summary["status"] == "nan"
    assert "critic_loss" in summary["message"] and "chunk 1" in summary["message"]
    assert str(tmp_path / "checkpoint.npz") in summary["message"]
    assert json.loads((tmp_path / "summary.json").read_text())["status"] == "nan"
    lines = (tmp_path / "metrics.jsonl").read_text().splitlines()
    assert [json.loads(x)["chunk"] for x in lines] == [0]
    template = jax.eval_shape(jax.vmap(real(config, NAN_BANDIT).init),
                              jnp.stack([jax.random.PRNGKey(0)]), jax.tree_util.tree_map(
                                  lambda x: x[None], config.hyper()))
    state, meta = load_checkpoint(tmp_path / "checkpoint.npz", template)
    assert meta["chunk"] == 1
    assert int(state.iteration[0]) == config.chunk_iterations
    for path, x in jax.tree_util.tree_flatten_with_path(state.params)[0]:
        assert np.all(np.isfinite(x)), jax.tree_util.keystr(path)


# ------------------------------------------------------------------------------ real learning
@pytest.mark.slow
def test_a_short_run_on_scenario_a_learns():
    """The fast preset on (a) for 1000 updates (16 envs, 64-wide, lr 1e-3): measured 0.6-0.7 eval
    success over three seeds (0.8 after 500 updates), against 0.00-0.04 untrained."""
    config = make_config("fast", scenario="a", total_steps=2_000 + 16 * 1_000, chunk_iterations=500)
    assert config.num_chunks * config.chunk_iterations == 1_000
    trainer = make_trainer(config)
    hyper = config.hyper()
    state, metrics = jax.jit(make_train(config, trainer.env))(jax.random.PRNGKey(0))
    evaluate = jax.jit(lambda actor, key: run_trials(trainer.env, Policy(trainer.agent.act, actor, hyper),
                                                     key, trials=100))
    untrained = evaluate(trainer.agent.init(jax.random.PRNGKey(42)), jax.random.PRNGKey(7))
    trained = evaluate(state.params.actor, jax.random.PRNGKey(7))
    success_before = float(np.mean(np.asarray(untrained["outcome"]) == envs.SUCCESS))
    success_after = float(np.mean(np.asarray(trained["outcome"]) == envs.SUCCESS))
    assert success_after >= 0.4 and success_after >= success_before + 0.3, (success_before, success_after)
    # Training episodes succeed more often in the last chunk than in the first.
    rate = np.asarray(metrics["success"]) / np.maximum(np.asarray(metrics["episodes"]), 1)
    assert rate[-1] > rate[0] + 0.2
    assert math.isfinite(float(metrics["critic_loss"][-1]))
