"""ROS Noetic: the node's logic on real message objects, the robot's own Python, and the whole loop
(rosmaster + envs.ros_bridge + lt_sac.ros.controller over real topics) against ``run_trials``.

Needs Debian's ROS packages (CI's ``.ci/run`` installs them, ``envs.ros_bridge.ROS_INSTALL``);
without them every test here skips, naming the install command. Importing ``envs.ros_bridge``
makes rospy importable in this process, as it does for the bridge: Debian's dist-packages folder
is appended to the END of ``sys.path`` (the environment's own packages keep precedence).

The loop: the bridge runs in lockstep (it publishes a step's clock, tf, odometry and scan, waits
for the one Twist that answers them, then steps; the controller acts on a scan once the odometry
of the same stamp is in, and answers every goal with one zero Twist), so the episodes through ROS
are the simulator's own ``step(state, act(obs))``: the recorded poses and actions match
``run_trials``' on the same start/goal pairs step for step (to 1e-4), and so do the outcomes; the
success rates agree within run_trials' Wilson interval. One exception is allowed and checked: the
bridge and run_trials are two compiled programs, which round the same float32 maths differently
in the last bit, so at a pose where a ray grazes an obstacle's edge (or the heading is at +-pi)
one may see a hit and the other a miss; a trial may part there, and only there (at most 2 of 40).
"""
import json
import math
import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs import ros_bridge  # noqa: I001  (first: it makes rospy importable, see above)
import envs
from envs.robot import action_to_velocity
from deploy_helpers import ROBOT_PYTHON, goal_seeking_actor, turtlebot_scan
from lt_sac.controller import Controller, load_policy
from lt_sac.export import policy_arrays, write_policy
from lt_sac.nn import LayerNorm
from lt_sac.normalize import RunningStats
from lt_sac.policy import deterministic_action
from lt_sac.rollout import Policy, run_trials
from lt_sac.sac import gaussian_agent
from lt_sac.scoring import wilson_interval

rospy = pytest.importorskip("rospy", reason=f"ROS Noetic is not installed: {ros_bridge.ROS_INSTALL}")
from geometry_msgs.msg import PoseStamped  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402
from sensor_msgs.msg import LaserScan  # noqa: E402

from lt_sac.ros.controller import ControllerNode, Params  # noqa: E402

REPO = Path(__file__).resolve().parents[1]


def _robot_python_has_ros() -> bool:
    if not (os.path.exists(ROBOT_PYTHON) and shutil.which("rosmaster")):
        return False
    done = subprocess.run([ROBOT_PYTHON, "-c", "import rospy, numpy, sensor_msgs.msg, nav_msgs.msg, "
                           "geometry_msgs.msg"], capture_output=True, timeout=60)
    return done.returncode == 0


ROBOT = pytest.mark.skipif(not _robot_python_has_ros(),
                           reason=f"{ROBOT_PYTHON} lacks rospy or there is no rosmaster: "
                                  f"{ros_bridge.ROS_INSTALL}")


@pytest.fixture(scope="module")
def env_a():
    return envs.make("a")


@pytest.fixture(scope="module")
def actor(env_a):
    """The goal-seeking actor (deploy_helpers) every test here drives with."""
    return goal_seeking_actor(env_a, jax.random.PRNGKey(3))


@pytest.fixture(scope="module")
def policy_file(tmp_path_factory, env_a, actor):
    return write_policy(tmp_path_factory.mktemp("policy") / "policy.npz", policy_arrays(env_a, actor))


# ----------------------------------------------------------------------------------- messages
def stamp_of(t: float):
    return rospy.Time.from_sec(t)


def scan_msg(t: float, ranges=None, angle_min: float = 0.0, increment: float = 2 * math.pi / 360):
    msg = LaserScan()
    msg.header.stamp, msg.header.frame_id = stamp_of(t), "base_scan"
    msg.ranges = list(np.full(360, 2.0) if ranges is None else ranges)
    msg.angle_min, msg.angle_increment, msg.range_min, msg.range_max = angle_min, increment, 0.12, 3.5
    return msg


