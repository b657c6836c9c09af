"""A passive ROS listener for test_ros, run by the robot's Python (``/usr/bin/python3
tests/ros_probe.py OUT.json TIMEOUT_S``): it subscribes to what envs.ros_bridge publishes, keeps a
summary of the first message on each topic (what a TurtleBot3 node would read of it), and writes
them as JSON once every topic has spoken or the wall-clock timeout has passed.
"""
import json
import math
import sys
import threading
import time

import rospy
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Odometry
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import LaserScan
from tf2_msgs.msg import TFMessage
from visualization_msgs.msg import MarkerArray


def scan(msg):
    return {"frame": msg.header.frame_id, "count": len(msg.ranges), "angle_min": msg.angle_min,
            "angle_max": msg.angle_max, "angle_increment": msg.angle_increment,
            "range_min": msg.range_min, "range_max": msg.range_max,
            "inf": sum(math.isinf(r) for r in msg.ranges), "zero": sum(r == 0.0 for r in msg.ranges),
            "stamp": msg.header.stamp.to_sec()}


def odom(msg):
    return {"frame": msg.header.frame_id, "child": msg.child_frame_id, "stamp": msg.header.stamp.to_sec()}


def transforms(msg):
    return [[t.header.frame_id, t.child_frame_id, t.transform.translation.z] for t in msg.transforms]


def markers(msg):
    return {"count": len(msg.markers), "frames": sorted({m.header.frame_id for m in msg.markers}),
            "types": sorted({m.type for m in msg.markers})}


TOPICS = {"scan": (LaserScan, scan), "odom": (Odometry, odom), "tf": (TFMessage, transforms),
          "tf_static": (TFMessage, transforms), "clock": (Clock, lambda m: m.clock.to_sec()),
          "arena_markers": (MarkerArray, markers),
          "move_base_simple/goal": (PoseStamped, lambda m: m.header.frame_id)}


def main(out: str, timeout: float) -> None:
    rospy.init_node("lt_sac_probe", anonymous=True)
    seen, lock = {}, threading.Lock()

    def keep(topic, summarise):
        def callback(msg):
            with lock:
                seen.setdefault(topic, summarise(msg))
        return callback

    for topic, (kind, summarise) in TOPICS.items():
        rospy.Subscriber(topic, kind, keep(topic, summarise))
    print("probe: listening", flush=True)
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and len(seen) < len(TOPICS) and not rospy.is_shutdown():
        time.sleep(0.05)
    with lock, open(out, "w") as f:
        json.dump(seen, f)


if __name__ == "__main__":
    main(sys.argv[1], float(sys.argv[2]))
