"""``[ros2]`` end to end: a real ``fleet up`` seen by a Zenoh router standing in for rmw_zenohd, read as ROS 2 reads it."""

from __future__ import annotations

import json
import re
import threading
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest
import zenoh
from conftest import config_dict
from e2e import fleet_argv, free_port, launched, run_marker
from test_ros2_wire import KEY, OFFICIAL_HASHES, TOKEN, official_gid

from bus.ros2.messages import POSE_STAMPED, TF_MESSAGE, TWIST, Messages, planar_pose
from bus.ros2.node import read_attachment
from fleet.analysis import load_run
from fleet.deploy.generate import dump_toml

pytestmark = pytest.mark.slow


class RmwZenohd:
    """A Zenoh router on loopback, as ``ros2 run rmw_zenoh_cpp rmw_zenohd`` is, recording what ROS 2 would see."""

    def __init__(self, endpoint: str, domain: int) -> None:
        config = zenoh.Config()
        config.insert_json5("mode", '"router"')
        config.insert_json5("listen/endpoints", json.dumps([endpoint]))
        config.insert_json5("scouting/multicast/enabled", "false")
        self.session = zenoh.open(config)
        self.samples: dict[str, list[tuple[bytes, bytes | None]]] = defaultdict(list)
        self.tokens: list[str] = []
        self.gone: list[str] = []
        self._lock = threading.Lock()
        self._subscriber = self.session.declare_subscriber(f"{domain}/**", self._on_sample)
        self._graph = self.session.liveliness().declare_subscriber(f"@ros2_lv/{domain}/**", self._on_token)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        with self._lock:
            attachment = sample.attachment.to_bytes() if sample.attachment is not None else None
            self.samples[str(sample.key_expr)].append((sample.payload.to_bytes(), attachment))

    def _on_token(self, sample: zenoh.Sample) -> None:
        with self._lock:
            (self.tokens if sample.kind == zenoh.SampleKind.PUT else self.gone).append(str(sample.key_expr))

    def close(self) -> None:
        self._subscriber.undeclare()
        self._graph.undeclare()
        self.session.close()


