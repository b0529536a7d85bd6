"""fleet replay as ros2 bag play: --start, --loop, and pause and resume from the terminal."""

from __future__ import annotations

import os
import pty
import select
import subprocess
import time
from pathlib import Path

import pytest
from conftest import CONFIGS
from typer.testing import CliRunner

from bus.memory import MemoryBus
from fleet.cli import app
from fleet.log.reader import LogReader
from fleet.sim.replay import republish


class FakeTime:
    """A clock that moves only when slept on."""

    def __init__(self) -> None:
        self.now = 0.0

    def clock(self) -> float:
        return self.now

    def sleep(self, seconds: float) -> None:
        self.now += max(seconds, 0.0)


@pytest.fixture(scope="module")
def log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("play") / "tri.mcap"
    assert CliRunner().invoke(app, ["sim", str(CONFIGS / "triangle.toml"), "--out", str(path), "-q", "--duration", "4"]).exit_code == 0
    return path


def _published(log: Path, **options) -> tuple[list[str], float]:
    bus, fake, heard = MemoryBus(), FakeTime(), []
    bus.sibling().subscribe("fleet/**", lambda key, payload: heard.append(key))
    republish(log, bus, speed=1.0, sleep=fake.sleep, clock=fake.clock, **options)
    return heard, fake.now


def test_start_skips_the_first_seconds_and_the_pace_follows_the_log(log: Path) -> None:
    everything = [topic for topic, *_ in LogReader(log).raw() if not topic.startswith("foxglove")]
    whole, took = _published(log)
    assert len(whole) == len(everything) and took == pytest.approx(4.0, abs=0.01)
    later, took_later = _published(log, start=3.0)
    assert 0 < len(later) < 0.3 * len(whole) and took_later == pytest.approx(1.0, abs=0.01)


def test_loop_plays_again_from_start_until_stopped_and_a_pause_stops_the_logs_clock(log: Path) -> None:
    bus, fake, heard = MemoryBus(), FakeTime(), []
    bus.sibling().subscribe("fleet/**", lambda key, payload: heard.append(key))
    once = len(_published(log, start=2.0)[0])
    count = republish(log, bus, sleep=fake.sleep, clock=fake.clock, start=2.0, loop=True, stop=lambda: len(heard) >= 2 * once + 5)
    assert count == len(heard) == 2 * once + 5  # twice through the last two seconds, and on into a third time
    pause_from, pause_for = 1.0, 30.0  # paused at 1 s of the log for 30 s of the wall
    bus, fake, heard = MemoryBus(), FakeTime(), []
    bus.sibling().subscribe("fleet/**", lambda key, payload: heard.append(key))
    republish(log, bus, sleep=fake.sleep, clock=fake.clock, paused=lambda: pause_from <= fake.now < pause_from + pause_for)
    assert fake.now == pytest.approx(4.0 + pause_for, abs=0.1) and len(heard) == len(_published(log)[0])


@pytest.mark.slow
def test_the_space_bar_pauses_and_resumes_a_replay_on_a_terminal(log: Path, tmp_path: Path) -> None:
    from e2e import fleet_argv, free_port

    hub = f"tcp/127.0.0.1:{free_port()}"
    leader, follower = pty.openpty()
    process = subprocess.Popen(fleet_argv("replay", str(log), "--hub", hub, "--speed", "0.5"), stdin=follower, stdout=follower,
                               stderr=follower, close_fds=True)
    os.close(follower)
    seen = b""

    def read_until(text: bytes, timeout: float) -> bool:
        nonlocal seen
        deadline = time.monotonic() + timeout
        while text not in seen and time.monotonic() < deadline:
            ready, _, _ = select.select([leader], [], [], 0.2)
            if ready:
                try:
                    seen += os.read(leader, 4096)
                except OSError:
                    break
        return text in seen

    try:
        assert read_until(b"space pauses and resumes", 60), seen
        os.write(leader, b" ")
        assert read_until(b"paused (space resumes)", 20), seen
        os.write(leader, b" ")
        assert read_until(b"resumed", 20), seen
        assert read_until(b"republished", 60), seen
        assert process.wait(timeout=30) == 0
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()
        os.close(leader)
