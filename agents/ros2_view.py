"""A process of the run as a ROS 2 node on rmw_zenoh's wire (``[ros2]``): what it shows ROS 2 of its own messages.

The world shows every vehicle's pose (``/NAME/pose``, ``geometry_msgs/msg/PoseStamped`` in ``ros2.frame``) and
their frames (``/tf``, child frame NAME); the reference its pose; each vehicle its command (``/NAME/cmd_vel``,
``geometry_msgs/msg/Twist``). Stamps are the wall clock at sending, as ROS 2 nodes stamp what they measure.
"""

from __future__ import annotations

from collections.abc import Sequence

from bus.ros2.messages import POSE_STAMPED, TF_MESSAGE, TWIST
from bus.ros2.node import Node, Publisher
from bus.ros2.wire import Qos
from fleet.config import FleetConfig

TF_QOS = Qos(depth=100)  # tf2's dynamic broadcaster's


class PoseView:
    """Planar poses of named bodies on ``/NAME/pose``, and with `with_tf` all of them as one ``/tf`` message."""

    def __init__(self, node: Node, frame: str, names: Sequence[str], with_tf: bool) -> None:
        self.node, self.frame, self.names = node, frame, tuple(names)
        self._poses = [node.publisher(f"/{name}/pose", POSE_STAMPED) for name in self.names]
        self._tf: Publisher | None = node.publisher("/tf", TF_MESSAGE, TF_QOS) if with_tf else None

    def publish(self, poses: Sequence[Sequence[float]], skip: Sequence[bool] | None = None) -> None:
        """`poses`: ``(x, y, theta)`` of each name, in order (m, m, rad); not those whose `skip` is true."""
        messages, now = self.node.messages, self.node.wall_ns()
        shown = [(name, out, (float(p[0]), float(p[1]), float(p[2])))
                 for k, (name, out, p) in enumerate(zip(self.names, self._poses, poses)) if skip is None or not skip[k]]
        for _name, publisher, pose in shown:
            publisher.publish(messages.pose_stamped(now, self.frame, pose))
        if self._tf is not None and shown:
            self._tf.publish(messages.tf_message(now, self.frame, [(name, pose) for name, _out, pose in shown]))


class CommandView:
    """A vehicle's commands on ``/NAME/cmd_vel``."""

    def __init__(self, node: Node, name: str) -> None:
        self.node = node
        self._out = node.publisher(f"/{name}/cmd_vel", TWIST)

    def publish(self, v: float, omega: float) -> None:
        self._out.publish(self.node.messages.twist(v, omega))


def world_view(config: FleetConfig, node: Node | None) -> PoseView | None:
    """Every vehicle's pose and ``/tf``, from the world's node (None without ``[ros2]``)."""
    return None if node is None or config.ros2 is None else PoseView(node, config.ros2.frame, config.graph.vehicles, with_tf=True)


def reference_view(config: FleetConfig, node: Node | None) -> PoseView | None:
    """The reference's pose, from its node."""
    return None if node is None or config.ros2 is None else PoseView(node, config.ros2.frame, (config.reference.name,), with_tf=False)


def command_view(config: FleetConfig, node: Node | None, name: str) -> CommandView | None:
    """A vehicle's commands, from its node; None for a ROS 2 robot too, whose ``cmd_vel`` the world drives (after its
    failsafes), and two publishers there would fight."""
    if node is None or name in config.ros2_robots:
        return None
    return CommandView(node, name)
