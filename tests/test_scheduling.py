"""Real-time scheduling of the world (agents.scheduling): who may ask for it, and what a run gets."""

from __future__ import annotations

import os
import re
import resource
from pathlib import Path

import pytest
from conftest import CONFIGS
from e2e import (
    command_lines_mentioning,
    fleet_argv,
    free_port,
    launched,
    run_marker,
    thread_policies,
    wait_for,
)

from agents import scheduling

TRIANGLE = CONFIGS / "triangle.toml"


def _permitted(priority: int) -> str | None:
    try:
        scheduling.check_rt_priority(priority, "--world-rt-priority")
    except ValueError as error:
        return str(error)
    return None


@pytest.mark.parametrize("limit, allowed", [(0, False), (5, False), (10, True), (resource.RLIM_INFINITY, True)])
def test_without_cap_sys_nice_the_rtprio_limit_decides(monkeypatch: pytest.MonkeyPatch, limit: int, allowed: bool) -> None:
    monkeypatch.setattr(scheduling, "_has_sys_nice", lambda: False)
    monkeypatch.setattr(scheduling.resource, "getrlimit", lambda which: (limit, limit))
    if allowed:
        scheduling.check_rt_priority(10, "--world-rt-priority")
    else:
        with pytest.raises(ValueError, match=rf"--world-rt-priority 10 needs root, CAP_SYS_NICE .* \(ulimit -r is {limit} here\)"):
            scheduling.check_rt_priority(10, "--world-rt-priority")


def test_cap_sys_nice_is_enough_whatever_the_limit(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(scheduling, "_has_sys_nice", lambda: True)
    monkeypatch.setattr(scheduling.resource, "getrlimit", lambda which: (0, 0))
    scheduling.check_rt_priority(99, "--world-rt-priority")
    with pytest.raises(ValueError, match="must be from 1 to 99, got 100"):
        scheduling.check_rt_priority(100, "--world-rt-priority")


def test_root_reads_as_having_cap_sys_nice() -> None:
    if os.geteuid() != 0:
        pytest.skip("needs root: root's effective capabilities include CAP_SYS_NICE")
    assert scheduling._has_sys_nice()


@pytest.mark.slow
def test_fleet_up_runs_the_world_real_time_and_nothing_else(tmp_path: Path) -> None:
    refused = _permitted(10)
    if refused:
        pytest.skip(refused)
    hub, out = f"tcp/127.0.0.1:{free_port()}", tmp_path / "run.mcap"
    argv = fleet_argv("up", TRIANGLE, "--duration", "20", "--speed", "2", "--out", str(out), "--hub", hub, "-q",
                      "--world-rt-priority", "10")
    with launched(argv, run_marker(out)) as process:
        assert wait_for(lambda: out.exists() and out.stat().st_size > 50_000, timeout=60)  # running: every thread started
        agents = command_lines_mentioning(run_marker(out))
        worlds = [pid for pid, line in agents.items() if " agent world " in line]
        others = [pid for pid, line in agents.items() if " agent " in line and " agent world " not in line]
        assert len(worlds) == 1 and len(others) == 5, agents  # v1-v3, recorder, reference
        world_policies = thread_policies(worlds[0])
        other_policies = {pid: thread_policies(pid) for pid in others}
        output, _ = process.communicate(timeout=180)
    assert process.returncode == 0, output.decode(errors="replace")
    assert re.search(r"^world: t = 20 s, late ticks \d+ of \d+, max lag [\d.]+ ms, real-time$", output.decode(), re.MULTILINE), output
    assert os.SCHED_FIFO in world_policies, world_policies
    assert all(policies == {os.SCHED_OTHER} for policies in other_policies.values()), other_policies
    # the world says what it ran with: its own thread and Zenoh's (started after it) at priority 10
    last = (tmp_path / "run.logs" / "world.log").read_text().strip().splitlines()[-1]  # one line, as bench_scale.py reads it
    said = re.search(r"^world: \d+ ticks, \d+ late, .* SCHED_FIFO priority 10 on (\d+) of its (\d+) threads$", last)
    assert said, last
    assert 3 <= int(said.group(1)) <= int(said.group(2)), said.group(0)
