"""The launcher's status board: what the live table shows, from messages as they come."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import config_dict

from agents.status import StatusBoard
from bus import keys
from bus.codec import encode, encode_fields
from bus.messages import Header, Heartbeat
from fleet.config import parse_config

RUN_INSTANCE = 7


def _board() -> tuple[StatusBoard, object]:
    config = parse_config(config_dict("triangle"))
    return StatusBoard(config, instance=RUN_INSTANCE), config


def _beat(config, name: str, t: float, dx: float, dy: float, seq: int, command: tuple[float, float] = (1.0, 0.0),
          instance: int = RUN_INSTANCE) -> bytes:
    """`name`'s heartbeat carrying its pose at `t`, (dx, dy) m off its place in the formation, and `command`."""
    ref = config.reference_model.state(t)
    offset = dict(zip(config.graph.vehicles, config.graph.formation_offsets().tolist()))[name]
    x, y = ref.x[0] + offset[0] + dx, ref.y[0] + offset[1] + dy
    header = Header(sysid=config.sysids[name], compid=1, seq=seq, stamp=0, t=t, instance=instance)
    return encode(Heartbeat(header=header, role="vehicle", status="running", pose_t=t, pose=(x, y, 0.0), command=command))


def test_the_launcher_hears_heartbeats_and_the_clock_only() -> None:
    board, config = _board()
    run = config.run.name
    assert board.subscriptions() == (keys.heartbeats(run), keys.world_clock(run)) == keys.live_table(run)


def test_the_table_shows_the_latest_pose_and_command_each_heartbeat_carries() -> None:
    board, config = _board()
    run = config.run.name
    board.on_message(keys.heartbeat(run, "v1"), _beat(config, "v1", 1.0, 30.0, 40.0, 0))
    board.on_message(keys.heartbeat(run, "v1"), _beat(config, "v1", 2.0, 3.0, 4.0, 1, command=(1.5, -0.25)))  # the latest: 5 m off
    board.on_message(keys.heartbeat(run, "v2"), _beat(config, "v2", 2.0, 0.0, 0.0, 1))
    board.table()
    assert board.vehicles["v1"].formation_error == pytest.approx(5.0)
    assert board.vehicles["v1"].t == 2.0 and board.vehicles["v1"].command == (1.5, -0.25)
    assert board.vehicles["v2"].formation_error == pytest.approx(0.0, abs=1e-9)
    assert np.isnan(board.vehicles["v3"].formation_error)  # not heard


def test_other_runs_junk_strangers_and_poses_change_nothing() -> None:
    board, config = _board()
    run = config.run.name
    board.on_message(keys.heartbeat(run, "v1"), _beat(config, "v1", 1.0, 3.0, 4.0, 0))
    board.on_message(keys.heartbeat(run, "v1"), _beat(config, "v1", 2.0, 300.0, 0.0, 1, instance=RUN_INSTANCE + 1))  # another run
    board.on_message(keys.heartbeat(run, "v2"), b"garbage")
    board.on_message(keys.heartbeat(run, "v3"), _beat(config, "v3", 1.0, 0.0, 0.0, 0)[:-9])  # cut short
    board.on_message(keys.heartbeat(run, "ghost"), _beat(config, "v1", 1.0, 0.0, 0.0, 0))
    board.on_message("not/a/fleet/key", b"{}")
    # a pose or command, were a transport to deliver one, is not what the table shows
    pose = encode_fields("pose", config.sysids["v2"], 1, 0, 0, 1.0, [0.0] * 10, instance=RUN_INSTANCE)
    board.on_message(keys.pose(run, "v2"), pose)
    board.on_message(keys.cmd(run, "v1"), encode_fields("cmd", config.sysids["v1"], 1, 1, 0, 3.0, [9.0, 9.0], instance=RUN_INSTANCE))
    board.table()
    assert board.vehicles["v1"].formation_error == pytest.approx(5.0) and board.vehicles["v1"].t == 1.0
    assert board.vehicles["v1"].command == (1.0, 0.0)
    assert np.isnan(board.vehicles["v2"].formation_error) and np.isnan(board.vehicles["v3"].formation_error)
    assert "ghost" not in board.vehicles


