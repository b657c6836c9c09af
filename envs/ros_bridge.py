"""``python -m envs.ros_bridge --scenario b``: the simulator as a TurtleBot3 Burger stand-in on ROS
Noetic, so that any navigation node written for the TurtleBot3 can be tried against our arenas.

Published, in the TurtleBot3 / LDS-01 conventions:

- ``scan`` (sensor_msgs/LaserScan, frame ``base_scan``): the full-resolution scan (``n_beams``,
  360), ``angle_min = 0`` straight ahead, ``angle_increment = +2 pi / n`` (counter-clockwise;
  ``--chronological``: ``-2 pi / n``, as the driver's ``chronological_order`` mode), ``angle_max``
  written as 2 pi (as ``hls_lfcd_lds_driver`` writes it), ``range_min``/``range_max`` 0.12/3.5 m;
  a beam with nothing within ``range_max`` reads ``inf`` (Gazebo's TurtleBot3, the default) or
  ``0`` (``--no-return zero``: the real driver).
- ``odom`` (nav_msgs/Odometry, ``odom`` -> ``base_footprint``): the pose, and as twist the
  (v, w) driven over the last period; ``tf`` the same transform; ``tf_static``
  ``base_footprint`` -> ``base_scan`` (0.182 m up, at the robot's centre, where our LiDAR is
  modelled; a real Burger's sits 0.032 m behind it). The ``odom`` frame is the arena's (origin
  at its centre), so goals are arena coordinates.
- ``clock`` (rosgraph_msgs/Clock), ``/use_sim_time`` set true at start (start nodes after the
  bridge); sim time runs on across episodes, from 1 s (a zero time means "unset" in ROS).
- ``move_base_simple/goal`` (geometry_msgs/PoseStamped, frame ``odom``): each episode's goal, as
  the episode starts.
- with ``--markers``, ``arena_markers`` (visualization_msgs/MarkerArray, frame ``odom``): walls,
  static shapes, movers and the goal, each step.

Consumed: ``cmd_vel`` (geometry_msgs/Twist): ``linear.x``, ``angular.z`` become the action
``(2 v / v_max - 1, w / w_max)`` (a non-finite Twist is read as zero).

Two clocks:

- ``--rate R`` (default 1, real time): a step every ``dt / R`` wall seconds with the newest Twist,
  or zero when none came within ``--cmd-timeout`` s of sim time; works with any node.
- ``--lockstep``: deterministic. The bridge publishes a step's messages (clock, tf, odom, scan,
  in that order), waits for the one Twist that answers them (``--cmd-timeout`` wall seconds at
  most; then zero, counted as a timeout) and steps with it; a goal is published the same way at
  each episode start and answered by one Twist. ``lt_sac.ros.controller`` answers every scan and
  every goal with exactly one Twist and acts on a scan only once the odometry of the same step is
  in, so the run is the simulator's own loop ``step(state, act(obs))``, step for step, with ROS's
  messages in between (latency off; this bridge and a vmapped rollout are two compiled programs,
  which may round a ray that grazes an edge differently in the last bit, and part there). It starts (waiting ``--connect-timeout`` s at most) once a
  node publishing on ``cmd_vel`` is subscribed to the scan, the odometry and the goal, and every
  subscriber of those is connected (other listeners, RViz say, may come and go).

``--trials N --seed S`` runs N episodes from the first states of
``jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(S), N))`` (the start/goal pairs and
mover phases that ``lt_sac.rollout.run_trials`` uses with that key), each until it ends, and
exits; without it episodes follow one another (the env's auto-reset) until the bridge is stopped.
``--record FILE.json`` writes each finished episode (rewritten after every episode): start,
goal, the pose at each scan, the action applied after it, outcome (``envs.OUTCOMES``), return,
length, and the number of Twist timeouts and of Twists that came unasked (lockstep).

Finding rospy: ROS Noetic's Python packages come from Debian (``ROS_INSTALL``) into the system
Python's ``/usr/lib/python3/dist-packages``; this module runs in the project's virtual
environment (it needs JAX), which does not see them. When ``import rospy`` fails, that folder is
appended to the END of ``sys.path``, so the environment's own packages (its NumPy above all)
still come first and only what the environment lacks (rospy, the message modules) comes from
Debian. Debian's python3 must be the environment's minor version (3.11 on Debian 12).
"""
from __future__ import annotations

