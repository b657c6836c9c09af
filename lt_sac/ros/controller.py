"""``python3 -m lt_sac.ros.controller _policy:=policy.npz``: an exported policy driving a TurtleBot3
through ROS Noetic (rospy and NumPy only: the robot's system Python, no JAX).

Subscribes ``scan`` (sensor_msgs/LaserScan, any beam count, ``angle_min`` or direction: the scan
is resampled by angle, ``lt_sac.controller``), ``odom`` (nav_msgs/Odometry: pose and the twist
the robot drives) and ``move_base_simple/goal`` (geometry_msgs/PoseStamped in the odometry frame,
what RViz's "2D Nav Goal" sends); publishes ``cmd_vel`` (geometry_msgs/Twist). Private
parameters (default):

- ``~policy`` (required): the file of ``python -m lt_sac.export``.
- ``~goal`` ([x, y] m in the odometry frame; none): a goal from the start.
- ``~scan_topic`` (scan), ``~odom_topic`` (odom), ``~goal_topic`` (move_base_simple/goal),
  ``~cmd_topic`` (cmd_vel).
- ``~odom_frame`` (odom): the frame goals and odometry must be in.
- ``~max_age`` (0.5 s): a scan or odometry older than this (ROS time, so sim time under
  ``/use_sim_time``) is stale.
- ``~odom_tolerance`` (0.05 s): a scan is answered once odometry stamped no earlier than the
  scan's stamp minus this has arrived (at once with a TurtleBot3's 30 Hz odometry).
- ``~v_limit`` (0.22 m/s), ``~w_limit`` (2.84 rad/s): the clamp, the Burger's limits.

Exactly one Twist answers every scan (the policy's command, or zero when it may not drive) and
every goal message (zero: the robot stops at once and the scan history restarts with the next
scan). A zero Twist and a log line (once per cause, until it changes) come when no goal is set,
the goal is reached, the scan or odometry is stale, and on bad input: a scan with no valid
return, non-finite odometry, odometry or a goal in another frame, a policy file that is missing,
corrupt or of another format version (the node keeps running and answers every scan with zero).
A timer stops the robot when scans or odometry stop coming (after a moving command), and the
node stops it on shutdown. When ROS time moves backwards (a simulator or a bag restarted), what
is stamped later is forgotten and the history restarts. Nothing a message holds crashes the node.
"""
from __future__ import annotations

import math
import sys
import threading
from typing import Callable, NamedTuple, Optional

from lt_sac.controller import BURGER_V_MAX, BURGER_W_MAX, Controller, PolicyFileError, \
    load_policy, yaw_of

ROS_INSTALL = ("apt-get install -y --no-install-recommends python3-rospy python3-rosmaster "
               "python3-sensor-msgs python3-geometry-msgs python3-nav-msgs python3-numpy")
try:
    import rospy
    from geometry_msgs.msg import PoseStamped, Twist
    from nav_msgs.msg import Odometry
    from sensor_msgs.msg import LaserScan

    ROS_MISSING = None
except ImportError as e:  # run without ROS: main() says what to install
    ROS_MISSING = f"{e}; ROS Noetic's rospy is needed (Debian/Ubuntu: {ROS_INSTALL})"


class Params(NamedTuple):
    """The node's parameters (see the module docstring)."""

    policy: str
    goal: Optional[list] = None
    scan_topic: str = "scan"
    odom_topic: str = "odom"
    goal_topic: str = "move_base_simple/goal"
    cmd_topic: str = "cmd_vel"
    odom_frame: str = "odom"
    max_age: float = 0.5
    odom_tolerance: float = 0.05
    v_limit: float = BURGER_V_MAX
    w_limit: float = BURGER_W_MAX


class Odom(NamedTuple):
    stamp: float  # s
    frame: str
    pose: tuple  # x m, y m, yaw rad
    vel: tuple  # v m/s, w rad/s


def _frame(name: str) -> str:
    return name.lstrip("/")


def _cause(reason: str) -> str:
    """The kind of a zero command's reason (its text before any parenthesised detail)."""
    return reason.split(" (")[0]


