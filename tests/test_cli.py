"""``python -m lt_sac.train`` on bad input, and checkpoints that cannot be read.

Bad input must exit with status 2 and a message naming the bad value, with no traceback and before
anything compiles. Most cases call ``main`` in this process (with ``train_run`` replaced by a
tripwire, so reaching training fails the test); a few run the real command line in parallel
subprocesses with ``JAX_LOG_COMPILES=1``, whose log must show no compile at all.
"""
import json
import os
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from lt_sac import train as cli
from lt_sac.checkpoint import CheckpointWriter, load_checkpoint, save_checkpoint, write_atomic
from lt_sac.config import make_config
from lt_sac.training_loop import TrainedRun

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture
def no_training(monkeypatch):
    def tripwire(*args, **kwargs):
        raise AssertionError("train_run was reached: bad input got past validation")

    monkeypatch.setattr(cli, "train_run", tripwire)


def _folder_without_checkpoint(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    (run / "config.json").write_text(json.dumps({"config": {}, "sweep": {}, "runs": []}))
    return run


CASES = [  # (argv, text the message must contain)
    (["--algo", "nope"], "'nope'"),
    (["--num-envs", "0"], "num_envs = 0"),
    (["--steps", "-5"], "total_steps = -5"),
    (["--seeds", "0"], "seeds = 0"),
    (["--set", "bogus_field=3"], "bogus_field"),
    (["--set", "lr"], "'lr'"),  # no '='
    (["--set", "gamma=1.5"], "gamma = 1.5"),
    (["--set", "lr_end=2"], "lr_end = 2"),
    (["--set", "distill=-1"], "distill = -1"),
    (["--set", 'distill_where="walls"'], "'walls' is unknown"),
    (["--set", 'distill_where="movers"'], "applies to algo 'distill'"),
    (["--set", "distill_init=true"], "distill_init = True applies to algo 'distill', not 'sac'"),
    (["--set", "distill_filter=false"], "distill_filter = False applies to algo 'distill'"),
    (["--set", "distill_statics_beyond=0"], "distill_statics_beyond = 0 must be > 0 (m)"),
    (["--set", "distill_statics_beyond=0.5"], "distill_statics_beyond = 0.5 applies to algo"),
    (["--set", "teacher_envs=16"], "teacher_envs = 16 must be an integer in [0, num_envs = 16)"),
    (["--set", "teacher_envs=2"], "teacher_envs = 2 applies to algo 'distill', not 'sac'"),
    (["--set", "cpu_devices=0"], "cpu_devices = 0"),
    (["--seeds", "2", "--set", "cpu_devices=3"], "cpu_devices = 3 must divide the sweep's 2"),
    (["--env", "no_such_option=1"], "no_such_option"),
    (["--env", "reward=nope"], "'nope'"),
    (["--scenario", "z"], "'z'"),
    (["--sweep", "num_envs=4,8"], "'num_envs'"),
    (["--sweep", "lr=0.1,fast"], "lr=0.1,fast"),
    (["--sweep", "lr=0.001,-1"], "lr = -1.0"),
    (["--sweep", "target_entropy_per_dim=-1,0.7"], "target_entropy_per_dim = 0.7 must be finite"),
    (["--set", "target_entropy_per_dim=NaN"], "target_entropy_per_dim = nan must be finite"),
    (["--env", "privileged=geodesic"], "must be a list of names"),
    (["--set", 'quick_compile=["init","prefill"]'], "out of init, chunk, evaluation"),
    (["--set", "quick_compile=init"], "quick_compile = 'init' must be a list"),
    (["--preset", "recipe", "--env", 'privileged=["geodesic"]'],
     "reads the fields of reward='geodesic'"),
    (["--algo", "ft-sac", "--pretrained", "no-such-run", "--env", 'privileged=["fidelity"]'],
     "needs critics of their own"),
]


@pytest.mark.parametrize("argv, needle", CASES, ids=[" ".join(a) for a, _ in CASES])
def test_bad_input_exits_2_naming_the_value(argv, needle, tmp_path, capsys, no_training):
    with pytest.raises(SystemExit) as exit_info:
        cli.main(argv + ["--out", str(tmp_path / "out"), "--quiet"])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert "error:" in err and needle in err, err
    assert "Traceback" not in err
    assert not (tmp_path / "out").exists()  # nothing was written either


def test_resume_of_a_folder_without_checkpoint(tmp_path, capsys, no_training):
    run = _folder_without_checkpoint(tmp_path)
    with pytest.raises(SystemExit) as exit_info:
        cli.main(["--resume", str(run)])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert str(run) in err and "checkpoint.npz" in err
    # And of a folder that is not a run at all.
    with pytest.raises(SystemExit) as exit_info:
        cli.main(["--resume", str(tmp_path / "nowhere")])
    assert exit_info.value.code == 2
    assert str(tmp_path / "nowhere") in capsys.readouterr().err


def test_out_folder_that_holds_a_run_is_refused(tmp_path, capsys, no_training):
    (tmp_path / "checkpoint.npz").write_bytes(b"")
    with pytest.raises(SystemExit) as exit_info:
        cli.main(["--out", str(tmp_path)])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert str(tmp_path) in err and "--resume" in err


def test_good_input_reaches_training(tmp_path, monkeypatch):
    """The tripwire above is not tripped by everything: valid flags get through to train_run."""
    seen = {}

    def fake(config, sweep, run_dir, resume=False, progress=True):
        seen.update(config=config, sweep=sweep, run_dir=run_dir, resume=resume)
        return TrainedRun({"status": "finished", "eval_success": [1.0, 1.0]}, None, None)

    monkeypatch.setattr(cli, "train_run", fake)
    code = cli.main(["--num-envs", "8", "--steps", "5000", "--set", "hidden=[32,32]", "--seeds", "2",
                     "--env", "lidar_noise=0.01", "--sweep", "lr=0.001,0.003", "--out",
                     str(tmp_path / "run"), "--no-cache", "--quiet"])
    assert code == 0
    c = seen["config"]
    assert (c.num_envs, c.total_steps, c.hidden, c.seeds) == (8, 5000, (32, 32), 2)
    assert dict(c.env)["lidar_noise"] == 0.01 and seen["sweep"] == {"lr": [0.001, 0.003]}
    assert seen["run_dir"] == tmp_path / "run" and not seen["resume"]


def test_the_cli_compiles_init_quickly_unless_told_otherwise():
    """The CLI's config is make_config's for its preset but for ``CLI_DEFAULTS``, which --set
    overrides."""
    parse = lambda *argv: cli.config_from_args(cli.build_parser().parse_args(list(argv)))[0]
    assert parse().quick_compile == ("init",)
    assert parse("--set", 'quick_compile=["chunk"]').quick_compile == ("chunk",)
    assert parse("--set", "quick_compile=[]") == make_config("prioritised")


@pytest.mark.slow
def test_command_line_fails_fast_without_compiling(tmp_path):
    """The real ``python -m lt_sac.train``: status 2, the message, no traceback, no compile."""
    cases = [(["--algo", "nope"], "'nope'"), (["--env", "reward=nope"], "'nope'"),
             (["--resume", str(_folder_without_checkpoint(tmp_path))], "checkpoint.npz")]
    env = dict(os.environ, JAX_LOG_COMPILES="1", JAX_PLATFORMS="cpu")
    procs = [subprocess.Popen([sys.executable, "-m", "lt_sac.train", *argv], cwd=REPO, env=env,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for argv, _ in cases]
    for (argv, needle), proc in zip(cases, procs):
        out, err = proc.communicate(timeout=120)
        assert proc.returncode == 2, (argv, err[-2000:])
        assert needle in err and "Traceback" not in err, (argv, err[-2000:])
        assert "Compiling" not in err, (argv, err[-2000:])


# ------------------------------------------------------------------------------ checkpoints
def _tree():
    return {"params": [{"w": jnp.arange(6.0).reshape(2, 3), "b": jnp.ones(3)}],
            "step": jnp.array(7, jnp.int32), "key": jax.random.PRNGKey(3)}


def test_checkpoint_round_trip_with_an_abstract_template(tmp_path):
    tree = _tree()
    save_checkpoint(tmp_path / "c.npz", tree, {"chunk": 3})
    # The CLI's template comes from jax.eval_shape: ShapeDtypeStructs, whose dtypes must be kept.
    template = jax.eval_shape(_tree)
    loaded, meta = load_checkpoint(tmp_path / "c.npz", template)
    assert meta == {"chunk": 3}
    for a, b in zip(jax.tree_util.tree_leaves(loaded), jax.tree_util.tree_leaves(tree)):
        assert a.dtype == b.dtype and a.shape == b.shape
        np.testing.assert_array_equal(a, b)
    assert jax.tree_util.tree_structure(loaded) == jax.tree_util.tree_structure(tree)


def test_background_writer_saves_what_was_submitted_in_order(tmp_path):
    writer = CheckpointWriter()
    path = tmp_path / "c.npz"
    tree = {"w": np.arange(4.0), "step": np.array(1)}
    writer.submit(path, tree, {"chunk": 1})
    tree["w"][:] = -1.0  # the caller's buffers change under the write (a donated carry)
    writer.submit(path, {"w": np.full(4, 2.0), "step": np.array(2)}, {"chunk": 2})
    later = {"w": np.arange(4.0), "step": np.array(1)}
    writer.wait()
    loaded, meta = load_checkpoint(path, later)
    assert meta == {"chunk": 2}
    np.testing.assert_array_equal(loaded["w"], np.full(4, 2.0))
    writer.submit(tmp_path / "first.npz", later, {"chunk": 1})
    later["w"][:] = -1.0
    writer.wait()
    loaded, _ = load_checkpoint(tmp_path / "first.npz", later)
    np.testing.assert_array_equal(loaded["w"], np.arange(4.0))  # a copy, taken at submit


def test_background_writer_raises_a_failed_write_once(tmp_path):
    writer = CheckpointWriter()
    writer.submit(tmp_path / "missing" / "c.npz", _tree(), {"chunk": 1})
    with pytest.raises(FileNotFoundError):
        writer.wait()
    writer.wait()  # reported once; the writer goes on
    writer.submit(tmp_path / "c.npz", _tree(), {"chunk": 2})
    writer.wait()
    assert load_checkpoint(tmp_path / "c.npz", _tree())[1] == {"chunk": 2}


@pytest.mark.parametrize("damage", ["garbage", "truncated", "empty"])
def test_corrupt_checkpoint_raises_value_error_naming_the_file(tmp_path, damage):
    path = tmp_path / "checkpoint.npz"
    save_checkpoint(path, _tree(), {"chunk": 1})
    data = path.read_bytes()
    path.write_bytes({"garbage": b"this is not a zip file" * 10, "truncated": data[: len(data) // 2],
                      "empty": b""}[damage])
    with pytest.raises(ValueError, match="corrupt") as info:
        load_checkpoint(path, _tree())
    assert str(path) in str(info.value)


def test_checkpoint_that_does_not_fit_raises_value_error(tmp_path):
    path = tmp_path / "checkpoint.npz"
    save_checkpoint(path, _tree(), {"chunk": 1})
    other = _tree()
    other["params"][0]["w"] = jnp.zeros((3, 3))
    with pytest.raises(ValueError, match="shape") as info:
        load_checkpoint(path, other)
    assert str(path) in str(info.value)
    bigger = dict(_tree(), extra=jnp.zeros(2))
    with pytest.raises(ValueError, match="extra") as info:
        load_checkpoint(path, bigger)
    assert str(path) in str(info.value)
    np.savez(tmp_path / "plain.npz", x=np.zeros(3))  # a valid .npz, but not ours
    with pytest.raises(ValueError, match="metadata") as info:
        load_checkpoint(tmp_path / "plain.npz", _tree())
    assert "plain.npz" in str(info.value)
    with pytest.raises(ValueError, match="does not exist") as info:
        load_checkpoint(tmp_path / "missing.npz", _tree())
    assert "missing.npz" in str(info.value)


def test_failed_write_keeps_the_previous_file(tmp_path, monkeypatch):
    path = tmp_path / "metrics.jsonl"
    write_atomic(path, b"old\n")

    def broken_replace(src, dst):
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", broken_replace)
    with pytest.raises(OSError):
        write_atomic(path, b"new\n")
    monkeypatch.undo()
    assert path.read_bytes() == b"old\n"
    assert [p.name for p in tmp_path.iterdir()] == ["metrics.jsonl"]  # no temporary file left