import argparse
import collections
import json
import math
import os
import sys
import threading
import time
from typing import Any, Optional, Sequence

import jax
import numpy as np

import envs
from envs.config import OUTCOMES
from envs.robot import HALF_TRACK

DEBIAN_DIST_PACKAGES = "/usr/lib/python3/dist-packages"
ROS_INSTALL = ("apt-get install -y --no-install-recommends python3-rospy python3-rosmaster "
               "python3-sensor-msgs python3-geometry-msgs python3-nav-msgs python3-tf2-msgs "
               "python3-visualization-msgs python3-numpy")
try:
    import rospy  # noqa: F401  (first try: a Python that sees ROS already)
except ImportError:
    sys.path.append(DEBIAN_DIST_PACKAGES)
try:
    import rosgraph
    import rospy
    from geometry_msgs.msg import PoseStamped, TransformStamped, Twist
    from nav_msgs.msg import Odometry
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import LaserScan
    from tf2_msgs.msg import TFMessage
    from visualization_msgs.msg import Marker, MarkerArray

    ROS_MISSING = None
except ImportError as e:  # main() says what to install
    ROS_MISSING = f"{e}; ROS Noetic's Python packages are needed (Debian: {ROS_INSTALL})"

CLOCK_START = 1.0
"""Sim time (s) of the first step."""
SCAN_HEIGHT = 0.182
"""Height (m) of base_scan above base_footprint (the Burger's URDF: 0.010 + 0.172)."""
NO_RETURN = {"inf": math.inf, "zero": 0.0}