def test_heartbeats_and_the_world_clock_count_at_once() -> None:
    board, config = _board()
    run = config.run.name
    beat = Heartbeat(header=Header(sysid=config.sysids["v2"], compid=1, seq=0, stamp=0, t=2.0, instance=RUN_INSTANCE),
                     role="vehicle", status="running", leader_age={"v1": 0.05}, rx_rate=61.0, tx_rate=80.0, pid=4242, host="h1")
    board.on_message(keys.heartbeat(run, "v2"), encode(beat))
    board.on_message(keys.world_clock(run), encode_fields("clock", 0, 1, 9, 0, 12.5, [2.0, False], instance=RUN_INSTANCE))
    status = board.vehicles["v2"]  # without drawing the table
    assert (status.status, status.leader_age, status.rx_rate, status.host) == ("running", {"v1": 0.05}, 61.0, "h1 (4242)")
    assert board.world_t == 12.5 and board.world_finished


def test_a_body_frame_formation_is_composed_at_the_time_each_heartbeat_carries() -> None:
    config = parse_config(config_dict("wedge_body"))
    board = StatusBoard(config, instance=RUN_INSTANCE)
    assert config.graph.has_body_frame
    run = config.run.name
    for name, t, (dx, dy) in (("v1", 3.0, (3.0, 4.0)), ("v2", 3.0, (0.0, 0.0)), ("v2", 7.5, (6.0, 8.0))):
        ref = config.reference_model.state(t)
        place = config.graph.formation_positions(ref.pose, ref.refvel)[0][config.graph.index(name)]
        header = Header(sysid=config.sysids[name], compid=1, seq=int(t * 10), stamp=0, t=t, instance=RUN_INSTANCE)
        beat = Heartbeat(header=header, role="vehicle", pose_t=t, pose=(place[0] + dx, place[1] + dy, 0.0), command=(1.0, 0.0))
        board.on_message(keys.heartbeat(run, name), encode(beat))
    board.table()
    assert board.vehicles["v1"].formation_error == pytest.approx(5.0)
    assert board.vehicles["v2"].formation_error == pytest.approx(10.0) and board.vehicles["v2"].t == 7.5


def _rendered(table, width: int) -> str:
    from rich.console import Console

    console = Console(width=width, record=True, file=open("/dev/null", "w"))
    console.print(table)
    return console.export_text()


def test_progress_counts_the_processes_up_then_the_time_left_and_never_shows_nan() -> None:
    config = parse_config(config_dict("triangle"))
    board = StatusBoard(config, instance=RUN_INSTANCE, processes=("recorder", "r", "v1", "v2", "v3", "world"), speed=2.0)
    assert board.progress() == "starting: 0/6 processes up"
    board.on_message(keys.heartbeat(config.run.name, "v1"), _beat(config, "v1", 0.0, 0.0, 0.0, 0))
    board.on_message(keys.heartbeat(config.run.name, "world"), encode(Heartbeat(
        header=Header(sysid=0, compid=2, seq=0, stamp=0, t=0.0, instance=RUN_INSTANCE), role="world", status="waiting")))
    assert board.progress() == "starting: 2/6 processes up"
    text = _rendered(board.table(), 200)
    assert "nan" not in text and "–" in text  # v2, v3 not heard yet: a dash
    board.on_message(keys.world_clock(config.run.name), encode_fields("clock", 0, 2, 0, 0, 12.0, [2.0, True], instance=RUN_INSTANCE))
    assert board.progress() == "t = 12.0 of 60 s, 24 s left"  # 48 simulated seconds at twice real time
    status = board.status()
    assert status["started"] and status["t"] == 12.0 and status["processes_up"] == ["v1", "world"]
    assert status["vehicles"]["v2"]["formation_error"] is None  # JSON's null, not NaN
    assert board.status_line().startswith("triangle: t = 12.0 of 60 s, 24 s left; worst formation error")


def test_at_80_columns_the_table_drops_whole_columns_and_cuts_no_value() -> None:
    board, config = _board()
    run = config.run.name
    for seq, name in enumerate(("v1", "v2", "v3")):
        board.on_message(keys.heartbeat(run, name), _beat(config, name, 2.0, 2.653, 0.0, seq, command=(1.23456, -0.5)))
    wide, narrow = _rendered(board.table(200), 200), _rendered(board.table(80), 80)
    assert "rx/s" in wide and "host (pid)" in wide
    assert "host (pid)" not in narrow and "rx/s" not in narrow  # dropped, not squeezed
    assert max(len(line) for line in narrow.splitlines()) <= 80
    for value in ("2.653", "1.235", "-0.500", "running", "v3"):  # every value shown whole
        assert value in narrow, narrow
    assert "…" not in narrow
