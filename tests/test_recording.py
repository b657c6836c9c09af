"""MCAP recordings (lt_sac.recording): a recording reads back as the rollout it recorded, the
rollout is the env's own trajectory, a killed writer leaves a file readable up to its last flush,
every message validates against its schema (the project's copies in ``lt_sac/schemas``, and the
Foxglove originals where a ``shared/foxglove-schemas`` folder sits beside the checkout), corrupt files raise ValueError naming the file, and timestamps are sim-time ns.

One small env (scenario e: a static circle, a static box and four movers; 15-step episodes)
serves the module; the recorded rollout is ``lt_sac.rollout``'s (the one rollout of evaluation)."""
from __future__ import annotations

import copy
import json
import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import jsonschema
import numpy as np
import pytest
from mcap.reader import make_reader

import envs
from lt_sac import recording
from lt_sac.recording import messages as message_builders
from lt_sac.rollout import Policy, record_rollout, run_trials, trial_records

REPO = Path(__file__).resolve().parents[1]

SHARED_SCHEMAS = Path(__file__).resolve().parents[1].parent / "shared" / "foxglove-schemas"
FOXGLOVE = ("foxglove.FrameTransform", "foxglove.LaserScan", "foxglove.SceneUpdate",
            "foxglove.PosesInFrame")
MM = 0.5e-3 + 1e-6  # rounding to millimetres, plus float32 slack
EPISODES, MAX_STEPS = 3, 40  # env episodes end by timeout at 15 steps at the latest: no cuts
CUT_EPISODES, CUT_STEPS = 8, 10  # shorter than the env's limit: episodes that do not collide are cut
ACTION = (1.0, 0.3)


def fixed_act(params, obs, hyper):
    """A tiny deterministic 'policy': full speed, a gentle left turn, whatever it sees."""
    return jnp.broadcast_to(jnp.asarray(ACTION, jnp.float32), obs.shape[:-1] + (2,))


@pytest.fixture(scope="module")
def env():
    return envs.make("e", time_limit=3.0, episode_pairs=16)


@pytest.fixture(scope="module")
def recorded(env, tmp_path_factory):
    path = tmp_path_factory.mktemp("rec") / "rollout.mcap"
    data = record_rollout(env, Policy(fixed_act, None), jax.random.key(3), EPISODES, path,
                          max_steps=MAX_STEPS)
    return path, data, recording.read(path)


@pytest.fixture(scope="module")
def training_file(tmp_path_factory):
    lines = [{"chunk": c, "env_steps": 1000 * (c + 1), "wall_time": 1.5 * c + 0.25,
              "critic_loss": [0.5 / (c + 1), 0.25], "alpha": [0.1, 0.2],
              "eval_path_length": [float("nan"), 2.0 + c], "episodes": [3.0 + c, 4.0]}
             for c in range(4)]
    path = tmp_path_factory.mktemp("train") / "training.mcap"
    recording.write_training(lines, path)
    return path, lines


def messages(path):
    return list(recording.iter_messages(path))