def odom_msg(t: float, x: float = 0.0, y: float = 0.0, yaw: float = 0.0, v: float = 0.0,
             w: float = 0.0, frame: str = "odom"):
    msg = Odometry()
    msg.header.stamp, msg.header.frame_id, msg.child_frame_id = stamp_of(t), frame, "base_footprint"
    msg.pose.pose.position.x, msg.pose.pose.position.y = x, y
    msg.pose.pose.orientation.z, msg.pose.pose.orientation.w = math.sin(yaw / 2), math.cos(yaw / 2)
    msg.twist.twist.linear.x, msg.twist.twist.angular.z = v, w
    return msg


def goal_msg(x: float, y: float, frame: str = "odom"):
    msg = PoseStamped()
    msg.header.frame_id = frame
    msg.pose.position.x, msg.pose.position.y, msg.pose.orientation.w = x, y, 1.0
    return msg


class Harness:
    """A ``ControllerNode`` whose Twists, log lines and clock are the test's."""

    def __init__(self, policy, **params):
        self.sent, self.logs, self.now = [], [], 10.0
        self.node = ControllerNode(Params(policy=str(policy), **params),
                                   lambda v, w: self.sent.append((v, w)),
                                   lambda level, text: self.logs.append((level, text)),
                                   lambda: self.now)

    def step(self, t: float, **odom) -> tuple:
        """Odometry then a scan at ``t`` (the clock at ``t`` too); returns the Twist."""
        self.now = t
        n = len(self.sent)
        self.node.on_odom(odom_msg(t, **odom))
        self.node.on_scan(scan_msg(t))
        assert len(self.sent) == n + 1
        return self.sent[-1]

    def said(self, text: str) -> bool:
        return any(text in line for _, line in self.logs)


# ----------------------------------------------------------------------------------- the node
def test_the_node_drives_as_the_controller_and_answers_each_scan_and_goal_once(policy_file):
    h = Harness(policy_file, goal=[2.0, 1.0])
    oracle = Controller(load_policy(policy_file))
    for k in range(5):
        v, w = h.step(10.0 + 0.2 * k, x=0.1 * k, yaw=0.05 * k, v=0.1)
        cmd = oracle.step(np.full(360, 2.0), 0.0, 2 * math.pi / 360, (0.1 * k, 0.0, 0.05 * k),
                          (0.1, 0.0), (2.0, 1.0))
        assert cmd.reason is None and (v, w) == pytest.approx((cmd.v, cmd.w), abs=1e-9) and v > 0
    h.node.on_goal(goal_msg(-1.0, 0.5))
    assert h.sent[-1] == (0.0, 0.0) and len(h.sent) == 6 and h.node.goal == (-1.0, 0.5)
    assert h.step(11.2, x=0.4)[0] > 0 and h.said("driving to the goal (-1.00, 0.50)")


def test_without_a_goal_every_scan_gets_a_zero_twist_and_one_log_line(policy_file):
    h = Harness(policy_file)
    assert [h.step(10.0 + 0.2 * k) for k in range(3)] == [(0.0, 0.0)] * 3
    assert sum("no goal" in line for _, line in h.logs) == 1


def test_a_scan_waits_for_odometry_as_new_as_itself(policy_file):
    h = Harness(policy_file, goal=[2.0, 0.0])
    h.node.on_odom(odom_msg(9.8))
    h.now = 10.0
    h.node.on_scan(scan_msg(10.0))
    assert h.sent == []  # the newest odometry is a step older than the scan
    h.node.on_odom(odom_msg(10.0))
    assert len(h.sent) == 1 and h.sent[0][0] > 0
    h.node.on_scan(scan_msg(10.2))
    h.node.on_scan(scan_msg(10.4))  # the scan of 10.2 never got its odometry
    assert h.sent[1:] == [(0.0, 0.0)] and h.said("scan dropped")
    h.node.on_odom(odom_msg(10.4))
    assert len(h.sent) == 3 and h.sent[2][0] > 0


