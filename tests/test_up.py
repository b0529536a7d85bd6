"""`fleet up`: real OS processes talking over real Zenoh sessions on loopback."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import CONFIGS, config_dict
from e2e import (
    command_lines_mentioning,
    fleet_argv,
    free_port,
    join_run_code,
    launched,
    processes_mentioning,
    run_marker,
    thread_niceness,
    wait_for,
)

from bus import keys
from bus.messages import Heartbeat
from fleet.analysis import load_run, report
from fleet.config import parse_config
from fleet.log.reader import LogReader
from fleet.sim.replay import check
from fleet.sim.simulator import Simulation

pytestmark = pytest.mark.slow
TRIANGLE = str(CONFIGS / "triangle.toml")


def _up(tmp_path: Path, *extra: str, duration: float = 30.0, speed: float = 2.0) -> tuple[list[str], str, Path]:
    hub = f"tcp/127.0.0.1:{free_port()}"
    out = tmp_path / "run.mcap"
    argv = fleet_argv("up", TRIANGLE, "--duration", str(duration), "--speed", str(speed), "--out", str(out), "--hub", hub, "-q", *extra)
    return argv, hub, out


def _sim_final_errors(duration: float) -> np.ndarray:
    data = config_dict("triangle")
    data["run"]["duration"] = duration
    config = parse_config(data)
    final = Simulation(config).run()
    ref = final.reference
    return np.hypot(*(ref[None, :2] + config.graph.formation_offsets() - final.pose[:, :2]).T)


def test_fleet_up_matches_fleet_sim_with_one_process_per_vehicle(tmp_path: Path) -> None:
    argv, hub, out = _up(tmp_path)
    with launched(argv, run_marker(out)) as process:
        output, _ = process.communicate(timeout=180)
    text = output.decode(errors="replace")
    assert process.returncode == 0, text
    assert "finished" in text
    # how the world kept its schedule, from its event in the log
    assert re.search(r"^world: t = 30 s, late ticks \d+ of \d+, max lag [\d.]+ ms", text, re.MULTILINE), text
    run = load_run(out)
    rows = {r.name: r for r in report(run)}
    sim = dict(zip(("v1", "v2", "v3"), _sim_final_errors(30.0)))
    for name in ("v1", "v2", "v3"):
        assert abs(rows[name].final_formation_error - sim[name]) < 0.1, (name, rows[name], sim[name])
        assert run.series[name].t[-1] == pytest.approx(30.0, abs=0.06)
    # every process its own: distinct pids in the heartbeats, none of them the launcher
    pids: dict[str, set[int]] = {}
    subscriptions: dict[str, set[str]] = {}
    for record in LogReader(out).records():
        if isinstance(record.message, Heartbeat):
            pids.setdefault(record.vehicle, set()).add(record.message.pid)
            subscriptions.setdefault(record.vehicle, set()).update(record.message.subscriptions)
    assert set(pids) == {"v1", "v2", "v3", "r", "world", "recorder"}
    assert all(len(p) == 1 for p in pids.values())
    assert len({next(iter(p)) for p in pids.values()}) == 6
    assert process.pid not in {next(iter(p)) for p in pids.values()}
    # leader-only subscription, declared by the processes themselves (and the world's heartbeat: the end of the run)
    world_beat = keys.heartbeat("triangle", keys.WORLD)
    assert subscriptions["v3"] == {keys.world_pose("triangle", "v3"), world_beat} | {
        f(name) for name in ("v1", "v2") for f in (lambda n: keys.pose("triangle", n), lambda n: keys.refvel("triangle", n), lambda n: keys.heartbeat("triangle", n))
    }
    assert subscriptions["v1"] == {keys.world_pose("triangle", "v1"), keys.pose("triangle", "r"), keys.refvel("triangle", "r"),
                                   keys.heartbeat("triangle", "r"), world_beat}
    assert not processes_mentioning(run_marker(out))  # everything it started is gone


def test_traffic_on_non_leader_keys_changes_nothing(tmp_path: Path) -> None:
    """While the fleet runs, a rogue process floods v2's and v3's keys with well-formed messages of the
    run's own instance: v1 (led by r only) never uses them, proven by exact re-execution of every v1
    decision from its own world pose and r's samples alone (not by agreement with the simulator)."""
    argv, hub, out = _up(tmp_path, duration=20.0)
    rogue_code = join_run_code(hub) + """
seq = 10**6
end = time.monotonic() + 25
while time.monotonic() < end:
    for name, sysid in (("v2", 2), ("v3", 3)):
        same = dict(instance=instance, boot=boots.get(sysid, 1))
        bus.publish(f"fleet/triangle/{name}/pose", encode_fields("pose", sysid, 1, seq, 0, 0.0, [50.0, 50.0, 1.0, 9.0, 9.0, 1.0, 0.0, 0.0, 0.0, 0.0], **same))
        bus.publish(f"fleet/triangle/{name}/refvel", encode_fields("refvel", sysid, 1, seq, 0, 0.0, [9.0, 3.0, 1.0, 1.0], **same))
    bus.publish("fleet/triangle/v1/pose", b"garbage from an impostor")
    seq += 1
    time.sleep(0.01)
"""
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).parents[1]))
    with launched(argv, run_marker(out)) as process, launched([os.sys.executable, "-c", rogue_code], hub, env=env):
        output, _ = process.communicate(timeout=180)
    assert process.returncode == 0, output.decode(errors="replace")
    rogue = [r for r in LogReader(out).records() if r.topic == keys.pose("triangle", "v2") and r.message.header.seq >= 10**6]
    assert len(rogue) > 100  # the flood really happened, in the run's own instance
    v1 = next(r for r in check(out) if r.name == "v1")
    assert v1.checked > 300 and v1.missing_inputs == 0 and v1.max_deviation == 0.0
    used = {u.leader for r in LogReader(out).records() if r.topic == keys.decision("triangle", "v1") for u in r.message.used}
    assert used == {"r"}
    assert {r.name: r for r in report(load_run(out))}["v1"].final_formation_error < 0.1


