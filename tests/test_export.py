"""Policy export and the NumPy controller: parity with the jitted policy, the scan conventions, bad
files and bad input.

Parity: for every kind of policy (plain SAC with observation normalisation and layer norm, BIOM
with a scan history, T-SAC fusion over a normalised source with a longer history than the
source's, the openings and the progress and trail memories it lacks, LT-SAC fusion over BIOM,
residual, zero-shot, FT-SAC inheriting a normalised source's networks, a distilled student with a
progress memory, past actions in the observation of a policy with a randomised latency) a run
folder is written in-process (freshly initialised networks, as the training CLI
lays them out), exported with ``lt_sac.export.run_policy``, and 1000 simulator states (8 envs x 125
steps driven by the jitted policy ``Agent.act``) are replayed through ``Controller.step`` from the
full-resolution scan in a TurtleBot3 convention (tests/deploy_helpers.py builds it independently
of the bridge), odometry and goal: the rebuilt observation and the action agree with the
simulator's to 1e-5.
"""
import json
import math
import os
import subprocess
import sys
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from deploy_helpers import record_states, run_of, turtlebot_scan, write_run_folder
from envs.robot import HALF_TRACK, action_to_velocity
from lt_sac import export
from lt_sac.checkpoint import save_checkpoint
from lt_sac.config import make_config
from lt_sac.nn import with_input_norm
from lt_sac.runfolder import load_pretrained
from envs import lidar
from lt_sac.controller import Controller, PolicyFileError, act, beam_map, clean_ranges, \
    load_policy, opening_map, opening_ranges, parse_policy, source_index, velocity, wrap_angle
from lt_sac.fusion import source_view

REPO = Path(__file__).resolve().parents[1]
TINY = dict(num_envs=4, learning_starts=8, total_steps=16, batch_size=8, buffer_size=64,
            chunk_iterations=1, eval_trials=1, record_episodes=0)
SHORT = {"time_limit": 10.0}  # 50-step episodes: every recording restarts histories
CASES = {  # name: TrainConfig fields; "pretrained" names another case
    "src-raw": dict(algo="sac", scenario="a", hidden=(16, 16), obs_norm=True, layer_norm="both",
                    env=SHORT),
    "src-biom": dict(algo="l-sac", scenario="e", hidden=(8,), env={"history": 2, **SHORT}),
    "t-sac": dict(algo="t-sac", scenario="b", hidden=(8,), pretrained="src-raw",
                  env={"history": 2, "progress_memory": 20, "trail_memory": 10, "openings": True,
                       **SHORT}, w_min=0.45, w_max=0.55),
    "lt-sac": dict(algo="lt-sac", scenario="e", hidden=(8,), pretrained="src-biom",
                   env={"history": 3, **SHORT}),
    "residual": dict(algo="residual", scenario="a", hidden=(8,), pretrained="src-raw", env=SHORT),
    "zero-shot": dict(algo="zero-shot", scenario="e", hidden=(8,), pretrained="src-biom", env=SHORT),
    "ft-sac": dict(algo="ft-sac", scenario="b", hidden=(16, 16), pretrained="src-raw", env=SHORT),
    "distill": dict(algo="distill", scenario="b", hidden=(8,), pretrained="src-raw",
                    env={"progress_memory": 50, **SHORT}),
    "actions": dict(algo="sac", scenario="c", hidden=(8,),  # and critics with privileged inputs
                    env={"action_history": 2, "randomize": (("latency", 0, 2),), "reward": "geodesic",
                         "privileged": ("geodesic", "fidelity"), "wheel_limited_actions": True,
                         **SHORT}),
}
"""Each case costs a compile of its init and one of its recording (10-30 s on a loaded 2-core
machine): src-raw and t-sac run in the fast lane, the others are marked slow."""
CONVENTIONS = {  # name: (chronological, what a beam that hits nothing reads)
    "ccw-inf": (False, math.inf),  # Gazebo's TurtleBot3
    "cw-zero": (True, 0.0),  # the LDS-01 driver in chronological_order mode
    "ccw-zero": (False, 0.0),  # the LDS-01 driver
}


class Made(NamedTuple):
    path: Path
    trainer: object
    state: object


