"""fleet logs: a run's process output, each line prefixed with its process, as ros2 launch shows it."""

from __future__ import annotations

from pathlib import Path

from typer.testing import CliRunner

from fleet.cli import app
from fleet.log import process_logs


def _folder(tmp_path: Path) -> Path:
    folder = tmp_path / "run.logs"
    folder.mkdir()
    (folder / "world.log").write_text("world: 41 ticks\n")
    (folder / "v1.log").write_text("vehicle v1: starting\nvehicle v1: 40 decisions\n")
    (folder / "v1.restart1.log").write_text("vehicle v1: rejoined\n")
    return folder


def test_fleet_logs_prints_every_line_prefixed_with_its_process_and_picks_processes(tmp_path: Path) -> None:
    folder = _folder(tmp_path)
    (tmp_path / "run.mcap").write_bytes(b"")
    outcome = CliRunner().invoke(app, ["logs", str(tmp_path / "run.mcap")])
    assert outcome.exit_code == 0, outcome.output
    lines = outcome.output.splitlines()
    assert "[v1]" in lines[0] and lines[0].endswith("vehicle v1: starting")
    assert any(line.startswith("[v1 (restart 1)]") and line.endswith("rejoined") for line in lines)
    assert any(line.startswith("[world]") for line in lines) and len(lines) == 4
    only = CliRunner().invoke(app, ["logs", str(folder), "world"]).output.splitlines()
    assert len(only) == 1 and only[0].startswith("[world]")
    missing = CliRunner().invoke(app, ["logs", str(tmp_path / "other.mcap")])
    assert missing.exit_code == 2 and "no folder of process logs" in missing.output


def test_following_yields_lines_as_they_are_written_and_new_processes_too(tmp_path: Path) -> None:
    folder = _folder(tmp_path)
    writes = iter([lambda: (folder / "world.log").open("a").write("world: fin"),  # a line written in two pieces
                   lambda: (folder / "world.log").open("a").write("ished\n"),
                   lambda: (folder / "v2.log").write_text("vehicle v2: late start\n")])
    done = []

    def sleep(_seconds: float) -> None:
        step = next(writes, None)
        if step is None:
            done.append(True)
        else:
            step()

    seen = list(process_logs.follow(folder, stop=lambda: bool(done), sleep=sleep))
    assert ("world", "world: finished") in seen and ("v2", "vehicle v2: late start") in seen
    assert seen.index(("world", "world: 41 ticks")) < seen.index(("world", "world: finished"))
    assert ("world", "world: fin") not in seen  # never half a line