def test_every_process_of_a_run_is_a_ros2_node_and_its_samples_are_what_rmw_zenoh_writes(tmp_path: Path) -> None:
    router = f"tcp/127.0.0.1:{free_port()}"
    data = config_dict("triangle")
    data["ros2"] = {"domain_id": 3, "frame": "map"}
    data["bus"] = {"connect": [router]}  # as a ROS 2 user joins rmw_zenohd: bus.connect = ["tcp/localhost:7447"]
    config_path = tmp_path / "ros2.toml"
    config_path.write_text(dump_toml(data))
    out = tmp_path / "run.mcap"
    ros = RmwZenohd(router, 3)
    try:
        argv = fleet_argv("up", str(config_path), "--duration", "8", "--speed", "2", "--out", str(out), "-q",
                          "--hub", f"tcp/127.0.0.1:{free_port()}")
        with launched(argv, run_marker(out)) as process:
            output, _ = process.communicate(timeout=180)
        assert process.returncode == 0, output.decode(errors="replace")
    finally:
        ros.close()
    messages = Messages()
    hashes = {POSE_STAMPED: messages.type_hash(POSE_STAMPED), TWIST: messages.type_hash(TWIST), TF_MESSAGE: messages.type_hash(TF_MESSAGE)}
    assert hashes[POSE_STAMPED] == OFFICIAL_HASHES[POSE_STAMPED] and hashes[TWIST] == OFFICIAL_HASHES[TWIST]
    expected = {f"/{name}/pose": POSE_STAMPED for name in ("v1", "v2", "v3", "r")}
    expected |= {f"/{name}/cmd_vel": TWIST for name in ("v1", "v2", "v3")} | {"/tf": TF_MESSAGE}
    keys = {f"3/{topic.strip('/')}/{ros_type.replace('/msg/', '::msg::dds_::')}_/{hashes[ros_type]}": (topic, ros_type)
            for topic, ros_type in expected.items()}
    assert set(ros.samples) == set(keys)  # nothing else on the domain: fleet's own topics are its own
    for key in keys:
        assert KEY.match(key), key

    # the graph: a node per process, each publisher's token under its node's session
    parsed = [TOKEN.match(token) for token in ros.tokens]
    assert all(parsed), [t for t, m in zip(ros.tokens, parsed) if m is None]
    nodes = {m["node"]: m["zid"] for m in parsed if m is not None and m["kind"] == "NN"}
    assert set(nodes) == {"world", "recorder", "r", "v1", "v2", "v3"}
    assert len(set(nodes.values())) == 6  # six processes, six sessions
    publishers = {m["topic"].replace("%", "/"): (m["node"], m["zid"], m.string) for m in parsed if m is not None and m["kind"] == "MP"}
    assert set(publishers) == set(expected)
    assert all(nodes[node] == zid for node, zid, _token in publishers.values())
    assert publishers["/v1/pose"][0] == "world" and publishers["/v2/cmd_vel"][0] == "v2" and publishers["/r/pose"][0] == "r"
    assert sorted(ros.gone) == sorted(ros.tokens)  # every token withdrawn as its process ended

    run = load_run(out)
    for key, (topic, ros_type) in keys.items():
        samples = ros.samples[key]
        assert len(samples) > 50, (topic, len(samples))
        attachments = [read_attachment(a) for _payload, a in samples if a is not None]
        assert len(attachments) == len(samples)  # rmw_zenoh drops a sample without one
        sequence = [a[0] for a in attachments]
        assert sequence == sorted(set(sequence)) and sequence[0] >= 1, topic  # rising, from 1
        assert sequence[-1] - sequence[0] + 1 == len(sequence), topic  # and none lost on loopback
        assert {a[2] for a in attachments} == {official_gid(publishers[topic][2])}, topic
        stamps = [a[1] for a in attachments]
        assert stamps == sorted(stamps)
        decoded = [messages.deserialize(payload, ros_type) for payload, _a in samples]
        name = topic.split("/")[1]
        if ros_type == POSE_STAMPED:
            assert {m.header.frame_id for m in decoded} == {"map"}
            logged = run.series[name].pose[:, :2]
            poses = np.array([planar_pose(m.pose)[:2] for m in decoded])
            nearest = np.min(np.linalg.norm(poses[:, None, :] - logged[None, :, :], axis=2), axis=1)
            assert np.mean(nearest < 1e-9) > 0.8, (topic, np.mean(nearest < 1e-9))  # the poses fleet logged, exactly
        elif ros_type == TWIST:
            logged = run.series[name].command
            sent = np.array([(m.linear.x, m.angular.z) for m in decoded])
            nearest = np.min(np.linalg.norm(sent[:, None, :] - logged[None, :, :], axis=2), axis=1)
            moving = np.any(sent != 0.0, axis=1)
            assert moving.sum() > 50 and np.mean(nearest[moving] < 1e-9) > 0.8, topic
        else:
            assert all(sorted(t.child_frame_id for t in m.transforms) == ["v1", "v2", "v3"] for m in decoded)
    official = pytest.importorskip("rclpy.serialization", reason="ROS 2's rclpy (the ros-rclpy wheels of the test extra)")
    geometry = pytest.importorskip("geometry_msgs.msg", reason="ROS 2's geometry_msgs")
    for key, (_topic, ros_type) in keys.items():
        if ros_type == TF_MESSAGE:  # tf2_msgs has no wheel on the index: rosbags' decoding above stands for it
            continue
        payload = ros.samples[key][-1][0]
        message = official.deserialize_message(payload, getattr(geometry, ros_type.rsplit("/", 1)[1]))
        ours = messages.deserialize(payload, ros_type)
        if ros_type == POSE_STAMPED:
            assert (message.pose.position.x, message.pose.position.y, message.pose.orientation.z) == (
                ours.pose.position.x, ours.pose.position.y, ours.pose.orientation.z)
            assert message.header.stamp.sec == ours.header.stamp.sec > 1_600_000_000  # wall-clock stamps
        else:
            assert (message.linear.x, message.angular.z) == (ours.linear.x, ours.angular.z)
    assert re.match(r"^[0-9a-f]+$", nodes["world"])