@pytest.fixture(scope="session")
def run_folder(tmp_path_factory):
    """``run_folder(name)``: the run folder of ``CASES[name]`` (made once per session)."""
    root = tmp_path_factory.mktemp("runs")
    made = {}

    def get(name: str) -> Made:
        if name not in made:
            spec = dict(CASES[name])
            if "pretrained" in spec:
                spec["pretrained"] = str(get(spec["pretrained"]).path)
            config = make_config("fast", **TINY, **spec)
            made[name] = Made(root / name, *write_run_folder(root / name, config))
        return made[name]

    return get


@pytest.fixture(scope="session")
def exported(run_folder):
    """``exported(name, run=0)``: ``lt_sac.export.run_policy`` of that run (made once)."""
    made = {}

    def get(name: str, run: int = 0) -> export.RunPolicy:
        if (name, run) not in made:
            made[name, run] = export.run_policy(run_folder(name).path, run)
        return made[name, run]

    return get


def replay(policy, rec: dict, convention: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The Controller's observations, actions and (v, w) over a recording, env by env, its
    history restarted at each episode's first step."""
    chronological, no_return = CONVENTIONS[convention]
    range_max = policy.meta["observation"]["range_max"]
    n_steps, n_envs = rec["first"].shape
    obs, actions, vw = (np.zeros(rec[k].shape) for k in ("obs", "action", "action"))
    for e in range(n_envs):
        controller = Controller(policy)
        for t in range(n_steps):
            if rec["first"][t, e]:
                controller.reset()
            ranges, angle_min, increment = turtlebot_scan(rec["ranges"][t, e], range_max,
                                                          chronological, no_return)
            cmd = controller.step(ranges, angle_min, increment, rec["pose"][t, e],
                                  rec["vel"][t, e], rec["goal"][t, e])
            assert cmd.reason is None, cmd.reason
            obs[t, e], actions[t, e], vw[t, e] = cmd.observation, cmd.action, (cmd.v, cmd.w)
    return obs, actions, vw


SLOW = pytest.mark.slow
PARITY = [("src-raw", 0, "ccw-inf"), pytest.param("t-sac", 1, "cw-zero", marks=SLOW),
          pytest.param("src-biom", 0, "ccw-zero", marks=SLOW),
          pytest.param("lt-sac", 1, "ccw-inf", marks=SLOW),
          pytest.param("residual", 0, "ccw-zero", marks=SLOW),
          pytest.param("zero-shot", 0, "cw-zero", marks=SLOW),
          pytest.param("ft-sac", 0, "ccw-inf", marks=SLOW),
          pytest.param("distill", 0, "ccw-zero", marks=SLOW),
          pytest.param("actions", 0, "cw-zero", marks=SLOW)]


@pytest.mark.parametrize("name, run, convention", PARITY)
def test_controller_matches_the_jitted_policy_on_1000_simulator_states(run_folder, exported, name,
                                                                     run, convention):
    made = run_folder(name)
    policy = parse_policy(exported(name, run).arrays)
    trainer = made.trainer
    actor, hyper = run_of(made.state.params.actor, run), trainer.config.hyper()
    rec = record_states(trainer.env, lambda obs: trainer.agent.act(actor, obs, hyper),
                        jax.random.PRNGKey(10 + run), n_envs=8, n_steps=125)
    assert rec["first"][1:].any(), "no episode ended: the history restart went untested"
    obs, actions, vw = replay(policy, rec, convention)
    np.testing.assert_allclose(obs, rec["obs"], rtol=0, atol=1e-5)
    np.testing.assert_allclose(actions, rec["action"], rtol=0, atol=1e-5)
    cfg = trainer.env.config
    expected = np.asarray(action_to_velocity(jnp.asarray(rec["action"]), cfg.v_max, cfg.w_max,
                                             cfg.wheel_limited_actions))
    np.testing.assert_allclose(vw, expected, rtol=0, atol=1e-5)
    assert np.ptp(rec["action"], axis=(0, 1)).min() > 0.01, "the policy's actions hardly vary"


def test_the_file_carries_what_each_policy_needs(run_folder, exported):
    raw = parse_policy(exported("src-raw").arrays)
    assert raw.meta["policy"]["combine"] == "plain"
    assert raw.meta["networks"]["actor"] == {"layers": 3, "layer_norm": [True, True, False],
                                             "input_norm": True}
    stats = run_of(run_folder("src-raw").state.obs_stats, 0)
    np.testing.assert_array_equal(raw.actor.input_mean, np.asarray(stats.mean, np.float64))
    assert not np.allclose(raw.actor.input_var, 1.0)  # statistics of real observations
    assert raw.obs_size == 45 and raw.meta["observation"]["mode"] == "raw"
    assert raw.meta["action"]["half_track"] is None  # the actions span the velocity box
    np.testing.assert_allclose(np.rad2deg(raw.beam_angles[20]), 0.0)  # the forward beam

    fused = parse_policy(exported("t-sac").arrays)
    obs = fused.meta["observation"]
    assert (fused.meta["policy"]["combine"], obs["history"], obs["source_history"]) == ("fusion", 2, 1)
    assert (obs["progress"], obs["source_progress"], obs["trail"], obs["source_trail"],
            obs["openings"], obs["source_openings"], fused.obs_size) == \
        (20, False, 10, False, True, False, 2 * 82 + 8)
    assert (fused.meta["policy"]["w_min"], fused.meta["policy"]["w_max"]) == (0.45, 0.55)
    assert fused.source.input_mean is not None and fused.fusion is not None
    assert fused.meta["provenance"]["pretrained"] == str(run_folder("src-raw").path)


@pytest.mark.parametrize("source", [{}, {"progress_memory": 20}, {"trail_memory": 10},
                                    {"progress_memory": 20, "trail_memory": 10, "openings": True},
                                    {"history": 2, "openings": True}])
def test_the_controller_shows_the_source_what_training_showed_it(exported, source):
    """The source's view of a target with two scans and their openings, two past actions and
    both memories, for each input the source may have: the controller's entries are the
    trainer's (``source_view``)."""
    fused = parse_policy(exported("t-sac").arrays)
    target = {"history": 2, "action_history": 2, "progress_memory": 20, "trail_memory": 10,
              "openings": True}
    spec = {**fused.meta["observation"], "actions": 2, "source_history": source.get("history", 1),
            **{f"source_{k}": f"{k}_memory" in source for k in ("progress", "trail")},
            "source_openings": "openings" in source}
    policy = fused._replace(meta={**fused.meta, "observation": spec})
    obs = np.arange(policy.obs_size, dtype=np.float32)
    trained = np.asarray(source_view(source, target, policy.obs_size)(jnp.asarray(obs)))
    np.testing.assert_array_equal(obs[source_index(policy)], trained)
    scans = 41 * (1 + ("openings" in source)) * source.get("history", 1)
    memories = sum(f"{k}_memory" in source for k in ("progress", "trail"))
    assert len(trained) == scans + 4 + 4 + 2 * memories
    if source == {"trail_memory": 10}:  # by hand: 2 x 82 scan values, 4 + 4, progress, trail
        assert trained.tolist() == list(range(41)) + list(range(164, 172)) + [174, 175]


@pytest.mark.parametrize("convention", ["ccw-inf", "cw-zero"])
def test_the_controller_finds_the_openings_the_simulator_finds(convention):
    """Each beam's opening from a TurtleBot3 scan of the simulator's full-resolution ranges, in
    either beam order, equals the simulator's (states of (c), whose walls have gaps)."""
    env = envs.make("c", openings=True, episode_pairs=4)
    states = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(4), 6))
    full = np.asarray(jax.vmap(env.telemetry)(states)["ranges"])
    chronological, no_return = CONVENTIONS[convention]
    for obs, ranges in zip(np.asarray(states.obs), full):
        scan, angle_min, increment = turtlebot_scan(ranges, 3.5, chronological, no_return)
        pairs, in_sector = opening_map(env.angles[env.sparse], len(scan), angle_min, increment)
        got = opening_ranges(clean_ranges(scan, 0.12, 3.5), pairs, in_sector, 3.5)
        np.testing.assert_allclose(got / 3.5, obs[41:82], atol=1e-6)


