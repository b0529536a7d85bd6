"""Across hosts for real: each host a network namespace with its own address, on a private bridge.

The recipes of docs/deployment.md, run as written: host A runs the world side, B and C the vehicles. Needs root
(CI runs as root); elsewhere these tests skip with the reason.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from conftest import config_dict
from hosts import Host, make_hosts, unavailable

from bus import keys
from bus.messages import Event
from fleet.analysis import load_run, report
from fleet.config import parse_config
from fleet.deploy.generate import dump_toml
from fleet.log.reader import LogReader
from fleet.sim.replay import check
from fleet.sim.simulator import Simulation

pytestmark = [pytest.mark.slow, pytest.mark.skipif(bool(unavailable()), reason=unavailable() or "test hosts available")]
PORT = 7447


def _fleet(*args: str) -> list[str]:
    return [sys.executable, "-m", "fleet", *args]


def _sim_final(data: dict[str, Any]) -> dict[str, float]:
    config = parse_config(data)
    final = Simulation(config).run()
    errors = np.hypot(*(final.reference[None, :2] + config.graph.formation_offsets() - final.pose[:, :2]).T)
    return dict(zip(config.graph.vehicles, errors.tolist()))


def _three_hosts(tmp_path: Path, hosts: dict[str, Host], config: Path, duration: float, speed: float,
                 extra_a: tuple[str, ...] = ()) -> tuple[Path, dict[str, Any]]:
    """Start docs/deployment.md's recipe on hosts a (world side), b (v1, v2) and c (v3)."""
    a, b, c = hosts["a"], hosts["b"], hosts["c"]
    hub = f"tcp/{a.address}:{PORT}"
    out = tmp_path / "a.mcap"
    common = ("--speed", str(speed), "-q")
    procs = {
        "a": a.start(_fleet("up", str(config), "--only", "recorder,world,reference", "--hub", f"tcp/0.0.0.0:{PORT}",
                            "--duration", str(duration), "--out", str(out), *common, *extra_a)),
        "b": b.start(_fleet("up", str(config), "--only", "v1,v2", "--hub", hub, "--out", str(tmp_path / "b.mcap"), *common)),
        "c": c.start(_fleet("up", str(config), "--only", "v3", "--hub", hub, "--out", str(tmp_path / "c.mcap"), *common)),
    }
    return out, procs


def _wait_for_world_time(log: Path, t: float, timeout: float = 120.0) -> None:
    """Until the world's clock in the recorder's growing `log` has passed `t` (simulated s)."""

    def world_t() -> float:
        try:
            return max((r.message.header.t for r in LogReader(log).records() if r.topic == keys.world_clock("triangle")), default=0.0)
        except Exception:  # the log is being written
            return 0.0

    deadline = time.monotonic() + timeout
    while world_t() < t:
        assert time.monotonic() < deadline, f"the world's clock did not reach {t} s within {timeout} s"
        time.sleep(0.2)


def _finish(procs: dict[str, Any], timeout: float = 240) -> dict[str, str]:
    outputs = {}
    for name, process in procs.items():
        output, _ = process.communicate(timeout=timeout)
        outputs[name] = output.decode(errors="replace")
    for name, process in procs.items():
        assert process.returncode == 0, (name, outputs[name][-3000:])
    return outputs


@pytest.mark.parametrize("mode", ["peer", "client"])
def test_the_readme_recipe_runs_a_fleet_over_three_hosts(tmp_path: Path, mode: str) -> None:
    data = config_dict("triangle")
    data["run"]["duration"] = 20.0
    if mode == "client":
        data["bus"] = {"mode": "client"}  # the world's host starts the router
    config = tmp_path / "triangle.toml"
    config.write_text(dump_toml(data))
    with make_hosts("a", "b", "c") as hosts:
        out, procs = _three_hosts(tmp_path, hosts, config, 20.0, 2.0)
        _finish(procs)
    rows = {r.name: r.final_formation_error for r in report(load_run(out))}
    assert set(rows) == {"v1", "v2", "v3"}  # host A's log holds every vehicle
    sim = _sim_final(data)
    for name, error in rows.items():
        assert abs(error - sim[name]) < 0.1, (name, rows, sim)
    assert all(r.max_deviation == 0.0 and r.checked > 100 for r in check(out))


def test_a_partitioned_host_fails_safe_and_rejoins(tmp_path: Path) -> None:
    """Host C's link goes down for 5 s mid-run: v3 loses its leaders and fails safe, the world stops it for
    stale commands, and all of it comes back after the heal; every host ends 0 and the formation closes."""
    data = config_dict("triangle")
    data["run"]["duration"] = 60.0  # the formation closes slowly after v3 stood still (cross-track decay)
    data["links"] = {"link_timeout": 1.0, "max_age": 0.5, "hold_s": 1.0}
    config = tmp_path / "triangle.toml"
    config.write_text(dump_toml(data))
    with make_hosts("a", "b", "c") as hosts:
        out, procs = _three_hosts(tmp_path, hosts, config, 60.0, 1.0)
        _wait_for_world_time(out, 10.0)
        hosts["c"].link(False)
        time.sleep(5.0)  # the partition itself: 5 s of wall time
        hosts["c"].link(True)
        _finish(procs)
    records = list(LogReader(out).records())
    v3 = [(r.message.what, r.message.leader, r.message.header.t) for r in records if isinstance(r.message, Event) and r.vehicle == "v3"]
    whats = [what for what, _leader, _t in v3]
    assert {("link_lost", "v1"), ("link_lost", "v2"), ("link_restored", "v1"), ("link_restored", "v2")} <= {e[:2] for e in v3}, v3
    # blind (no measurement of its own pose), it stopped by itself; tracking again after the heal (its last mode;
    # a link_restored may come after it, as each leader's own data arrives)
    modes = [what for what in whats if what.startswith("mode_")]
    assert "mode_stop" in modes and modes[-1] == "mode_track", v3
    world = [r.message.what for r in records if isinstance(r.message, Event) and r.topic == keys.world_event("triangle")
             and r.message.vehicle == "v3"]
    assert "command_timeout" in world and "command_resumed" in world, world
    rows = {r.name: r.final_formation_error for r in report(load_run(out))}
    assert rows["v3"] < 0.1, rows
    # the log on A shows the gap (nothing of v3 arrived for seconds), and `fleet report` counts the lost links
    arrivals = np.array([r.log_time for r in records if r.topic == keys.pose("triangle", "v3")]) / 1e9
    print(f"partition: nothing of v3 reached A for {np.diff(arrivals).max():.2f} s; v3's final formation error {rows['v3']:.4f} m")
    assert np.diff(arrivals).max() > 4.0
    import json
    import subprocess

    result = subprocess.run(_fleet("report", str(out), "--json"), capture_output=True, timeout=120)
    doc = json.loads(result.stdout)
    for leader in ("v1", "v2"):
        link = next(r for r in doc["links"] if r["leader"] == leader and r["follower"] == "v3" and r["topic"] == "pose")
        assert link["link_lost_events"] >= 1, link