def test_a_dying_vehicle_fails_the_run_and_everything_is_stopped(tmp_path: Path) -> None:
    argv, hub, out = _up(tmp_path, "--restarts", "0", duration=60.0)
    with launched(argv, run_marker(out)) as process:
        # the fleet runs (the log holds poses of v1): a condition, not a sleep
        assert wait_for(lambda: out.exists() and out.stat().st_size > 100_000, timeout=90)
        victim = next(p for p in processes_mentioning(run_marker(out)) if "--vehicle v2" in _cmdline(p))
        os.kill(victim, signal.SIGKILL)
        output, _ = process.communicate(timeout=60)
    text = " ".join(output.decode(errors="replace").split())
    assert process.returncode == 1, text
    assert "process 'v2' (vehicle) was killed by signal 9" in text
    assert not processes_mentioning(run_marker(out))
    assert load_run(out).series["v1"].t.size > 10  # the recorder finalized what it had


def test_a_killed_recorder_leaves_a_readable_log(tmp_path: Path) -> None:
    argv, hub, out = _up(tmp_path, duration=60.0)
    with launched(argv, run_marker(out)) as process:
        assert wait_for(lambda: out.exists() and out.stat().st_size > 50_000, timeout=60)
        victim = next(p for p in processes_mentioning(run_marker(out)) if " recorder " in _cmdline(p))
        killed_at = time.time_ns()
        os.kill(victim, signal.SIGKILL)
        output, _ = process.communicate(timeout=60)
    assert process.returncode == 1
    assert "process 'recorder' (recorder) was killed by signal 9" in " ".join(output.decode().split())
    result = subprocess.run(fleet_argv("report", str(out), "--json"), capture_output=True, timeout=60)
    assert result.returncode == 0, result.stderr
    last = max(r.log_time for r in LogReader(out).records())
    assert killed_at - last < 1.5e9  # at most about a second lost


def _cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
    except OSError:
        return ""


def test_two_launchers_split_the_fleet_like_two_hosts(tmp_path: Path) -> None:
    """`--only`: the world side and the vehicle side started separately, one Zenoh hub between them."""
    argv, hub, out = _up(tmp_path, "--only", "recorder,world,reference", duration=20.0)
    vehicles = fleet_argv("up", TRIANGLE, "--only", "vehicle", "--hub", hub, "--speed", "2", "--out", str(tmp_path / "unused.mcap"), "-q")
    with launched(vehicles, run_marker(tmp_path / "unused.mcap")) as vehicle_side, launched(argv, run_marker(out)) as world_side:
        world_out, _ = world_side.communicate(timeout=180)
        vehicle_out, _ = vehicle_side.communicate(timeout=60)
    assert world_side.returncode == 0, world_out.decode(errors="replace")
    assert vehicle_side.returncode == 0, vehicle_out.decode(errors="replace")
    assert "the world finished" in vehicle_out.decode() or "finished" in vehicle_out.decode()
    assert not (tmp_path / "unused.mcap").exists()  # no recorder on the vehicle side
    rows = {r.name: r for r in report(load_run(out))}
    sim = dict(zip(("v1", "v2", "v3"), _sim_final_errors(20.0)))
    for name in sim:
        assert abs(rows[name].final_formation_error - sim[name]) < 0.1


def test_vehicle_nice_lowers_every_vehicle_thread_and_nothing_else(tmp_path: Path) -> None:
    argv, hub, out = _up(tmp_path, "--vehicle-nice", "7", duration=20.0)
    with launched(argv, run_marker(out)) as process:
        assert wait_for(lambda: out.exists() and out.stat().st_size > 50_000, timeout=60)  # running: every thread started
        agents = command_lines_mentioning(run_marker(out))
        vehicles = [pid for pid, line in agents.items() if " agent vehicle " in line]
        others = [pid for pid, line in agents.items() if " agent vehicle " not in line and " agent " in line]
        assert len(vehicles) == 3 and len(others) == 3, agents  # v1-v3; world, recorder, reference
        threads = {pid: thread_niceness(pid) for pid in vehicles + others}
        output, _ = process.communicate(timeout=180)
    assert process.returncode == 0, output.decode(errors="replace")
    assert all(threads[pid] == {7} for pid in vehicles), threads
    assert all(threads[pid] == {0} for pid in others), threads
    assert all(len(_t) > 0 for _t in threads.values())
    # niced below a busy machine's other work the vehicles decide late, and the formation converges the slower for it:
    # each vehicle within 0.2 m of the simulator's at the end (v3 ended 0.17 m off against the simulator's 0.07 once
    # with a core kept busy), against errors of metres at the start
    rows = {r.name: r for r in report(load_run(out))}
    for name, simulated in zip(("v1", "v2", "v3"), _sim_final_errors(20.0)):
        assert rows[name].final_formation_error < simulated + 0.2, (name, rows[name].final_formation_error, simulated)