# ------------------------------------------------------------------ read back == rollout == env
def test_rollout_is_the_env_stepped_on_the_host(env, recorded):
    """The recorded rollout holds, at record k, the state the action was taken in and the env's
    transition: the trials replayed with plain jitted (vmapped) reset/step/telemetry on the host,
    trial after trial, each until its episode ends."""
    _, data, _ = recorded
    observe_and_step = jax.jit(jax.vmap(lambda s, a: (env.telemetry(s), env.step(s, a))))
    state = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.key(3), EPISODES))
    actions = jnp.broadcast_to(jnp.asarray(ACTION), (EPISODES, 2))
    steps = []  # per host step: (telemetry, next state), on the host
    for _ in range(MAX_STEPS):
        tel, state = observe_and_step(state, actions)
        steps.append(jax.device_get((tel, state)))
    assert data["done"].sum() == EPISODES and data["done"][-1] and not data["cut"].any()
    k = 0
    for trial in range(EPISODES):
        for tel, nxt in steps:
            np.testing.assert_allclose(data["pose"][k], tel["pose"][trial], atol=1e-5)
            # a beam grazing a shape is ill-conditioned: float32 fusion differences reach 0.2 mm
            np.testing.assert_allclose(data["ranges"][k], tel["ranges"][trial], atol=MM)
            np.testing.assert_allclose(data["movers"][k], tel["movers"][trial], atol=1e-5)
            assert int(data["step"][k]) == int(tel["step"][trial]) and int(data["episode"][k]) == trial
            assert float(data["reward"][k]) == pytest.approx(float(nxt.reward[trial]), abs=1e-5)
            assert bool(data["done"][k]) == bool(nxt.done[trial])
            k += 1
            if nxt.done[trial]:
                assert int(data["outcome"][k - 1]) == int(nxt.info["outcome"][trial]) != 0
                assert int(data["episode_length"][k - 1]) == int(nxt.info["episode_length"][trial])
                break
    assert k == len(data["done"])
    outcomes = {envs.OUTCOMES[o] for o in data["outcome"][data["done"]]}
    assert "timeout" in outcomes and any(o.startswith("collision") for o in outcomes), outcomes


def test_the_recordings_success_code_is_the_envs():
    assert message_builders.SUCCESS_OUTCOME == envs.SUCCESS == envs.OUTCOMES.index("success")


def test_recording_reads_back_as_the_rollout(env, recorded):
    _, data, rec = recorded
    n = len(data["done"])
    assert set(rec) == {"/tf", "/scan", "/scene", "/trajectory", "/metrics"}
    assert all(len(f["time"]) == n for f in rec.values())
    tf, scan, scene, traj, met = (rec[t] for t in ("/tf", "/scan", "/scene", "/trajectory", "/metrics"))
    np.testing.assert_allclose(tf["x"], data["pose"][:, 0], atol=MM)
    np.testing.assert_allclose(tf["y"], data["pose"][:, 1], atol=MM)
    yaw_err = np.angle(np.exp(1j * (tf["yaw"] - data["pose"][:, 2])))
    assert np.abs(yaw_err).max() < 5e-4  # quaternion components at 4 decimals
    assert scan["ranges"].shape == (n, env.config.n_beams)
    np.testing.assert_allclose(scan["ranges"], data["ranges"], atol=MM)
    np.testing.assert_allclose(scan["start_angle"], env.angles[0], atol=1e-4)
    np.testing.assert_allclose(scan["end_angle"], env.angles[-1], atol=1e-4)
    # outcomes, returns and reward terms
    assert met["done"].tolist() == data["done"].astype(int).tolist()
    assert met["outcome"].tolist() == data["outcome"].tolist()
    assert met["success"].tolist() == (data["outcome"] == 1).astype(int).tolist()
    assert met["episode"].tolist() == data["episode"].tolist()
    assert met["episode_step"].tolist() == data["step"].tolist()
    np.testing.assert_allclose(met["reward"], data["reward"], atol=1e-6)
    np.testing.assert_allclose(met["episode_return"], data["episode_return"], atol=1e-6)
    np.testing.assert_allclose(met["reward_progress"], data["metrics/reward_progress"], atol=1e-6)
    ends = np.flatnonzero(data["done"])
    assert met["episode_length"][data["done"]].tolist() == np.diff(np.concatenate([[-1], ends])).tolist()
    first = int(ends[0])
    # the scene: robot, goal, the four movers where they are now, the static circle and box
    np.testing.assert_allclose(scene["robot"][:, :2], data["pose"][:, :2], atol=MM)
    np.testing.assert_allclose(scene["goal"], data["goal"], atol=MM)
    assert scene["movers"].shape == (n, 4, 3) and scene["circles"].shape == (n, 1, 3)
    np.testing.assert_allclose(scene["movers"], data["movers"], atol=MM)
    np.testing.assert_allclose(scene["circles"], data["circles"], atol=MM)
    box = data["boxes"][:, 0]
    np.testing.assert_allclose(scene["boxes"][:, 0, :4], np.stack(
        [box[:, 0], box[:, 1], 2 * box[:, 2], 2 * box[:, 3]], 1), atol=MM)
    np.testing.assert_allclose(scene["boxes"][:, 0, 4], np.arctan2(box[:, 5], box[:, 4]), atol=5e-4)
    # the trajectory is the episode's path so far, restarting with each episode
    assert traj["count"].tolist() == (data["step"] + 1).tolist()
    last = traj["count"] - 1
    np.testing.assert_allclose(traj["x"][np.arange(n), last], data["pose"][:, 0], atol=MM)
    np.testing.assert_allclose(traj["y"][first + 1, :1], data["pose"][first + 1, 1], atol=MM)
    assert np.isnan(traj["x"][first + 1, 1:]).all() and traj["count"][first] == first + 1