class ControllerNode:
    """The node's logic, with ROS at arm's length: ``publish(v, w)`` sends a Twist,
    ``log(level, text)`` logs (level 'info', 'warn' or 'error'), ``now()`` is ROS time (s).
    The ``on_*`` methods take ROS messages (any thread)."""

    def __init__(self, params: Params, publish: Callable[[float, float], None],
                 log: Callable[[str, str], None], now: Callable[[], float]):
        self.params, self._publish, self._log, self._now = params, publish, log, now
        self._lock = threading.Lock()
        self._odom: Optional[Odom] = None
        self._pending = None  # the scan waiting for its odometry
        self._last_scan: Optional[float] = None  # stamp (s) of the newest scan
        self._moving = False
        self._cause: Optional[str] = "starting"  # the first drive is logged
        self.goal: Optional[tuple] = None
        self.controller: Optional[Controller] = None
        self.policy_error: Optional[str] = None
        try:
            self.controller = Controller(load_policy(params.policy), params.v_limit, params.w_limit)
            obs = self.controller.policy.meta["observation"]
            log("info", f"policy {params.policy}: {obs['mode']} over "
                        f"{len(self.controller.policy.beam_angles)} beams, history {obs['history']}")
        except PolicyFileError as e:
            self.policy_error = str(e)
            log("error", f"{e}; every scan is answered with a zero Twist")
        if params.goal is not None:
            self._set_goal(params.goal, "~goal")

    # -------------------------------------------------------------------------------- output
    def _command(self, v: float, w: float, reason: Optional[str]) -> None:
        self._publish(v, w)
        self._moving = v != 0.0 or w != 0.0
        if reason is None:
            if self._cause is not None:
                self._log("info", f"driving to the goal ({self.goal[0]:.2f}, {self.goal[1]:.2f})")
            self._cause = None
        elif _cause(reason) != self._cause:
            self._cause = _cause(reason)
            self._log("warn", f"zero Twist: {reason}")

    def _stop(self, reason: str) -> None:
        if self.controller is not None:
            self.controller.reset()
        self._command(0.0, 0.0, reason)

    # -------------------------------------------------------------------------------- goals
    def _set_goal(self, xy, source: str) -> bool:
        try:
            goal = (float(xy[0]), float(xy[1]))
            ok = len(xy) == 2 and all(math.isfinite(g) for g in goal)
        except (TypeError, ValueError, IndexError):
            ok = False
        if not ok:
            self.goal = None
            self._log("error", f"goal from {source} refused: {xy!r} is not two finite numbers (x, y)")
            return False
        self.goal = goal
        self._log("info", f"goal ({goal[0]:.2f}, {goal[1]:.2f}) from {source}")
        return True

    def on_goal(self, msg) -> None:
        """A PoseStamped goal: accepted in the odometry frame, refused (and the goal cleared)
        otherwise; either way the robot stops at once (one zero Twist)."""
        with self._lock:
            frame = _frame(msg.header.frame_id)
            if frame != _frame(self.params.odom_frame):
                self.goal = None
                self._stop(f"goal refused (frame {frame!r}, expected {self.params.odom_frame!r}); "
                           f"no goal now")
                return
            p = msg.pose.position
            if not self._set_goal((p.x, p.y), self.params.goal_topic):
                return self._stop("goal refused (not finite); no goal now")
            if self.controller is not None:
                self.controller.reset()
            self._publish(0.0, 0.0)  # stop at once; the new goal's history starts at the next scan
            self._moving, self._cause = False, "new goal"

    # -------------------------------------------------------------------------------- sensing
    def on_odom(self, msg) -> None:
        with self._lock:
            p, q, t = msg.pose.pose.position, msg.pose.pose.orientation, msg.twist.twist
            odom = Odom(msg.header.stamp.to_sec(), _frame(msg.header.frame_id),
                        (p.x, p.y, yaw_of(q.x, q.y, q.z, q.w)), (t.linear.x, t.angular.z))
            if self._odom is not None and odom.stamp < self._odom.stamp:
                self._rewind(odom.stamp, "odometry")
            self._odom = odom
            if self._pending is not None and self._odom_fits(self._pending):
                scan, self._pending = self._pending, None
                self._answer(scan)

    def _rewind(self, t: float, topic: str) -> None:
        """ROS time moved back to ``t`` (a simulator or a bag restarted): forget the odometry
        and the waiting scan stamped after it (another timeline) and restart the history."""
        tol = self.params.odom_tolerance
        if self._odom is not None and self._odom.stamp > t + tol:
            self._odom = None
        if self._pending is not None and self._pending.header.stamp.to_sec() > t + tol:
            self._pending = None
            self._stop("scan dropped (ROS time moved backwards)")
        if self.controller is not None:
            self.controller.reset()
        self._log("info", f"ROS time moved back to {t:.2f} s ({topic}): newer messages forgotten")

    def _odom_fits(self, scan) -> bool:
        return self._odom.stamp >= scan.header.stamp.to_sec() - self.params.odom_tolerance

    def on_scan(self, msg) -> None:
        """Answer the scan now if odometry as new as it is in, else when that odometry comes
        (a scan still waiting when the next one comes is answered with zero)."""
        with self._lock:
            stamp = msg.header.stamp.to_sec()
            if self._last_scan is not None and stamp < self._last_scan:
                self._rewind(stamp, "scan")
            self._last_scan = stamp
            if self._pending is not None:
                self._stop("scan dropped (no odometry as new as it came before the next scan)")
            if self.policy_error is not None:
                self._stop(f"policy file unusable ({self.policy_error})")
            elif self._odom is not None and self._odom_fits(msg):
                self._answer(msg)
            else:
                self._pending = msg

    def _answer(self, scan) -> None:
        now, p = self._now(), self.params
        scan_age, odom_age = now - scan.header.stamp.to_sec(), now - self._odom.stamp
        if scan_age > p.max_age:
            return self._stop(f"scan is stale ({scan_age:.2f} s old > {p.max_age} s)")
        if odom_age > p.max_age:
            return self._stop(f"odometry is stale ({odom_age:.2f} s old > {p.max_age} s)")
        if self._odom.frame != _frame(p.odom_frame):
            return self._stop(f"odometry in frame {self._odom.frame!r} (expected {p.odom_frame!r})")
        try:
            cmd = self.controller.step(scan.ranges, scan.angle_min, scan.angle_increment,
                                       self._odom.pose, self._odom.vel, self.goal)
        except Exception as e:  # the node's promise: no message crashes it, the robot stops
            return self._stop(f"controller failed ({type(e).__name__}: {e})")
        self._command(cmd.v, cmd.w, cmd.reason)

    # -------------------------------------------------------------------------------- safety
    def check_stale(self) -> None:
        """Stop a moving robot whose scans or odometry stopped coming (a timer calls this)."""
        with self._lock:
            if not self._moving:
                return
            now, limit = self._now(), self.params.max_age
            if self._last_scan is not None and now - self._last_scan > limit:
                self._stop(f"scans stopped (the last is {now - self._last_scan:.2f} s old > "
                           f"{limit} s)")
            elif self._odom is not None and now - self._odom.stamp > limit:
                self._stop(f"odometry stopped ({now - self._odom.stamp:.2f} s old > {limit} s)")

    def shutdown(self) -> None:
        with self._lock:
            self._stop("shutting down")