# ----------------------------------------------------------------------------------- conventions
def laserscan_ranges(ranges: np.ndarray, range_max: float, chronological: bool = False,
                     no_return: str = "inf") -> tuple[np.ndarray, float]:
    """The simulator's full-circle scan ``ranges`` (n,) (beam ``i`` at ``2 pi (i - n // 2) / n``)
    as a TurtleBot3 LaserScan's ``ranges`` (beam ``j`` at ``j * increment`` from ``angle_min = 0``)
    and that increment (rad); beams at ``range_max`` (nothing hit) read ``NO_RETURN[no_return]``."""
    n = len(ranges)
    sign = -1 if chronological else 1
    out = np.asarray(ranges, np.float64)[(sign * np.arange(n) + n // 2) % n]
    return np.where(out >= range_max, NO_RETURN[no_return], out), sign * 2 * math.pi / n


def twist_action(v: float, w: float, v_max: float, w_max: float,
                 wheel_limited: bool = False) -> np.ndarray:
    """The action that commands (v m/s, w rad/s) (``envs.robot``'s mapping inverted; wheel-limited:
    a v beyond ``v_max - 0.08 |w|`` gets that limit, in [-1, 1]); non-finite (v, w) read as a
    stop."""
    if not (math.isfinite(v) and math.isfinite(w)):
        v, w = 0.0, 0.0
    top = max(v_max - HALF_TRACK * abs(w), 0.0) if wheel_limited else v_max
    a0 = min(2.0 * v / top - 1.0, 1.0) if top > 0 else -1.0
    return np.array([a0, w / w_max], np.float32)


def _stamp(t: float):
    return rospy.Time.from_sec(t)


def _quaternion(msg, yaw: float) -> None:
    msg.z, msg.w = math.sin(yaw / 2), math.cos(yaw / 2)


def scan_msg(ranges: np.ndarray, increment: float, t: float, cfg) -> "LaserScan":
    msg = LaserScan()
    msg.header.stamp, msg.header.frame_id = _stamp(t), "base_scan"
    msg.angle_min, msg.angle_increment = 0.0, increment
    msg.angle_max = math.copysign(2 * math.pi, increment)  # as hls_lfcd_lds_driver writes it
    msg.time_increment, msg.scan_time = cfg.dt / len(ranges), cfg.dt
    msg.range_min, msg.range_max = cfg.range_min, cfg.range_max
    msg.ranges = ranges.tolist()
    return msg


def odom_msg(pose: np.ndarray, vel: np.ndarray, t: float) -> "Odometry":
    msg = Odometry()
    msg.header.stamp, msg.header.frame_id, msg.child_frame_id = _stamp(t), "odom", "base_footprint"
    msg.pose.pose.position.x, msg.pose.pose.position.y = float(pose[0]), float(pose[1])
    _quaternion(msg.pose.pose.orientation, float(pose[2]))
    msg.twist.twist.linear.x, msg.twist.twist.angular.z = float(vel[0]), float(vel[1])
    return msg


def transform_msg(parent: str, child: str, x: float, y: float, z: float, yaw: float,
                  t: float) -> "TransformStamped":
    msg = TransformStamped()
    msg.header.stamp, msg.header.frame_id, msg.child_frame_id = _stamp(t), parent, child
    msg.transform.translation.x, msg.transform.translation.y, msg.transform.translation.z = x, y, z
    _quaternion(msg.transform.rotation, yaw)
    return msg


def goal_msg(goal: np.ndarray, t: float) -> "PoseStamped":
    msg = PoseStamped()
    msg.header.stamp, msg.header.frame_id = _stamp(t), "odom"
    msg.pose.position.x, msg.pose.position.y = float(goal[0]), float(goal[1])
    msg.pose.orientation.w = 1.0
    return msg


def _marker(mid: int, kind: int, x: float, y: float, sx: float, sy: float, yaw: float,
            rgb: tuple, t: float, height: float = 0.3) -> "Marker":
    m = Marker()
    m.header.stamp, m.header.frame_id = _stamp(t), "odom"
    m.ns, m.id, m.type, m.action = "arena", mid, kind, Marker.ADD
    m.pose.position.x, m.pose.position.y, m.pose.position.z = x, y, height / 2
    _quaternion(m.pose.orientation, yaw)
    m.scale.x, m.scale.y, m.scale.z = sx, sy, height
    m.color.r, m.color.g, m.color.b, m.color.a = (*rgb, 1.0)
    return m


def arena_markers(tel: dict, half: float, t: float) -> "MarkerArray":
    """Walls (grey cubes), static circles and boxes (grey), movers (red) and the goal (green
    disc) of one telemetry record (``NavEnv.telemetry``), one Marker each."""
    grey, red, green = (0.5, 0.5, 0.5), (0.9, 0.2, 0.2), (0.1, 0.8, 0.2)
    wall = 0.05
    markers = [_marker(i, Marker.CUBE, x, y, sx, sy, 0.0, grey, t) for i, (x, y, sx, sy) in enumerate(
        [(0, half + wall / 2, 2 * (half + wall), wall), (0, -half - wall / 2, 2 * (half + wall), wall),
         (half + wall / 2, 0, wall, 2 * half), (-half - wall / 2, 0, wall, 2 * half)])]
    for (x, y, r), on in zip(tel["circles"], tel["circle_active"]):
        if on:
            markers.append(_marker(len(markers), Marker.CYLINDER, x, y, 2 * r, 2 * r, 0.0, grey, t))
    for (x, y, hx, hy, c, s), on in zip(tel["boxes"], tel["box_active"]):
        if on:
            markers.append(_marker(len(markers), Marker.CUBE, x, y, 2 * hx, 2 * hy,
                                   math.atan2(s, c), grey, t))
    for (x, y, r), on in zip(tel["movers"], tel["mover_active"]):
        if on:
            markers.append(_marker(len(markers), Marker.CYLINDER, x, y, 2 * r, 2 * r, 0.0, red, t))
    gx, gy = tel["goal"]
    markers.append(_marker(len(markers), Marker.CYLINDER, gx, gy, 0.4, 0.4, 0.0, green, t, 0.02))
    out = MarkerArray()
    out.markers = [_float_fields(m) for m in markers]
    return out


def _float_fields(m):
    """Marker fields as Python floats (NumPy scalars do not serialise)."""
    for part in (m.pose.position, m.scale):
        part.x, part.y, part.z = float(part.x), float(part.y), float(part.z)
    return m


# ----------------------------------------------------------------------------------- the loop
class Inbox:
    """Twists received on cmd_vel for the stepping thread: the newest with the sim time it came
    at, and (``queued``, lockstep) all of them in order."""

    def __init__(self, queued: bool):
        self._items: collections.deque = collections.deque()
        self._ready = threading.Condition()
        self.queued = queued
        self.latest: Optional[tuple] = None  # (v, w, sim time received)
        self.clock = CLOCK_START

    def put(self, msg) -> None:
        with self._ready:
            if self.queued:
                self._items.append((msg.linear.x, msg.angular.z))
            self.latest = (msg.linear.x, msg.angular.z, self.clock)
            self._ready.notify()

    def clear(self) -> int:
        """Drop what came unasked; returns how many."""
        with self._ready:
            n = len(self._items)
            self._items.clear()
            return n

    def take(self, timeout: float) -> Optional[tuple]:
        """The next Twist (v, w), waiting ``timeout`` wall seconds at most (None then)."""
        with self._ready:
            if not self._ready.wait_for(lambda: self._items, timeout):
                return None
            return self._items.popleft()


class Bridge:
    """The ROS side: publishers, the cmd_vel inbox, and one step's messages."""

    def __init__(self, env: Any, args: argparse.Namespace):
        self.env, self.args, self.cfg = env, args, env.config
        self.half = float(np.asarray(env.scenes.half).reshape(-1)[0])
        q = dict(queue_size=10)
        self.clock_pub = rospy.Publisher("clock", Clock, **q)
        self.scan_pub = rospy.Publisher("scan", LaserScan, **q)
        self.odom_pub = rospy.Publisher("odom", Odometry, **q)
        self.tf_pub = rospy.Publisher("tf", TFMessage, **q)
        self.goal_pub = rospy.Publisher("move_base_simple/goal", PoseStamped, **q)
        self.marker_pub = rospy.Publisher("arena_markers", MarkerArray, **q) if args.markers else None
        static = rospy.Publisher("tf_static", TFMessage, queue_size=1, latch=True)
        static.publish(TFMessage([transform_msg("base_footprint", "base_scan", 0.0, 0.0, SCAN_HEIGHT,
                                                0.0, CLOCK_START)]))
        self.inbox = Inbox(queued=args.lockstep)
        self.cmd_sub = rospy.Subscriber("cmd_vel", Twist, self.inbox.put, queue_size=100)
        self.timeouts = 0
        self.stray = 0

    def connected(self) -> bool:
        """A node publishes on cmd_vel, every node publishing there is registered (with the
        master) as subscribed to the scan, the odometry and the goal, and every node subscribed
        to those three is connected: only then is a goal or a scan sure to reach the controller."""
        published, subscribed, _ = rosgraph.Master(rospy.get_name()).getSystemState()
        listeners = {topic: set(nodes) for topic, nodes in subscribed}
        drivers = dict(published).get(self.cmd_sub.resolved_name, [])
        pubs = (self.scan_pub, self.odom_pub, self.goal_pub)
        return (self.cmd_sub.get_num_connections() > 0 and bool(drivers)
                and all(set(drivers) <= listeners.get(p.resolved_name, set()) for p in pubs)
                and all(p.get_num_connections() >= len(listeners[p.resolved_name]) for p in pubs))

    def _answer(self) -> tuple:
        """The Twist that answers what was just published (lockstep)."""
        got = self.inbox.take(self.args.cmd_timeout)
        if got is None:
            self.timeouts += 1
            rospy.logwarn(f"no Twist within {self.args.cmd_timeout} s: stepping with zero")
            return 0.0, 0.0
        return got

    def publish_goal(self, goal: np.ndarray, t: float) -> None:
        self.stray += self.inbox.clear()
        self.goal_pub.publish(goal_msg(goal, t))
        if self.args.lockstep:
            self._answer()

    def publish_step(self, tel: dict, t: float) -> None:
        pose, cfg = tel["pose"], self.cfg
        self.inbox.clock = t
        self.clock_pub.publish(Clock(_stamp(t)))
        self.tf_pub.publish(TFMessage([transform_msg("odom", "base_footprint", float(pose[0]),
                                                     float(pose[1]), 0.0, float(pose[2]), t)]))
        self.odom_pub.publish(odom_msg(pose, tel["vel"], t))
        ranges, increment = laserscan_ranges(tel["ranges"], cfg.range_max, self.args.chronological,
                                             self.args.no_return)
        if self.marker_pub is not None:
            self.marker_pub.publish(arena_markers(tel, self.half, t))
        self.stray += self.inbox.clear()
        self.scan_pub.publish(scan_msg(ranges, increment, t, cfg))

    def command(self, t: float, wall_deadline: float) -> tuple:
        """The (v, w) to step with after publishing the step at sim time ``t``."""
        if self.args.lockstep:
            return self._answer()
        time.sleep(max(wall_deadline - time.monotonic(), 0.0))
        latest = self.inbox.latest
        if latest is None or t - latest[2] > self.args.cmd_timeout:
            return 0.0, 0.0
        return latest[0], latest[1]


def first_states(env: Any, trials: Optional[int], seed: int):
    """The first state of each trial (``run_trials``' resets), or one reset for endless runs."""
    if trials is None:
        return [jax.jit(env.reset)(jax.random.PRNGKey(seed))]
    batch = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(seed), trials))
    return [jax.tree_util.tree_map(lambda x: x[i], batch) for i in range(trials)]


