"""Processes end when they should: with the launcher, on SIGTERM, at the end of the run; runs never mix.

Real processes on loopback Zenoh; every test cleans up what it started.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import CONFIGS
from e2e import (
    fleet_argv,
    free_port,
    launched,
    processes_mentioning,
    run_marker,
    wait_for,
)

from bus.messages import LinkReport
from fleet.analysis import load_run, report
from fleet.deploy.generate import dump_toml
from fleet.log.reader import LogReader
from fleet.sim.replay import check

pytestmark = pytest.mark.slow
TRIANGLE = str(CONFIGS / "triangle.toml")
MCAP_MAGIC = b"\x89MCAP0\r\n"


def _up(tmp_path: Path, *extra: str, duration: float = 20.0, speed: float = 2.0, out: str = "run.mcap",
        hub: str | None = None) -> tuple[list[str], str, Path]:
    hub = hub or f"tcp/127.0.0.1:{free_port()}"
    path = tmp_path / out
    argv = fleet_argv("up", TRIANGLE, "--duration", str(duration), "--speed", str(speed), "--out", str(path), "--hub", hub, "-q", *extra)
    return argv, hub, path


def _exits_within(process: subprocess.Popen[bytes], seconds: float) -> float | None:
    """Seconds until `process` exited, or None if it is still running after `seconds`."""
    start = time.monotonic()
    try:
        process.wait(timeout=seconds)
    except subprocess.TimeoutExpired:
        return None
    return time.monotonic() - start


@pytest.mark.parametrize("moment", ["starting", "waiting", "running"])
def test_sigkill_of_the_launcher_at_any_moment_leaves_no_process_alive(tmp_path: Path, moment: str) -> None:
    argv, _hub, out = _up(tmp_path, duration=60.0)
    marker = run_marker(out)
    with launched(argv, marker) as process:
        if moment == "starting":  # children being spawned
            assert wait_for(lambda: len(processes_mentioning(marker)) >= 1, timeout=30, poll=0.02)
        elif moment == "waiting":  # every child up, the world waiting for heartbeats
            assert wait_for(lambda: len(processes_mentioning(marker)) >= 6, timeout=30, poll=0.05)
        else:  # the clock runs
            assert wait_for(lambda: out.exists() and out.stat().st_size > 50_000, timeout=60)
        children = processes_mentioning(marker)
        os.kill(process.pid, signal.SIGKILL)
        process.wait()
        gone = wait_for(lambda: not processes_mentioning(marker), timeout=5.0, poll=0.05)
        assert gone, f"alive 5 s after the launcher's death: {processes_mentioning(marker)} of {children}"


def test_sigterm_ends_every_agent_within_5_s(tmp_path: Path) -> None:
    """Each role, started by hand and busy (waiting for peers, or running), ends within 5 s of SIGTERM, exit 0."""
    hub = f"tcp/127.0.0.1:{free_port()}"
    log = tmp_path / "hand.mcap"
    common = ["--hub", hub, "--instance", "77"]
    roles = {
        "world": fleet_argv("agent", "world", TRIANGLE, "--duration", "600", *common),
        "recorder": fleet_argv("agent", "recorder", TRIANGLE, "--out", str(log), *common),
        "reference": fleet_argv("agent", "reference", TRIANGLE, *common),
        "v1": fleet_argv("agent", "vehicle", TRIANGLE, "--vehicle", "v1", *common),
        "router": fleet_argv("router", "--hub", f"tcp/127.0.0.1:{free_port()}"),
    }
    procs = {name: subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT) for name, argv in roles.items()}
    try:
        # everyone up: the recorder has logged the heartbeats of the others (a condition, not a sleep)
        def heard() -> set[str]:
            try:
                return {r.vehicle for r in LogReader(log).records() if r.kind == "heartbeat"}
            except Exception:  # the file is being written
                return set()

        assert wait_for(lambda: {"world", "r", "v1", "recorder"} <= heard(), timeout=60)
        for name, proc in procs.items():
            proc.send_signal(signal.SIGTERM)
            took = _exits_within(proc, 5.0)
            output = proc.stdout.read().decode(errors="replace") if proc.stdout else ""  # type: ignore[union-attr]
            assert took is not None, f"{name} still running 5 s after SIGTERM"
            assert proc.returncode == 0, (name, proc.returncode, output)
            assert "Traceback" not in output, output
        assert log.read_bytes().endswith(MCAP_MAGIC)  # the recorder finalized its log
    finally:
        for proc in procs.values():
            if proc.poll() is None:
                proc.kill()
            proc.wait()


def test_a_stop_signal_during_a_wait_never_deadlocks() -> None:
    """SIGTERM in every phase of StopFlag.wait (the handler interrupting the waiting main thread)."""
    code = "from agents.common import stop_on_signals\ns = stop_on_signals()\nprint('ready', flush=True)\nwhile not s.wait(0.001):\n    pass\n"
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).parents[1]))
    for attempt in range(20):
        proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, env=env)
        assert proc.stdout is not None and proc.stdout.readline() == b"ready\n"
        time.sleep(0.001 * attempt)
        proc.send_signal(signal.SIGTERM)
        assert _exits_within(proc, 5.0) is not None, f"attempt {attempt}: stuck after SIGTERM"
        assert proc.returncode == 0


def test_processes_started_by_hand_end_by_themselves_with_the_run(tmp_path: Path) -> None:
    """The docker-compose shape: a router and every role as separate clients, no launcher, no instance given.
    When the world finishes, every process (the router too) exits 0 within 5 s, the recorder's log finalized."""
    data = json.loads(json.dumps({**_toml(TRIANGLE)}))
    data["bus"] = {"mode": "client", "hub": f"tcp/127.0.0.1:{free_port()}"}
    config = tmp_path / "client.toml"
    config.write_text(dump_toml(data))
    log = tmp_path / "hand.mcap"
    argv = {
        "router": fleet_argv("router", str(config), "--until-end"),
        "recorder": fleet_argv("agent", "recorder", str(config), "--out", str(log)),
        "reference": fleet_argv("agent", "reference", str(config)),
        **{name: fleet_argv("agent", "vehicle", str(config), "--vehicle", name) for name in ("v1", "v2", "v3")},
        "world": fleet_argv("agent", "world", str(config), "--duration", "10", "--speed", "2", "--wait-for-recorder"),
    }
    procs: dict[str, subprocess.Popen[bytes]] = {}
    try:
        for name, args in argv.items():
            procs[name] = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
        world = procs["world"]
        world.wait(timeout=120)
        assert world.returncode == 0, world.stdout.read().decode()  # type: ignore[union-attr]
        ended_at = time.monotonic()
        for name, proc in procs.items():
            took = _exits_within(proc, max(0.1, 5.0 - (time.monotonic() - ended_at)))
            output = proc.stdout.read().decode(errors="replace") if proc.stdout else ""  # type: ignore[union-attr]
            assert took is not None, f"{name} still running 5 s after the end of the run"
            assert proc.returncode == 0, (name, output)
        assert log.read_bytes().endswith(MCAP_MAGIC)
        rows = {r.name: r for r in report(load_run(log))}
        assert set(rows) == {"v1", "v2", "v3"}
        assert all(r.final_formation_error < 1.0 for r in rows.values())
        assert all(c.max_deviation == 0.0 and c.checked > 50 for c in check(log))
    finally:
        for proc in procs.values():
            if proc.poll() is None:
                proc.kill()
            proc.wait()


