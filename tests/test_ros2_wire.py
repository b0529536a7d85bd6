"""fleet on rmw_zenoh's wire: keys, attachments, liveliness tokens and CDR payloads, as ROS 2 reads them."""

from __future__ import annotations

import math
import re

import pytest
import xxhash
from conftest import config_dict

from bus.memory import MemoryBus
from bus.ros2 import wire
from bus.ros2.messages import ODOMETRY, POSE_STAMPED, TF_MESSAGE, TWIST, Messages, planar_pose, stamp_ns
from bus.ros2.node import Node, attachment, read_attachment
from fleet.config import parse_config
from fleet.config.loading import ConfigError

# the grammar of the issue (rmw_zenoh after its PR #648), written independently of bus.ros2.wire
HASH = r"RIHS01_[0-9a-f]{64}"
KEY = re.compile(rf"^(?P<domain>\d+)/(?P<topic>[A-Za-z_][A-Za-z0-9_]*(/[A-Za-z_][A-Za-z0-9_]*)*)/"
                 rf"(?P<type>[a-z0-9_]+::msg::dds_::[A-Za-z0-9]+_)/(?P<hash>{HASH})$")
TOKEN = re.compile(rf"^@ros2_lv/(?P<domain>\d+)/(?P<zid>[0-9a-f]+)/(?P<nid>\d+)/(?P<eid>\d+)/(?P<kind>NN|MP|MS|SS|SC)/"
                   rf"(?P<enclave>[^/]+)/(?P<namespace>[^/]+)/(?P<node>[^/]+)"
                   rf"(/(?P<topic>%[^/]+)/(?P<type>[^/]+)/(?P<hash>{HASH})/(?P<qos>[^/]*))?$")
# ROS 2 Kilted's official type hashes (share/*/msg/*.json of its message packages)
OFFICIAL_HASHES = {
    TWIST: "RIHS01_9c45bf16fe0983d80e3cfe750d6835843d265a9a6c46bd2e609fcddde6fb8d2a",
    POSE_STAMPED: "RIHS01_10f3786d7d40fd2b54367835614bff85d4ad3b5dab62bf8bca0cc232d73b4cd8",
}


def official_gid(token: str) -> bytes:
    digest = xxhash.xxh3_128(token.encode())
    low, high = digest.intdigest() & (2**64 - 1), digest.intdigest() >> 64
    return low.to_bytes(8, "little") + high.to_bytes(8, "little")


def test_keys_name_the_domain_the_topic_the_dds_type_and_the_official_hash() -> None:
    messages = Messages()
    for ros_type, official in OFFICIAL_HASHES.items():
        assert messages.type_hash(ros_type) == official
    key = wire.topic_key(7, "/v1/cmd_vel", TWIST, messages.type_hash(TWIST))
    assert key == f"7/v1/cmd_vel/geometry_msgs::msg::dds_::Twist_/{OFFICIAL_HASHES[TWIST]}"
    assert KEY.match(key)
    assert wire.any_hash_key(0, "/tf", TF_MESSAGE) == "0/tf/tf2_msgs::msg::dds_::TFMessage_/*"
    for bad in ("v1/pose", "/v1//pose", "/v1/pose/", "/1v/pose", "/v-1/pose", ""):
        with pytest.raises(ValueError, match="no fully qualified ROS 2 topic name"):
            wire.topic_key(0, bad, TWIST, OFFICIAL_HASHES[TWIST])
    with pytest.raises(ValueError, match="no ROS 2 message type"):
        wire.dds_type("geometry_msgs/Twist")


def test_tokens_follow_the_grammar_with_rmw_zenohs_qos_text_and_gids_are_their_xxh3_128() -> None:
    name = wire.NodeName(3, "a1b2c3", 0, "world")
    node_token = wire.entity_token(name, 0, wire.NODE)
    assert node_token == "@ros2_lv/3/a1b2c3/0/0/NN/%/%/world"
    publisher = wire.entity_token(name, 4, wire.PUBLISHER, "/v1/pose", POSE_STAMPED, OFFICIAL_HASHES[POSE_STAMPED], wire.Qos())
    match = TOKEN.match(publisher)
    assert match is not None and match["kind"] == "MP" and match["eid"] == "4" and match["topic"] == "%v1%pose"
    assert match["type"] == "geometry_msgs::msg::dds_::PoseStamped_"
    # reliable and keep-last are rmw_zenoh's defaults (left empty); volatile (2) and depth 10 are not; the rest infinite
    assert match["qos"] == ":2:,10:,:,:,,"
    assert wire.Qos(reliable=False, transient_local=True, depth=42).token_text == "2::,:,:,:,,"
    assert wire.gid(publisher) == official_gid(publisher) and len(wire.gid(publisher)) == 16
    assert wire.gid(publisher) != wire.gid(node_token)
    with pytest.raises(ValueError, match="needs its topic"):
        wire.entity_token(name, 1, wire.PUBLISHER)
    with pytest.raises(ValueError, match="domain id"):
        wire.NodeName(233, "a", 0, "world")
    with pytest.raises(ValueError, match="no ROS 2 node name"):
        wire.NodeName(0, "a", 0, "2nd")