def test_floats_are_rounded_to_millimetres(recorded):
    path, _, _ = recorded
    for m in messages(path):
        if m.topic == "/scan":
            assert all(round(r, 3) == r for r in m.message["ranges"])
        if m.topic == "/tf":
            assert all(round(v, 3) == v for v in m.message["translation"].values())


def test_episodes_cut_at_max_steps(env):
    result = jax.jit(lambda k: run_trials(env, Policy(fixed_act, None), k, trials=CUT_EPISODES,
                                          max_steps=CUT_STEPS, telemetry=True))(jax.random.key(5))
    data = trial_records(env, result)
    ends = np.flatnonzero(data["done"])
    assert len(ends) == CUT_EPISODES and ends[-1] == len(data["done"]) - 1
    lengths = np.diff(np.concatenate([[-1], ends]))
    assert lengths.max() <= CUT_STEPS and lengths.tolist() == np.asarray(result["length"]).tolist()
    cut = data["cut"][ends]
    assert cut.any()  # 10 < the env's 15-step limit: episodes that do not collide are cut
    assert (lengths[cut] == CUT_STEPS).all() and (data["outcome"][ends][cut] == 0).all()
    assert (data["outcome"][ends][~cut] != 0).all()
    assert (data["step"][ends[:-1] + 1] == 0).all()  # each next record starts a fresh episode
    assert not data["cut"][~data["done"]].any()


# ------------------------------------------------------------------ timestamps
def test_timestamps_are_sim_time_nanoseconds(env, recorded):
    path, data, rec = recorded
    step_ns = 200_000_000
    assert message_builders.dt_ns(env.config.dt) == step_ns
    for topic, f in rec.items():
        assert f["time"].dtype == np.int64
        np.testing.assert_array_equal(f["time"], np.arange(len(f["time"])) * step_ns, err_msg=topic)
        np.testing.assert_array_equal(f["publish_time"], f["time"])
        if "stamp" in f:
            np.testing.assert_array_equal(f["stamp"], f["time"])
    for m in messages(path):
        if m.topic == "/scene":
            stamps = [e["timestamp"] for e in m.message["entities"]] + \
                     [d["timestamp"] for d in m.message["deletions"]]
            assert all(s["sec"] * 10**9 + s["nsec"] == m.log_time for s in stamps)
    assert rec["/metrics"]["step"].tolist() == list(range(len(data["done"])))


def test_finished_file_has_zstd_chunks_and_a_summary(recorded):
    path, _, _ = recorded
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.chunk_indexes
    assert {c.compression for c in summary.chunk_indexes} == {"zstd"}
    assert {ch.message_encoding for ch in summary.channels.values()} == {"json"}
    assert {s.encoding for s in summary.schemas.values()} == {"jsonschema"}
    assert {s.name for s in summary.schemas.values()} == set(FOXGLOVE) | {"lt_sac.StepMetrics"}
    topics = {ch.topic: summary.schemas[ch.schema_id].name for ch in summary.channels.values()}
    assert topics == {t: recording.TOPICS[t] for t in topics}
    # flushed at each episode end: at least one chunk per episode
    assert len(summary.chunk_indexes) >= EPISODES