def _toml(path: str) -> dict:
    import tomllib

    with open(path, "rb") as stream:
        return tomllib.load(stream)


def test_two_runs_at_once_never_harm_each_other(tmp_path: Path) -> None:
    """A second run with the same log or port is refused at once (exit 2, one line, nothing started);
    a third, on its own port and log but on the same Zenoh network, runs beside the first without mixing."""
    first_argv, first_hub, first_out = _up(tmp_path, duration=30.0)
    with launched(first_argv, run_marker(first_out)) as first:
        assert wait_for(lambda: first_out.exists() and first_out.stat().st_size > 20_000, timeout=60)
        running = len(processes_mentioning(run_marker(first_out)))
        # the same log: refused before anything starts
        other_hub = f"tcp/127.0.0.1:{free_port()}"
        same_log = subprocess.run(_up(tmp_path, hub=other_hub)[0], capture_output=True, timeout=60)
        text = same_log.stderr.decode() + same_log.stdout.decode()
        assert same_log.returncode == 2, text
        assert "being written by another run" in text and "Traceback" not in text
        assert len(processes_mentioning(run_marker(first_out))) == running  # nothing more started
        # the same port: refused before anything starts
        same_port = subprocess.run(_up(tmp_path, out="second.mcap", hub=first_hub)[0], capture_output=True, timeout=60)
        text = same_port.stderr.decode() + same_port.stdout.decode()
        assert same_port.returncode == 2, text
        assert "is in use" in text and "Traceback" not in text
        assert not (tmp_path / "second.mcap").exists()
        # its own port and log, but connected to the first run's network: it runs on its own
        third_argv, third_hub, third_out = _up(tmp_path, "--connect", first_hub, duration=10.0, out="third.mcap")
        with launched(third_argv, run_marker(third_out)) as third:
            third_output, _ = third.communicate(timeout=180)
        first_output, _ = first.communicate(timeout=180)
    assert first.returncode == 0, first_output.decode(errors="replace")
    assert third.returncode == 0, third_output.decode(errors="replace")
    for out in (first_out, third_out):
        instances = {r.message.header.instance for r in LogReader(out).records()}
        assert len(instances) == 1 and 0 not in instances, instances  # one run in each log
        results = check(out)
        assert all(r.max_deviation == 0.0 and r.missing_inputs == 0 for r in results), results
    # the first run heard the third's traffic on its keys and dropped it as another run's
    reports = [r.message for r in LogReader(first_out).records() if isinstance(r.message, LinkReport) and r.vehicle == "v3"]
    assert sum(e.dropped.get("instance", 0) for e in reports[-1].links) > 50
    assert all(r.final_formation_error < 0.1 for r in report(load_run(first_out)))