@pytest.mark.parametrize("case, needle", [
    ("nan-position", "odometry is not finite"), ("nan-orientation", "odometry is not finite"),
    ("nan-twist", "odometry is not finite"), ("odom-frame", "odometry in frame 'map'"),
    ("all-inf", "no valid return"), ("all-nan", "no valid return"), ("all-zero", "no valid return"),
    ("no-ranges", "no valid return"), ("zero-increment", "angle_increment"),
    ("stale-scan", "scan is stale"), ("stale-odom", "odometry is stale"),
    ("at-goal", "goal reached"),
])
def test_bad_or_stale_input_gives_a_zero_twist_and_says_why(policy_file, case, needle):
    h = Harness(policy_file, goal=[2.0, 0.0], max_age=0.5)
    assert h.step(10.0)[0] > 0
    odom = {"nan-position": dict(x=math.nan), "nan-orientation": dict(yaw=math.nan),
            "nan-twist": dict(w=math.nan), "odom-frame": dict(frame="map"),
            "at-goal": dict(x=1.9)}.get(case, {})
    scan = {"all-inf": dict(ranges=[math.inf] * 360), "all-nan": dict(ranges=[math.nan] * 360),
            "all-zero": dict(ranges=[0.0] * 360), "no-ranges": dict(ranges=[]),
            "zero-increment": dict(increment=0.0)}.get(case, {})
    t_scan, t_odom, h.now = {"stale-scan": (10.1, 10.1, 10.7), "stale-odom": (10.2, 10.16, 10.69)}.get(
        case, (10.2, 10.2, 10.2))
    h.node.on_odom(odom_msg(t_odom, **odom))
    h.node.on_scan(scan_msg(t_scan, **scan))
    assert h.sent[-1] == (0.0, 0.0) and len(h.sent) == 2
    assert h.said(needle), h.logs


@pytest.mark.parametrize("frame, x, needle", [("map", 1.0, "frame 'map'"), ("odom", math.nan, "not finite")])
def test_a_goal_in_another_frame_or_not_finite_is_refused_and_clears_the_goal(policy_file, frame, x, needle):
    h = Harness(policy_file, goal=[2.0, 0.0])
    assert h.step(10.0)[0] > 0
    h.node.on_goal(goal_msg(x, 1.0, frame))
    assert h.sent[-1] == (0.0, 0.0) and h.node.goal is None and h.said(needle)
    assert h.step(10.2) == (0.0, 0.0) and h.said("no goal")
    h.node.on_goal(goal_msg(1.0, 1.0, "/odom"))  # tf1-style leading slash: the same frame
    assert h.node.goal == (1.0, 1.0) and h.step(10.4)[0] > 0


@pytest.mark.parametrize("case", ["version", "corrupt", "missing"])
def test_an_unusable_policy_file_is_logged_and_every_scan_gets_zero(policy_file, tmp_path, case):
    path = tmp_path / "bad.npz"
    if case == "version":
        with np.load(policy_file) as data:
            arrays = {k: data[k] for k in data.files}
        meta = json.loads(arrays["meta"].tobytes().decode())
        arrays["meta"] = np.frombuffer(json.dumps({**meta, "version": 99}).encode(), np.uint8)
        write_policy(path, arrays)
    elif case == "corrupt":
        path.write_bytes(policy_file.read_bytes()[:300])
    h = Harness(path, goal=[2.0, 0.0])
    assert any(level == "error" and str(path) in line for level, line in h.logs)
    assert [h.step(10.0 + 0.2 * k) for k in range(3)] == [(0.0, 0.0)] * 3
    h.node.on_goal(goal_msg(1.0, 1.0))
    assert h.sent[-1] == (0.0, 0.0) and len(h.sent) == 4