# ------------------------------------------------------------------ crash safety
CHILD = r"""
import sys, time
import numpy as np
from lt_sac.recording.writer import McapRecorder
assert "jax" not in sys.modules, "writing a recording imported JAX"
rec = McapRecorder(sys.argv[1], 0.2, flush_every=1000, flush_on_done=False)
def tel(k):
    return {"pose": np.array([0.01 * k, -0.02 * k, 0.1 * k]), "ranges": np.full(8, 1.0 + k / 1000),
            "goal": np.array([1.0, 1.0]), "step": np.array(k)}
for k in range(7):
    rec.add_step(tel(k), {"reward_progress": 0.1}, reward=0.1, done=False)
rec.flush()
for k in range(7, 10):
    rec.add_step(tel(k), {"reward_progress": 0.1}, reward=0.1, done=False)
print("ready", flush=True)
time.sleep(120)
"""


def test_killed_writer_leaves_a_file_readable_up_to_its_last_flush(tmp_path):
    path = tmp_path / "killed.mcap"
    # The child writes with NumPy and mcap only: it checks that JAX was not imported.
    child = subprocess.Popen([sys.executable, "-c", CHILD, str(path)], cwd=REPO,
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = child.stdout.readline()
        assert line.strip() == "ready", child.stderr.read()
        os.kill(child.pid, signal.SIGKILL)
        child.wait(timeout=30)
    finally:
        if child.poll() is None:
            child.kill()
            child.wait()
    assert child.returncode == -signal.SIGKILL
    assert path.read_bytes()[-8:] != message_builders.MCAP_MAGIC  # no summary, no closing magic
    rec = recording.read(path)
    assert set(rec) == {"/tf", "/scan", "/scene", "/trajectory", "/metrics"}
    for topic, f in rec.items():
        assert len(f["time"]) == 7, topic  # exactly the flushed steps
    np.testing.assert_allclose(rec["/tf"]["x"], 0.01 * np.arange(7), atol=MM)
    np.testing.assert_allclose(rec["/scan"]["ranges"][:, 0], 1.0 + np.arange(7) / 1000, atol=MM)
    with pytest.raises(ValueError, match="killed.mcap"):
        recording.read(path, allow_truncated=False)


def _telemetry(k):
    return {"pose": np.array([0.1 * k, 0.0, 0.0]), "ranges": np.full(16, 2.0), "step": np.array(k)}


def test_copy_before_finish_reads_up_to_the_last_flush(tmp_path):
    path, early, cut = tmp_path / "live.mcap", tmp_path / "early.mcap", tmp_path / "cut.mcap"
    with recording.McapRecorder(path, 0.1, flush_every=4) as rec:
        for k in range(4):
            rec.add_step(_telemetry(k), reward=1.0)
        size_first = path.stat().st_size  # 4 steps: flushed
        for k in range(4, 10):
            rec.add_step(_telemetry(k), reward=1.0, done=(k == 9))  # flushes at 8 (every 4), 9 (done)
        shutil.copy(path, early)
        assert rec.steps == 10
    assert len(recording.read(early)["/tf"]["x"]) == 10
    # a kill in the middle of writing the second chunk: the file ends inside a record
    data = early.read_bytes()
    cut.write_bytes(data[:size_first + 40])
    rec_cut = recording.read(cut)
    assert [len(f["time"]) for f in rec_cut.values()] == [4] * 5
    np.testing.assert_allclose(rec_cut["/tf"]["x"], 0.1 * np.arange(4), atol=MM)
    # the finished file holds everything, its episodes and returns
    full = recording.read(path)
    assert full["/metrics"]["done"].tolist() == [0] * 9 + [1]
    assert full["/metrics"]["episode_return"][-1] == pytest.approx(10.0)
    np.testing.assert_array_equal(full["/tf"]["time"], np.arange(10) * 100_000_000)


# ------------------------------------------------------------------ schemas
def _validator(schema: dict):
    cls = jsonschema.validators.validator_for(schema)
    cls.check_schema(schema)
    return cls(schema)


def test_every_message_validates_against_its_schemas(recorded, training_file):
    shared = SHARED_SCHEMAS.is_dir()
    validators: dict = {}
    seen = set()
    for path in (recorded[0], training_file[0]):
        for m in messages(path):
            seen.add(m.schema)
            assert m.schema_data == recording.schema_text(m.schema)  # the project's text is stored
            if m.schema not in validators:  # the stored text (== the project's) and ../shared's
                validators[m.schema] = [_validator(json.loads(m.schema_data))]
                if shared and m.schema in FOXGLOVE:
                    name = recording.SCHEMA_FILES[m.schema]
                    validators[m.schema].append(
                        _validator(json.loads((SHARED_SCHEMAS / name).read_text())))
            for v in validators[m.schema]:
                v.validate(m.message)
    assert seen == set(FOXGLOVE) | {"lt_sac.StepMetrics", "lt_sac.TrainingMetrics"}
    if shared:
        assert all(len(validators[s]) == 2 for s in FOXGLOVE)
    # the validators do reject bad messages
    tf = next(m.message for m in messages(recorded[0]) if m.topic == "/tf")
    bad = copy.deepcopy(tf)
    del bad["rotation"]
    for v in validators["foxglove.FrameTransform"]:
        with pytest.raises(jsonschema.ValidationError):
            v.validate(bad)
    scene = next(m.message for m in messages(recorded[0]) if m.topic == "/scene")
    bad = copy.deepcopy(scene)
    bad["entities"][0]["cubes"][0]["size"]["x"] = "wide"
    for v in validators["foxglove.SceneUpdate"]:
        with pytest.raises(jsonschema.ValidationError):
            v.validate(bad)
    with pytest.raises(jsonschema.ValidationError):
        validators["lt_sac.StepMetrics"][0].validate({"timestamp": {"sec": 0, "nsec": 0}})


def test_project_schemas_are_the_foxglove_ones_with_the_licence_note():
    licence = json.loads((message_builders.SCHEMA_DIR / "FOXGLOVE_LICENSE.json").read_text())
    assert licence["license"] == "MIT" and "Copyright (c) Foxglove Technologies Inc" in licence["text"]
    for name in FOXGLOVE:
        ours = recording.load_schema(name)
        assert ours["title"] == name
        assert "Foxglove Technologies Inc" in ours["$comment"] and "MIT" in ours["$comment"]
        assert sorted(licence["applies_to"]) == sorted(
            recording.SCHEMA_FILES[n] for n in FOXGLOVE)
        if SHARED_SCHEMAS.is_dir():
            theirs = json.loads((SHARED_SCHEMAS / recording.SCHEMA_FILES[name]).read_text())
            ours.pop("$comment"), theirs.pop("$comment")
            assert ours == theirs, name
    if SHARED_SCHEMAS.is_dir():
        assert licence["text"] == (SHARED_SCHEMAS / "LICENSE").read_text()


# ------------------------------------------------------------------ training metrics
def test_training_metrics_channel(training_file, tmp_path):
    path, lines = training_file
    tr = recording.read(path)["/training"]
    np.testing.assert_array_equal(tr["time"], [1000 * (c + 1) * 1_000_000 for c in range(4)])
    np.testing.assert_array_equal(tr["stamp"], tr["time"])
    assert tr["chunk"].tolist() == [0, 1, 2, 3] and tr["env_steps"].dtype == np.int64
    np.testing.assert_allclose(tr["critic_loss"], [x["critic_loss"] for x in lines], atol=1e-6)
    assert tr["critic_loss"].shape == (4, 2)
    assert np.isnan(tr["eval_path_length"][:, 0]).all()  # NaN -> null -> NaN
    np.testing.assert_allclose(tr["eval_path_length"][:, 1], [2.0, 3.0, 4.0, 5.0])
    wall = tmp_path / "wall.mcap"
    recording.write_training(lines, wall, clock="wall")
    np.testing.assert_array_equal(recording.read(wall)["/training"]["time"],
                                  [int(round((1.5 * c + 0.25) * 1e9)) for c in range(4)])
    with pytest.raises(ValueError, match="run"):
        recording.write_training([{"env_steps": 1, "run": "a"}], tmp_path / "bad.mcap")
    with pytest.raises(ValueError, match="clock"):
        recording.TrainingRecorder(tmp_path / "x.mcap", clock="cpu")


# ------------------------------------------------------------------ bad files
def _flip_inside_first_chunk(src: Path, dst: Path) -> None:
    with open(src, "rb") as f:
        chunk = make_reader(f).get_summary().chunk_indexes[0]
    data = bytearray(src.read_bytes())
    mid = chunk.chunk_start_offset + chunk.chunk_length // 2
    data[mid:mid + 8] = bytes(b ^ 0xFF for b in data[mid:mid + 8])
    dst.write_bytes(bytes(data))


def test_missing_or_corrupt_files_raise_value_error_naming_the_file(recorded, tmp_path):
    path = recorded[0]
    cases = {"missing.mcap": None, "empty.mcap": b"", "text.mcap": b"this is not an mcap file\n" * 4,
             "magic_only_garbage.mcap": message_builders.MCAP_MAGIC + bytes(range(64)) + message_builders.MCAP_MAGIC}
    for name, content in cases.items():
        if content is not None:
            (tmp_path / name).write_bytes(content)
    _flip_inside_first_chunk(path, tmp_path / "flipped.mcap")
    # a finished file (closing magic) that ends early is corrupt, not a killed writer's file
    data = path.read_bytes()
    (tmp_path / "holed.mcap").write_bytes(data[:len(data) // 2] + message_builders.MCAP_MAGIC)
    for name in list(cases) + ["flipped.mcap", "holed.mcap"]:
        with pytest.raises(ValueError, match=name.replace(".", r"\.")):
            recording.read(tmp_path / name)
    assert recording.read(path)["/tf"]["x"].size  # the original is fine


# ------------------------------------------------------------------ defects found by review
def test_an_arena_without_statics_draws_no_phantom_shapes():
    """(f) has movers only: its padded box and circle slots are inactive and must not appear
    (the box mask was read as ``boxe_active`` and never found, drawing a zero box at 1e4 m)."""
    env = envs.make("f", episode_pairs=4)
    tel = jax.device_get(jax.jit(lambda k: env.telemetry(env.reset(k)))(jax.random.key(0)))
    assert not np.asarray(tel["box_active"]).any() and len(tel["boxes"]) >= 1
    msg = message_builders.scene_update(0, tel, 3.0, 0.105, 0.2)
    ids = [e["id"] for e in msg["entities"]]
    assert not [i for i in ids if i.startswith(("box_", "circle_"))], ids
    assert sum(i.startswith("mover_") for i in ids) == int(np.asarray(tel["mover_active"]).sum()) > 0


def test_no_return_beams_are_marked_by_intensity(recorded):
    """A beam with no return reads range_max; its intensity is 0 (a return: 1), and the file's
    metadata says so, so that a viewer can hide the false ring at the range limit."""
    path, data, rec = recorded
    scan = rec["/scan"]
    no_return = data["ranges"] >= 3.5
    assert no_return.any() and (~no_return).any()
    np.testing.assert_array_equal(scan["intensities"], np.where(no_return, 0.0, 1.0))
    with open(path, "rb") as f:
        meta = {m.name: m.metadata for m in make_reader(f).iter_metadata()}
    assert "0 = no return" in meta["lt_sac"]["scan_intensities"]
    assert float(meta["lt_sac"]["range_max"]) == 3.5


def test_training_lines_read_back_from_strict_json_record(tmp_path):
    """A resumed run records lines read back from metrics.jsonl, where NaN is null."""
    lines = [{"chunk": 0, "env_steps": 100, "wall_time": 1.0, "eval_path_length": [None, 2.5],
              "alpha": None}]
    path = recording.write_training(lines, tmp_path / "t.mcap")
    tr = recording.read(path)["/training"]
    assert np.isnan(tr["eval_path_length"][0, 0]) and tr["eval_path_length"][0, 1] == 2.5
    assert np.isnan(tr["alpha"][0])
