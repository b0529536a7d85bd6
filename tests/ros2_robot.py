"""A unicycle robot on rmw_zenoh's wire, as a ROS 2 robot's base driver is: ``cmd_vel`` in, ``odom`` out.

Written for the tests apart from fleet's ``bus.ros2``: its own keys, liveliness tokens and attachments, from the
grammar of rmw_zenoh, and CDR from ROS 2's own type support (rclpy) where it is installed, rosbags elsewhere.
Like ``diff_drive_controller`` it stops when ``cmd_vel`` has been quiet for ``--cmd-timeout`` s, and like
rmw_zenoh's subscriptions it drops a sample that has no attachment.

Run: ``python ros2_robot.py NAME --connect tcp/127.0.0.1:7447 [--domain 0] [--stop-odometry-after S]``; it ends
on SIGTERM or SIGINT and prints one JSON line of what it heard and sent.
"""

from __future__ import annotations

import argparse
import json
import math
import signal
import struct
import sys
import threading
import time

import xxhash
import zenoh

TWIST_HASH = "RIHS01_9c45bf16fe0983d80e3cfe750d6835843d265a9a6c46bd2e609fcddde6fb8d2a"
ODOMETRY_HASH = "RIHS01_3cc97dc7fb7502f8714462c526d369e35b603cfc34d946e3f2eda2766dfec6e0"
DEFAULT_QOS = ":2:,10:,:,:,,"  # reliable, volatile, keep last 10


