"""Link faults end to end: real processes, real Zenoh, faults injected and measured back."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import CONFIGS, config_dict
from e2e import (
    fleet_argv,
    free_port,
    join_run_code,
    launched,
    processes_mentioning,
    run_marker,
    wait_for,
)

from bus import keys
from bus.messages import Event, Heartbeat, LinkReport
from fleet.analysis import load_run, report
from fleet.deploy.generate import dump_toml
from fleet.log.reader import LogReader

pytestmark = pytest.mark.slow


def _run(tmp_path: Path, config: str, *extra: str, duration: float = 30.0, speed: float = 2.0, timeout: float = 180):
    hub = f"tcp/127.0.0.1:{free_port()}"
    out = tmp_path / "run.mcap"
    argv = fleet_argv("up", config, "--duration", str(duration), "--speed", str(speed), "--out", str(out), "--hub", hub, "-q", *extra)
    return argv, hub, out


def _report_json(out: Path) -> dict:
    result = subprocess.run(fleet_argv("report", str(out), "--json"), capture_output=True, timeout=120)
    assert result.returncode == 0, result.stderr
    return json.loads(result.stdout)


def test_injected_delay_and_drop_are_measured_back_and_replay_reproduces_every_decision(tmp_path: Path) -> None:
    argv, hub, out = _run(tmp_path, str(CONFIGS / "triangle.toml"),
                          "--delay", "v1->v3=200ms", "--jitter", "v1->v3=20ms", "--drop", "v1->v3=0.3")
    with launched(argv, run_marker(out)) as process:
        output, _ = process.communicate(timeout=180)
    assert process.returncode == 0, output.decode(errors="replace")
    doc = _report_json(out)
    pose = next(r for r in doc["links"] if r["leader"] == "v1" and r["follower"] == "v3" and r["topic"] == "pose")
    assert pose["latency_p50_ms"] == pytest.approx(200.0, rel=0.2)
    assert pose["lost_pct"] == pytest.approx(30.0, abs=5.0)
    assert pose["dropped"]["injected"] > 50
    clean = next(r for r in doc["links"] if r["leader"] == "v2" and r["follower"] == "v3" and r["topic"] == "pose")
    assert clean["latency_p50_ms"] < 20.0 and clean["lost_pct"] < 5.0
    assert {f["link"] for f in json.loads(json.dumps(load_run(out).config.model_dump(mode="json")))["faults"]} == {"v1->v3"}
    check = subprocess.run(fleet_argv("replay", str(out), "--check"), capture_output=True, timeout=120)
    text = " ".join(check.stdout.decode().split())
    assert check.returncode == 0, text + check.stderr.decode()
    assert "reproduced exactly" in text


def test_a_killed_vehicle_is_declared_lost_fails_safe_restarts_and_rejoins(tmp_path: Path) -> None:
    data = config_dict("triangle")
    data["links"] = {"link_timeout": 1.0, "max_age": 0.5, "hold_s": 1.0, "on_leader_lost": "predict"}
    config = tmp_path / "triangle_fast_links.toml"
    config.write_text(dump_toml(data))
    argv, hub, out = _run(tmp_path, str(config), duration=60.0, speed=1.0)
    with launched(argv, run_marker(out)) as process:
        assert wait_for(lambda: out.exists() and out.stat().st_size > 200_000, timeout=60)
        victim = next(p for p in processes_mentioning(run_marker(out)) if "--vehicle v1" in Path(f"/proc/{p}/cmdline").read_bytes().replace(b"\0", b" ").decode())
        os.kill(victim, signal.SIGKILL)
        output, _ = process.communicate(timeout=180)
    text = output.decode(errors="replace")
    assert process.returncode == 0, text
    assert "process 'v1' was killed by signal 9: restarting" in " ".join(text.split())
    records = list(LogReader(out).records())
    v1_poses = [r.message.header.t for r in records if r.topic == keys.pose("triangle", "v1")]
    gaps = np.diff(v1_poses)
    killed_at = v1_poses[int(np.argmax(gaps))]  # v1's last pose before the kill
    events = [r.message for r in records if isinstance(r.message, Event) and r.message.vehicle == "v3"]
    lost = [e for e in events if e.what == "link_lost" and e.leader == "v1"]
    assert lost, [e.what for e in events]
    assert lost[0].header.t - killed_at <= 1.0 + 0.5  # link_timeout + 0.5 s
    assert any(e.what == "mode_predict" for e in events) and any(e.what == "mode_stop" for e in events)
    assert any(e.what == "link_restored" and e.leader == "v1" for e in events)
    pids = {r.message.pid for r in records if isinstance(r.message, Heartbeat) and r.vehicle == "v1"}
    assert len(pids) == 2  # the restarted process
    world_events = [r.message for r in records if isinstance(r.message, Event) and r.message.vehicle == "v1"
                    and r.topic == keys.world_event("triangle")]
    whats = [e.what for e in world_events]
    assert "command_timeout" in whats and "command_resumed" in whats and "sender_restarted" in whats
    # heard again at once: it stands still no longer than the restart delay + 3 s, and v3 tracks again within 5 s
    stopped = next(e.header.t for e in world_events if e.what == "command_timeout")
    resumed = next(e.header.t for e in world_events if e.what == "command_resumed")
    assert resumed - killed_at <= 2.0 + 3.0, (killed_at, stopped, resumed)
    back = [e.header.t for e in events if e.what == "mode_track" and e.header.t > killed_at]
    assert back and back[0] - killed_at <= 5.0, (killed_at, back)
    final = {row.name: row.final_formation_error for row in report(load_run(out))}
    assert max(final.values()) < 0.1  # re-converged
    doc = _report_json(out)
    assert next(r for r in doc["links"] if r["leader"] == "v1" and r["follower"] == "v3" and r["topic"] == "pose")["link_lost_events"] >= 1
    # the restart is reported as one, with its downtime; the dead vehicle is no loss of the links it listens on
    (restart,) = [r for r in doc["restarts"] if r["process"] == "v1"]
    assert 0.5 < restart["downtime_s"] < 10.0 and restart["back_at_t"] > restart["down_from_t"], restart
    into_v1 = next(r for r in doc["links"] if r["leader"] == "r" and r["follower"] == "v1" and r["topic"] == "pose")
    assert into_v1["lost_pct"] < 5.0, into_v1
    assert all(r["lost_pct"] < 5.0 for r in doc["links"] if r["topic"] == "heartbeat" and r["follower"] != "v3"), doc["links"]


BAD_INPUTS = """
key = "fleet/triangle/v1/pose"  # a leader topic of v3
now = time.time_ns()
run = dict(instance=instance)  # the run's own instance: else every message is dropped as another run's
real = dict(run, boot=boots[1])  # v1's own incarnation, read off its pose
good = encode_fields("pose", 1, 1, 5, now, 0.0, [0.0] * 10, **run).decode()
kinds = {
    "malformed": [b"\\x00\\x01garbage", good[: len(good) // 2].encode()],
    "oversized": [b'{"pad": "' + b"x" * 70000 + b'"}'],
    "schema": [encode_fields("cmd", 1, 1, 10**9, now, 0.0, [1.0, 2.0], **run)],
    "non_finite": [good.replace('"x":0.0', '"x":NaN').replace('"seq":5', '"seq":999999999').encode(),
                   good.replace('"y":0.0', '"y":Infinity').replace('"seq":5', '"seq":999999998').encode()],
    "sysid": [encode_fields("pose", 7, 1, 10**9, now, 0.0, [9.0] * 10, **run)],
    "instance": [encode_fields("pose", 1, 1, 10**9, now, 0.0, [9.0] * 10, instance=instance + 1)],
    "old": [encode_fields("pose", 1, 1, 1, now, 0.0, [9.0] * 10, **real)],
    "future": [encode_fields("pose", 1, 1, 10**9 + 5, now + 60 * 10**9, 0.0, [9.0] * 10, **run)],
}
# Rounds of it until v3's own link report has counted three of every kind: a put can be dropped on the way
# (the 70 kB one fills the sending queue, and on a loaded machine the message after it went missing), and what
# is under test is the receiver's counting, not delivery. A receiver that miscounts never gets there.
wanted = {reason: 3 for reason in kinds if reason != "old"}
_counted = {}
def _on_report(key, payload):
    for entry in json.loads(payload)["links"]:
        if entry["leader"] == "v1" and entry["topic"] == "pose":
            _counted.update(entry["dropped"])
def _enough():
    dropped = dict(_counted)
    return all(dropped.get(reason, 0) >= n for reason, n in wanted.items()) and \
        dropped.get("duplicate", 0) + dropped.get("old", 0) >= 3
bus.subscribe("fleet/triangle/v3/link", _on_report)
rounds, waits, deadline = 0, 0, time.monotonic() + 30.0
while not _enough():
    if time.monotonic() > deadline:
        _say(f"after {rounds} rounds v3 had counted only {dict(_counted)}")
        os._exit(5)
    if rounds < 3 or waits % 4 == 0:  # three rounds 0.3 s apart, then one more a second until v3 has counted them
        for payloads in kinds.values():
            for p in payloads:
                bus.publish(key, p)
        rounds += 1
    waits += 1
    time.sleep(0.3)
_say(f"published {rounds} rounds of bad input, v3 counted {dict(_counted)}, {bus.peers()} peers")
_leave()
"""


def _run_with(tmp_path: Path, script: str, at: float, duration: float = 20.0) -> Path:
    """`fleet up` of the triangle with `script` joining the run at simulated `at` s (see e2e.join_run_code);
    returns the log, after checking the launcher ended 0."""
    argv, hub, out = _run(tmp_path, str(CONFIGS / "triangle.toml"), duration=duration)
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).parents[1]))
    with launched(argv, run_marker(out)) as process, launched([sys.executable, "-c", join_run_code(hub, at) + script], hub, env=env) as other:
        output, _ = process.communicate(timeout=180)
        try:
            joined, _ = other.communicate(timeout=90)  # it gives up by itself after 60 s
        except subprocess.TimeoutExpired:
            other.kill()
            joined, _ = other.communicate()
            raise AssertionError(f"the joining process was still running 90 s after the run:\n{joined.decode(errors='replace')}"
                                 f"\nthe run:\n{output.decode(errors='replace')}") from None
    assert process.returncode == 0, output.decode(errors="replace")
    assert other.returncode == 0, joined.decode(errors="replace")
    return out


def test_bad_input_is_counted_by_reason_and_changes_nothing(tmp_path: Path) -> None:
    clean_argv, clean_hub, clean_out = _run(tmp_path / "clean", str(CONFIGS / "triangle.toml"), duration=20.0)
    (tmp_path / "clean").mkdir()
    with launched(clean_argv, run_marker(clean_out)) as process:
        process.communicate(timeout=180)
    out = _run_with(tmp_path, BAD_INPUTS, at=4.0)
    reports = [r.message for r in LogReader(out).records() if isinstance(r.message, LinkReport) and r.vehicle == "v3"]
    entry = next(e for e in reports[-1].links if e.leader == "v1" and e.topic == "pose")
    for reason in ("malformed", "oversized", "schema", "non_finite", "sysid", "instance", "future"):
        assert entry.dropped.get(reason, 0) >= 3, (reason, entry.dropped)
    # a replayed old seq of v1's own incarnation is a "duplicate" while in the receiver's window, "old" after
    assert entry.dropped.get("duplicate", 0) + entry.dropped.get("old", 0) >= 3, entry.dropped
    dirty = {r.name: r.final_formation_error for r in report(load_run(out))}
    clean = {r.name: r.final_formation_error for r in report(load_run(clean_out))}
    for name in clean:
        assert abs(dirty[name] - clean[name]) < 0.01, (name, dirty, clean)


def test_replay_republishes_a_log_for_an_agent_to_run_against(tmp_path: Path) -> None:
    """`fleet replay` plays v1's world poses and the reference back; a fresh v1 decides as the recorded one did."""
    argv, hub, out = _run(tmp_path, str(CONFIGS / "triangle.toml"), duration=10.0)
    with launched(argv, run_marker(out)) as process:
        process.communicate(timeout=180)
    assert process.returncode == 0
    recorded = {r.message.header.t: (r.message.v, r.message.omega) for r in LogReader(out).records() if r.topic == keys.cmd("triangle", "v1")}
    replay_hub = f"tcp/127.0.0.1:{free_port()}"
    listener = f"""
import sys, time, json
from bus.settings import BusSettings
from bus.zenoh_bus import ZenohBus
bus = ZenohBus(BusSettings("peer", ("tcp/127.0.0.1:0",), ({replay_hub!r},)))
seen = {{}}
bus.subscribe("fleet/triangle/v1/cmd", lambda k, p: seen.setdefault(json.loads(p)["header"]["t"], json.loads(p)))
time.sleep(float(sys.argv[1]))
print(json.dumps([[t, m["v"], m["omega"]] for t, m in seen.items()]), flush=True)
bus.close()
"""
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).parents[1]))
    vehicle = fleet_argv("agent", "vehicle", str(CONFIGS / "triangle.toml"), "--vehicle", "v1", "--hub", replay_hub)
    player = fleet_argv("replay", str(out), "--hub", replay_hub, "--speed", "2",
                        "--topics", "fleet/triangle/world/v1/pose,fleet/triangle/r/**")
    with launched(player, replay_hub) as replaying:
        time.sleep(0.5)
        with launched(vehicle, replay_hub), launched([sys.executable, "-c", listener, "12"], replay_hub, env=env) as listening:
            heard, _ = listening.communicate(timeout=60)
        replayed, _ = replaying.communicate(timeout=60)
    assert replaying.returncode == 0, replayed.decode(errors="replace")
    assert "republished" in replayed.decode()
    commands = json.loads(heard.decode().strip().splitlines()[-1])
    matched = [(recorded[t], (v, w)) for t, v, w in commands if t in recorded and t > 1.0]
    assert len(matched) > 50
    # the replayed v1 starts later (it waits for the vehicle process), so compare the law, not the start:
    # once both have converged onto the same formation their commands agree closely
    late = [(a, b) for a, b in matched[-20:]]
    assert max(abs(a[0] - b[0]) for a, b in late) < 0.2


