"""The MCAP log format: round trip, schemas, metadata, bad files."""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np
import pytest
from conftest import config_dict
from mcap.reader import make_reader
from mcap_writer import LogWriter

from bus import keys
from bus.codec import decode, encode_fields
from bus.messages import MESSAGE_TYPES, Command, Header, Pose
from fleet.analysis import load_run, report
from fleet.config import parse_config
from fleet.log.format import LogError
from fleet.log.reader import LogReader
from fleet.sim.to_log import simulate_to_log


def _short(name: str, duration: float = 2.0):
    data = config_dict(name)
    data["run"]["duration"] = duration
    return parse_config(data)


def test_round_trip_of_messages_and_config(tmp_path: Path) -> None:
    config = _short("triangle")
    path = tmp_path / "log.mcap"
    sent = [
        ("fleet/triangle/v1/pose", Pose(header=Header(sysid=1, compid=1, seq=k, stamp=1000 + k, t=0.1 * k), x=k, y=-k, theta=0.1, xe=0, ye=0, thetae=0))
        for k in range(5)
    ] + [("fleet/triangle/v1/cmd", Command(header=Header(sysid=1, compid=1, seq=0, stamp=5000, t=0.5), v=1.0, omega=-0.2))]
    with LogWriter(path) as writer:
        writer.add_config(config)
        for topic, message in sent:
            writer.write(topic, message, log_time=message.header.stamp + 7)
    records = list(LogReader(path).records())
    assert [(r.topic, r.message) for r in records] == sent
    assert all(r.log_time == r.message.header.stamp + 7 and r.publish_time == r.message.header.stamp for r in records)
    assert LogReader(path).config() == config


def test_one_json_schema_channel_per_topic_and_foxgloves_own_channels(tmp_path: Path) -> None:
    path = tmp_path / "sim.mcap"
    simulate_to_log(_short("triangle"), path)
    with open(path, "rb") as stream:
        summary = make_reader(stream).get_summary()
    fleet_channels = [c for c in summary.channels.values() if not keys.is_foxglove(c.topic)]
    topics = sorted(c.topic for c in fleet_channels)
    expected = sorted(
        [keys.pose("triangle", v) for v in ("v1", "v2", "v3", "r")]
        + [keys.refvel("triangle", v) for v in ("v1", "v2", "v3", "r")]
        + [keys.cmd("triangle", v) for v in ("v1", "v2", "v3")]
    )
    assert topics == expected
    assert {c.message_encoding for c in fleet_channels} == {"json"}
    for channel in fleet_channels:
        schema = summary.schemas[channel.schema_id]
        assert schema.encoding == "jsonschema"
        doc = json.loads(schema.data)
        assert doc["type"] == "object" and "header" in doc["properties"]
    foxglove = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values() if keys.is_foxglove(c.topic)}
    assert foxglove == {keys.foxglove_transforms("triangle"): "foxglove.FrameTransforms", keys.foxglove_scene("triangle"): "foxglove.SceneUpdate"}
    assert summary.statistics.message_count == 21 * 13  # 2 s at 10 Hz, both ends: 21 instants


def test_every_logged_payload_validates_against_its_schema(tmp_path: Path) -> None:
    path = tmp_path / "sim.mcap"
    simulate_to_log(_short("paper_example2_fixed"), path)
    seen = 0
    with open(path, "rb") as stream:
        reader = make_reader(stream)
        for schema, channel, message in reader.iter_messages():
            if keys.is_foxglove(channel.topic):
                continue  # Foxglove's own schemas: tests/test_foxglove.py
            kind = keys.parse(channel.topic).kind
            cls = MESSAGE_TYPES[kind]
            decoded = decode(kind, message.data)
            assert set(json.loads(message.data)) == set(json.loads(schema.data)["properties"])
            assert decoded.header.stamp == message.log_time and isinstance(decoded, cls)  # simulated time, ns
            seen += 1
    assert seen > 100


def test_fast_encoder_matches_the_model() -> None:
    payload = encode_fields("cmd", 3, 1, 9, 123, 0.5, [1.25, -0.5])
    assert decode("cmd", payload) == Command(header=Header(sysid=3, compid=1, seq=9, stamp=123, t=0.5), v=1.25, omega=-0.5)


def test_writer_on_a_stream_is_readable_after_close() -> None:
    buffer = io.BytesIO()
    writer = LogWriter(buffer, compression="none")
    writer.write("fleet/x/a/cmd", Command(header=Header(sysid=1, compid=1, seq=0, stamp=1, t=0.0), v=1, omega=0))
    writer.close()
    writer.close()  # idempotent
    buffer.seek(0)
    assert sum(1 for _ in make_reader(buffer).iter_messages()) == 1


def test_not_an_mcap_file(tmp_path: Path) -> None:
    path = tmp_path / "junk.mcap"
    path.write_bytes(b"definitely not mcap")
    with pytest.raises(LogError):
        LogReader(path).config()


def test_log_without_fleet_metadata(tmp_path: Path) -> None:
    path = tmp_path / "plain.mcap"
    with LogWriter(path):
        pass
    with pytest.raises(LogError, match="no 'fleet.config' metadata"):
        LogReader(path).config()