def test_attachments_are_33_bytes_of_sequence_stamp_and_gid_in_zenohs_serialisation() -> None:
    gid = bytes(range(16))
    data = attachment(5, 1_700_000_000_123_456_789, gid)
    assert len(data) == 33
    assert data[:8] == (5).to_bytes(8, "little") and data[8:16] == (1_700_000_000_123_456_789).to_bytes(8, "little")
    assert data[16] == 0x10 and data[17:] == gid
    assert read_attachment(data) == (5, 1_700_000_000_123_456_789, gid)
    with pytest.raises(ValueError, match="not an rmw_zenoh attachment"):
        read_attachment(b"\x01\x02")


def test_a_node_declares_its_tokens_and_numbers_every_sample_from_one_with_its_publishers_gid() -> None:
    bus = MemoryBus()
    clock = iter(range(1000, 2000))
    node = Node(bus, 0, "v1", lambda: next(clock))
    out = node.publisher("/v1/cmd_vel", TWIST)
    for k in range(4):
        out.publish(node.messages.twist(0.5 * k, -0.1 * k))
    assert bus.tokens[0] == "@ros2_lv/0/0/0/0/NN/%/%/v1" and bus.tokens[1] == out.token
    assert [read_attachment(a)[0] for a in bus.attachments if a is not None] == [1, 2, 3, 4]
    stamps = [read_attachment(a)[1] for a in bus.attachments if a is not None]
    assert stamps == sorted(stamps) and stamps[0] >= 1000
    assert {read_attachment(a)[2] for a in bus.attachments if a is not None} == {official_gid(out.token)}
    heard = []
    listener = Node(bus.sibling(), 0, "robot", lambda: 0)
    listener.subscribe("/v1/cmd_vel", TWIST, heard.append)
    out.publish(node.messages.twist(1.25, 0.5))
    bus.publish(out.key, b"\x00\x01\x00\x00garbage")  # counted and dropped
    assert [(m.linear.x, m.angular.z) for m in heard] == [(1.25, 0.5)]
    assert listener.undecodable == 1


def test_payloads_are_cdr_that_ros2s_own_type_support_and_rosbags_decode_to_the_same_values() -> None:
    serialization = pytest.importorskip("rclpy.serialization", reason="ROS 2's rclpy (the ros-rclpy wheels of the test extra)")
    geometry = pytest.importorskip("geometry_msgs.msg", reason="ROS 2's geometry_msgs (ros-geometry-msgs)")
    nav = pytest.importorskip("nav_msgs.msg", reason="ROS 2's nav_msgs (ros-nav-msgs)")
    messages = Messages()
    stamp = 12_345_678_901
    pose = messages.serialize(messages.pose_stamped(stamp, "map", (1.5, -2.25, 2.5)), POSE_STAMPED)
    assert pose[:4] == b"\x00\x01\x00\x00"
    official = serialization.deserialize_message(pose, geometry.PoseStamped)
    assert (official.header.stamp.sec, official.header.stamp.nanosec, official.header.frame_id) == (12, 345_678_901, "map")
    assert (official.pose.position.x, official.pose.position.y, official.pose.position.z) == (1.5, -2.25, 0.0)
    assert official.pose.orientation.z == pytest.approx(math.sin(1.25)) and official.pose.orientation.w == pytest.approx(math.cos(1.25))
    assert planar_pose(messages.deserialize(pose, POSE_STAMPED).pose) == pytest.approx((1.5, -2.25, 2.5))
    twist = messages.serialize(messages.twist(0.75, -0.3), TWIST)
    official_twist = serialization.deserialize_message(twist, geometry.Twist)
    assert (official_twist.linear.x, official_twist.angular.z) == (0.75, -0.3)
    assert serialization.serialize_message(official_twist) == twist  # byte for byte what rclpy writes
    odometry = messages.serialize(messages.odometry(stamp, "odom", "base_link", (3.0, 4.0, -1.0), 0.5, 0.25), ODOMETRY)
    official_odometry = serialization.deserialize_message(odometry, nav.Odometry)
    assert official_odometry.child_frame_id == "base_link" and official_odometry.twist.twist.angular.z == 0.25
    assert stamp_ns(messages.deserialize(odometry, ODOMETRY).header) == stamp
    # tf2_msgs has no wheel on the package index: /tf is checked against rosbags' Kilted definitions only
    tf = messages.deserialize(messages.serialize(messages.tf_message(stamp, "map", [("v1", (1.0, 2.0, 0.5))]), TF_MESSAGE), TF_MESSAGE)
    assert tf.transforms[0].child_frame_id == "v1" and tf.transforms[0].header.frame_id == "map"
    assert tf.transforms[0].transform.translation.x == 1.0


def test_the_ros2_table_wants_ros_names_and_a_domain_ros_allows() -> None:
    data = config_dict("triangle")
    data["ros2"] = {"domain_id": 5, "frame": "odom"}
    config = parse_config(data)
    assert config.ros2 is not None and (config.ros2.domain_id, config.ros2.frame) == (5, "odom")
    data["ros2"] = {"domain_id": 300}
    with pytest.raises(ConfigError, match=r"ros2.domain_id: Input should be less than or equal to 232"):
        parse_config(data)
    data["ros2"] = {"frame": "/map"}  # tf2 refuses a frame with a leading '/'
    with pytest.raises(ConfigError, match="ros2.frame"):
        parse_config(data)
    data["ros2"] = {}
    data["vehicles"][0]["name"] = "v-1"
    for edge in data["edges"]:
        edge["leader"] = "v-1" if edge["leader"] == "v1" else edge["leader"]
        edge["follower"] = "v-1" if edge["follower"] == "v1" else edge["follower"]
    with pytest.raises(ConfigError, match="ros2: v-1: not ROS 2 names"):
        parse_config(data)