def test_a_scan_short_of_a_circle_opens_only_what_it_covers():
    """Three beams ahead: two pairs and no wrap; the beam behind has no pair (no return)."""
    pairs, in_sector = opening_map(np.array([0.0, math.pi]), 3, -0.1, 0.1)
    assert pairs.tolist() == [[0, 1], [1, 2]] and in_sector.tolist() == [[True, False]] * 2
    widest = opening_ranges(np.array([1.0, 2.0, 3.0]), pairs, in_sector, 3.5)
    np.testing.assert_array_equal(widest, [2.0, 3.5])


def test_the_controller_keeps_the_trail_as_the_simulator_does(exported):
    """The trail memory over scans from a known path: the pose at the first scan, then
    ``p + (x - p) / H`` per scan, in the robot's frame over range_max; restarted by ``reset``."""
    policy = parse_policy(exported("t-sac").arrays)
    horizon, controller = policy.trail, Controller(policy)
    scan, angle_min, increment = turtlebot_scan(np.full(360, 2.0), 3.5)
    poses = [(0.1 * t, 0.05 * t * t, 0.3 * t) for t in range(12)]
    trail = None
    for t, pose in enumerate(poses):
        if t == 7:
            controller.reset()
            trail = None
        cmd = controller.step(scan, angle_min, increment, pose, (0.1, 0.0), (2.5, 2.5))
        xy = np.array(pose[:2])
        trail = xy if trail is None else trail + (xy - trail) / horizon
        c, s = math.cos(pose[2]), math.sin(pose[2])
        d = trail - xy
        expected = np.clip([c * d[0] + s * d[1], c * d[1] - s * d[0]], -3.5, 3.5) / 3.5
        np.testing.assert_allclose(cmd.observation[-2:], expected, atol=1e-12)
    assert abs(cmd.observation[-1]) > 0.01  # the path curves: the trail is off to a side