def test_a_killed_router_is_restarted_and_every_client_reconnects_by_itself(tmp_path: Path) -> None:
    """Client mode over three hosts, the router on A (started by A's launcher): SIGKILL it mid-run. A's
    launcher starts it again, every client on every host reconnects by itself, the run completes on every
    host, and nothing is lost but the outage."""
    import os
    import signal

    data = config_dict("triangle")
    data["run"]["duration"] = 40.0
    data["bus"] = {"mode": "client"}
    config = tmp_path / "triangle.toml"
    config.write_text(dump_toml(data))
    with make_hosts("a", "b", "c") as hosts:
        out, procs = _three_hosts(tmp_path, hosts, config, 40.0, 1.0)
        _wait_for_world_time(out, 10.0)
        routers = [int(p) for p in subprocess_pids(hosts["a"]) if b"fleet router" in Path(f"/proc/{p}/cmdline").read_bytes().replace(b"\0", b" ")]
        assert len(routers) == 1
        os.kill(routers[0], signal.SIGKILL)
        outputs = _finish(procs)
    assert "process 'router' was killed by signal 9: restarting" in " ".join(outputs["a"].split())
    records = list(LogReader(out).records())
    # one outage, then everything flows again: v1's poses reach A's recorder with one gap of a few seconds
    arrivals = np.array([r.log_time for r in records if r.topic == keys.pose("triangle", "v1")]) / 1e9
    gaps = np.sort(np.diff(arrivals))
    print(f"router outage seen by A's recorder: {gaps[-1]:.2f} s (next longest gap {gaps[-2]:.3f} s)")
    assert 0.5 < gaps[-1] < 8.0 and gaps[-2] < 1.0, gaps[-3:]  # one outage; 20 Hz otherwise (a loaded machine may hiccup)
    t = np.array([r.message.header.t for r in records if r.topic == keys.pose("triangle", "v1")])
    assert t[-1] == pytest.approx(40.0, abs=0.1)  # the run completed
    rows = {r.name: r.final_formation_error for r in report(load_run(out))}
    assert set(rows) == {"v1", "v2", "v3"} and max(rows.values()) < 0.1, rows
    # every decision the log has the inputs of re-executes exactly
    assert all(r.max_deviation == 0.0 for r in check(out))


def subprocess_pids(host: Host) -> list[str]:
    import subprocess

    return subprocess.run(["ip", "netns", "pids", host.namespace], capture_output=True).stdout.decode().split()


def test_a_secured_fleet_over_three_hosts_through_tls(tmp_path: Path) -> None:
    """`fleet secrets` for the router on host A over tls/, then docs/deployment.md's recipe with --secrets on every host:
    every process authenticates across the network, every host ends 0, the router denies nothing."""
    from typer.testing import CliRunner

    from fleet.cli import app

    data = config_dict("triangle")
    data["run"]["duration"] = 20.0
    config = tmp_path / "triangle.toml"
    config.write_text(dump_toml(data))
    with make_hosts("a", "b", "c") as hosts:
        a, b, c = hosts["a"], hosts["b"], hosts["c"]
        folder = tmp_path / "secrets"
        result = CliRunner().invoke(app, ["secrets", str(config), "--hub", f"tls/{a.address}:{PORT}", "--out", str(folder)])
        assert result.exit_code == 0, result.output
        out = tmp_path / "a.mcap"
        common = ("--secrets", str(folder), "--speed", "2", "-q")
        procs = {
            "a": a.start(_fleet("up", str(config), "--only", "recorder,world,reference", "--duration", "20", "--out", str(out), *common)),
            "b": b.start(_fleet("up", str(config), "--only", "v1,v2", "--out", str(tmp_path / "b.mcap"), *common)),
            "c": c.start(_fleet("up", str(config), "--only", "v3", "--out", str(tmp_path / "c.mcap"), *common)),
        }
        outputs = _finish(procs)
    assert "access control: 0 messages denied" in " ".join(outputs["a"].split())
    run = load_run(out)
    assert set(run.secured) == {"world", "recorder", "r", "v1", "v2", "v3"} and all(run.secured.values())
    rows = {r.name: r.final_formation_error for r in report(run)}
    sim = _sim_final(data)
    for name, error in rows.items():
        assert abs(error - sim[name]) < 0.1, (name, rows, sim)
