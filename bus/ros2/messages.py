"""The ROS 2 messages fleet speaks, built and read through rosbags' type store (CDR, ROS 2 Kilted's definitions).

Conventions (REP 103): x forward, z up, yaw counter-clockwise about z; a planar pose has z = 0 and the
rotation ``(0, 0, sin(theta / 2), cos(theta / 2))``.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
TWIST = "geometry_msgs/msg/Twist"
ODOMETRY = "nav_msgs/msg/Odometry"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"
NANOSECONDS = 1_000_000_000


class Messages:
    """fleet's ROS 2 messages: builders, CDR both ways and the RIHS01 type hashes.

    One per process (building a type store takes a few milliseconds); its methods are pure.
    """

    def __init__(self) -> None:
        from rosbags.typesys import Stores, get_typestore  # here: a process without [ros2] never loads it

        self.store = get_typestore(Stores.ROS2_KILTED)
        self._types = self.store.types
        self._hashes: dict[str, str] = {}

    def type_hash(self, ros_type: str) -> str:
        """``RIHS01_<64 hex>`` of `ros_type` (KeyError for a type the store does not hold)."""
        if ros_type not in self._hashes:
            if ros_type not in self._types:
                raise KeyError(f"no ROS 2 message type {ros_type}")
            self._hashes[ros_type] = self.store.hash_rihs01(ros_type)
        return self._hashes[ros_type]

    def serialize(self, message: Any, ros_type: str) -> bytes:
        """CDR little-endian with its 4-byte header, as rmw_zenoh puts it."""
        return bytes(self.store.serialize_cdr(message, ros_type))

    def deserialize(self, payload: bytes, ros_type: str) -> Any:
        """A message from CDR; ValueError for bytes that are not one."""
        try:
            return self.store.deserialize_cdr(payload, ros_type)
        except Exception as error:  # rosbags raises a bare assertion or struct error on truncated data
            raise ValueError(f"not a CDR {ros_type}: {error}") from None

    def header(self, stamp_ns: int, frame: str) -> Any:
        sec, nanosec = divmod(max(0, int(stamp_ns)), NANOSECONDS)
        return self._types["std_msgs/msg/Header"](stamp=self._types["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec),
                                                  frame_id=frame)

    def _rotation(self, theta: float) -> Any:
        return self._types["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sin(theta / 2.0), w=math.cos(theta / 2.0))

    def _vector(self, x: float, y: float, z: float) -> Any:
        return self._types["geometry_msgs/msg/Vector3"](x=float(x), y=float(y), z=float(z))

    def pose_stamped(self, stamp_ns: int, frame: str, pose: tuple[float, float, float]) -> Any:
        """A planar pose ``(x, y, theta)`` (m, m, rad) in `frame` at `stamp_ns`."""
        x, y, theta = (float(value) for value in pose)
        point = self._types["geometry_msgs/msg/Point"](x=x, y=y, z=0.0)
        body = self._types["geometry_msgs/msg/Pose"](position=point, orientation=self._rotation(theta))
        return self._types[POSE_STAMPED](header=self.header(stamp_ns, frame), pose=body)

    def twist(self, v: float, omega: float) -> Any:
        """A unicycle's velocities: linear.x = v (m/s), angular.z = omega (rad/s)."""
        return self._types[TWIST](linear=self._vector(v, 0.0, 0.0), angular=self._vector(0.0, 0.0, omega))

    def tf_message(self, stamp_ns: int, frame: str, children: list[tuple[str, tuple[float, float, float]]]) -> Any:
        """The transforms from `frame` to each ``(child frame, planar pose)``."""
        header = self.header(stamp_ns, frame)
        transforms = [
            self._types["geometry_msgs/msg/TransformStamped"](
                header=header, child_frame_id=child,
                transform=self._types["geometry_msgs/msg/Transform"](translation=self._vector(x, y, 0.0), rotation=self._rotation(theta)))
            for child, (x, y, theta) in children
        ]
        return self._types[TF_MESSAGE](transforms=transforms)

    def odometry(self, stamp_ns: int, frame: str, child: str, pose: tuple[float, float, float], v: float, omega: float) -> Any:
        """A planar robot's odometry: its pose in `frame` and its body-frame twist (REP 105: odom -> base_link)."""
        stamped = self.pose_stamped(stamp_ns, frame, pose)
        with_covariance = self._types["geometry_msgs/msg/PoseWithCovariance"](pose=stamped.pose, covariance=_zeros(36))
        twist = self._types["geometry_msgs/msg/TwistWithCovariance"](twist=self.twist(v, omega), covariance=_zeros(36))
        return self._types[ODOMETRY](header=stamped.header, child_frame_id=child, pose=with_covariance, twist=twist)


def planar_pose(pose: Any) -> tuple[float, float, float]:
    """``(x, y, yaw)`` of a ``geometry_msgs/msg/Pose`` (yaw from its quaternion, about z)."""
    q = pose.orientation
    yaw = math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))
    return float(pose.position.x), float(pose.position.y), yaw


def stamp_ns(header: Any) -> int:
    """A header's stamp in ns."""
    return int(header.stamp.sec) * NANOSECONDS + int(header.stamp.nanosec)


def _zeros(n: int) -> Any:
    return np.zeros(n, dtype=np.float64)
