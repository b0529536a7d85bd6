"""The names of a run's processes, and what a vehicle may be called.

The config checks names with these, and the bus builds its keys from them:
both layers depend on this module, neither on the other.
"""

from __future__ import annotations

WORLD = "world"
RECORDER = "recorder"
FOXGLOVE = "foxglove"  # the live view's process (its credentials, its log)
LAUNCHER = "launcher"  # `fleet up` itself (its credentials: what the live table hears)
ROUTER = "router"  # the Zenoh router `fleet up` starts (its log, its restarts)
# names of processes other than vehicles: a vehicle so named would share their credentials, log and restarts
RESERVED_NAMES = (WORLD, RECORDER, FOXGLOVE, LAUNCHER, ROUTER)
NAME_PATTERN = r"^[A-Za-z0-9_][A-Za-z0-9_.-]*$"
# a link of the fault tables, "leader->follower", either side a name or "*"
LINK_PATTERN = r"^([A-Za-z0-9_][A-Za-z0-9_.-]*|\*)->([A-Za-z0-9_][A-Za-z0-9_.-]*|\*)$"
# ROS 2's names ([ros2]): a node name or one word of a topic; a fully qualified topic; a tf2 frame (no leading '/')
ROS_NAME_PATTERN = r"^[A-Za-z_][A-Za-z0-9_]*$"
ROS_TOPIC_PATTERN = r"^(/[A-Za-z_][A-Za-z0-9_]*)+$"
ROS_FRAME_PATTERN = r"^[A-Za-z_][A-Za-z0-9_]*(/[A-Za-z_][A-Za-z0-9_]*)*$"
BRIDGE_SUFFIX = ".mavlink"  # a MAVLink vehicle's bridge process is named after it: v1.mavlink


def bridge_name(vehicle: str) -> str:
    """The name of the bridge process between fleet and the autopilot of `vehicle` (its keys, its log)."""
    return vehicle + BRIDGE_SUFFIX