@pytest.mark.slow
def test_the_file_carries_biom_regions_and_a_fixed_weight(exported):
    biom = parse_policy(exported("lt-sac").arrays)
    assert biom.meta["observation"]["mode"] == "biom" and len(biom.regions) == 8
    assert biom.meta["observation"]["region_edges"][0] == [-22.5, 22.5]  # dynamic: (e) has movers
    zero = parse_policy(exported("zero-shot").arrays)
    assert zero.meta["policy"]["fixed_weight"] == 1.0 and zero.fusion is None
    distilled = parse_policy(exported("distill").arrays)  # one plain network: the teacher stays
    assert distilled.meta["policy"]["combine"] == "plain" and distilled.source is None


def test_runs_of_a_sweep_export_their_own_networks(run_folder, exported):
    made = run_folder("src-raw")
    first, second = (parse_policy(exported("src-raw", i).arrays) for i in (0, 1))
    for i, policy in enumerate((first, second)):
        np.testing.assert_array_equal(policy.actor.weights[0],
                                      made.state.params.actor[0]["w"][i].astype(np.float64))
    assert not np.array_equal(first.actor.weights[0], second.actor.weights[0])


@pytest.mark.slow  # a compile of its own init: about 12 s
def test_a_run_with_a_policy_average_exports_and_transfers_the_average(tmp_path):
    """With ``policy_average`` the file and a transfer's source hold the running average (as the
    run's evaluation acts with it), with the run's last observation statistics, not the trained
    actor: here an average made unlike the actor (halved weights, stale statistics)."""
    config = make_config("fast", **TINY, **{**CASES["src-raw"], "policy_average": 0.9})
    trainer, state = write_run_folder(tmp_path, config)
    stale = jax.tree_util.tree_map(lambda x: x + 5.0, state.obs_stats)
    average = [{**layer, "w": 0.5 * layer["w"]} for layer in state.params.actor]
    average[0] = {**average[0], "input_norm": stale}
    save_checkpoint(tmp_path / "checkpoint.npz", state._replace(actor_average=average),
                    {"chunk": 0, "env_steps": 0})
    policy = export.run_policy(tmp_path, 1)
    acting = with_input_norm(run_of(average, 1), run_of(state.obs_stats, 1))
    obs = jax.random.uniform(jax.random.PRNGKey(0), (64, policy.obs_size), minval=-1.5, maxval=1.5)
    hyper = config.hyper()
    np.testing.assert_allclose(policy.act(obs), trainer.act(acting, obs, hyper), atol=1e-6)
    assert not np.allclose(policy.act(obs), trainer.act(run_of(state.params.actor, 1), obs, hyper),
                           atol=1e-3)
    weights = parse_policy(policy.arrays).actor.weights
    np.testing.assert_array_equal(weights[0], np.asarray(average[0]["w"][1], np.float64))
    source = load_pretrained(tmp_path, 1)
    np.testing.assert_array_equal(source.actor[1]["w"], average[1]["w"][1])
    np.testing.assert_array_equal(source.actor[0]["input_norm"].mean, state.obs_stats.mean[1])