def _telemetry(telemetry, state) -> dict:
    tel = jax.device_get(telemetry(state))
    tel["vel"] = np.asarray(state.pipeline_state.vel)
    return {k: np.asarray(v) for k, v in tel.items()}


def run(env: Any, bridge: Bridge, args: argparse.Namespace) -> list[dict]:
    """Run the episodes; returns the records of the finished ones."""
    step, telemetry = jax.jit(env.step), jax.jit(env.telemetry)
    cfg, records, k = env.config, [], 0
    starts = first_states(env, args.trials, args.seed)
    state = starts[0]
    jax.block_until_ready((step(state, np.zeros(2, np.float32)), telemetry(state)))  # compile now
    while not rospy.is_shutdown():
        t = CLOCK_START + k * cfg.dt
        sim = state.pipeline_state
        record = {"start": np.asarray(sim.pose).tolist(), "goal": np.asarray(sim.goal).tolist(),
                  "poses": [], "actions": []}
        bridge.publish_goal(np.asarray(sim.goal), t)
        wall, ended = time.monotonic(), False
        while not ended and not rospy.is_shutdown():
            t = CLOCK_START + k * cfg.dt
            tel = _telemetry(telemetry, state)
            bridge.publish_step(tel, t)
            wall += cfg.dt / args.rate if not args.lockstep else 0.0
            action = twist_action(*bridge.command(t, wall), cfg.v_max, cfg.w_max,
                                  cfg.wheel_limited_actions)
            nxt = step(state, action)
            record["poses"].append(tel["pose"].tolist())
            record["actions"].append(action.tolist())
            k += 1
            state, ended = nxt, float(nxt.done) > 0
        if not ended:  # shut down mid-episode
            break
        outcome = int(nxt.info["outcome"])
        record.update(outcome=outcome, outcome_name=OUTCOMES[outcome],
                      episode_return=float(nxt.info["episode_return"]),
                      length=int(nxt.info["episode_length"]))
        records.append(record)
        rospy.loginfo(f"episode {len(records)}: {OUTCOMES[outcome]} after {record['length']} steps")
        if args.record:
            write_record(args.record, args, records, bridge)
        if args.trials is not None:
            if len(records) == args.trials:
                break
            state = starts[len(records)]
    return records