FORGER = """
now, same = time.time_ns(), dict(instance=instance, boot=boots[1])  # as v1 itself: only the seq is forged
t = _seen["t"]
bus.publish("fleet/triangle/v1/pose", encode_fields("pose", 1, 1, 10**15, now, t, [50.0, 50.0, 1.0, 0, 0, 0, 2.0, 0.0, 0.0, 0.0], **same))
bus.publish("fleet/triangle/v1/refvel", encode_fields("refvel", 1, 1, 10**15, now, t, [9.0, 3.0, 0.0, 0.0], **same))
bus.publish("fleet/triangle/v1/cmd", encode_fields("cmd", 1, 1, 10**15, now, t, [0.0, 0.0], **same))
_say("published the forged pose, refvel and cmd")
time.sleep(1.0)
_leave()
"""


def test_one_message_with_a_huge_sequence_number_never_locks_out_the_real_sender(tmp_path: Path) -> None:
    """The issue's attack: one well-formed pose, refvel and cmd as v1 with seq 10^15, at t = 4 s."""
    out = _run_with(tmp_path, FORGER, at=4.0)
    records = list(LogReader(out).records())
    world = keys.world_event("triangle")
    events = [("world" if r.topic == world else r.vehicle, r.message.vehicle, r.message.leader, r.message.what, r.message.header.t)
              for r in records if isinstance(r.message, Event)]
    # the world and v3 each took the forged message once, then went back to v1's own stream
    assert any(who == "world" and vehicle == "v1" and what == "outlier_rejected" for who, vehicle, _l, what, _t in events), events
    assert any(who == "v3" and leader == "v1" and what == "outlier_rejected" for who, _v, leader, what, _t in events), events
    # never locked out: no lost link and no failsafe stop; the world never stops v1 for good (a lock-out never resumes:
    # any command timeout, which a loaded machine can cause by itself, is followed by the commands coming back)
    assert not any(what in ("link_lost", "mode_stop") for _w, _v, _l, what, t in events if t > 1.0), events
    world_v1 = [what for who, vehicle, _l, what, t in events if who == "world" and vehicle == "v1" and t > 1.0
                and what in ("command_timeout", "command_resumed")]
    assert world_v1.count("command_timeout") == world_v1.count("command_resumed"), world_v1
    final = {row.name: row.final_formation_error for row in report(load_run(out))}
    assert max(final.values()) < 0.1, final