def test_two_fleet_ups_of_the_readme_at_once_neither_given_a_hub_both_run_to_the_end(tmp_path: Path) -> None:
    # the README's first command twice on one machine: each takes a free loopback port and names its own log
    runs = []
    for name in ("first", "second"):
        folder = tmp_path / name
        folder.mkdir()
        config = folder / "triangle.toml"
        config.write_text(Path(TRIANGLE).read_text())
        runs.append((folder, config))
    # each run's processes read its resolved config from its own folder: the folder marks them
    with launched(fleet_argv("up", str(runs[0][1]), "--duration", "8", "--speed", "2", "-q"), str(runs[0][0]), cwd=runs[0][0]) as a, \
            launched(fleet_argv("up", str(runs[1][1]), "--duration", "8", "--speed", "2", "-q"), str(runs[1][0]), cwd=runs[1][0]) as b:
        outputs = [process.communicate(timeout=180)[0].decode(errors="replace") for process in (a, b)]
        codes = [a.returncode, b.returncode]
    assert codes == [0, 0], outputs
    data = config_dict("triangle")
    data["run"]["duration"] = 8.0
    sim = Simulation(parse_config(data))
    final = sim.run()
    places = parse_config(data).graph.formation_positions(final.reference[None, :3], final.reference[None, 3:5])[0]
    simulated = np.hypot(*(places - final.pose[:, :2]).T).tolist()
    for (folder, _config), output in zip(runs, outputs):
        logs = list((folder / "runs").glob("triangle-*.mcap"))
        assert len(logs) == 1 and f"log runs/{logs[0].name}" in output, output
        rows = report(load_run(logs[0], velocities=False))
        # each heard its own fleet only: it ends where the simulator of the same 8 s does
        assert [r.final_formation_error for r in rows] == pytest.approx(simulated, abs=0.2), (rows, simulated)


def test_a_run_stopped_by_ctrl_c_exits_130_and_its_report_says_it_was_stopped(tmp_path: Path) -> None:
    config = tmp_path / "triangle.toml"
    config.write_text(Path(TRIANGLE).read_text())
    out = tmp_path / "stopped.mcap"
    argv = fleet_argv("up", str(config), "--duration", "40", "--speed", "2", "--out", str(out), "-q")
    # its own session, SIGINT at its default: a terminal's Ctrl-C reaches the whole foreground group
    with launched(argv, run_marker(out), start_new_session=True, preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL)) as process:
        assert wait_for(lambda: out.exists() and out.stat().st_size > 60_000, timeout=60)
        os.killpg(process.pid, signal.SIGINT)
        output, _ = process.communicate(timeout=60)
    assert process.returncode == 130, output.decode(errors="replace")
    report = subprocess.run(fleet_argv("report", str(out), "--json"), capture_output=True, text=True, timeout=60)
    assert report.returncode == 0, report.stderr
    doc = json.loads(report.stdout)
    assert doc["ended_normally"] is False and doc["ended"].startswith("stopped at sim t") and "of 40 s" in doc["ended"], doc["ended"]
    text = subprocess.run(fleet_argv("report", str(out)), capture_output=True, text=True, timeout=60)
    assert "the run did not end normally: stopped at sim t" in " ".join((text.stdout + text.stderr).split())


def test_without_a_terminal_fleet_up_prints_its_status_as_lines_and_json_status_as_json(tmp_path: Path) -> None:
    hub = f"tcp/127.0.0.1:{free_port()}"
    out = tmp_path / "s.mcap"
    argv = fleet_argv("up", TRIANGLE, "--duration", "12", "--speed", "2", "--out", str(out), "--hub", hub, "--json-status")
    with launched(argv, run_marker(out)) as process:
        output, _ = process.communicate(timeout=120)
    assert process.returncode == 0, output.decode(errors="replace")
    records = [json.loads(line) for line in output.decode().splitlines() if line.startswith("{")]
    assert len(records) >= 2, output.decode()  # one every 5 s of wall time, the first at once
    assert not records[0]["started"] or records[0]["t"] < 12.0
    assert any(r["started"] and 0.0 < r["t"] <= 12.0 for r in records)
    assert all(set(r["processes_up"]) <= set(r["processes"]) for r in records)
    assert "NaN" not in output.decode()  # a value not known yet is null
