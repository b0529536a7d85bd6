"""fleet export --rosbag2: a run as a rosbag2 (MCAP, CDR), read back by rosbags and by mcap-ros2-support, with the CSV's values."""

from __future__ import annotations

import csv
import math
import tomllib
from pathlib import Path

import pytest
import yaml
from typer.testing import CliRunner

from fleet.cli import app
from fleet.deploy.generate import dump_toml

ROOT = Path(__file__).resolve().parents[1]
runner = CliRunner()
POSE_STAMPED_HASH = "RIHS01_10f3786d7d40fd2b54367835614bff85d4ad3b5dab62bf8bca0cc232d73b4cd8"  # rmw_zenoh's, ROS 2 Jazzy/Kilted


@pytest.fixture(scope="module")
def exported(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    folder = tmp_path_factory.mktemp("rosbag2")
    data = tomllib.loads((ROOT / "configs" / "triangle.toml").read_text())
    data["run"]["duration"] = 6.0
    config = folder / "triangle.toml"
    config.write_text(dump_toml(data))
    log = folder / "run.mcap"
    assert runner.invoke(app, ["sim", str(config), "--out", str(log), "-q"]).exit_code == 0
    bag, table = folder / "bag", folder / "run.csv"
    result = runner.invoke(app, ["export", str(log), "--rosbag2", str(bag), "--csv", str(table)])
    assert result.exit_code == 0, result.output
    assert "wrote" in result.output and "messages on 14 topics" in result.output
    return bag, table


def csv_rows(table: Path, name: str) -> list[dict[str, float]]:
    with open(table) as stream:
        return [{k: float(v) for k, v in row.items() if k != "vehicle"} for row in csv.DictReader(stream) if row["vehicle"] == name]


def test_rosbags_reads_every_topic_with_the_csvs_values(exported: tuple[Path, Path]) -> None:
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    bag, table = exported
    store = get_typestore(Stores.ROS2_KILTED)
    with Reader(bag) as reader:
        kinds = {c.topic: c.msgtype for c in reader.connections}
        assert kinds == {
            "/tf": "tf2_msgs/msg/TFMessage", "/r/pose": "geometry_msgs/msg/PoseStamped",
            **{f"/{v}/{t}": k for v in ("v1", "v2", "v3") for t, k in (("pose", "geometry_msgs/msg/PoseStamped"), ("cmd_vel", "geometry_msgs/msg/Twist"),
                                                                      ("tracking_error", "geometry_msgs/msg/Vector3Stamped"),
                                                                      ("formation_error", "std_msgs/msg/Float64"))}}
        wanted = [c for c in reader.connections if c.topic in ("/v3/pose", "/v3/cmd_vel", "/v3/tracking_error", "/tf")]
        decoded: dict[str, list] = {}
        times: dict[str, list[int]] = {}
        last = -1
        for connection, stamp, raw in reader.messages(connections=wanted):
            assert stamp >= last  # in time order
            last = stamp
            decoded.setdefault(connection.topic, []).append(store.deserialize_cdr(raw, connection.msgtype))
            times.setdefault(connection.topic, []).append(stamp)
    rows = csv_rows(table, "v3")
    assert len(rows) == len(decoded["/v3/pose"]) == len(decoded["/v3/cmd_vel"]) == 61
    for row, pose, twist, error, stamp in zip(rows, decoded["/v3/pose"], decoded["/v3/cmd_vel"], decoded["/v3/tracking_error"], times["/v3/pose"]):
        assert stamp == round(row["t"] * 1e9) == pose.header.stamp.sec * 10**9 + pose.header.stamp.nanosec
        assert pose.header.frame_id == "map"
        assert (pose.pose.position.x, pose.pose.position.y) == (row["x"], row["y"])
        q = pose.pose.orientation
        assert (q.x, q.y) == (0.0, 0.0) and math.atan2(2 * q.w * q.z, 1 - 2 * q.z * q.z) == pytest.approx(row["theta"], abs=1e-12)
        assert (twist.linear.x, twist.angular.z) == (row["v"], row["omega"])
        assert (error.vector.x, error.vector.y, error.vector.z) == (row["xe"], row["ye"], row["thetae"])
    frames = {t.child_frame_id for message in decoded["/tf"] for t in message.transforms}
    assert frames == {"r", "v1", "v2", "v3"} and {t.header.frame_id for m in decoded["/tf"] for t in m.transforms} == {"map"}


def test_mcap_ros2_support_decodes_it_and_the_metadata_is_rosbag2s(exported: tuple[Path, Path]) -> None:
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    bag, table = exported
    metadata = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert metadata["storage_identifier"] == "mcap" and metadata["duration"]["nanoseconds"] == 6 * 10**9
    hashes = {t["topic_metadata"]["name"]: t["topic_metadata"]["type_description_hash"] for t in metadata["topics_with_message_count"]}
    assert hashes["/v1/pose"] == POSE_STAMPED_HASH
    files = list(bag.glob("*.mcap"))
    assert len(files) == 1
    with open(files[0], "rb") as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        assert summary is not None
        assert {s.encoding for s in summary.schemas.values()} == {"ros2msg"}
        assert {c.message_encoding for c in summary.channels.values()} == {"cdr"}
        errors = [m.data for _s, _c, _m, m in reader.iter_decoded_messages(topics=["/v2/formation_error"])]
    from fleet.analysis import load_run

    run = load_run(bag.parent / "run.mcap")
    assert errors == run.formation_error("v2")[1].tolist()
    assert csv_rows(table, "v2")[0]["x"] == run.series["v2"].pose[0, 0]


def test_bad_export_arguments_are_one_line_and_exit_2(exported: tuple[Path, Path], tmp_path: Path) -> None:
    bag, _ = exported
    log = str(bag.parent / "run.mcap")
    for argv, words in (([log], "give --csv FILE or --rosbag2 DIR"), ([log, "--rosbag2", str(bag)], "exists"),
                        ([log, "--rosbag2", str(tmp_path / "no" / "bag")], "make it first"),
                        ([log, "--rosbag2", str(tmp_path / "b"), "--frame", "my/frame"], "--frame")):
        result = runner.invoke(app, ["export", *argv])
        assert result.exit_code == 2 and words in result.output and "Traceback" not in result.output, result.output