def write_record(path: str, args: argparse.Namespace, records: list, bridge: Bridge) -> None:
    doc = {"scenario": args.scenario, "env": args.env, "seed": args.seed,
           "lockstep": bool(args.lockstep), "cmd_timeouts": bridge.timeouts,
           "stray_commands": bridge.stray, "episodes": records}
    tmp = f"{path}.tmp"
    with open(tmp, "w") as f:
        json.dump(doc, f)
    os.replace(tmp, path)


def _env_option(text: str) -> tuple[str, Any]:
    if "=" not in text:
        raise argparse.ArgumentTypeError(f"--env {text!r} must look like OPTION=VALUE")
    name, value = text.split("=", 1)
    try:
        parsed = json.loads(value)
    except json.JSONDecodeError:
        parsed = value
    return name.strip(), tuple(parsed) if isinstance(parsed, list) else parsed


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m envs.ros_bridge", description=__doc__.split("\n")[0])
    p.add_argument("--scenario", default="b", help="a-f or random (default b)")
    p.add_argument("--env", action="append", default=[], type=_env_option, metavar="OPTION=VALUE",
                   help="env option (envs.EnvConfig field, JSON value)")
    clock = p.add_mutually_exclusive_group()
    clock.add_argument("--rate", type=float, default=1.0, help="real-time factor (default 1)")
    clock.add_argument("--lockstep", action="store_true", help="step when the answering Twist comes")
    p.add_argument("--cmd-timeout", type=float, default=None,
                   help="lockstep: wall s to wait for a Twist (default 2); else: sim s a Twist "
                        "stays valid (default 0.5)")
    p.add_argument("--connect-timeout", type=float, default=60.0,
                   help="lockstep: wall s to wait for the controller to connect (default 60)")
    p.add_argument("--trials", type=int, help="run this many episodes (run_trials' resets), then exit")
    p.add_argument("--seed", type=int, default=0, help="PRNG key of the resets (default 0)")
    p.add_argument("--record", metavar="FILE.json", help="write the finished episodes here")
    p.add_argument("--chronological", action="store_true", help="negative angle_increment")
    p.add_argument("--no-return", choices=sorted(NO_RETURN), default="inf",
                   help="what a beam that hits nothing reads (default inf, as Gazebo)")
    p.add_argument("--markers", action="store_true", help="publish the arena as a MarkerArray")
    return p


