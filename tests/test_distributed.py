"""Multi-process sweeps on one machine, over loopback: ``python -m lt_sac.train --distributed
--coordinator 127.0.0.1:PORT --num-processes 2 --process-id I``.

The sweep axis is sharded over every process's devices, process 0 writes the one run folder, and
the result is bit for bit that of one process holding the same devices (forced host devices, so the
compiled per-device program is the same): metrics (timings aside), final parameters, the whole
checkpoint and the final evaluation. A multi-process run killed after a checkpoint resumes with
``--resume`` to the same result. Incomplete cluster flags are refused with exit 2 before anything
compiles.
"""
from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from lt_sac import train as cli
from lt_sac.checkpoint import read_meta

REPO = Path(__file__).resolve().parents[1]
TINY = ["--steps", "700", "--set", "hidden=[8]", "--set", "num_envs=4", "--set", "chunk_iterations=25",
        "--set", "learning_starts=100", "--set", "batch_size=16", "--set", "buffer_size=1000",
        "--set", "eval_trials=4", "--set", "eval_every=2", "--set", "record_episodes=1", "--quiet"]
TIMING_KEYS = {"wall_time", "env_steps_per_s", "updates_per_s", "startup_s", "compile_s"}


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _env(devices: int) -> dict:
    flags = f"--xla_force_host_platform_device_count={devices} --xla_backend_optimization_level=0"
    return dict(os.environ, JAX_PLATFORMS="cpu", XLA_FLAGS=flags)


def _start(argv: list, devices: int, processes: int):
    """Start ``processes`` CLI processes (one cluster when more than one); return them."""
    if processes == 1:
        return [subprocess.Popen([sys.executable, "-m", "lt_sac.train", *argv], cwd=REPO,
                                 env=_env(devices), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                 text=True)]
    port = _free_port()
    return [subprocess.Popen([sys.executable, "-m", "lt_sac.train", *argv, "--distributed",
                              "--coordinator", f"127.0.0.1:{port}", "--num-processes",
                              str(processes), "--process-id", str(i)],
                             cwd=REPO, env=_env(devices), stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True) for i in range(processes)]


def _wait(procs) -> None:
    """Wait for every process; when one fails, kill the others (a peer of a crashed process would
    wait for it in jax.distributed.initialize) and report the first failure."""
    try:
        for p in procs:
            out, err = p.communicate(timeout=600)
            assert p.returncode == 0, err[-3000:]
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.communicate()


def _same_run_folder(a: Path, b: Path) -> None:
    """The same files (so only process 0 of a cluster wrote), bit-identical checkpoints, metrics
    (but for timings) and final evaluations."""
    assert sorted(p.name for p in a.iterdir()) == sorted(p.name for p in b.iterdir())
    with np.load(a / "checkpoint.npz") as x, np.load(b / "checkpoint.npz") as y:
        assert sorted(x.files) == sorted(y.files)
        for k in x.files:
            np.testing.assert_array_equal(x[k], y[k], err_msg=k)
    lines = [[{k: v for k, v in json.loads(line).items() if k not in TIMING_KEYS}
              for line in (d / "metrics.jsonl").read_text().splitlines()] for d in (a, b)]
    assert lines[0] == lines[1] and len(lines[0]) >= 2
    summaries = [{k: v for k, v in json.loads((d / "summary.json").read_text()).items()
                  if k not in TIMING_KEYS} for d in (a, b)]
    assert summaries[0] == summaries[1] and summaries[0]["status"] == "finished"


@pytest.mark.slow
def test_two_processes_of_two_devices_equal_one_process_of_four(tmp_path):
    """(One device per process is the killed run's topology, below.)"""
    argv = ["--seeds", "4", *TINY]
    multi = _start([*argv, "--out", str(tmp_path / "multi"), "--cache-dir", str(tmp_path / "c")],
                   2, processes=2)
    single = _start([*argv, "--out", str(tmp_path / "single"), "--cache-dir", str(tmp_path / "c")],
                    4, processes=1)
    _wait(multi + single)
    _same_run_folder(tmp_path / "multi", tmp_path / "single")


@pytest.mark.slow
def test_a_killed_multi_process_run_resumes_to_the_same_result(tmp_path):
    """Two processes of one device each, killed, resumed, against one process of two devices."""
    argv = ["--seeds", "2", *TINY, "--steps", "6100", "--set", "chunk_iterations=100"]
    whole = _start([*argv, "--out", str(tmp_path / "whole")], 2, processes=1)
    killed = _start([*argv, "--out", str(tmp_path / "split")], 1, processes=2)
    checkpoint = tmp_path / "split" / "checkpoint.npz"
    deadline = time.time() + 300
    while time.time() < deadline:
        if checkpoint.is_file():
            try:
                if read_meta(checkpoint)["chunk"] >= 2:
                    break
            except ValueError:  # being replaced this instant
                pass
        time.sleep(0.01)
    for p in killed:
        p.send_signal(signal.SIGKILL)
        p.communicate()
    chunk = read_meta(checkpoint)["chunk"]
    assert 2 <= chunk < 15 and not (tmp_path / "split" / "summary.json").exists(), chunk
    resumed = _start(["--resume", str(tmp_path / "split"), "--quiet"], 1, processes=2)
    _wait(resumed + whole)
    _same_run_folder(tmp_path / "split", tmp_path / "whole")


@pytest.mark.parametrize("argv, needle", [
    (["--distributed", "--coordinator", "127.0.0.1:1"], "--num-processes, --process-id"),
    (["--distributed", "--num-processes", "2", "--process-id", "2", "--coordinator", "h:1"],
     "--process-id 2 in [0, 1]"),
    (["--distributed", "--num-processes", "2", "--process-id", "0", "--coordinator", "nohost"],
     "HOST:PORT"),
    (["--num-processes", "2"], "need --distributed"),
], ids=["incomplete", "id-out-of-range", "no-port", "without-distributed"])
def test_incomplete_cluster_flags_exit_2_before_compiling(argv, needle, tmp_path, capsys, monkeypatch):
    for variable in cli.DISTRIBUTED_ENV.values():
        monkeypatch.delenv(variable, raising=False)
    monkeypatch.setattr(cli, "train_run", lambda *a, **k: pytest.fail("reached training"))
    monkeypatch.setattr(cli.jax.distributed, "initialize", lambda **k: pytest.fail("initialized"))
    with pytest.raises(SystemExit) as exit_info:
        cli.main([*argv, "--out", str(tmp_path / "run")])
    assert exit_info.value.code == 2 and needle in capsys.readouterr().err


def test_cluster_flags_fall_back_to_the_jax_variables(monkeypatch):
    monkeypatch.setenv("JAX_COORDINATOR_ADDRESS", "10.0.0.1:1234")
    monkeypatch.setenv("JAX_NUM_PROCESSES", "4")
    monkeypatch.setenv("JAX_PROCESS_ID", "3")
    args = cli.build_parser().parse_args(["--distributed", "--process-id", "1"])
    assert cli.distributed_options(args) == {"coordinator_address": "10.0.0.1:1234",
                                             "num_processes": 4, "process_id": 1}
    for variable in cli.DISTRIBUTED_ENV.values():
        monkeypatch.delenv(variable)
    assert cli.distributed_options(cli.build_parser().parse_args(["--distributed"])) == {}
