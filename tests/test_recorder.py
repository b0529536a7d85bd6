"""The recorder over the in-memory bus, and logs cut short by a kill."""

from __future__ import annotations

import shutil
import threading
from pathlib import Path

import pytest
from conftest import config_dict

import agents.recorder as recorder_module
from agents.common import FINISHED, heartbeater
from agents.recorder import RecorderAgent
from bus import keys
from bus.clock import ManualClock
from bus.codec import encode_fields
from bus.link import Sender
from bus.memory import MemoryBus
from bus.messages import WORLD_SYSID
from fleet.analysis import load_run
from fleet.config import parse_config
from fleet.log import open_writer
from fleet.log.reader import LogReader


def _record(path: Path, messages: int, finish: bool, sizes: list[int] | None = None) -> RecorderAgent:
    config = parse_config(config_dict("triangle"))
    network = MemoryBus()
    clock = ManualClock()
    recorder = RecorderAgent(config, network.sibling(), clock, open_writer(path))
    sender = network.sibling()
    for seq in range(messages):
        t = 0.05 * seq
        sender.publish(keys.pose("triangle", "r"), encode_fields("pose", 4, 1, seq, 10**9 + seq, t, [t, -6.0, 0.0, 0, 0, 0, 0.0, 0.0, 0.0, 0.0]))
        sender.publish(keys.pose("triangle", "v1"), encode_fields("pose", 1, 1, seq, 10**9 + seq, t, [t - 2, -4.0, 0.0, 0, 0, 0, 0.0, 0.0, 0.0, 0.0]))
        sender.publish("fleet/triangle/not/a/fleet/key", b"x")
        if seq % 50 == 49:
            recorder.flush()  # as the recorder does every flush_period
            if sizes is not None:
                sizes.append(path.stat().st_size)
    recorder.flush()
    if finish:
        recorder.close()
    return recorder


def test_recorder_writes_payloads_with_arrival_and_sender_stamps(tmp_path: Path) -> None:
    path = tmp_path / "rec.mcap"
    recorder = _record(path, 50, finish=True)
    assert recorder.stats.written == 100
    records = [r for r in LogReader(path).records() if r.kind == "pose"]
    assert len(records) == 100
    assert records[0].message.header.stamp == 10**9 and records[0].message.header.seq == 0
    assert records[1].log_time >= records[0].log_time
    assert recorder.stats.skipped == 50
    assert LogReader(path).config().run.name == "triangle"


def test_a_log_cut_by_a_kill_still_reads_up_to_the_cut(tmp_path: Path) -> None:
    path = tmp_path / "rec.mcap"
    sizes: list[int] = []
    _record(path, 200, finish=False, sizes=sizes)  # flushed, never finalized: as after SIGKILL
    cut = tmp_path / "cut.mcap"
    data = path.read_bytes()
    assert len(data) == sizes[-1]  # everything flushed is on disk
    cut.write_bytes(data[: sizes[-2] + 100])  # the last chunk cut short (its start is where the flush before ended)
    assert LogReader(cut).config().run.name == "triangle"
    poses = [r for r in LogReader(cut).records() if r.kind == "pose"]
    # all but the cut chunk: the last flush period's 50 instants of 2 vehicles
    assert len(poses) == 300
    assert [r.message.header.seq for r in poses if r.vehicle == "r"] == list(range(150))
    run = load_run(cut)
    assert set(run.series) == {"r", "v1"}


def test_recorder_run_finalizes_on_stop(tmp_path: Path) -> None:
    config = parse_config(config_dict("triangle"))
    path = tmp_path / "rec.mcap"
    stop = threading.Event()
    stop.set()
    stats = RecorderAgent(config, MemoryBus(), ManualClock(), open_writer(path)).run(stop)
    assert stats.written == 1  # its own heartbeat, heard on the run's wildcard
    shutil.copy(path, tmp_path / "copy.mcap")
    assert LogReader(tmp_path / "copy.mcap").config().run.name == "triangle"


