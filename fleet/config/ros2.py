"""``[ros2]`` and the ROS 2 robots' plant table: fleet on rmw_zenoh's wire (docs/ros2.md)."""

from __future__ import annotations

from typing import Annotated, Literal, Optional

from pydantic import Field

from fleet.config.fields import Finite, Integer, Positive, Strict
from fleet.core.names import ROS_FRAME_PATTERN, ROS_TOPIC_PATTERN


class Ros2Config(Strict):
    """``[ros2]``: every process of ``fleet up`` also a ROS 2 node on rmw_zenoh's wire (docs/ros2.md).

    Vehicles' poses go on ``/NAME/pose`` and the reference's on ``/REF/pose`` (``PoseStamped`` in `frame`),
    commands on ``/NAME/cmd_vel`` (``Twist``), and every vehicle's frame on ``/tf``, child frame NAME.
    """

    domain_id: Integer = Field(default=0, ge=0, le=232)  # ROS_DOMAIN_ID
    frame: str = Field(default="map", pattern=ROS_FRAME_PATTERN)  # REP 105's world-fixed frame


RosTopic = Annotated[str, Field(pattern=ROS_TOPIC_PATTERN)]  # a fully qualified ROS 2 topic name


class UnicyclePlantConfig(Strict):
    """The world's own simulated unicycle (the default)."""

    kind: Literal["unicycle"] = "unicycle"


class Ros2PlantConfig(Strict):
    """A ROS 2 robot on rmw_zenoh's wire (docs/ros2.md): fleet's world sends it the vehicle's commands as
    ``geometry_msgs/msg/Twist`` and takes its pose from ``nav_msgs/msg/Odometry`` (or a
    ``geometry_msgs/msg/PoseStamped``, such as motion capture's).

    Its poses are placed in fleet's frame by `offset`, the pose of the robot's odometry frame there (m, m, rad).
    Odometry older than `stale_after` (s of wall time) stops the vehicle, and fleet then publishes no pose of it.
    """

    kind: Literal["ros2"]
    cmd_vel: Optional[RosTopic] = None  # default /NAME/cmd_vel
    odom: Optional[RosTopic] = None  # default /NAME/odom (source "odometry") or /NAME/pose (source "pose")
    source: Literal["odometry", "pose"] = "odometry"
    offset: tuple[Finite, Finite, Finite] = (0.0, 0.0, 0.0)
    stale_after: Positive = 0.5

    def topics(self, vehicle: str) -> tuple[str, str]:
        """``(cmd_vel topic, pose topic)`` of the robot that is `vehicle`."""
        default = f"/{vehicle}/odom" if self.source == "odometry" else f"/{vehicle}/pose"
        return self.cmd_vel or f"/{vehicle}/cmd_vel", self.odom or default

