"""ROS Noetic faces of a deployed policy (rospy; NumPy; no JAX): ``python3 -m lt_sac.ros.controller``."""