def test_a_launcher_whose_processes_hear_nobody_exits_1_and_says_so(tmp_path: Path) -> None:
    hub = f"tcp/127.0.0.1:{free_port()}"  # nobody there
    out = tmp_path / "unused.mcap"
    argv = fleet_argv("up", TRIANGLE, "--only", "vehicle", "--hub", hub, "--start-timeout", "3", "--out", str(out), "-q")
    with launched(argv, run_marker(out)) as process:
        output, _ = process.communicate(timeout=120)
    text = " ".join(output.decode(errors="replace").split())
    assert process.returncode == 1, text
    assert "never heard a world of run 'triangle'" in text
    assert "Traceback" not in text


def test_a_port_in_use_and_an_unreachable_router_are_one_line_errors(tmp_path: Path) -> None:
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        world = subprocess.run(fleet_argv("agent", "world", TRIANGLE, "--hub", f"tcp/127.0.0.1:{port}"), capture_output=True, timeout=60)
        up = subprocess.run(fleet_argv("up", TRIANGLE, "--hub", f"tcp/127.0.0.1:{port}", "--out", str(tmp_path / "x.mcap"), "-q"),
                            capture_output=True, timeout=60)
    for result in (world, up):
        text = result.stderr.decode().strip()
        assert result.returncode == 2, text
        assert f"tcp/127.0.0.1:{port}" in text and "in use" in text
        assert "Traceback" not in text and len(text.splitlines()) <= 2, text
    nobody = f"tcp/127.0.0.1:{free_port()}"
    client = subprocess.run(fleet_argv("agent", "vehicle", TRIANGLE, "--vehicle", "v1", "--mode", "client", "--hub", nobody),
                            capture_output=True, timeout=90)
    text = client.stderr.decode().strip()
    assert client.returncode == 2, text
    assert f"cannot reach {nobody}" in text and "Traceback" not in text