def main(argv: Optional[Sequence[str]] = None) -> int:
    p = build_parser()
    args = p.parse_args(argv)
    if ROS_MISSING is not None:
        p.error(ROS_MISSING)
    if args.trials is not None and args.trials < 1:
        p.error(f"--trials {args.trials} must be >= 1")
    if not args.rate > 0:
        p.error(f"--rate {args.rate} must be > 0")
    if args.cmd_timeout is None:
        args.cmd_timeout = 2.0 if args.lockstep else 0.5
    if not args.cmd_timeout > 0:
        p.error(f"--cmd-timeout {args.cmd_timeout} must be > 0")
    args.env = dict(args.env)
    try:
        env = envs.make(args.scenario, **args.env)
    except (ValueError, TypeError) as e:
        p.error(str(e))
    if abs(env.config.fov - 2 * math.pi) > 1e-9:
        p.error(f"fov = {env.config.fov}: the bridge models the LDS-01, a full circle (fov 2 pi)")
    try:
        rospy.set_param("/use_sim_time", True)
    except OSError as e:  # socket errors: no master
        p.error(f"no ROS master at {os.environ.get('ROS_MASTER_URI', 'http://localhost:11311')} "
                f"({e}): start rosmaster first")
    rospy.init_node("lt_sac_bridge")
    bridge = Bridge(env, args)
    print(f"envs.ros_bridge: ready (scenario {args.scenario}, "
          f"{'lockstep' if args.lockstep else f'rate {args.rate}'}, /use_sim_time set)", flush=True)
    if args.lockstep:
        deadline = time.monotonic() + args.connect_timeout
        while not bridge.connected():
            if time.monotonic() > deadline or rospy.is_shutdown():
                print(f"envs.ros_bridge: no controller within {args.connect_timeout} s (lockstep "
                      f"needs a node that subscribes to scan, odom and the goal and publishes "
                      f"cmd_vel)", file=sys.stderr)
                return 1
            time.sleep(0.05)
    run(env, bridge, args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