def test_a_moving_robot_is_stopped_when_its_scans_stop_and_on_shutdown(policy_file):
    h = Harness(policy_file, goal=[2.0, 0.0], max_age=0.5)
    assert h.step(10.0)[0] > 0
    h.now = 10.4
    h.node.check_stale()
    assert len(h.sent) == 1  # not stale yet
    h.now = 10.6
    h.node.check_stale()
    assert h.sent[-1] == (0.0, 0.0) and h.said("scans stopped")
    h.node.check_stale()
    assert len(h.sent) == 2  # stopped already: nothing more to say
    h.node.shutdown()
    assert h.sent[-1] == (0.0, 0.0) and h.said("shutting down")


def test_commands_are_clamped_to_the_limit_parameters(policy_file):
    h = Harness(policy_file, goal=[2.0, 2.0], v_limit=0.05, w_limit=0.2)
    for k in range(5):
        v, w = h.step(10.0 + 0.2 * k, yaw=1.0 * k)
        assert 0 < v <= 0.05 and abs(w) <= 0.2


def test_when_ros_time_moves_back_newer_odometry_is_forgotten(policy_file):
    h = Harness(policy_file, goal=[2.0, 0.0])
    h.step(300.0, x=1.5, yaw=2.0)
    h.now = 1.0
    h.node.on_scan(scan_msg(1.0))  # a restarted simulator: its scan before its odometry
    assert len(h.sent) == 1 and h.said("ROS time moved back to 1.00 s")
    h.node.on_odom(odom_msg(1.0, x=-1.0))
    fresh = Controller(load_policy(policy_file)).step(np.full(360, 2.0), 0.0, 2 * math.pi / 360,
                                                     (-1.0, 0.0, 0.0), (0.0, 0.0), (2.0, 0.0))
    assert h.sent[-1] == pytest.approx((fresh.v, fresh.w), abs=1e-9)


