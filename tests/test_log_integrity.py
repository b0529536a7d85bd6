"""Logs that tell the truth about themselves: a damaged log is recovered past the damage and says where it lost
what; a cut log says it is cut; a file with nothing readable is one line and exit 2."""

from __future__ import annotations

import json
import random
from pathlib import Path

import pytest
from conftest import CONFIGS
from typer.testing import CliRunner

from fleet.analysis import load_run
from fleet.cli import app
from fleet.log.mcap_records import MAGIC
from fleet.log.reader import LogReader

runner = CliRunner()


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    folder = tmp_path_factory.mktemp("integrity")
    whole = folder / "whole.mcap"
    assert runner.invoke(app, ["sim", str(CONFIGS / "triangle.toml"), "--out", str(whole), "-q"]).exit_code == 0
    data = whole.read_bytes()
    made = {"whole": whole}
    rng = random.Random(5)
    damaged = bytearray(data)
    at = 100_000  # inside the log's first chunk
    damaged[at:at + 5000] = bytes(rng.getrandbits(8) for _ in range(5000))
    made["damaged"] = folder / "damaged.mcap"
    made["damaged"].write_bytes(bytes(damaged))
    made["cut"] = folder / "cut.mcap"
    made["cut"].write_bytes(data[:len(data) // 2])
    made["garbage"] = folder / "garbage.mcap"
    made["garbage"].write_bytes(MAGIC + bytes(rng.getrandbits(8) for _ in range(5000)))
    return made


def _info(path: Path) -> dict:
    outcome = runner.invoke(app, ["info", str(path), "--json"])
    assert outcome.exit_code == 0, outcome.output
    return json.loads(outcome.output)


def test_a_whole_log_is_complete_and_says_so(logs: dict[str, Path]) -> None:
    info = _info(logs["whole"])
    assert info["integrity"] == "complete" and info["ended_normally"] and info["run"] == "triangle"
    assert info["messages"] == sum(info["topics"].values()) and info["log_time_s"] == [0.0, 60.0]
    report = runner.invoke(app, ["report", str(logs["whole"])])
    assert report.exit_code == 0 and "warning" not in report.output


def test_a_log_damaged_in_the_middle_is_read_past_the_damage_and_names_what_was_lost(logs: dict[str, Path]) -> None:
    info = _info(logs["damaged"])
    assert info["integrity"] == "damaged"
    (lost,) = info["integrity_detail"]["lost"]
    assert lost["messages"] > 1000 and lost["sim_time_s"][1] is not None and lost["sim_time_s"][1] > 30.0
    assert info["log_time_s"][1] == 60.0  # what follows the damage was read
    whole = _info(logs["whole"])
    assert info["messages"] + lost["messages"] == whole["messages"]  # every message accounted for
    # read from its messages (as a runtime's log is), the series resume after the lost chunk, to the end
    run = load_run(logs["damaged"], stored=False)
    assert run.integrity is not None and run.integrity.status == "damaged"
    assert run.series["v1"].t[0] > 30.0 and run.series["v1"].t[-1] == 60.0
    for argv in (["report", str(logs["damaged"])], ["export", str(logs["damaged"]), "--csv", str(logs["damaged"].with_suffix(".csv"))],
                 ["plot", str(logs["damaged"]), "--out", str(logs["damaged"].with_suffix(".png"))]):
        outcome = runner.invoke(app, argv)
        assert outcome.exit_code == 0, outcome.output
        assert outcome.output.count("is damaged") == 1 and f"{lost['messages']} messages" in outcome.output, outcome.output
    # a reader of a few topics learns the same of the file as one of all
    assert LogReader(logs["damaged"]).scan(lambda topic: topic.endswith("/r/pose")).integrity == LogReader(logs["damaged"]).scan().integrity
    doc = json.loads(runner.invoke(app, ["report", str(logs["damaged"]), "--json"]).stdout)
    assert doc["integrity"]["status"] == "damaged" and doc["integrity"]["messages_lost"] == lost["messages"]


def test_a_cut_log_says_it_is_cut_and_where(logs: dict[str, Path]) -> None:
    info = _info(logs["cut"])
    assert info["integrity"] == "cut" and not info["ended_normally"] and "cut at sim t" in info["ended"]
    last = info["integrity_detail"]["last_sim_time_s"]
    assert 20.0 < last < 50.0
    report = runner.invoke(app, ["report", str(logs["cut"])])
    assert report.exit_code == 0 and report.output.count("is cut: its writer stopped at sim t") == 1
    replay = runner.invoke(app, ["replay", "--check", str(logs["cut"])])
    assert "is cut" in replay.output


def test_a_file_with_only_the_magic_readable_is_one_line_and_exit_2(logs: dict[str, Path]) -> None:
    for argv in (["report", str(logs["garbage"])], ["info", str(logs["garbage"])], ["plot", str(logs["garbage"])],
                 ["export", str(logs["garbage"]), "--csv", str(logs["garbage"].with_suffix(".csv"))], ["replay", "--check", str(logs["garbage"])]):
        outcome = runner.invoke(app, argv)
        lines = [line for line in outcome.output.splitlines() if line.strip()]
        assert outcome.exit_code == 2 and len(lines) == 1 and "nothing readable after MCAP's magic" in lines[0], (argv, outcome.output)
