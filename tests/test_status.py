"""The launcher's status board: what the live table shows, from messages as they come."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import config_dict

from agents.status import StatusBoard
from bus import keys
from bus.messages import Header, Heartbeat, encode, encode_fields
from fleet.config import parse_config

RUN_INSTANCE = 7


def _board() -> tuple[StatusBoard, object]:
    config = parse_config(config_dict("triangle"))
    return StatusBoard(config, instance=RUN_INSTANCE), config


def _pose(config, name: str, t: float, dx: float, dy: float, seq: int, instance: int = RUN_INSTANCE) -> bytes:
    """`name`'s pose at `t`, (dx, dy) m off its place in the formation."""
    ref = config.reference_model.state(t)
    offset = dict(zip(config.graph.vehicles, config.graph.formation_offsets().tolist()))[name]
    x, y = ref.x[0] + offset[0] + dx, ref.y[0] + offset[1] + dy
    return encode_fields("pose", config.sysids[name], 1, seq, 0, t, [x, y, 0.0, 0, 0, 0, 1.0, 0.0, 0.0, 0.0], instance=instance)


def test_the_table_shows_each_vehicles_latest_pose_and_command() -> None:
    board, config = _board()
    run = config.run.name
    board.on_message(keys.pose(run, "v1"), _pose(config, "v1", 1.0, 30.0, 40.0, 0))
    board.on_message(keys.pose(run, "v1"), _pose(config, "v1", 1.05, 3.0, 4.0, 1))  # the latest: 5 m off
    board.on_message(keys.pose(run, "v2"), _pose(config, "v2", 1.05, 0.0, 0.0, 1))
    board.on_message(keys.cmd(run, "v1"), encode_fields("cmd", config.sysids["v1"], 1, 1, 0, 1.05, [1.5, -0.25], instance=RUN_INSTANCE))
    board.table()
    assert board.vehicles["v1"].formation_error == pytest.approx(5.0)
    assert board.vehicles["v1"].t == 1.05 and board.vehicles["v1"].command == (1.5, -0.25)
    assert board.vehicles["v2"].formation_error == pytest.approx(0.0, abs=1e-9)
    assert np.isnan(board.vehicles["v3"].formation_error)  # not heard


def test_other_runs_junk_and_strangers_change_nothing() -> None:
    board, config = _board()
    run = config.run.name
    board.on_message(keys.pose(run, "v1"), _pose(config, "v1", 1.0, 3.0, 4.0, 0))
    board.on_message(keys.pose(run, "v1"), _pose(config, "v1", 1.05, 300.0, 0.0, 1, instance=RUN_INSTANCE + 1))  # another run
    board.on_message(keys.pose(run, "v2"), b"garbage")
    board.on_message(keys.pose(run, "v3"), encode_fields("pose", 3, 1, 0, 0, 1.0, [0.0] * 10, instance=RUN_INSTANCE)[:-9])  # cut short
    board.on_message(keys.pose(run, "ghost"), _pose(config, "v1", 1.0, 0.0, 0.0, 0))
    board.on_message("not/a/fleet/key", b"{}")
    board.table()
    assert board.vehicles["v1"].formation_error == pytest.approx(5.0) and board.vehicles["v1"].t == 1.0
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