# ----------------------------------------------------------------------------------- the robot's Python
@ROBOT
def test_the_robots_python_reproduces_a_normalised_layer_normed_policy(env_a, tmp_path):
    """Debian's python3 (NumPy 1.24, no JAX) runs lt_sac.controller: the same actions as
    lt_sac's own network code (input statistics, layer normalisation) to 1e-5."""
    rng = np.random.default_rng(0)
    size = env_a.observation_size
    stats = RunningStats(rng.normal(0, 0.3, size).astype(np.float32),
                         rng.uniform(0.001, 0.2, size).astype(np.float32), np.float32(100))
    actor = [{"w": rng.normal(0, 0.5, (size, 16)).astype(np.float32), "b": np.zeros(16, np.float32),
              "norm": LayerNorm(), "input_norm": stats},
             {"w": rng.normal(0, 0.5, (16, 4)).astype(np.float32), "b": np.ones(4, np.float32)}]
    path = write_policy(tmp_path / "policy.npz", policy_arrays(env_a, actor))
    obs = rng.uniform(-1, 1, (200, size)).astype(np.float32)
    expected = np.asarray(deterministic_action(actor, obs))
    np.save(tmp_path / "obs.npy", obs)
    code = (f"import sys, numpy as np\nsys.path.insert(0, {str(REPO)!r})\n"
            "from lt_sac.controller import act, load_policy\n"
            f"a = act(load_policy({str(path)!r}), np.load({str(tmp_path / 'obs.npy')!r}).astype(np.float64))\n"
            f"np.save({str(tmp_path / 'got.npy')!r}, a)\nprint(np.__version__)")
    done = subprocess.run([ROBOT_PYTHON, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    np.testing.assert_allclose(np.load(tmp_path / "got.npy"), expected, rtol=0, atol=1e-5)
    assert np.ptp(expected, axis=0).min() > 0.1  # the actions vary: the comparison means something


def test_bridge_bad_input_exits_2_before_touching_ros(capsys):
    for argv, needle in ((["--trials", "0"], "--trials 0"), (["--rate", "0"], "--rate 0.0"),
                         (["--env", "n_beams=-1"], "n_beams"), (["--scenario", "z"], "'z'")):
        with pytest.raises(SystemExit) as info:
            ros_bridge.main(argv)
        assert info.value.code == 2 and needle in capsys.readouterr().err


def test_the_bridge_speaks_the_turtlebot3_conventions():
    sim = np.linspace(0.5, 3.5, 360)  # sim beam i at -pi + i degrees; the last beams hit nothing
    for chronological in (False, True):
        ranges, increment = ros_bridge.laserscan_ranges(sim, 3.5, chronological, "zero")
        expected, _, expected_increment = turtlebot_scan(sim, 3.5, chronological, 0.0)
        np.testing.assert_allclose(ranges, expected, rtol=1e-6)
        assert increment == pytest.approx(expected_increment)
    np.testing.assert_allclose(ros_bridge.twist_action(0.11, -1.42, 0.22, 2.84), [0.0, -0.5])
    np.testing.assert_array_equal(ros_bridge.twist_action(math.nan, 1.0, 0.22, 2.84), [-1.0, 0.0])
    for v, w in ((0.1, 1.0), (0.0, -2.84), (0.22, 0.0), (0.05, -2.0)):  # wheel-limited: round trip
        a = ros_bridge.twist_action(v, w, 0.22, 2.84, wheel_limited=True)
        np.testing.assert_allclose(action_to_velocity(jnp.asarray(a), 0.22, 2.84, True), [v, w],
                                   atol=1e-6)
    a = ros_bridge.twist_action(0.22, 1.0, 0.22, 2.84, wheel_limited=True)  # beyond: the limit
    np.testing.assert_allclose(action_to_velocity(jnp.asarray(a), 0.22, 2.84, True), [0.14, 1.0],
                               atol=1e-6)


# ----------------------------------------------------------------------------------- the loop
def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def ros_env(tmp_path_factory):
    """A rosmaster on a free port; the environment that points processes at it."""
    home = tmp_path_factory.mktemp("ros")
    port = _free_port()
    env = dict(os.environ, ROS_MASTER_URI=f"http://127.0.0.1:{port}", ROS_IP="127.0.0.1",
               ROS_HOME=str(home), ROS_LOG_DIR=str(home / "log"), JAX_PLATFORMS="cpu",
               JAX_COMPILATION_CACHE_DIR=str(home / "jax-cache"),  # the bridges share compiles
               JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0")
    with open(home / "master.log", "w") as log:
        master = subprocess.Popen(["rosmaster", "--core", "-p", str(port)], env=env, stdout=log,
                                  stderr=subprocess.STDOUT)
    deadline = time.monotonic() + 30
    while True:
        try:
            socket.create_connection(("127.0.0.1", port), timeout=1).close()
            break
        except OSError:
            assert time.monotonic() < deadline and master.poll() is None, "rosmaster did not start"
            time.sleep(0.1)
    yield env
    master.terminate()
    master.wait(timeout=30)


def _wait_for_line(proc: subprocess.Popen, needle: str, timeout: float) -> list[str]:
    """Lines of ``proc``'s stdout up to one holding ``needle`` (then the rest drains in a thread)."""
    lines, found = [], threading.Event()

    def read():
        for line in proc.stdout:
            lines.append(line)
            if needle in line:
                found.set()
        found.set()

    threading.Thread(target=read, daemon=True).start()
    assert found.wait(timeout) and any(needle in x for x in lines), "".join(lines)
    return lines


LOOP = [("a", 11, []), ("b", 12, ["--chronological", "--no-return", "zero", "--markers"])]
TRIALS = 20


@ROBOT
@pytest.mark.slow
def test_the_loop_over_ros_matches_run_trials_step_for_step(ros_env, policy_file, actor, tmp_path):
    controller = probe = None
    parted = 0
    log = open(tmp_path / "controller.log", "w")
    pool = ThreadPoolExecutor(1)  # the references compile while the bridges run
    references = {scenario: pool.submit(_reference, scenario, seed, actor) for scenario, seed, _ in LOOP}
    try:
        for scenario, seed, flags in LOOP:
            record = tmp_path / f"{scenario}.json"
            if "--markers" in flags:
                probe = subprocess.Popen([ROBOT_PYTHON, str(REPO / "tests" / "ros_probe.py"),
                                          str(tmp_path / "probe.json"), "120"], env=ros_env,
                                         stdout=subprocess.PIPE, text=True)
                _wait_for_line(probe, "listening", 60)
            bridge = subprocess.Popen(
                [sys.executable, "-m", "envs.ros_bridge", "--scenario", scenario, "--lockstep",
                 "--cmd-timeout", "30",  # a loaded machine is slow, never wrong: wait for answers
                 "--trials", str(TRIALS), "--seed", str(seed), "--record", str(record), *flags],
                cwd=REPO, env=ros_env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
            lines = _wait_for_line(bridge, "ready", 120)
            if controller is None:  # after /use_sim_time is set; it serves both arenas
                controller = subprocess.Popen([ROBOT_PYTHON, "-m", "lt_sac.ros.controller",
                                               f"_policy:={policy_file}"], cwd=REPO, env=ros_env,
                                              stdout=log, stderr=subprocess.STDOUT)
            assert bridge.wait(timeout=300) == 0, "".join(lines)
            parted += _check_against_run_trials(json.loads(record.read_text()),
                                                references[scenario].result())
        assert parted <= 2, f"{parted} of {len(LOOP) * TRIALS} trials parted at a discontinuity"
        assert probe.wait(timeout=60) == 0
        _check_conventions(json.loads((tmp_path / "probe.json").read_text()))
        _check_real_time(ros_env, tmp_path)
        controller.send_signal(signal.SIGINT)
        assert controller.wait(timeout=30) == 0
        unset = subprocess.run([ROBOT_PYTHON, "-m", "lt_sac.ros.controller", "__name:=unset"],
                               cwd=REPO, env=ros_env, capture_output=True, text=True, timeout=60)
        assert unset.returncode == 2 and "~policy is not set" in unset.stdout + unset.stderr
    finally:
        pool.shutdown(wait=True)
        for proc in (controller, probe):
            if proc is not None and proc.poll() is None:
                proc.kill()
        log.close()
    text = (tmp_path / "controller.log").read_text()
    assert "Traceback" not in text and "zero Twist: shutting down" in text
    assert "ROS time moved back" in text  # the second arena's clock started again


def _reference(scenario: str, seed: int, actor) -> tuple:
    """run_trials' trials of the actor on ``scenario`` with key ``seed``: the env, the result
    (with every step's telemetry) and the trials' first states."""
    env = envs.make(scenario)
    policy = Policy(gaussian_agent(env.observation_size, 2, (8,)).act, actor)
    key = jax.random.PRNGKey(seed)
    trials = jax.jit(lambda k: run_trials(env, policy, k, trials=TRIALS, telemetry=True))
    return env, jax.device_get(trials(key)), \
        jax.jit(jax.vmap(env.reset))(jax.random.split(key, TRIALS))


def _check_against_run_trials(record: dict, reference: tuple) -> int:
    """Compare the bridge's episodes with run_trials' on the same pairs; returns how many trials
    parted at an explained discontinuity (see ``_parting_is_explained``)."""
    assert (record["cmd_timeouts"], record["stray_commands"]) == (0, 0)
    env, ref, firsts = reference
    episodes, parted = record["episodes"], 0
    assert len(episodes) == TRIALS
    for i, ep in enumerate(episodes):
        np.testing.assert_allclose(ep["start"][:2], ref["start"][i], atol=1e-6)
        np.testing.assert_allclose(ep["goal"], ref["goal"][i], atol=1e-6)
        n = min(int(ref["length"][i]), len(ep["poses"]))
        poses, actions = np.asarray(ep["poses"])[:n], np.asarray(ep["actions"])[:n]
        off = (np.abs(poses - ref["steps"]["pose"][:n, i]).max(axis=1) > 1e-4) | \
              (np.abs(actions - ref["steps"]["action"][:n, i]).max(axis=1) > 1e-4)
        if off.any():
            k = int(np.argmax(off))
            np.testing.assert_allclose(poses[k], ref["steps"]["pose"][k, i], atol=1e-4,
                                       err_msg=f"trial {i}: poses parted before the actions did")
            assert _parting_is_explained(env, jax.tree_util.tree_map(lambda x: x[i], firsts),
                                         poses[k]), f"trial {i} parted at step {k} unexplained"
            parted += 1
            continue
        assert (ep["outcome"], ep["length"]) == (int(ref["outcome"][i]), int(ref["length"][i]))
    loop = sum(ep["outcome"] == 1 for ep in episodes)
    sim = int((ref["outcome"] == 1).sum())
    low, high = wilson_interval(sim, TRIALS)
    assert low <= loop / TRIALS <= high
    assert 0 < sim < TRIALS, "all or no trials succeed: the comparison is too weak"
    return parted


def _parting_is_explained(env, first, pose: np.ndarray, eps: float = 1e-5) -> bool:
    """Whether the observation is discontinuous at ``pose``: moving it by ``eps`` (m, rad) makes a
    policy beam jump (a ray grazing an edge, hit or missed depending on the last bit) or the
    heading wrap at +-pi. Two compiled programs (the bridge's unbatched step and scan, run_trials'
    vmapped rollout) round the same maths differently in the last bit, so there, and only there,
    the ROS loop and run_trials may part; everywhere else they agree to 1e-4."""
    moves = eps * np.concatenate([np.zeros((1, 3)), np.eye(3), -np.eye(3)])
    poses = jax.numpy.asarray(pose[None] + moves, jax.numpy.float32)
    scan = jax.jit(jax.vmap(lambda p: env.telemetry(first.replace(
        pipeline_state=first.pipeline_state._replace(pose=p)))["ranges"]))(poses)
    jump = np.ptp(np.asarray(scan)[:, env.sparse], axis=0).max()
    goal = np.asarray(first.pipeline_state.goal)
    heading = math.atan2(goal[1] - pose[1], goal[0] - pose[0]) - pose[2]
    return jump > 1e-3 or abs(abs(math.remainder(heading, 2 * math.pi)) - math.pi) < 1e-4


def _check_real_time(ros_env: dict, tmp_path: Path) -> None:
    """The bridge at 8x real time (no lockstep): the newest Twist drives; episodes run and end."""
    record = tmp_path / "rate.json"
    done = subprocess.run([sys.executable, "-m", "envs.ros_bridge", "--scenario", "a", "--rate", "8",
                           "--trials", "2", "--seed", "1", "--record", str(record)],
                          cwd=REPO, env=ros_env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stdout + done.stderr
    episodes = json.loads(record.read_text())["episodes"]
    assert len(episodes) == 2
    for ep in episodes:
        assert ep["outcome"] in (1, 2, 3, 4)
        moved = np.linalg.norm(np.asarray(ep["poses"])[:, :2] - ep["start"][:2], axis=1).max()
        assert moved > 0.3


def _check_conventions(seen: dict) -> None:
    scan = seen["scan"]
    assert (scan["frame"], scan["count"], scan["angle_min"]) == ("base_scan", 360, 0.0)
    assert scan["angle_increment"] == pytest.approx(-2 * math.pi / 360)  # --chronological
    assert scan["angle_max"] == pytest.approx(-2 * math.pi) and scan["inf"] == 0
    assert (scan["range_min"], scan["range_max"]) == (pytest.approx(0.12), 3.5)
    assert (seen["odom"]["frame"], seen["odom"]["child"]) == ("odom", "base_footprint")
    assert seen["tf"][0][:2] == ["odom", "base_footprint"]
    assert seen["tf_static"] == [["base_footprint", "base_scan", pytest.approx(0.182)]]
    assert seen["clock"] >= 1.0 and seen["move_base_simple/goal"] == "odom"
    assert seen["arena_markers"]["frames"] == ["odom"]
    assert seen["arena_markers"]["count"] == 4 + 8 + 1  # walls, (b)'s 8 statics, the goal
