"""ROS 2 robots as a :class:`fleet.core.plant.Plant`: commands out on ``cmd_vel``, poses in from odometry.

Each step sends every robot its command as a ``geometry_msgs/msg/Twist`` (when it changed, and at least every
:data:`RESEND_PERIOD` s, as ROS 2 velocity controllers want: they stop a robot whose ``cmd_vel`` goes quiet)
and returns the poses and velocities the robots last reported, placed in fleet's frame by each robot's offset.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import partial

import numpy as np
from numpy.typing import NDArray

from bus.ros2.messages import ODOMETRY, POSE_STAMPED, TWIST, planar_pose
from bus.ros2.node import Node, Publisher
from fleet.core.kinematics import compose_poses
from fleet.core.plant import Array, CommandResender, Plant, PlantState

RESEND_PERIOD = 0.1  # s of wall time: a held command is sent again this often (diff_drive_controller's timeout is 0.5 s)
STOP_REPEATS = 3  # zero velocity sent this many times at the end: a sample can be lost


@dataclass(frozen=True)
class Robot:
    """One robot's topics and frame.

    Attributes
    ----------
    name : str
        The fleet vehicle it is.
    cmd_vel, pose_topic : str
        Where its commands go and its poses come from.
    source : {"odometry", "pose"}
        ``nav_msgs/msg/Odometry`` (pose and twist) or ``geometry_msgs/msg/PoseStamped`` (a pose only).
    offset : tuple of float
        Pose of the robot's frame in fleet's, ``(x, y, theta)``, m, m, rad.
    stale_after : float
        s of wall time after which its last pose is no longer current.
    """

    name: str
    cmd_vel: str
    pose_topic: str
    source: str
    offset: tuple[float, float, float]
    stale_after: float


class Ros2Robots(Plant):
    """Robots on rmw_zenoh's wire, through the world's ROS 2 `node`; `monotonic` is the world's clock (s)."""

    remote = True

    def __init__(self, node: Node, robots: Sequence[Robot], monotonic: Callable[[], float]) -> None:
        self.node, self.robots, self._monotonic = node, tuple(robots), monotonic
        n = len(self.robots)
        self._lock = threading.Lock()
        self._pose = np.full((n, 3), np.nan)  # in fleet's frame
        self._velocity = np.zeros((n, 2))
        self._heard_at = np.full(n, -np.inf)
        self._resend = CommandResender(n, RESEND_PERIOD)
        self.reports = np.zeros(n, dtype=np.int64)
        self._out: list[Publisher] = []
        for index, robot in enumerate(self.robots):
            self._out.append(node.publisher(robot.cmd_vel, TWIST))
            ros_type = ODOMETRY if robot.source == "odometry" else POSE_STAMPED
            node.subscribe(robot.pose_topic, ros_type, partial(self._on_pose, index))

    def _on_pose(self, index: int, message: object) -> None:
        robot = self.robots[index]
        if robot.source == "odometry":
            local, v, omega = planar_pose(message.pose.pose), message.twist.twist.linear.x, message.twist.twist.angular.z  # type: ignore[attr-defined]
        else:
            local, v, omega = planar_pose(message.pose), None, None  # type: ignore[attr-defined]
        pose = compose_poses(robot.offset, local)
        if not np.isfinite(pose).all():
            return
        with self._lock:
            self._pose[index] = pose
            if v is not None and omega is not None:
                self._velocity[index] = (float(v), float(omega))
            self._heard_at[index] = self._monotonic()
            self.reports[index] += 1

    def _send(self, command: Array, force: bool = False) -> None:
        for index, v, omega in self._resend.due(command, self._monotonic(), force):
            self._out[index].publish(self.node.messages.twist(v, omega))

    def step(self, state: PlantState, command: Array, dt: float) -> PlantState:
        self._send(command)
        return PlantState(self.measure(state), self.moving(state, command))

    def measure(self, state: PlantState) -> Array:
        with self._lock:
            known = np.isfinite(self._pose[:, 0])
            return np.where(known[:, None], self._pose, state.pose)

    def moving(self, state: PlantState, command: Array) -> Array:
        with self._lock:  # a pose-only source reports no velocity: the command stands for it
            return np.array([self._velocity[i] if robot.source == "odometry" else command[i] for i, robot in enumerate(self.robots)])

    def heard(self, n: int) -> NDArray[np.bool_]:
        now = self._monotonic()
        with self._lock:
            return np.array([now - self._heard_at[i] <= robot.stale_after for i, robot in enumerate(self.robots)], dtype=bool)

    def close(self) -> None:
        for _ in range(STOP_REPEATS):
            self._send(np.zeros((len(self.robots), 2)), force=True)

    def __repr__(self) -> str:
        return f"Ros2Robots({', '.join(robot.name for robot in self.robots)})"