class Codec:
    """Twist in, Odometry out: rclpy's type support, or rosbags' where rclpy is not installed."""

    def __init__(self) -> None:
        try:
            from geometry_msgs.msg import Twist
            from nav_msgs.msg import Odometry
            from rclpy.serialization import deserialize_message, serialize_message
        except ImportError:
            from rosbags.typesys import Stores, get_typestore

            store = get_typestore(Stores.ROS2_KILTED)
            self.name = "rosbags"
            self._twist = lambda data: store.deserialize_cdr(data, "geometry_msgs/msg/Twist")
            self._store = store
            return
        self.name = "rclpy"
        self._twist = lambda data: deserialize_message(data, Twist)
        self._odometry_type, self._serialize = Odometry, serialize_message

    def twist(self, data: bytes) -> tuple[float, float]:
        message = self._twist(data)
        return float(message.linear.x), float(message.angular.z)

    def odometry(self, stamp_ns: int, pose: tuple[float, float, float], v: float, omega: float) -> bytes:
        x, y, theta = pose
        sec, nanosec = divmod(stamp_ns, 1_000_000_000)
        if self.name == "rclpy":
            message = self._odometry_type()
            message.header.stamp.sec, message.header.stamp.nanosec, message.header.frame_id = sec, nanosec, "odom"
            message.child_frame_id = "base_link"
            message.pose.pose.position.x, message.pose.pose.position.y = x, y
            message.pose.pose.orientation.z, message.pose.pose.orientation.w = math.sin(theta / 2), math.cos(theta / 2)
            message.twist.twist.linear.x, message.twist.twist.angular.z = v, omega
            return bytes(self._serialize(message))
        import numpy as np

        t = self._store.types
        header = t["std_msgs/msg/Header"](stamp=t["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec), frame_id="odom")
        pose_msg = t["geometry_msgs/msg/Pose"](position=t["geometry_msgs/msg/Point"](x=x, y=y, z=0.0),
                                               orientation=t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sin(theta / 2),
                                                                                             w=math.cos(theta / 2)))
        vec = t["geometry_msgs/msg/Vector3"]
        twist = t["geometry_msgs/msg/Twist"](linear=vec(x=v, y=0.0, z=0.0), angular=vec(x=0.0, y=0.0, z=omega))
        message = t["nav_msgs/msg/Odometry"](
            header=header, child_frame_id="base_link",
            pose=t["geometry_msgs/msg/PoseWithCovariance"](pose=pose_msg, covariance=np.zeros(36)),
            twist=t["geometry_msgs/msg/TwistWithCovariance"](twist=twist, covariance=np.zeros(36)))
        return bytes(self._store.serialize_cdr(message, "nav_msgs/msg/Odometry"))


def token(domain: int, zid: str, entity: int, kind: str, node: str, topic: str = "", ros_type: str = "", type_hash: str = "") -> str:
    base = f"@ros2_lv/{domain}/{zid}/0/{entity}/{kind}/%/%/{node}"
    return base if kind == "NN" else f"{base}/{topic.replace('/', '%')}/{ros_type}/{type_hash}/{DEFAULT_QOS}"


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("name")
    parser.add_argument("--connect", required=True)
    parser.add_argument("--domain", type=int, default=0)
    parser.add_argument("--rate", type=float, default=50.0, help="odometry rate, Hz")
    parser.add_argument("--cmd-timeout", type=float, default=0.5)
    parser.add_argument("--stop-odometry-after", type=float, default=math.inf, help="s after the first command")
    args = parser.parse_args()
    codec = Codec()
    config = zenoh.Config()
    config.insert_json5("mode", '"peer"')
    config.insert_json5("connect/endpoints", json.dumps([args.connect]))
    config.insert_json5("listen/endpoints", json.dumps(["tcp/127.0.0.1:0"]))
    config.insert_json5("scouting/multicast/enabled", "false")
    session = zenoh.open(config)
    zid = str(session.info.zid())
    name, domain = args.name, args.domain
    odom_type, twist_type = "nav_msgs::msg::dds_::Odometry_", "geometry_msgs::msg::dds_::Twist_"
    publisher_token = token(domain, zid, 2, "MP", name, f"/{name}/odom", odom_type, ODOMETRY_HASH)
    gid = xxhash.xxh3_128(publisher_token.encode()).intdigest().to_bytes(16, "little")
    tokens = [session.liveliness().declare_token(t) for t in (
        token(domain, zid, 0, "NN", name), token(domain, zid, 1, "MS", name, f"/{name}/cmd_vel", twist_type, TWIST_HASH),
        publisher_token)]
    lock = threading.Lock()
    state = {"command": (0.0, 0.0), "commanded_at": -math.inf, "first_command": None, "received": 0, "without_attachment": 0,
             "undecodable": 0, "sent": 0, "last_command": None}

    def on_cmd(sample: zenoh.Sample) -> None:
        if sample.attachment is None or len(sample.attachment.to_bytes()) != 33:
            with lock:
                state["without_attachment"] += 1  # as rmw_zenoh: no attachment, no sample
            return
        try:
            command = codec.twist(sample.payload.to_bytes())
        except Exception:
            with lock:
                state["undecodable"] += 1
            return
        with lock:
            state["command"], state["commanded_at"], state["last_command"] = command, time.monotonic(), list(command)
            state["received"] += 1
            if state["first_command"] is None:
                state["first_command"] = time.monotonic()

    subscriber = session.declare_subscriber(f"{domain}/{name}/cmd_vel/{twist_type}/*", on_cmd)
    publisher = session.declare_publisher(f"{domain}/{name}/odom/{odom_type}/{ODOMETRY_HASH}")
    stop = threading.Event()
    for signum in (signal.SIGTERM, signal.SIGINT):
        signal.signal(signum, lambda *_: stop.set())
    pose, sequence, dt = [0.0, 0.0, 0.0], 0, 0.005
    next_step, next_odometry = time.monotonic(), time.monotonic()
    while not stop.is_set():
        now = time.monotonic()
        with lock:
            fresh = now - state["commanded_at"] <= args.cmd_timeout
            v, omega = state["command"] if fresh else (0.0, 0.0)
            first = state["first_command"]
        pose[0] += v * math.cos(pose[2] + omega * dt / 2) * dt
        pose[1] += v * math.sin(pose[2] + omega * dt / 2) * dt
        pose[2] = math.atan2(math.sin(pose[2] + omega * dt), math.cos(pose[2] + omega * dt))
        if now >= next_odometry:
            next_odometry += 1.0 / args.rate
            if first is None or now - first < args.stop_odometry_after:
                sequence += 1
                stamp = time.time_ns()
                attachment = struct.pack("<qqB", sequence, stamp, 16) + gid
                publisher.put(codec.odometry(stamp, (pose[0], pose[1], pose[2]), v, omega), attachment=attachment)
                with lock:
                    state["sent"] += 1
        next_step += dt
        time.sleep(max(0.0, next_step - time.monotonic()))
    subscriber.undeclare()
    publisher.undeclare()
    for t in tokens:
        t.undeclare()
    session.close()
    with lock:
        print(json.dumps({"codec": codec.name, "cmd_received": state["received"], "cmd_without_attachment": state["without_attachment"],
                          "cmd_undecodable": state["undecodable"], "last_cmd": state["last_command"], "odom_sent": state["sent"],
                          "pose": pose}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