# ----------------------------------------------------------------------------------- the CLI
def test_cli_writes_a_policy_the_controller_loads(run_folder, exported, tmp_path, capsys):
    made = run_folder("t-sac")
    out = tmp_path / "policy.npz"
    assert export.main([str(made.path), "--run", "1", "--out", str(out)]) == 0
    assert "fusion" in capsys.readouterr().out
    policy = load_policy(out)
    expected = parse_policy(exported("t-sac", 1).arrays)
    obs = np.random.default_rng(0).uniform(-1, 1, (50, policy.obs_size))
    np.testing.assert_array_equal(act(policy, obs), act(expected, obs))


@pytest.mark.slow
def test_onnx_export_matches_the_jitted_policy(run_folder, exported, tmp_path, capsys):
    """The export extra: a fusion policy over a normalised, layer-normed source, as ONNX."""
    pytest.importorskip("jax2onnx", reason="the export extra: pip install 'lt-sac[export]'")
    onnxruntime = pytest.importorskip("onnxruntime", reason="the export extra: pip install 'lt-sac[export]'")
    made = run_folder("t-sac")
    out, model = tmp_path / "policy.npz", tmp_path / "policy.onnx"
    assert export.main([str(made.path), "--out", str(out), "--onnx", str(model)]) == 0
    assert "onnxruntime agrees" in capsys.readouterr().out
    session = onnxruntime.InferenceSession(str(model), providers=["CPUExecutionProvider"])
    actor, hyper = run_of(made.state.params.actor, 0), made.trainer.config.hyper()
    rec = record_states(made.trainer.env, lambda obs: made.trainer.agent.act(actor, obs, hyper),
                        jax.random.PRNGKey(5), n_envs=8, n_steps=125)
    obs = rec["obs"].reshape(-1, rec["obs"].shape[-1]).astype(np.float32)
    got = session.run(["action"], {"observation": obs})[0]
    np.testing.assert_allclose(got, rec["action"].reshape(-1, 2), rtol=0, atol=1e-5)
    meta = json.loads(session.get_modelmeta().custom_metadata_map["lt_sac_policy"])
    assert meta["format"] == "lt-sac-policy" and len(meta["observation"]["beam_angles"]) == 41


def _corrupt_checkpoint(made: Made, tmp_path: Path) -> Path:
    folder = tmp_path / "corrupt"
    folder.mkdir()
    (folder / "config.json").write_text((made.path / "config.json").read_text())
    (folder / "checkpoint.npz").write_bytes(b"not a zip file")
    return folder


@pytest.mark.parametrize("case", ["missing", "not-a-run", "run-out-of-range", "corrupt", "no-out-dir"])
def test_cli_bad_input_exits_2_naming_it(run_folder, tmp_path, capsys, case):
    made = run_folder("src-raw")
    argv, needle = {
        "missing": ([str(tmp_path / "nope"), "--out", str(tmp_path / "p.npz")], "does not exist"),
        "not-a-run": ([str(tmp_path), "--out", str(tmp_path / "p.npz")], "not a run folder"),
        "run-out-of-range": ([str(made.path), "--run", "2", "--out", str(tmp_path / "p.npz")],
                             "--run 2 is out of range"),
        "corrupt": ([str(_corrupt_checkpoint(made, tmp_path)), "--out", str(tmp_path / "p.npz")],
                    "corrupt"),
        "no-out-dir": ([str(made.path), "--out", str(tmp_path / "no" / "p.npz")], "does not exist"),
    }[case]
    with pytest.raises(SystemExit) as exit_info:
        export.main(argv)
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert needle in err and "Traceback" not in err
    assert not (tmp_path / "p.npz").exists()