def test_only_the_runs_own_instance_is_written_whatever_the_header_layout(tmp_path: Path) -> None:
    config = parse_config(config_dict("triangle"))
    network = MemoryBus()
    recorder = RecorderAgent(config, network.sibling(), ManualClock(), open_writer(tmp_path / "rec.mcap"), instance=5)
    sender = network.sibling()
    body = [0.0, -6.0, 0.0, 0, 0, 0, 0.0, 0.0, 0.0, 0.0]
    key = keys.pose("triangle", "r")
    sender.publish(key, encode_fields("pose", 4, 1, 0, 10**9, 0.0, body, instance=5))  # ours, fleet's layout
    sender.publish(key, encode_fields("pose", 4, 1, 1, 10**9, 0.0, body, instance=55))  # another run
    sender.publish(key, encode_fields("pose", 4, 1, 2, 10**9, 0.0, body, instance=0))  # the simulator's
    # ours in another layout (the instance first): validated whole, and written
    sender.publish(key, b'{"header":{"instance":5,"sysid":4,"compid":1,"seq":3,"stamp":1,"t":0.0},"x":0}')
    sender.publish(key, b'{"header":{"instance":5,"sysid":-4}}')  # ours by its instance but unreadable: refused
    sender.publish(key, b"not json")
    recorder.close()
    assert (recorder.stats.written, recorder.stats.foreign) == (2, 4)
    assert [r.message.header.seq for r in LogReader(tmp_path / "rec.mcap").records() if r.kind == "pose"] == [0]  # the other one's body is bad


def test_the_keys_it_keeps_are_bounded_and_later_keys_are_still_filed(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(recorder_module, "ROUTES_KEPT", 40)  # MCAP itself holds at most 65 535 channels
    config = parse_config(config_dict("triangle"))
    network = MemoryBus()
    recorder = RecorderAgent(config, network.sibling(), ManualClock(), open_writer(tmp_path / "rec.mcap"))
    sender = network.sibling()
    payload = encode_fields("pose", 4, 1, 0, 10**9, 0.0, [0.0, -6.0, 0.0, 0, 0, 0, 0.0, 0.0, 0.0, 0.0])
    names = [f"x{index}" for index in range(45)]  # fleet keys of vehicles no config names
    for name in names:
        sender.publish(keys.pose("triangle", name), payload)
    for _ in range(3):
        sender.publish("fleet/triangle/junk", payload)  # not fleet keys: never kept
    recorder.close()
    assert len(recorder._routes) == 40
    assert (recorder.stats.written, recorder.stats.skipped) == (len(names), 3)
    # the ones past the bound are still filed as poses (the latest of each vehicle, for the scene)
    assert set(recorder._latest_pose) == set(names)
    assert sum(1 for r in LogReader(tmp_path / "rec.mcap").records() if r.kind == "pose") == len(names)


def test_heartbeats_name_who_was_heard_and_the_worlds_last_ends_the_recording(tmp_path: Path) -> None:
    config = parse_config(config_dict("triangle"))
    network = MemoryBus()
    clock = ManualClock()
    recorder = RecorderAgent(config, network.sibling(), clock, open_writer(tmp_path / "rec.mcap"))
    sender = network.sibling()
    world = heartbeater(sender, "triangle", keys.WORLD, "world", Sender(WORLD_SYSID, 1, 1), clock)
    heartbeater(sender, "triangle", "v1", "vehicle", Sender(1, 1, 1), clock).beat(0.0, "running", ())
    world.beat(0.0, "running", ())
    assert recorder.heard == {"v1", keys.WORLD} and recorder.watch.ended() == ""
    world.beat(1.0, FINISHED, ())
    assert recorder.watch.ended() != ""
    recorder.close()
    assert sum(1 for r in LogReader(tmp_path / "rec.mcap").records() if r.kind == "heartbeat") == 3