def test_fleet_sim_meets_the_same_faults_as_fleet_up(tmp_path: Path) -> None:
    """The issue's case: 200 ms delay and 10 % drop on both of v3's leader links. The in-process simulator's
    steady error comes within 35 % of the real processes' (both about v_r * tau = 0.48 m), and delay
    compensation brings both down to the clean level."""
    data = config_dict("triangle")
    data["faults"] = [{"link": "*->v3", "delay_ms": 200.0, "drop": 0.1, "seed": 4}]
    config = tmp_path / "faulted.toml"
    config.write_text(dump_toml(data))
    argv, hub, out = _run(tmp_path, str(config), duration=30.0, speed=3.0)
    with launched(argv, run_marker(out)) as process:
        output, _ = process.communicate(timeout=180)
    assert process.returncode == 0, output.decode(errors="replace")
    up = {r.name: r.max_formation_error_last_10pct for r in report(load_run(out))}
    data["run"]["duration"] = 30.0
    from simhelp import run as simulate

    t, err, _ = simulate(data)
    sim = err[int(len(err) * 0.9):].max(axis=0)
    assert sim[2] == pytest.approx(up["v3"], rel=0.35), (sim, up)
    assert up["v3"] > 0.3  # the fault really bit
    data["links"] = {"delay_compensation": True}
    _t, compensated, _ = simulate(data)
    assert compensated[int(len(err) * 0.9):, 2].max() < 0.03