@pytest.mark.slow
def test_train_then_export_on_the_command_line(tmp_path):
    """The real commands, one after another: a tiny training run, then its export."""
    run_dir, out = tmp_path / "run", tmp_path / "policy.npz"
    train = [sys.executable, "-m", "lt_sac.train", "--scenario", "a", "--steps", "64",
             "--num-envs", "4", "--set", "hidden=[8]", "--set", "learning_starts=16",
             "--set", "batch_size=8", "--set", "chunk_iterations=4", "--set", "eval_trials=2",
             "--set", "record_episodes=0", "--out", str(run_dir), "--quiet", "--no-cache"]
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    subprocess.run(train, cwd=REPO, env=env, check=True, capture_output=True, timeout=600)
    done = subprocess.run([sys.executable, "-m", "lt_sac.export", str(run_dir), "--out", str(out)],
                          cwd=REPO, env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    policy = load_policy(out)
    assert policy.meta["provenance"]["algo"] == "sac" and policy.obs_size == 45
    with np.load(run_dir / "checkpoint.npz") as ckpt:
        np.testing.assert_array_equal(policy.actor.weights[-1],
                                      ckpt[".params.actor[1]['w']"][0].astype(np.float64))


# ----------------------------------------------------------------------------------- the scan
POLICY_BEAMS = lidar.beam_angles(360, 2 * math.pi)[lidar.sparse_indices(360, 41, 2 * math.pi)]
"""The raw observation's 41 beams (rad)."""


@pytest.mark.parametrize("count, angle_min, increment", [
    (360, 0.0, 2 * math.pi / 360),  # LDS-01
    (360, 0.0, -2 * math.pi / 360),  # LDS-01, chronological_order
    (360, -math.pi, 2 * math.pi / 360),  # the simulator's own order
    (720, 1.0, 2 * math.pi / 720),  # finer, starting elsewhere
    (100, 0.3, -2 * math.pi / 100),  # coarser, clockwise
])
def test_each_policy_beam_takes_the_scan_beam_nearest_in_angle(count, angle_min, increment):
    index, covered = beam_map(POLICY_BEAMS, count, angle_min, increment)
    assert covered.all()
    gap = np.abs(wrap_angle(angle_min + index * increment - POLICY_BEAMS))
    assert (gap <= abs(increment) / 2 + 1e-9).all()
    if count == 360:  # the policy's beams are among the scan's: exact
        assert gap.max() < 1e-9
        degrees = np.round(np.rad2deg(angle_min + index * increment)) % 360
        np.testing.assert_array_equal(degrees, np.round(np.rad2deg(POLICY_BEAMS)) % 360)


def test_beams_outside_a_narrower_scan_read_as_no_return():
    # 181 beams from -90 to +90 degrees: the rear half of the policy's beams is not covered
    index, covered = beam_map(POLICY_BEAMS, 181, -math.pi / 2, math.pi / 180)
    front = np.abs(POLICY_BEAMS) <= math.pi / 2 + 1e-9
    np.testing.assert_array_equal(covered, front)


@pytest.mark.parametrize("count, angle_min, increment", [(0, 0.0, 0.1), (10, 0.0, 0.0),
                                                         (10, math.nan, 0.1), (10, 0.0, math.inf)])
def test_a_scan_layout_that_is_no_layout_is_refused(count, angle_min, increment):
    with pytest.raises(ValueError, match="angle_increment"):
        beam_map(POLICY_BEAMS, count, angle_min, increment)


def test_missing_returns_are_mapped_as_robotis_and_the_driver_mean_them():
    raw = [math.inf, math.nan, 0.0, -math.inf, 0.05, 1.0, 5.0]
    np.testing.assert_array_equal(clean_ranges(raw, 0.12, 3.5), [3.5, 0.12, 3.5, 0.12, 0.12, 1.0, 3.5])


# ----------------------------------------------------------------------------------- refusals
@pytest.fixture(scope="module")
def raw_policy(exported):
    return parse_policy(exported("src-raw").arrays)


def _scan(n: int = 360, value: float = 1.0):
    return np.full(n, value), 0.0, 2 * math.pi / n


@pytest.mark.parametrize("case, needle", [
    ("all-inf", "no valid return"), ("all-nan", "no valid return"), ("all-zero", "no valid return"),
    ("nan-pose", "odometry is not finite"), ("nan-velocity", "odometry is not finite"),
    ("no-goal", "no goal"), ("nan-goal", "goal"), ("at-goal", "goal reached"),
    ("zero-increment", "angle_increment"),
])
def test_the_controller_refuses_with_a_zero_command_and_a_reason(raw_policy, case, needle):
    scan, pose, vel, goal = _scan(), (0.0, 0.0, 0.0), (0.1, 0.0), (2.0, 0.0)
    scan = {"all-inf": _scan(value=math.inf), "all-nan": _scan(value=math.nan),
            "all-zero": _scan(value=0.0), "zero-increment": (scan[0], 0.0, 0.0)}.get(case, scan)
    pose = {"nan-pose": (0.0, math.nan, 0.0)}.get(case, pose)
    vel = {"nan-velocity": (math.nan, 0.0)}.get(case, vel)
    goal = {"no-goal": None, "nan-goal": (math.nan, 1.0), "at-goal": (0.1, 0.05)}.get(case, goal)
    controller = Controller(raw_policy)
    assert controller.step(*_scan(value=2.0), (0.0, 0.0, 0.0), (0.0, 0.0), (2.0, 0.0)).reason is None
    assert controller.history is not None
    cmd = controller.step(*scan, pose, vel, goal)
    assert (cmd.v, cmd.w) == (0.0, 0.0) and needle in cmd.reason
    assert controller.history is None  # the next good scan starts a fresh history


def test_commands_are_clamped_to_the_limits(raw_policy):
    controller = Controller(raw_policy, v_limit=0.05, w_limit=0.1)
    rng = np.random.default_rng(1)
    for _ in range(20):
        cmd = controller.step(rng.uniform(0.2, 3.5, 360), 0.0, 2 * math.pi / 360,
                              rng.uniform(-2, 2, 3), (0.0, 0.0), rng.uniform(-2, 2, 2))
        assert cmd.reason is None and abs(cmd.v) <= 0.05 and abs(cmd.w) <= 0.1


@pytest.mark.parametrize("half_track", [None, HALF_TRACK])
def test_commands_map_actions_as_the_simulator_does(exported, half_track):
    action = {"v_max": 0.22, "w_max": 2.84, "half_track": half_track}
    policy = parse_policy(_rewritten(exported("src-raw").arrays, action=action))
    actions = np.random.default_rng(2).uniform(-1, 1, (200, 2)).astype(np.float32)
    got = np.array([velocity(policy, a) for a in actions])
    expected = action_to_velocity(jnp.asarray(actions), 0.22, 2.84, half_track is not None)
    np.testing.assert_allclose(got, np.asarray(expected), rtol=0, atol=1e-6)
    assert (got[:, 0] <= np.maximum(0.22 - (half_track or 0.0) * np.abs(got[:, 1]), 0) + 1e-6).all()


# ----------------------------------------------------------------------------------- bad files
def _rewritten(arrays: dict, **meta_changes) -> dict:
    meta = json.loads(arrays["meta"].tobytes().decode())
    meta.update(meta_changes)
    return {**arrays, "meta": np.frombuffer(json.dumps(meta).encode(), np.uint8)}


def test_bad_policy_files_are_refused_naming_the_file_and_the_fault(exported, tmp_path):
    arrays = exported("src-raw").arrays
    cases = {
        "version.npz": (_rewritten(arrays, version=2), "format version 2"),
        "format.npz": (_rewritten(arrays, format="something-else"), "not an lt-sac policy"),
        "shapes.npz": ({**arrays, "actor/0/w": np.zeros((44, 16), np.float32)}, "inconsistent"),
        "no-meta.npz": ({k: v for k, v in arrays.items() if k != "meta"}, "no 'meta'"),
        "half-track.npz": (_rewritten(arrays, action={"v_max": 0.22, "w_max": 2.84,
                                                      "half_track": -0.08}), "half_track -0.08"),
    }
    for name, (content, needle) in cases.items():
        export.write_policy(tmp_path / name, content)
        with pytest.raises(PolicyFileError, match=needle) as info:
            load_policy(tmp_path / name)
        assert name in str(info.value)
    (tmp_path / "corrupt.npz").write_bytes(b"PK\x03\x04 truncated")
    with pytest.raises(PolicyFileError, match="corrupt"):
        load_policy(tmp_path / "corrupt.npz")
    with pytest.raises(PolicyFileError, match="does not exist"):
        load_policy(tmp_path / "absent.npz")


def test_the_controller_imports_with_numpy_alone():
    """The robot's Python may have neither JAX nor brax: block them and import."""
    code = ("import sys\n"
            "for m in ('jax', 'jaxlib', 'brax', 'flax', 'optax', 'envs', 'mcap'):\n"
            "    sys.modules[m] = None\n"
            "import lt_sac.controller, lt_sac.ros.controller\n"
            "print(sorted(m for m in sys.modules if m.startswith('lt_sac')))\n")
    done = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True,
                          timeout=60)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "['lt_sac', 'lt_sac.controller', 'lt_sac.ros', 'lt_sac.ros.controller']"