def read_params() -> Params:
    """The node's private parameters (``rospy.get_param``); defaults from ``Params``."""
    if not rospy.has_param("~policy"):
        raise ValueError("~policy is not set: run with _policy:=policy.npz (python -m lt_sac.export)")
    defaults = Params(policy="")._asdict()
    params = Params(**{k: rospy.get_param(f"~{k}", v) for k, v in defaults.items()})
    for name in ("max_age", "odom_tolerance", "v_limit", "w_limit"):
        value = getattr(params, name)
        number = isinstance(value, (int, float)) and not isinstance(value, bool)
        if not number or not (value >= 0 if name == "odom_tolerance" else value > 0):
            raise ValueError(f"~{name} = {value!r} must be a number > 0 (odom_tolerance: >= 0)")
    return params


def main() -> int:
    if ROS_MISSING is not None:
        print(f"lt_sac.ros.controller: {ROS_MISSING}", file=sys.stderr)
        return 2
    rospy.init_node("lt_sac_controller")
    try:
        params = read_params()
    except ValueError as e:
        rospy.logerr(str(e))
        return 2
    pub = rospy.Publisher(params.cmd_topic, Twist, queue_size=10)

    def publish(v: float, w: float) -> None:
        msg = Twist()
        msg.linear.x, msg.angular.z = v, w
        pub.publish(msg)

    logs = {"info": rospy.loginfo, "warn": rospy.logwarn, "error": rospy.logerr}
    node = ControllerNode(params, publish, lambda level, text: logs[level](text),
                          lambda: rospy.Time.now().to_sec())
    rospy.Subscriber(params.scan_topic, LaserScan, node.on_scan, queue_size=1)
    rospy.Subscriber(params.odom_topic, Odometry, node.on_odom, queue_size=1)
    rospy.Subscriber(params.goal_topic, PoseStamped, node.on_goal, queue_size=10)
    rospy.Timer(rospy.Duration(params.max_age / 2), lambda event: node.check_stale(), reset=True)
    rospy.on_shutdown(node.shutdown)
    rospy.spin()
    return 0


if __name__ == "__main__":
    sys.exit(main())