def test_latency_is_measured_right_when_a_leaders_clock_is_3_s_off(tmp_path: Path) -> None:
    """v1's wall clock is shifted by -3 s (a test-only option); a 200 ms delay injected on v1->v3 is still
    measured as 200 ms within 20 %, with the offset estimated by two-way exchanges and reported."""
    argv, hub, out = _run(tmp_path, str(CONFIGS / "triangle.toml"), "--delay", "v1->v3=200ms", "--clock-offset", "v1=-3",
                          duration=20.0)
    with launched(argv, run_marker(out)) as process:
        output, _ = process.communicate(timeout=180)
    assert process.returncode == 0, output.decode(errors="replace")
    doc = _report_json(out)
    pose = next(r for r in doc["links"] if r["leader"] == "v1" and r["follower"] == "v3" and r["topic"] == "pose")
    assert pose["latency_p50_ms"] == pytest.approx(200.0, rel=0.2), pose
    reports = [r.message for r in LogReader(out).records() if isinstance(r.message, LinkReport) and r.vehicle == "v3"]
    entry = next(e for e in reports[-1].links if e.leader == "v1" and e.topic == "pose")
    # within its stated uncertainty (half the least round trip; bounded here for a loaded machine)
    assert abs(entry.clock_offset_ms + 3000.0) <= max(entry.clock_offset_uncertainty_ms, 1.0) + 1.0, entry
    assert entry.clock_offset_uncertainty_ms < 50.0 and entry.clock_exchanges >= 5
    assert entry.latency_raw_p50_ms == pytest.approx(200.0 + 2 * 3000.0, rel=0.05)  # raw: the offset, at speed 2
    clean = next(e for e in reports[-1].links if e.leader == "v2" and e.topic == "pose")
    assert abs(clean.clock_offset_ms) < 50.0 and clean.latency_p50_ms < 50.0