def test_a_simulation_writes_the_same_file_every_time(tmp_path: Path) -> None:
    config = _short("triangle", duration=3.0)
    first, second = tmp_path / "first.mcap", tmp_path / "second.mcap"
    simulate_to_log(config, first)
    simulate_to_log(config, second)
    assert first.read_bytes() == second.read_bytes()


def _same_runs(kept, read) -> None:
    assert set(kept.series) == set(read.series)
    for name, series in kept.series.items():
        for column in ("t", "pose", "error", "command", "refvel"):
            np.testing.assert_array_equal(getattr(series, column), getattr(read.series[name], column), err_msg=f"{name} {column}")
    assert kept.events == read.events
    assert kept.config == read.config


@pytest.mark.parametrize("faults", [False, True])
def test_the_run_fleet_sim_reports_from_memory_is_the_one_in_its_log(tmp_path: Path, faults: bool) -> None:
    """fleet sim prints its report from the snapshots it kept: the very numbers the file gives back."""
    data = config_dict("triangle")
    data["run"]["duration"] = 12.0
    if faults:
        data["faults"] = [{"link": "v1->v3", "blackout": [[3.0, 6.0]]}]
        data["links"] = {"link_timeout": 1.0, "max_age": 0.5, "hold_s": 1.0}
    path = tmp_path / "run.mcap"
    logged = simulate_to_log(parse_config(data), path)
    read = load_run(path)
    _same_runs(logged.run, read)
    if faults:
        assert {e.what for e in read.events} >= {"link_lost", "link_restored"}
    assert [r.as_dict() for r in report(logged.run)] == [r.as_dict() for r in report(read)]


def test_the_chunked_writer_locks_its_file_and_names_a_bad_compression(tmp_path: Path) -> None:
    from fleet.log.format import LogLocked
    from fleet.log.writer import McapLogWriter

    path = tmp_path / "run.mcap"
    with McapLogWriter(path) as writer:
        writer.add_config(_short("triangle"))
        with pytest.raises(LogLocked, match="being written by another run"):
            McapLogWriter(path)
        writer.write_raw("fleet/triangle/v1/cmd", encode_fields("cmd", 1, 1, 0, 5, 0.5, [1.0, 0.0]), 5)
    assert LogReader(path).config().run.name == "triangle"
    assert [r.message.v for r in LogReader(path).records()] == [1.0]
    with pytest.raises(ValueError, match="compression must be one of"):
        McapLogWriter(tmp_path / "other.mcap", compression="gzip")
    with pytest.raises(ValueError, match="chunk_size must be > 0"):
        McapLogWriter(tmp_path / "other.mcap", chunk_size=0)
    with pytest.raises(ValueError, match="compression_level must be 0 .* to 22, got 23"):
        McapLogWriter(tmp_path / "other.mcap", compression_level=23)


def test_the_chunked_writer_compresses_at_its_level(tmp_path: Path) -> None:
    from fleet.log.writer import McapLogWriter

    rng = np.random.default_rng(0)
    sizes = {}
    for level in (1, 19):
        path = tmp_path / f"run{level}.mcap"
        with McapLogWriter(path, compression_level=level) as writer:
            for seq in range(3000):
                values = [round(float(v), 3) for v in rng.normal(size=2)]
                writer.write_raw("fleet/triangle/v1/cmd", encode_fields("cmd", 1, 1, seq, 5 + seq, 0.01 * seq, values), 5 + seq)
        rng = np.random.default_rng(0)  # the same messages at each level
        sizes[level] = path.stat().st_size
        assert [r.message.header.seq for r in LogReader(path).records()] == list(range(3000))
    assert sizes[19] < sizes[1]


def test_the_chunked_writer_closes_a_chunk_at_its_size(tmp_path: Path) -> None:
    from fleet.log.writer import McapLogWriter

    payload = encode_fields("cmd", 1, 1, 0, 5, 0.5, [1.0, 0.0])
    sizes = {}
    for chunk_size in (1 << 12, 1 << 20):
        path = tmp_path / f"run{chunk_size}.mcap"
        with McapLogWriter(path, chunk_size=chunk_size) as writer:
            for k in range(1000):  # about 100 kB of messages
                writer.write_raw("fleet/triangle/v1/cmd", payload, k)
        with open(path, "rb") as stream:
            summary = make_reader(stream).get_summary()
        sizes[chunk_size] = len(summary.chunk_indexes)  # type: ignore[union-attr]
        assert [r.message.v for r in LogReader(path).records()] == [1.0] * 1000
    assert sizes[1 << 20] == 1
    assert sizes[1 << 12] >= 20


def test_the_linear_scan_gives_what_mcaps_reader_gives(tmp_path: Path) -> None:
    from fleet.log.scan import scan

    path = tmp_path / "sim.mcap"
    simulate_to_log(_short("triangle", duration=5.0), path)
    found = scan(path.read_bytes())
    with open(path, "rb") as stream:
        expected = [(c.topic, m.log_time, m.publish_time, m.data) for _s, c, m in make_reader(stream).iter_messages()]
    mine = [(found.topics[c], t, p, d) for c, t, p, d in
            zip(found.channel.tolist(), found.log_time.tolist(), found.publish_time.tolist(), found.data)]
    assert found.complete and len(mine) > 500
    assert mine == expected  # the same messages in the same (log-time) order
