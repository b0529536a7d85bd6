"""What a log holds of what its senders numbered: gaps, duplicates and restarts, from the payloads' headers."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from conftest import config_dict
from mcap_writer import LogWriter
from typer.testing import CliRunner

from bus import keys
from bus.codec import encode_fields
from fleet.analysis import load_run
from fleet.cli import app
from fleet.config import parse_config
from fleet.log.completeness import log_completeness
from fleet.sim.to_log import simulate_to_log


def _pose(sysid: int, seq: int, boot: int = 0) -> bytes:
    return encode_fields("pose", sysid, 1, seq, 10**9 + seq, 0.05 * seq, [0.0] * 10, boot)


def test_a_stream_lacks_the_numbers_between_its_first_and_last_and_a_restart_is_a_stream_of_its_own() -> None:
    topics = (keys.pose("triangle", "v1"), keys.pose("triangle", "v2"), "/not/a/fleet/key")
    # v1: 3..9 held but 5 and 6 (and 7 twice); then a restart (boot 7) 0..2 whole; v2: 0..4 whole (and a number
    # beyond 64 bits, not counted)
    messages = ([(0, _pose(1, seq)) for seq in (3, 4, 7, 7, 8, 9)] + [(0, _pose(1, seq, boot=7)) for seq in range(3)]
                + [(1, _pose(2, seq)) for seq in range(5)] + [(2, _pose(9, 100)), (1, b"junk"), (1, _pose(2, 10**25))])
    channel = np.array([c for c, _ in messages], dtype=np.intp)
    found = log_completeness(topics, channel, [payload for _, payload in messages])
    assert (found.streams, found.held, found.expected, found.missing, found.duplicates) == (3, 5 + 3 + 5, 7 + 3 + 5, 2, 1)
    assert [(gap.topic, gap.boot, gap.held, gap.expected) for gap in found.gaps] == [(topics[0], 0, 5, 7)]
    assert abs(found.held_pct - 100.0 * 13 / 15) < 1e-12
    empty = log_completeness(topics, np.zeros(0, dtype=np.intp), [])
    assert (empty.streams, empty.held_pct, empty.gaps) == (0, 100.0, ())


def test_fleet_report_says_what_a_recorder_log_lacks(tmp_path: Path) -> None:
    config = parse_config(config_dict("triangle"))
    path = tmp_path / "run.mcap"
    with LogWriter(path) as writer:
        writer.add_config(config)
        for seq in range(40):
            stamp = 10**9 + seq
            if seq % 10 != 3:  # the recorder missed r's poses 3, 13, 23 and 33
                writer.write_raw(keys.pose("triangle", "r"), _pose(4, seq), stamp, stamp)
            writer.write_raw(keys.cmd("triangle", "v1"), encode_fields("cmd", 1, 1, seq, stamp, 0.05 * seq, [1.0, 0.1]), stamp, stamp)
            if seq < 30:  # the commands count though fleet report does not decode them
                continue
            writer.write_raw(keys.pose("triangle", "v1"), _pose(1, seq), stamp, stamp)
    run = load_run(path, velocities=False)
    assert run.completeness is not None
    assert (run.completeness.streams, run.completeness.held, run.completeness.expected) == (3, 36 + 40 + 10, 40 + 40 + 10)
    assert [(gap.topic, gap.missing) for gap in run.completeness.gaps] == [(keys.pose("triangle", "r"), 4)]
    runner = CliRunner()
    text = runner.invoke(app, ["report", str(path)], terminal_width=400)
    assert text.exit_code == 0, text.output
    assert ("log: 86 of the 90 messages its senders numbered (95.56 %) on 3 streams; 4 missing on 1 of them "
            f"(the most: {keys.pose('triangle', 'r')} 4), never recorded") in text.output
    as_json = json.loads(runner.invoke(app, ["report", str(path), "--json"]).output)
    assert as_json["log_completeness"]["missing"] == 4 and as_json["log_completeness"]["gaps"][0]["held"] == 36


def test_a_simulator_log_holds_every_message_it_numbered(tmp_path: Path) -> None:
    data = config_dict("triangle")
    data["run"].update(duration=3.0, log_rate=20.0)
    path = tmp_path / "sim.mcap"
    simulate_to_log(parse_config(data), path)
    from_messages = load_run(path, velocities=False, stored=False).completeness
    assert from_messages is not None
    # pose, refvel and cmd of each vehicle and the reference's pose and refvel, at 61 instants
    assert (from_messages.streams, from_messages.held, from_messages.missing, from_messages.duplicates) == (3 * 3 + 2, 61 * 11, 0, 0)
    assert load_run(path).completeness is None  # its stored series: whole by construction, nothing scanned
